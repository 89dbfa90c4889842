"""The reproduction of the paper (`mtaps reproduce`, `mtaps animate`): the paper's
numbers are read once from data/, `--quick` writes every file (valid PNGs with their
panels, a report with a row per number, a GIF of the asked frames), the committed
full report agrees with itself, and the inconsistencies' arithmetic is right."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

import mtaps_jax as m
from mtaps_jax._errors import ParameterError
from mtaps_jax.paper import inputs as _inputs
from mtaps_jax.paper import reproduce as _reproduce
from mtaps_jax.paper import scenarios as _scenarios

ISSUED_NUMBERS = (
    "band_mtaps", "band_hmclm", "reduction_mtaps", "reduction_hmclm", "improvement", "settling_hmclm",
    "settling_mtaps", "fig11_range", *[f"table2_{c}_{a}" for c in ("none", "mtaps")
                                       for a in ("theta1", "psi1", "theta2", "psi2")],
    *[f"table2_reduction_{a}" for a in ("theta1", "psi1", "theta2", "psi2")], "table2_reduction_mean",
    "safe_force",
)
"""What the report must compare: the two bands, the two mean reductions, the
improvement, the two settling times, Fig. 11's range, Table 2's eight amplitudes,
four reductions and mean, and the operator's force."""
EXPECTED_AXES = {
    "fig04-ss3-positioning.png": 4, "fig05-ss3-areas.png": 2, "fig06-ss4-positioning.png": 4,
    "fig07-ss4-areas.png": 2, "fig08-ss3-initial-sway.png": 4, "fig09-ss4-initial-sway.png": 4,
    "fig11-prototype-fig11.png": 4, "fig12-prototype-table2.png": 4, "table2-amplitudes.png": 2,
}
"""Panels per figure: the four angles (theta1, psi1, theta2, psi2) for the time
histories, the ASPD and the SBP for the areas, without and with the MTAPS for Table 2."""
PAPER_FIGURES = {
    "fig04-ss3-positioning.png": "Fig. 4", "fig05-ss3-areas.png": "Fig. 5", "fig06-ss4-positioning.png": "Fig. 6",
    "fig07-ss4-areas.png": "Fig. 7", "fig08-ss3-initial-sway.png": "Fig. 8", "fig09-ss4-initial-sway.png": "Fig. 9",
    "fig11-prototype-fig11.png": "Fig. 11", "fig12-prototype-table2.png": "Fig. 12",
    "table2-amplitudes.png": "Table 2",
}
QUICK_FRAMES = 6
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
BAND_AGREEMENT_DEG = {"mtaps": 0.01, "hmclm": 0.05}
"""The calibration's band (smooth law, sampled at 20 Hz) against the report's run of
the same gains (exact law, the metrics' Hermite reading), deg: the sampling reads a
peak up to about 0.01 deg low, and the smooth law's switches (0.01 m2 g wide) move the
MTAPS's band by less (4e-5 deg measured); the operators' one-sided law, smoothed at
its switch and at the force cap where K_i = 10 s/rad holds it a third of the time,
moves the HMCLM's by 0.02 to 0.03 deg."""


def test_every_issued_number_is_in_data_once():
    numbers = _inputs.paper_numbers()
    assert set(ISSUED_NUMBERS) <= set(numbers)
    assert all(n.kind in _inputs.KINDS for n in numbers.values())
    # the bands are what the gains are calibrated to; Table 2 what the prototype is fitted to
    assert numbers["band_mtaps"].kind == numbers["band_hmclm"].kind == "calibrated"
    assert {n.kind for k, n in numbers.items() if k.startswith("table2_")} == {"fitted"}
    assert numbers["reduction_mtaps"].kind == "prediction"
    # one source for Table 2: the same amplitudes as mtaps_jax/resources/paper/paper_table2_amplitudes.csv
    from mtaps_jax import paper_table2

    t2 = paper_table2()
    for case in ("none", "mtaps"):
        got = [numbers[f"table2_{case}_{a}"].value for a in ("theta1", "psi1", "theta2", "psi2")]
        np.testing.assert_array_equal(got, t2[case])


@pytest.mark.parametrize("row, match", [
    ("band_mtaps,abc,deg,calibrated,Fig. 4,x", "is not a number"),
    ("band_mtaps,1.2,deg,guessed,Fig. 4,x", "kind 'guessed'"),
    ("band_mtaps,1.2,deg,calibrated,Fig. 4", "5 fields, expected 6"),
])
def test_a_bad_numbers_file_names_its_line(tmp_path, row, match):
    path = tmp_path / "numbers.csv"
    path.write_text("# comment\nid,value,unit,kind,source,quote\n" + row + "\n")
    with pytest.raises(ParameterError, match=rf"numbers.csv:3: .*{match}"):
        _inputs.paper_numbers(path)


