"""Identification: recovery of the synthetic prototype's true parameters, with and
without sensor biases; an uninformed parameter reported as such; noise estimation;
the smoothed excitation; earth-frame angles; and the inputs a fit refuses."""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import notebooks as nbrun
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.identification.experiments import estimate_noise, experiment
from mtaps_jax.identification.identify import identify
from mtaps_jax.identification.problem import _angles_earth
from mtaps_jax.sea.records import read_record

DATA = Path(__file__).resolve().parent.parent / "data" / "synthetic"
TRUTH = json.loads((DATA / "proto_swing.csv.json").read_text())["truth"]
TRUTH = {k: v["value"] for k, v in TRUTH.items()}
FREE = ["L1", "cable_damping", "joint_stiffness", "K", "B"]
START = {k: 1.3 * TRUTH[k] for k in FREE}  # 30 % away from the truth
INITIAL = [f"{a}_0@proto_swing{{}}" for a in ("theta1", "psi1", "theta2", "psi2")]
RELATIVE = {"L1": 0.01, "K": 0.05, "B": 0.05, "cable_damping": 0.10, "joint_stiffness": 0.10}
"""The accuracy each estimate must reach (the requirement, not what the fit gives:
the closing note and docs/identification.md quote the achieved errors)."""
MAX_SE = 3.0
"""Every estimate within three standard errors of the truth."""
REFERENCE_PREFIX = "ref_"
"""The records data/make_reference_records.py makes from the reference model."""


def _check_recovery(fit, suffix=""):
    for k, rel in RELATIVE.items():
        e = fit.estimates[k]
        assert e.status == "identified", (k, e)
        assert abs(e.value - TRUTH[k]) <= rel * TRUTH[k], (k, e.value, TRUTH[k])
        assert e.se is not None and abs(e.value - TRUTH[k]) <= MAX_SE * e.se, (k, e.value, e.se, TRUTH[k])
        assert e.ci95 is not None
        lo, hi = e.ci95
        assert lo is not None and hi is not None and lo < e.value < hi
    # the stated 0.05 deg noise is right, so the reduced chi-square is ~1
    assert fit.reduced_chi2 is not None and 0.9 < fit.reduced_chi2 < 1.1
    assert fit.convergence.converged
    # every fixed parameter is the truth: the residuals are the records' white noise
    q = fit.quality
    assert q["passed"] and q["chi2_consistent"], q["warnings"]


@pytest.fixture(scope="module")
def unbiased_fit():
    names = ["proto_none_table2", "proto_mtaps_table2", "proto_swing"]
    free = FREE + [s.format("") for s in INITIAL]
    # one start: these check the estimator and its error bars; the multi-start has its own tests. The
    # release's rates held (zero, as the window's estimate finds them): the freed rates have their own
    # tests (tests/test_initial_state.py, the notebook's), and nine parameters fit in two thirds the time
    return identify([DATA / f"{n}.csv" for n in names], free, start=START, starts=1, progress=None,
                    fix_initial_rates=True)


def test_recovers_the_truth_from_three_records(unbiased_fit):
    _check_recovery(unbiased_fit)
    swing = json.loads((DATA / "proto_swing.csv.json").read_text())["description"]
    assert "theta1 8 deg" in swing
    assert abs(unbiased_fit.estimates["theta1_0@proto_swing"].value - 8.0) < 0.05


def test_fixed_parameters_stay_fixed(unbiased_fit):
    """The fitted curves are the model with the estimates and the records' fixed
    values: re-simulating so reproduces them, and the fixed values are the metadata's."""
    est = {k: v.value for k, v in unbiased_fit.estimates.items()}
    e = next(x for x in unbiased_fit.experiments if x.name == "proto_mtaps_table2")
    meta = read_record(DATA / "proto_mtaps_table2.csv").metadata["parameters"]
    assert float(e.params.bodies.joint_damping) == meta["joint_damping"]["value"]
    assert float(e.params.crane.base_offset[2]) == meta["Lz"]["value"]
    p = e.params
    for k in FREE:
        p = m.set_param(p, k, est[k])
    tr = m.simulate(p, jnp.asarray(e.ts), jnp.asarray(e.y0))
    np.testing.assert_allclose(np.asarray(tr.q), unbiased_fit.fitted[e.name][:, :4], atol=1e-6)


