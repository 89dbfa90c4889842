"""Frames and geometry (paper Eqs. 1 to 11).

Frames. Earth frame 0 (z up). Ship frame 1, rotated from the earth frame by
R_s = R_x(theta_1x) R_y(theta_1y) (roll, then pitch), with origin at the ship's
reference point O1, which heaves along the earth's z. Crane frame 2, with origin O2 at
the boom's foot, at `base_offset` = [Lx, Ly, Lz] in the ship frame, rotated by
R_z(theta_2z) (slew). A point at p in the crane frame is at

    r = o(roll, pitch, heave) + R_s (base_offset + R_z p)          (Eq. 11)

in the earth frame. The paper turns the ship about one centre, o = heave e_z. A ship
(or a motion platform) may roll and pitch about axes at different heights: roll about
an axis parallel to x1 through c_r = [0, 0, roll_axis_z], pitch about an axis
parallel to y1 (carried by the roll, a gimbal) through c_p = [0, 0, pitch_axis_z],

    r = heave e_z + c_r + R_x (c_p - c_r + R_y (p_ship - c_p)),

so o = heave e_z + c_r + R_x (c_p - c_r) - R_s c_p (`ship_origin`), which is heave e_z
when both axes pass through O1. x2 points along the boom's horizontal projection, z2
up, y2 to the left (so the right arm's outlet N is at y < 0).

Swing angles (Eq. 2, the consistent spherical form): the hoist cable's direction from
D to P1 and the SBP's axis from P1 to its tip are e(theta1, psi1) and e(theta2, psi2),

    e(theta, psi) = [cos psi sin theta, -sin psi, -cos psi cos theta],

so theta > 0 swings toward +x2 (in-plane) and psi > 0 toward -y2 (out-of-plane).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


def direction(theta, psi):
    """Unit vector e(theta, psi) and its partial derivatives (Eq. 2), as 3-tuples.

    **Returns:** `(e, e_theta, e_psi, e_dd)` where `e_dd(theta_dot, psi_dot)` gives the
    velocity-product part of the second time derivative of e,
    e_tt theta_dot^2 + 2 e_tp theta_dot psi_dot + e_pp psi_dot^2, with
    e_tt = [-cp st, 0, cp ct], e_tp = [-sp ct, 0, -sp st] and e_pp = -e.
    """
    ct, st, cp, sp = jnp.cos(theta), jnp.sin(theta), jnp.cos(psi), jnp.sin(psi)
    zero = jnp.zeros_like(theta)
    e = (cp * st, -sp, -cp * ct)
    e_t = (cp * ct, zero, cp * st)
    e_p = (-sp * st, -cp, sp * ct)

    def e_dd(thd, psd):
        a = thd * thd
        b = 2.0 * thd * psd
        c = psd * psd
        return (
            -cp * st * a - sp * ct * b - e[0] * c,
            -e[1] * c,
            cp * ct * a - sp * st * b - e[2] * c,
        )

    return e, e_t, e_p, e_dd


def hoist_outlet(crane):
    """D, the hoist cable's outlet on the boom, crane frame (Eq. 3), m."""
    cl, sl = jnp.cos(crane.luff), jnp.sin(crane.luff)
    return crane.L_OD * jnp.stack([cl, jnp.zeros_like(cl), sl])


def tagline_outlets(crane):
    """Outlets of the lines (F, N, S, K), crane frame (Eqs. 4 to 7), m, shape (4, 3).

    F (Eq. 5): the front arm leaves the boom at E and points beta1 below the horizontal.
    N (Eq. 6): the right arm runs L_HM along -y from H on the boom, then L_MN at beta2.
    S: the mirror image of N in the boom's vertical plane (y -> -y). Eq. 7 as printed
    also flips the sign of the z term, which would break the symmetry the text states;
    we follow Eq. 6 for both arms (docs/model.md).
    K (Eq. 4): on the boom at L_OK from O2.
    """
    cl, sl = jnp.cos(crane.luff), jnp.sin(crane.luff)
    zero = jnp.zeros_like(cl)
    F = jnp.stack(
        [
            crane.L_OE * cl + crane.L_EF * jnp.cos(crane.beta1),
            zero,
            crane.L_OE * sl - crane.L_EF * jnp.sin(crane.beta1),
        ]
    )
    sb2, cb2 = jnp.sin(crane.beta2), jnp.cos(crane.beta2)
    x_n = crane.L_OH * cl + crane.L_MN * sb2 * cl
    y_n = crane.L_HM + crane.L_MN * cb2
    z_n = crane.L_OH * sl - crane.L_MN * sb2 * sl
    N = jnp.stack([x_n, -y_n, z_n])
    S = jnp.stack([x_n, y_n, z_n])
    K = crane.L_OK * jnp.stack([cl, zero, sl])
    return jnp.stack([F, N, S, K])


def rest_line_directions(crane, L1):
    """Unit vectors from P1 to the outlets (F, N, S, K) with the ASPD at rest (all
    angles zero, P1 = D - L1 e_z), crane frame, shape (4, 3, ...) for batched leaves."""
    D = hoist_outlet(crane)  # (3, ...)
    p1 = jnp.stack([D[0], D[1], D[2] - L1])
    r = tagline_outlets(crane) - p1[None]
    return r / jnp.sqrt((r * r).sum(1, keepdims=True))


