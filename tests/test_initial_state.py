"""The initial state estimated with the fit (docs/identification.md, "Initial
state"): initial rates as free parameters, the first window's estimate and its rate
test on records of the independent reference model (data/make_reference_records.py,
`tests/reference.py` integrated by DOP853), and a fit of one of them from a start
30 % off that recovers every parameter and every initial angle and rate."""

import json
import math
import shutil
from pathlib import Path

import pytest

from mtaps_jax._errors import ParameterError
from mtaps_jax.identification.experiments import experiment
from mtaps_jax.identification.problem import _parse_free, with_initial_rates
from mtaps_jax.sea.records import SWING

DATA = Path(__file__).resolve().parent.parent / "data" / "synthetic"
BENT, MIDSWING = "ref_joint_bent", "ref_joint_midswing"
ANGLES = [f"{a}_0" for a in SWING]
RATES = [f"{a}_dot_0" for a in SWING]
MAX_SE = 3.0
"""Every estimate, and every first-window estimate, within three standard errors of
the truth (a 0.3 % chance per Gaussian estimate of a false failure)."""
FIT_DURATION_S = 20.0
"""The CI fit uses the record's first 20 s (2,000 samples a channel, 7.5 periods of
the cable's pendulum, 76 of the joint's mode): 17 s on two cores with one start."""


def _truth(name):
    meta = json.loads((DATA / f"{name}.csv.json").read_text())
    physical = {k: v["value"] for k, v in meta["truth"].items()}
    initial = {f"{k}@{name}": v["value"] for k, v in meta["truth_initial_state"].items()}
    return physical, initial


def test_first_window_estimate_of_the_reference_records():
    """The release with the joint bent is at rest: every rate's test keeps it zero
    (the old quadratic over 7 samples set a rate of several deg/s on such a record);
    the record that starts mid-swing gets every angle and rate within 3 SE of the
    truth, and its larger rates kept."""
    _, bent_truth = _truth(BENT)
    bent = experiment(DATA / f"{BENT}.csv")
    for a in SWING:
        info = bent.initial[a]
        assert info["rate_deg_s"] == 0.0 and info["rate_decision"].startswith("zero"), (a, info)
        assert abs(info["angle_deg"] - bent_truth[f"{a}_0@{BENT}"]) < MAX_SE * info["angle_se_deg"], (a, info)
        assert info["modes_hz"], "the joint's mode is in the regression"
    assert not bent.y0[4:].any()
    _, swing_truth = _truth(MIDSWING)
    swing = experiment(DATA / f"{MIDSWING}.csv")
    kept = 0
    for a in SWING:
        info = swing.initial[a]
        assert abs(info["angle_deg"] - swing_truth[f"{a}_0@{MIDSWING}"]) < MAX_SE * info["angle_se_deg"], (a, info)
        rate = swing_truth[f"{a}_dot_0@{MIDSWING}"]
        assert abs(info["rate_estimate_deg_s"] - rate) < MAX_SE * info["rate_se_deg_s"], (a, info)
        kept += info["rate_deg_s"] != 0.0
    assert kept >= 2  # the cable's 6 and 4 deg/s stand out of their ~1.5 deg/s errors


def _rigid_copy(tmp_path, name=BENT):
    csv = tmp_path / "rigid.csv"
    shutil.copy(DATA / f"{name}.csv", csv)
    meta = json.loads((DATA / f"{name}.csv.json").read_text())
    meta["clamp"] = "rigid"
    csv.with_name("rigid.csv.json").write_text(json.dumps(meta))
    return csv


