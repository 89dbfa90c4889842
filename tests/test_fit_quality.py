"""Fit quality and uncertainty: the Ljung-Box test, the checks of a correct fit and of
one with a wrong fixed parameter, --strict, the covariance, the identifiability of a
signed parameter near zero, validation records and the sidecar-omission warning.

The fits are kept to two problem structures (each compiles once, ~15 s): 10 s of
the uncontrolled Table 2 record, with L1 free (the correct fit, validated) or held
(5 % off), the cable damping and theta1's initial angle free in both.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.identification.experiments import experiment
from mtaps_jax.identification.identify import identify
from mtaps_jax.identification.problem import FIT_SOLVER, _predict_jit
from mtaps_jax.identification.quality import autocorrelation, ljung_box, ljung_box_lags

DATA = Path(__file__).resolve().parent.parent / "data" / "synthetic"
DURATION = 10.0
NOISE_DEG = 0.05
TRUE_L1 = 1.23
WRONG_L1 = 0.95 * TRUE_L1
"""The fixed cable length of the misspecified fit: 5 % short."""


def _ljung_box_direct(x, h):
    """The textbook formula, term by term."""
    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    c0 = sum(v * v for v in x)
    q = 0.0
    for k in range(1, h + 1):
        rk = sum(x[t] * x[t + k] for t in range(n - k)) / c0
        q += rk * rk / (n - k)
    return n * (n + 2) * q


def test_ljung_box_statistic_against_the_formula():
    rng = np.random.default_rng(1)
    x = rng.normal(size=300)
    q, p = ljung_box(x, 12)
    assert q == pytest.approx(_ljung_box_direct(x, 12), rel=1e-12)
    from scipy import stats

    assert p == pytest.approx(stats.chi2.sf(q, 12), rel=1e-12)
    # an alternating series: r_k = (-1)^k (n - k) / n exactly
    n = 50
    alt = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    r = autocorrelation(alt, 5)
    np.testing.assert_allclose(r, [(-1) ** k * (n - k) / n for k in range(6)], atol=1e-14)
    assert ljung_box_lags(6000) == 20 and ljung_box_lags(50) == 10 and ljung_box_lags(3) == 1


WHITE_SERIES = 4000
"""White series of the size test: at alpha 0.05 the rejections are binomial, 200 +- 14
(1 sigma); the bounds are 4 sigma."""


def test_ljung_box_rejects_white_noise_at_its_level_and_an_ar1_series():
    rng = np.random.default_rng(2)
    white = rng.normal(size=(WHITE_SERIES, 500))
    _, p = ljung_box(white)  # 20 lags
    for alpha in (0.05, 0.01):
        expected = alpha * WHITE_SERIES
        sd = math.sqrt(WHITE_SERIES * alpha * (1 - alpha))
        assert abs(np.sum(p < alpha) - expected) < 4 * sd, (alpha, np.sum(p < alpha))
    e = rng.normal(size=1000)
    ar = np.empty_like(e)
    ar[0] = e[0]
    for t in range(1, e.size):
        ar[t] = 0.3 * ar[t - 1] + e[t]
    _, p_ar = ljung_box(ar)
    assert p_ar < 1e-6


def _write_record(folder: Path, source: str, name: str, *, changes=None, drop=(), angles_deg=None) -> Path:
    """A copy of synthetic record `source` as `folder/name.csv` (its first DURATION s)
    with the sidecar's `parameters` changed (`changes`: name -> value) or left out
    (`drop`); `angles_deg` (n, 4) replaces the four swing angles."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = (DATA / f"{source}.csv").read_text().splitlines()
    header, rows = lines[0], lines[1 : int(DURATION * 100) + 2]
    if angles_deg is not None:
        cols = header.split(",")
        idx = [cols.index(f"{a} [deg]") for a in ("theta1", "psi1", "theta2", "psi2")]
        out = []
        for row, a in zip(rows, angles_deg):
            cells = row.split(",")
            for i, v in zip(idx, a):
                cells[i] = f"{v:.5f}"
            out.append(",".join(cells))
        rows = out
    path = folder / f"{name}.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    meta = json.loads((DATA / f"{source}.csv.json").read_text())
    for k, v in (changes or {}).items():
        meta["parameters"][k]["value"] = v
    for k in drop:
        meta["parameters"].pop(k)
    (folder / f"{name}.csv.json").write_text(json.dumps(meta))
    return path


