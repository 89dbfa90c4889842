"""A sea-state gain schedule: the gains tuned per cell of an (Hs, Tp, heading) grid of
JONSWAP seas (`SeaGrid`), each cell's rows a tune's rows (`tuning.table.tune_rows`),
warm-started from the cells tuned before it that neighbour it (`warm_starts`) and
verified as a gain table's rows are; and its interpolation (`Schedule.at`), which
gives the gains for any sea inside the grid's operable cells and refuses one outside,
naming the nearest operable cell. docs/tuning.md, "A sea-state gain schedule".

The schedule is a tune's table (`tune --config sea-schedule-full-scale`): its JSON is
the gain table's with a `schedule` entry (the grid), and each row's `sea` is its cell's
spec (`SeaGrid.spec`), so that `Schedule.from_table` reads it back."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from .._errors import ParameterError
from ..model.params import plausibility_warnings, set_params
from ..model.presets import preset, with_payload_mass
from ..sea.states import FROUDE_SCALE, Irregular, parse_sea
from ..sea.waves import steepness_limit
from .problem import ROW_KINDS

KINDS = ("mtaps", "hmclm")
"""A schedule's row kinds per cell: the MTAPS gains and the HMCLM's four tuned together
(no operators-only row: the joint row starts from its cell's MTAPS gains instead)."""
CONTROL_GAINS = {kind: ROW_KINDS[kind][1] for kind in KINDS}
"""The gains each control's schedule gives: K, B for the MTAPS; K, B, Ki, Ko for the HMCLM."""
AXES = ("hs", "tp", "heading")
UNITS = {"hs": "m", "tp": "s", "heading": "deg"}
ROW_KEYS = ("sea", "m2", "winch_tau_s", "winch_rate_N_per_s")
"""What a schedule's row must hold besides its gains (`Schedule.from_table`)."""
GRID_TOL = 1e-9
"""Relative tolerance within which a sea's Hs, Tp or heading is a grid node (the specs'
%g round trip is exact to far better)."""


@dataclasses.dataclass(frozen=True)
class SeaGrid:
    """The schedule's cells: JONSWAP seas of each significant wave height `hs` (m),
    peak period `tp` (s) and wave heading `heading` (deg, docs/seas.md), at the
    preset's scale, peak enhancement `gamma`. Each axis strictly increasing; every
    cell within the wave-steepness envelope (`sea.waves.steepness_limit`)."""

    hs: tuple[float, ...]
    tp: tuple[float, ...]
    heading: tuple[float, ...]
    gamma: float = 3.3

    def check(self, preset: str) -> "SeaGrid":
        """The grid, or an error naming what is wrong: an axis empty, not increasing or
        out of its range, a cell beyond the steepness envelope of `preset`'s scale."""
        for axis in AXES:
            values = getattr(self, axis)
            if not values:
                raise ParameterError(f"schedule.{axis}: give at least one value ({UNITS[axis]})")
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
                raise ParameterError(f"schedule.{axis} = {list(values)} must be finite numbers ({UNITS[axis]})")
            if any(b <= a for a, b in zip(values, values[1:])):
                raise ParameterError(f"schedule.{axis} = {list(values)} must increase strictly")
        if self.hs[0] <= 0 or self.tp[0] <= 0:
            raise ParameterError(f"schedule: Hs and Tp must be > 0 (got hs {list(self.hs)} m, tp {list(self.tp)} s)")
        if self.heading[0] < 0 or self.heading[-1] > 180:
            raise ParameterError(f"schedule.heading = {list(self.heading)} must lie in [0, 180] deg (0 following "
                                 "seas, 90 beam, 180 head seas; docs/seas.md)")
        if not (isinstance(self.gamma, (int, float)) and 1.0 <= self.gamma <= 7.0):
            raise ParameterError(f"schedule.gamma = {self.gamma} must lie in [1, 7] (JONSWAP's peak enhancement)")
        for tp in self.tp:
            limit = float(steepness_limit(tp, FROUDE_SCALE.get(preset, 1.0)))
            if self.hs[-1] > limit:
                raise ParameterError(f"schedule: Hs {self.hs[-1]:g} m at Tp {tp:g} s is beyond the wave-steepness "
                                     f"envelope ({limit:.3g} m, DNV-RP-C205); lower schedule.hs or raise schedule.tp")
        for parsed in (parse_sea(self.spec(*c)) for c in self.nodes()):
            assert isinstance(parsed, Irregular)
        return self

    def spec(self, hs: float, tp: float, heading: float) -> str:
        """The cell's sea spec (`sea.states.SPEC_HELP`), the row's `sea` in the table."""
        return f"jonswap:Hs={hs:g};Tp={tp:g};heading={heading:g};gamma={self.gamma:g}"

    def nodes(self):
        """Every cell's (hs, tp, heading), in the order the schedule tunes them: a path
        through the grid on which each cell neighbours the one before it (heading
        slowest, Hs fastest, each axis reversed on alternate passes), so that every cell
        after the first is warm-started from a cell tuned just before it."""
        out = []
        for i, heading in enumerate(self.heading):
            tps = self.tp if i % 2 == 0 else self.tp[::-1]
            for j, tp in enumerate(tps):
                hss = self.hs if (i * len(self.tp) + j) % 2 == 0 else self.hs[::-1]
                out.extend((hs, tp, heading) for hs in hss)
        return out

    def index(self, hs: float, tp: float, heading: float) -> tuple[int, int, int]:
        """The grid indices of a node (an error if it is none)."""
        return tuple(_node(getattr(self, a), v, a) for a, v in zip(AXES, (hs, tp, heading)))  # type: ignore[return-value]

    def to_json(self) -> dict:
        return {"hs_m": list(self.hs), "tp_s": list(self.tp), "heading_deg": list(self.heading), "gamma": self.gamma}

    @classmethod
    def from_json(cls, doc, where: str) -> "SeaGrid":
        if not (isinstance(doc, dict) and all(isinstance(doc.get(k), list) for k in ("hs_m", "tp_s", "heading_deg"))):
            raise ParameterError(f"{where}: its schedule entry must hold the lists hs_m, tp_s and heading_deg")
        return cls(tuple(doc["hs_m"]), tuple(doc["tp_s"]), tuple(doc["heading_deg"]), doc.get("gamma", 3.3))


def _snap(values, v: float) -> float:
    """`v`, or the node of `values` it lies within `GRID_TOL` of."""
    return next((x for x in values if abs(x - v) <= GRID_TOL * max(abs(x), 1.0)), v)


def _node(values, v: float, axis: str) -> int:
    for k, x in enumerate(values):
        if abs(x - v) <= GRID_TOL * max(abs(x), 1.0):
            return k
    raise ParameterError(f"{axis} {v:g} is no node of the schedule's grid ({list(values)})")


def sea_of(spec, preset: str = "full-scale") -> tuple[float, float, float, float]:
    """(Hs m, Tp s, heading deg, gamma) of an irregular sea's spec at `preset`'s scale; a
    regular or recorded sea is an error (a schedule is over wave spectra)."""
    sea = parse_sea(spec, preset)
    if not isinstance(sea, Irregular):
        raise ParameterError(f"--sea {spec}: a sea-state schedule is over irregular seas; give one as "
                             "jonswap:Hs=M;Tp=S;heading=DEG (or an irregular preset, e.g. ss4-irregular)")
    return float(sea.spectrum.Hs), float(sea.spectrum.Tp), float(sea.heading), float(sea.spectrum.gamma)


def warm_starts(grid: SeaGrid, key, done: dict) -> list[dict]:
    """The gains a cell's row starts from (`tune_rows`' `warm`): for an HMCLM row its own
    cell's MTAPS K and B with each neighbour's (else the preset's) Ki and Ko, then each
    neighbouring cell's row of the same kind tuned before it (one grid step along one
    axis), in the order they were tuned; a neighbour that fell back gives the gains its
    search found (`tuned_gains`), and a start with a gain that is not positive (an
    operators' fallback at zero gains) is left out."""
    m2, sea, kind = key
    at = grid.index(*sea_of(sea)[:3])
    near = []
    for (m, s, k), row in done.items():
        if m != m2 or k != kind or s == sea:
            continue
        step = sum(abs(a - b) for a, b in zip(grid.index(*sea_of(s)[:3]), at))
        if step == 1:
            near.append(row)
    searched = [row.get("tuned_gains") or row for row in near]  # a fallback's row keeps the search's own gains
    starts = [{g: row.get(g) for g in ROW_KINDS[kind][1]} for row in searched]
    mt = done.get((m2, sea, "mtaps"))
    if kind == "hmclm" and mt is not None:
        ops = [{"Ki": r.get("Ki"), "Ko": r.get("Ko")} for r in searched] or [{}]
        starts = [{"K": mt["K"], "B": mt["B"], **o} for o in ops] + starts
    return [g for g in starts if all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in g.values())]


