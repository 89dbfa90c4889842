"""The linearised closed loop's statistics (analysis.spectral) against independent
facts: Rice's formula against counted crossings of a linear oscillator's Gaussian
response and through the tagline law's ramp, the linear loop against the state
matrix and against the full model in a small harmonic sea, and the estimate against
counted crossings of the model's own line commands in irregular seas."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis import spectral as S
from mtaps_jax.analysis.linear import state_matrix
from mtaps_jax.sea import states
from mtaps_jax.sea.waves import Jonswap, realise

RATE_RTOL = 0.15
"""Counted against estimated crossing rates: the counts' own 95 % interval at the
levels used (a few hundred to a few thousand crossings: 5 % to 12 %) and the
realisations' spread (each has deterministic amplitudes on jittered frequencies)."""
LINEAR_RTOL = 0.02
"""The linear loop's response against the full model's at 0.3 deg of roll: the
model's curvature over the sway (a few tenths of a degree) and the fit of a
steady-state sinusoid to 8 periods of a solve at rtol 1e-9."""


def _oscillator_series(seed, omega_n, zeta, spectrum, ts):
    """The steady-state response of x'' + 2 zeta w_n x' + w_n^2 x = w_n^2 f(t) to a
    realised spectrum f, summed harmonic by harmonic (exactly Gaussian in the limit)."""
    h = realise(spectrum, seed, 512)
    H = omega_n**2 / (omega_n**2 - h.omega**2 + 2j * zeta * omega_n * h.omega)
    phase = h.omega[:, None] * ts[None, :] + h.phase[:, None] + np.angle(H)[:, None]
    return np.sum((h.amplitude * np.abs(H))[:, None] * np.cos(phase), axis=0)


def _oscillator_moments(omega_n, zeta, spectrum):
    omega = S.frequency_grid(spectrum)
    H = omega_n**2 / (omega_n**2 - omega**2 + 2j * zeta * omega_n * omega)
    s = np.abs(H) ** 2 * spectrum(omega)
    m = [np.array([np.trapezoid(omega**n * s, omega)]) for n in (0, 2, 4)]
    return S.Moments(np.zeros(1), *m)


@pytest.fixture(scope="module")
def oscillator():
    """A damped oscillator driven by a JONSWAP sea: its moments, and its response over
    40 realisations of 600 s sampled at 20 Hz."""
    spectrum, omega_n, zeta = Jonswap(2.0, 8.0), 1.2, 0.1
    ts = np.arange(0.0, 600.0, 0.05)
    x = np.stack([_oscillator_series(seed, omega_n, zeta, spectrum, ts) for seed in range(40)])
    return _oscillator_moments(omega_n, zeta, spectrum), ts, x


def test_rice_against_counted_crossings_of_a_gaussian_oscillator(oscillator):
    """Counted upcrossings of levels 1 to 2.5 standard deviations above the mean
    against Rice's rate on the oscillator's spectral moments; and the probability of a
    crossing within 60 s against the share of 60 s windows that hold one."""
    mo, ts, x = oscillator
    assert np.var(x) == pytest.approx(mo.m0[0], rel=0.05)  # the process the moments describe
    total = x.shape[0] * ts[-1]
    for k in (1.0, 2.0, 2.5):
        level = k * mo.std
        counted = int(S.counted_upcrossings(x, level).sum())
        assert counted >= 50, (k, counted)
        estimate = float(S.upcrossing_rate(mo, level)[0])
        lo, hi = S.crossing_interval(counted, total)
        assert estimate == pytest.approx(counted / total, rel=RATE_RTOL), (k, counted, estimate * total, lo, hi)
        down = int(S.counted_upcrossings(x, -level, down=True).sum())
        assert down / total == pytest.approx(estimate, rel=RATE_RTOL)
    level = 2.0 * mo.std
    windows = x.reshape(x.shape[0], 10, -1)  # 60 s windows
    share = float(np.mean(S.counted_upcrossings(windows, level) > 0))
    p = float(S.exceedance_probability(S.upcrossing_rate(mo, level), 60.0)[0])
    assert p == pytest.approx(share, abs=0.06)  # 400 windows: binomial 95 % +-0.05 about p ~ 0.5
    # Rice inverted gives the level back
    back = S.level_for_probability(mo, p, 60.0)
    assert float(back[0]) == pytest.approx(float(level[0]), rel=1e-9)


def test_the_ramp_makes_the_command_s_own_moments_wrong(oscillator):
    """A line's command, F_min plus the ramp of a Gaussian demand: counting the
    command's crossings of a level above F_min is counting the demand's, which
    Rice's formula on the demand's moments predicts; Rice on the command's own mean
    and variance misses by more than ten times (a rectified Gaussian is not one)."""
    mo, ts, demand = oscillator
    f_min, c = 100.0, 0.8  # N, and the line's direction cosine on its axis
    command = f_min + np.maximum(demand, 0.0) / c
    level = f_min + 2.5 * float(mo.std[0]) / c
    total = demand.shape[0] * ts[-1]
    counted = int(S.counted_upcrossings(command, level).sum())
    assert counted >= 50
    assert counted == int(S.counted_upcrossings(demand, (level - f_min) * c).sum())
    on_demand = float(S.upcrossing_rate(mo, (level - f_min) * c)[0])
    assert on_demand == pytest.approx(counted / total, rel=RATE_RTOL)
    dc = np.diff(command, axis=1) / 0.05
    naive = S.Moments(np.array([command.mean()]), np.array([command.var()]), np.array([dc.var()]), np.ones(1))
    wrong = float(S.upcrossing_rate(naive, level)[0])
    assert wrong < 0.1 * counted / total  # the command's moments under-predict by > 10x


