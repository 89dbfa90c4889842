"""Ship motion: sinusoid derivatives and the sampled record's spline."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m

SPLINE_TOL = {0: 1e-6, 1: 1e-4, 2: 2e-3}  # rad, rad/s, rad/s^2: a 100 Hz cubic spline of a 10 s sine


def test_sinusoid_derivatives_match_autodiff():
    s = m.sinusoids(roll=[(0.1, 7.0, 0.3), (0.02, 3.0, 0.0)], pitch=[(0.05, 9.0, 1.0)], heave=[(0.3, 5.0, 0.0)])
    t = jnp.asarray(1.7)
    x, xd, xdd = s.motion(t)
    np.testing.assert_allclose(xd, jax.jacfwd(lambda t: s.motion(t)[0])(t), rtol=1e-12)
    np.testing.assert_allclose(xdd, jax.jacfwd(lambda t: s.motion(t)[1])(t), rtol=1e-12)


def test_sampled_record_reproduces_the_motion():
    ref = m.sea_state("stewart-table2")
    ts = np.linspace(0.0, 30.0, 3001)
    x = np.asarray(jax.vmap(lambda t: ref.motion(t)[0])(jnp.asarray(ts)))
    rec = m.sampled(ts, x[:, 0], x[:, 1])
    tq = jnp.linspace(5.0, 25.0, 997)  # off the knots, away from the natural ends
    got = jax.vmap(rec.motion)(tq)
    want = jax.vmap(ref.motion)(tq)
    for k in range(3):
        np.testing.assert_allclose(got[k][:, :2], want[k][:, :2], atol=SPLINE_TOL[k])


def test_sampled_record_drives_a_simulation():
    ref = m.sea_state("stewart-table2")
    ts = np.linspace(0.0, 20.0, 2001)
    x = np.asarray(jax.vmap(lambda t: ref.motion(t)[0])(jnp.asarray(ts)))
    p = m.preset("prototype", "stewart-table2", "mtaps")
    a = m.simulate(p, m.save_times(15.0))
    b = m.simulate(m.with_sea(p, m.sampled(ts, x[:, 0], x[:, 1])), m.save_times(15.0))
    # The spline's start (natural end condition) perturbs the first instants a little.
    np.testing.assert_allclose(a.q, b.q, atol=np.radians(0.01))


def test_record_is_held_outside_and_runs_stay_inside():
    ts = np.linspace(0.0, 10.0, 101)
    rec = m.sampled(ts, 0.1 * np.sin(ts), 0.05 * np.cos(ts))
    x, xd, xdd = rec.motion(jnp.asarray(30.0))
    np.testing.assert_allclose(x[:2], [0.1 * np.sin(10.0), 0.05 * np.cos(10.0)], atol=1e-12)
    assert float(jnp.abs(xd).max()) == 0.0 and float(jnp.abs(xdd).max()) == 0.0
    p = m.with_sea(m.preset(), rec)
    with pytest.raises(m.ParameterError, match="leaves the ship-motion record"):
        m.simulate(p, m.save_times(20.0))


def test_bad_records():
    with pytest.raises(m.ParameterError, match="roll has shape"):
        m.sampled([0.0, 1.0, 2.0, 3.0], [0, 0, 0], [0] * 4)
    with pytest.raises(m.ParameterError, match="strictly increasing"):
        m.sampled([0.0, 1.0, 1.0, 2.0], [0] * 4, [0] * 4)
    with pytest.raises(m.ParameterError, match="at least 4"):
        m.sampled([0.0, 1.0], [0, 0], [0, 0])
    bad = m.with_sea(m.preset(), m.sinusoids(roll=[(0.1, -3.0, 0.0)]))
    with pytest.raises(m.ParameterError, match="periods must be positive"):
        m.check_params(bad)
