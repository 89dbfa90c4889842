"""The sea-state gain schedule (`tuning.schedule`): its grid and the path it is tuned
along, the warm starts, the interpolation (at its own cells the cells' gains; between
them log-linear; refusals naming the nearest operable cell), the packaged schedule, and
`mtaps gains` on it."""

import itertools
import json
import math

import numpy as np
import pytest

from mtaps_jax._errors import ParameterError
from mtaps_jax.cli import main
from mtaps_jax.commands._common import read_table
from mtaps_jax.tuning import schedule as TS

GRID = TS.SeaGrid((1.5, 3.0, 4.5), (8.0, 10.0, 12.0), (90.0, 120.0, 150.0))
GAIN_RTOL = 1e-12
"""The interpolation at a node is that node's gains up to the exp(log) round trip."""


def _table(grid: TS.SeaGrid, broken=(), detached=(), preset="full-scale", m2=600.0):
    """A schedule's table JSON with made-up gains (a smooth function of the cell), the
    `broken` nodes' rows violating a constraint and the `detached` nodes' HMCLM rows
    fallen back to the MTAPS law."""
    rows = []
    for hs, tp, heading in grid.nodes():
        for kind in TS.KINDS:
            k = 2e5 * math.exp(-0.3 * hs) * (tp / 10) * (1 + heading / 300)
            row = {"kind": kind, "control": kind, "sea": grid.spec(hs, tp, heading), "m2": m2, "K": k, "B": 0.8 * k,
                   "Ki": None, "Ko": None, "winch_tau_s": 0.2, "winch_rate_N_per_s": 4709.0, "violated": "",
                   "violations": {"diverged": 0, "band": 0, "operator": 0, "slack": 0}, "p_band": 1e-4}
            if kind == "hmclm":
                row.update(Ki=0.5 * hs, Ko=2.0 / tp)
            if (hs, tp, heading) in broken:
                row.update(violated="band p 0.03 > 0.01", violations={"diverged": 0, "band": 1, "operator": 0,
                                                                      "slack": 0})
            if kind == "hmclm" and (hs, tp, heading) in detached:
                row.update(control="mtaps", Ki=None, Ko=None, fallback="operators detached")
            rows.append(row)
    return {"preset": preset, "schedule": grid.to_json(), "rows": rows}


def test_the_grid_is_tuned_along_a_path_of_neighbours():
    """Every cell once, each a single grid step from the one tuned before it, so that
    each cell after the first has a warm start."""
    nodes = GRID.nodes()
    assert sorted(nodes) == sorted(itertools.product(GRID.hs, GRID.tp, GRID.heading))
    for a, b in zip(nodes, nodes[1:]):
        assert sum(abs(i - j) for i, j in zip(GRID.index(*a), GRID.index(*b))) == 1, (a, b)
    assert GRID.check("full-scale") is GRID


@pytest.mark.parametrize("grid, match", [
    (TS.SeaGrid((3.0, 1.5), (10.0,), (120.0,)), "must increase strictly"),
    (TS.SeaGrid((), (10.0,), (120.0,)), "at least one value"),
    (TS.SeaGrid((1.5,), (10.0,), (200.0,)), r"must lie in \[0, 180\]"),
    (TS.SeaGrid((1.5, 9.0), (8.0,), (120.0,)), "beyond the wave-steepness envelope"),
    (TS.SeaGrid((1.5,), (10.0,), (120.0,), gamma=9.0), "gamma"),
])
def test_a_bad_grid_is_refused_naming_what_is_wrong(grid, match):
    with pytest.raises(ParameterError, match=match):
        grid.check("full-scale")


