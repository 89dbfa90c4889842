"""The SciPy baseline: the model of docs/model.md as a NumPy/Python function for
`scipy.integrate.solve_ivp`.

An independent implementation of the equations that `mtaps_jax.model.dynamics.evaluate`
integrates, with the exact (switching) control law and the elastic ASPD-SBP joint:

- frames and the crane frame's motion, docs/model.md section 1 (Eqs. 9 to 11);
- geometry of the outlets, section 2 (Eqs. 3 to 8), computed here in NumPy once per
  parameter set;
- bodies and the spherical coordinates of Eq. 2, section 3;
- Kane's equations in the moving frame, the mass matrix's closed-form Schur solve,
  the joint and the cable damping, section 4;
- the MTAPS tension allocation and the operators' pull (Eqs. 24 to 26), section 5,
  exact form (switches and clips) or, on request (`numpy_args(..., smooth_law=True)`),
  the smooth form that records and fits use (softplus switches of width `sharpness`);
- the platform's motion as a sum of sinusoids (`ShipMotion`) or as a sampled record
  (`SampledMotion`, a natural cubic spline: the excitation of an identification).

The state has eight entries, so the right-hand side is written on Python floats with
the `math` module: on arrays this small NumPy's per-operation overhead (about a
microsecond per call) would cost more than the arithmetic, and each trigonometric
function is evaluated once per call. Per call the only allocation is the returned
(8,) array. What `solve_ivp` adds per step is its own Python.
"""

from __future__ import annotations

import bisect
import math
import time
from typing import NamedTuple, Sequence

import jax
import numpy as np
from scipy.integrate import solve_ivp

import mtaps_jax
from mtaps_jax import SampledMotion, ShipMotion

MIN_DIRECTION_COSINE = 0.05
"""Below this direction cosine a line's raise fades to zero (docs/model.md, section 5,
"MTAPS tension law", step 2)."""


class Spline(NamedTuple):
    """A `SampledMotion` as Python floats: a natural cubic spline per axis (roll,
    pitch in rad, heave in m) through `values` at `times`, with second derivatives
    `curvature` at the knots (the arrays `mtaps_jax.sampled` computes)."""

    times: tuple  # (n,) s, increasing
    values: tuple  # 3 x (n,) rad, rad, m
    curvature: tuple  # 3 x (n,) rad/s^2, rad/s^2, m/s^2
    uniform: bool  # equally spaced knots: the interval by one multiply
    knots_per_s: float  # (n - 1) / (t_n - t_0)


class NumpyArgs(NamedTuple):
    """Constants of one simulation as Python floats (the order `vector_field` unpacks)."""

    # bodies (docs/model.md, section 3)
    m1: float  # kg
    m2: float  # kg
    L1: float  # m
    L2: float  # m
    ell: float  # m, P1 to the hand lines' attachment, L2 + l/2 - attach_from_tip
    inertia: float  # kg m^2, m2 l^2 / 12 about the centre of mass
    joint_stiffness: float  # N m/rad
    joint_damping: float  # N m s/rad
    cable_damping: float  # N m s/rad
    # mass-matrix constants (section 4, "Mass matrix and its solve")
    d1: float  # (m1 + m2) L1^2
    d2: float  # m2 L2^2 + I
    c12: float  # m2 L1 L2
    # geometry, crane frame (section 2)
    D: tuple  # (3,) m, hoist outlet
    origin: tuple  # (3,) m, O2 from the ship's reference point O1, crane axes
    outlets: tuple  # 4 x (3,) m, tagline outlets F, N, S, K
    hands: tuple  # 2 x (3,) m, operators' hands (in-plane, out-of-plane)
    slew_cos: float
    slew_sin: float
    # taglines (section 5, Eqs. 24, 25)
    tl_on: float  # 1 attached, 0 detached
    K: float  # N/rad
    B: float  # N s/rad
    feedforward: float
    lo: tuple  # (4,) N, F_s - delta
    hi: tuple  # (4,) N, F_s + delta
    # operators (Eq. 26)
    op_on: float
    gain_in: float  # N s/rad, K_i m2 g
    gain_out: float  # N s/rad, K_o m2 g
    taut_in: float  # N
    taut_out: float  # N
    safe_force: float  # N
    # sea: per axis (roll, pitch, heave) the components (A, w, phase, A w, A w^2),
    # or, for a sampled record, `spline` (then `sea` is empty)
    sea: tuple
    g: float  # m/s^2
    # roll and pitch axes above the ship's reference point O1 (section 1), m
    roll_axis_z: float = 0.0
    pitch_axis_z: float = 0.0
    spline: Spline | None = None
    # control law (section 5): exact, or smooth with softplus switches of this width
    smooth: bool = False
    sharpness: float = 0.0  # N
    # ASPD-SBP clamp: the elastic joint, or rigid (the SBP on the cable's angles)
    rigid: bool = False


