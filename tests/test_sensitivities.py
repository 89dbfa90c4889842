"""Error-controlled forward sensitivities (`mtaps_jax.simulate_jacfwd`): on the tuner's
full-scale recovery from a 10 deg sway with the rate-limited winches, where forward
mode through the solver at rtol 1e-6 is 11 % off (docs/performance.md, "Derivatives
with their error controlled"), the sensitivities' tangent equals the tangent of a
rtol 1e-10 solve; their trajectory is `simulate`'s."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m

RTOL = 1e-6  # the tuner's solves' tolerance
TANGENT_RTOL = 1e-4
TANGENT_TOL = 1e-2  # measured 4.1e-3 over 60 s at these tolerances: 2.4x of room
STATE_TOL_DEG = 1e-3  # the state's own steps differ (the controller also sees the tangents): the accuracy target
TIGHT = dict(rtol=1e-10, atol=1e-12)
FORWARD_MODE_OFF = 0.05  # plain forward mode at RTOL is 0.16 off on this case: what the sensitivities are for


@pytest.fixture(scope="module")
def case():
    p = m.preset("full-scale", "ss3", "mtaps")
    p = m.set_param(m.set_param(p, "winch_tau", 0.2), "winch_rate", 4709.0)
    p = m.set_param(m.set_param(p, "K", 8.19e5), "B", 1.66e6)
    p = dataclasses.replace(p, smooth=True)
    gains = np.log([float(p.taglines.K), float(p.taglines.B)])

    def params_of(x):
        return m.set_param(m.set_param(p, "K", jnp.exp(x[0]), edge_units=False), "B", jnp.exp(x[1]),
                           edge_units=False)

    return params_of, jnp.asarray(gains), m.save_times(12.0, 20.0), m.initial_sway_deg(theta1=10.0, theta2=10.0)


def test_tangents_equal_a_tight_solve_s_where_forward_mode_is_off(case):
    params_of, x, ts, y0 = case
    solver = m.SolverConfig(rtol=RTOL, atol=RTOL * 1e-2)
    traj, tangents = jax.jit(lambda x: m.simulate_jacfwd(params_of, x, ts, y0, solver=solver,
                                                         tangent_rtol=TANGENT_RTOL))(x)
    assert int(traj.status) == m.model.simulate.OK
    tight = m.SolverConfig(adjoint="forward", **TIGHT)
    run = lambda x: m.simulate(params_of(x), ts, y0, solver=tight).q  # noqa: E731
    q, dq = jax.jit(lambda x: jax.vmap(lambda v: jax.jvp(run, (x,), (v,)), out_axes=(None, 0))(jnp.eye(2)))(x)
    scale = np.abs(np.asarray(dq)).max(axis=(1, 2))
    err = np.abs(np.asarray(tangents.q) - np.asarray(dq)).max(axis=(1, 2)) / scale
    assert np.all(err < TANGENT_TOL), err
    plain = m.SolverConfig(adjoint="forward", rtol=RTOL, atol=RTOL * 1e-2)
    loose = lambda x: m.simulate(params_of(x), ts, y0, solver=plain).q  # noqa: E731
    dq_plain = jax.jit(lambda x: jax.vmap(lambda v: jax.jvp(loose, (x,), (v,))[1])(jnp.eye(2)))(x)
    assert np.all(np.abs(np.asarray(dq_plain) - np.asarray(dq)).max(axis=(1, 2)) / scale > FORWARD_MODE_OFF)
    assert np.degrees(np.abs(np.asarray(traj.q) - np.asarray(q)).max()) < STATE_TOL_DEG
    assert tangents.tension.shape == (2,) + traj.tension.shape and np.all(np.isfinite(np.asarray(tangents.tension)))


def test_x_must_be_a_vector(case):
    params_of, x, ts, y0 = case
    with pytest.raises(m.ParameterError, match="1-D array"):
        m.simulate_jacfwd(params_of, x[0], ts, y0)