def test_warm_starts_are_the_neighbours_tuned_before_and_the_cells_own_mtaps_row():
    doc = _table(GRID)
    done = {(r["m2"], r["sea"], r["kind"]): r for r in doc["rows"]}
    key = (600.0, GRID.spec(3.0, 10.0, 120.0), "mtaps")
    starts = TS.warm_starts(GRID, key, {k: v for k, v in done.items() if k != key})
    assert len(starts) == 6 and all(set(s) == {"K", "B"} for s in starts)  # six neighbours of the centre
    corner = (600.0, GRID.spec(1.5, 8.0, 90.0), "hmclm")
    starts = TS.warm_starts(GRID, corner, {k: v for k, v in done.items() if k != corner})
    own = done[(600.0, GRID.spec(1.5, 8.0, 90.0), "mtaps")]
    # its own MTAPS K, B with each of its three neighbours' Ki, Ko, then the neighbours' own four gains
    assert len(starts) == 6 and all(s["K"] == own["K"] for s in starts[:3])
    assert TS.warm_starts(GRID, key, {}) == []
    # a neighbour whose HMCLM row fell back (operators detached: no Ki, Ko; or at zero gains) gives the gains its
    # search found, and a start with a gain at zero is left out
    centre = (600.0, GRID.spec(3.0, 10.0, 120.0), "hmclm")
    near = {k: dict(v) for k, v in done.items() if k != centre}
    below = (600.0, GRID.spec(1.5, 10.0, 120.0), "hmclm")
    found = {"K": 1e5, "B": 2e5, "Ki": 0.3, "Ko": 0.4}
    near[below].update(control="mtaps", Ki=None, Ko=None, tuned_gains=found)
    above = (600.0, GRID.spec(4.5, 10.0, 120.0), "hmclm")
    near[above].update(Ki=0.0, Ko=0.0, tuned_gains=None)
    starts = TS.warm_starts(GRID, centre, near)
    assert found in starts and all(v > 0 for s in starts for v in s.values())
    assert all(set(s) == {"K", "B", "Ki", "Ko"} for s in starts) and len(starts) == 10  # 6 + 6, two left out


def test_the_interpolation_at_its_own_cells_gives_their_gains():
    """At every node of the grid, for both controls, the schedule's gains are that
    cell's, and the cells around are the node alone (weight 1)."""
    s = TS.Schedule.from_table(_table(GRID), "made-up")
    for node in GRID.nodes():
        for control in TS.KINDS:
            gains, corners, notes = s.at(control, *node)
            row = s.rows[(control, GRID.index(*node))]
            assert set(gains) == set(TS.CONTROL_GAINS[control]) and not notes
            for g, v in gains.items():
                assert v == pytest.approx(row[g], rel=GAIN_RTOL)
            assert [c.node for c in corners] == [node] and corners[0].weight == 1.0


def test_between_cells_the_gains_are_log_linear_and_zeros_linear():
    s = TS.Schedule.from_table(_table(GRID), "made-up")
    g, corners, _ = s.at("mtaps", 2.25, 10.0, 120.0)  # halfway in Hs
    a, b = (s.rows[("mtaps", GRID.index(h, 10.0, 120.0))]["K"] for h in (1.5, 3.0))
    assert g["K"] == pytest.approx(math.sqrt(a * b), rel=GAIN_RTOL) and len(corners) == 2
    g, corners, _ = s.at("mtaps", 2.0, 10.0, 120.0)  # a third of the way in Hs: weights 2/3 and 1/3
    assert g["K"] == pytest.approx(a ** (2 / 3) * b ** (1 / 3), rel=GAIN_RTOL)
    assert sorted(c.weight for c in corners) == pytest.approx([1 / 3, 2 / 3])
    assert s.at("mtaps", 3.0 * (1 + 1e-12), 10.0, 120.0)[1][0].node == (3.0, 10.0, 120.0)  # on a node, within GRID_TOL
    g, corners, _ = s.at("hmclm", 2.0, 9.0, 100.0)  # inside a box: eight corners, weights summing to 1
    assert len(corners) == 8 and sum(c.weight for c in corners) == pytest.approx(1.0)
    ks = [c.gains["K"] for c in corners]
    assert min(ks) <= g["K"] <= max(ks)
    assert TS._blend([(0.5, 0.0), (0.5, 2.0)]) == 1.0  # an operators' fallback at zero gains: linear
    assert TS._blend([(0.25, 1.0), (0.75, 16.0)]) == pytest.approx(8.0)