def test_the_comparison_takes_the_paper_values_from_data(tmp_path):
    text = _inputs.NUMBERS_CSV.read_text().replace("band_mtaps,1.2,", "band_mtaps,1.7,")
    path = tmp_path / "numbers.csv"
    path.write_text(text)
    numbers = _inputs.paper_numbers(path)
    sim = {"band_mtaps": {"ss3": 1.0, "ss4": 1.5}}
    row = next(r for r in _reproduce.comparison(numbers, sim) if r["id"] == "band_mtaps")
    assert row["paper"] == 1.7
    assert row["difference"] == pytest.approx({"ss3": -0.7, "ss4": -0.2})


def test_the_inconsistencies_arithmetic():
    """Independent arithmetic: Table 2's reductions from its amplitudes, the points
    between the two reductions, Table 1's limits."""
    items = {x["what"]: x["arithmetic"] for x in _reproduce.inconsistencies(_inputs.paper_numbers())}
    red = items["Table 2's reductions against its amplitudes"]
    assert "88.37, 90.81, 90.13, 90.72" in red  # 100 (1 - 0.45/3.87) = 88.37, ...
    assert "92.5 - 81.2 = 11.3 percentage points" in items["'about 10 %' improvement"]
    mu, m, g, th = 0.6, 80.0, 9.8, math.radians(10)
    slip = mu * m * g / (math.cos(th) + mu * math.sin(th))
    tip = m * g * 0.9 * math.sin(math.radians(26)) / (1.2 * math.cos(math.radians(26)))
    text = items["280 N against Table 1"]
    assert f"slip (Eq. 29) {slip:.1f} N" in text and f"tip (Eq. 31) {tip:.1f} N" in text
    assert f"{min(slip, tip) / 1.2:.1f} N" in text


def test_the_committed_report_agrees_with_itself():
    """The packaged report/ is a full run: the bands its calibration reached (smooth law, 20 Hz
    samples, inside the fit) are the bands its report runs show (exact law, the
    metrics' grid), its table has every number, its README is its JSON's, and its
    figures are there."""
    from mtaps_jax.paper import report as _report

    doc = json.loads(_inputs.COMMITTED_REPORT.read_text())
    assert doc["kind"] == "mtaps-jax reproduction" and not doc["settings"]["quick"]
    for control in ("mtaps", "hmclm"):
        cal = doc["calibration"][control]["band_deg"]
        for sea in _inputs.SEAS:
            assert doc["simulated"][f"band_{control}"][sea] == pytest.approx(cal[sea], abs=BAND_AGREEMENT_DEG[control])
    assert {r["id"] for r in doc["comparison"]} >= set(ISSUED_NUMBERS)
    folder = m.resource("report")
    for name in [*EXPECTED_AXES, "lift.gif", "README.md"]:
        assert (folder / name).is_file(), name
    assert doc["figures"] == {k: {"paper": PAPER_FIGURES[k], "axes": v} for k, v in EXPECTED_AXES.items()}
    assert (folder / "README.md").read_text() == _report.markdown(doc)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    from mtaps_jax.cli import main

    out = tmp_path_factory.mktemp("report")
    code = main(["reproduce", "--quick", "--out", str(out), "--frames", str(QUICK_FRAMES), "--quiet"])
    return code, out


def test_quick_writes_every_file(quick):
    from mtaps_jax.paper import report as _report

    code, out = quick
    assert code == 0
    for name in _report.OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    doc = json.loads((out / "reproduction.json").read_text())
    assert doc["settings"]["quick"]
    assert {k: v["axes"] for k, v in doc["figures"].items()} == EXPECTED_AXES
    from PIL import Image

    for name in EXPECTED_AXES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        with Image.open(out / name) as im:
            im.verify()
            assert im.format == "PNG" and min(im.size) > 200
    from mtaps_jax.viz.animate import gif_frames

    assert gif_frames((out / "lift.gif").read_bytes()) == QUICK_FRAMES == doc["animation"]["frames"]


def test_quick_report_has_a_row_per_number_with_the_data_value(quick):
    _, out = quick
    text = (out / "README.md").read_text()
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| (\w+) \| [^|]+ \| \w+ \| ([^|]+) \|", text, re.M)}
    numbers = _inputs.paper_numbers()
    for key, n in numbers.items():
        assert key in rows, key
        assert rows[key].strip() == f"{n.value:g} {n.unit}", key
    assert "do not compare them with the paper" in text  # the quick settings say so
    for name in EXPECTED_AXES:
        assert f"]({name})" in text