def test_recovers_the_truth_and_biases_from_biased_records():
    names = ["proto_none_table2_bias", "proto_mtaps_table2_bias", "proto_swing_bias"]
    biases = [f"bias_{a}" for a in ("theta1", "psi1", "theta2", "psi2")]
    free = FREE + biases + [s.format("_bias") for s in INITIAL]
    fit = identify([DATA / f"{n}.csv" for n in names], free, start=START, starts=1, progress=None,
                   fix_initial_rates=True)  # as `unbiased_fit`'s
    _check_recovery(fit)
    truth = json.loads((DATA / "proto_swing_bias.csv.json").read_text())["bias_deg"]
    for b in biases:
        e = fit.estimates[b]
        assert e.se is not None and abs(e.value - truth[b[5:]]) <= MAX_SE * e.se, (b, e, truth)


def test_gain_in_an_uncontrolled_record_is_unidentifiable():
    fit = identify([DATA / "proto_none_table2.csv"], ["L1", "K"], start={"L1": 1.25}, duration=10.0,
                   horizons=(), progress=None)
    k = fit.estimates["K"]
    assert k.status == "unidentifiable" and k.se is None and k.ci95 is None
    assert any("K" in w and "cannot identify" in w for w in fit.warnings)
    assert fit.estimates["L1"].status == "identified"
    assert fit.jacobian["rank"] == 1
    # the JSON report is made from the attributes: strict JSON, the same values, `fit[key]` its entries
    doc = json.loads(json.dumps(fit.result, allow_nan=False))
    assert doc["free"] == fit.free == ["L1", "K"] and doc["residual_variance"] == fit.reduced_chi2
    assert doc["estimates"]["L1"]["value"] == fit.estimates["L1"].value and doc["estimates"]["K"]["se"] is None
    assert doc["correlation"]["matrix"][0][1] is None and np.isnan(fit.correlation[0, 1])  # K unidentifiable
    assert doc["optimizer"]["converged"] == fit.convergence.converged and fit["warnings"] == list(fit.warnings)


NOISE_REL_TOL = 0.05
"""Third-difference noise estimate on 6,000 samples: the MAD's sampling error is
~1.6 % (1-sigma), so 5 % is a 3-sigma bound."""


def test_noise_estimate_from_third_differences():
    rng = np.random.default_rng(0)
    t = np.arange(6000) / 100.0
    signal = 0.1 * np.sin(2 * np.pi * 0.4 * t) + 0.05 * np.sin(2 * np.pi * 0.1 * t)
    for sigma in (1e-3, 1e-2):
        est = estimate_noise(signal + rng.normal(0, sigma, t.size))
        assert abs(est / sigma - 1) < NOISE_REL_TOL


EXCITATION_ACC_TOL = 2e-4
"""rad/s^2: the smoothed spline's angular acceleration against the analytic one of a
6 deg, 10 s roll (peak 0.041 rad/s^2): under 0.5 %, where interpolating the rounded
100 Hz samples themselves errs by ~1e-2 rad/s^2."""


