"""Seas (mtaps_jax/sea/waves.py, rao.py, states.py, motion.TabulatedMotion): the spectrum
and its realisation against independent integrals and formulas, the RAOs' table and
closed-form limits, the tabulated layout against the exact motion, and a batch that
mixes seas in one compilation. NumPy-level but for one short batch."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

import mtaps_jax as m
from mtaps_jax._errors import ParameterError
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.sea import rao as _rao
from mtaps_jax.sea import states as _seas
from mtaps_jax.sea import waves as _waves

G = 9.81
SPECTRUM_RTOL = 1e-6
"""The spectrum's zeroth moment against Hs^2 / 16 by an independent quadrature: the
normalisation's own quadrature is to 1e-10, the check's over (0, inf) to ~1e-8."""
PM_RTOL = 1e-9
"""gamma = 1 against the closed-form Pierson-Moskowitz spectrum: floating point only."""
DNV_NORMALISATION_RTOL = 0.02
"""JONSWAP's normalisation against DNV-RP-C205's approximation 1 - 0.287 ln(gamma),
which that standard states to be a few per cent."""
DISCRETE_SUM_RTOL = 0.03
"""The realisation's variance (its harmonics' sum) against the response spectrum's
integral, 256 harmonics: the jittered bins' sampling of the spectrum's peaks (the
roll resonance is a few bins wide) scatters it by ~1 %, and the band drops 0.2 %."""
TIME_VARIANCE_RTOL = 0.02
"""A 20,000 s record's sample variance against its harmonics' sum: the cross terms of
harmonics k, l average to ~1 / (|w_k - w_l| T) over T s."""
UNCORRELATED = 0.1
"""|correlation| of two seeds' roll over 20,000 s: independent phases and jitters give
~1 / sqrt(harmonics in the roll's band); 0.1 is several times that scatter."""
TABLE_ATOL = 1e-7
"""RAO table points read back from the CSV: the writer's 10 significant digits."""


def test_pierson_moskowitz_and_hs():
    Hs, Tp = 2.0, 9.0
    wp = 2 * math.pi / Tp
    w = np.linspace(0.2, 4.0, 50)
    pm = 5.0 / 16.0 * Hs**2 * wp**4 * w**-5 * np.exp(-1.25 * (wp / w) ** 4)
    np.testing.assert_allclose(_waves.Jonswap(Hs, Tp, 1.0)(w), pm, rtol=PM_RTOL)
    for gamma in (1.0, 3.3, 7.0):
        S = _waves.Jonswap(Hs, Tp, gamma)
        m0 = sum(quad(S, a, b, limit=200, epsabs=0, epsrel=1e-11)[0]
                 for a, b in ((0.05, wp), (wp, 3 * wp), (3 * wp, 200.0)))
        assert abs(m0 - Hs**2 / 16) <= SPECTRUM_RTOL * Hs**2 / 16, gamma
        w_peak = np.linspace(0.5 * wp, 2 * wp, 20001)
        assert abs(w_peak[np.argmax(S(w_peak))] - wp) < 1e-3 * wp
    ratio = _waves.Jonswap(Hs, Tp, 3.3)._scale / (5.0 / 16.0 * Hs**2 * wp**4)
    assert abs(ratio - (1 - 0.287 * math.log(3.3))) <= DNV_NORMALISATION_RTOL


def test_variance_matches_response_spectrum():
    sea = _seas.parse_sea("jonswap:Hs=2.0;Tp=10;heading=60;seed=4", "full-scale")
    omega, coef = sea.response()
    discrete = np.sum(np.abs(coef) ** 2, axis=1) / 2.0
    S, H = sea.spectrum, sea.rao
    for a in range(3):
        integral = sum(quad(lambda w: S(w) * abs(H(np.array([w]), sea.heading)[a, 0]) ** 2, lo, hi, limit=400)[0]
                       for lo, hi in ((0.05, 0.5), (0.5, 0.7), (0.7, 2.0), (2.0, 8.0)))
        assert abs(discrete[a] - integral) <= DISCRETE_SUM_RTOL * integral, (a, discrete[a], integral)
    t = np.arange(0.0, 20000.0, 0.25)
    x, _, _ = _seas.evaluate(sea, t)
    np.testing.assert_allclose(x.var(axis=1), discrete, rtol=TIME_VARIANCE_RTOL)
    # the wave elevation itself: Hs = 4 sqrt(variance) within the same sampling
    assert abs(sea.waves().variance - 2.0**2 / 16) <= DISCRETE_SUM_RTOL * 2.0**2 / 16


def test_seeds_repeat_and_differ():
    spec = "jonswap:Hs=1.5;Tp=9;heading=90;seed={}"
    t = np.arange(0.0, 20000.0, 0.5)
    a = _seas.evaluate(_seas.parse_sea(spec.format(1)), t)[0]
    b = _seas.evaluate(_seas.parse_sea(spec.format(1)), t)[0]
    c = _seas.evaluate(_seas.parse_sea(spec.format(2)), t)[0]
    np.testing.assert_array_equal(a, b)
    for axis in (0, 2):  # roll, heave (pitch vanishes in beam seas)
        assert abs(np.corrcoef(a[axis], c[axis])[0, 1]) < UNCORRELATED


def test_no_repeat_within_a_run():
    """Jittered frequencies: the record 1200 s on is not the record again (an equal
    spacing dw would repeat it after 2 pi / dw)."""
    sea = _seas.parse_sea("ss3-irregular", "full-scale")
    omega, _ = sea.response()
    period = 2 * math.pi / np.mean(np.diff(omega))
    t = np.arange(0.0, 600.0, 0.5)
    x0 = _seas.evaluate(sea, t)[0][0]
    x1 = _seas.evaluate(sea, t + period)[0][0]
    assert np.abs(x1 - x0).max() > 0.5 * np.abs(x0).max()


def test_regular_sea_as_harmonics_and_tabulated():
    """A one-component sea through the harmonic path and the table equals the
    sinusoid `ShipMotion` evaluates (independent code)."""
    import jax

    sea = _seas.parse_sine("sine:roll=4.6@13+30;pitch=1.2@8;heave=0.3@9")
    exact = sea.ship_motion()
    t = np.linspace(0.0, 60.0, 997)  # off the knots
    ref = [np.asarray(v).T for v in jax.vmap(exact.motion)(t)]
    for got, want in zip(_seas.evaluate(sea, t), ref):
        np.testing.assert_allclose(got, want, atol=1e-12)
    tab = _seas.tabulate(sea, 60.0)
    TABLE_RTOL = 1e-6  # the quintic's error at 16 knots a period, with margin (`KNOTS_PER_SHORTEST_PERIOD`)
    for got, want in zip(jax.vmap(tab.motion)(t), ref):
        np.testing.assert_allclose(np.asarray(got).T, want, atol=TABLE_RTOL * np.abs(want).max())


def test_box_hull_limits():
    hull = _rao.CRANE_SHIP
    long_w = np.array([0.02])
    k = long_w**2 / G
    for mu in (0.0, 30.0, 60.0, 150.0, 180.0):
        H = hull(long_w, mu)[:, 0]
        assert abs(H[2] - 1.0) < 1e-3  # heave follows the surface
        assert abs(abs(H[1]) - k[0] * abs(math.cos(math.radians(mu)))) < 1e-3 * k[0]  # pitch: the slope along
    # roll: the slope across in long waves, peaking at its natural period
    very_long = np.array([0.005])  # r = w T_n / 2 pi = 0.01: no amplification
    assert abs(abs(hull(very_long, 90.0)[0, 0]) - very_long[0] ** 2 / G) < 1e-3 * very_long[0] ** 2 / G
    w = np.linspace(0.1, 2.0, 20000)
    wn = 2 * math.pi / hull.roll_period
    peak = w[np.argmax(np.abs(hull(w, 90.0)[0]))]
    ROLL_PEAK_RTOL = 0.05  # the slope k ~ w^2 and the length average shift a peak of 10 % damping a little
    assert abs(peak - wn) < ROLL_PEAK_RTOL * wn
    short = np.array([6.0])  # waves of 1.7 m on a 60 m hull
    for mu in (0.0, 45.0, 90.0, 180.0):
        assert np.all(np.abs(hull(short, mu)) < 1e-3), mu


def test_rao_table_reproduces_its_points(tmp_path):
    w = np.linspace(0.2, 2.0, 13)
    headings = [0.0, 45.0, 90.0, 135.0, 180.0]
    path = tmp_path / "rao.csv"
    _rao.write_rao_csv(path, _rao.CRANE_SHIP, w, headings)
    table = _rao.read_rao_csv(path)
    for h in headings:
        np.testing.assert_allclose(table(w, h), _rao.CRANE_SHIP(w, h), atol=TABLE_ATOL)
    mid = table(w, 67.5)  # between rows: the mean of its neighbours (bilinear)
    np.testing.assert_allclose(mid, 0.5 * (table(w, 45.0) + table(w, 90.0)), atol=1e-12)
    sea = _seas.parse_sea(f"jonswap:Hs=1;Tp=8;heading=60;rao={path}", "full-scale")
    assert isinstance(sea.rao, _rao.RaoTable)


RAO_HEADER = ("omega [rad/s],heading [deg],roll_amp [deg/m],roll_phase [deg],pitch_amp [deg/m],pitch_phase [deg],"
              "heave_amp [m/m],heave_phase [deg]\n")


@pytest.mark.parametrize("text, match", [
    ("omega [rad/s],heading [deg],roll_amp [deg/m]\n0.5,0,1\n", "missing column"),
    (RAO_HEADER + "0.5,0,1,0,1,0,1,0\n0.4,0,1,0,1,0,1,0\n", "strictly increasing"),
    (RAO_HEADER + "0.5,0,nan,0,1,0,1,0\n0.6,0,1,0,1,0,1,0\n", "roll_amp: NaN"),
    (RAO_HEADER + "0.5,0,1,0,1,0,1,0\n0.6,0,x,0,1,0,1,0\n", "not a number"),
    (RAO_HEADER + "0.5,0,1,0,1,0,1,0\n0.6,0,1,0,1,0,1,0\n0.5,90,1,0,1,0,1,0\n", "other frequencies"),
    (RAO_HEADER.replace("heave_phase [deg]", "heave_phase [deg],roll_amp [deg/m]") + "0.5,0,1,0,1,0,1,0,2\n"
     "0.6,0,1,0,1,0,1,0,2\n", "roll_amp given twice"),
    (RAO_HEADER + "0.5,0,1,0,-1,0,1,0\n0.6,0,1,0,1,0,1,0\n", "line 2, column pitch_amp: a negative amplitude"),
])
def test_bad_rao_tables(tmp_path, text, match):
    path = tmp_path / "rao.csv"
    path.write_text(text)
    with pytest.raises(ParameterError, match=match):
        _rao.read_rao_csv(path)


def test_a_binary_rao_table_is_refused_as_not_text(tmp_path):
    path = tmp_path / "rao.csv"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ParameterError, match="not a text file"):
        _rao.read_rao_csv(path)