def test_initial_rates_are_freed_with_the_angles(tmp_path):
    bent = experiment(DATA / f"{BENT}.csv", duration=2.0)
    swing = experiment(DATA / f"{MIDSWING}.csv", duration=2.0)
    exps = [bent, swing]
    # the angles of one record free its rates; "theta1_0" without @ frees it in both
    names = with_initial_rates(["L1"] + [f"{a}@{BENT}" for a in ANGLES], exps)
    assert names == ["L1"] + [f"{a}@{BENT}" for a in ANGLES] + [f"{r}@{BENT}" for r in RATES]
    assert with_initial_rates(["theta1_0"], exps) == ["theta1_0", f"theta1_dot_0@{BENT}", f"theta1_dot_0@{MIDSWING}"]
    # a rate given explicitly is not added again
    assert with_initial_rates(["theta1_0", "theta1_dot_0"], exps) == ["theta1_0", "theta1_dot_0"]
    free, targets = _parse_free(names, exps, {f"psi2_dot_0@{BENT}": 1.5})
    by = {f.name: (f, t) for f, t in zip(free, targets)}
    f, t = by[f"theta1_dot_0@{BENT}"]
    assert (f.unit, f.transform, f.start, t.kind, t.key, t.record) == ("deg/s", "linear", 0.0, "initial", "4", BENT)
    assert by[f"psi2_dot_0@{BENT}"][0].start == 1.5
    # under the rigid clamp the SBP follows the cable: its initial values are not free
    rigid = experiment(_rigid_copy(tmp_path), duration=2.0)
    assert rigid.y0[2] == rigid.y0[0] and rigid.y0[3] == rigid.y0[1]
    assert with_initial_rates([f"{a}@rigid" for a in ANGLES[:2]], [rigid]) == [
        f"{a}@rigid" for a in ANGLES[:2]] + [f"{r}@rigid" for r in RATES[:2]]
    assert [f.name for f in _parse_free(["theta2_0", "theta1_dot_0"], [rigid, bent], None)[0]] == [
        f"theta2_0@{BENT}", "theta1_dot_0@rigid", f"theta1_dot_0@{BENT}"]
    for bad in ("theta2_0@rigid", "psi2_dot_0@rigid"):
        with pytest.raises(ParameterError, match="rigid clamp the SBP follows the cable"):
            _parse_free([bad], [rigid], None)
    with pytest.raises(ParameterError, match="unknown free parameter 'theta3_dot_0'"):
        _parse_free(["theta3_dot_0"], [rigid], None)


def test_fit_of_a_reference_record_from_30_percent_off(tmp_path, capsys):
    """`mtaps identify` on the bent release (made by the reference model, not by the
    fitted one): L1, both dampings and the joint's stiffness from 1.3 x the truth, the
    four initial angles free and their rates freed with them. Every estimate within 3
    SE of the truth, the reduced chi-square within its 99 % range, the fit-quality
    checks passed, and the text and JSON reports say how each initial value was set."""
    from mtaps_jax.cli import main

    physical, initial = _truth(BENT)
    out = tmp_path / "fit.json"
    free = list(physical) + [f"{a}@{BENT}" for a in ANGLES]
    start = ",".join(f"{k}={1.3 * v:g}" for k, v in physical.items())
    assert main(["identify", str(DATA / f"{BENT}.csv"), "--free", ",".join(free), "--start", start,
                 "--duration", f"{FIT_DURATION_S:g}", "--starts", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads(out.read_text())
    truth = {**physical, **initial}
    assert set(result["free"]) == set(free) | {f"{r}@{BENT}" for r in RATES}
    for name in result["free"]:
        e = result["estimates"][name]
        assert e["status"] == "identified" and e["se"] is not None, (name, e)
        assert abs(e["value"] - truth[name]) <= MAX_SE * e["se"], (name, e["value"], e["se"], truth[name])
    q = result["quality"]
    lo, hi = q["reduced_chi2_range99"]
    assert lo <= result["residual_variance"] <= hi and q["passed"], (result["residual_variance"], q["warnings"])
    report = result["initial_state"][BENT]
    for a in SWING:
        for key in (a, f"{a}_dot"):
            row = report[key]
            assert row["source"] == "fitted" and row["se"] == result["estimates"][row["free"]]["se"]
        assert report[f"{a}_dot"]["first_window"]["rate_decision"].startswith("zero")
    assert f"initial state {BENT}: theta1 " in text and "(fitted)" in text
    assert math.isfinite(result["optimizer"]["history"][-1]["cost"])


SINUSOID_RTOL = 1e-3
"""An undamped sinusoid over 300 periods: the discrete sums match the integrals' 2x
to O(1 / samples) and O(1 / periods)."""


def test_the_sinusoid_bound_on_the_standard_errors_freed_phase():
    """The Cramer-Rao ratio the initial-state study sets beside its fits
    (benchmarks/initial_state.py): a frequency estimated with the phase and amplitude
    free has information T^3/12 per unit against T^3/3 with them known, so twice the
    standard error; damping over the record lowers it below 2."""
    from benchmarks.initial_state import sinusoid_se_ratio

    undamped = sinusoid_se_ratio(2 * math.pi, 0.0, 300.0, 100.0)
    assert undamped["frequency"] == pytest.approx(2.0, rel=SINUSOID_RTOL)
    assert undamped["decay"] == pytest.approx(2.0, rel=SINUSOID_RTOL)
    damped = sinusoid_se_ratio(2 * math.pi, 0.05, 60.0, 100.0)  # 3 time constants in the record
    assert 1.0 < damped["frequency"] < undamped["frequency"] and 1.0 < damped["decay"] < undamped["decay"]