def _f(x) -> float:
    return float(np.asarray(x))


def _vec(x) -> tuple:
    return tuple(float(v) for v in np.asarray(x, dtype=float).reshape(-1))


def _geometry(crane):
    """D, outlets F, N, S, K (crane frame) from docs/model.md section 2 (Eqs. 3 to 7)."""
    cl, sl = math.cos(crane["luff"]), math.sin(crane["luff"])
    D = (crane["L_OD"] * cl, 0.0, crane["L_OD"] * sl)
    F = (
        crane["L_OE"] * cl + crane["L_EF"] * math.cos(crane["beta1"]),
        0.0,
        crane["L_OE"] * sl - crane["L_EF"] * math.sin(crane["beta1"]),
    )
    sb2, cb2 = math.sin(crane["beta2"]), math.cos(crane["beta2"])
    xn = crane["L_OH"] * cl + crane["L_MN"] * sb2 * cl
    yn = crane["L_HM"] + crane["L_MN"] * cb2
    zn = crane["L_OH"] * sl - crane["L_MN"] * sb2 * sl
    N = (xn, -yn, zn)
    S = (xn, yn, zn)  # N mirrored in the boom's vertical plane (Eq. 7, corrected)
    Kout = (crane["L_OK"] * cl, 0.0, crane["L_OK"] * sl)
    return D, (F, N, S, Kout)


def _ship_to_crane_axes(cg, sg, v):
    """R_z(slew)^T v (section 1)."""
    return (cg * v[0] + sg * v[1], -sg * v[0] + cg * v[1], v[2])


def _spline(sea: SampledMotion) -> Spline:
    t = np.asarray(sea.times, dtype=float)
    return Spline(
        times=tuple(t.tolist()),
        values=tuple(tuple(v) for v in np.asarray(sea.values, dtype=float).tolist()),
        curvature=tuple(tuple(v) for v in np.asarray(sea.curvature, dtype=float).tolist()),
        uniform=bool(sea.uniform),
        knots_per_s=(t.size - 1) / float(t[-1] - t[0]),
    )