TRUE_FIXED = {"joint_stiffness": 800.0}
"""The synthetic rig's true value where the sidecar's nominal one differs and the fit
holds it (uncontrolled records: K and B do not act)."""


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    base = tmp_path_factory.mktemp("fit_quality")
    good = _write_record(base / "good", "proto_none_table2", "rig", changes=TRUE_FIXED)
    wrong = _write_record(base / "wrong", "proto_none_table2", "rig",
                          changes={**TRUE_FIXED, "L1": WRONG_L1}, drop=("K",))
    same = _write_record(base / "valid", "proto_none_fig11", "same_rig", changes=TRUE_FIXED)
    # the same programme on a rig with a longer cable: the model of the fit with the
    # rig's true values but L1 1.30 m, plus the synthetic records' noise
    e = experiment(same)
    p = m.set_param(m.set_param(e.params, "L1", 1.30), "cable_damping", 0.12)
    q = np.asarray(_predict_jit(e.channels, e.frames)(p, e.ts, e.y0, FIT_SOLVER))
    rng = np.random.default_rng(3)
    noisy = np.degrees(q) + rng.normal(0.0, NOISE_DEG, q.shape)
    other = _write_record(base / "other", "proto_none_fig11", "longer_cable", changes=TRUE_FIXED,
                          angles_deg=noisy)
    return {"good": good, "wrong": wrong, "same": same, "other": other}


FREE_HELD = ["cable_damping", "theta1_0@rig"]
FREE = ["L1"] + FREE_HELD


@pytest.fixture(scope="module")
def good_fit(records):
    # the checks of the fit's quality, on the initial angle alone (its rate held at the data's)
    return identify([records["good"]], FREE, duration=DURATION, progress=None, fix_initial_rates=True,
                    validate=[records["same"], records["other"]], profile=("cable_damping",))


@pytest.fixture(scope="module")
def wrong_fit(records):
    return identify([records["wrong"]], FREE_HELD, duration=DURATION, progress=None, fix_initial_rates=True)


def test_residual_variance_is_the_reduced_chi_square(good_fit):
    e = good_fit.experiments[0]
    w = (good_fit.fitted[e.name] - e.data) / e.sigma
    assert good_fit.reduced_chi2 == pytest.approx(np.sum(w**2) / (w.size - len(FREE)), rel=1e-9)
    assert good_fit.dof == w.size - len(FREE) and good_fit.residuals == w.size
    assert good_fit.result["residual_variance"] == good_fit.reduced_chi2  # the JSON report's name


def test_a_correct_fit_passes_every_check(good_fit):
    q = good_fit.quality
    lo, hi = q["reduced_chi2_range99"]
    assert good_fit.reduced_chi2 is not None and lo < good_fit.reduced_chi2 < hi and q["chi2_consistent"]
    assert q["passed"] and q["warnings"] == [] and q["notes"] == []
    assert list(good_fit.warnings) == good_fit.validation_fit["warnings"]  # only the other rig's (below)
    for ch in q["channels"]["rig"].values():
        assert ch["ljung_box"]["white"] and ch["rms_sigma"] < 1.2
    est = good_fit.estimates["L1"]
    assert est.se is not None and abs(est.value - TRUE_L1) < 3 * est.se


def test_a_wrong_fixed_parameter_fails_the_checks(wrong_fit):
    q = wrong_fit.quality
    assert wrong_fit.reduced_chi2 is not None and wrong_fit.reduced_chi2 > 2.0 and not q["passed"]
    assert not any(ch["ljung_box"]["white"] for ch in q["channels"]["rig"].values())
    kinds = [w for w in q["warnings"]]
    assert any("reduced chi-square" in w for w in kinds)
    assert any("not white" in w for w in kinds)
    assert any("RMS residual above 1.5 sigma" in w for w in kinds)
    assert all("local minimum" in w and "fixed parameters" in w for w in kinds)
    assert all(w in wrong_fit.warnings for w in kinds)