def test_an_rao_table_short_of_the_sea_s_band_is_named(tmp_path):
    """A table's response is zero outside its frequencies: one that holds too little of
    the sea's wave energy is warned about, with the band to extend it over."""
    def table(lo, hi):
        path = tmp_path / f"rao-{lo}-{hi}.csv"
        _rao.write_rao_csv(path, _rao.CRANE_SHIP, np.linspace(lo, hi, 40), [0.0, 90.0])
        return _seas.parse_sea(f"jonswap:Hs=1.9;Tp=8;heading=60;rao={path}", "full-scale")

    wide, narrow = table(0.2, 5.0), table(0.2, 0.7)  # the band is 0.39 to 3.9 rad/s; the peak 0.79
    assert _seas.rao_coverage(wide) == pytest.approx(1.0)
    assert not [w for w in _seas.sea_warnings(wide, "full-scale") if "RAO" in w]
    share = _seas.rao_coverage(narrow)
    assert 0.0 < share < 0.5
    (warning,) = [w for w in _seas.sea_warnings(narrow, "full-scale") if "RAO" in w]
    assert f"{100 * share:.1f} % of the sea's wave energy" in warning and "0.393 to 3.93 rad/s" in warning


@pytest.mark.parametrize("spec, duration, use, match", [
    ("jonswap:Hs=1;Tp=8;heading=0;harmonics=1000000", None, "motion", r"harmonics=1000000 must lie in \[200, 65536\]"),
    ("jonswap:Hs=1.9;Tp=0.01;heading=60", 1200.0, "motion", "needs .* samples"),  # a period of milliseconds
    ("sine:roll=1@10", 1e9, "describe", "needs .* samples"),  # mtaps sea over decades
    ("jonswap:Hs=1;Tp=8;heading=0;harmonics=65536", 1e5, "describe", "harmonics is more than"),
])
def test_seas_too_large_to_compute_are_refused_before_allocating(spec, duration, use, match):
    """A sea whose series would not fit in memory, or take hours to sum, is refused by
    name before anything is allocated (`MAX_SERIES_SAMPLES`, `MAX_SERIES_WORK`): the
    simulator's tabulated sea (`motion`) and `mtaps sea`'s series (`describe`)."""
    with pytest.raises(ParameterError, match=match):
        sea = _seas.parse_sea(spec, "full-scale")
        getattr(_seas, use)(sea, duration)


