"""Starts from the data and the multi-start: spectral peaks against known modes, the
initial state from the first samples, the spectral start on the joint rig's records
(docs/identification.md, "Starts"), and the batched Levenberg-Marquardt against
single starts on a problem with local minima."""

import math
from pathlib import Path

import numpy as np
import pytest

from mtaps_jax.identification import starts as S
from mtaps_jax.identification.estimate import FreeParameter, least_squares
from mtaps_jax.identification.experiments import experiment
from mtaps_jax.identification.identify import _data_start
from mtaps_jax.identification.problem import _parse_free

DATA = Path(__file__).resolve().parent.parent / "data" / "synthetic"
JOINT_TRUTH = {"L1": 1.23, "cable_damping": 0.12, "joint_stiffness": 800.0, "joint_damping": 0.3}
"""data/make_synthetic.py's JOINT_TRUTH: the joint rig's values."""
PEAK_TOLERANCE = 2e-3
"""Relative error allowed on a mode's frequency from a 60 s record at 100 Hz: the
record resolves 1/60 Hz, the interpolated peak a few hundredths of that; a damped
mode's peak also sits slightly off its damped frequency (window weighting)."""
L1_TOLERANCE = 0.01
STIFFNESS_TOLERANCE = 0.05
"""The spectral start's accuracy targets: the linearised model's frequencies differ
from the records' (the swing's amplitude shifts them by ~0.1 % at 8 deg), and the
stiffness goes as the square of the joint mode's frequency."""


def _record(rng, t, modes, forced=(), noise=0.05):
    y = np.zeros_like(t)
    for f, zeta, a in modes:
        w = 2 * math.pi * f
        y += a * np.exp(-zeta * w * t) * np.cos(w * math.sqrt(1 - zeta**2) * t)
    for f, a in forced:
        y += a * np.sin(2 * math.pi * f * t + 0.3)
    return y + rng.normal(0.0, noise, t.size)


def test_peaks_of_damped_modes_without_the_forced_lines():
    rng = np.random.default_rng(0)
    t = np.arange(6000) / 100.0
    modes = [(0.376, 0.001, 5.0), (3.96, 0.005, 0.3)]
    forced = [(0.1, 4.0), (1 / 12, 3.0)]
    y = _record(rng, t, modes, forced)
    peaks = S.spectral_peaks(t, y, excitation=[0.1, 1 / 12])
    found = sorted(p.frequency_hz for p in peaks)
    assert len(found) == 2, found
    for f, (true, zeta, _) in zip(found, modes):
        assert f == pytest.approx(true * math.sqrt(1 - zeta**2), rel=PEAK_TOLERANCE)
    # without the excitation's frequencies, the forced lines would be read as modes
    naive = S.spectral_peaks(t, y)
    assert any(abs(p.frequency_hz - 0.1) < 0.01 or abs(p.frequency_hz - 1 / 12) < 0.01 for p in naive)


def test_noise_alone_has_no_peak():
    rng = np.random.default_rng(1)
    t = np.arange(6000) / 100.0
    assert S.spectral_peaks(t, rng.normal(0.0, 0.05, t.size)) == []


def test_a_sideband_and_leakage_are_not_modes():
    rng = np.random.default_rng(2)
    t = np.arange(6000) / 100.0
    fast, slow = 3.9, 0.376
    # a fast mode modulated by the slow swing: lines at fast +- slow
    y = 8.0 * np.cos(2 * math.pi * slow * t) + 0.5 * (1 + 0.5 * np.cos(2 * math.pi * slow * t)) * np.cos(
        2 * math.pi * fast * t) + rng.normal(0.0, 0.05, t.size)
    found = sorted(p.frequency_hz for p in S.spectral_peaks(t, y))
    assert len(found) == 2 and found[0] == pytest.approx(slow, rel=PEAK_TOLERANCE)
    assert found[1] == pytest.approx(fast, rel=PEAK_TOLERANCE)


def test_initial_state_from_the_first_samples():
    rng = np.random.default_rng(3)
    t = np.arange(20) / 100.0
    angle, rate = 0.14, 0.8  # rad, rad/s
    y = angle + rate * t - 0.5 * 3.0 * t**2 + rng.normal(0.0, 1e-4, t.size)
    est = S.initial_state(t, y)
    assert abs(est.angle - angle) < 4 * est.angle_se and abs(est.rate - rate) < 4 * est.rate_se
    assert est.rate_se < 0.05 and est.rate_kept
    # a release from rest: a rate within its noise is zero
    y0 = angle - 0.5 * 3.0 * t**2 + rng.normal(0.0, 1e-3, t.size)
    assert S.initial_state(t, y0).rate == 0.0


FAST_HZ, SLOW_HZ = 3.96, 0.376
"""The joint rig's relative mode and the cable's pendulum (data/make_synthetic.py)."""
FAST_DAMPING = 0.01
"""The joint mode's damping ratio, twice the joint rig's 0.46 %: its decay over the
window is what the regression's t cos, t sin columns follow."""


