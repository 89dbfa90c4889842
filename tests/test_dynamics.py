"""Equations of motion against independent facts: an autodiff Lagrangian in the earth
frame, energy conservation, analytic small-angle frequencies, the quasi-static limit."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import accelerations

import mtaps_jax as m
from mtaps_jax.model.dynamics import evaluate, fixed

REFERENCE_RTOL = 1e-9  # two exact formulations in float64; only round-off separates them
ENERGY_DRIFT = 1e-6  # the required bound on relative energy drift over 20 s
FREQUENCY_RTOL = 1e-6  # eigenvalues of a 8x8 Jacobian in float64


def _moving(params):
    """A demanding case: every frame term active (roll, pitch, heave, slew, offset
    base, roll and pitch axes apart from O1 and from each other)."""
    sea = m.sinusoids(
        roll=[(0.10, 7.0, 0.3), (0.03, 3.0, 1.0)],
        pitch=[(0.07, 9.0, -0.4)],
        heave=[(0.4, 6.0, 0.2)],
    )
    p = m.with_sea(params, sea)
    p = m.set_param(p, "theta2z", 25.0)
    p = m.set_param(p, "Ly", -0.7)
    p = m.set_param(p, "Lx", 0.4)
    p = m.set_param(p, "roll_axis_z", 0.35)
    p = m.set_param(p, "pitch_axis_z", -0.6)
    # a beam clamped off its end, and the hand lines attached above the tip
    p = m.set_param(p, "L2", 0.8 * float(p.bodies.sbp_length))
    return m.set_param(p, "attach_from_tip", 0.1 * float(p.bodies.sbp_length))


@pytest.mark.parametrize("name", ["prototype", "full-scale"])
@pytest.mark.parametrize("control", ["none", "hmclm"])
def test_matches_autodiff_lagrangian(name, control):
    p = _moving(_joint(m.preset(name, "calm", control)))
    fx = fixed(p)
    rng = np.random.default_rng(0)
    f_ours = jax.jit(lambda t, y: evaluate(t, y, p, fx).qdd)
    f_ref = jax.jit(lambda t, y: accelerations(p, t, y))
    for _ in range(5):
        y = jnp.asarray(np.concatenate([rng.uniform(-0.5, 0.5, 4), rng.uniform(-1, 1, 4)]))
        t = jnp.asarray(rng.uniform(0, 20))
        np.testing.assert_allclose(f_ours(t, y), f_ref(t, y), rtol=REFERENCE_RTOL, atol=1e-9)


@pytest.mark.parametrize("name", ["prototype", "full-scale"])
def test_rigid_clamp_matches_the_constrained_lagrangian(name):
    """The rigid clamp's projection (T^T M T q_r'' = T^T Q) against the reference's
    Lagrangian in the cable's two angles alone, under every frame term and both
    laws on the lines."""
    p = _moving(m.preset(name, "calm", "hmclm"))
    assert p.rigid_clamp
    fx = fixed(p)
    rng = np.random.default_rng(1)
    f_ours = jax.jit(lambda t, y: evaluate(t, jnp.concatenate([y[:2], y[:2], y[2:], y[2:]]), p, fx).qdd)
    f_ref = jax.jit(lambda t, y: accelerations(p, t, y))
    for _ in range(5):
        y = jnp.asarray(np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1, 2)]))
        t = jnp.asarray(rng.uniform(0, 20))
        ours = f_ours(t, y)
        np.testing.assert_array_equal(ours[2:], ours[:2])
        np.testing.assert_allclose(ours[:2], f_ref(t, y), rtol=REFERENCE_RTOL, atol=1e-9)


def test_mass_matrix_symmetric_positive_definite(prototype):
    q = jnp.array([0.3, -0.2, 0.5, 0.1])
    M = np.asarray(m.mass_matrix(q, prototype))
    np.testing.assert_allclose(M, M.T, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def _joint(p):
    """The elastic joint (the presets clamp rigidly): the full model these checks test."""
    return m.set_param(p, "rigid_clamp", 0)


def _conservative(name):
    p = _joint(m.preset(name, "calm", "none"))
    for k in ("joint_damping", "cable_damping"):
        p = m.set_param(p, k, 0.0)
    return p


@pytest.mark.parametrize("name", ["prototype", "full-scale"])
def test_energy_conserved_in_calm_sea(name):
    p = _conservative(name)
    y0 = m.initial_sway_deg(theta1=12.0, psi1=-8.0, theta2=20.0, psi2=15.0)
    ts = jnp.linspace(0.0, 20.0, 201)
    tr = m.simulate(p, ts, y0, solver=m.SolverConfig(rtol=1e-11, atol=1e-13, solver="dopri8"))
    E = jax.vmap(lambda t, y: m.energy(t, y, p))(tr.t, tr.y)
    # Relative to the energy above the rest state, the part that can drift.
    E_rest = m.energy(0.0, jnp.zeros(8), p)
    drift = np.max(np.abs(np.asarray(E - E[0]))) / float(E[0] - E_rest)
    assert drift < ENERGY_DRIFT


def _planar_frequencies(p):
    """Analytic small-angle frequencies (rad/s) of the planar double pendulum: a point
    mass m1 on a cable L1, a rod (m2, centre of mass at L2, inertia I about it) on a
    pivot with rotational stiffness k."""
    b = p.bodies
    m1, m2, L1, L2, k, g = (float(x) for x in (b.m1, b.m2, b.L1, b.L2, b.joint_stiffness, p.g))
    I = m2 * float(b.sbp_length) ** 2 / 12
    M = np.array([[(m1 + m2) * L1**2, m2 * L1 * L2], [m2 * L1 * L2, m2 * L2**2 + I]])
    K = np.array([[(m1 + m2) * g * L1 + k, -k], [-k, m2 * g * L2 + k]])
    return np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real))


@pytest.mark.parametrize("name", ["prototype", "full-scale"])
@pytest.mark.parametrize("stiffness", [0.0, None])
def test_small_angle_frequencies(name, stiffness):
    p = _conservative(name)
    if stiffness is not None:
        p = m.set_param(p, "joint_stiffness", stiffness)
    fx = fixed(p)
    A = jax.jacfwd(lambda y: m.vector_field(0.0, y, (p, fx)))(jnp.zeros(8))
    lam = np.linalg.eigvals(np.asarray(A))
    assert np.max(np.abs(lam.real)) < 1e-9
    # Each planar mode appears four times: +-i omega, in-plane and out-of-plane.
    ours = np.sort(np.abs(lam.imag))[::4]
    expected = _planar_frequencies(p)
    np.testing.assert_allclose(ours, expected, rtol=FREQUENCY_RTOL)
    # The modes separate by plane: the theta block of A alone gives the same pair.
    theta = [0, 2, 4, 6]
    lam_t = np.linalg.eigvals(np.asarray(A)[np.ix_(theta, theta)])
    np.testing.assert_allclose(np.sort(np.abs(lam_t.imag))[::2], expected, rtol=FREQUENCY_RTOL)
    psi = [1, 3, 5, 7]
    lam_p = np.linalg.eigvals(np.asarray(A)[np.ix_(psi, psi)])
    np.testing.assert_allclose(np.sort(np.abs(lam_p.imag))[::2], expected, rtol=FREQUENCY_RTOL)


SWING_FREQUENCY_RTOL = 2e-3  # spectral peak of a 200 s record, refined by parabolic fit


@pytest.mark.parametrize("name", ["prototype", "full-scale"])
@pytest.mark.parametrize("plane", ["in", "out"])
@pytest.mark.parametrize("mode", [0, 1])
def test_free_swing_shows_each_mode(name, plane, mode):
    """A small free swing started on a mode's shape oscillates at its frequency."""
    p = _conservative(name)
    fx = fixed(p)
    A = jax.jacfwd(lambda y: m.vector_field(0.0, y, (p, fx)))(jnp.zeros(8))
    idx = [0, 2] if plane == "in" else [1, 3]
    sub = idx + [i + 4 for i in idx]
    lam, vec = np.linalg.eig(np.asarray(A)[np.ix_(sub, sub)])
    up = np.where(lam.imag > 0)[0]
    k = up[np.argsort(lam.imag[up])][mode]
    shape = np.real(vec[:2, k] / vec[np.argmax(np.abs(vec[:2, k])), k])
    y0 = np.zeros(8)
    y0[idx] = np.radians(0.5) * shape
    expected = _planar_frequencies(p)[mode]
    T = 200.0 if mode == 0 else 60.0
    n = int(T * max(20.0, 8 * expected / (2 * np.pi))) + 1
    ts = jnp.linspace(0.0, T, n)
    tr = m.simulate(p, ts, jnp.asarray(y0), solver=m.SolverConfig(rtol=1e-9, atol=1e-11, max_steps=400_000))
    x = np.asarray(tr.q[:, idx[int(np.argmax(np.abs(shape)))]])
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    i = int(np.argmax(spec[1:])) + 1
    a, b, c = np.log(spec[i - 1 : i + 2])
    peak = i + 0.5 * (a - c) / (a - 2 * b + c)
    f_sim = 2 * np.pi * peak / (ts[-1] - ts[0]) * (x.size - 1) / x.size
    assert abs(f_sim / expected - 1) < SWING_FREQUENCY_RTOL


