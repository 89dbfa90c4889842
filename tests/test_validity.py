"""Results that look valid must be valid: metrics independent of the save rate, the
slack cable and the model's other limits, one meaning of a payload mass, and
provenance that reruns a result."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.analysis import metrics as _metrics
from mtaps_jax.cli import EXIT_UNTRUSTED, main

REFERENCE_RATE_HZ = 1000.0
"""The sampling the metrics must agree with, whatever the save rate."""
FORCE_RTOL = 0.005
"""Peaks, areas, settling and shares of time within 0.5 % of the 1 kHz sampling's."""
SHORT = ["--duration", "6", "--save-rate", "10"]
"""As tests/test_cli.py: runs of one shape share one compilation in the test process."""
SHARE_FLOOR_PCT = 1.0
"""A share of time is held to 0.5 % of at least 1 % of the run (0.005 points), so that
a share near zero need not match to the last microsecond."""


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _close(a, b, rtol=FORCE_RTOL, floor=0.0):
    return abs(a - b) <= rtol * max(abs(b), floor)


def _summaries(capsys, argv, variants):
    res = {}
    for label, extra in variants.items():
        code, out, err = run(capsys, *argv, *extra)
        assert code == 0, err
        res[label] = json.loads(out)
    return res


def test_metrics_do_not_depend_on_the_save_rate(capsys):
    # 60 s: a shorter run's last third spans less than two sea periods and never "settles"
    argv = ["simulate", "--duration", "60", "--initial-deg", "theta1=10,theta2=10", "--json", "--control", "hmclm"]
    r = _summaries(capsys, argv, {
        "0.1Hz": ["--save-rate", "0.1"],  # 7 samples in 60 s
        "ref": ["--save-rate", "0.1", "--metric-rate", str(REFERENCE_RATE_HZ)],
        "coarse": ["--save-rate", "0.1", "--metric-rate", "0.1"],  # the guard removed: metrics on the saves
    })
    ref, s = r["ref"], r["0.1Hz"]
    assert ref["sampling"]["metric_rate_Hz"] == REFERENCE_RATE_HZ and ref["settling_time_s"] is not None
    assert s["sampling"]["metric_rate_Hz"] >= _metrics.SAMPLES_PER_FASTEST_PERIOD * s["sampling"]["fastest_mode_Hz"]
    for k, v in s["amplitude_deg"].items():
        assert abs(v - ref["amplitude_deg"][k]) <= _metrics.METRIC_ACCURACY_DEG, k
    for k in ("aspd", "sbp"):
        assert _close(s["projected_area_m2"][k], ref["projected_area_m2"][k]), k
    for a, b in zip(s["peak_tension_N"], ref["peak_tension_N"]):
        assert _close(a, b)
    for k, v in s["peak_operator_force_N"].items():
        assert _close(v, ref["peak_operator_force_N"][k]), k
    for k, v in s["saturation_pct"].items():
        assert _close(v, ref["saturation_pct"][k], floor=SHARE_FLOOR_PCT), k
    assert _close(s["settling_time_s"], ref["settling_time_s"])
    assert _close(s["min_cable_tension_N"], ref["min_cable_tension_N"])
    for k, v in s["reduction_pct"].items():
        assert abs(v - ref["reduction_pct"][k]) < 0.05, k
    # metrics read off the saves alone miss by far more, even on the Hermite curve, and the command says so
    err = max(abs(v - ref["amplitude_deg"][k]) for k, v in r["coarse"]["amplitude_deg"].items())
    assert err > 100 * _metrics.METRIC_ACCURACY_DEG
    assert any("fewer than" in w for w in r["coarse"]["validity"]["notes"])  # a note: --strict ignores it


