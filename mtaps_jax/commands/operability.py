"""`mtaps operability`: the limiting significant wave height of a lift for each peak
period and heading of a grid, per control (`analysis.operability`), as a CSV table, a
JSON document and a chart."""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path

from .._errors import ParameterError
from ..analysis import operability as _op
from ..analysis.batch import BATCH_SOLVER
from ..analysis.engine import ENGINES, check_engine
from ..analysis.files import atomic_write, provenance
from ..model.params import PARAMETERS, set_params
from ..model.presets import CONTROLS, with_control
from ..sea.scatter import froude, read_scatter, tz_over_tp, workability
from ..sea.states import FROUDE_SCALE
from ..sea.waves import steepness_limit
from ..tuning.schedule import ControlSchedule
from ..viz.plots import operability_png
from ._common import (
    add_model_options,
    add_quiet,
    add_solver_options,
    add_strict,
    build_params,
    check_conflicts,
    dumps,
    early_warnings,
    enable_compilation_cache,
    parse_list,
    plausibility,
    read_table,
    real,
    reference_params,
    solver_config,
    status,
    warn,
)
from ._outputs import Output, check_outputs, out_prefix
from .gains import check_mass
from .gains import load as load_schedule

TP_FULL_SCALE = (8.0, 10.0, 12.0)
"""s, the default peak periods at full scale; a model preset takes them Froude-scaled."""
HEADINGS = (90.0, 120.0, 150.0)
"""deg, the default wave headings (docs/seas.md: 90 beam seas, 180 head seas)."""
MAX_CELLS = 2000
"""Cells (controls x periods x headings) of one chart at most: about 10 s each."""
MAX_SEEDS = 64
CI_WARN_SHARE = 0.1
"""A cell's 95 % interval wider than this share of its limit on either side is warned
about: give more seeds."""
CSV_COLUMNS = ("control", "tp_s", "heading_deg", "hs_limit_m", "hs_limit_ci_m", "hs_limit_lo_m", "hs_limit_hi_m",
               "limiting_criterion", "monotone", "steepness_limit_m", "p_lines", "p_operators", "p_cable_slack",
               "sway_mpm_deg", "hs_limit_linear_m", "linear_agrees", "op_wf_m")


def _gains_table(text: str) -> dict:
    """A gain table's JSON (`tune`'s `--out PREFIX.json`), by path or packaged name
    (`gains-full-scale`, mtaps_jax/resources/tuning/)."""
    return read_table(text, "--gains", "gains-full-scale")


def _table_row(doc: dict, text: str, control: str, sea: str | None, preset: str) -> dict:
    """The table's row for `control` (its own kind, not a variant) at `sea`."""
    rows = [r for r in doc["rows"] if isinstance(r, dict) and r.get("control") == control
            and r.get("kind", control) == control and r.get("preset", preset) == preset]
    if not rows:
        raise ParameterError(f"--gains {text}: no {control} row for preset {preset}; drop {control} from --control "
                             "or give a table that has one")
    seas = sorted({str(r.get("sea")) for r in rows})
    if sea is None and len(seas) > 1:
        raise ParameterError(f"--gains {text}: its {control} rows are tuned for {', '.join(seas)}; choose one with "
                             "--gains-sea")
    pick = [r for r in rows if sea is None or r.get("sea") == sea]
    if not pick:
        raise ParameterError(f"--gains-sea {sea}: the table's {control} rows are for {', '.join(seas)}")
    return pick[0]


SCHEDULE = "schedule"
"""`--gains schedule`: the preset's packaged sea-state schedule (`mtaps gains`)."""


def _gains_given(args, tps, headings):
    """What `--gains` names, read once: (the sea-state schedule, None) for `schedule`
    (the preset's packaged one) or a schedule's JSON, (None, the table) for a gain
    table, (None, None) without --gains; a schedule that does not span the chart's
    periods and headings, or beside --gains-sea or --K/--B/--Ki/--Ko, is an error."""
    if not args.gains:
        return None, None
    doc = None if args.gains == SCHEDULE else _gains_table(args.gains)
    if doc is not None and "schedule" not in doc:
        return None, doc
    schedule = load_schedule(None if args.gains == SCHEDULE else args.gains, args.preset, "--gains", doc=doc)
    given = [f"--{g}" for g in ("K", "B", "Ki", "Ko") if getattr(args, g) is not None]
    if given or args.gains_sea is not None:
        raise ParameterError(f"--gains {args.gains}: the schedule gives each run's gains for its sea; drop "
                             f"{', '.join(given or ['--gains-sea'])}")
    g = schedule.grid
    for option, values, axis in (("--tp", tps, g.tp), ("--heading", headings, g.heading)):
        out = [v for v in values if not axis[0] - 1e-9 <= v <= axis[-1] + 1e-9]
        if out:
            raise ParameterError(f"{option} {', '.join(f'{v:g}' for v in out)}: outside the schedule's "
                                 f"{axis[0]:g} to {axis[-1]:g} ({schedule.source}); give {option} within it")
    return schedule, None


