"""`mtaps rao`: the roll, pitch and heave RAO table of a box-shaped hull from a
boundary-element solve (Capytaine, the `[hydro]` extra), written as the CSV table that
`--sea 'jonswap:...;rao=FILE.csv'` reads (docs/seas.md)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import cast

import numpy as np

from .._errors import ParameterError
from ..analysis.files import atomic_write
from ..sea.hydro import (
    DEFAULT_PANEL_M,
    DEFAULT_ROLL_DAMPING,
    GM_PER_BEAM,
    HydroBox,
    _capytaine,
    box_rao,
    check_grid,
)
from ..sea.rao import G, rao_csv
from ._common import add_quiet, parse_list, real, status
from ._outputs import Output, check_outputs

DEFAULT_BOX = "60,14,4.5"
"""The crane ship's box (`sea.rao.CRANE_SHIP`), m."""
OPTION = {"length": "--box", "beam": "--box", "draught": "--box", "panel": "--panel", "roll_damping": "--roll-damping",
          "cog_height": "--cog"}
"""`HydroBox`'s fields and the options that set them."""
MAX_FREQUENCIES = 500
"""A bound on `--omega`'s COUNT (each frequency is one BEM solve)."""


def parse_box(text: str) -> tuple[float, float, float]:
    """`--box LENGTH,BEAM,DRAUGHT` (m, each positive) as three floats."""
    parts = [s.strip() for s in text.split(",")]
    if len(parts) != 3 or not all(parts):
        raise ParameterError(f"--box {text!r}: give LENGTH,BEAM,DRAUGHT in m, e.g. --box {DEFAULT_BOX}")
    try:
        values = tuple(float(s) for s in parts)
    except ValueError:
        raise ParameterError(f"--box {text!r}: LENGTH,BEAM,DRAUGHT must be numbers (m), e.g. --box {DEFAULT_BOX}") from None
    for name, v in zip(("length", "beam", "draught"), values):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"--box {text!r}: the {name} must be a positive number of m, got {v:g}")
    return cast(tuple[float, float, float], values)  # three parts, checked above


def parse_omega(text: str) -> np.ndarray:
    """`--omega MIN,MAX,COUNT` (rad/s, rad/s, integer >= 2) as the frequencies."""
    parts = [s.strip() for s in text.split(",")]
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
        if len(parts) != 3:
            raise ValueError
    except (ValueError, IndexError):
        raise ParameterError(f"--omega {text!r}: give MIN,MAX,COUNT (rad/s, rad/s, an integer), "
                             "e.g. --omega 0.1,1.6,31") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi) or n < 2:
        raise ParameterError(f"--omega {text!r}: the range is empty; give 0 < MIN < MAX rad/s and COUNT >= 2")
    if n > MAX_FREQUENCIES:
        raise ParameterError(f"--omega {text!r}: COUNT {n} is more than {MAX_FREQUENCIES} frequencies; give fewer")
    return np.linspace(lo, hi, n)


def parse_headings(text: str) -> np.ndarray:
    """`--headings` (deg, comma-separated, in [-180, 180]) as a sorted array."""
    if not text.strip() or any(not s.strip() for s in text.split(",")):
        raise ParameterError(f"--headings {text!r}: an empty entry; give comma-separated headings in deg, "
                             "e.g. --headings 0,90,180")
    values = parse_list(text, "--headings", what="headings in deg")
    if any(abs(v) > 180 for v in values):
        raise ParameterError(f"--headings {text!r}: headings must lie in [-180, 180] deg (docs/seas.md)")
    return np.array(sorted(values))


def run(args) -> int:
    L, B, T = parse_box(args.box)
    omega = parse_omega(args.omega)
    headings = parse_headings(args.headings)
    box = HydroBox(L, B, T, cog_height=args.cog, roll_damping=args.roll_damping, panel=args.panel)
    try:
        box.check()
    except ParameterError as err:
        raise ParameterError(f"{OPTION.get(str(err).split()[0], '--box')}: {err}") from None
    check_grid(omega, headings)
    check_outputs([Output("--out", Path(args.out))], force=args.force)
    _capytaine()
    nx, ny, nz = box.resolution()
    status(args, f"solving radiation and diffraction of a {L:g} x {B:g} x {T:g} m box ({nx} x {ny} x {nz} panels "
           f"a side), {omega.size} frequencies, {headings.size} headings (Capytaine)")
    result = box_rao(box, omega, headings, progress=not args.quiet and sys.stderr.isatty())
    atomic_write(args.out, rao_csv(result.table, result.table.omega, result.table.heading_deg), force=args.force)
    status(args, f"wrote {args.out} in {result.solve_s:.1f} s: {result.panels} panels, KG {box.kg():.3f} m, "
           f"GM {result.gm:.3f} m, roll natural period {result.roll_period:.2f} s, radiation roll damping "
           f"{100 * result.potential_roll_damping:.2g} % + added {100 * box.roll_damping:g} % of critical")
    if result.roll_excitation is not None:
        wn = 2.0 * np.pi / result.roll_period
        if result.table.omega[0] <= wn <= result.table.omega[-1]:
            at = float(np.interp(wn, result.table.omega, result.roll_excitation))
            status(args, f"effective roll excitation at the roll resonance, heading "
                   f"{result.roll_excitation_heading:g} deg: {at:.2f} of the wave slope's hydrostatic moment "
                   f"(the closed form assumes exp(-k T) = {np.exp(-wn**2 / G * T):.2f}; docs/seas.md)")
    return 0


def add_parser(sub):
    sp = sub.add_parser("rao", help="the roll, pitch and heave RAO table of a box hull from Capytaine "
                        "(the [hydro] extra), as a CSV that --sea 'jonswap:...;rao=FILE.csv' reads")
    sp.add_argument("--box", default=DEFAULT_BOX, metavar="LENGTH,BEAM,DRAUGHT",
                    help=f"the box's length, beam and draught, m (default {DEFAULT_BOX}, the crane ship's)")
    sp.add_argument("--out", required=True, help="the RAO table to write, a .csv (docs/seas.md); required, no default")
    sp.add_argument("--omega", default="0.1,1.6,31", metavar="MIN,MAX,COUNT",
                    help="wave frequencies, rad/s: COUNT equally spaced from MIN to MAX (default 0.1,1.6,31)")
    sp.add_argument("--headings", default=",".join(str(h) for h in range(-180, 181, 15)),
                    help="wave headings, deg in [-180, 180], comma-separated (docs/seas.md: 0 following, 90 "
                    "towards +y1, 180 head seas; default -180 to 180 in steps of 15)")
    sp.add_argument("--cog", type=real, default=None, metavar="KG",
                    help=f"centre of gravity's height above the keel, m (default: the box's KM less "
                    f"{GM_PER_BEAM:g} x beam, which rolls the crane ship's box at 13 s)")
    sp.add_argument("--roll-damping", type=real, default=DEFAULT_ROLL_DAMPING,
                    help="added linear roll damping, fraction of critical, on top of the potential flow's "
                    f"(default {DEFAULT_ROLL_DAMPING:g})")
    sp.add_argument("--panel", type=real, default=DEFAULT_PANEL_M,
                    help=f"the mesh's largest panel side, m (default {DEFAULT_PANEL_M:g})")
    sp.add_argument("--force", action="store_true", help="overwrite an existing --out (default: keep it)")
    add_quiet(sp)
    sp.set_defaults(func=run)
    return sp