def test_a_sea_outside_the_operable_cells_is_refused_naming_the_nearest_operable_one():
    broken = {(4.5, 10.0, 120.0)}
    s = TS.Schedule.from_table(_table(GRID, broken=broken, detached={(3.0, 8.0, 90.0)}), "made-up")
    with pytest.raises(ParameterError, match=r"Hs 4 m.*does not hold \(band p 0.03 > 0.01\); the nearest operable "
                                             r"cell is jonswap:Hs=4.5;Tp=10;heading=150"):
        s.at("mtaps", 4.0, 10.0, 140.0)
    with pytest.raises(ParameterError, match="above the schedule's highest, 4.5 m"):
        s.at("mtaps", 5.0, 10.0, 120.0)
    with pytest.raises(ParameterError, match="tp 14 s lies outside the schedule's 8 to 12 s"):
        s.at("mtaps", 2.0, 14.0, 120.0)
    with pytest.raises(ParameterError, match="fallback is the mtaps law"):
        s.at("hmclm", 3.0, 8.0, 90.0)
    assert s.at("mtaps", 3.0, 8.0, 90.0)[0]  # the MTAPS row of that cell holds
    gains, _, notes = s.at("mtaps", 0.5, 10.0, 120.0)  # warned: `mtaps gains` exits 4 under --strict
    assert gains == s.at("mtaps", 1.5, 10.0, 120.0)[0] and "below the schedule's lowest" in notes[0]
    assert s.top("mtaps", 10.0, 120.0) == 3.0 and s.top("mtaps", 10.0, 90.0) == 4.5
    sched = TS.ControlSchedule(s, "mtaps")
    both = sched.gains(np.array([1.5, 3.0]), 10.0, 120.0)
    assert both["K"].shape == (2,) and sched.envelope(10.0, 125.0) == 3.0


def test_a_table_that_is_no_schedule_is_refused():
    with pytest.raises(ParameterError, match="not a sea-state schedule"):
        TS.Schedule.from_table(read_table("gains-full-scale", "--schedule", "x"), "gains-full-scale")
    doc = _table(GRID)
    doc["rows"] = doc["rows"][:-2]
    with pytest.raises(ParameterError, match="no hmclm row for 1 cell"):
        TS.Schedule.from_table(doc, "cut")
    doc = _table(GRID)
    doc["rows"][0]["m2"] = 800.0
    with pytest.raises(ParameterError, match="one payload mass"):
        TS.Schedule.from_table(doc, "two masses")
    doc = _table(GRID)
    doc["rows"][3]["winch_tau_s"] = 0.1
    with pytest.raises(ParameterError, match="different winches"):
        TS.Schedule.from_table(doc, "two winches")
    doc = _table(GRID)
    del doc["rows"][5]["winch_rate_N_per_s"]
    with pytest.raises(ParameterError, match="lacks winch_rate_N_per_s"):
        TS.Schedule.from_table(doc, "edited")


def test_the_packaged_schedule_reads_and_reproduces_its_cells():
    """The committed full-scale schedule: 3 x 3 x 3 cells, MTAPS and HMCLM rows, its
    operable cells' gains given back at their nodes."""
    s = TS.Schedule.from_table(read_table("sea-schedule-full-scale", "--schedule", "x"), "sea-schedule-full-scale")
    assert (len(s.grid.hs), len(s.grid.tp), len(s.grid.heading)) == (3, 3, 3) and s.controls == ["hmclm", "mtaps"]
    held = 0
    for node in s.grid.nodes():
        for control in TS.KINDS:
            row = s.rows[(control, s.grid.index(*node))]
            if not TS.operable(row):
                continue
            held += 1
            gains = s.at(control, *node)[0]
            assert all(gains[g] == pytest.approx(row[g], rel=GAIN_RTOL) for g in gains)
    assert held > 0


def test_mtaps_gains_prints_the_gains_and_refuses_what_it_cannot_give(capsys):
    s = TS.Schedule.from_table(read_table("sea-schedule-full-scale", "--schedule", "x"), "x")
    node = next(n for n in s.grid.nodes() if TS.operable(s.rows[("mtaps", s.grid.index(*n))]))
    spec = f"jonswap:Hs={node[0]:g};Tp={node[1]:g};heading={node[2]:g}"
    assert main(["gains", "--sea", spec, "--control", "mtaps", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    row = s.rows[("mtaps", s.grid.index(*node))]
    assert doc["gains"] == pytest.approx({"K": row["K"], "B": row["B"]}, rel=GAIN_RTOL)
    assert doc["cells"][0]["weight"] == 1.0 and doc["m2"] == s.m2 and doc["winch_tau_s"] == s.winch[0]
    for argv, match in [
        (["gains", "--sea", "ss4"], "over irregular seas"),
        (["gains", "--sea", spec, "--m2", "800"], "tuned for m2 600 kg"),
        (["gains", "--sea", spec, "--preset", "prototype"], "no packaged sea-state schedule"),
        (["gains", "--sea", spec, "--control", "none"], "gives gains for mtaps, hmclm"),
        (["gains", "--sea", spec, "--schedule", "gains-full-scale"], "not a sea-state schedule"),
    ]:
        assert main(argv) == 2, argv
        assert match in capsys.readouterr().err, argv