def test_hermite_extremes_of_a_sampled_sinusoid():
    period, amp = 2.0, 3.0
    t = np.linspace(0.0, 30.0, 151)  # 10 samples a period, peaks between samples
    phase = np.pi / 2 - np.pi / 10  # every peak midway between two samples: the samples' worst case
    q = np.zeros((t.size, 4))
    qd = np.zeros((t.size, 4))
    w = 2 * np.pi / period
    q[:, 0] = np.radians(amp) * np.sin(w * t + phase)
    qd[:, 0] = np.radians(amp) * w * np.cos(w * t + phase)
    plain = float(_metrics.amplitude_deg(jnp.asarray(q))[0])
    hermite = float(_metrics.amplitude_deg(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(t))[0])
    bound = (2 * np.pi / 10) ** 4 / 384  # the Hermite curve's error at 10 samples a period
    assert abs(hermite - amp) <= bound * amp
    assert abs(plain - amp) == pytest.approx(amp * (1 - np.cos(np.pi / 10)), rel=1e-6)  # the samples miss by 5 %
    # an exact cubic is reproduced exactly, its extremes (x = 1: 2.5, x = 2: 2.0) inside intervals
    tt = np.array([0.0, 0.5, 1.7, 3.0])
    c = lambda x: x**3 - 4.5 * x**2 + 6 * x  # noqa: E731
    dc = lambda x: 3 * x**2 - 9 * x + 6  # noqa: E731
    hi, lo = _metrics._hermite_extrema(jnp.asarray(tt), jnp.asarray(c(tt))[:, None], jnp.asarray(dc(tt))[:, None])
    assert float(hi[1, 0]) == pytest.approx(2.5, abs=1e-12)  # between 0.5 and 1.7
    assert float(lo[2, 0]) == pytest.approx(2.0, abs=1e-12)  # between 1.7 and 3
    # its gradient stays finite where the derivative's discriminant is 0 (a straight line)
    line = lambda k: _metrics.amplitude_deg(k * jnp.ones((9, 4)) * jnp.arange(9.0)[:, None], k * jnp.ones((9, 4)),  # noqa: E731
                                            jnp.arange(9.0)).sum()
    assert np.isfinite(float(jax.grad(line)(0.01)))


def test_time_share_reads_straight_lines():
    t = jnp.linspace(0.0, 4.0, 5)
    tri = jnp.array([-1.0, 1.0, -1.0, 1.0, -1.0])[:, None]  # a triangle wave, positive half the time
    assert float(_metrics.time_share(t, tri)) == pytest.approx(0.5, abs=1e-15)
    both = jnp.stack([jnp.array([1.0, -1.0, -1.0, -1.0, -1.0]), jnp.array([-1.0, -1.0, -1.0, -1.0, 1.0])], 1)
    assert float(_metrics.time_share(t, both)) == pytest.approx(0.25, abs=1e-15)  # a leading and a trailing half
    # two columns positive on one interval: the union is counted once, capped at the interval
    t1 = jnp.array([0.0, 1.0])
    assert float(_metrics.time_share(t1, jnp.array([[1.0, 1.0], [-1.0, 1.0]]))) == pytest.approx(1.0)
    assert float(_metrics.time_share(t1, jnp.array([[1.0, 1.0], [-3.0, -1.0]]))) == pytest.approx(0.5)  # leads 1/4, 1/2
    assert float(_metrics.time_share(t1, jnp.array([[1.0, -1.0], [-1.0, 1.0]]))) == pytest.approx(1.0)  # lead + trail
    assert float(_metrics.time_share(t1, jnp.array([[1.0, -3.0], [-3.0, 1.0]]))) == pytest.approx(0.5)  # 1/4 + 1/4
    s = jnp.linspace(0.0, 2 * np.pi, 2001)
    assert float(_metrics.time_share(s, (jnp.sin(s) - 0.5)[:, None])) == pytest.approx(1 / 3, abs=1e-6)


