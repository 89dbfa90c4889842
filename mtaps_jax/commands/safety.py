"""`mtaps safety`: the operators' force limits of Table 1 (Eqs. 29, 31, 32)."""

from __future__ import annotations

from ..model.control import SAFETY_PLAUSIBLE, TABLE1, safety, safety_warnings
from ._common import add_strict, dumps, real, warn

_SAFETY_OPTIONS = {
    "mass": ("operator's body mass m_h", "kg"),
    "mu": ("foot-deck friction coefficient", "1"),
    "g": ("gravitational acceleration", "m/s^2"),
    "lean_deg": ("backward inclination psi_h", "deg"),
    "pull_deg": ("pull above the horizontal theta_h", "deg"),
    "L": ("feet to centre of mass", "m"),
    "H": ("feet to hands", "m"),
    "safety_factor": ("divides the smaller limit", "1"),
}


def run(args) -> int:
    overrides = {k: v for k, v in vars(args).items() if k in _SAFETY_OPTIONS and v is not None}
    result = safety(**overrides)
    if args.json:
        print(dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:16s} {v:.1f}")
    return warn(args, safety_warnings(**overrides))


def add_parser(sub):
    sf = sub.add_parser("safety", help="operator force limits from Table 1 (Eqs. 29, 31, 32)")
    for name, (doc, unit) in _SAFETY_OPTIONS.items():
        lo, hi = SAFETY_PLAUSIBLE[name]
        sf.add_argument(f"--{name.replace('_', '-')}", dest=name, type=real,
                        help=f"{doc}, {unit} (default {TABLE1[name]:g}, Table 1; plausible {lo:g} to {hi:g})")
    sf.add_argument("--json", action="store_true", help="print one JSON object (default: a table)")
    add_strict(sf)
    sf.set_defaults(func=run)
    return sf