QUASI_STATIC_TOL_DEG = 0.02  # the inertial terms of a 400 s roll are ~(omega/omega_n)^2 ~ 1e-4


def test_quasi_static_roll_keeps_the_pendulum_vertical():
    """Under a very slow roll the free pendulum stays near the earth's vertical, so its
    crane-frame angles follow the ship: psi = +roll for a pure roll about x (a
    positive roll lifts the +y2 side, and psi > 0 points toward -y2)."""
    p = _joint(m.preset("prototype", "calm", "none"))
    p = m.with_sea(p, m.sinusoids(roll=[(math.radians(5.0), 400.0, 0.0)]))
    p = m.set_param(p, "joint_damping", 50.0)
    p = m.set_param(p, "cable_damping", 5.0)
    ts = jnp.linspace(0.0, 200.0, 401)
    tr = m.simulate(p, ts)
    roll = np.degrees(np.asarray(tr.ship[:, 0]))
    for i in (1, 3):  # psi1, psi2
        err = np.degrees(np.asarray(tr.q[:, i])) - roll
        assert np.max(np.abs(err[100:])) < QUASI_STATIC_TOL_DEG
    assert np.max(np.abs(np.degrees(np.asarray(tr.q[:, [0, 2]])))) < QUASI_STATIC_TOL_DEG