def test_the_sidecar_omission_is_warned_once_per_record(wrong_fit, records, tmp_path):
    # the uncontrolled record leaves out K, which no line applies there: nothing to warn about
    assert not [w for w in wrong_fit.warnings if "leave out" in w]
    # a fitted value and an assumed joint value left out: one warning each
    path = _write_record(tmp_path, "proto_none_table2", "partial", drop=("joint_stiffness", "roll_axis_z"))
    fitted, joint = experiment(path).warnings
    assert "leave out roll_axis_z;" in fitted and "-0.49 m" in fitted
    assert "elastic joint" in joint and "leave out joint_stiffness;" in joint and "5000 N m/rad" in joint
    # a fit that frees them estimates them: no warning
    from mtaps_jax.identification.experiments import omission_warnings

    assert omission_warnings(experiment(path).omissions, {"roll_axis_z", "joint_stiffness"}) == []
    # a whole table without the axes is the single rotation centre (axes at 0): no warning
    path = _write_record(tmp_path, "proto_none_table2", "old", drop=("roll_axis_z", "pitch_axis_z"))
    e = experiment(path)
    assert e.warnings == () and float(e.params.crane.pitch_axis_z) == 0.0
    assert experiment(records["good"]).warnings == ()


def test_strict_exits_4_on_a_fit_that_does_not_fit(records, wrong_fit, capsys):
    from mtaps_jax.cli import EXIT_UNTRUSTED, main

    args = ["identify", str(records["wrong"]), "--free", ",".join(FREE_HELD), "--duration", str(DURATION), "--quiet"]
    # the same fit (compiled already), with a validation record: its fit is printed, and
    # its misfit is a warning as the fit's is
    assert main(args + ["--validate", str(records["other"])]) == 0
    out, err = capsys.readouterr()
    assert "reduced chi-square" in out and "99 % within" in out
    assert "mtaps: warning: the model does not fit" in err and "not white" in err
    assert "leave out" not in out  # the record's K acts on nothing in an uncontrolled record
    assert "validate longer_cable: theta1" in out and "does not predict validation record longer_cable" in err
    assert main(args + ["--strict"]) == EXIT_UNTRUSTED
    assert "--strict" in capsys.readouterr().err


def test_a_zero_initial_angle_is_identified(good_fit):
    e = good_fit.estimates["theta1_0@rig"]
    assert e.se is not None and abs(e.value) < 3 * e.se < 0.1  # truth 0 deg, well determined
    assert e.status == "identified"


def test_poorly_identified_on_the_natural_scale():
    """Log-scaled: relative to the value; linear: to max(|value|, scale)."""
    from mtaps_jax.identification.estimate import FreeParameter, uncertainty

    free = [FreeParameter("pos", 2.0, "1"), FreeParameter("zero", 0.0, "deg", "linear", scale=1.0),
            FreeParameter("loose", 0.0, "deg", "linear", scale=1.0), FreeParameter("big", 10.0, "m", "linear", scale=0.1)]
    u = np.array([math.log(2.0), 0.01, 0.0, 100.0])  # values 2, 0.01 deg, 0 deg, 10 m
    se_u = np.array([1.2, 0.02, 0.8, 30.0])  # SEs 2.4 (> 1), 0.02 deg, 0.8 deg, 3 m
    m_rows = 1000
    J = np.zeros((m_rows, 4))
    for i, s in enumerate(se_u):
        J[i, i] = 1.0 / s
    report = uncertainty(J, np.ones(m_rows) * math.sqrt((m_rows - 4) / m_rows), u, free)
    assert report["residual_variance"] == pytest.approx(1.0)
    status = {k: v["status"] for k, v in report["estimates"].items()}
    assert status == {"pos": "poorly identified", "zero": "identified", "loose": "poorly identified",
                      "big": "identified"}


def test_covariance_matches_the_standard_errors(good_fit):
    r = good_fit.result
    cov = r["covariance"]
    assert cov["names"] == FREE and cov["edge_units"] == ["m", "N m s/rad", "deg"]
    for i, name in enumerate(FREE):
        se = r["estimates"][name]["se"]
        assert cov["edge"][i][i] == pytest.approx(se**2, rel=1e-10)
    # internal to edge by the delta method: a log-scaled value v has dv/du = v, a
    # linear one its scale (1 deg for an initial angle)
    v = {k: r["estimates"][k]["value"] for k in FREE}
    assert cov["edge"][1][1] == pytest.approx(cov["internal"][1][1] * v["cable_damping"] ** 2, rel=1e-10)
    assert cov["edge"][0][2] == pytest.approx(cov["internal"][0][2] * v["L1"] * 1.0, rel=1e-10)
    assert cov["edge"][2][2] == pytest.approx(cov["internal"][2][2], rel=1e-10)
    json.dumps(r, allow_nan=False)