def _workability(rows, scatter, alpha: float | None) -> dict:
    """The share of `scatter`'s sea states (at the chart's scale) in which the lift can
    be made, per control and heading: within OP_WF = alpha x OP_LIM with `alpha`, else
    OP_LIM (`sea.scatter.workability`)."""
    out = []
    for control in dict.fromkeys(r["control"] for r in rows):
        for heading in dict.fromkeys(r["heading_deg"] for r in rows):
            mine = sorted((r for r in rows if r["control"] == control and r["heading_deg"] == heading),
                          key=lambda r: r["tp_s"])
            limits = [r["op_wf_m"] if alpha is not None else r["hs_limit_m"] for r in mine]
            share, uncovered = workability(scatter, [r["tp_s"] for r in mine], limits)
            out.append({"control": control, "heading_deg": heading, "workability": share, "uncovered": uncovered})
    return {"scatter": scatter.source, "period": scatter.period, "gamma": scatter.gamma,
            "tz_over_tp": tz_over_tp(scatter.gamma) if scatter.period == "tz" else None,
            "limit": "op_wf_m" if alpha is not None else "hs_limit_m", "cells": out}


def _control_params(args, base, control, table, text):
    """The control's parameters: the preset with --set, the table's row (its gains and
    winch) or --K/--B/--Ki/--Ko; and the gains used, for the JSON."""
    p = with_control(base, control)
    used = {}
    if control == "none":
        return p, used
    if table is not None:
        row = _table_row(table, text, control, args.gains_sea, args.preset)
        p = set_params(p, {g: float(v) for g in ("K", "B", "Ki", "Ko") if isinstance(v := row.get(g), (int, float))
                           and math.isfinite(v) and not (control == "mtaps" and g in ("Ki", "Ko"))})
        p = set_params(p, {name: float(row[key]) for key, name in (("winch_tau_s", "winch_tau"),
                           ("winch_rate_N_per_s", "winch_rate")) if isinstance(row.get(key), (int, float))})
        used["table_row"] = {"sea": row.get("sea"), "m2": row.get("m2")}
    p = set_params(p, {g: v for g in ("K", "B", "Ki", "Ko") if (v := getattr(args, g)) is not None
                       and not (control == "mtaps" and g in ("Ki", "Ko"))})
    keep = ("K", "B") if control == "mtaps" else ("K", "B", "Ki", "Ko")
    used.update({g: float(PARAMETERS[g].to_edge(float(PARAMETERS[g].get(p)))) for g in keep})
    used["winch_tau_s"] = float(p.taglines.winch_tau)
    return p, used


def _csv(rows) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})
    return buf.getvalue()


def _row(cell: _op.Cell, alpha: float | None, scale: float) -> dict:
    """A cell's row: `steepness_limit_m` the wave-steepness envelope, `envelope_m` the
    height the scan went up to (below it where a gain schedule's top is lower)."""
    L = cell.limit
    steepness = float(steepness_limit(cell.tp, scale))
    values = (L.at_limit or {}).get("values", {})
    return {
        "control": cell.control, "tp_s": cell.tp, "heading_deg": cell.heading,
        "hs_limit_m": round(L.hs_limit, 4), "hs_limit_ci_m": None if math.isnan(L.ci_half_width) else round(
            L.ci_half_width, 4),
        "hs_limit_lo_m": round(L.ci[0], 4) if not math.isnan(L.ci[0]) else None,
        "hs_limit_hi_m": round(L.ci[1], 4) if not math.isnan(L.ci[1]) else None,
        "limiting_criterion": L.criterion, "monotone": L.monotone, "steepness_limit_m": round(steepness, 4),
        "envelope_m": round(L.envelope, 4),
        "p_lines": values.get("lines"), "p_operators": values.get("operators"),
        "p_cable_slack": values.get("cable_slack"), "sway_mpm_deg": values.get("sway"),
        "hs_limit_linear_m": None if cell.linear is None else round(cell.linear[0], 4),
        "linear_criterion": None if cell.linear is None else cell.linear[1],
        "linear_agrees": cell.linear_agrees,
        "op_wf_m": None if alpha is None else round(alpha * L.hs_limit, 4),
        "per_seed_hs_limit_m": [round(x, 4) for x in L.per_seed],
        "scan": [{"hs_m": round(h, 4), "fails": f} for h, f in L.scan],
    }