def numpy_args(params, *, smooth_law: bool = False) -> NumpyArgs:
    """The constants `vector_field` needs, from an `mtaps_jax.Params`, as Python floats.

    Setup, not the hot path: the geometry of docs/model.md section 2 (hoist outlet D,
    the four tagline outlets), the crane origin and the operators' hands in crane axes
    (section 1), the tension band (Eq. 25) and the sea: its sinusoids (section 1,
    `ShipMotion`) or a sampled record's spline (`SampledMotion`). Only the elastic
    joint and the rigid clamp are both modelled (`rigid_vector_field`). The smooth control law is
    opt-in: with `smooth_law=False` (the speed benchmarks, which time the exact law)
    parameters with `params.smooth` are refused; with `smooth_law=True` the law
    follows `params.smooth`.
    """
    if params.smooth and not smooth_law:
        raise ValueError(
            "numpy_args: the speed baseline uses the exact control law (smooth=False); "
            "pass smooth_law=True for the smooth one")
    if not isinstance(params.sea, (ShipMotion, SampledMotion)):
        raise TypeError(
            f"numpy_args: only ShipMotion and SampledMotion seas are supported, got {type(params.sea).__name__}")
    p = jax.device_get(params)  # every leaf as a NumPy array, in one transfer
    c, b, tl, op = p.crane, p.bodies, p.taglines, p.operators
    crane = {k: _f(getattr(c, k)) for k in (
        "L_OD", "L_OE", "L_EF", "L_OH", "L_HM", "L_MN", "L_OK", "beta1", "beta2", "luff", "slew")}
    D, outlets = _geometry(crane)
    cg, sg = math.cos(crane["slew"]), math.sin(crane["slew"])
    base = _vec(c.base_offset)
    origin = _ship_to_crane_axes(cg, sg, base)
    hands = tuple(
        _ship_to_crane_axes(cg, sg, tuple(h - o for h, o in zip(_vec(hand), base)))
        for hand in (op.hand_in, op.hand_out)
    )
    m1, m2, L1, L2, length = (_f(b.m1), _f(b.m2), _f(b.L1), _f(b.L2), _f(b.sbp_length))
    inertia = m2 * length * length / 12.0
    ell = L2 + 0.5 * length - _f(params.operators.attach_from_tip)
    g = _f(p.g)
    pre, thr = np.asarray(tl.pretension, dtype=float), np.asarray(tl.threshold, dtype=float)
    sea, spline = [], None
    if isinstance(p.sea, SampledMotion):
        spline = _spline(p.sea)
    else:
        amp, per, pha = (np.asarray(x, dtype=float)
                         for x in (p.sea.amplitude, p.sea.period, p.sea.phase))
        for axis in range(3):
            comps = []
            for A, T, ph in zip(amp[axis], per[axis], pha[axis]):
                if A != 0.0:
                    w = 2.0 * math.pi / float(T)
                    comps.append((float(A), w, float(ph), float(A) * w, float(A) * w * w))
            sea.append(tuple(comps))
    return NumpyArgs(
        m1=m1, m2=m2, L1=L1, L2=L2, ell=ell, inertia=inertia,
        joint_stiffness=_f(b.joint_stiffness), joint_damping=_f(b.joint_damping),
        cable_damping=_f(b.cable_damping),
        d1=(m1 + m2) * L1 * L1, d2=m2 * L2 * L2 + inertia, c12=m2 * L1 * L2,
        D=D, origin=origin, outlets=outlets, hands=hands, slew_cos=cg, slew_sin=sg,
        tl_on=_f(tl.enabled), K=_f(tl.K), B=_f(tl.B), feedforward=_f(tl.feedforward),
        lo=tuple(float(v) for v in pre - thr), hi=tuple(float(v) for v in pre + thr),
        op_on=_f(op.enabled), gain_in=_f(op.Ki) * m2 * g, gain_out=_f(op.Ko) * m2 * g,
        taut_in=_f(op.taut_in), taut_out=_f(op.taut_out), safe_force=_f(op.safe_force),
        sea=tuple(sea), g=g, spline=spline,
        roll_axis_z=_f(c.roll_axis_z), pitch_axis_z=_f(c.pitch_axis_z),
        smooth=bool(params.smooth), sharpness=_f(p.sharpness), rigid=bool(params.rigid_clamp),
    )


def _sinusoids(comps, t):
    """x, x', x'' of a sum of sinusoids A sin(w t + phase) (section 1, `ShipMotion`)."""
    x = xd = xdd = 0.0
    for A, w, ph, Aw, Aw2 in comps:
        arg = w * t + ph
        s = math.sin(arg)
        x += A * s
        xd += Aw * math.cos(arg)
        xdd -= Aw2 * s
    return x, xd, xdd


def _spline_motion(s: Spline, t):
    """Roll, pitch (x, x', x'') and heave'' of a sampled record at t: the natural cubic
    spline of `mtaps_jax.SampledMotion.motion`, held at its end values (zero rates)
    outside the record."""
    t = float(t)  # solve_ivp passes a NumPy scalar: Python floats are twice as fast here
    ts = s.times
    n = len(ts)
    inside = ts[0] <= t <= ts[-1]
    t = min(max(t, ts[0]), ts[-1])
    if s.uniform:
        k = math.floor((t - ts[0]) * s.knots_per_s)
    else:
        k = bisect.bisect_right(ts, t) - 1
    i = min(max(k, 0), n - 2)
    t0, t1 = ts[i], ts[i + 1]
    h = t1 - t0
    a, b = t1 - t, t - t0
    out = []
    for y, M in zip(s.values, s.curvature):
        y0, y1, M0, M1 = y[i], y[i + 1], M[i], M[i + 1]
        c0 = y0 / h - M0 * h / 6.0
        c1 = y1 / h - M1 * h / 6.0
        x = (M0 * a**3 + M1 * b**3) / (6.0 * h) + c0 * a + c1 * b
        if inside:
            out.append((x, (-M0 * a * a + M1 * b * b) / (2.0 * h) - c0 + c1, (M0 * a + M1 * b) / h))
        else:
            out.append((x, 0.0, 0.0))
    return out