def _bent_release(rng, t, rate_slow=0.0, noise=0.05):
    """deg: a release with the joint bent: the slow swing from 3 deg plus the joint's
    mode of 2 deg, both from rest, unless the slow swing starts at `rate_slow` deg/s."""
    ws, wf, zeta = 2 * math.pi * SLOW_HZ, 2 * math.pi * FAST_HZ, FAST_DAMPING
    wd = wf * math.sqrt(1 - zeta**2)
    joint = 2.0 * np.exp(-zeta * wf * t) * (np.cos(wd * t) + zeta * wf / wd * np.sin(wd * t))  # from rest
    y = 3.0 * np.cos(ws * t) + rate_slow / ws * np.sin(ws * t) + joint
    return y + rng.normal(0.0, noise, t.size)


def test_initial_rate_of_a_bent_release_is_zero_and_a_swing_is_found():
    """A release with the joint bent (the joint's 4 Hz mode at 2 deg) is at rest: the
    regression over two of its periods keeps every rate zero in all of 200 seeded
    records' 4 rates (the family-wise level is 1 %, so one false rate in 200 records
    is possible but more than three is not: P < 2e-4); a quadratic over its first 7
    samples does not. A swing started at 10 deg/s is found within 3 SE."""
    t = np.arange(200) / 100.0
    n = S.initial_samples(0.01, FAST_HZ)
    assert n == 52  # two periods of the fast mode
    false = 0
    for seed in range(200):
        rng = np.random.default_rng(100 + seed)
        for _ in range(4):
            est = S.initial_state(t[:n], np.radians(_bent_release(rng, t))[:n], modes_hz=[SLOW_HZ, FAST_HZ], tests=4)
            false += est.rate_kept
    assert false <= 3, false
    # the old estimate: a quadratic over 7 samples, 3 SE per rate
    rng = np.random.default_rng(7)
    y = np.radians(_bent_release(rng, t))[:7]
    X = np.stack([np.ones(7), t[:7], t[:7] ** 2], axis=1)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    assert abs(math.degrees(coef[1])) > 1.0  # the joint's curvature read as a rate (deg/s)
    rng = np.random.default_rng(8)
    est = S.initial_state(t[:n], np.radians(_bent_release(rng, t, rate_slow=10.0))[:n],
                          modes_hz=[SLOW_HZ, FAST_HZ], tests=4)
    assert est.rate_kept and abs(math.degrees(est.rate) - 10.0) < 3 * math.degrees(est.rate_se)
    assert est.modes_hz == (FAST_HZ,)  # the slow swing is the cubic's


@pytest.fixture(scope="module")
def joint_records():
    return [experiment(DATA / f"{n}.csv") for n in ("proto_joint_swing", "proto_joint_table2")]


FREE = ["L1", "cable_damping", "joint_stiffness", "joint_damping"]


@pytest.mark.parametrize("factor", [1.3, 2.0])
def test_spectral_start_recovers_the_cable_and_the_joint(joint_records, factor):
    start = {k: v * factor for k, v in JOINT_TRUTH.items()}
    fp, tg = _parse_free(FREE, joint_records, start)
    report, first, values = _data_start(joint_records, fp, tg, {})
    assert list(first) == list(values)  # nothing explicit: the start is the data's
    got = dict(zip(FREE, values))
    assert got["L1"] == pytest.approx(JOINT_TRUTH["L1"], rel=L1_TOLERANCE)
    assert got["joint_stiffness"] == pytest.approx(JOINT_TRUTH["joint_stiffness"], rel=STIFFNESS_TOLERANCE)
    # the dampings have no frequency of their own: they keep their starts
    assert got["cable_damping"] == start["cable_damping"] and got["joint_damping"] == start["joint_damping"]
    assert set(report["parameters"]) == {"L1", "joint_stiffness"}
    # the forced record alone: no joint mode is seen, so the stiffness keeps its start
    fp1, tg1 = _parse_free(FREE, joint_records[1:], start)
    report1, _, values1 = _data_start(joint_records[1:], fp1, tg1, {})
    assert values1[0] == pytest.approx(JOINT_TRUTH["L1"], rel=L1_TOLERANCE)
    assert values1[2] == start["joint_stiffness"] and "joint_stiffness" not in report1["parameters"]
    # an explicit start is held where it is given; the others are searched with it
    _, held, data = _data_start(joint_records, fp, tg, {"L1": start["L1"]})
    assert held[0] == start["L1"] and data[0] == pytest.approx(JOINT_TRUTH["L1"], rel=L1_TOLERANCE)