def operable(row: dict) -> bool:
    """Whether a schedule's row holds: its verification met every constraint (no member
    diverged; each probability, or each member, within its limit) with its own
    control (an HMCLM row that fell back to the operators detached, the MTAPS law,
    does not hold for the HMCLM; `tuning.table.operators_off`), at gains within the
    closed loop's plausible ranges (`implausible`, which `Schedule.from_table` sets)."""
    return (not row.get("violated") and not any((row.get("violations") or {}).values())
            and row.get("control", ROW_KINDS[row["kind"]][0]) == ROW_KINDS[row["kind"]][0]
            and not row.get("implausible"))


def why_not(row: dict) -> str:
    """What a row that does not hold (`operable`) failed."""
    if row.get("control", ROW_KINDS[row["kind"]][0]) != ROW_KINDS[row["kind"]][0]:
        return f"its verified fallback is the {row['control']} law: {row.get('fallback') or 'operators detached'}"
    if row.get("implausible"):
        return f"its gains lie outside the closed loop's plausible range: {row['implausible']}"
    return row.get("violated") or "its verification failed"


def implausible(row: dict, preset_name: str) -> str:
    """'' where a row's gains lie within the closed loop's plausible ranges for its
    preset, payload mass and control (`model.params.gain_range`), else the first range
    they leave: a law so weak that the band spans only beyond 60 deg of sway is as good
    as off, and a schedule gives no such gains."""
    p = with_payload_mass(preset(preset_name, "calm", row.get("control", ROW_KINDS[row["kind"]][0])), float(row["m2"]))
    names = [g for g in CONTROL_GAINS[row["kind"]] if isinstance(row.get(g), (int, float)) and row[g] > 0]
    p = set_params(p, {g: float(row[g]) for g in names})
    warnings = plausibility_warnings(p, p, names=names)
    return warnings[0] if warnings else ""