def test_rigid_clamp_frequency_is_the_compound_pendulum():
    import dataclasses

    p = dataclasses.replace(_conservative("prototype"), rigid_clamp=True)
    fx = fixed(p)
    expand = lambda z: jnp.stack([z[0], z[1], z[0], z[1], z[2], z[3], z[2], z[3]])  # noqa: E731
    A = jax.jacfwd(lambda z: m.vector_field(0.0, expand(z), (p, fx))[jnp.array([0, 1, 4, 5])])(jnp.zeros(4))
    lam = np.linalg.eigvals(np.asarray(A))
    b = p.bodies
    m1, m2, L1, L2, g = (float(x) for x in (b.m1, b.m2, b.L1, b.L2, p.g))
    I = m2 * float(b.sbp_length) ** 2 / 12
    w = math.sqrt(g * (m1 * L1 + m2 * (L1 + L2)) / (m1 * L1**2 + m2 * (L1 + L2) ** 2 + I))
    assert np.max(np.abs(lam.imag)) == pytest.approx(w, rel=FREQUENCY_RTOL)


AXIS_TOL_DEG = 1e-6  # the same ODE solved twice at rtol 1e-10: round-off in the steps only


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_an_offset_axis_is_a_shifted_crane(axis):
    """Turning about one axis only, the crane sees the same motion when its axis rises
    by h as when the crane's foot drops by h (exact: the crane frame's motion differs by
    a constant translation). Under combined roll and pitch the two axes differ."""
    sea = m.sinusoids(**{axis: [(math.radians(6.0), 4.0, 0.0)]})
    p = m.with_sea(m.preset("prototype", "calm", "mtaps"), sea)
    p = m.set_param(m.set_param(p, "roll_axis_z", 0.0), "pitch_axis_z", 0.0)
    lz, h = float(p.crane.base_offset[2]), 0.25
    ts = m.save_times(12.0, 10.0)
    fine = m.SolverConfig(rtol=1e-10, atol=1e-12)
    raised = m.simulate(m.set_param(p, f"{axis}_axis_z", h), ts, solver=fine)
    lowered = m.simulate(m.set_param(p, "Lz", lz - h), ts, solver=fine)
    base = m.simulate(p, ts, solver=fine)
    diff = np.degrees(np.abs(np.asarray(raised.q - lowered.q))).max()
    effect = np.degrees(np.abs(np.asarray(raised.q - base.q))).max()
    assert diff < AXIS_TOL_DEG
    assert effect > 1e3 * AXIS_TOL_DEG  # the axis's height does move the response


PIVOT_RTOL = 1e-12  # closed-form second derivative against forward-mode autodiff, float64


def test_pivot_acceleration_is_the_second_derivative_of_ship_origin():
    """`FrameMotion.pivot_acc` (written by hand) is d^2/dt^2 of `ship_origin` beyond the
    heave, from nested `jax.jvp` through the sea's motion, rotated into crane axes."""
    from mtaps_jax.model.kinematics import frame_motion, rotation_matrix, ship_origin

    p = m.set_param(m.set_param(m.preset("full-scale", "calm", "none"), "roll_axis_z", 1.3), "pitch_axis_z", -2.1)
    p = m.set_param(p, "theta2z", 35.0)
    sea = m.sinusoids(roll=[(0.2, 7.0, 0.3)], pitch=[(0.15, 5.0, -1.0)], heave=[(0.5, 6.0, 0.0)])
    c = p.crane

    def o(t):
        x = sea.motion(t)[0]
        return ship_origin(c, x.at[2].set(0.0))

    for t in (0.4, 3.3, 8.1):
        t = jnp.asarray(t)
        acc = jax.jvp(lambda s: jax.jvp(o, (s,), (jnp.ones_like(s),))[1], (t,), (jnp.ones_like(t),))[1]
        x = sea.motion(t)[0]
        expected = rotation_matrix(x[0], x[1], c.slew).T @ acc
        ours = jnp.stack(frame_motion(sea, c, t).pivot_acc)
        np.testing.assert_allclose(ours, expected, rtol=PIVOT_RTOL, atol=1e-14)
        assert float(jnp.linalg.norm(expected)) > 1e-2


