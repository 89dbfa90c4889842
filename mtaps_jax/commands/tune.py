"""`mtaps tune` (also the `tune` script): tune K, B, K_i and K_o for a preset's seas,
controls and payload masses with real winches, verify them on scenarios the optimiser
never saw, and write the gain table (docs/tuning.md)."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import tomllib
from pathlib import Path

from .._errors import ParameterError
from .._memory import check_memory
from .._resources import readable, tune_config, tune_configs
from .._schema import Table, check_table, dataclass_table
from ..analysis.batch import TRAJECTORY_FLOATS
from ..analysis.engine import ENGINES, check_engine
from ..analysis.files import atomic_write, provenance
from ..model.presets import preset
from ..sea.states import parse_sea, sea_warnings, table_bytes
from ..tuning import files as gf
from ..tuning import table as gt
from ..tuning.measures import CHUNK, SCREEN_CHUNK
from ..tuning.problem import STEP_RULES, Limits, Problem, Search, Weights, fit_draws, nominal
from ..tuning.schedule import SeaGrid, warm_starts
from ..tuning.table import row_plan
from ._common import (
    EXIT_VIOLATED,
    GAIN_CONTROLS,
    add_quiet,
    add_strict,
    dumps,
    early_warnings,
    enable_compilation_cache,
    parse_assignments,
    parse_list,
    real,
    status,
    warn,
)
from ._outputs import Output, check_outputs, out_prefix

CONFIG = Table({
    "preset": str, "seas": list[str], "controls": list[str], "masses": list[float], "duration": float,
    "verify_duration": float, "rate": float, "initial_sway_deg": float, "winch_tau": float, "winch_rate": float,
    "phases": int, "draws": int, "verify_members": int, "risk": str, "seed": int, "from_fit": str,
    "pareto": list[float], "pareto_term": str,
    "spread": dict[str, float], "weights": dataclass_table(Weights), "limits": dataclass_table(Limits),
    "search": dataclass_table(Search),
    "targets": Table({"nominal_reduction_pct": dict[str, float], "worst_reduction_pct": float, "settling_s": float}),
    "set": dict[str, float],
    "schedule": Table({"hs": list[float], "tp": list[float], "heading": list[float], "gamma": float},
                      required=("hs", "tp", "heading")),
})
"""A tune configuration's schema (docs/tuning.md, "Configuration"): every key, its
type and shape; the tables [weights], [limits] and [search] take their fields' types
from `Weights`, `Limits` and `Search`. Values are range-checked where they are used
(`Problem`, `check_targets`)."""
OUT_SUFFIXES = (".csv", ".md", ".json")


def _read(what: str, path, parse, error, bad: str):
    """The file `path` (a path or a packaged resource) parsed by `parse`; a missing or
    unreadable file, or a parse `error`, is an error naming `what` (`bad` formats the
    parse error as {err})."""
    try:
        return parse(readable(path).read_text())
    except FileNotFoundError:
        raise ParameterError(f"{what}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ParameterError(f"{what}: cannot be read ({err})") from None
    except error as err:
        raise ParameterError(f"{what}: " + bad.format(err=err)) from None


def read_config(path: str) -> dict:
    """A tune's TOML configuration as a dict, every key checked (docs/tuning.md):
    `path` is a TOML file or the name of a packaged one (`full-scale`, `prototype`,
    `full-scale-irregular`, `prototype-irregular`; `_resources.tune_configs`)."""
    doc = _read(f"--config {path}", tune_config(path), lambda text: tomllib.loads(text.removeprefix("\ufeff")),
                tomllib.TOMLDecodeError, "not valid TOML ({err})")
    check_table(doc, CONFIG, f"--config {path}:")
    return doc


TARGET_RANGES = {"nominal_reduction_pct": (0.0, 100.0), "worst_reduction_pct": (0.0, 100.0)}
"""%, the reductions a target may ask for: above 0 and at most 100 (all of the sway)."""


def check_targets(targets: dict, seas: list[str]) -> None:
    """The [targets] a table is judged against: reductions in (0, 100] %, the settling
    time > 0 s, and the per-sea ones naming one of `seas` (the configuration's and the
    command line's)."""
    for key, (lo, hi) in TARGET_RANGES.items():
        value = targets.get(key)
        for sea, v in (value.items() if isinstance(value, dict) else [(None, value)]):
            if v is None:
                continue
            name = f"targets.{key}" + (f".{sea}" if sea is not None else "")
            if not lo < v <= hi:
                raise ParameterError(f"{name} = {v:g} must lie in ({lo:g}, {hi:g}] %")
            if sea is not None and sea not in seas:
                raise ParameterError(f"{name}: {sea!r} is not one of this tune's seas ({', '.join(seas)})")
    settle = targets.get("settling_s")
    if settle is not None and not settle > 0:
        raise ParameterError(f"targets.settling_s = {settle:g} must be > 0 s")


QUICK = {"phases": 4, "draws": 2, "verify_members": 32,
         "search": {"screen": 32, "screen_members": 2, "starts": 1, "iterations": 8, "rounds": 2, "backoff": 0}}
"""`tune --quick`: the robust batch, the verification, the screen and the refinement cut
to a few minutes, to explore (docs/tuning.md, "A quick tune"); its table is no gain
table to lift with (32 verification members, 8 robust ones)."""


def problem_from(doc: dict, args):
    """The `Problem` (and the seas, controls, masses and targets) from a configuration
    `doc` and the command line (which wins); `--quick` replaces the configuration's
    sizes by `QUICK`'s."""
    if getattr(args, "quick", False):
        doc = {**doc, **{k: v for k, v in QUICK.items() if k != "search"},
               "search": {**doc.get("search", {}), **QUICK["search"]}}

    def pick(key, option):
        v = getattr(args, option, None)
        return v if v is not None else doc.get(key)

    top = {}
    for key in ("preset", "duration", "verify_duration", "rate", "initial_sway_deg", "winch_tau", "winch_rate",
                "phases", "draws", "verify_members", "risk", "seed"):
        v = pick(key, key)
        if v is not None:
            top[key] = v
    if "winch_tau" in top and top["winch_tau"] == 0:
        raise ParameterError("winch_tau = 0: a tune uses a real winch (winch_tau > 0, docs/tuning.md); the ideal "
                             "winch's figures are reported beside every row")
    spread = doc.get("spread")
    if spread is not None:
        top["spread"] = tuple(spread.items())
        if not top["spread"]:
            raise ParameterError("[spread] is empty; give at least one parameter's relative half-width")
    weights = dict(doc.get("weights", {}))
    if "angles" in weights:
        weights["angles"] = tuple(weights["angles"])
    search = dict(doc.get("search", {}))
    if "span" in search:
        if len(search["span"]) != 2:
            raise ParameterError(f"search.span = {search['span']} must be two factors [lo, hi]")
        search["span"] = tuple(search["span"])
    for key in ("screen", "screen_members", "starts", "iterations", "step_rule", "engine"):
        if getattr(args, key, None) is not None:
            search[key] = getattr(args, key)
    if search.get("engine") in (None, *ENGINES):  # the table records the engine that ran
        search["engine"] = check_engine(search.get("engine"))
    limits = dict(doc.get("limits", {}))
    if args.safe_force is not None:
        limits["safe_force"] = args.safe_force
    if args.headroom is not None:
        limits["headroom"] = args.headroom
    pareto = parse_list(args.pareto, "--pareto") if getattr(args, "pareto", None) is not None else doc.get("pareto")
    if pareto is not None:
        if not isinstance(pareto, list):
            raise ParameterError(f"pareto = {pareto!r} must be a list of weights")
        top["pareto"] = tuple(pareto)
    term = args.pareto_term if getattr(args, "pareto_term", None) is not None else doc.get("pareto_term")
    if term is not None:
        if pareto is None:
            raise ParameterError(f"pareto_term = {term!r} names the term a Pareto sweep varies, and no sweep is asked: "
                                 "give its weights with --pareto W1,W2,... (or pareto = [...]), or drop it")
        top["pareto_term"] = term
    overrides = dict(doc.get("set", {}))
    if not isinstance(doc.get("set", {}), dict):
        raise ParameterError("[set] must be a table of NAME = VALUE")
    for name, v in parse_assignments(args.set or [], "--set"):
        overrides[name] = v  # the command line wins over the file
    if overrides:
        top["overrides"] = tuple(overrides.items())
    source = pick("from_fit", "from_fit")
    if source is not None:
        top["fit"] = read_fit(source, top.get("preset", "full-scale"))
    problem = Problem(**top, weights=Weights(**weights), limits=Limits(**limits), search=Search(**search))
    seas = parse_list(args.sea, "--sea", str, "sea names") if args.sea else doc.get("seas", ["ss3", "ss4"])
    controls = (parse_list(args.control, "--control", str, "control names") if args.control
                else doc.get("controls", ["mtaps", "hmclm"]))
    masses = parse_list(args.m2, "--m2") if args.m2 else doc.get("masses", [])
    for m in masses:
        if not (isinstance(m, (int, float)) and math.isfinite(m) and m > 0):
            raise ParameterError(f"masses: {m!r} must be a positive mass in kg")
    for name, values in (("masses", masses), ("seas", seas), ("controls", controls)):
        twice = sorted({v for v in values if list(values).count(v) > 1}, key=str)
        if twice:
            raise ParameterError(f"{name}: {', '.join(map(str, twice))} given twice; give each once")
    targets = dict(doc.get("targets", {}))
    # a per-sea target names a sea of the configuration or of the command line: --sea
    # may narrow a packaged configuration's seas, whose other targets then go unused
    known = list(dict.fromkeys([*doc.get("seas", ["ss3", "ss4"]), *seas]))
    check_targets(targets, known)
    return problem, list(seas), list(controls), [float(m) for m in masses], targets


def schedule_grid(doc: dict, args, problem) -> SeaGrid | None:
    """The configuration's [schedule] grid (docs/tuning.md, "A sea-state gain
    schedule"), checked, or None: a schedule's seas are its cells, so it takes no
    `seas` nor `--sea`, and one payload mass at most."""
    table = doc.get("schedule")
    if table is None:
        return None
    if args.sea or "seas" in doc:
        raise ParameterError("[schedule] gives the tune's seas (its grid's cells); drop seas and --sea")
    masses = parse_list(args.m2, "--m2") if args.m2 else doc.get("masses", [])
    if len(masses) > 1:
        raise ParameterError(f"[schedule] is for one payload mass, masses gives {len(masses)}; tune one schedule "
                             "per mass")
    if problem.limits.exceedance_probability is None:
        raise ParameterError("[schedule]: its cells are irregular seas, judged by the statistical constraints; give "
                             "limits.exceedance_probability (e.g. 0.01) and limits.exposure_s")
    return SeaGrid(tuple(table["hs"]), tuple(table["tp"]), tuple(table["heading"]),
                   table.get("gamma", 3.3)).check(problem.preset)


def read_fit(source, preset_name: str):
    """`--from-fit FILE`: an `mtaps identify` result's draws for `preset_name`."""

    if not isinstance(source, str):
        raise ParameterError(f"from_fit = {source!r} must be a file name")
    doc = _read(f"--from-fit {source}", source, json.loads, json.JSONDecodeError,
                "not JSON ({err}); give the file mtaps identify --out wrote")
    return fit_draws(doc, preset_name, source)


def check_problem(problem, seas, controls, masses):
    """Every input error before anything compiles: the seas and controls exist and
    parse, the safe force and the winch can hold the pretension."""
    if not seas:
        raise ParameterError("--sea: give at least one sea")
    row_plan(seas, controls, masses or [1.0])
    for sea in seas:  # parsed, not built: a bad spec is refused before anything is tabulated
        parse_sea(sea, problem.preset)
    base = preset(problem.preset)
    joint = [n for n, _ in problem.overrides if n in ("joint_stiffness", "joint_damping")]
    if joint and nominal(problem, seas[0], "mtaps").rigid_clamp:
        raise ParameterError(f"--set {joint[0]}: the joint's values act only with the elastic joint, and the clamp "
                             "is rigid (the presets' default); add --set rigid_clamp=0, or drop it")
    for m2 in masses or [float(base.bodies.m2)]:
        p = nominal(problem, seas[0], "hmclm", None, m2)
        taut = max(float(p.operators.taut_in), float(p.operators.taut_out))
        if float(p.operators.safe_force) <= taut:
            raise ParameterError(f"limits.safe_force = {float(p.operators.safe_force):g} N is at or below the "
                                 f"operators' taut tension {taut:g} N; raise it")
        lo, hi = p.taglines.band
        width = float((hi - lo).max())
        if problem.winch_rate is not None and 0 < problem.winch_rate * problem.tau < 0.01 * width:
            raise ParameterError(
                f"winch_rate = {problem.winch_rate:g} N/s moves the tension {problem.winch_rate * problem.tau:.3g} N "
                f"in one winch_tau, under 1 % of the band's width {width:.4g} N at m2 = {m2:g} kg: the winch could "
                "not follow any command; raise winch_rate")


SCENARIOS = 2
"""Runs a tune's member makes: positioning from rest and the transient from a sway."""


def check_tune_memory(problem, seas, controls) -> None:
    """Refuse a tune whose estimated peak exceeds the machine's available memory
    (`_memory.check_memory`): the runs solved at once (the robust batch's `CHUNK`
    members, with a forward tangent a gain; a verification's `CHUNK`; the screen's
    `SCREEN_CHUNK` sets), both scenarios, `TRAJECTORY_FLOATS` a sample, and one row's
    members' sea tables (`sea.states.table_bytes`), from the sizes alone."""
    n_run = int(problem.run_duration * problem.measure_rate) + 1
    n_check = int(problem.check_duration * problem.measure_rate) + 1
    gains = max(sum(c in users for users in GAIN_CONTROLS.values()) for c in controls)
    robust = problem.phases * problem.draws
    at_once = max(min(robust, CHUNK) * n_run * (1 + gains), min(problem.verify_members, CHUNK) * n_check,
                  SCREEN_CHUNK * problem.search.screen_members * n_run)
    parsed = [parse_sea(s, problem.preset) for s in seas]
    tables = max(robust * table_bytes([s], problem.run_duration) + problem.verify_members
                 * table_bytes([s], problem.check_duration) for s in parsed)
    check_memory(SCENARIOS * at_once * TRAJECTORY_FLOATS * 8 + tables,
                 f"the tune's runs of {problem.run_duration:g} s (verified over {problem.check_duration:g} s) at "
                 f"{problem.measure_rate:g} Hz, {robust} robust and {problem.verify_members} verification members",
                 "give a shorter duration or verify_duration, a lower rate, or fewer phases, draws or verify_members "
                 "(--duration, --verify-duration, --phases, --draws, --verify-members, or the configuration's keys)")


def run(args) -> int:
    doc = read_config(args.config) if args.config else {}
    problem, seas, controls, masses, targets = problem_from(doc, args)
    grid = schedule_grid(doc, args, problem)
    if grid is not None:
        seas = [grid.spec(*node) for node in grid.nodes()]
    check_problem(problem, seas, controls, masses)
    check_tune_memory(problem, seas, controls)
    stop = early_warnings(args, [w for sea in seas for w in sea_warnings(parse_sea(sea, problem.preset), problem.preset)])
    if stop is not None:
        return stop
    if not args.out and not args.json:
        raise ParameterError("give --out PREFIX for the gain table's files, or --json to print it")
    prefix = out_prefix(args.out, "--out", OUT_SUFFIXES) if args.out else None
    files = [f"{prefix}{s}" for s in OUT_SUFFIXES] + [f"{prefix}-convergence.png"] if prefix else []
    if prefix and problem.pareto:
        files += [f"{prefix}-pareto.csv", f"{prefix}-pareto.png"]
    check_outputs([Output("--out", Path(f), image=f.endswith(".png")) for f in files], force=args.force)
    config = {"problem": dataclasses.asdict(problem), "seas": seas, "controls": controls, "masses": masses,
              "targets": targets}
    folder = Path(f"{prefix}.checkpoint") if prefix else None
    checkpoint = gt.Checkpoint(folder, gt.config_digest(config))
    if args.resume:
        if folder is None:
            raise ParameterError("--resume needs --out (the checkpoint lies beside the table)")
        if not checkpoint.load():
            raise ParameterError(f"--resume: no checkpoint in {folder}; run without --resume")
        status(args, f"resuming from {folder}: {len(checkpoint.state['rows'])} row(s) done")
    elif folder is not None and (folder / "state.json").exists() and not args.force:
        raise ParameterError(f"--out {args.out}: a checkpoint exists in {folder}; pass --resume to finish that tune, "
                             "or --force to start again")
    enable_compilation_cache()
    t0 = time.perf_counter()
    records = gt.tune_rows(problem, seas, controls, masses, checkpoint=checkpoint,
                           report=lambda text: status(args, text), targets=targets,
                           warm=(lambda key, done: warm_starts(grid, key, done)) if grid else None,
                           operators_row=grid is None)
    wall = time.perf_counter() - t0
    base = gt.nominal(problem, seas[0], controls[0], None, masses[0] if masses else None)
    table = {
        "schema_version": gt.SCHEMA_VERSION,
        "preset": problem.preset,
        "winch_tau_s": float(base.taglines.winch_tau),
        "winch_rate_N_per_s": float(base.taglines.winch_rate),
        "members": problem.phases * problem.draws,
        "verify_members": problem.verify_members,
        "duration_s": problem.run_duration,
        "verify_duration_s": problem.check_duration,
        "initial_sway_deg": problem.initial_sway_deg,
        "risk": problem.risk,
        "seed": problem.seed,
        "from_fit": problem.fit.source if problem.fit else None,
        "quick": bool(getattr(args, "quick", False)),
        "config": config,
        "wall_s": wall,
        "rerun": "mtaps simulate --preset P --sea S --control C --set K=.. --set B=.. [--set Ki=.. --set Ko=..] "
                 "--set winch_tau=.. --set winch_rate=.. --duration VERIFY_DURATION [--initial-deg theta1=A,theta2=A]",
        "provenance": provenance(args.argv),
        **({"schedule": grid.to_json()} if grid else {}),
        "rows": records,
    }
    violated = [r for r in records if r["violated"]]
    missed = [r for r in records if r["targets_missed"]]
    warnings = [f"{r['sea']} {r['kind']}: VIOLATES {r['violated']}" for r in violated]
    warnings += [f"{r['sea']} {r['kind']}: misses its targets ({r['targets_missed']})" for r in missed]
    table["warnings"] = warnings
    if prefix:
        atomic_write(f"{prefix}.csv", gf.table_csv(records), force=True)
        atomic_write(f"{prefix}.md", gf.table_markdown(records, table), force=True)
        atomic_write(f"{prefix}.json", dumps(table) + "\n", force=True)
        atomic_write(f"{prefix}-convergence.png", gf.convergence_png(records), force=True)
        if problem.pareto:
            atomic_write(f"{prefix}-pareto.csv", gf.pareto_csv(records), force=True)
            atomic_write(f"{prefix}-pareto.png", gf.pareto_png(records), force=True)
        status(args, f"wrote {', '.join(files)} in {wall:.0f} s")
    if args.json:
        print(dumps(table))
    notes = [f"a quick tune (--quick): {problem.phases * problem.draws} robust and {problem.verify_members} "
             "verification members, a short search; to explore, not a gain table to lift with"] if table["quick"] else []
    code = warn(args, warnings, notes)
    if violated:
        print(f"mtaps: {len(violated)} row(s) violate a constraint on the verification batch; exit status "
              f"{EXIT_VIOLATED}", file=sys.stderr)
        return EXIT_VIOLATED
    return code


def add_parser(sub):
    tp = sub.add_parser("tune", help="tune the gains under the constraints, robustly, and write gain tables")
    tp.add_argument("--config", metavar="NAME|FILE.toml",
                    help="a tune's configuration, docs/tuning.md: a packaged one by name ("
                    + ", ".join(tune_configs()) + ") or a TOML file (default: none; the options below win over it)")
    tp.add_argument("--preset", help="full-scale or prototype (default full-scale)")
    tp.add_argument("--sea", help="comma-separated seas, regular or irregular (default ss3,ss4)")
    tp.add_argument("--control", help="comma-separated controls from mtaps, hmclm (default mtaps,hmclm)")
    tp.add_argument("--m2", help="comma-separated SBP masses, kg, for a gain schedule; the band scales with m2 "
                    "(default: the preset's)")
    tp.add_argument("--from-fit", dest="from_fit", metavar="FIT.json",
                    help="draw the robust batch's parameters that an mtaps identify result frees from its "
                    "covariance, around its estimates (default: the [spread]'s Latin hypercube)")
    tp.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="set a preset parameter for the whole tune, edge units, repeatable (e.g. --set L1=12, "
                    "--set rigid_clamp=0 --set joint_stiffness=2e5); not the gains, winch, m2 or safe force, "
                    "which have their own options (default: the preset's)")
    tp.add_argument("--pareto", metavar="W1,W2,...",
                    help="weights of --pareto-term at which every row is refined again, writing the trade-off "
                    "to PREFIX-pareto.csv and .png (default: none)")
    tp.add_argument("--pareto-term", metavar="TERM",
                    help="the objective term whose weight --pareto sweeps: sway, settle, area or effort "
                    "(default effort)")
    tp.add_argument("--risk", help="mean or cvar:ALPHA over the robust members (default mean)")
    tp.add_argument("--seed", type=int, help="seed of the members and the screen (default 0)")
    tp.add_argument("--winch-tau", dest="winch_tau", type=real,
                    help="winch lag, s (default 0.2 full scale, Froude-scaled)")
    tp.add_argument("--winch-rate", dest="winch_rate", type=real,
                    help="winch tension rate limit, N/s, 0 unlimited (default: the band's width in 2.5 lags)")
    tp.add_argument("--safe-force", dest="safe_force", type=real, help="operator's safe force, N (default 239)")
    tp.add_argument("--headroom", type=real, help="share of the band kept free below its top (default 0.05)")
    tp.add_argument("--duration", type=real, help="s of each tuning run (default 60 full scale, Froude-scaled)")
    tp.add_argument("--verify-duration", dest="verify_duration", type=real,
                    help="s of each verification run (default twice --duration)")
    tp.add_argument("--phases", type=int, help="sea phase offsets of the robust batch (default 16)")
    tp.add_argument("--draws", type=int, help="parameter draws of the robust batch (default 4)")
    tp.add_argument("--verify-members", dest="verify_members", type=int, help="verification members (default 256)")
    tp.add_argument("--screen", type=int, help="gain sets screened (default 256)")
    tp.add_argument("--screen-members", dest="screen_members", type=int,
                    help="robust members each screened set runs (default 4)")
    tp.add_argument("--starts", type=int, help="screened sets refined, at most (default 2)")
    tp.add_argument("--iterations", type=int, help="refinement steps per start (default 30)")
    tp.add_argument("--step-rule", dest="step_rule", choices=STEP_RULES,
                    help="the refinement's steps: adam, or trust-region, quasi-Newton on the augmented Lagrangian "
                    "(docs/tuning.md, \"Search\"; default [search] step_rule, else adam)")
    tp.add_argument("--engine", choices=ENGINES,
                    help="the batch engine of the tune's solves: map, independent solves, or vmap, one vectorised "
                    "solve (docs/tuning.md, \"The batch engine\"; default [search] engine, else the backend's: map "
                    "on the CPU, vmap on an accelerator)")
    tp.add_argument("--quick", action="store_true",
                    help="a short tune to explore (minutes): 8 robust members, 32 verification members, a screen of "
                    "32 sets, 8 iterations of one start, no back-off; its table is not one to lift with "
                    "(default: the full sizes)")
    tp.add_argument("--out", metavar="PREFIX", help="write PREFIX.csv, .md, .json, -convergence.png and the "
                    "checkpoint folder PREFIX.checkpoint (default: none; then --json)")
    tp.add_argument("--resume", action="store_true", help="finish an interrupted tune from its checkpoint (default: start anew)")
    tp.add_argument("--json", action="store_true", help="print the table's JSON document (default: progress only)")
    tp.add_argument("--force", action="store_true", help="overwrite existing outputs and start a new checkpoint (default: keep them)")
    add_strict(tp)
    add_quiet(tp)
    tp.set_defaults(func=run)
    return tp

