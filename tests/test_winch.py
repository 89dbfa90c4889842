"""The tagline winches (`model.control.winch`, `Params.winch_lag`): zero is the ideal winch
exactly, a positive lag follows a step as a first-order system does, its rate limit
ramps at the stated rate, and inside the model the applied tensions are the law's
target passed through that filter."""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.model.control import winch

STEP_RTOL = 1e-6  # of the step's size: the solve runs at rtol 1e-10 on a smooth exponential
FILTER_TOL = 2e-3  # of the band's width: the filter rebuilt by the trapezoidal rule at 400 Hz
IDEAL_LANE_DEG = 1e-5  # deg: an ideal lane in a lagged batch steps on a 12-entry error norm, so
# its steps differ; at rtol 1e-10 the two step sequences agree to this (4e-3 deg at rtol 1e-6,
# the exact law's clips and a 10 deg sway)
TIGHT = m.SolverConfig(rtol=1e-10, atol=1e-12)
BAND_TOL = 1e-9  # N


def _step(tau, rate, smooth=False, duration=1.0):
    """Integrate the winch alone from T = 0 towards a constant target of 1,000 N."""
    tl = m.preset("full-scale", "calm", "mtaps").taglines
    tl = eqx.tree_at(lambda t: (t.winch_tau, t.winch_rate), tl, (jnp.asarray(tau), jnp.asarray(rate)))
    target = [jnp.asarray(1000.0)] * 4

    def field(t, T, args):
        return jnp.stack(winch(tl, target, [T[i] for i in range(4)], smooth)[1])

    ts = jnp.linspace(0.0, duration, 201)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri5(), 0.0, duration, None, jnp.zeros(4),
        saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-8),
        max_steps=100_000,
    )
    return np.asarray(ts), np.asarray(sol.ys[:, 0])


def test_a_lag_follows_a_step_as_a_first_order_system():
    tau = 0.2
    t, T = _step(tau, 0.0)
    np.testing.assert_allclose(T, 1000.0 * (1.0 - np.exp(-t / tau)), atol=STEP_RTOL * 1000.0)
    assert abs(np.interp(tau, t, T) - 1000.0 * (1 - math.exp(-1))) < 1e-3 * 1000.0  # 63.2 % at one tau


def test_the_rate_limit_ramps_then_the_lag_takes_over():
    """Exact law: slope `rate` until the error falls to rate * tau, then the exponential."""
    tau, rate = 0.2, 2000.0
    t, T = _step(tau, rate)
    t_switch = (1000.0 - rate * tau) / rate  # 0.3 s
    want = np.where(t <= t_switch, rate * t, 1000.0 - rate * tau * np.exp(-(t - t_switch) / tau))
    np.testing.assert_allclose(T, want, atol=1e-4 * 1000.0)
    # the smooth law (rate tanh(x / rate)) never exceeds the rate and ends at the target
    t, Ts = _step(tau, rate, smooth=True, duration=3.0)
    assert np.max(np.diff(Ts) / np.diff(t)) <= rate * (1 + 1e-6)
    assert abs(Ts[-1] - 1000.0) < 1e-3 * 1000.0


def test_a_zero_winch_is_the_ideal_winch_exactly(full_scale):
    p = m.with_sea(full_scale, "ss3", "full-scale")
    ts = m.save_times(10.0, 20.0)
    y0 = m.initial_state(theta1=math.radians(10), theta2=math.radians(10))
    ideal = m.simulate(p, ts, y0)
    for name in ("winch_tau", "winch_rate"):
        p0 = m.set_param(p, name, 0.0)
        assert not p0.winch_lag
        again = m.simulate(p0, ts, y0)
        for field in ("q", "qd", "tension", "tension_cmd", "cable_tension"):
            assert np.array_equal(np.asarray(getattr(again, field)), np.asarray(getattr(ideal, field))), field
    # in a lagged batch (the flag is static, on for all), an ideal lane is ideal to the tolerance
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), p, p)
    batch = m.set_param(batch, "winch_tau", jnp.array([0.0, 0.2]))
    assert batch.winch_lag
    runs = jax.vmap(lambda b: m.simulate(b, ts, y0, solver=TIGHT))(batch)
    tight = m.simulate(p, ts, y0, solver=TIGHT)
    assert np.max(np.abs(np.degrees(np.asarray(runs.q[0] - tight.q)))) < IDEAL_LANE_DEG
    np.testing.assert_allclose(np.asarray(runs.tension[0]), np.asarray(tight.tension), atol=1e-3)
    assert np.max(np.abs(np.asarray(runs.tension[1] - ideal.tension))) > 10.0  # the lagged lane lags


@pytest.mark.parametrize("rigid", [True, False])
def test_the_model_applies_the_targets_first_order_filter(full_scale, rigid):
    """Within a run, each applied tension is the law's target (the ideal winch's
    tension at the run's own states) through dT/dt = (target - T) / tau, rebuilt here
    by the trapezoidal rule from the saved samples; and it stays in the band."""
    tau = 0.2
    p = m.set_param(m.with_sea(full_scale, "ss3", "full-scale"), "winch_tau", tau)
    if not rigid:
        p = m.set_param(p, "rigid_clamp", 0)
    ts = m.save_times(8.0, 400.0)
    y0 = m.initial_state(theta1=math.radians(5), theta2=math.radians(5))
    run = m.simulate(p, ts, y0)
    ideal = m.set_param(p, "winch_tau", 0.0)
    fx = m.model.dynamics.fixed(ideal)
    target = np.asarray(jax.vmap(lambda t, y: m.evaluate(t, y, ideal, fx).tension)(run.t, run.y))
    T = np.asarray(run.tension)
    rebuilt = np.empty_like(T)
    rebuilt[0] = target[0]
    h = float(ts[1] - ts[0])
    a = (1 - h / (2 * tau)) / (1 + h / (2 * tau))
    b = (h / (2 * tau)) / (1 + h / (2 * tau))
    for k in range(1, len(ts)):
        rebuilt[k] = a * rebuilt[k - 1] + b * (target[k - 1] + target[k])
    lo, hi = (np.asarray(x) for x in p.taglines.band)
    width = float(np.max(hi - lo))
    assert np.max(np.abs(T - rebuilt)) < FILTER_TOL * width
    assert np.max(np.abs(T - target)) > 0.05 * width  # and it did lag behind the target
    assert np.all(T >= lo - BAND_TOL) and np.all(T <= hi + BAND_TOL)


def test_the_winch_is_checked():
    p = m.preset("full-scale", "ss3", "mtaps")
    with pytest.raises(m.ParameterError, match="winch_rate > 0 needs winch_tau > 0"):
        m.check_params(m.set_param(p, "winch_rate", 1000.0))
    bypass = eqx.tree_at(lambda q: q.taglines.winch_tau, p, jnp.asarray(0.2))
    with pytest.raises(m.ParameterError, match="set them with mtaps_jax.set_param"):
        m.check_params(bypass)
    with pytest.raises(m.ParameterError, match="winch_tau = -0.1 s is out of range"):
        m.check_params(m.set_param(p, "winch_tau", -0.1))
    # traced, the same combination fails at run time instead of being ignored
    ts = m.save_times(2.0, 10.0)
    with pytest.raises(Exception, match="out of its range"):
        jax.jit(lambda q: m.simulate(q, ts).q)(bypass).block_until_ready()