def test_bent_start_slackens_the_cable_and_is_refused_under_strict(capsys):
    argv = ["simulate", *SHORT, "--initial-deg", "theta1=10", "--json"]
    code, out, err = run(capsys, *argv)  # the presets' rigid clamp has no bent start
    assert code == 2 and "rigid clamp" in err and "rigid_clamp=0" in err
    argv += ["--set", "rigid_clamp=0"]  # the elastic joint, released bent
    code, out, err = run(capsys, *argv)
    assert code == 0
    r = json.loads(out)
    v = r["validity"]
    assert not v["valid"] and v["min_cable_tension_N"] < 0 and v["slack_time_pct"] > 0
    assert "bent start" in err and "goes slack" in err
    code, out, err = run(capsys, *argv, "--strict")
    assert code == EXIT_UNTRUSTED
    # the paper's straight 10 deg sway keeps the cable taut and passes --strict
    code, out, err = run(capsys, "simulate", *SHORT, "--initial-deg", "theta1=10,theta2=10", "--json", "--strict",
                         "--quiet")
    assert code == 0, err
    v = json.loads(out)["validity"]
    assert v["valid"] and v["min_cable_tension_ratio"] > 0.5 and err == ""


def test_slack_fraction_is_a_parameter(capsys):
    argv = ["simulate", *SHORT, "--initial-deg", "theta1=10,theta2=10", "--json"]
    code, out, err = run(capsys, *argv)
    ratio = json.loads(out)["validity"]["min_cable_tension_ratio"]
    code, out, err = run(capsys, *argv, "--slack-fraction", str(ratio + 0.02))
    assert not json.loads(out)["validity"]["valid"] and "goes slack" in err
    code, out, err = run(capsys, *argv, "--slack-fraction", "1.5")
    assert code == 2 and "--slack-fraction" in err


def test_validity_limits_on_a_run(prototype):
    ts = m.save_times(4.0, 200.0)
    tr = m.simulate(prototype, ts, m.initial_sway_deg(theta1=5, theta2=5))
    v = _metrics.validity(prototype, tr)
    assert bool(v["valid"]) and float(v["max_abs_psi_deg"].max()) < 1.0
    # the static tension: the weight, less the lines' lift at their minimum (Eq. 25's lower bound)
    weight = float((prototype.bodies.m1 + prototype.bodies.m2) * prototype.g)
    lift = float(m.static_tagline_force(prototype)[2])
    assert float(v["static_cable_tension_N"]) == pytest.approx(weight - lift, rel=1e-12)
    assert float(_metrics.static_cable_tension(m.with_control(prototype, "none"))) == pytest.approx(weight, rel=1e-12)
    # the spherical angles' limit
    tilted = eqx.tree_at(lambda t: t.q, tr, tr.q.at[:, 3].add(jnp.radians(70.0)))
    v = _metrics.validity(prototype, tilted)
    assert not bool(v["valid"]) and float(v["max_abs_psi_deg"][1]) > 70.0
    assert any("beyond the 60 deg" in w for w in _metrics.validity_warnings(v))
    # the ASPD carried beyond line F's outlet (ahead of it along x2)
    outlets = np.asarray(m.fixed(prototype).outlets)
    moved = eqx.tree_at(lambda t: t.aspd, tr, tr.aspd.at[100:110, 0].set(outlets[0, 0] + 0.1))
    v = _metrics.validity(prototype, moved)
    assert not bool(v["valid"]) and float(v["min_line_cosine"][0]) < 0
    assert any("line(s) F" in w for w in _metrics.validity_warnings(v))
    # detached lines are not judged
    v = _metrics.validity(m.with_control(prototype, "none"), moved)
    assert np.all(np.isinf(np.asarray(v["min_line_cosine"])))


def test_a_wide_sway_carries_the_aspd_past_the_front_arm(prototype):
    """60 deg in plane brings the prototype's ASPD just under the front arm's outlet
    (cosine 0.001); 70 deg carries it past."""
    ts = _metrics.metric_times(3.0, 200.0)
    v = _metrics.validity(prototype, m.simulate(prototype, ts, m.initial_sway_deg(theta1=70, theta2=70)))
    assert not bool(v["valid"]) and float(v["min_line_cosine"][0]) < 0
    v = _metrics.validity(prototype, m.simulate(prototype, ts, m.initial_sway_deg(theta1=55, theta2=55)))
    assert float(v["min_line_cosine"][0]) > 0