def test_smoothed_excitation_recovers_the_platform_acceleration(tmp_path):
    t = np.round(np.arange(0, 30.0, 0.01), 2)
    roll = 6.0 * np.sin(np.pi * t / 5)
    pitch = 4.0 * np.sin(np.pi * t / 6)
    theta = np.zeros_like(t)
    rows = "\n".join(f"{a:.2f},{b:.5f},{c:.5f},{d:.5f}" for a, b, c, d in zip(t, roll, pitch, theta))
    path = tmp_path / "plat.csv"
    path.write_text("time [s],roll [deg],pitch [deg],theta1 [deg]\n" + rows + "\n")
    (tmp_path / "plat.csv.json").write_text("{}")
    rec = read_record(path)
    tt = jnp.linspace(1.0, 29.0, 500)
    exact = np.radians(-6.0 * (np.pi / 5) ** 2 * np.sin(np.pi * np.asarray(tt) / 5))
    smooth = np.asarray(jax.vmap(lambda x: rec.ship_motion().motion(x)[2][0])(tt))
    raw = np.asarray(jax.vmap(lambda x: rec.ship_motion(None).motion(x)[2][0])(tt))
    assert np.max(np.abs(smooth - exact)) < EXCITATION_ACC_TOL
    assert np.max(np.abs(raw - exact)) > 10 * EXCITATION_ACC_TOL  # why the smoothing is there


EARTH_TOL_DEG = 0.05
"""A pendulum under a 200 s roll hangs within ~0.01 deg of the vertical (its period is
~2.3 s: (2.3 / 200)^2 x 5 deg); 0.05 deg leaves room for the transient."""


def test_earth_frame_angles_of_a_quasi_static_pendulum():
    """Under a very slow roll the hanging ASPD is vertical in the earth frame, while in
    the crane frame its out-of-plane angle follows the roll."""
    p = m.preset("prototype", "calm", "none")
    p = m.with_sea(p, m.sinusoids(roll=[(math.radians(5.0), 200.0, 0.0)]))
    p = m.set_param(p, "cable_damping", 20.0)  # damp the start-up transient
    ts = m.save_times(60.0, 5.0)
    tr = m.simulate(p, ts)
    earth = np.degrees(np.asarray(_angles_earth(p, tr.t, tr.q)))
    crane = np.degrees(np.asarray(tr.q))
    roll = np.degrees(np.asarray(tr.ship[:, 0]))
    late = ts > 20.0
    assert np.max(np.abs(earth[late][:, [0, 1]])) < EARTH_TOL_DEG
    assert np.max(np.abs(np.abs(crane[late, 1]) - np.abs(roll[late]))) < 0.1
    assert np.max(np.abs(roll[late])) > 3.0


def test_experiment_reads_the_metadata():
    e = experiment(DATA / "proto_mtaps_table2.csv")
    assert e.channels == ("theta1", "psi1", "theta2", "psi2", "tension_F", "tension_N", "tension_S", "tension_K")
    assert e.sigma_source == ("metadata",) * 8
    np.testing.assert_allclose(e.sigma[:4], math.radians(0.05))
    assert float(e.params.taglines.enabled) == 1.0 and e.params.smooth
    assert float(e.params.bodies.L1) == 1.2  # the nominal value, not the truth
    short = experiment(DATA / "proto_mtaps_table2.csv", duration=5.0, channels=["theta1"])
    assert short.ts[-1] == pytest.approx(5.0) and short.data.shape == (501, 1)


def _copy_record(tmp_path, name="proto_swing", **meta_changes):
    src = DATA / f"{name}.csv"
    dst = tmp_path / f"{name}.csv"
    dst.write_text(src.read_text())
    meta = json.loads((DATA / f"{name}.csv.json").read_text())
    for k, v in meta_changes.items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    (tmp_path / f"{name}.csv.json").write_text(json.dumps(meta))
    return dst


@pytest.mark.parametrize(
    "free, match",
    [
        (["nope"], "unknown free parameter 'nope'"),
        (["K@elsewhere"], "no record named 'elsewhere'"),
        (["bias_tension_F"], "no fitted channel 'tension_F'"),
        (["feedforward"], "switch"),
        (["L1", "L1"], "given twice"),
        ([], "no free parameter"),
    ],
)
def test_bad_free_parameters(free, match):
    with pytest.raises(m.ParameterError, match=match):
        identify([DATA / "proto_swing.csv"], free, duration=1.0, progress=None)