def _softplus_ramp(x: float, width: float) -> float:
    """width * log(1 + exp(x / width)), the smooth max(x, 0) (`mtaps_jax.model.control.ramp`),
    in the overflow-free form max(z, 0) + log1p(exp(-|z|))."""
    z = x / width
    return width * (max(z, 0.0) + math.log1p(math.exp(-abs(z))))


def _line_tension(lo: float, hi: float, demand: float, cosine: float, smooth: bool,
                  width: float) -> float:
    """A line's applied tension (section 5, steps 2 and 3): its minimum `lo` plus the
    demand over the direction cosine (the raise fades to zero below
    MIN_DIRECTION_COSINE and on the wrong side), capped at `hi`, clipped to [lo, hi].
    The smooth law replaces the ramp and the cap by softplus forms of width `width`."""
    gate = min(max(cosine / MIN_DIRECTION_COSINE, 0.0), 1.0)
    if smooth:
        cmd = lo + gate * _softplus_ramp(demand, width) / max(cosine, MIN_DIRECTION_COSINE)
        capped = hi - _softplus_ramp(hi - cmd, width)
    else:
        raised = gate * demand / max(cosine, MIN_DIRECTION_COSINE) if demand > 0.0 and cosine > 0.0 else 0.0
        capped = min(lo + raised, hi)
    return min(max(capped, lo), hi)


def _operator_pull(taut: float, demand: float, safe: float, smooth: bool, width: float) -> float:
    """An operator's pull (Eq. 26): the taut force plus the demand's ramp, capped at
    the safe force and clipped to [0, safe] (softplus ramp and cap when smooth)."""
    if smooth:
        cmd = taut + _softplus_ramp(demand, width)
        capped = safe - _softplus_ramp(safe - cmd, width)
    else:
        capped = min(taut + max(demand, 0.0), safe)
    return min(max(capped, 0.0), safe)


def _tagline_tensions(a: NumpyArgs, P1x, P1y, P1z, th1, ps1, w1, v1r):
    """The four applied line tensions (F, N, S, K) and unit directions from P1 to the
    outlets (section 5, "MTAPS tension law"; Eqs. 12, 24, 25)."""
    (oFx, oFy, oFz), (oNx, oNy, oNz), (oSx, oSy, oSz), (oKx, oKy, oKz) = a.outlets
    rx, ry, rz = oFx - P1x, oFy - P1y, oFz - P1z
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    dF = (rx / n, ry / n, rz / n)
    rx, ry, rz = oNx - P1x, oNy - P1y, oNz - P1z
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    dN = (rx / n, ry / n, rz / n)
    rx, ry, rz = oSx - P1x, oSy - P1y, oSz - P1z
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    dS = (rx / n, ry / n, rz / n)
    rx, ry, rz = oKx - P1x, oKy - P1y, oKz - P1z
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    dK = (rx / n, ry / n, rz / n)
    loF, loN, loS, loK = a.lo
    hiF, hiN, hiS, hiK = a.hi
    # Demanded force -u along the theta axis (+x2) and the psi axis (-y2).
    u_th = a.K * th1 + a.B * w1
    u_ps = a.K * ps1 + a.B * v1r
    if a.feedforward != 0.0:
        u_th += a.feedforward * (loF * dF[0] + loN * dN[0] + loS * dS[0] + loK * dK[0])
        u_ps -= a.feedforward * (loF * dF[1] + loN * dN[1] + loS * dS[1] + loK * dK[1])
    # F pulls toward +x2, K toward -x2, N toward -y2, S toward +y2.
    sm, wd = a.smooth, a.sharpness
    TF = _line_tension(loF, hiF, -u_th, dF[0], sm, wd)
    TK = _line_tension(loK, hiK, u_th, -dK[0], sm, wd)
    TN = _line_tension(loN, hiN, -u_ps, -dN[1], sm, wd)
    TS = _line_tension(loS, hiS, u_ps, dS[1], sm, wd)
    on = a.tl_on
    return (on * TF, on * TN, on * TS, on * TK), (dF, dN, dS, dK)


def tensions(y, a: NumpyArgs) -> np.ndarray:
    """(n, 4) applied line tensions (F, N, S, K) in N at states y (n, 8): the
    `tension` of `mtaps_jax.simulate`'s trajectory (zero when detached)."""
    out = np.zeros((len(y), 4))
    if a.tl_on == 0.0:
        return out
    Dx, Dy, Dz = a.D
    L1 = a.L1
    for k, (th1, ps1, _, _, w1, v1r, _, _) in enumerate(np.asarray(y, dtype=float).tolist()):
        cp1 = math.cos(ps1)
        P1 = (Dx + L1 * cp1 * math.sin(th1), Dy - L1 * math.sin(ps1), Dz - L1 * cp1 * math.cos(th1))
        out[k] = _tagline_tensions(a, *P1, th1, ps1, w1, v1r)[0]
    return out