def test_irregular_presets_froude_scaled():
    full = _seas.parse_sea("ss3-irregular", "full-scale")
    proto = _seas.parse_sea("ss3-irregular", "prototype")
    assert proto.spectrum.Hs == pytest.approx(full.spectrum.Hs / 4)
    assert proto.spectrum.Tp == pytest.approx(full.spectrum.Tp / 2)
    # Froude similarity: the same angles at twice the frequencies
    t = np.arange(0.0, 300.0, 0.5)
    np.testing.assert_allclose(_seas.evaluate(proto, t / 2)[0][:2], _seas.evaluate(full, t)[0][:2], atol=1e-9)


def _motion_record(path, amplitude_deg):
    t = np.arange(0.0, 10.0, 0.05)
    rows = "\n".join(f"{a:.3f},{amplitude_deg * math.sin(a):.6f},{math.cos(a):.6f}" for a in t)
    path.write_text("time [s],roll [deg],pitch [deg]\n" + rows + "\n")
    return _seas.record_sea(path)


def test_mixed_batch_compiles_once(tmp_path):
    """Seeds, heights, headings, a regular and a recorded sea, as data: a second batch
    of other values takes the first's compilation."""
    traces = []
    original = _batch.run_metrics

    def counted(*a, **k):
        traces.append(1)
        return original(*a, **k)

    base = m.preset("prototype", "calm", "mtaps")
    first = ["jonswap:Hs=0.2;Tp=4;heading=60;seed=1", "jonswap:Hs=0.3;Tp=4.2;heading=120;seed=2", "ss3",
             _motion_record(tmp_path / "a.csv", 2.0)]
    second = ["jonswap:Hs=0.25;Tp=4.1;heading=-30;seed=7", "pm:Hs=0.2;Tp=4;heading=90;seed=3",
              "sine:roll=2@6;pitch=1@5", _motion_record(tmp_path / "b.csv", 3.0)]
    ts = m.save_times(1.0, 20.0)
    _batch.run_metrics = counted
    try:
        out = []
        for seas in (first, second):
            batch, rows = _batch.grid(base, seas=seas, preset="prototype", duration=1.0)
            out.append(_batch.evaluate_batch(batch, ts))
            if seas is first:
                after_first = len(traces)
    finally:
        _batch.run_metrics = original
    assert len(traces) == after_first <= 1
    assert all(np.all(np.isfinite(o["rms_deg"])) for o in out)