def test_bad_starts_and_metadata(tmp_path):
    rec = DATA / "proto_swing.csv"
    with pytest.raises(m.ParameterError, match="positive start"):
        identify([rec], ["L1"], start={"L1": 0.0}, duration=1.0, progress=None)
    with pytest.raises(m.ParameterError, match="not free: K"):
        identify([rec], ["L1"], start={"K": 1.0}, duration=1.0, progress=None)
    with pytest.raises(m.ParameterError, match="no column 'tension_F'"):
        experiment(rec, channels=["tension_F"])
    with pytest.raises(m.ParameterError, match="'preset' must be one of"):
        experiment(_copy_record(tmp_path, preset=None))
    bad = _copy_record(tmp_path, parameters={"L1": {"value": 1.2, "unit": "ft"}})
    with pytest.raises(m.ParameterError, match=r"parameters.L1: unit 'ft'"):
        experiment(bad)
    bad = _copy_record(tmp_path, parameters={"Lq": {"value": 1.2, "unit": "m"}})
    with pytest.raises(m.ParameterError, match="unknown parameter 'Lq'"):
        experiment(bad)
    bad = _copy_record(tmp_path, noise={"theta1": -1})
    with pytest.raises(m.ParameterError, match="noise.theta1: must be a positive number"):
        experiment(bad)
    with pytest.raises(m.ParameterError, match="leaves 1 samples"):
        experiment(rec, duration=0.001)


ROUND_TRIP_REL_TOL = 1e-3
"""A noise-free simulated record gives the value back to the solver's accuracy; 0.1 %
leaves room for the smoothing of the platform angles (their spline, not the formula,
drives the fit)."""


def test_cli_round_trip_from_a_simulated_record(tmp_path, capsys):
    from mtaps_jax.cli import main

    rec = tmp_path / "sim.csv"
    assert main(["simulate", "--set", "L1=1.3", "--duration", "12", "--save-rate", "50",
                 "--initial-deg", "theta1=4,psi1=2,theta2=4,psi2=2", "--csv", str(rec)]) == 0
    assert json.loads(rec.with_name("sim.csv.json").read_text())["clamp"] == "rigid"  # the presets' clamp
    out, plot, corr = tmp_path / "fit.json", tmp_path / "fit.png", tmp_path / "corr.png"
    args = ["identify", str(rec), "--free", "L1", "--start", "L1=1.2", "--channels", "theta1,psi1",
            "--out", str(out), "--plot", str(plot), "--corr-plot", str(corr), "--quiet"]
    assert main(args) == 0
    result = json.loads(out.read_text())
    assert result["schema_version"] == 4
    assert abs(result["estimates"]["L1"]["value"] - 1.3) < ROUND_TRIP_REL_TOL * 1.3
    assert result["fit"]["sim"]["theta1"]["sigma_source"] == "estimated"
    assert plot.read_bytes()[:4] == b"\x89PNG" and corr.read_bytes()[:4] == b"\x89PNG"
    # nothing is overwritten without --force, and the refusal comes before any work
    before = out.read_text()
    capsys.readouterr()
    assert main(args) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == before


def test_a_table_without_axes_means_one_rotation_centre(tmp_path):
    """A whole parameter table that predates the roll and pitch axes is read with both
    axes at 0, not with the preset's; a partial table takes the preset's."""
    import shutil

    prototype = m.preset("prototype")
    assert float(prototype.crane.pitch_axis_z) != 0.0  # else the test shows nothing
    for drop, expected in (({"roll_axis_z", "pitch_axis_z"}, 0.0),
                           ({"roll_axis_z", "pitch_axis_z", "Lz"}, float(prototype.crane.pitch_axis_z))):
        csv = tmp_path / "old.csv"
        shutil.copy(DATA / "proto_swing.csv", csv)
        meta = json.loads((DATA / "proto_swing.csv.json").read_text())
        meta["parameters"] = {k: v for k, v in meta["parameters"].items() if k not in drop}
        (tmp_path / "old.csv.json").write_text(json.dumps(meta))
        e = experiment(csv)
        assert float(e.params.crane.pitch_axis_z) == expected
        assert float(e.params.crane.roll_axis_z) == (0.0 if expected == 0.0 else float(prototype.crane.roll_axis_z))
        # the preset's fitted axes are worth a warning; the single centre is not
        assert len(e.warnings) == (0 if expected == 0.0 else 1)