def vector_field(t, y, a: NumpyArgs):
    """dy/dt for y = (theta1, psi1, theta2, psi2, their rates): docs/model.md section 4.

    The same equations as `mtaps_jax.model.dynamics.evaluate` (with `a.rigid`, the rigid
    clamp's projection onto the shared angles, for y with theta2 = theta1, psi2 = psi1;
    `rigid_vector_field` integrates its four states; and the control law `a.smooth`
    selects): Kane's equations of three "particles" (ASPD, the SBP's centre
    of mass, the SBP's rotation) in the crane frame's effective gravity (section 4,
    "Kane's equations in the moving frame"), the tagline and operator forces of
    section 5, the joint and cable damping, and the mass matrix solved by its Schur
    complement.
    """
    (m1, m2, L1, L2, ell, I, kj, cj, cc, d1, d2, c12, Dp, origin, outlets, hands,
     cg, sg, tl_on, Kg, Bg, ff, lo, hi, op_on, gain_in, gain_out, taut_in, taut_out,
     safe, sea, g, zr, zp, spline, smooth, width, rigid) = a
    th1, ps1, th2, ps2, w1, v1r, w2, v2r = y.tolist()  # angles, then rates

    # Ship motion and the crane frame's rates (section 1, "Angular velocity").
    if spline is None:
        ra, rad, radd = _sinusoids(sea[0], t)
        pa, pad, padd = _sinusoids(sea[1], t)
        _, _, hdd = _sinusoids(sea[2], t)
    else:
        (ra, rad, radd), (pa, pad, padd), (_, _, hdd) = _spline_motion(spline, t)
    ca, sa, cb, sb = math.cos(ra), math.sin(ra), math.cos(pa), math.sin(pa)
    wsx, wsy, wsz = rad * cb, pad, rad * sb
    asx = radd * cb - rad * pad * sb
    asy = padd
    asz = radd * sb + rad * pad * cb
    usx, usy, usz = -sb * ca, sa, cb * ca
    wx, wy, wz = cg * wsx + sg * wsy, -sg * wsx + cg * wsy, wsz
    ax, ay, az = cg * asx + sg * asy, -sg * asx + cg * asy, asz
    ux, uy, uz = cg * usx + sg * usy, -sg * usx + cg * usy, usz
    ww = wx * wx + wy * wy + wz * wz

    # Directions e(theta, psi) and partials (section 3), velocity-product parts (section 4).
    ct1, st1, cp1, sp1 = math.cos(th1), math.sin(th1), math.cos(ps1), math.sin(ps1)
    ct2, st2, cp2, sp2 = math.cos(th2), math.sin(th2), math.cos(ps2), math.sin(ps2)
    e1x, e1y, e1z = cp1 * st1, -sp1, -cp1 * ct1
    t1x, t1z = cp1 * ct1, cp1 * st1  # e1_theta (y component 0)
    p1x, p1y, p1z = -sp1 * st1, -cp1, sp1 * ct1  # e1_psi
    e2x, e2y, e2z = cp2 * st2, -sp2, -cp2 * ct2
    t2x, t2z = cp2 * ct2, cp2 * st2
    p2x, p2y, p2z = -sp2 * st2, -cp2, sp2 * ct2
    s1, b1 = w1 * w1 + v1r * v1r, 2.0 * w1 * v1r
    h1x = -cp1 * st1 * s1 - sp1 * ct1 * b1
    h1y = sp1 * v1r * v1r
    h1z = cp1 * ct1 * s1 - sp1 * st1 * b1
    s2, b2 = w2 * w2 + v2r * v2r, 2.0 * w2 * v2r
    h2x = -cp2 * st2 * s2 - sp2 * ct2 * b2
    h2y = sp2 * v2r * v2r
    h2z = cp2 * ct2 * s2 - sp2 * st2 * b2
    de1x, de1y, de1z = t1x * w1 + p1x * v1r, p1y * v1r, t1z * w1 + p1z * v1r
    de2x, de2y, de2z = t2x * w2 + p2x * v2r, p2y * v2r, t2z * w2 + p2z * v2r

    # Positions and velocities in the crane frame.
    P1x, P1y, P1z = Dp[0] + L1 * e1x, Dp[1] + L1 * e1y, Dp[2] + L1 * e1z
    tipx, tipy, tipz = P1x + ell * e2x, P1y + ell * e2y, P1z + ell * e2z
    V1x, V1y, V1z = L1 * de1x, L1 * de1y, L1 * de1z
    V2x, V2y, V2z = V1x + L2 * de2x, V1y + L2 * de2y, V1z + L2 * de2z
    ox, oy, oz = origin

    # O1's acceleration from turning about the offset axes (section 1): the second
    # derivative of o - h e_z = [-zp sin b, (zp cos b - k) sin a, (k - zp cos b) cos a],
    # k = zp - zr, written out by hand, then taken to crane axes.
    if zr != 0.0 or zp != 0.0:
        k = zp - zr
        f, gk = zp * cb - k, k - zp * cb
        bb, ab2 = pad * pad, 2.0 * zp * sb * pad * rad
        oxx = -zp * (cb * padd - sb * bb)
        oyy = -zp * cb * bb * sa - zp * sb * padd * sa - ab2 * ca + f * (ca * radd - sa * rad * rad)
        ozz = zp * cb * bb * ca + zp * sb * padd * ca - ab2 * sa - gk * (sa * radd + ca * rad * rad)
        q1, q2 = ca * oyy + sa * ozz, -sa * oyy + ca * ozz
        psx, psy, psz = cb * oxx - sb * q2, q1, sb * oxx + cb * q2
        pvx, pvy, pvz = cg * psx + sg * psy, -sg * psx + cg * psy, psz
    else:
        pvx = pvy = pvz = 0.0

    # Effective gravity: -(g + h'') up - a_O1 - alpha x P - omega x (omega x P) - 2 omega x v,
    # with omega x (omega x P) = omega (omega . P) - P |omega|^2.
    gh = -(g + hdd)
    Rx, Ry, Rz = ox + P1x, oy + P1y, oz + P1z
    wr = wx * Rx + wy * Ry + wz * Rz
    g1x = gh * ux - pvx - (ay * Rz - az * Ry) - wx * wr + Rx * ww - 2.0 * (wy * V1z - wz * V1y)
    g1y = gh * uy - pvy - (az * Rx - ax * Rz) - wy * wr + Ry * ww - 2.0 * (wz * V1x - wx * V1z)
    g1z = gh * uz - pvz - (ax * Ry - ay * Rx) - wz * wr + Rz * ww - 2.0 * (wx * V1y - wy * V1x)
    Rx, Ry, Rz = Rx + L2 * e2x, Ry + L2 * e2y, Rz + L2 * e2z
    wr = wx * Rx + wy * Ry + wz * Rz
    g2x = gh * ux - pvx - (ay * Rz - az * Ry) - wx * wr + Rx * ww - 2.0 * (wy * V2z - wz * V2y)
    g2y = gh * uy - pvy - (az * Rx - ax * Rz) - wy * wr + Ry * ww - 2.0 * (wz * V2x - wx * V2z)
    g2z = gh * uz - pvz - (ax * Ry - ay * Rx) - wz * wr + Rz * ww - 2.0 * (wx * V2y - wy * V2x)
    wr = wx * e2x + wy * e2y + wz * e2z  # the rotation "particle": no gravity, no offset
    gux = -(ay * e2z - az * e2y) - wx * wr + e2x * ww - 2.0 * (wy * de2z - wz * de2y)
    guy = -(az * e2x - ax * e2z) - wy * wr + e2y * ww - 2.0 * (wz * de2x - wx * de2z)
    guz = -(ax * e2y - ay * e2x) - wz * wr + e2z * ww - 2.0 * (wx * de2y - wy * de2x)

    # Taglines on P1 (section 5, "MTAPS tension law"; Eqs. 12, 24, 25).
    Flx = Fly = Flz = 0.0
    if tl_on != 0.0:
        (TF, TN, TS, TK), (dF, dN, dS, dK) = _tagline_tensions(a, P1x, P1y, P1z, th1, ps1, w1, v1r)
        Flx = TF * dF[0] + TN * dN[0] + TS * dS[0] + TK * dK[0]
        Fly = TF * dF[1] + TN * dN[1] + TS * dS[1] + TK * dK[1]
        Flz = TF * dF[2] + TN * dN[2] + TS * dS[2] + TK * dK[2]

    # Operators on the SBP's tip (section 5, "Operators"; Eq. 26), capped at the safe force.
    Fox = Foy = Foz = 0.0
    if op_on != 0.0:
        (hix, hiy, hiz), (hox, hoy, hoz) = hands
        rx, ry, rz = hix - tipx, hiy - tipy, hiz - tipz
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        Fi = _operator_pull(taut_in, -gain_in * w2, safe, smooth, width) / n
        rx2, ry2, rz2 = hox - tipx, hoy - tipy, hoz - tipz
        n = math.sqrt(rx2 * rx2 + ry2 * ry2 + rz2 * rz2)
        Fo = _operator_pull(taut_out, -gain_out * v2r, safe, smooth, width) / n
        Fox = op_on * (Fi * rx + Fo * rx2)
        Foy = op_on * (Fi * ry + Fo * ry2)
        Foz = op_on * (Fi * rz + Fo * rz2)

    # Generalised forces (section 4, "In code"): S1 on the cable's angles, S2 on the rod's.
    f2x = m2 * (g2x - L1 * h1x - L2 * h2x)
    f2y = m2 * (g2y - L1 * h1y - L2 * h2y)
    f2z = m2 * (g2z - L1 * h1z - L2 * h2z)
    S1x = Flx + m1 * (g1x - L1 * h1x) + f2x + Fox
    S1y = Fly + m1 * (g1y - L1 * h1y) + f2y + Foy
    S1z = Flz + m1 * (g1z - L1 * h1z) + f2z + Foz
    S2x = L2 * f2x + ell * Fox + I * (gux - h2x)
    S2y = L2 * f2y + ell * Foy + I * (guy - h2y)
    S2z = L2 * f2z + ell * Foz + I * (guz - h2z)
    tau_t = kj * (th2 - th1) + cj * (w2 - w1)
    tau_p = kj * (ps2 - ps1) + cj * (v2r - v1r)
    c1sq, c2sq = cp1 * cp1, cp2 * cp2
    Q1t = L1 * (t1x * S1x + t1z * S1z) + tau_t - cc * c1sq * w1
    Q1p = L1 * (p1x * S1x + p1y * S1y + p1z * S1z) + tau_p - cc * v1r
    Q2t = t2x * S2x + t2z * S2z - tau_t
    Q2p = p2x * S2x + p2y * S2y + p2z * S2z - tau_p

    # Mass matrix [[D1, C], [C^T, D2]] and its Schur-complement solve (section 4).
    D1a, D1b = d1 * c1sq, d1
    D2a, D2b = d2 * c2sq, d2
    C00 = c12 * (t1x * t2x + t1z * t2z)
    C01 = c12 * (t1x * p2x + t1z * p2z)
    C10 = c12 * (p1x * t2x + p1z * t2z)
    C11 = c12 * (p1x * p2x + p1y * p2y + p1z * p2z)
    if rigid:  # M_r = T^T M T, Q_r = T^T Q on q = (a, b, a, b)
        A00, A01 = D1a + D2a + 2.0 * C00, C01 + C10
        A11 = D1b + D2b + 2.0 * C11
        r0, r1 = Q1t + Q2t, Q1p + Q2p
        det = A00 * A11 - A01 * A01
        at, ap = (A11 * r0 - A01 * r1) / det, (A00 * r1 - A01 * r0) / det
        return np.array([w1, v1r, w1, v1r, at, ap, at, ap])
    X00, X01 = C00 / D1a, C10 / D1b  # C^T D1^-1
    X10, X11 = C01 / D1a, C11 / D1b
    A00 = D2a - (X00 * C00 + X01 * C10)
    A01 = -(X00 * C01 + X01 * C11)
    A10 = -(X10 * C00 + X11 * C10)
    A11 = D2b - (X10 * C01 + X11 * C11)
    r0 = Q2t - (X00 * Q1t + X01 * Q1p)
    r1 = Q2p - (X10 * Q1t + X11 * Q1p)
    det = A00 * A11 - A01 * A10
    qdd2t = (A11 * r0 - A01 * r1) / det
    qdd2p = (A00 * r1 - A10 * r0) / det
    qdd1t = (Q1t - C00 * qdd2t - C01 * qdd2p) / D1a
    qdd1p = (Q1p - C10 * qdd2t - C11 * qdd2p) / D1b
    return np.array([w1, v1r, w2, v2r, qdd1t, qdd1p, qdd2t, qdd2p])


