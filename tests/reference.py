"""An independent reference for the equations of motion: the Lagrangian written in the
earth frame (Eq. 11 positions, the rod as a distributed mass), differentiated by JAX.

It shares with the package only the frame definitions (rotation matrices, outlets) and
the external forces, and none of the hand-derived inertial terms (Coriolis,
centripetal, Euler, base acceleration, mass matrix).

Under `params.rigid_clamp` the generalised coordinates are the cable's two angles
alone, q = (theta1, psi1): the beam hangs along the cable (theta2 = theta1,
psi2 = psi1), so the positions, the Lagrangian and the forces are those of the four
angles (q, q), and the Euler-Lagrange equations are taken in the two coordinates.
That is the constrained system itself, not the package's projection of the
four-angle equations onto them (T^T M T, docs/model.md "Rigid clamp").
"""

import jax
import jax.numpy as jnp

import mtaps_jax as m
from mtaps_jax.model.kinematics import crane_to_ship, rotation_matrix


def _earth(params, t, p_crane):
    """The ship as a gimbal: an outer roll about the axis through c_r, an inner pitch
    (carried by the roll) about the axis through c_p, then the heave."""
    x, _, _ = params.sea.motion(t)
    zero = 0.0 * x[0]
    Rx = rotation_matrix(x[0], zero, zero)
    Ry = rotation_matrix(zero, x[1], zero)
    c_r = jnp.array([0.0, 0.0, 1.0]) * params.crane.roll_axis_z
    c_p = jnp.array([0.0, 0.0, 1.0]) * params.crane.pitch_axis_z
    p_ship = crane_to_ship(params.crane, p_crane)
    return jnp.array([0.0, 0.0, 1.0]) * x[2] + c_r + Rx @ (c_p - c_r + Ry @ (p_ship - c_p))


def _e(th, ps):
    return jnp.array([jnp.cos(ps) * jnp.sin(th), -jnp.sin(ps), -jnp.cos(ps) * jnp.cos(th)])


# Gauss-Legendre nodes integrate the rod's kinetic energy (quadratic in s) and its
# potential energy (linear in s) exactly.
_NODES, _WEIGHTS = (
    jnp.array([-0.7745966692414834, 0.0, 0.7745966692414834]),
    jnp.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0]),
)


def angles(params, q):
    """The four angles (theta1, psi1, theta2, psi2) of the generalised coordinates:
    under the rigid clamp the beam's are the cable's."""
    return jnp.concatenate([q, q]) if params.rigid_clamp else q


def lagrangian(params, t, q, qd):
    b = params.bodies
    q, qd = angles(params, q), angles(params, qd)
    D = m.fixed(params).D

    def points(q, t):
        p1 = D + b.L1 * _e(q[0], q[1])
        # the beam spans L2 -+ l/2 along its axis from P1
        s = b.L2 + 0.5 * b.sbp_length * _NODES
        rod = p1[None, :] + s[:, None] * _e(q[2], q[3])[None, :]
        return _earth(params, t, p1), jax.vmap(lambda p: _earth(params, t, p))(rod)

    (r1, rod), (v1, vrod) = jax.jvp(points, (q, t), (qd, jnp.ones_like(t)))
    w = 0.5 * b.sbp_length * _WEIGHTS * (b.m2 / b.sbp_length)  # kg per node
    kinetic = 0.5 * b.m1 * v1 @ v1 + 0.5 * jnp.sum(w * jnp.sum(vrod**2, axis=1))
    potential = params.g * (b.m1 * r1[2] + jnp.sum(w * rod[:, 2]))
    rel = q[2:] - q[:2]
    potential = potential + 0.5 * b.joint_stiffness * rel @ rel
    return kinetic - potential


def generalised_forces(params, t, q, qd):
    """Non-conservative forces on the generalised coordinates: taglines, operators,
    joint and cable damping."""
    b = params.bodies
    fx = m.fixed(params)
    p1_of = lambda q: fx.D + b.L1 * _e(*angles(params, q)[:2])  # noqa: E731
    reach = b.L2 + 0.5 * b.sbp_length - params.operators.attach_from_tip
    attach_of = lambda q: p1_of(q) + reach * _e(*angles(params, q)[2:])  # noqa: E731
    q4, qd4 = angles(params, q), angles(params, qd)
    tl = m.tagline_law(params.taglines, fx.outlets, p1_of(q), q4, qd4, params.smooth, params.sharpness)
    op = m.operator_law(params.operators, fx.hands, attach_of(q), qd4, b.m2, params.g, params.smooth, params.sharpness)
    Q = jax.jacfwd(p1_of)(q).T @ tl.force + jax.jacfwd(attach_of)(q).T @ op.force
    # Rayleigh dissipation: joint on relative rates, cable on |d e1/dt|^2.
    def rayleigh(qd):
        de1 = jax.jvp(lambda q: _e(*angles(params, q)[:2]), (q,), (qd,))[1]
        rel = angles(params, qd)[2:] - angles(params, qd)[:2]
        return 0.5 * b.cable_damping * de1 @ de1 + 0.5 * b.joint_damping * rel @ rel

    return Q - jax.grad(rayleigh)(qd)


def accelerations(params, t, y):
    """q_ddot from the Euler-Lagrange equations, d/dt dL/dqd - dL/dq = Q, for the state
    y = (q, qd): eight values with the elastic joint, four (theta1, psi1 and their
    rates) under the rigid clamp."""
    n = y.shape[0] // 2
    q, qd = y[:n], y[n:]
    L = lambda q, qd, t: lagrangian(params, t, q, qd)  # noqa: E731
    dL_dqd = jax.grad(L, argnums=1)
    M = jax.jacfwd(dL_dqd, argnums=1)(q, qd, t)
    mixed = jax.jacfwd(dL_dqd, argnums=0)(q, qd, t) @ qd
    explicit_t = jax.jacfwd(dL_dqd, argnums=2)(q, qd, t)
    rhs = jax.grad(L, argnums=0)(q, qd, t) - mixed - explicit_t + generalised_forces(params, t, q, qd)
    return jnp.linalg.solve(M, rhs)