@pytest.mark.parametrize("spec, match", [
    ("sine:yaw=1@5", "unknown axis 'yaw'"),
    ("sine:roll=4.6", "AMPLITUDE@PERIOD"),
    ("sine:roll=4.6@0", "roll period 0 s must be positive"),
    ("sine:", "an empty entry"),
    ("jonswap:Hs=1;Tp=8", "missing heading"),
    ("jonswap:Hs=0;Tp=8;heading=0", "Hs = 0 must be a positive"),
    ("jonswap:Hs=1;Tp=-8;heading=0", "Tp = -8 must be a positive"),
    ("jonswap:Hs=1;Tp=8;heading=0;gamma=0.5", "gamma = 0.5 must be at least 1"),
    ("jonswap:Hs=1;Tp=8;heading=190", "heading 190 deg must lie in"),
    ("jonswap:Hs=1;Tp=8;heading=0;colour=2", "unknown key 'colour'"),
    ("pm:Hs=1;Tp=8;heading=0;gamma=2", "unknown key 'gamma'"),
    ("jonswap:Hs=1;Tp=8;heading=0;seed=1.5", "seed=1.5 must be a non-negative integer"),
    ("jonswap:Hs=1;Tp=8;heading=0;harmonics=50", r"harmonics=50 must lie in \[200, 65536\]"),
    ("swell", "unknown sea 'swell'"),
    ("ss3-irregular;seed=x", "must be a non-negative integer"),
    ("ss3-irregular;seed=-2", "must be a non-negative integer"),
    ("ss4-irregular;Hs=2", "takes only ;seed=N"),
])
def test_bad_specs(spec, match):
    with pytest.raises(ParameterError, match=match):
        _seas.parse_sea(spec, "full-scale")