def rigid_vector_field(t, z, a: NumpyArgs):
    """dz/dt for the rigid clamp's state z = (theta, psi, their rates)."""
    th, ps, w, v = z.tolist()
    dy = vector_field(t, np.array([th, ps, th, ps, w, v, w, v]), a)
    return np.array([dy[0], dy[1], dy[4], dy[5]])


class ScipyRun(NamedTuple):
    y: np.ndarray  # (n, 8) states at ts
    nfev: int  # right-hand-side evaluations
    status: int  # solve_ivp's status (0: reached the end)


def simulate_scipy(params, ts, y0=None, method: str = "DOP853", rtol: float = 1e-6,
                   atol: float = 1e-8, args: NumpyArgs | None = None) -> ScipyRun:
    """Integrate `vector_field` with `scipy.integrate.solve_ivp` and sample it at `ts`.

    The counterpart of `mtaps_jax.simulate` (same model, docs/model.md section 4,
    control law of section 5: the exact one unless `args` was built with
    `numpy_args(..., smooth_law=True)`): states at `ts` (t_eval, from the solver's
    dense output), from `y0` (default at rest). `args` skips the setup
    (`numpy_args(params)`) for repeated runs. Raises RuntimeError if the solver fails.
    """
    a = numpy_args(params) if args is None else args
    ts = np.asarray(ts, dtype=float)
    y0 = np.zeros(8) if y0 is None else np.asarray(y0, dtype=float)
    rhs, z0 = (rigid_vector_field, y0[[0, 1, 4, 5]]) if a.rigid else (vector_field, y0)
    sol = solve_ivp(rhs, (ts[0], ts[-1]), z0, method=method, t_eval=ts,
                    rtol=rtol, atol=atol, args=(a,))
    if sol.status != 0:
        raise RuntimeError(f"solve_ivp ({method}) failed: {sol.message}")
    y = sol.y.T[:, [0, 1, 0, 1, 2, 3, 2, 3]] if a.rigid else sol.y.T
    return ScipyRun(y, int(sol.nfev), int(sol.status))


