"""Records: the round trip from `mtaps simulate --csv`, and every bad record named."""

import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax.cli import main
from mtaps_jax.sea.records import read_record

SHORT = ["--duration", "6", "--save-rate", "10"]


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.csv"
    assert main(["simulate", "--csv", str(path), "--initial-deg", "theta1=5,theta2=5", *SHORT]) == 0
    return path


def test_simulated_trajectory_is_a_record(record):
    r = read_record(record)
    assert r.swing == ("theta1", "psi1", "theta2", "psi2")
    assert r["theta1"][0] == pytest.approx(math.radians(5.0))  # converted to rad
    assert r.units["theta1"] == "deg" and r.metadata["synthetic"] is True
    # the platform angles drive a simulation that reproduces the record
    p = m.with_sea(m.preset("prototype", "stewart-table2", "mtaps"), r.ship_motion())
    tr = m.simulate(p, jnp.asarray(r.time), m.initial_sway_deg(theta1=5.0, theta2=5.0))
    np.testing.assert_allclose(np.asarray(tr.q[:, 0]), r["theta1"], atol=math.radians(0.01))


def _write(tmp_path, text, meta=True):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    if meta:
        (tmp_path / "bad.csv.json").write_text(json.dumps({"preset": "prototype"}))
    return path


GOOD_HEADER = "time [s],roll [deg],pitch [deg],theta1 [deg]\n"


def _rows(n=12, t=None):
    t = np.arange(n) * 0.01 if t is None else t
    return "".join(f"{ti},{0.1 * i},{0.2 * i},{0.3 * i}\n" for i, ti in enumerate(t))


@pytest.mark.parametrize(
    "text,match",
    [
        ("time,roll [deg],pitch [deg],theta1 [deg]\n" + _rows(), r"line 1, column 1: header 'time' is not `name \[unit\]`"),
        ("time [s],roll [deg],pitch [deg],theta1 [furlong]\n" + _rows(), "unknown unit 'furlong'"),
        ("time [s],roll [deg],theta1 [deg]\n" + "".join(f"{i},0,0\n" for i in range(12)), "missing column 'pitch'"),
        ("time [s],roll [deg],pitch [deg]\n" + "".join(f"{i},0,0\n" for i in range(12)), "no swing angle column"),
        ("time [s],roll [N],pitch [deg],theta1 [deg]\n" + _rows(), "roll must be an angle"),
        (GOOD_HEADER + _rows(5), "5 samples; a record needs at least 10"),
        (GOOD_HEADER + _rows(t=[0, 1, 2, 3, 3, 5, 6, 7, 8, 9, 10, 11]), r"line 6: time 3 s does not increase"),
        (GOOD_HEADER + _rows() + "1.5,0,0\n", "line 14: 3 values for 4 columns"),
        (GOOD_HEADER + _rows() + "1.5,0,abc,0\n", "line 14: 'abc' is not a number"),
        (GOOD_HEADER + "0,0,0,nan\n" + _rows(t=np.arange(1, 12) * 0.01), r"line 2, column theta1: NaN or infinite value"),
        (GOOD_HEADER + _rows(t=np.r_[np.arange(6) * 0.01, 60.05 + np.arange(6) * 0.01]),
         r"line 8: a gap of 60 s after t = 0.05 s, where the samples are 0.01 s apart"),
    ],
)
def test_bad_records_are_named(tmp_path, text, match):
    path = _write(tmp_path, text)
    with pytest.raises(m.ParameterError, match=match) as err:
        read_record(path)
    assert str(path) in str(err.value)


def test_a_sidecar_whose_sampling_rate_contradicts_the_samples_is_named(tmp_path):
    path = _write(tmp_path, GOOD_HEADER + _rows())  # 100 Hz samples
    (tmp_path / "bad.csv.json").write_text(json.dumps({"preset": "prototype", "sampling_rate_Hz": 1000.0}))
    with pytest.raises(m.ParameterError, match="sampling_rate_Hz: states 1000 Hz, but bad.csv's samples are 100 Hz"):
        read_record(path)
    (tmp_path / "bad.csv.json").write_text(json.dumps({"preset": "prototype", "sampling_rate_Hz": 100.0}))
    assert read_record(path).metadata["sampling_rate_Hz"] == 100.0


def test_missing_or_broken_sidecar(tmp_path):
    path = _write(tmp_path, GOOD_HEADER + _rows(), meta=False)
    with pytest.raises(m.ParameterError, match="sidecar bad.csv.json is missing"):
        read_record(path)
    (tmp_path / "bad.csv.json").write_text("{not json")
    with pytest.raises(m.ParameterError, match="not valid JSON"):
        read_record(path)


def test_a_free_swing_s_sidecar_must_describe_its_rig(tmp_path):
    """A free swing's strongest peak is one of the described rig's modes: the prototype's
    swing described as the full-scale rig (0.376 Hz against 0.237 Hz), or as
    controlled by MTAPS (its pendulum at 1.2 Hz), is warned about, naming the preset
    that fits; the record as it is, and a forced one, are not."""
    import shutil

    from mtaps_jax.identification.experiments import RIG_MODE_FACTOR, experiment

    data = Path(__file__).resolve().parent.parent / "data" / "synthetic"
    peak = "its strongest swing peak"
    assert not [w for w in experiment(data / "proto_swing.csv").warnings if peak in w]
    assert not [w for w in experiment(data / "proto_mtaps_table2.csv").warnings if peak in w]  # forced
    doc = json.loads((data / "proto_swing.csv.json").read_text())
    for patch, match in (({"preset": "full-scale", "parameters": {}}, "the prototype preset's 0.38 Hz mode fits it"),
                         ({"control": "mtaps"}, "control mtaps")):
        shutil.copy(data / "proto_swing.csv", tmp_path / "swing.csv")
        (tmp_path / "swing.csv.json").write_text(json.dumps({**doc, **patch}))
        warned = [w for w in experiment(tmp_path / "swing.csv").warnings if peak in w]
        assert len(warned) == 1 and match in warned[0], warned
        ratio = float(warned[0].split(" is ")[1].split(" times")[0])
        assert ratio > RIG_MODE_FACTOR


def test_a_controlled_record_s_tensions_must_lie_in_its_rig_s_band(tmp_path):
    """A controlled record's line tensions lie in the band of the rig its sidecar
    describes (the law commands within it): the prototype's forced MTAPS record (median
    5.7 N) described as the full-scale rig (band 294 to 2,649 N) is warned about,
    naming the prototype's band, where the free-swing check cannot see it; the record as
    it is, and one whose sidecar names the full-scale preset but gives the prototype's
    own parameters (its band with them), are not."""
    import shutil

    from mtaps_jax.identification.experiments import experiment

    data = Path(__file__).resolve().parent.parent / "data" / "synthetic"
    band = "lies outside the band"
    assert not [w for w in experiment(data / "proto_mtaps_table2.csv").warnings if band in w]
    doc = json.loads((data / "proto_mtaps_table2.csv.json").read_text())
    for patch, warns in (({"preset": "full-scale", "parameters": {}}, True), ({"preset": "full-scale"}, False)):
        shutil.copy(data / "proto_mtaps_table2.csv", tmp_path / "rec.csv")
        (tmp_path / "rec.csv.json").write_text(json.dumps({**doc, **patch}))
        warned = [w for w in experiment(tmp_path / "rec.csv").warnings if band in w]
        assert bool(warned) == warns, warned
        if warns:
            assert "the prototype preset's band holds them" in warned[0] and "full-scale preset" in warned[0]