def test_record_must_cover_the_run(tmp_path):
    sea = _motion_record(tmp_path / "ship.csv", 2.0)  # a motion-only record, no sidecar
    tab = _seas.tabulate(sea, 9.0)
    assert tab.table.shape[1] == 9
    with pytest.raises(ParameterError, match="does not cover|not the run"):
        _seas.tabulate(sea, 20.0)


def test_irregular_metrics_on_known_signals():
    """RMS of a sinusoid is A / sqrt 2; its zero-upcrossing period is its period, so
    the most probable maximum over T_exp is sigma sqrt(2 ln(T_exp / T))."""
    from mtaps_jax.analysis import metrics as _metrics

    t = np.linspace(0.0, 300.0, 30001)
    A, T = np.radians(3.0), 10.0
    q = np.stack([A * np.sin(2 * np.pi * t / T)] * 4, axis=1)
    qd = np.stack([A * 2 * np.pi / T * np.cos(2 * np.pi * t / T)] * 4, axis=1)
    sigma = 3.0 / math.sqrt(2.0)
    np.testing.assert_allclose(_metrics.rms_deg(q), sigma, rtol=1e-3)
    expected = sigma * math.sqrt(2.0 * math.log(_metrics.EXPOSURE_S / T))
    np.testing.assert_allclose(_metrics.most_probable_max_deg(q, qd), expected, rtol=1e-3)


