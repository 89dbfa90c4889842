"""`mtaps batch-eval`: a grid of gains x seas x masses x controls in one compiled call,
as a CSV table and a JSON document."""

from __future__ import annotations

import csv
import functools
import io
import math
from pathlib import Path

import jax
import jax.numpy as jnp

from .._errors import ParameterError
from .._memory import check_memory
from ..analysis import batch as _batch
from ..analysis.engine import ENGINES, check_engine
from ..analysis.files import atomic_write, provenance
from ..model.params import PARAMETERS
from ..model.presets import CONTROLS, initial_sway_deg
from ..sea.states import ENSEMBLE_SEEDS, REALISATION_SCATTER, Irregular, ensemble, sea_warnings, table_bytes
from ._common import (
    add_model_options,
    add_quiet,
    add_solver_options,
    add_validity_options,
    bent_start_warning,
    build_params,
    check_conflicts,
    check_initial,
    check_validity_options,
    command_seas,
    dumps,
    early_warnings,
    enable_compilation_cache,
    metric_grid,
    parse_initial_deg,
    parse_list,
    plausibility,
    progress_bar,
    real,
    reference_params,
    solver_config,
    status,
    warn,
)
from ._outputs import Output, check_outputs, out_prefix


def run(args) -> int:

    check_validity_options(args)
    seas = command_seas(args, many=True)
    n_seeds = ENSEMBLE_SEEDS if args.seeds is None else args.seeds
    if not (isinstance(n_seeds, int) and 1 <= n_seeds <= MAX_SEEDS):
        raise ParameterError(f"--seeds {n_seeds}: give a whole number of realisations from 1 to {MAX_SEEDS}")
    of = {}  # each seeded realisation's label -> its sea's
    runs = []
    for sea in seas:
        members = ensemble(sea, n_seeds)
        if len(members) > 1:
            of.update({m.label: sea.label for m in members})
        runs += members
    single = [s.label for s in seas if isinstance(s, Irregular) and n_seeds == 1]
    controls = parse_list(args.control, "--control", str, "control names")
    for c in controls:
        if c not in CONTROLS:
            raise ParameterError(f"--control: unknown control {c!r}; choose from {sorted(CONTROLS)}")
    check_conflicts(args, controls)
    base = build_params(args, sea=seas[0], control="mtaps")
    reference = reference_params(args, sea=seas[0], control="mtaps")
    gains = {g: parse_list(getattr(args, g), f"--{g}") for g in _batch.GAINS if getattr(args, g) is not None}
    masses = parse_list(args.m2, "--m2") or ()
    initial = parse_initial_deg(args.initial_deg)
    check_initial(initial, base.rigid_clamp)
    y0 = initial_sway_deg(**initial)
    prefix = out_prefix(args.out, "--out", (".csv", ".json")) if args.out else None
    outputs = [f"{prefix}.csv", f"{prefix}.json"] + ([f"{prefix}-ensemble.csv"] if of else []) if prefix else []
    check_outputs([Output("--out", Path(o)) for o in outputs], force=args.force)
    solver = solver_config(args, _batch.FLOAT32_SOLVER if args.float32 else _batch.BATCH_SOLVER)
    engine = check_engine(args.engine)
    n_runs = len(runs) * max(1, len(masses)) * (1 + sum(c != "none" for c in controls)
                                                 * math.prod(len(v) for v in gains.values()))
    memory = functools.partial(_check_memory, args, n_runs, table_bytes(runs, args.duration), engine)
    memory(0)  # the runs' sea tables, before the grid stacks them
    batch, rows = _batch.grid(base, seas=runs, controls=controls, masses=masses, preset=args.preset,
                              duration=args.duration, **gains)
    swept = [(g, v) for g, values in gains.items() for v in values] + [("m2", m) for m in masses]
    early = plausibility(base, reference, swept) + bent_start_warning(initial, base.rigid_clamp)
    early += [w for sea in seas for w in sea_warnings(sea, args.preset)]
    stop = early_warnings(args, early)
    if stop is not None:
        return stop
    args.run_params = (batch, reference)
    enable_compilation_cache()
    dtype = jnp.float32 if args.float32 else jnp.float64
    rate, ts, fastest, notes = metric_grid(args, batch)
    memory(ts.shape[0])  # and the trajectories, before anything compiles
    status(args, f"compiling and solving {len(rows)} runs of {args.duration:g} s")
    bar = progress_bar(args, len(rows), "batch")
    try:
        metrics = _batch.evaluate_batch(batch, ts, y0, solver=solver, dtype=dtype, slack_fraction=args.slack_fraction,
                                        engine=engine,
                                        progress=lambda done: bar.update(done - bar.n))
    finally:
        bar.close()
    records = _batch.table(rows, metrics)
    ens = _batch.ensembles(records, of)
    warnings = []
    for e in ens:
        if e["scatter_pct"] is not None and e["scatter_pct"] > _batch.ENSEMBLE_SCATTER_PCT:
            warnings.append(
                f"{e['sea']} ({e['control']}, m2 {e['m2']:g} kg): its significant amplitudes are known only to "
                f"{e['scatter_pct']:.1f} % (standard error over {e['seeds']} seeds, above "
                f"{_batch.ENSEMBLE_SCATTER_PCT:g} %); give more --seeds or a longer --duration")
    if single:
        warnings.append(
            f"{', '.join(single)}: one realisation (--seeds 1); its RMS and significant amplitudes scatter by "
            f"{REALISATION_SCATTER} between seeds at 20 min (docs/seas.md), so take them as one sample, not the sea's")
    invalid = [r for r in records if not r["valid"]]
    if invalid:
        reasons = sorted({why for r in invalid for why in r["invalid"].split(";")})
        warnings.append(
            f"{len(invalid)} of {len(records)} runs leave the model's validity ({', '.join(reasons)}); they are "
            "marked valid = false in the table (columns slack, min_cable_tension_ratio, max_abs_psi_deg, "
            "lines_past_outlet)"
        )
    doc = {
        "schema_version": 1,
        "preset": args.preset,
        "duration_s": args.duration,
        "initial_deg": initial,
        "metric_rate_Hz": rate,
        "fastest_mode_Hz": fastest,
        "slack_fraction": args.slack_fraction,
        "devices": len(jax.devices()),
        "dtype": "float32" if args.float32 else "float64",
        "engine": engine,
        "rtol": float(solver.rtol),
        "atol": float(solver.atol),
        "warnings": early + warnings,
        "notes": notes,
        "provenance": provenance(args.argv, params=base, reference=reference),
        "seeds": n_seeds,
        "runs": records,
        "ensembles": ens,
    }
    if outputs:
        atomic_write(outputs[0], _records_csv(records), force=args.force)
        atomic_write(outputs[1], dumps(doc) + "\n", force=args.force)
        if of:
            atomic_write(outputs[2], _records_csv(ens), force=args.force)
        status(args, f"wrote {', '.join(outputs)}")
    if args.json:
        print(dumps(doc))
    elif not outputs:
        print(_records_csv(records), end="")
    return warn(args, warnings, notes, shown=early)


