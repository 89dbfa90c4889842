"""Equations of motion of the ASPD-SBP double pendulum on the moving crane
(derivation in docs/model.md; they replace the paper's incomplete Eqs. 14 to 23).

Generalised coordinates q = (theta1, psi1, theta2, psi2), state y = (q, q_dot).
The system is three "particles" seen from the crane frame:

- the ASPD, mass m1 at p1 = D + L1 e1;
- the SBP's centre of mass, mass m2 at p2 = p1 + L2 e2;
- the SBP's rotation, "mass" I = m2 l^2 / 12 at the unit vector e2 (a slender rod's
  rotational kinetic energy is I |d(e2)/dt|^2 / 2), which feels no gravity and no
  translation of the frame.

Kane's equations in the rotating, accelerating crane frame give, with J_k = dp_k/dq,

    M(q) q_ddot = sum_k J_k^T [F_k + mu_k (g_eff(P_k, v_k) - h_k)] + Q_joint + Q_cable

with M = sum_k mu_k J_k^T J_k, h_k the velocity-product part of p_k's acceleration,
and the frame's effective gravity at crane position P (measured from the ship's
reference point O1) moving with velocity v,

    g_eff = -(g + heave'') up - a_O1 - alpha x P - omega x (omega x P) - 2 omega x v,

a_O1 the acceleration of O1 from turning about roll and pitch axes that do not pass
through it (`FrameMotion.pivot_acc`, zero for the paper's single rotation centre).

M is block diagonal but for the ASPD-SBP coupling C: two diagonal 2x2 blocks
(e_theta and e_psi are orthogonal), solved in closed form by a Schur complement.

With `Params.rigid_clamp`, the SBP is clamped rigidly to the cable (theta2 = theta1,
psi2 = psi1): the same terms projected onto the two shared angles, the limit of an
infinitely stiff joint without its stiff dynamics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import vec as vec
from .control import line_force, operator_components, tagline_targets, winch
from .kinematics import direction, frame_motion, hoist_outlet, ship_to_crane, tagline_outlets


class Fixed(NamedTuple):
    """Per-simulation constants derived from the parameters, computed once per solve."""

    D: jnp.ndarray  # (3,) m, hoist outlet, crane frame
    outlets: jnp.ndarray  # (4, 3) m, tagline outlets F, N, S, K, crane frame
    origin: jnp.ndarray  # (3,) m, O2 from the ship's reference point O1, crane axes
    hands: jnp.ndarray  # (2, 3) m, operators' hands, crane frame


def fixed(params) -> Fixed:
    c = params.crane
    hands = jnp.stack(
        [ship_to_crane(c, params.operators.hand_in), ship_to_crane(c, params.operators.hand_out)]
    )
    origin = -ship_to_crane(c, jnp.zeros_like(c.base_offset))  # R_z^T base_offset
    return Fixed(hoist_outlet(c), tagline_outlets(c), origin, hands)


class Evaluation(NamedTuple):
    """Everything the model computes at one (t, y)."""

    qdd: jnp.ndarray  # (4,) rad/s^2
    tension_cmd: jnp.ndarray  # (4,) N
    tension: jnp.ndarray  # (4,) N
    operator_cmd: jnp.ndarray  # (2,) N
    operator: jnp.ndarray  # (2,) N
    aspd: jnp.ndarray  # (3,) m, P1, crane frame
    tip: jnp.ndarray  # (3,) m, SBP's lower tip, crane frame
    ship: jnp.ndarray  # (3,) roll rad, pitch rad, heave m
    cable_tension: jnp.ndarray  # () N, hoist cable (positive: taut)
    tension_rate: jnp.ndarray  # (4,) N/s, the winches' rates (zero without winch states)


def _solve2(a00, a01, a10, a11, r0, r1):
    """Solve the 2x2 system [[a00, a01], [a10, a11]] x = r in closed form."""
    det = a00 * a11 - a01 * a10
    return (a11 * r0 - a01 * r1) / det, (a00 * r1 - a10 * r0) / det


WINCH_STATES = 4
"""The state's entries beyond (q, q_dot) when the winches lag: each line's applied
tension (F, N, S, K), N."""


def evaluate(t, y, params, fx: Fixed) -> Evaluation:
    """Accelerations, forces and positions at time t and state y.

    `y` is (q, q_dot), 8 entries, with an ideal winch; or (q, q_dot, T), 12 entries,
    with the lines' applied tensions T as the winches' state (`Params.winch_lag`,
    `model.control.winch`).

    Works on scalar components throughout (`model.vec`), so that the whole right-hand side
    is elementwise arithmetic that XLA fuses; the arrays of `Evaluation` are
    assembled at the end.
    """
    b = params.bodies
    q = [y[i] for i in range(4)]
    qd = [y[4 + i] for i in range(4)]
    e1, e1t, e1p, e1dd = direction(q[0], q[1])
    e2, e2t, e2p, e2dd = direction(q[2], q[3])
    L1, L2, I = b.L1, b.L2, b.inertia
    ell = b.tip_distance  # P1 to the lower tip
    la = ell - params.operators.attach_from_tip  # P1 to the hand lines' attachment

    # Kinematics in the crane frame (Eq. 2).
    de1 = vec.add(vec.scale(qd[0], e1t), vec.scale(qd[1], e1p))
    de2 = vec.add(vec.scale(qd[2], e2t), vec.scale(qd[3], e2p))
    h1, h2 = e1dd(qd[0], qd[1]), e2dd(qd[2], qd[3])
    p1 = vec.add(vec.of(fx.D), vec.scale(L1, e1))
    p2 = vec.add(p1, vec.scale(L2, e2))
    tip = vec.add(p1, vec.scale(ell, e2))
    attach = vec.add(p1, vec.scale(la, e2))
    v1 = vec.scale(L1, de1)
    v2 = vec.add(v1, vec.scale(L2, de2))

    # Frame motion and effective gravity (docs/model.md, section 4, Kane's equations).
    fm = frame_motion(params.sea, params.crane, t)
    w, al = fm.omega, fm.alpha
    origin = vec.of(fx.origin)

    def inertial(P, v):
        return vec.scale(
            -1.0, vec.total([vec.cross(al, P), vec.cross(w, vec.cross(w, P)), vec.scale(2.0, vec.cross(w, v))])
        )

    grav = vec.sub(vec.scale(-(params.g + fm.heave_acc), fm.up), fm.pivot_acc)
    g1 = vec.add(grav, inertial(vec.add(origin, p1), v1))
    g2 = vec.add(grav, inertial(vec.add(origin, p2), v2))
    gu = inertial(e2, de2)

    # External forces: taglines on P1 (Eqs. 12, 24, 25), operators on the tip (Eq. 26).
    outlets = [vec.of(fx.outlets[i]) for i in range(4)]
    hands = [vec.of(fx.hands[j]) for j in range(2)]
    t_cmd, t_app, dirs = tagline_targets(params.taglines, outlets, p1, q, qd, params.smooth, params.sharpness)
    if y.shape[0] == 8 + WINCH_STATES:
        t_app, t_rate = winch(params.taglines, t_app, [y[8 + i] for i in range(4)], params.smooth)
    else:
        t_rate = [jnp.zeros_like(y[0])] * 4
    f_lines = line_force(t_app, dirs)
    o_cmd, o_app, _, f_tip = operator_components(
        params.operators, hands, attach, qd, b.m2, params.g, params.smooth, params.sharpness
    )

    # Generalised forces: S1 is what the cable angle feels, S2 the rod's angles.
    L1h1 = vec.scale(L1, h1)
    f1 = vec.add(f_lines, vec.scale(b.m1, vec.sub(g1, L1h1)))
    f2 = vec.scale(b.m2, vec.sub(vec.sub(g2, L1h1), vec.scale(L2, h2)))
    fu = vec.scale(I, vec.sub(gu, h2))
    S1 = vec.total([f1, f2, f_tip])
    S2 = vec.total([vec.scale(L2, f2), vec.scale(la, f_tip), fu])
    tau_t = b.joint_stiffness * (q[2] - q[0]) + b.joint_damping * (qd[2] - qd[0])
    tau_p = b.joint_stiffness * (q[3] - q[1]) + b.joint_damping * (qd[3] - qd[1])
    cp1 = jnp.cos(q[1])
    cp2 = jnp.cos(q[3])
    Q1t = L1 * vec.dot(e1t, S1) + tau_t - b.cable_damping * cp1 * cp1 * qd[0]
    Q1p = L1 * vec.dot(e1p, S1) + tau_p - b.cable_damping * qd[1]
    Q2t = vec.dot(e2t, S2) - tau_t
    Q2p = vec.dot(e2p, S2) - tau_p

    # Mass matrix [[D1, C], [C^T, D2]], D1 and D2 diagonal (docs/model.md, section 4).
    d1 = (b.m1 + b.m2) * L1 * L1
    d2 = b.m2 * L2 * L2 + I
    D1t, D1p = d1 * cp1 * cp1, d1
    D2t, D2p = d2 * cp2 * cp2, d2
    c = b.m2 * L1 * L2
    Ctt, Ctp = c * vec.dot(e1t, e2t), c * vec.dot(e1t, e2p)
    Cpt, Cpp = c * vec.dot(e1p, e2t), c * vec.dot(e1p, e2p)
    if params.rigid_clamp:
        # q = (a, b, a, b): project onto the two shared angles, M_r = T^T M T, Q_r = T^T Q.
        a_t, a_p = _solve2(D1t + D2t + 2 * Ctt, Ctp + Cpt, Cpt + Ctp, D1p + D2p + 2 * Cpp, Q1t + Q2t, Q1p + Q2p)
        qdd = (a_t, a_p, a_t, a_p)
    else:
        # Schur complement: S = D2 - C^T D1^-1 C, r = Q2 - C^T D1^-1 Q1.
        x_t, x_p = Q1t / D1t, Q1p / D1p
        q2t, q2p = _solve2(
            D2t - (Ctt * Ctt / D1t + Cpt * Cpt / D1p),
            -(Ctt * Ctp / D1t + Cpt * Cpp / D1p),
            -(Ctp * Ctt / D1t + Cpp * Cpt / D1p),
            D2p - (Ctp * Ctp / D1t + Cpp * Cpp / D1p),
            Q2t - (Ctt * x_t + Cpt * x_p),
            Q2p - (Ctp * x_t + Cpp * x_p),
        )
        qdd = ((Q1t - Ctt * q2t - Ctp * q2p) / D1t, (Q1p - Cpt * q2t - Cpp * q2p) / D1p, q2t, q2p)

    # Hoist cable tension: the axial part of the cable's pull on the whole pendulum,
    # T e1 = F_lines + F_ops + sum_k m_k (g_eff,k - p_k''), k = ASPD, SBP.
    a1 = vec.add(vec.scale(L1, vec.add(vec.scale(qdd[0], e1t), vec.scale(qdd[1], e1p))), L1h1)
    a2 = vec.add(a1, vec.scale(L2, vec.total([vec.scale(qdd[2], e2t), vec.scale(qdd[3], e2p), h2])))
    pull = vec.total([f_lines, f_tip, vec.scale(b.m1, vec.sub(g1, a1)), vec.scale(b.m2, vec.sub(g2, a2))])
    return Evaluation(
        jnp.stack(qdd), jnp.stack(t_cmd), jnp.stack(t_app), jnp.stack(o_cmd), jnp.stack(o_app),
        vec.array(p1), vec.array(tip), fm.ship, vec.dot(e1, pull), jnp.stack(t_rate),
    )


@jax.jit
def vector_field(t, y, args):
    """dy/dt = (q_dot, q_ddot), and the winches' rates when `y` carries their state
    (`evaluate`): the pure ODE right-hand side f(t, y, (params, fixed)).

    Jitted so that a solve holds the field as one call: JAX traces it once (diffrax
    calls it in three places) and builds its batched, JVP and transposed forms once,
    where every transformation of the solve worked through the inlined field's
    equations at each place and at each re-trace of the loops' bodies. XLA inlines
    the call again when it compiles, so the compiled program and its results are the
    same (bit for bit) and only tracing is shorter: a reverse-mode gradient's tracing
    fell from 13.9 to 6.3 s in fresh processes (docs/performance.md, "Tracing: the
    vector field once")."""
    params, fx = args
    ev = evaluate(t, y, params, fx)
    if y.shape[0] == 8 + WINCH_STATES:
        return jnp.concatenate([y[4:8], ev.qdd, ev.tension_rate])
    return jnp.concatenate([y[4:], ev.qdd])


def mass_matrix(q, params):
    """M(q), the 4x4 generalised mass matrix (kg m^2), for checks and analysis."""
    b = params.bodies
    _, e1t, e1p, _ = direction(q[0], q[1])
    _, e2t, e2p, _ = direction(q[2], q[3])
    e1t, e1p, e2t, e2p = (vec.array(v) for v in (e1t, e1p, e2t, e2p))
    J1 = b.L1 * jnp.stack([e1t, e1p, jnp.zeros(3), jnp.zeros(3)], axis=1)
    J2 = J1 + b.L2 * jnp.stack([jnp.zeros(3), jnp.zeros(3), e2t, e2p], axis=1)
    Ju = jnp.stack([jnp.zeros(3), jnp.zeros(3), e2t, e2p], axis=1)
    return b.m1 * J1.T @ J1 + b.m2 * J2.T @ J2 + b.inertia * Ju.T @ Ju


def energy(t, y, params, *, tagline_potential: bool = False):
    """Mechanical energy seen in the crane frame, J: kinetic + gravity + joint.

    Conserved when the ship is still, nothing dissipates and no line or operator pulls.
    With `tagline_potential=True`, adds sum_i T_i,min d_i, the potential of lines held
    at their minimum tension (a constant-magnitude pull toward a fixed outlet).
    """
    b = params.bodies
    fx = fixed(params)
    q, qd = y[:4], y[4:]
    e1 = vec.array(direction(q[0], q[1])[0])
    e2 = vec.array(direction(q[2], q[3])[0])
    p1 = fx.D + b.L1 * e1
    p2 = p1 + b.L2 * e2
    up = vec.array(frame_motion(params.sea, params.crane, t).up)
    kinetic = 0.5 * qd @ mass_matrix(q, params) @ qd
    gravity = params.g * up @ (b.m1 * (fx.origin + p1) + b.m2 * (fx.origin + p2))
    rel = q[2:] - q[:2]
    joint = 0.5 * b.joint_stiffness * rel @ rel
    total = kinetic + gravity + joint
    if tagline_potential:
        lo, _ = params.taglines.band
        dist = jnp.linalg.norm(fx.outlets - p1, axis=-1)
        total = total + params.taglines.enabled * lo @ dist
    return total