def run(args) -> int:
    controls = parse_list(args.control, "--control", str, "control names")
    for c in controls:
        if c not in CONTROLS:
            raise ParameterError(f"--control: unknown control {c!r}; choose from {sorted(CONTROLS)}")
    check_conflicts(args, controls)
    scale = FROUDE_SCALE.get(args.preset, 1.0)
    tps = parse_list(args.tp, "--tp") if args.tp else [t / math.sqrt(scale) for t in TP_FULL_SCALE]
    headings = parse_list(args.heading, "--heading") if args.heading else list(HEADINGS)
    for t in tps:
        if not (math.isfinite(t) and 0.5 <= t * math.sqrt(scale) <= 30.0):
            raise ParameterError(f"--tp {t:g}: a peak period must lie in [0.5, 30] s at full scale "
                                 f"({0.5 / math.sqrt(scale):g} to {30 / math.sqrt(scale):g} s for preset {args.preset})")
    for h in headings:
        if not -180.0 <= h <= 180.0:
            raise ParameterError(f"--heading {h:g}: a heading must lie in [-180, 180] deg")
    if not (isinstance(args.seeds, int) and 2 <= args.seeds <= MAX_SEEDS):
        raise ParameterError(f"--seeds {args.seeds}: give 2 to {MAX_SEEDS} realisations per cell (the interval needs "
                             "two)")
    cells = len(controls) * len(tps) * len(headings)
    if cells > MAX_CELLS:
        raise ParameterError(f"{cells} cells (controls x --tp x --heading): at most {MAX_CELLS} in one chart")
    if args.alpha is not None and not (0.0 < args.alpha <= 1.0):
        raise ParameterError(f"--alpha {args.alpha:g}: DNV-ST-N001's alpha factor lies in (0, 1]")
    if args.gains_sea is not None and args.gains is None:
        raise ParameterError("--gains-sea chooses a --gains table's row; give --gains TABLE.json too")
    scatter = read_scatter(args.scatter, _op.GAMMA) if args.scatter else None
    criteria = _op.Criteria(exposure_s=args.exposure, exceedance_probability=args.probability,
                            sway_limit_deg=args.sway_limit_deg, headroom=args.headroom)
    prefix = out_prefix(args.out, "--out", (".csv", ".json", ".png")) if args.out else None
    outputs = [f"{prefix}.csv", f"{prefix}.json", f"{prefix}.png"] if prefix else []
    check_outputs([Output("--out", Path(o), image=o.endswith(".png")) for o in outputs], force=args.force)
    schedule, table = _gains_given(args, tps, headings)
    base = build_params(args, sea="calm", control="mtaps")
    reference = reference_params(args, sea="calm", control="mtaps")
    if schedule is not None:
        check_mass(schedule, float(base.bodies.m2), "--set m2={m2:g}", "--gains")
    chosen, gains_used, schedules = {}, {}, {}
    for c in controls:
        if schedule is not None and c != "none":
            p = with_control(base, c)
            p = set_params(p, zip(("winch_tau", "winch_rate"), schedule.winch))
            chosen[c], schedules[c] = p, ControlSchedule(schedule, c)
            gains_used[c] = {"schedule": schedule.source, "winch_tau_s": schedule.winch[0],
                             "winch_rate_N_per_s": schedule.winch[1]}
            continue
        chosen[c], gains_used[c] = _control_params(args, base, c, table, args.gains)
    early = []
    for c, p in chosen.items():
        early += [w for w in plausibility(p, reference) if w not in early]
    stop = early_warnings(args, early)
    if stop is not None:
        return stop
    solver = solver_config(args, BATCH_SOLVER)
    engine = check_engine(args.engine)
    enable_compilation_cache()
    # the runs' rate resolves the fastest closed loop any run takes: a scheduled control's at each cell's gains
    rate = _op.sampling_rate({**chosen, **{f"{c} at {n}": set_params(chosen[c], g) for c, sched in schedules.items()
                                           for n, g in sched.cell_gains().items()}}, tps)
    status(args, f"{cells} cells ({', '.join(controls)} x {len(tps)} periods x {len(headings)} headings), "
                 f"{args.seeds} seeds of {criteria.transient_s + criteria.exposure_s:g} s each, sampled at {rate:g} Hz")
    t0 = time.perf_counter()

    def progress(cell):
        L = cell.limit
        status(args, f"{cell.control} Tp {cell.tp:g} s, heading {cell.heading:g} deg: Hs {L.hs_limit:.2f} m "
                     f"(95 % {L.ci[0]:.2f} to {L.ci[1]:.2f}), {L.criterion} [{time.perf_counter() - t0:.0f} s]")

    result = _op.chart(chosen, tps, headings, criteria, preset=args.preset, seeds=args.seeds, rate=rate,
                       solver=solver, engine=engine, progress=progress, schedules=schedules)
    wall = time.perf_counter() - t0
    rows = [_row(c, args.alpha, scale) for c in result]
    for r, cell in zip(rows, result):  # the gains a scheduled control ran at its limit
        if cell.control in schedules and cell.limit.hs_limit > 0:
            r["gains_at_limit"] = {g: float(v[0]) for g, v in schedules[cell.control].gains(
                [cell.limit.hs_limit], cell.tp, cell.heading).items()}
    warnings = []
    for r in rows:
        where = f"{r['control']} Tp {r['tp_s']:g} s heading {r['heading_deg']:g} deg"
        if not r["monotone"]:
            warnings.append(f"{where}: not monotone in Hs (passes again above a failing height; the first limit is "
                            f"kept): {', '.join(str(s['fails'] or 'ok') for s in r['scan'])}")
        half = r["hs_limit_ci_m"]
        if half is not None and r["hs_limit_m"] > 0 and half > CI_WARN_SHARE * r["hs_limit_m"]:
            warnings.append(f"{where}: Hs limit {r['hs_limit_m']:.2f} m known only to +-{half:.2f} m (95 %, "
                            f"{args.seeds} seeds); give more --seeds")
        if r["linear_agrees"] is False:
            warnings.append(f"{where}: the linear loop's limit {r['hs_limit_linear_m']:.2f} m differs from the runs' "
                            f"{r['hs_limit_m']:.2f} m by more than {100 * _op.LINEAR_AGREEMENT:g} % and beyond their "
                            "interval: the lift departs from the linear loop there (saturating lines, large angles, "
                            "the winch, or the seeds' scatter; more --seeds tells which); the runs' limit is the model's")
        if r["limiting_criterion"] == _op.SOLVE:
            warnings.append(f"{where}: the runs fail to solve at {r['hs_limit_m']:.2f} m and above before any "
                            "criterion is met: beyond the model")
    work = None if scatter is None else _workability(rows, froude(scatter, scale), args.alpha)
    if work is not None:
        for w in work["cells"]:
            status(args, f"{w['control']} heading {w['heading_deg']:g} deg: workable in {100 * w['workability']:.1f} % "
                         f"of {work['scatter']}'s sea states ({100 * w['uncovered']:.1f} % outside the chart's periods, "
                         "counted as not workable)")
    doc = {
        "schema_version": 1,
        "preset": args.preset,
        "exposure_s": criteria.exposure_s,
        "exceedance_probability": criteria.exceedance_probability,
        "sway_limit_deg": criteria.sway_limit_deg,
        "headroom": criteria.headroom,
        "slack_fraction": criteria.slack_fraction,
        "transient_s": criteria.transient_s,
        "seeds": args.seeds,
        "sampling_rate_Hz": rate,
        "alpha": args.alpha,
        "spectrum": "JONSWAP, gamma 3.3, through the preset's RAOs",
        "gains": gains_used,
        "gains_table": args.gains,
        "engine": engine,
        "rtol": float(solver.rtol),
        "atol": float(solver.atol),
        "wall_s": round(wall, 1),
        "warnings": early + warnings,
        "provenance": provenance(args.argv, params=base, reference=reference),
        "cells": rows,
        **({"workability": work} if work is not None else {}),
    }
    if outputs:
        png = operability_png(rows, title=f"{args.preset}: limiting Hs, {criteria.exposure_s / 60:g} min exposure, "
                                          f"p {criteria.exceedance_probability:g}, sway {criteria.sway_limit_deg:g} deg")
        atomic_write(outputs[0], _csv(rows), force=args.force)
        atomic_write(outputs[1], dumps(doc) + "\n", force=args.force)
        atomic_write(outputs[2], png, force=args.force)
        status(args, f"wrote {', '.join(outputs)} in {wall:.0f} s")
    if args.json:
        print(dumps(doc))
    elif not outputs:
        print(_csv(rows), end="")
    return warn(args, warnings, shown=early)


