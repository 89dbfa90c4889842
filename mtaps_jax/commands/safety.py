"""`mtaps safety`: the operators' force limits of Table 1 (Eqs. 29, 31, 32)."""

from __future__ import annotations

from ._common import dumps

_SAFETY_OPTIONS = {
    "mass": "operator's body mass m_h, kg",
    "mu": "foot-deck friction coefficient",
    "g": "gravitational acceleration, m/s^2",
    "lean_deg": "backward inclination psi_h, deg",
    "pull_deg": "pull above the horizontal theta_h, deg",
    "L": "feet to centre of mass, m",
    "H": "feet to hands, m",
    "safety_factor": "divides the smaller limit",
}



def run(args) -> int:
    from .._control import safety

    overrides = {k: v for k, v in vars(args).items() if k in _SAFETY_OPTIONS and v is not None}
    result = safety(**overrides)
    if args.json:
        print(dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:16s} {v:.1f}")
    return 0




def add_parser(sub):
    sf = sub.add_parser("safety", help="operator force limits from Table 1 (Eqs. 29, 31, 32)")
    for name, doc in _SAFETY_OPTIONS.items():
        sf.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, help=doc)
    sf.add_argument("--json", action="store_true")
    sf.set_defaults(func=run)
    return sf