@pytest.mark.parametrize(
    "args, match",
    [
        (["identify", str(DATA / "proto_swing.csv"), "--free", "L9"], "unknown free parameter 'L9'"),
        (["identify", str(DATA / "proto_swing.csv")], "name the free parameters"),
        (["identify", "--free", "L1"], "give at least one record"),
        (["identify", "missing.csv", "--free", "L1"], "missing.csv: no such record file"),
        (["identify", "--table2", str(DATA / "proto_swing.csv")], "give no record files"),
        (["identify", "--table2", "--free", "nope"], "unknown free parameter 'nope'"),
        (["identify", "--table2", "--free", "K,joint_stiffness"], "the rigid clamp has no joint to fit"),
        (["identify", str(DATA / "proto_swing.csv"), "--free", "L1", "--clamp", "joint"], "--clamp is for --table2"),
        (["identify", "--table2", "--validate", str(DATA / "proto_swing.csv")], "--table2 fits no record"),
        (["identify", str(DATA / "proto_swing.csv"), "--free", "L1", "--validate", "missing.csv"],
         "missing.csv: no such record file"),
    ],
)
def test_cli_identify_bad_input(args, match, capsys):
    from mtaps_jax.cli import main

    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_synthetic_records_regenerate_exactly(tmp_path):
    """data/make_synthetic.py (seeded) rewrites every committed record byte for byte."""
    import subprocess
    import sys

    script = DATA.parent / "make_synthetic.py"
    r = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # the records of data/make_reference_records.py (the reference model's) are not this script's
    committed = sorted(p.name for p in DATA.iterdir() if not p.name.startswith(REFERENCE_PREFIX))
    assert sorted(p.name for p in tmp_path.iterdir()) == committed and len(committed) == 20
    for name in committed:
        assert (tmp_path / name).read_bytes() == (DATA / name).read_bytes(), name


def test_unbounded_interval_is_null_not_infinity():
    """A log-scaled parameter with a huge standard error has an interval beyond float
    range: its bound is null, so the result stays strict JSON."""
    from mtaps_jax.identification.estimate import FreeParameter, uncertainty

    free = [FreeParameter("a", 1.0, "1"), FreeParameter("b", 1.0, "1")]
    J = np.array([[1.0, 0.0], [0.0, 1e-5], [1.0, 0.0]])  # b barely informed (SE ~1e5 in log)
    report = uncertainty(J, np.array([0.1, -0.1, 0.05]), np.zeros(2), free)
    assert report["estimates"]["b"]["ci95"][1] is None
    json.dumps(report, allow_nan=False)


def test_a_second_fit_compiles_nothing_new(unbiased_fit, caplog):
    """The same problem from another start reuses every compiled function (the
    residual, its Jacobian, the validity and prediction passes): the second fit in a
    process pays no compilation."""
    names = ["proto_none_table2", "proto_mtaps_table2", "proto_swing"]
    free = FREE + [s.format("") for s in INITIAL]
    start = {k: 1.2 * TRUTH[k] for k in FREE}
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level("WARNING"):
            fit = identify([DATA / f"{n}.csv" for n in names], free, start=start, starts=1, progress=None,
                           fix_initial_rates=True)  # `unbiased_fit`'s problem
    finally:
        jax.config.update("jax_log_compiles", False)
    compiled = [r.getMessage().splitlines()[0] for r in caplog.records if "Compiling" in r.getMessage()]
    assert not compiled, compiled  # (jax_log_compiles logs "Compiling <name> ..." at WARNING)
    # the same minimum: within a unit of chi-square (~96,000 weighted residuals)
    assert fit.cost == pytest.approx(unbiased_fit.cost, abs=1.0)


