"""The SciPy baseline (benchmarks/numpy_model.py) is the same model as mtaps_jax:
its vector field equals `mtaps_jax.vector_field` (docs/model.md, section 4, with the
exact control law of section 5), and `solve_ivp` on it reproduces `mtaps_jax.simulate`."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from benchmarks import numpy_model as nm

VECTOR_FIELD_RTOL = 1e-10  # the same closed form in float64 twice; only operation order differs
GEOMETRY_ATOL = 1e-14  # m, the same few trigonometric expressions of Eqs. 3 to 7
TRAJECTORY_ATOL = 1e-6  # rad, the agreement the benchmarks require on every angle
SOLVER_RTOL, SOLVER_ATOL = 1e-10, 1e-12  # tight: both solvers' global errors far below 1e-6 rad
FD_RTOL = 1e-4  # losses carry the solvers' difference (~2e-13) over a change of ~5e-8 in 2h: ~1e-5
LOSS_RTOL = 1e-7  # the solvers' difference alone: at rtol 1e-10 the exact law's kinks leave up
# to 2e-9 rad between two valid step sequences (measured; 1e-8 of the loss), smooth fields 1e-11
DURATION, SAVE_RATE = 20.0, 10.0  # s, Hz
N_STATES = 50  # random (t, y) per control
SCALE_RANGE = (1e-3, 0.3)  # rad, log-uniform sway scales: lines within their band and saturated
RATE_FACTOR = 3.0  # 1/s: rates are this times the angles' scale
CONTROLS = ("mtaps", "none", "hmclm")


@pytest.fixture(scope="module")
def rollouts(simulate_jit):
    """The JAX trajectory per control (one compile: controls are data)."""
    ts = m.save_times(DURATION, SAVE_RATE)
    y0 = m.initial_sway_deg(theta1=5.0, theta2=5.0)
    solver = m.SolverConfig(rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    out = {}
    for control in CONTROLS:
        p = _preset("prototype", "stewart-table2", control)
        out[control] = (p, np.asarray(simulate_jit(p, ts, y0, solver=solver).q))
    return np.asarray(ts), np.asarray(y0), out


def _preset(*args):
    """A preset with the elastic joint, which the baseline implements (the presets clamp
    rigidly)."""
    return m.set_param(m.preset(*args), "rigid_clamp", 0)


_field = jax.jit(jax.vmap(m.vector_field, in_axes=(0, 0, None)))
_evaluate = jax.jit(jax.vmap(m.evaluate, in_axes=(0, 0, None, None)))


def _states(seed):
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.uniform(*np.log10(SCALE_RANGE), N_STATES)[:, None]
    q = scale * rng.normal(size=(N_STATES, 4))
    qd = RATE_FACTOR * scale * rng.normal(size=(N_STATES, 4))
    return rng.uniform(0.0, DURATION, N_STATES), np.concatenate([q, qd], axis=1)


def _assert_same_field(p, ts, ys):
    fx = m.fixed(p)
    ours = np.asarray(_field(jnp.asarray(ts), jnp.asarray(ys), (p, fx)))
    a = nm.numpy_args(p)
    theirs = np.array([nm.vector_field(t, y, a) for t, y in zip(ts, ys)])
    # Relative to each state's largest component (rates and accelerations share it).
    err = np.max(np.abs(theirs - ours), axis=1) / np.max(np.abs(ours), axis=1)
    assert err.max() < VECTOR_FIELD_RTOL, err.max()
    return _evaluate(jnp.asarray(ts), jnp.asarray(ys), p, fx)


@pytest.mark.parametrize("control", CONTROLS)
def test_vector_field_matches_mtaps_jax(control):
    p = _preset("prototype", "stewart-table2", control)
    ts, ys = _states(seed=CONTROLS.index(control))
    ev = _assert_same_field(p, ts, ys)
    if control != "none":  # the sample reaches both branches of the band's clip
        lo, hi = (np.asarray(x) for x in p.taglines.band)
        tension = np.asarray(ev.tension)
        assert np.any((tension > lo + 1e-9) & (tension < hi - 1e-9))
        assert np.any(np.isclose(tension, hi))
    if control == "hmclm":  # and both branches of Eq. 26
        taut = float(p.operators.taut_in)
        pull = np.asarray(ev.operator)[:, 0]
        assert np.any(pull > taut) and np.any(pull == taut)


def test_vector_field_matches_with_every_frame_term():
    """Roll, pitch and heave of several components, slew, an offset base, roll and
    pitch axes off the reference point (both write their acceleration out by hand,
    each its own way), moved hands,
    the feedforward, a beam clamped off its end and hand lines attached above the tip:
    every term of sections 1, 3 and 5 that the prototype leaves at its default."""
    sea = m.sinusoids(roll=[(0.10, 7.0, 0.3), (0.03, 3.0, 1.0)], pitch=[(0.07, 9.0, -0.4)],
                      heave=[(0.4, 6.0, 0.2)])
    p = m.with_sea(_preset("full-scale", "calm", "hmclm"), sea)
    for name, value in (("theta2z", 25.0), ("Lx", 0.4), ("Ly", -0.7), ("feedforward", 1.0),
                        ("roll_axis_z", 1.5), ("pitch_axis_z", -2.5),
                        ("hand_in_y", 0.3), ("hand_out_z", 1.0), ("L2", 3.5), ("attach_from_tip", 0.6)):
        p = m.set_param(p, name, value)
    fx = m.fixed(p)
    a = nm.numpy_args(p)
    pairs = ((fx.D, a.D), (fx.outlets, a.outlets), (fx.origin, a.origin), (fx.hands, a.hands))
    for ours, theirs in pairs:
        np.testing.assert_allclose(np.asarray(theirs), np.asarray(ours), rtol=0, atol=GEOMETRY_ATOL)
    ts, ys = _states(seed=10)
    _assert_same_field(p, ts, ys)


@pytest.mark.parametrize("control", CONTROLS)
def test_scipy_trajectory_matches_mtaps_jax(rollouts, control):
    ts, y0, out = rollouts
    p, q_jax = out[control]
    run = nm.simulate_scipy(p, ts, y0, method="DOP853", rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    assert run.y.shape == (ts.size, 8) and run.nfev > 0
    err = np.abs(run.y[:, :4] - q_jax).max(axis=0)
    assert np.all(err < TRAJECTORY_ATOL), err


def test_finite_difference_gradient_matches_the_same_differences_in_jax(rollouts, simulate_jit):
    """The baseline's FD gradient is the central difference of mean(q^2) that mtaps_jax
    gives with the same steps (the same loss, parameters and SI units)."""
    ts, y0, out = rollouts
    p = out["mtaps"][0]
    names = ("L1", "theta2y")  # a length and an angle (SI: radians)
    fd = nm.finite_difference_gradient(p, names, ts, y0, rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    solver = m.SolverConfig(rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    assert fd.loss == pytest.approx(float(np.mean(out["mtaps"][1] ** 2)), rel=LOSS_RTOL)
    for name in names:
        x, h = float(m.PARAMETERS[name].get(p)), fd.steps[name]
        loss = [
            float(jnp.mean(simulate_jit(m.set_param(p, name, x + s * h, edge_units=False), ts, y0,
                                        solver=solver).q ** 2))
            for s in (1.0, -1.0)
        ]
        assert fd.grad[name] == pytest.approx((loss[0] - loss[1]) / (2 * h), rel=FD_RTOL), name


@pytest.mark.parametrize("control", CONTROLS)
def test_rigid_clamp_matches_mtaps_jax(control):
    """The rigid clamp: the projected field on states with the SBP on the cable's
    angles, and a swing from 5 deg against `mtaps_jax.simulate`'s own two-angle solve."""
    p = m.preset("prototype", "stewart-table2", control)
    assert p.rigid_clamp
    ts, ys = _states(seed=20 + CONTROLS.index(control))
    ys[:, 2:4], ys[:, 6:8] = ys[:, 0:2], ys[:, 4:6]
    _assert_same_field(p, ts, ys)
    t = m.save_times(DURATION, SAVE_RATE)
    y0 = m.initial_sway_deg(theta1=5.0, theta2=5.0)
    solver = m.SolverConfig(rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    q_jax = np.asarray(m.simulate(p, t, y0, solver=solver).q)
    run = nm.simulate_scipy(p, np.asarray(t), np.asarray(y0), method="DOP853", rtol=SOLVER_RTOL, atol=SOLVER_ATOL)
    assert np.all(np.abs(run.y[:, :4] - q_jax).max(axis=0) < TRAJECTORY_ATOL)


def test_baseline_refuses_what_it_does_not_model():
    with pytest.raises(ValueError, match="smooth"):
        nm.numpy_args(dataclasses.replace(_preset("prototype"), smooth=True))