def test_animate_writes_the_frames_asked(tmp_path, capsys):
    from mtaps_jax.cli import main
    from mtaps_jax.viz.animate import gif_frames

    run = tmp_path / "run.csv"
    assert main(["simulate", "--preset", "prototype", "--control", "hmclm", "--duration", "3", "--save-rate", "20",
                 "--csv", str(run), "--quiet"]) == 0
    gif = tmp_path / "lift.gif"
    capsys.readouterr()
    assert main(["animate", str(run), str(run), "--out", str(gif), "--frames", "5", "--until", "2"]) == 0
    assert gif_frames(gif.read_bytes()) == 5
    said = capsys.readouterr()
    assert f"mtaps: wrote {gif} (5 frames" in said.err and said.out == ""  # on stderr, as every command
    assert main(["animate", str(run), "--out", str(gif), "--frames", "5", "--quiet"]) == 2  # kept without --force
    # beyond the 3 s run: refused, not clipped
    assert main(["animate", str(run), "--out", str(tmp_path / "b.gif"), "--until", "10", "--quiet"]) == 2
    assert not (tmp_path / "b.gif").exists()


def test_each_run_is_paired_with_its_references(monkeypatch):
    """`summaries` gives each run its own sea's uncontrolled run (for the reductions)
    and the same control from rest (for the initial sway's settling)."""
    from mtaps_jax.analysis import metrics as _metrics

    seen = {}

    def fake(p, traj, none_traj, y0, *, metrics, none_metrics, rest_traj=None):
        seen[traj] = (none_traj, rest_traj, metrics, none_metrics)
        return {}

    monkeypatch.setattr(_metrics, "summary", fake)
    monkeypatch.setattr(_scenarios, "steady_deg", lambda traj: None)
    n = len(_scenarios.SCENARIOS)
    runs = [(None, None)] * n
    _scenarios.summaries(runs, list(range(n)), [f"m{i}" for i in range(n)])
    at = {key: i for i, key in enumerate(_scenarios.SCENARIOS)}
    for (sea, control, sway), i in at.items():
        none, rest, metrics, none_metrics = seen[i]
        assert metrics == f"m{i}"
        if control == "none":
            assert none is None and none_metrics is None
        else:
            assert none == at[(sea, "none", False)] and none_metrics == f"m{none}"
        assert rest == (at[(sea, control, False)] if sway else None)


def test_the_variants_move_what_they_name():
    from mtaps_jax import PARAMETERS
    from mtaps_jax.model.kinematics import crane_to_ship, hoist_outlet

    gains = {"K": 8e4, "B": 6e3, "Ki": 1.0, "Ko": 1.0}
    p = _inputs.full_scale(gains, "ss3", "hmclm")
    by = {v.name: v for v in _scenarios.VARIANTS}
    # the luffing angle moves the boom and, with it, the hands: still `reach` from the tip at rest
    q = by["theta2y"].apply(p, 70.0)
    assert float(PARAMETERS["theta2y"].to_edge(PARAMETERS["theta2y"].get(q))) == pytest.approx(70.0)
    b = q.bodies
    tip = hoist_outlet(q.crane) - np.array([0.0, 0.0, float(b.L1 + b.L2 + 0.5 * b.sbp_length)])
    reach = np.linalg.norm(np.asarray(q.operators.hand_in) - np.asarray(crane_to_ship(q.crane, tip)))
    assert reach == pytest.approx(4.0, rel=1e-9)
    # the coupling: the elastic joint with k = kappa m2 g L2
    j = by["kappa"].apply(p, 17.4)
    assert not j.rigid_clamp
    assert float(j.bodies.joint_stiffness) == pytest.approx(17.4 * float(p.bodies.m2 * p.g * p.bodies.L2))
    # the winch's lag switches its state on; B / K keeps K
    assert by["winch_tau"].apply(p, 0.2).winch_lag and not p.winch_lag
    bk = by["B_per_K"].apply(p, 0.15)
    assert float(bk.taglines.B) == pytest.approx(0.15 * 8e4) and float(bk.taglines.K) == 8e4


def test_the_committed_report_s_tables_are_well_formed():
    """Every row of every Markdown table in mtaps_jax/resources/report/README.md has its header's cells (a
    bare pipe inside a cell, such as |angle|, would split it)."""
    lines = m.resource("report", "README.md").read_text().splitlines()
    header, tables = None, 0
    for line in lines:
        if not line.startswith("|"):
            header = None
            continue
        cells = len(re.split(r"(?<!\\)\|", line)) - 2
        if header is None:
            header, tables = cells, tables + 1
        assert cells == header, line[:80]
    assert tables >= 5  # calibration, numbers, Table 1, Table 2, sensitivity


def test_an_interrupted_reproduce_leaves_no_empty_folder(tmp_path, monkeypatch, capsys):
    """Ctrl-C (or a failure) before the report is written removes the folder the run
    made, and only an empty one it made: a folder that was there stays."""
    from mtaps_jax.cli import main
    from mtaps_jax.paper import reproduce as _reproduce

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_reproduce, "reproduce", interrupted)
    new = tmp_path / "report"
    assert main(["reproduce", "--quick", "--out", str(new), "--quiet"]) == 130
    assert not new.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert main(["reproduce", "--quick", "--out", str(kept), "--quiet"]) == 130
    assert kept.is_dir()
    assert "interrupted" in capsys.readouterr().err
