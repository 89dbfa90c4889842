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
rotation centre) moving with velocity v,

    g_eff = -(g + heave'') up - alpha x P - omega x (omega x P) - 2 omega x v.

M is block diagonal but for the ASPD-SBP coupling C: two diagonal 2x2 blocks
(e_theta and e_psi are orthogonal), solved in closed form by a Schur complement.

With `Params.rigid_clamp`, the SBP is clamped rigidly to the cable (theta2 = theta1,
psi2 = psi1): the same terms projected onto the two shared angles, the limit of an
infinitely stiff joint without its stiff dynamics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from ._control import operator_law, tagline_law
from ._kinematics import direction, frame_motion, hoist_outlet, ship_to_crane, tagline_outlets


class Fixed(NamedTuple):
    """Per-simulation constants derived from the parameters, computed once per solve."""

    D: jnp.ndarray  # (3,) m, hoist outlet, crane frame
    outlets: jnp.ndarray  # (4, 3) m, tagline outlets F, N, S, K, crane frame
    origin: jnp.ndarray  # (3,) m, O2 from the ship's rotation centre, crane axes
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


def _cross(a, b):
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _solve2(A, r):
    """Solve the 2x2 system A x = r in closed form."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([A[1, 1] * r[0] - A[0, 1] * r[1], A[0, 0] * r[1] - A[1, 0] * r[0]]) / det


def evaluate(t, y, params, fx: Fixed) -> Evaluation:
    """Accelerations, forces and positions at time t and state y."""
    b = params.bodies
    q, qd = y[:4], y[4:]
    e1, e1t, e1p, e1dd = direction(q[0], q[1])
    e2, e2t, e2p, e2dd = direction(q[2], q[3])
    ell, L1, L2, I = b.sbp_length, b.L1, b.L2, b.inertia

    # Kinematics in the crane frame (Eq. 2).
    de1 = e1t * qd[0] + e1p * qd[1]
    de2 = e2t * qd[2] + e2p * qd[3]
    h1, h2 = e1dd(qd[0], qd[1]), e2dd(qd[2], qd[3])
    p1 = fx.D + L1 * e1
    p2 = p1 + L2 * e2
    tip = p1 + ell * e2
    v1 = L1 * de1
    v2 = v1 + L2 * de2

    # Frame motion and effective gravity (docs/model.md, "Moving base").
    fm = frame_motion(params.sea, params.crane, t)
    w, al = fm.omega, fm.alpha

    def inertial(P, v):
        return -_cross(al, P) - _cross(w, _cross(w, P)) - 2.0 * _cross(w, v)

    grav = -(params.g + fm.heave_acc) * fm.up
    g1 = grav + inertial(fx.origin + p1, v1)
    g2 = grav + inertial(fx.origin + p2, v2)
    gu = inertial(e2, de2)

    # External forces: taglines on P1 (Eqs. 12, 24, 25), operators on the tip (Eq. 26).
    tl = tagline_law(params.taglines, fx.outlets, p1, q, qd, params.smooth, params.sharpness)
    op = operator_law(
        params.operators, fx.hands, tip, qd, b.m2, params.g, params.smooth, params.sharpness
    )

    # Generalised forces: S1 is what the cable angle feels, S2 the rod's angles.
    f1 = tl.force + b.m1 * (g1 - L1 * h1)
    f2 = b.m2 * (g2 - L1 * h1 - L2 * h2)
    fu = I * (gu - h2)
    S1 = f1 + f2 + op.force
    S2 = L2 * f2 + ell * op.force + fu
    rel = q[2:] - q[:2]
    rel_d = qd[2:] - qd[:2]
    tau = b.joint_stiffness * rel + b.joint_damping * rel_d
    cp1 = jnp.cos(q[1])
    Q1 = L1 * jnp.stack([e1t @ S1, e1p @ S1]) + tau - b.cable_damping * jnp.stack(
        [cp1 * cp1 * qd[0], qd[1]]
    )
    Q2 = jnp.stack([e2t @ S2, e2p @ S2]) - tau

    # Mass matrix [[D1, C], [C^T, D2]], D1 and D2 diagonal, solved by Schur complement.
    cp2 = jnp.cos(q[3])
    D1 = (b.m1 + b.m2) * L1 * L1 * jnp.stack([cp1 * cp1, jnp.ones_like(cp1)])
    D2 = (b.m2 * L2 * L2 + I) * jnp.stack([cp2 * cp2, jnp.ones_like(cp2)])
    c = b.m2 * L1 * L2
    C = c * jnp.array([[e1t @ e2t, e1t @ e2p], [e1p @ e2t, e1p @ e2p]])
    if params.rigid_clamp:
        # q = (a, b, a, b): project onto the two shared angles, M_r = T^T M T, Q_r = T^T Q.
        qdd1 = _solve2(jnp.diag(D1 + D2) + C + C.T, Q1 + Q2)
        qdd = jnp.concatenate([qdd1, qdd1])
    else:
        CtD = C.T / D1  # C^T D1^-1
        qdd2 = _solve2(jnp.diag(D2) - CtD @ C, Q2 - CtD @ Q1)
        qdd1 = (Q1 - C @ qdd2) / D1
        qdd = jnp.concatenate([qdd1, qdd2])
    return Evaluation(qdd, tl.commanded, tl.applied, op.commanded, op.applied, p1, tip, fm.ship)


def vector_field(t, y, args):
    """dy/dt = (q_dot, q_ddot): the pure ODE right-hand side f(t, y, (params, fixed))."""
    params, fx = args
    return jnp.concatenate([y[4:], evaluate(t, y, params, fx).qdd])


def mass_matrix(q, params):
    """M(q), the 4x4 generalised mass matrix (kg m^2), for checks and analysis."""
    b = params.bodies
    _, e1t, e1p, _ = direction(q[0], q[1])
    _, e2t, e2p, _ = direction(q[2], q[3])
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
    e1, _, _, _ = direction(q[0], q[1])
    e2, _, _, _ = direction(q[2], q[3])
    p1 = fx.D + b.L1 * e1
    p2 = p1 + b.L2 * e2
    up = frame_motion(params.sea, params.crane, t).up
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