def test_covariance_nulls_an_unidentifiable_parameter():
    from mtaps_jax.identification.estimate import FreeParameter, uncertainty

    free = [FreeParameter("a", 1.0, "1"), FreeParameter("b", 1.0, "1")]
    J = np.array([[1.0, 0.0], [0.0, 0.0], [2.0, 0.0]])
    report = uncertainty(J, np.array([0.1, -0.1, 0.05]), np.zeros(2), free)
    cov = report["covariance"]
    assert cov["edge"][1] == [None, None] and cov["edge"][0][1] is None and cov["internal"][1][1] is None
    assert cov["edge"][0][0] == pytest.approx(report["estimates"]["a"]["se"] ** 2)
    json.dumps(report, allow_nan=False)


def test_validation_on_the_same_rig_and_on_another(good_fit):
    v = good_fit.validation_fit
    same, other = v["records"]["same_rig"], v["records"]["longer_cable"]
    assert set(same) == {"theta1", "psi1", "theta2", "psi2"}
    assert all(q["rms_sigma"] < 1.5 for q in same.values()), same
    assert all(q["fit_pct"] > 90 for q in same.values())
    assert any(q["rms_sigma"] > 1.5 for q in other.values()), other
    (w,) = v["warnings"]
    assert "longer_cable" in w and "same_rig" not in w and w in good_fit.warnings
    assert not good_fit.quality["warnings"]  # the fit itself is fine
    # the prediction: shared values applied, the fitted record's initial angle not
    pred = good_fit.predicted["same_rig"]
    assert pred.shape == good_fit.validation[0].data.shape and pred[0, 0] == 0.0


def test_fit_plot_with_validation_and_autocorrelation(good_fit):
    from mtaps_jax.viz.plots import fit_figure, fit_png

    fig = fit_figure(good_fit)
    assert len(fig.axes) == 3 * 3 * 4  # (fitted + 2 validation records) x 3 rows x 4 channels
    titles = [a.get_title() for a in fig.axes]
    assert sum("autocorrelation" in t for t in titles) == 12
    assert any(t.startswith("validation longer_cable") for t in titles)
    import matplotlib.pyplot as plt

    plt.close(fig)
    assert fit_png(good_fit)[:4] == b"\x89PNG"



def test_a_fit_whose_model_goes_slack_is_infeasible(good_fit):
    """The fitted model's own validity: the correct fit stays taut; the same record
    released 20 deg bent (theta1_0 = 20, theta2_0 = 3 deg) snaps the cable slack, and
    the fit says it is infeasible there."""
    import dataclasses

    from mtaps_jax.identification.assessment import _fitted_validity

    v = good_fit.validity["rig"]
    assert v["valid"] and v["min_cable_tension_ratio"] > 0.5
    e = experiment("data/synthetic/proto_swing.csv", duration=5.0)
    y0 = np.array(e.y0)
    y0[0] = math.radians(20.0)
    report, warnings = _fitted_validity([dataclasses.replace(e, y0=y0)], [], [], [], FIT_SOLVER)
    assert not report["proto_swing"]["valid"] and report["proto_swing"]["min_cable_tension_N"] < 0
    assert len(warnings) == 1 and "goes slack" in warnings[0] and "infeasible" in warnings[0]


PROFILE_AGREEMENT = 0.05
"""The width of the profile's 95 % interval against the Gauss-Newton one (in the log
coordinate), for a parameter the data determine well: they agree to about 1 % (the
cable damping over 10 s: 0.333 against 0.331); each side alone differs by up to
~10 %, where the profile shows the cost's asymmetry (delta chi-square 0.91 and 1.10
at -1 and +1 standard error), which the Gauss-Newton interval cannot."""


def test_profile_interval_of_a_well_determined_parameter(good_fit):
    assert good_fit.profile is not None and good_fit.estimates["cable_damping"].ci95 is not None
    prof = good_fit.profile["cable_damping"]
    lo, hi = prof["ci95"]
    glo, ghi = good_fit.estimates["cable_damping"].ci95
    value = good_fit.estimates["cable_damping"].value
    assert lo is not None and hi is not None and lo < value < hi
    assert math.log(hi / lo) == pytest.approx(math.log(ghi / glo), rel=PROFILE_AGREEMENT)
    d = [x for x in prof["delta_chi2"] if x is not None]
    assert min(d) == 0.0 and max(d) > prof["level"]  # the ladder reached past the level
    # one standard error each way: near 1, as a chi-square with one degree of freedom
    i = prof["values"].index(value)
    assert 0.7 < prof["delta_chi2"][i - 1] < 1.3 and 0.7 < prof["delta_chi2"][i + 1] < 1.3
    assert all(prof["refit_ok"])