def test_synthetic_records_notebook(tmp_path, monkeypatch):
    results = (
        "{'plain': rows, 'bias': rows_bias, 'duration': DURATION, 'k': fit_k.result['estimates']['K'],"
        " 'k_length': fit_k.result['estimates']['L1'], 'k_rank': fit_k.result['jacobian']['rank'],"
        " 'k_warnings': fit_k.result['warnings'],"
        " 'ref': rows_ref, 'ref_initial': fit_ref.result['initial_state'][REF], 'study': study['summary'],"
        " 'ref_chi2': fit_ref.result['quality']['chi2_consistent'],"
        " 'converged': [f.result['optimizer']['converged'] for f in (fit, fit_bias)]}"
    )
    nb, out = nbrun.execute("01_synthetic_records.ipynb", tmp_path, monkeypatch, results)
    assert out["duration"] == float(nbrun.setting("01_synthetic_records.ipynb", "MTAPS_NB_DURATION"))
    text = nbrun.text(nb)
    assert text.count("error within 2 SE") == 3  # the three estimate tables
    assert text.count("within 1 % of the truth") == 3
    assert nbrun.images(nb) >= 4  # fit and correlation figures, inline, for both fits
    angles = ("theta1", "psi1", "theta2", "psi2")
    swing = [f"{a}_0@proto_swing" for a in angles]
    rates = [f"{a}_dot_0@proto_swing" for a in angles]  # freed with the angles
    physical = ["L1", "cable_damping", "joint_stiffness", "K", "B"]
    biases = [f"bias_{a}" for a in angles]
    assert list(out["plain"]) == physical + swing + rates
    assert list(out["bias"]) == physical + [f"{s}_bias" for s in swing] + biases + [f"{s}_bias" for s in rates]
    assert out["converged"] == [True, True]
    for rows in (out["plain"], out["bias"]):
        for name, r in rows.items():
            assert r["truth"] is not None, name  # every free parameter has its truth in the table
            assert r["status"] == "identified", (name, r)
            # The SEs cover the errors (tests of identify check the 1 % accuracy of full fits).
            assert abs(r["err_se"]) < 4.0, (name, r)
        assert abs(rows["L1"]["err_pct"]) < 1.0
    # the reference model's rigid record: the cable's initial angles free their rates
    ref = "ref_rigid_midswing"
    assert list(out["ref"]) == ["L1", "cable_damping"] + [f"{a}_0@{ref}" for a in angles[:2]] + [
        f"{a}_dot_0@{ref}" for a in angles[:2]]
    for name, r in out["ref"].items():
        assert r["status"] == "identified" and abs(r["err_se"]) < 4.0, (name, r)
    assert out["ref_initial"]["theta1_dot"]["source"] == "fitted"
    # the SBP follows the cable: its initial values are the cable's, in the fit and the report
    assert out["ref_initial"]["psi2_dot"]["source"] == f"fitted psi1_dot_0@{ref} (rigid clamp)"
    assert out["ref_initial"]["psi2"]["value"] == out["ref_initial"]["psi1"]["value"]
    assert out["ref_chi2"]
    assert set(out["study"]) == {"ref_joint_bent", "ref_joint_midswing", ref}
    assert "fits passed; largest |error| / SE" in text
    k = out["k"]
    assert k["status"] == "unidentifiable" and k["se"] is None and k["ci95"] is None
    assert any("cannot identify K" in w for w in out["k_warnings"])
    assert out["k_length"]["status"] == "identified" and out["k_rank"] == 1


def test_a_fit_at_a_bound_names_that_bound():
    from mtaps_jax.identification.identify import _nearer_bound
    from mtaps_jax.identification.problem import model_parameter

    f = model_parameter("L1", 1.2, m.preset("prototype"))
    assert _nearer_bound(f, f.to_internal(0.5), 0.5, 3.0) == 0.5
    assert _nearer_bound(f, f.to_internal(3.0), 0.5, 3.0) == 3.0