def test_settling_is_not_applicable_from_rest(capsys, prototype):
    # in calm water a run from rest never leaves its envelope: it would "settle" at 0 s
    calm = m.with_sea(prototype, "calm")
    tr = m.simulate(calm, _metrics.metric_times(6.0, 50.0))
    assert _metrics.summary(calm, tr)["settling_time_s"] == 0.0  # what the guard prevents
    s = _metrics.summary(calm, tr, y0=np.zeros(8))
    assert s["settling_time_s"] is None and s["settling_status"].startswith("n/a")
    code, out, err = run(capsys, "simulate", *SHORT, "--json")
    r = json.loads(out)
    assert r["settling_time_s"] is None and r["settling_status"].startswith("n/a")
    code, out, err = run(capsys, "simulate", *SHORT)
    assert "settling: n/a" in out and "from rest" in out and "last third" in out


def test_one_meaning_of_a_payload_mass(capsys, tmp_path):
    code, out, err = run(capsys, "simulate", *SHORT, "--sea", "ss3", "--set", "m2=14", "--json")
    single = json.loads(out)
    assert single["tension_band_N"][0] == pytest.approx([0.05 * 14 * 9.81, 0.45 * 14 * 9.81])
    code, out, err = run(capsys, "batch-eval", "--duration", "6", "--sea", "ss3", "--m2", "14", "--json")
    row = [r for r in json.loads(out)["runs"] if r["control"] == "mtaps"][0]
    for k, v in single["amplitude_deg"].items():
        assert row[f"amplitude_{k}_deg"] == pytest.approx(v, abs=1e-6)
    # the other meaning stays reachable: a band given as well wins
    code, out, err = run(capsys, "simulate", *SHORT, "--sea", "ss3", "--set", "m2=14",
                         "--set", "F_s=24.525", "--set", "delta=19.62", "--json")
    assert json.loads(out)["tension_band_N"][0] == pytest.approx([4.905, 44.145])
    p = m.preset("prototype")
    assert np.allclose(m.set_param(p, "m2", 14.0).taglines.band[0], p.taglines.band[0])  # the library primitive


def test_provenance_reruns_a_result(capsys, tmp_path):
    argv = ["simulate", *SHORT, "--sea", "ss3", "--set", "L1=1.3", "--K", "2500", "--initial-deg",
            "theta1=4,theta2=4", "--json"]
    code, out, err = run(capsys, *argv, "--csv", str(tmp_path / "run.csv"))
    assert code == 0, err
    first = json.loads(out)
    prov = first["provenance"]
    assert prov["command_line"].startswith("mtaps simulate --duration 6 --save-rate 10 --sea ss3")
    assert prov["software"]["mtaps_jax"] and prov["software"]["jax"]
    assert prov["parameters_changed"]["L1"] == {"value": 1.3, "preset": 1.2, "unit": "m"}
    assert prov["gains"]["K"] == 2500.0
    (tmp_path / "first.json").write_text(out)
    for source in ("first.json", "run.csv.json"):
        code, out, err = run(capsys, "simulate", "--from", str(tmp_path / source), "--json")
        again = json.loads(out)
        assert code == 0, err
        for key in ("amplitude_deg", "reduction_pct", "peak_tension_N", "settling_time_s", "duration_s",
                    "initial_state_deg", "sampling"):
            assert again[key] == first[key], (source, key)
    code, out, err = run(capsys, "simulate", "--from", str(tmp_path / "first.json"), "--control", "hmclm", "--json")
    assert json.loads(out)["control"] == "hmclm"  # an option beside --from wins
    (tmp_path / "bad.json").write_text('{"schema_version": 1}')
    code, out, err = run(capsys, "simulate", "--from", str(tmp_path / "bad.json"))
    assert code == 2 and "no simulate run" in err
    # recorded options meet the checks of typed ones: one line, exit 2, no traceback
    for key, value, match in (("set", "m2=3", "list of NAME=VALUE"), ("initial_deg", 5, "malformed --initial-deg"),
                              ("rigid_clamp", "yes", "true or false")):
        doc = json.loads((tmp_path / "first.json").read_text())
        doc["provenance"]["rerun"][key] = value
        (tmp_path / "edited.json").write_text(json.dumps(doc))
        code, out, err = run(capsys, "simulate", "--from", str(tmp_path / "edited.json"))
        assert code == 2 and match in err and "Traceback" not in err, (key, err)