def _demands(p, traj):
    """(n, 4) N: the lines' demands before the ramp along a trajectory."""
    import jax

    from mtaps_jax.model.control import tagline_demands
    from mtaps_jax.model.dynamics import fixed

    outlets = [fixed(p).outlets[i] for i in range(4)]
    one = lambda p1, q, qd: jnp.stack(tagline_demands(p.taglines, outlets, p1, q, qd))  # noqa: E731
    return np.asarray(jax.jit(jax.vmap(one))(traj.aspd, traj.q, traj.qd))


@pytest.fixture(scope="module")
def mtaps_prototype():
    p = m.preset("prototype", sea="calm", control="mtaps")
    return p


def test_the_linear_loop_is_the_model_s_state_matrix(mtaps_prototype):
    loop = S.linearise(mtaps_prototype)
    np.testing.assert_allclose(loop.A, state_matrix(mtaps_prototype), rtol=1e-12, atol=1e-12)
    assert loop.C.shape == (len(S.OUTPUTS), loop.A.shape[0]) and loop.D.shape == (len(S.OUTPUTS), 9)
    with pytest.raises(m.ParameterError, match="ideal winch"):
        S.linearise(m.set_param(mtaps_prototype, "winch_tau", 0.2))


@pytest.mark.parametrize("rigid", [True, False])
def test_the_linear_response_matches_the_model_in_a_small_harmonic_sea(mtaps_prototype, rigid):
    """0.3 deg of roll, 0.2 deg of pitch and 1 cm of heave at 1.5 rad/s, each with its
    own phase, MTAPS on the prototype: the steady-state amplitude and phase of the
    swing angles and the lines' demands from a full solve against the linear loop's
    transfer function. (The cable's tension is left out: the lines' rectified halves
    add to it a double-frequency part, `analysis.spectral.moments`.)"""
    p = mtaps_prototype if rigid else m.set_param(mtaps_prototype, "rigid_clamp", 0)
    omega = 1.5
    period = 2 * math.pi / omega
    inputs = ((math.radians(0.3), 0.0), (math.radians(0.2), 1.0), (0.01, 2.0))  # amplitude, phase
    sea = m.sinusoids(*[[(a, period, phi)] for a, phi in inputs])  # a sin(omega t + phi)
    ts = jnp.linspace(0.0, 40 * period, 40 * 64 + 1)
    traj = m.simulate(m.with_sea(p, sea), ts, solver=m.SolverConfig(rtol=1e-9, atol=1e-11))
    t = np.asarray(traj.t)
    tail = t > 32 * period  # the transient gone: the loop's slowest decay, 2.3 /s, ends it within a period
    basis = np.stack([np.sin(omega * t[tail]), np.cos(omega * t[tail]), np.ones(tail.sum())], axis=1)
    X = np.array([a * np.exp(1j * phi) for a, phi in inputs])  # a sin(w t + phi) = Im(a e^{i phi} e^{i w t})
    H = S.linearise(p).response(np.array([omega]))[:, :, 0] @ X
    series = {"theta1": traj.q[:, 0], "psi1": traj.q[:, 1], "theta2": traj.q[:, 2], "psi2": traj.q[:, 3],
              **dict(zip(S.OUTPUTS[S.LINES], _demands(p, traj).T))}
    for name, x in series.items():
        (a, b, _), *_ = np.linalg.lstsq(basis, np.asarray(x)[tail], rcond=None)
        ours = complex(a, b)  # Im(H e^{i w t}) = Re H sin(w t) + Im H cos(w t)
        k = S.OUTPUTS.index(name)
        assert abs(ours - H[k]) <= LINEAR_RTOL * abs(H[k]), (name, ours, H[k])


def test_the_estimate_against_the_model_s_counted_line_crossings(mtaps_prototype):
    """MTAPS on the prototype in an irregular sea its lines take inside their band:
    each line's commanded tension, from 16 unseen realisations of 600 s, crosses a
    level 1.5 standard deviations of its demand above its minimum as often as Rice's
    formula on the linear loop's moments says, within the counts' interval and the
    linearisation's error."""
    sea = states.parse_sea("jonswap:Hs=0.25;Tp=4;heading=60", "prototype")
    loop = S.linearise(mtaps_prototype)
    mo = S.moments(loop, sea)
    duration, n = 600.0, 16
    ts = m.save_times(duration, rate=20.0)
    runs = []
    for seed in range(100, 100 + n):
        motion = states.motion(states.with_seed(sea, seed), duration)
        runs.append(m.simulate(m.with_sea(mtaps_prototype, motion), ts))
    f_min = np.asarray(mtaps_prototype.taglines.band[0])
    total = n * duration
    for i, line in enumerate(S.OUTPUTS[S.LINES]):
        level = float(mo.mean[i] + 1.5 * mo.std[i])
        counted = sum(int(S.counted_upcrossings(np.asarray(r.tension_cmd[:, i]) - f_min[i], level)) for r in runs)
        assert counted >= 50, (line, counted)
        estimate = float(S.upcrossing_rate(mo, np.full(len(S.OUTPUTS), level))[i])
        assert estimate == pytest.approx(counted / total, rel=RATE_RTOL), (line, counted, estimate * total)
