"""Control laws: the tension band (Eq. 25), the allocation's intent (Eq. 24), the
operators' law and cap (Eq. 26), the safety limits (Eqs. 29 to 32), smooth vs exact."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.model.dynamics import fixed

BAND_TOL = 1e-12  # N, the clip is exact; allow round-off only


def _random_states(n, seed=0, scale=0.4):
    rng = np.random.default_rng(seed)
    return jnp.asarray(np.concatenate([rng.uniform(-scale, scale, (n, 4)), rng.uniform(-2, 2, (n, 4))], 1))


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("name", ["prototype", "full-scale"])
def test_tensions_stay_in_band_and_never_push(name, smooth):
    p = m.preset(name, "ss4", "hmclm")
    p = dataclasses.replace(p, smooth=smooth)
    for g in ("K", "Ki", "Ko"):  # drive both laws into saturation too
        p = m.set_param(p, g, 20 * float(m.PARAMETERS[g].get(p)))
    fx = fixed(p)
    ev = jax.vmap(lambda y: m.evaluate(1.0, y, p, fx))(_random_states(2000))
    lo, hi = (np.asarray(x) for x in p.taglines.band)
    T = np.asarray(ev.tension)
    assert np.all(T >= lo - BAND_TOL) and np.all(T <= hi + BAND_TOL)
    assert np.all(T > 0)  # a tagline never pushes
    assert np.any(np.asarray(ev.tension_cmd) > hi)  # the command did leave the band
    F = np.asarray(ev.operator)
    safe = float(p.operators.safe_force)
    assert np.all(F >= 0) and np.all(F <= safe + BAND_TOL)
    assert np.any(np.asarray(ev.operator_cmd) > safe)


def test_detached_lines_and_operators_exert_nothing():
    p = m.preset("prototype", "ss4", "none")
    fx = fixed(p)
    ev = jax.vmap(lambda y: m.evaluate(1.0, y, p, fx))(_random_states(50))
    assert np.all(np.asarray(ev.tension) == 0) and np.all(np.asarray(ev.operator) == 0)


def test_allocation_pulls_against_the_sway():
    """theta1 > 0 (toward +x2) raises line K, psi1 > 0 (toward -y2) raises line S;
    the net force on the ASPD opposes each displacement, as Eq. 24 intends."""
    p = m.preset("prototype", "calm", "mtaps")
    fx = fixed(p)
    lo = np.asarray(p.taglines.band[0])
    d = math.radians(0.5)
    for y, raised, axis, sign in [
        (jnp.array([d, 0, d, 0, 0, 0, 0, 0.0]), 3, 0, -1),
        (jnp.array([-d, 0, -d, 0, 0, 0, 0, 0.0]), 0, 0, +1),
        (jnp.array([0, d, 0, d, 0, 0, 0, 0.0]), 2, 1, +1),
        (jnp.array([0, -d, 0, -d, 0, 0, 0, 0.0]), 1, 1, -1),
    ]:
        T = np.asarray(m.evaluate(0.0, y, p, fx).tension)
        others = [i for i in range(4) if i != raised]
        assert T[raised] > lo[raised] + 1.0
        np.testing.assert_allclose(T[others], lo[others], atol=BAND_TOL)
        # The raise's force along the axis equals -u = -K * angle.
        e = m.tagline_law(p.taglines, fx.outlets, fx.D + p.bodies.L1 * jnp.array(
            [math.cos(y[1]) * math.sin(y[0]), -math.sin(y[1]), -math.cos(y[1]) * math.cos(y[0])]),
            y[:4], y[4:], False, p.sharpness)
        extra = (np.asarray(e.applied) - lo) @ np.asarray(e.directions)
        axis_vec = np.array([1.0, 0, 0]) if axis == 0 else np.array([0, -1.0, 0])
        np.testing.assert_allclose(extra @ axis_vec, -float(p.taglines.K) * float(y[axis]), rtol=1e-12)
        assert sign * (extra @ np.array([1.0, 1.0, 0])) > 0 or axis == 1


def test_static_pull_and_feedforward():
    """The lines at their minimum pull the ASPD off the vertical; feed-forward cancels it."""
    for name in ("prototype", "full-scale"):
        p = m.preset(name, "calm", "mtaps")
        fx = fixed(p)
        f = np.asarray(m.static_tagline_force(p))
        assert abs(f[1]) < 1e-9  # N and S are mirror images
        # the same force from the law's own output at rest, K and B at work on nothing
        ev = m.evaluate(0.0, jnp.zeros(8), p, fx)
        p1 = np.asarray(ev.aspd)
        dirs = np.asarray(fx.outlets) - p1
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        np.testing.assert_allclose(np.asarray(ev.tension) @ dirs, f, rtol=1e-12, atol=1e-12)
        assert abs(f[0]) > 0.05
        pf = m.set_param(p, "feedforward", 1.0)
        tl = m.tagline_law(pf.taglines, fx.outlets, ev.aspd, jnp.zeros(4), jnp.zeros(4), False, p.sharpness)
        np.testing.assert_allclose(np.asarray(tl.force)[:2], 0.0, atol=1e-9)


SMOOTH_DECADE = 5.0  # each tenfold sharper law must cut the worst error at least fivefold


def test_smooth_law_converges_to_exact():
    """Worst error across the switches (rates through zero) shrinks with the sharpness."""
    p = m.preset("full-scale", "ss4", "hmclm")
    fx = fixed(p)
    r = jnp.linspace(-0.02, 0.02, 801)  # rad/s: the commands cross zero within +-100 N
    ys = jnp.zeros((r.size, 8)).at[:, 4:].set(r[:, None])
    exact = jax.vmap(lambda y: m.evaluate(0.7, y, p, fx))(ys)
    errors = []
    for s in (10.0, 1.0, 0.1, 0.01):
        ps = dataclasses.replace(m.set_param(p, "sharpness", s), smooth=True)
        sm = jax.vmap(lambda y: m.evaluate(0.7, y, ps, fx))(ys)
        err = max(
            np.max(np.abs(np.asarray(sm.tension) - np.asarray(exact.tension))),
            np.max(np.abs(np.asarray(sm.operator) - np.asarray(exact.operator))),
        )
        # The ramp's largest error is s log 2 over the direction cosine.
        assert err <= s * math.log(2) / m.model.control.MIN_DIRECTION_COSINE
        errors.append(err)
    assert errors[-1] < 0.05  # N, against tensions of hundreds of N
    assert all(a > SMOOTH_DECADE * b for a, b in zip(errors, errors[1:]))


def _equilibrium(p):
    """The static equilibrium (Newton on q_ddot(q, 0) = 0) and its energy."""
    fx = fixed(p)
    qdd = lambda q: m.evaluate(0.0, jnp.concatenate([q, jnp.zeros(4)]), p, fx).qdd  # noqa: E731
    q = jnp.zeros(4)
    for _ in range(20):
        q = q - jnp.linalg.solve(jax.jacfwd(qdd)(q), qdd(q))
    assert float(jnp.max(jnp.abs(qdd(q)))) < 1e-12
    return q, float(m.energy(0.0, jnp.concatenate([q, jnp.zeros(4)]), p, tagline_potential=True))


DAMPED_FRACTION = 0.1  # the swing energy left after 20 s of the default B (about 6 periods)


def test_allocation_damps_a_free_swing():
    """In a calm sea with no other damping, the MTAPS removes a free swing's energy
    (counting the lines' minimum tensions as a potential, which they are), with the
    elastic joint undamped (its equilibrium found on all four angles)."""
    p = m.set_param(m.preset("prototype", "calm", "mtaps"), "rigid_clamp", 0)
    for k in ("joint_damping", "cable_damping", "K"):
        p = m.set_param(p, k, 0.0)
    _, E_rest = _equilibrium(p)
    y0 = m.initial_sway_deg(theta1=5.0, psi1=3.0, theta2=5.0, psi2=3.0)
    ts = jnp.linspace(0.0, 20.0, 201)
    tr = m.simulate(p, ts, y0, solver=m.SolverConfig(rtol=1e-9, atol=1e-11))
    E = np.asarray(jax.vmap(lambda t, y: m.energy(t, y, p, tagline_potential=True))(tr.t, tr.y))
    swing = E - E_rest
    assert swing[0] > 0 and np.all(swing > -1e-9 * abs(E_rest))
    assert swing[-1] < DAMPED_FRACTION * swing[0]
    assert np.all(np.diff(E) < 1e-7 * swing[0])  # never gains energy (solver round-off only)
    # without the law's damping gain the same swing keeps its energy
    p0 = m.set_param(p, "B", 0.0)
    tr0 = m.simulate(p0, ts, y0, solver=m.SolverConfig(rtol=1e-9, atol=1e-11))
    E0 = np.asarray(jax.vmap(lambda t, y: m.energy(t, y, p0, tagline_potential=True))(tr0.t, tr0.y))
    assert abs(E0[-1] - E0[0]) < 1e-6 * swing[0]


def test_a_line_on_the_wrong_side_is_never_raised():
    """If a large swing carries P1 past an outlet, that line must not pull the sway on."""
    p = m.preset("prototype", "calm", "mtaps")
    fx = fixed(p)
    lo = np.asarray(p.taglines.band[0])
    for theta in np.radians([-40.0, -30.0]):  # P1 passes behind K (x2 < x_K)
        y = jnp.array([theta, 0, theta, 0, 20.0, 0, 20.0, 0])  # u > 0 asks K to pull
        ev = m.evaluate(0.0, y, p, fx)
        assert float(ev.aspd[0]) < float(fx.outlets[3, 0])
        assert float(p.taglines.K * theta + p.taglines.B * 20.0) > 0
        np.testing.assert_allclose(float(ev.tension[3]), lo[3], atol=BAND_TOL)
    with pytest.raises(m.ParameterError, match="outlet K is on the wrong side"):
        m.check_params(m.set_param(p, "L_OK", 3.0))


def test_operators_damp_the_sbp():
    """Eq. 26 on the sides we chose removes energy from a free SBP swing."""
    p = m.preset("full-scale", "calm", "none")
    for k in ("joint_damping", "cable_damping"):
        p = m.set_param(p, k, 0.0)
    p = eqx.tree_at(lambda q: q.operators.enabled, p, jnp.asarray(1.0))
    p = m.set_param(p, "delta_ix", 0.0)
    p = m.set_param(p, "delta_oy", 0.0)
    y0 = m.initial_sway_deg(theta1=3.0, psi1=3.0, theta2=3.0, psi2=3.0)
    ts = jnp.linspace(0.0, 30.0, 301)
    tr = m.simulate(p, ts, y0, solver=m.SolverConfig(rtol=1e-9, atol=1e-11))
    E = np.asarray(jax.vmap(lambda t, y: m.energy(t, y, p))(tr.t, tr.y))
    assert np.all(np.diff(E) < 1e-6 * abs(E[0]))
    assert E[-1] < E[0] - 0.5 * (E[0] - m.energy(0.0, jnp.zeros(8), p))


def test_safety_limits_from_table1():
    s = m.safety()
    assert s["slip_limit_N"] == pytest.approx(431.96, abs=0.005)  # "431.9 N", truncated
    assert s["tip_limit_N"] == pytest.approx(286.8, abs=0.05)
    assert s["safe_force_N"] == pytest.approx(239.0, abs=0.05)
    assert s["safety_factor"] == 1.2
    # Independent arithmetic of Eqs. 29 and 31.
    slip = 0.6 * 80 * 9.8 / (math.cos(math.radians(10)) + 0.6 * math.sin(math.radians(10)))
    tip = 80 * 9.8 * 0.9 * math.tan(math.radians(26)) / 1.2
    assert s["slip_limit_N"] == pytest.approx(slip, rel=1e-12)
    assert s["tip_limit_N"] == pytest.approx(tip, rel=1e-12)
    assert m.safety(mass=100.0)["tip_limit_N"] == pytest.approx(tip * 100 / 80, rel=1e-12)
    with pytest.raises(m.ParameterError, match="unknown safety"):
        m.safety(weight=3)
    with pytest.raises(m.ParameterError, match="H"):
        m.safety(H=0.0)
