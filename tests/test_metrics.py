"""Metrics: amplitude, reduction, settling, convex-hull area, saturation."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis import metrics as _metrics


def test_amplitude_uses_the_last_third():
    t = np.linspace(0, 30, 3001)
    q = np.zeros((t.size, 4))
    q[:, 0] = np.radians(np.where(t < 20, 5.0, 2.0) * np.sin(2 * np.pi * t / 2.0))
    amp = np.asarray(_metrics.amplitude_deg(jnp.asarray(q)))
    assert amp[0] == pytest.approx(2.0, rel=1e-4)
    assert amp[1] == 0.0


def test_reduction():
    r, mean = _metrics.reduction_pct(jnp.array([1.0, 2.0, 0.5, 0.0]), jnp.array([10.0, 4.0, 1.0, 2.0]))
    np.testing.assert_allclose(r, [90, 50, 50, 100])
    assert float(mean) == pytest.approx(72.5)


def test_settling_time():
    t = np.linspace(0, 60, 6001)
    q = np.zeros((t.size, 4))
    decay = np.radians(10.0) * np.exp(-t / 3.0) * np.cos(2 * np.pi * t / 2.5)
    q[:, 2] = decay
    q[:, 3] = 0.5 * decay
    st = float(_metrics.settling_time(jnp.asarray(t), jnp.asarray(q)))
    # the envelope is |decay| < 0.25 deg (the last third's range is ~0): exp(-t/3) 10 < 0.25
    bound = 3.0 * math.log(10.0 / 0.25)
    assert st <= bound + 1e-9 and st > bound - 2.5
    # a run still growing into its last third never settles
    q[:, 2] = np.radians(0.1) * t
    assert math.isnan(float(_metrics.settling_time(jnp.asarray(t), jnp.asarray(q))))


def test_transient_settling_time():
    """A decaying transient on top of a forced sway: it settles when the gap to the run
    from rest falls below the band, whatever the forced sway does."""
    t = np.linspace(0, 30, 30001)
    forced = np.radians(3.0) * np.sin(2 * np.pi * t / 13.0)
    rest = np.zeros((t.size, 4))
    rest[:, 2] = rest[:, 3] = forced
    q = rest.copy()
    tau, amp = 2.0, 10.0  # s, deg: exp(-t/tau) amp = 0.5 at tau ln(20)
    q[:, 2] += np.radians(amp) * np.exp(-t / tau)
    q[:, 3] += np.radians(0.5 * amp) * np.exp(-t / tau)
    st = float(_metrics.transient_settling_time(jnp.asarray(t), jnp.asarray(q), jnp.asarray(rest)))
    assert st == pytest.approx(tau * math.log(amp / _metrics.TRANSIENT_BAND_DEG), abs=1e-3)
    # inside the band from the start: t[0]; still outside at the end: not settled (NaN)
    assert float(_metrics.transient_settling_time(jnp.asarray(t), jnp.asarray(rest), jnp.asarray(rest))) == 0.0
    q[:, 2] = rest[:, 2] + np.radians(1.0)
    assert math.isnan(float(_metrics.transient_settling_time(jnp.asarray(t), jnp.asarray(q), jnp.asarray(rest))))
    q = rest.copy()
    q[t.size // 2, 2] = np.nan  # a non-finite sample never counts as settled
    assert math.isnan(float(_metrics.transient_settling_time(jnp.asarray(t), jnp.asarray(q), jnp.asarray(rest))))


def test_hull_area_of_known_shapes():
    s = np.linspace(0, 2 * np.pi, 2001)
    ellipse = np.stack([3 * np.cos(s), 2 * np.sin(s)], 1)
    inner = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    pts = np.concatenate([ellipse, inner])
    assert _metrics.hull_area(pts) == pytest.approx(6 * np.pi, rel=1e-5)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [1, 0.5]])
    assert _metrics.hull_area(square) == pytest.approx(1.0)
    assert _metrics.hull_area(np.array([[0, 0], [1, 1], [2, 2]])) == 0.0


def test_summary_counts_saturation(prototype):
    p = m.set_param(prototype, "K", 1e5)  # commands far beyond the band
    ts = m.save_times(20.0, 10.0)
    y0 = m.initial_sway_deg(theta1=5.0, theta2=5.0)
    tr = m.simulate(p, ts, y0)
    s = _metrics.summary(p, tr, m.simulate(m.with_control(p, "none"), ts, y0))
    assert s["saturation_pct"]["tension"] > 10.0
    hi = s["tension_band_N"][0][1]
    assert max(s["peak_tension_N"]) <= hi + 1e-9
    assert set(s["reduction_pct"]) == {"theta1", "psi1", "theta2", "psi2", "mean"}