def test_records_of_two_structures_are_linearised_apart(joint_records, tmp_path):
    """A joint record and a rigid-clamp record (static fields differ) fitted together:
    the spectral start and the mode range linearise each structure on its own."""
    import json
    import shutil

    rigid = tmp_path / "rigid_rig.csv"
    shutil.copy(DATA / "proto_joint_table2.csv", rigid)
    meta = json.loads((DATA / "proto_joint_table2.csv.json").read_text())
    meta["clamp"] = "rigid"
    (tmp_path / "rigid_rig.csv.json").write_text(json.dumps(meta))
    exps = [joint_records[0], experiment(rigid)]
    assert exps[1].params.rigid_clamp and not exps[0].params.rigid_clamp
    fp, tg = _parse_free(FREE, exps, None)
    _, _, values = _data_start(exps, fp, tg, {})
    assert values[0] == pytest.approx(JOINT_TRUTH["L1"], rel=3 * L1_TOLERANCE)  # the rigid model's pendulum
    from mtaps_jax.identification.identify import _mode_range

    fast, slow = _mode_range(exps, [f.start for f in fp], fp, tg)
    assert 3.0 < fast < 6.0 and 0.3 < slow < 0.45


# --- the batched Levenberg-Marquardt ---

T = np.linspace(0.0, 10.0, 400)
OMEGA, PHASE = 2.0, 0.4
Y = np.sin(OMEGA * T + PHASE)


def _residual(values, args):
    import jax.numpy as jnp

    return (jnp.sin(values[0] * jnp.asarray(T) + values[1]) - jnp.asarray(Y)) / 0.05


FREE_TOY = [FreeParameter("omega", 1.0, "rad/s", "log"), FreeParameter("phase", 0.0, "rad", "linear")]


def test_multi_start_finds_what_a_single_start_misses():
    stages = [None]
    single = least_squares(_residual, [FreeParameter("omega", 3.1, "rad/s", "log"), FREE_TOY[1]], stages,
                           progress=None)
    assert abs(math.exp(single.u[0]) - OMEGA) > 0.1  # a wrong minimum: a sinusoid's frequency fit
    starts = np.array([[3.1, 0.0], [2.5, 0.0], [2.1, 0.5], [1.2, 0.0]])
    multi = least_squares(_residual, FREE_TOY, stages, starts=starts, progress=None)
    assert math.exp(multi.u[0]) == pytest.approx(OMEGA, rel=1e-8)
    assert len(multi.starts) == 4 and sum(s.get("best", False) for s in multi.starts) == 1
    # each start in the batch ends where it ends alone
    for row, entry in zip(starts, multi.starts):
        alone = least_squares(_residual, [FreeParameter("omega", row[0], "rad/s", "log"),
                                          FreeParameter("phase", row[1], "rad", "linear")], stages, progress=None)
        assert entry["final_cost"] == pytest.approx(float(alone.r @ alone.r), rel=1e-9)


def test_shared_stages_keep_the_best():
    stages = [np.zeros(1), np.ones(1)]
    starts = np.array([[3.1, 0.0], [2.1, 0.5], [1.2, 0.0]])
    sol = least_squares(lambda v, a: _residual(v, None), FREE_TOY, stages, starts=starts, shared_stages=1, keep=1,
                        progress=None)
    kept = [s for s in sol.starts if s["final_cost"] is not None]
    assert len(kept) == 1 and all(s["shared_cost"] is not None for s in sol.starts)
    assert kept[0]["shared_cost"] == min(s["shared_cost"] for s in sol.starts)
    assert math.exp(sol.u[0]) == pytest.approx(OMEGA, rel=1e-8)


# One of the ten seeded rough starts of `python -m benchmarks.identify_starts` (which
# fits all ten in both modes on the full 60 s records: benchmarks/identify_starts.md),
# fitted here in both modes on the joint rig's first ROUGH_DURATION_S.
ROUGH_START = 7
ROUGH_DURATION_S = 30.0
"""Half the records: the defaults still recover this start and the start alone still
ends in a wrong minimum that the fit-quality checks flag (measured 2026-12-22: z within
1.1 against up to 42, reduced chi-square 0.99 and 1.02), in 86 and 102 s in two runs
of the suite (.ci/run, 2 workers) against 134 s on the full records."""
HOLD_RATES = {"fix_initial_rates": True}
"""Both fits hold the swing's initial rates at the first window's estimate (zero, the
truth), the nine-parameter problem this start was chosen on: with the rates free the
start alone recovers it too (their freedom changes the landscape)."""


@pytest.mark.slow
def test_a_rough_start_recovered_on_defaults_and_warned_without():
    from benchmarks import identify_starts as bs

    start = bs.draw_starts(ROUGH_START + 1)[ROUGH_START]
    assert all(bs.FACTORS[0] <= start[k] / v <= bs.FACTORS[1] for k, v in bs.PHYSICAL.items())
    defaults = bs.one_fit(start, "defaults", duration=ROUGH_DURATION_S, **HOLD_RATES)
    assert defaults["recovered"], (defaults["z"], defaults["reduced_chi2"])
    assert defaults["reduced_chi2"] < bs.CHI2_LIMIT and not defaults["warned"]
    off = bs.one_fit(start, "off", duration=ROUGH_DURATION_S, **HOLD_RATES)  # the start alone, fixed windows
    assert not off["recovered"] and off["warned"], (off["z"], off["reduced_chi2"])