def add_parser(sub):
    op = sub.add_parser("operability", help="the limiting Hs of a lift per peak period and heading (an operability "
                                            "chart)")
    add_model_options(op, control=False, sea=False)
    op.add_argument("--control", default="none,mtaps,hmclm",
                    help=f"comma-separated controls, of {', '.join(CONTROLS)} (default none,mtaps,hmclm)")
    for g in ("K", "B", "Ki", "Ko"):
        op.add_argument(f"--{g}", type=real, help=f"{g}, {PARAMETERS[g].unit}, for every control that has it "
                                                  "(default: the preset's, or --gains')")
    op.add_argument("--gains", metavar="TABLE.json|schedule",
                    help="a gain table (tune's PREFIX.json, or a packaged one's name, e.g. gains-full-scale): each "
                    "control's row, with its winch; or schedule, the preset's sea-state schedule (or a schedule's "
                    "JSON), each run with the gains for its sea, the limit capped at the schedule's top (mtaps "
                    "gains; default: the preset's gains)")
    op.add_argument("--gains-sea", metavar="SEA",
                    help="the --gains row's sea, when the table has several (default: its only one)")
    op.add_argument("--tp", help="comma-separated peak periods, s, at the preset's scale (default 8,10,12 at full "
                                 "scale, Froude-scaled for a model)")
    op.add_argument("--heading", help="comma-separated wave headings, deg (default 90,120,150)")
    op.add_argument("--exposure", type=real, default=_op.EXPOSURE_S,
                    help=f"the lift's exposure, s (default {_op.EXPOSURE_S:g}: 30 min)")
    op.add_argument("--probability", type=real, default=_op.EXCEEDANCE_PROBABILITY,
                    help="the largest probability of exceeding each constraint during the exposure (default 0.01)")
    op.add_argument("--sway-limit-deg", type=real, default=_op.SWAY_LIMIT_DEG,
                    help=f"the most probable largest |angle| allowed over the exposure, deg (default "
                    f"{_op.SWAY_LIMIT_DEG:g}: the paper's positioning band, docs/operability.md)")
    op.add_argument("--headroom", type=real, default=_op.HEADROOM,
                    help="a line's limit: its band's top less this share of the band (default 0.05)")
    op.add_argument("--seeds", type=int, default=_op.SEEDS,
                    help=f"realisations per cell, common across Hs (default {_op.SEEDS})")
    op.add_argument("--alpha", type=real,
                    help="DNV-ST-N001's alpha factor for the operation's reference period; adds op_wf_m = alpha "
                    "x hs_limit_m (default: none, it depends on the forecast)")
    op.add_argument("--scatter", metavar="FILE.csv",
                    help="a wave scatter diagram of the site or route, at full scale (hs_m,tp=S,... or tz=S,...: "
                    "docs/operability.md, \"Workability\"): adds each control's and heading's workability, the "
                    "share of its sea states within the limit (OP_WF with --alpha) (default: none; none ships)")
    op.add_argument("--engine", choices=ENGINES, help="the batch engine (default: the backend's)")
    add_solver_options(op, rtol=BATCH_SOLVER.rtol, atol=BATCH_SOLVER.atol, max_steps=False)
    op.add_argument("--out", metavar="PREFIX", help="write PREFIX.csv, PREFIX.json and the chart PREFIX.png "
                                                   "(default: the CSV on standard output)")
    op.add_argument("--json", action="store_true", help="print the JSON document (default: the CSV table, without --out)")
    op.add_argument("--force", action="store_true", help="overwrite existing output files (default: keep them)")
    add_quiet(op)
    add_strict(op)
    op.set_defaults(func=run)
