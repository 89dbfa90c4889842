"""`mtaps params`: every parameter of a preset with its value, unit, hard range and
plausible range."""

from __future__ import annotations

from ..model.params import PARAMETERS, hard_range_text, param_table, plausible_range
from ._common import (
    add_model_options,
    add_strict,
    build_params,
    dumps,
    plausibility,
    reference_params,
    warn,
)


def run(args) -> int:
    params, reference = build_params(args), reference_params(args)
    table = param_table(params)
    for name, row in table.items():
        row["range"] = hard_range_text(name)
        # a gain's range is its closed loop's: this system's band, pendulum and K
        law = PARAMETERS[name].plausible[0] == "law"
        row["plausible"] = list(plausible_range(name, params if law else reference))
    if args.json:
        print(dumps({"schema_version": 1, "preset": args.preset, "parameters": table}))
    else:
        print(f"{'name':16s} {'value':>14s} {'unit':10s} {'range':8s} {'plausible':>24s}  meaning")
        for name, row in table.items():
            lo, hi = row["plausible"]
            print(f"{name:16s} {row['value']:14.6g} {row['unit']:10s} {row['range']:8s} "
                  f"{f'[{lo:.4g}, {hi:.4g}]':>24s}  {row['doc']}")
        print("plausible: outside it a value draws a warning (an error under --strict); "
              f"{len(PARAMETERS)} parameters, ranges for the {args.preset} preset; the gains' (0, off, "
              "besides) from this system's closed loop (docs/reliability.md)")
    return warn(args, plausibility(params, reference))


def add_parser(sub):
    pp = sub.add_parser("params", help="list every parameter with value, unit, hard and plausible range")
    add_model_options(pp, control=False, sea=False)
    pp.add_argument("--json", action="store_true", help="print one JSON object (default: a table)")
    add_strict(pp)
    pp.set_defaults(func=run)
    return pp
