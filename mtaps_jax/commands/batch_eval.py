"""`mtaps batch-eval`: a grid of gains x seas x masses x controls in one compiled call,
as a CSV table and a JSON document."""

from __future__ import annotations

import math
from pathlib import Path

from .._params import PARAMETERS, ParameterError
from ._common import (
    add_model_options, add_validity_options, bent_start_warning, build_params, check_slack_fraction, dumps,
    enable_compilation_cache, metric_grid, parse_initial_deg, reference_params, warn,
)

def _floats(text, what):
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ParameterError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ParameterError(f"{what}: expected finite comma-separated numbers, got {text!r}")
    return values


def run(args) -> int:
    from .. import _batch
    from .._io import atomic_write, provenance
    from .._presets import initial_sway_deg
    from .._simulate import SolverConfig

    check_slack_fraction(args.slack_fraction)
    seas = [s.strip() for s in args.sea.split(",") if s.strip()]
    controls = [c.strip() for c in args.control.split(",") if c.strip()]
    if not seas or not controls:
        raise ParameterError("--sea and --control each need at least one name")
    base = build_params(args, sea=seas[0], control="mtaps")
    gains = {g: _floats(getattr(args, g), f"--{g}") for g in _batch.GAINS if getattr(args, g)}
    masses = _floats(args.m2, "--m2") if args.m2 else ()
    batch, rows = _batch.grid(base, seas=seas, controls=controls, masses=masses, **gains)
    initial = parse_initial_deg(args.initial_deg)
    y0 = initial_sway_deg(**initial)
    outputs = [f"{args.out}.csv", f"{args.out}.json"] if args.out else []
    for out in outputs:
        if Path(out).exists() and not args.force:
            raise ParameterError(f"{out} exists; pass --force to overwrite it")
    enable_compilation_cache()
    import jax.numpy as jnp

    if args.float32:
        dtype = jnp.float32
        default = _batch.FLOAT32_SOLVER
    else:
        dtype = jnp.float64
        default = SolverConfig()
    solver = SolverConfig(
        rtol=default.rtol if args.rtol is None else args.rtol,
        atol=default.atol if args.atol is None else args.atol,
    )
    rate, ts, fastest, notes = metric_grid(args, batch)
    metrics = _batch.evaluate_batch(batch, ts, y0, solver=solver, dtype=dtype, slack_fraction=args.slack_fraction)
    records = _batch.table(rows, metrics)
    warnings = bent_start_warning(initial, base.rigid_clamp)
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
        "devices": len(__import__("jax").devices()),
        "dtype": "float32" if args.float32 else "float64",
        "rtol": float(solver.rtol),
        "atol": float(solver.atol),
        "warnings": warnings,
        "notes": notes,
        "provenance": provenance(args.argv, params=base, reference=reference_params(args, sea=seas[0], control="mtaps")),
        "runs": records,
    }
    if outputs:
        atomic_write(outputs[0], _records_csv(records), force=args.force)
        atomic_write(outputs[1], dumps(doc) + "\n", force=args.force)
    if args.json:
        print(dumps(doc))
    elif not outputs:
        print(_records_csv(records), end="")
    return warn(args, warnings, notes)


def _records_csv(records) -> str:
    import csv
    import io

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
    bp.add_argument("--control", default="mtaps", help="comma-separated controls (a none run is always added)")
    for g in ("K", "B", "Ki", "Ko"):
        bp.add_argument(f"--{g}", help=f"comma-separated values of {g} ({PARAMETERS[g].unit})")
    bp.add_argument("--m2", help="comma-separated SBP masses, kg (the tension band scales with m2)")
    bp.add_argument("--duration", type=float, default=60.0, help="s (default 60)")
    bp.add_argument("--initial-deg", help="theta1=..,psi1=..,theta2=..,psi2=.. (deg)")
    bp.add_argument("--rtol", type=float, help="default 1e-6 (1e-4 with --float32)")
    bp.add_argument("--atol", type=float, help="default 1e-8 (1e-6 with --float32)")
    bp.add_argument("--float32", action="store_true", help="float32 state, about twice the throughput (docs/performance.md)")
    add_validity_options(bp)
    bp.add_argument("--out", help="write OUT.csv and OUT.json")
    bp.add_argument("--json", action="store_true", help="print the JSON table")
    bp.add_argument("--force", action="store_true", help="overwrite existing output files")
    bp.set_defaults(func=run)
    return bp