def test_sea_command_and_irregular_default_duration(capsys):
    import json

    from mtaps_jax.cli import main

    assert main(["sea", "--preset", "full-scale", "--sea", "ss3-irregular", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["duration_s"] == _seas.SEA_TABLE_DURATION_S  # 20 min unless --duration is given
    SIGNIFICANT_RTOL = 0.05  # a 20 min series' 2 x RMS against its harmonics' (several dozen roll cycles)
    for a, v in out["significant_amplitude"].items():
        assert abs(out["series_significant_amplitude"][a] - v) <= SIGNIFICANT_RTOL * v, a


def test_sea_prints_a_table_with_units(capsys):
    """`mtaps sea`'s text: every parameter with its unit, the hull by name, no Python
    dict or list; `--json` stays one JSON object."""
    import json

    from mtaps_jax.cli import main

    assert main(["sea", "--preset", "full-scale", "--sea", "ss4-irregular", "--duration", "30"]) == 0
    out = capsys.readouterr().out
    assert not any(c in out for c in "{}[]"), out
    for text in ("significant wave height Hs         2.5 m", "peak period Tp                     12.5 s",
                 "wave heading                       120 deg (", "rad/s", "beam 14 m", "roll period 13 s",
                 "significant amplitude (2 x RMS)          series    harmonics"):
        assert text in out, text
    assert main(["sea", "--sea", "stewart-table2", "--duration", "30"]) == 0
    assert "  roll component                     6 deg, period 10 s, phase 0 deg" in capsys.readouterr().out
    assert main(["sea", "--sea", "stewart-table2", "--duration", "30", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["components"]["roll"][0]["period_s"] == 10
    assert main(["sea", "--preset", "full-scale", "--duration", "30"]) == 0
    assert "(regular) at the full-scale preset's scale, 30 s" in capsys.readouterr().out
    # a measured record is taken as given: no preset scales it
    assert main(["sea", "--preset", "full-scale", "--sea-record", "ship-ss3-irregular", "--duration", "30"]) == 0
    out = capsys.readouterr().out
    assert "(recorded) as measured (a record is taken as given, not scaled to a preset), 30 s" in out, out
    assert "preset's scale" not in out


@pytest.mark.parametrize("spec", ["ss3-irregular", "jonswap:seed=2;Hs=0.3;Tp=4;heading=60", "pm:Hs=0.3;Tp=4;heading=60"])
def test_seeded_labels_name_their_realisation(spec):
    """An ensemble's members are seeds seed..seed + n - 1, and each member's label
    parses back to the same realisation (the same harmonics)."""
    sea = _seas.parse_sea(spec, "prototype")
    members = _seas.ensemble(sea, 3)
    assert [s.seed for s in members] == [sea.seed + k for k in range(3)]
    for s in members:
        again = _seas.parse_sea(s.label, "prototype")
        assert again.seed == s.seed and again.label == s.label
        for a, b in zip(again.response(), s.response()):
            np.testing.assert_array_equal(a, b)
    assert _seas.ensemble(_seas.parse_sea("ss3"), 3) == [_seas.parse_sea("ss3")]  # one realisation only


def test_ensemble_mean_and_interval():
    """Hand-computed: values 1, 2, 3, 4 have mean 2.5, sample deviation sqrt(5 / 3) and
    t(0.975, 3) = 3.182446, so the 95 % half-width is 3.182446 sqrt(5 / 3) / 2 = 2.0542;
    a group of one run (a regular sea) and another control stay apart."""
    runs = [{"sea": f"s;seed={k}", "m2": 600.0, "control": "mtaps", "significant_amplitude_psi1_deg": float(k + 1),
             "reduction_mean_pct": 80.0} for k in range(4)]
    runs += [{"sea": "s;seed=0", "m2": 600.0, "control": "none", "significant_amplitude_psi1_deg": 9.0,
              "reduction_mean_pct": None}]
    runs += [{"sea": "ss3", "m2": 600.0, "control": "mtaps", "significant_amplitude_psi1_deg": 1.0}]
    of = {f"s;seed={k}": "s" for k in range(4)}
    (e,) = _batch.ensembles(runs, of)
    assert (e["sea"], e["control"], e["seeds"]) == ("s", "mtaps", 4)
    assert e["significant_amplitude_psi1_deg"] == pytest.approx(2.5, rel=1e-12)
    assert e["significant_amplitude_psi1_deg_ci95"] == pytest.approx(3.182446 * math.sqrt(5.0 / 3.0) / 2.0, rel=1e-6)
    assert e["reduction_mean_pct_ci95"] == pytest.approx(0.0, abs=1e-12)
    assert e["scatter_pct"] == pytest.approx(100.0 * math.sqrt(5.0 / 3.0) / 2.0 / 2.5, rel=1e-9)


def test_batch_eval_ensemble_outputs(tmp_path, capsys):
    """`batch-eval --seeds 2` runs each irregular sea's two realisations, writes their
    ensemble (PREFIX-ensemble.csv, the JSON's `ensembles`), and warns when a 5 s run's
    significant amplitudes are far from settled."""
    import csv
    import json

    from mtaps_jax.cli import main

    out = tmp_path / "e"
    code = main(["batch-eval", "--sea", "ss3,ss3-irregular", "--seeds", "2", "--duration", "5", "--out", str(out),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 0
    doc = json.loads((tmp_path / "e.json").read_text())
    assert sorted({r["sea"] for r in doc["runs"]}) == ["ss3", "ss3-irregular;seed=0", "ss3-irregular;seed=1"]
    rows = list(csv.DictReader(open(tmp_path / "e-ensemble.csv")))
    assert {(r["sea"], r["control"], r["seeds"]) for r in rows} == {("ss3-irregular", "none", "2"),
                                                                   ("ss3-irregular", "mtaps", "2")}
    assert [e["seeds"] for e in doc["ensembles"]] == [2, 2]
    runs = [r for r in doc["runs"] if r["sea"].startswith("ss3-irregular") and r["control"] == "mtaps"]
    mean = np.mean([r["rms_psi1_deg"] for r in runs])
    (e,) = [e for e in doc["ensembles"] if e["control"] == "mtaps"]
    assert e["rms_psi1_deg"] == pytest.approx(mean, rel=1e-12)
    assert ("known only to" in err) == (e["scatter_pct"] > _batch.ENSEMBLE_SCATTER_PCT), (e["scatter_pct"], err)


# --- plausible seas (`sea.states.SEA_PLAUSIBLE`): each limit tested on both sides ---

NEAR = 0.98
"""Inside a limit by 2 % (clear of rounding), and outside by as much."""


def _warned(spec, preset="full-scale", match=None):
    from mtaps_jax.sea.states import parse_sea, sea_warnings

    w = sea_warnings(parse_sea(spec, preset), preset)
    return w if match is None else [x for x in w if match in x]


def test_the_presets_seas_are_plausible():
    from mtaps_jax.sea.states import IRREGULAR, SEAS

    for preset in ("full-scale", "prototype"):
        for name in [*SEAS, *IRREGULAR]:
            assert _warned(name, preset) == [], (name, preset)


@pytest.mark.parametrize("axis, limit", [("roll", 30.0), ("pitch", 15.0)])
def test_angles_beyond_a_ship_in_operation_warn(axis, limit):
    assert not _warned(f"sine:{axis}={NEAR * limit}@10", match=f"{axis} amplitude")
    assert _warned(f"sine:{axis}={limit / NEAR}@10", match=f"{axis} amplitude")


def test_a_heave_acceleration_beyond_1_g_warns():
    period = 4.0
    a_g = 9.81 * (period / (2 * math.pi)) ** 2  # m of heave amplitude at 1 g
    assert not _warned(f"sine:heave={NEAR * a_g}@{period}", match="acceleration")
    assert _warned(f"sine:heave={a_g / NEAR}@{period}", match="acceleration")


@pytest.mark.parametrize("preset, lo, hi", [("full-scale", 2.0, 30.0), ("prototype", 1.0, 15.0)])
def test_periods_outside_ocean_waves_warn_at_the_preset_s_scale(preset, lo, hi):
    for T, warns in ((lo / NEAR, False), (lo * NEAR, True), (hi * NEAR, False), (hi / NEAR, True)):
        assert bool(_warned(f"sine:roll=0.1@{T}", preset, match="period")) == warns, (preset, T)
    assert _warned("jonswap:Hs=0.1;Tp=1e6;heading=90", preset, match="Tp period")


@pytest.mark.parametrize("Tp, limit", [(6.0, 1 / 15), (20.0, 1 / 25), (11.5, (1 / 15 + 1 / 25) / 2)])
def test_seas_steeper_than_breaking_warn(Tp, limit):
    Hs = limit * 9.81 * Tp**2 / (2 * math.pi)  # m at the limit
    assert not _warned(f"jonswap:Hs={NEAR * Hs};Tp={Tp};heading=180", match="steepness")
    assert _warned(f"jonswap:Hs={Hs / NEAR};Tp={Tp};heading=180", match="steepness")


def test_gamma_beyond_jonswap_s_range_warns():
    assert not _warned("jonswap:Hs=1;Tp=10;heading=180;gamma=6.9", match="gamma")
    assert _warned("jonswap:Hs=1;Tp=10;heading=180;gamma=7.1", match="gamma")


SERIES_RTOL = 1e-3
"""The series' significant amplitude against the harmonics': a whole number of periods
sampled at 16 a period or more (0.05 s periods over 10 s) agree to rounding; an
aliased series would read the sine as a slower, arbitrary one."""


def test_mtaps_sea_samples_a_short_period_without_aliasing():
    sea = _seas.parse_sea("sine:roll=4.6@0.05", "prototype")
    s = _seas.describe(sea, 10.0)["summary"]
    assert s["series_significant_amplitude"]["roll"] == pytest.approx(s["significant_amplitude"]["roll"],
                                                                       rel=SERIES_RTOL)