def _check_memory(args, n: int, table: int, engine: str, n_times: int) -> None:
    """Refuse a grid whose estimated peak (`analysis.batch.batch_bytes`: `n` runs, their
    sea tables of `table` bytes each, trajectories of `n_times` samples) exceeds the
    machine's available memory, naming the options that shrink it."""
    itemsize = 4 if args.float32 else 8
    need = _batch.batch_bytes(n, n_times, itemsize, len(jax.devices()), engine, table)
    fixes = ["fewer runs (--seeds, seas, --m2 masses, gains, controls)", "a shorter --duration"]
    fixes += ["a lower --metric-rate"] if n_times else []
    fixes += ["--float32 (half the trajectories' memory)"] if n_times and not args.float32 else []
    fixes += ["--engine map (one run a device at a time)"] if n_times and engine == "vmap" else []
    check_memory(need, f"batch-eval's {n} runs of {args.duration:g} s"
                 + (f" at {n_times:,} metric samples each" if n_times else " (their sea tables)"),
                 "give " + ", ".join(fixes[:-1]) + " or " + fixes[-1])


MAX_SEEDS = 1000
"""A bound on `--seeds` (each seed is one more run per control and mass)."""


def _records_csv(records) -> str:
    keys = list(dict.fromkeys(k for r in records for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for r in records:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    return buf.getvalue()




def add_parser(sub):
    bp = sub.add_parser("batch-eval", help="evaluate a grid of gains x seas x masses x controls in one compiled call")
    add_model_options(bp, control=False, many_seas=True)
    bp.add_argument("--control", default="mtaps",
                    help="comma-separated controls from none, mtaps, hmclm; a none run is always added (default mtaps)")
    for g in ("K", "B", "Ki", "Ko"):
        bp.add_argument(f"--{g}", help=f"comma-separated values of {g}, {PARAMETERS[g].unit} (default: the preset's)")
    bp.add_argument("--m2", help="comma-separated SBP masses, kg; the tension band scales with m2 (default: the preset's)")
    bp.add_argument("--duration", type=real, default=60.0, help="simulated time of each run, s (default 60; 1200 when a sea is irregular)")
    bp.add_argument("--seeds", type=int, metavar="N",
                    help="realisations of each irregular sea, seeds SEED to SEED + N - 1, averaged with 95 %% "
                    "intervals into PREFIX-ensemble.csv and the JSON's ensembles (default 16, docs/seas.md)")
    bp.add_argument("--initial-deg", help="theta1=..,psi1=..,theta2=..,psi2=.., deg (default: all 0, at rest)")
    add_solver_options(bp, rtol=None, atol=None, rtol_text="3e-6; 1e-4 with --float32",
                       atol_text="3e-8; 1e-6 with --float32", max_steps=False)
    bp.add_argument("--float32", action="store_true",
                    help="float32 state, about twice the throughput, docs/performance.md (default: float64)")
    bp.add_argument("--engine", choices=ENGINES,
                    help="how the runs are solved: map, independent solves, or vmap, one vectorised solve; the same "
                    "metrics within the solver's tolerance, docs/performance.md (default: map on the CPU, vmap on a "
                    "GPU or TPU)")
    add_validity_options(bp)
    bp.add_argument("--out", metavar="PREFIX",
                    help="write PREFIX.csv and PREFIX.json (and PREFIX-ensemble.csv with an irregular sea); a .csv or "
                    ".json ending is stripped (default: the CSV table on standard output)")
    bp.add_argument("--json", action="store_true", help="print the JSON document (default: the CSV table)")
    bp.add_argument("--force", action="store_true", help="overwrite existing output files (default: keep them)")
    add_quiet(bp)
    bp.set_defaults(func=run)
    return bp