def test_ship_origin_is_the_gimbal():
    """`crane_to_earth` (through `ship_origin`) places the crane's points where the
    gimbal puts them: under roll alone the points on the roll axis move only with the
    heave, under pitch alone those on the pitch axis (the combined motion, the roll
    carrying the pitch axis, is checked by the earth-frame Lagrangian above)."""
    from mtaps_jax.model.kinematics import crane_to_earth, crane_to_ship, ship_to_crane

    p = m.set_param(m.set_param(m.preset("prototype", "calm", "none"), "roll_axis_z", 0.4), "pitch_axis_z", -0.2)
    c = p.crane
    on_roll = ship_to_crane(c, jnp.array([0.7, 0.0, 0.4]))
    on_pitch = ship_to_crane(c, jnp.array([0.0, -0.3, -0.2]))
    roll = m.sinusoids(roll=[(0.3, 5.0, 0.5)], heave=[(0.1, 5.0, 0.0)])
    pitch = m.sinusoids(pitch=[(0.3, 5.0, 0.5)], heave=[(0.1, 5.0, 0.0)])
    for t in (0.7, 2.1):
        heave = float(roll.motion(t)[0][2])
        np.testing.assert_allclose(crane_to_earth(roll, c, t, on_roll), [0.7, 0.0, 0.4 + heave], atol=1e-15)
        np.testing.assert_allclose(crane_to_earth(pitch, c, t, on_pitch), [0.0, -0.3, -0.2 + heave], atol=1e-15)
        assert float(jnp.linalg.norm(crane_to_ship(c, on_roll))) > 0.5  # not the trivial point


STIFF_LIMIT_TOL_DEG = 0.01  # a 1e6 N m/rad joint bends by ~(load moment)/k ~ 1e-3 deg


def test_rigid_clamp_is_the_stiff_joint_limit():
    import dataclasses

    p = _joint(m.preset("prototype", "stewart-table2", "mtaps"))
    ts = m.save_times(10.0, 10.0)
    y0 = m.initial_sway_deg(theta1=3.0, theta2=3.0)
    stiff = m.simulate(m.set_param(p, "joint_stiffness", 1e6), ts, y0, solver=m.SolverConfig(max_steps=400_000))
    rigid = m.simulate(dataclasses.replace(p, rigid_clamp=True), ts, y0)
    assert m.preset("prototype").rigid_clamp  # the presets' default clamp
    assert np.max(np.abs(np.degrees(np.asarray(stiff.q - rigid.q)))) < STIFF_LIMIT_TOL_DEG
    assert int(rigid.num_steps) < int(stiff.num_steps) / 5


CABLE_RTOL = 1e-12  # closed-form statics and the centripetal force of a rigid swing


def test_cable_tension_statics_and_swing():
    import dataclasses

    # at rest in a calm sea, detached: the weight of ASPD and SBP
    p = m.preset("prototype", "calm", "none")
    b = p.bodies
    W = float((b.m1 + b.m2) * p.g)
    ev = m.evaluate(0.0, jnp.zeros(8), p, fixed(p))
    assert float(ev.cable_tension) == pytest.approx(W, rel=CABLE_RTOL)
    # with the lines at their minimum: less their net upward pull
    pt = m.with_control(p, "mtaps")
    ev = m.evaluate(0.0, jnp.zeros(8), pt, fixed(pt))
    assert float(ev.cable_tension) == pytest.approx(W - float(m.static_tagline_force(pt)[2]), rel=CABLE_RTOL)
    # a rigid swing passing the bottom at omega: weight plus every mass's centripetal pull
    pr = dataclasses.replace(p, rigid_clamp=True)
    w = 0.7
    y = jnp.array([0.0, 0.0, 0.0, 0.0, w, 0.0, w, 0.0])
    ev = m.evaluate(0.0, y, pr, fixed(pr))
    m1, m2, L1, L2 = (float(x) for x in (b.m1, b.m2, b.L1, b.L2))
    assert float(ev.cable_tension) == pytest.approx(W + w**2 * (m1 * L1 + m2 * (L1 + L2)), rel=CABLE_RTOL)