def test_batch_eval_marks_invalid_runs(capsys, tmp_path):
    argv = ["batch-eval", "--duration", "6", "--sea", "stewart-table2", "--control", "mtaps", "--initial-deg",
            "theta1=10", "--set", "rigid_clamp=0", "--out", str(tmp_path / "grid")]  # the joint released bent
    code, out, err = run(capsys, *argv)
    assert code == 0 and "leave the model's validity" in err and "a bent start" in err
    doc = json.loads((tmp_path / "grid.json").read_text())
    assert all(not r["valid"] and "slack cable" in r["invalid"] for r in doc["runs"])
    assert doc["provenance"]["command_line"].startswith("mtaps batch-eval")
    header = (tmp_path / "grid.csv").read_text().splitlines()[0].split(",")
    for col in ("valid", "invalid", "slack", "min_cable_tension_ratio", "max_abs_psi_deg", "lines_past_outlet"):
        assert col in header
    # under --strict the bent start alone ends the command before anything runs
    code, _, err = run(capsys, *argv, "--strict", "--force")
    assert code == EXIT_UNTRUSTED and "nothing was run" in err


RANDOM_RUNS = 200
RANDOM_SPREAD = 0.5
"""Every mass, length, gain and damping and the joint at 1 -+ 0.5 times the prototype's."""


def test_random_physical_rollouts_stay_valid(prototype):
    """200 random parameter sets with physical initial states (theta2 = theta1,
    psi2 = psi1, up to 15 deg) in one batch: no NaN, no slack, every limit kept;
    the same sets released bent are flagged."""
    rng = np.random.default_rng(11)
    names = ("m1", "m2", "L1", "sbp_length", "joint_stiffness", "joint_damping", "cable_damping", "K", "B", "Ki", "Ko")
    seas = ("stewart-table2", "stewart-fig11", "ss3")
    runs = []
    joint = m.set_param(prototype, "rigid_clamp", 0)  # the elastic joint: its bent releases too
    for i in range(RANDOM_RUNS):
        p = m.with_sea(m.with_control(joint, ("none", "mtaps", "hmclm")[i % 3]), seas[(i // 3) % 3])
        for n in names:
            value = float(m.PARAMETERS[n].get(prototype)) * rng.uniform(1 - RANDOM_SPREAD, 1 + RANDOM_SPREAD)
            # a payload mass is the lift's payload: its band scales with it (docs/presets.md)
            p = m.with_payload_mass(p, value) if n == "m2" else m.set_param(p, n, value)
        runs.append(m.check_params(p))
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    rate, _ = _metrics.metric_rate(batch)
    ts = _metrics.metric_times(10.0, rate)
    th, ps = np.radians(rng.uniform(-15, 15, (2, RANDOM_RUNS)))
    zero = np.zeros(RANDOM_RUNS)
    out = _batch.evaluate_batch(batch, ts, jnp.stack([th, ps, th, ps, zero, zero, zero, zero], 1))
    assert np.all(np.isfinite(out["amplitude_deg"]))
    assert not np.any(out["slack"]), np.min(out["min_cable_tension_ratio"])
    assert np.all(out["valid"])
    bent = _batch.evaluate_batch(batch, ts, jnp.stack([th + np.radians(10), ps, th, ps, zero, zero, zero, zero], 1))
    assert np.mean(bent["slack"]) > 0.9  # bent releases snap the cable slack (all 200 here), and are flagged