@dataclasses.dataclass(frozen=True)
class Corner:
    """One cell around an interpolated sea: its node, whether it holds (`operable`),
    its gains, the weight it takes and its verified figures."""

    node: tuple[float, float, float]
    operable: bool
    gains: dict
    weight: float
    figures: dict


class Schedule:
    """A sea-state schedule read from its table (`from_table`): per control, each
    cell's row."""

    def __init__(self, grid: SeaGrid, preset: str, m2: float, rows: dict, source: str):
        self.grid, self.preset, self.m2, self.rows, self.source = grid, preset, m2, rows, source
        self.controls = sorted({c for c, _ in rows})
        any_row = next(iter(rows.values()))
        self.winch = (float(any_row["winch_tau_s"]), float(any_row["winch_rate_N_per_s"]))
        """The tuning winch's lag (s) and rate limit (N/s) the gains were tuned and verified with."""

    @classmethod
    def from_table(cls, doc, source: str) -> "Schedule":
        """The schedule of a tune's table JSON with a `schedule` entry; anything else, or
        a table missing a cell's row, is an error naming it."""
        where = f"schedule {source}"
        if not isinstance(doc, dict) or "schedule" not in doc or not isinstance(doc.get("rows"), list):
            raise ParameterError(f"{where}: not a sea-state schedule (a tune's table JSON with a schedule entry, "
                                 "tune --config sea-schedule-full-scale --out PREFIX)")
        grid = SeaGrid.from_json(doc["schedule"], where).check(str(doc.get("preset")))
        rows, masses, winches = {}, set(), set()
        for r in doc["rows"]:
            if not isinstance(r, dict) or r.get("kind") not in KINDS:
                continue
            missing = [k for k in ROW_KEYS if not isinstance(r.get(k), (str,) if k == "sea" else (int, float))]
            if missing:
                raise ParameterError(f"{where}: a {r['kind']} row lacks {', '.join(missing)}; give a tune's table JSON "
                                     "as written")
            winches.add((float(r["winch_tau_s"]), float(r["winch_rate_N_per_s"])))
            node = grid.index(*sea_of(r["sea"], str(doc.get("preset")))[:3])
            if not all(isinstance(r.get(g), (int, float)) and r[g] > 0 for g in ("K", "B")):
                raise ParameterError(f"{where}: the {r['kind']} row of {r['sea']} lacks positive gains K, B")
            if operable(r) and not all(isinstance(r.get(g), (int, float)) and r[g] >= 0
                                       for g in CONTROL_GAINS[r["kind"]]):
                raise ParameterError(f"{where}: the {r['kind']} row of {r['sea']} lacks gains "
                                     f"{', '.join(CONTROL_GAINS[r['kind']])} >= 0")
            r = {**r, "implausible": implausible(r, str(doc.get("preset")))}
            rows[(r["kind"], node)] = r
            masses.add(float(r["m2"]))
        if len(winches) > 1:
            raise ParameterError(f"{where}: its rows were tuned with different winches ({sorted(winches)}); a "
                                 "schedule is tuned with one")
        if len(masses) != 1:
            raise ParameterError(f"{where}: a schedule is for one payload mass, its rows give "
                                 f"{sorted(masses) or 'none'} kg")
        controls = sorted({c for c, _ in rows})
        for c in controls:
            missing = [grid.spec(*n) for n in grid.nodes() if (c, grid.index(*n)) not in rows]
            if missing:
                raise ParameterError(f"{where}: no {c} row for {len(missing)} cell(s), e.g. {missing[0]}; rerun the "
                                     "tune (--resume finishes an interrupted one)")
        return cls(grid, str(doc.get("preset")), masses.pop(), rows, source)

    def _row(self, control: str, node) -> dict:
        return self.rows[(control, self.grid.index(*node))]

    def nearest_operable(self, control: str, hs: float, tp: float, heading: float) -> tuple[float, float, float] | None:
        """The operable cell nearest a sea, in each axis's steps (Hs, Tp, heading scaled
        by their grid's span), or None if no cell holds."""
        spans = [(v[-1] - v[0]) or 1.0 for v in (self.grid.hs, self.grid.tp, self.grid.heading)]
        best = None
        for node in self.grid.nodes():
            if not operable(self._row(control, node)):
                continue
            d = math.dist([a / s for a, s in zip(node, spans)], [a / s for a, s in zip((hs, tp, heading), spans)])
            if best is None or d < best[0]:
                best = (d, node)
        return None if best is None else best[1]

    def _refuse(self, control: str, sea: tuple, why: str):
        near = self.nearest_operable(control, *sea)
        where = ("no cell of the schedule holds for " + control if near is None else
                 f"the nearest operable cell is {self.grid.spec(*near)}")
        raise ParameterError(f"Hs {sea[0]:g} m, Tp {sea[1]:g} s, heading {sea[2]:g} deg: {why}; {where}")

    def at(self, control: str, hs: float, tp: float, heading: float) -> tuple[dict, list[Corner], list[str]]:
        """The gains for a sea (edge units), the cells around it and warnings: multilinear
        interpolation of the log-gains over the grid's box that holds the sea, every
        corner of which must hold (`operable`). A sea below the lowest Hs takes the
        lowest cells' gains (a milder sea than they were verified in, warned); a sea
        outside the grid's Tp or heading, above its highest Hs, or with a corner that
        does not hold is refused, naming the nearest operable cell."""
        if control not in CONTROL_GAINS:
            raise ParameterError(f"--control {control}: a schedule gives gains for {', '.join(KINDS)}")
        if control not in self.controls:
            raise ParameterError(f"--control {control}: the schedule {self.source} has rows for "
                                 f"{', '.join(self.controls)} only")
        g = self.grid
        hs, tp, heading = (_snap(getattr(g, a), v) for a, v in zip(AXES, (hs, tp, heading)))
        sea, notes = (hs, tp, heading), []
        if hs > g.hs[-1] * (1 + GRID_TOL):
            self._refuse(control, sea, f"Hs {hs:g} m is above the schedule's highest, {g.hs[-1]:g} m")
        if hs < g.hs[0]:
            notes.append(f"Hs {hs:g} m is below the schedule's lowest, {g.hs[0]:g} m: its gains are those cells', "
                         "verified in a higher sea")
        for axis, v in (("tp", tp), ("heading", heading)):
            values = getattr(g, axis)
            if not values[0] * (1 - GRID_TOL) - GRID_TOL <= v <= values[-1] * (1 + GRID_TOL) + GRID_TOL:
                self._refuse(control, sea, f"{axis} {v:g} {UNITS[axis]} lies outside the schedule's "
                                           f"{values[0]:g} to {values[-1]:g} {UNITS[axis]}")
        brackets = [_bracket(g.hs, max(hs, g.hs[0])), _bracket(g.tp, tp), _bracket(g.heading, heading)]
        corners = []
        for choice in itertools.product(*[[(k0, 1 - t), (k1, t)] for k0, k1, t in brackets]):
            weight = float(np.prod([w for _, w in choice]))
            node = tuple(getattr(g, a)[k] for a, (k, _) in zip(AXES, choice))
            if weight == 0.0 or any(c.node == node for c in corners):
                continue
            row = self._row(control, node)
            corners.append(Corner(node, operable(row), {n: row.get(n) for n in CONTROL_GAINS[control]}, weight,
                                  _figures(row)))
        failing = [c for c in corners if not c.operable]
        if failing:
            self._refuse(control, sea, f"the cell {g.spec(*failing[0].node)} around it does not hold "
                                       f"({why_not(self._row(control, failing[0].node))})")
        return {n: _blend([(c.weight, float(c.gains[n])) for c in corners]) for n in CONTROL_GAINS[control]}, \
            corners, notes

    def top(self, control: str, tp: float, heading: float) -> float:
        """m, the highest Hs at (tp, heading) the schedule gives gains for (`at`), 0 if
        none: the schedule's envelope there."""
        best = 0.0
        for hs in self.grid.hs:
            try:
                self.at(control, hs, tp, heading)
            except ParameterError:
                break
            best = hs
        return best