def sway_loss(y) -> float:
    """Mean of q^2 over the saved samples and the four angles, rad^2."""
    q = np.asarray(y)[:, :4]
    return float(np.mean(q * q))


class FDGradient(NamedTuple):
    grad: dict  # name -> d loss / d parameter (SI units)
    loss: float  # loss at the nominal parameters
    steps: dict  # name -> central-difference half-step used (SI units)
    nfev: int  # right-hand-side evaluations over all solves
    seconds: float  # wall time of all solves and setups


def finite_difference_gradient(params, names: Sequence[str], ts, y0=None, method: str = "DOP853",
                               rtol: float = 1e-6, atol: float = 1e-8,
                               rel_step: float = 1e-3, abs_step: float = 1e-6) -> FDGradient:
    """Central finite-difference gradient of `sway_loss` of `simulate_scipy`.

    The baseline for the gradient of a sway loss through the model of docs/model.md
    section 4. For each name of `mtaps_jax.PARAMETERS` (SI units: radians for angles,
    `set_param(..., edge_units=False)`), the loss is evaluated at value +- h with
    h = rel_step * |value|, or abs_step for a zero value: 2 solves per parameter plus
    one at the nominal point. With solver tolerance tol, the error is about
    tol / h + h^2; the default relative step suits rtol 1e-6.
    """
    t0 = time.perf_counter()
    base = simulate_scipy(params, ts, y0, method, rtol, atol)
    nfev = base.nfev
    grad, steps = {}, {}
    for name in names:
        # "F_s" and "delta" set all four lines (set_param); take line F's as the value.
        spec = mtaps_jax.PARAMETERS.get(f"{name}_F" if name in ("F_s", "delta") else name)
        if spec is None:
            raise mtaps_jax.ParameterError(f"unknown parameter {name!r}")
        x = float(spec.get(params))
        h = rel_step * abs(x) if x != 0.0 else abs_step
        losses = []
        for sign in (1.0, -1.0):
            p = mtaps_jax.set_param(params, name, x + sign * h, edge_units=False)
            run = simulate_scipy(p, ts, y0, method, rtol, atol)
            nfev += run.nfev
            losses.append(sway_loss(run.y))
        grad[name] = (losses[0] - losses[1]) / (2.0 * h)
        steps[name] = h
    return FDGradient(grad, sway_loss(base.y), steps, nfev, time.perf_counter() - t0)