def _rz_t(slew, v):
    """R_z(slew)^T v: a ship-frame vector in crane-frame axes."""
    c, s = jnp.cos(slew), jnp.sin(slew)
    return jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def _rz(slew, v):
    c, s = jnp.cos(slew), jnp.sin(slew)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def ship_to_crane(crane, p_ship):
    """A point given in the ship frame, in crane-frame coordinates."""
    return _rz_t(crane.slew, p_ship - crane.base_offset)


def crane_to_ship(crane, p_crane):
    return crane.base_offset + _rz(crane.slew, p_crane)


def ship_origin(crane, x):
    """Earth-frame position of the ship's reference point O1, o(x) of Eq. 11, m, for
    ship motion x = [roll rad, pitch rad, heave m] (leading axis), with the roll and
    pitch axes at `roll_axis_z` and `pitch_axis_z` above O1 (module docstring)."""
    a, b, h = x[0], x[1], x[2]
    zr, zp = crane.roll_axis_z, crane.pitch_axis_z
    sa, ca, sb, cb = jnp.sin(a), jnp.cos(a), jnp.sin(b), jnp.cos(b)
    return jnp.stack([-zp * sb, (zp * cb - (zp - zr)) * sa, h + zr + ((zp - zr) - zp * cb) * ca])


class FrameMotion(NamedTuple):
    """Motion of the crane frame at one instant, 3-tuples in crane-frame axes."""

    up: tuple  # the earth's upward unit vector
    omega: tuple  # rad/s, angular velocity
    alpha: tuple  # rad/s^2, angular acceleration
    heave_acc: jnp.ndarray  # () m/s^2, vertical acceleration of O1 from the heave
    pivot_acc: tuple  # m/s^2, acceleration of O1 from turning about offset axes (zero without)
    ship: jnp.ndarray  # (3,) [roll rad, pitch rad, heave m]


def frame_motion(sea, crane, t) -> FrameMotion:
    """Angular velocity and acceleration of the crane frame from roll and pitch, and
    the acceleration of its reference point O1.

    With R_s = R_x(a) R_y(b), R_s^T dR_s/dt = [w]_x with w = [a' cos b, b', a' sin b]
    in ship axes; its derivative gives alpha. The slew is constant, so the crane
    frame's rates are the ship's, rotated by R_z^T. O1's acceleration beyond the heave,
    d^2/dt^2 (o(x(t)) - heave e_z), is `ship_origin` differentiated twice by hand
    (exactly zero when both axes pass through O1; tests/test_dynamics.py checks it
    against `jax.jvp` of `ship_origin`).
    """
    x, xd, xdd = sea.motion(t)
    a, b = x[0], x[1]
    ad, bd = xd[0], xd[1]
    add, bdd = xdd[0], xdd[1]
    ca, sa, cb, sb = jnp.cos(a), jnp.sin(a), jnp.cos(b), jnp.sin(b)
    omega_s = (ad * cb, bd, ad * sb)
    alpha_s = (add * cb - ad * bd * sb, bdd, add * sb + ad * bd * cb)
    up_s = (-sb * ca, sa, cb * ca)

    # O1's acceleration beyond the heave: the second time derivative of
    # o - heave e_z = [-zp sin b, f(b) sin a, -f(b) cos a], f(b) = zp cos b - zp + zr.
    zr, zp = crane.roll_axis_z, crane.pitch_axis_z
    f = zp * cb - zp + zr
    fd = -zp * sb * bd  # df/dt
    fdd = -zp * (cb * bd * bd + sb * bdd)
    sa_dd = ca * add - sa * ad * ad  # d^2 sin(a)/dt^2
    ca_dd = -sa * add - ca * ad * ad
    acc = (
        -zp * (cb * bdd - sb * bd * bd),
        fdd * sa + 2.0 * fd * ca * ad + f * sa_dd,
        -(fdd * ca - 2.0 * fd * sa * ad + f * ca_dd),
    )
    # Earth axes to ship axes: R_s^T = R_y(b)^T R_x(a)^T.
    u1, u2 = ca * acc[1] + sa * acc[2], -sa * acc[1] + ca * acc[2]
    acc_s = (cb * acc[0] - sb * u2, u1, sb * acc[0] + cb * u2)
    c, s = jnp.cos(crane.slew), jnp.sin(crane.slew)

    def rz_t(v):
        return (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])

    return FrameMotion(rz_t(up_s), rz_t(omega_s), rz_t(alpha_s), xdd[2], rz_t(acc_s), x)


def rotation_matrix(roll, pitch, slew):
    """R = R_x(roll) R_y(pitch) R_z(slew): crane-frame axes to earth axes."""
    ca, sa, cb, sb = jnp.cos(roll), jnp.sin(roll), jnp.cos(pitch), jnp.sin(pitch)
    cg, sg = jnp.cos(slew), jnp.sin(slew)
    one, zero = jnp.ones_like(ca), jnp.zeros_like(ca)
    Rx = jnp.array([[one, zero, zero], [zero, ca, -sa], [zero, sa, ca]])
    Ry = jnp.array([[cb, zero, sb], [zero, one, zero], [-sb, zero, cb]])
    Rz = jnp.array([[cg, -sg, zero], [sg, cg, zero], [zero, zero, one]])
    return Rx @ Ry @ Rz


def crane_to_earth(sea, crane, t, p_crane):
    """Earth-frame position of a crane-frame point at time t (Eq. 11), m."""
    x, _, _ = sea.motion(t)
    Rs = rotation_matrix(x[0], x[1], jnp.zeros_like(x[0]))
    return ship_origin(crane, x) + Rs @ crane_to_ship(crane, p_crane)