class ControlSchedule:
    """One control's gains from a schedule, as an operability chart takes them
    (`analysis.operability.chart`'s `schedules`)."""

    def __init__(self, schedule: Schedule, control: str):
        if control not in schedule.controls:
            raise ParameterError(f"the schedule {schedule.source} has no {control} rows (it has "
                                 f"{', '.join(schedule.controls)})")
        self.schedule, self.control = schedule, control

    def envelope(self, tp: float, heading: float) -> float:
        """m, the highest Hs the schedule gives gains for at (tp, heading) (`Schedule.top`)."""
        return self.schedule.top(self.control, tp, heading)

    def cell_gains(self) -> dict:
        """{cell spec: gains} of every cell that holds for the control (`operable`)."""
        g = self.schedule.grid
        rows = {g.spec(*n): self.schedule.rows[(self.control, g.index(*n))] for n in g.nodes()}
        return {spec: {n: float(r[n]) for n in CONTROL_GAINS[self.control]} for spec, r in rows.items() if operable(r)}

    def gains(self, hs, tp: float, heading: float) -> dict:
        """{gain: (k,) values, edge units} for the heights `hs` (k,) m (`Schedule.at`)."""
        each = [self.schedule.at(self.control, float(h), tp, heading)[0] for h in np.atleast_1d(hs)]
        return {g: np.array([e[g] for e in each]) for g in CONTROL_GAINS[self.control]}


