"""`mtaps params`: every parameter of a preset with its value and unit."""

from __future__ import annotations

from ._common import add_model_options, build_params, dumps

def run(args) -> int:
    from .._params import param_table

    table = param_table(build_params(args))
    if args.json:
        print(dumps({"schema_version": 1, "preset": args.preset, "parameters": table}))
    else:
        for name, row in table.items():
            print(f"{name:16s} {row['value']:14.6g} {row['unit']:10s} {row['doc']}")
    return 0




def add_parser(sub):
    pp = sub.add_parser("params", help="list every parameter with value and unit")
    add_model_options(pp, control=False)
    pp.add_argument("--json", action="store_true")
    pp.set_defaults(func=run)
    return pp