def _blend(pairs) -> float:
    """The weighted mean of (weight, gain) pairs in log-gain (the gains span decades),
    or of the gains themselves where one is 0 (an HMCLM fallback's operators at zero
    gains, `tuning.table.operators_off`)."""
    total = sum(w for w, _ in pairs)
    if all(v > 0 for _, v in pairs):
        return float(math.exp(sum(w * math.log(v) for w, v in pairs) / total))
    return float(sum(w * v for w, v in pairs) / total)


def _bracket(values, v: float) -> tuple[int, int, float]:
    """(k0, k1, t): v = (1 - t) values[k0] + t values[k1], the nodes around v."""
    if len(values) == 1:
        return 0, 0, 0.0
    k = int(np.clip(np.searchsorted(values, v, side="right") - 1, 0, len(values) - 2))
    t = (v - values[k]) / (values[k + 1] - values[k])
    t = float(np.clip(t, 0.0, 1.0))
    return k, k + 1, t


FIGURES = ("reduction_mean_pct", "worst_reduction_mean_pct", "worst_headroom_N", "worst_operator_margin_N",
           "worst_min_cable_ratio", "p_band", "p_band_hi", "p_operator", "p_operator_hi", "p_slack", "p_slack_hi",
           "violated", "crossing_check")
"""A cell's verified figures that `mtaps gains` prints beside the gains."""


def _figures(row: dict) -> dict:
    return {k: row[k] for k in FIGURES if k in row}

