"""`mtaps sea`: a sea as the simulator takes it: its spectrum and RAOs, the roll,
pitch and heave series and their spectra, printed or plotted (`--plot sea.png`)."""

from __future__ import annotations

from pathlib import Path

from .._errors import ParameterError
from ..analysis.files import atomic_write
from ..model.presets import PRESETS
from ..sea.states import IRREGULAR, SEAS, SPEC_HELP, describe, sea_warnings
from ..viz.plots import sea_png
from ._common import add_strict, command_seas, dumps, early_warnings, real
from ._outputs import Output, check_outputs


def run(args) -> int:
    if not (args.duration > 0 and args.duration < float("inf")):
        raise ParameterError(f"--duration must be a positive number of s, got {args.duration:g}")
    if args.preset not in PRESETS:
        raise ParameterError(f"--preset: unknown preset {args.preset!r}; choose from {', '.join(PRESETS)}")
    sea = command_seas(args)[0]
    stop = early_warnings(args, sea_warnings(sea, args.preset))
    if stop is not None:
        return stop
    if args.plot:
        check_outputs([Output("--plot", Path(args.plot), image=True)], force=args.force)
    d = describe(sea, args.duration)
    s = {"schema_version": 1, "preset": args.preset, **d["summary"]}
    if args.plot:
        atomic_write(args.plot, sea_png(d), force=args.force)
    if args.json:
        print(dumps(s))
        return 0
    scale = ("as measured (a record is taken as given, not scaled to a preset)" if s["kind"] == "recorded"
             else f"at the {args.preset} preset's scale")
    print(f"sea {s['sea']} ({s['kind']}) {scale}, {args.duration:g} s")
    for label, value in _parameter_rows(s):
        print(f"  {label:34s} {value}")
    print(f"  {'significant amplitude (2 x RMS)':34s} {'series':>12s} {'harmonics':>12s}")
    for a, unit in s["units"].items():
        spectral = s.get("significant_amplitude", {}).get(a)
        print((f"  {a:34s} {s['series_significant_amplitude'][a]:8.4g} {unit:3s} "
               + (f"{spectral:8.4g} {unit:3s}" if spectral is not None else f"{'n/a':>12s}")).rstrip())
    return 0


HULL_UNITS = {"length": ("length", "m"), "beam": ("beam", "m"), "draught": ("draught", "m"),
              "block": ("block coefficient", ""), "roll_period": ("roll period", "s"),
              "roll_damping": ("roll damping", "of critical")}
"""The box hull's fields (`sea.rao.BoxHull`) as printed: name and unit."""


def _parameter_rows(s: dict) -> list[tuple[str, str]]:
    """A sea's parameters (`sea.states.describe`'s summary) as (label, value with its
    unit) rows, for the text output; `--json` keeps the keys and numbers."""
    rows = []
    for key, label, unit in (("Hs_m", "significant wave height Hs", "m"), ("Tp_s", "peak period Tp", "s"),
                             ("gamma", "peak enhancement gamma", ""), ("heading_deg", "wave heading", "deg"),
                             ("seed", "seed", ""), ("harmonics", "harmonics", "")):
        if key in s:
            rows.append((label, f"{s[key]:g} {unit}".rstrip()))
            if key == "heading_deg":  # sea.rao's convention
                rows[-1] = (label, rows[-1][1] + " (the waves' direction from the bow: 0 following seas, 90 from "
                            "starboard, 180 head seas)")
    if "band_rad_s" in s:
        lo, hi = s["band_rad_s"]
        rows.append(("harmonics' frequencies", f"{lo:.4g} to {hi:.4g} rad/s"))
    rao = s.get("rao")
    if isinstance(rao, dict):
        rows.append(("ship's RAOs: closed-form box hull", ", ".join(
            f"{HULL_UNITS[k][0]} {v:g} {HULL_UNITS[k][1]}".rstrip() for k, v in rao.items() if k in HULL_UNITS)))
    elif rao is not None:
        rows.append(("ship's RAOs: table", str(rao)))
    for axis, parts in s.get("components", {}).items():
        unit = "m" if axis == "heave" else "deg"
        for c in parts:
            rows.append((f"{axis} component", f"{c['amplitude']:g} {unit}, period {c['period_s']:g} s, "
                                              f"phase {c['phase_deg']:g} deg"))
    return rows


def add_parser(sub):
    sp = sub.add_parser("sea", help="print or plot a sea: spectrum, RAOs, roll/pitch/heave series and their spectra")
    sp.add_argument("--preset", default="prototype", help=f"the scale: one of {', '.join(PRESETS)} (default prototype)")
    sp.add_argument("--sea", default="stewart-table2",
                    help=f"one of {', '.join([*SEAS, *IRREGULAR])}, or {SPEC_HELP} (default stewart-table2)")
    sp.add_argument("--sea-record", metavar="FILE.csv", help="a record of the ship's motion (docs/data.md), or a "
                    "packaged record's name (ship-ss3-irregular) (default: none)")
    sp.add_argument("--duration", type=real, default=600.0, help="length of the series, s (default 600; 1200 for an irregular sea)")
    sp.add_argument("--plot", help="write the spectrum, RAOs, series and their spectra, a .png image (default: none)")
    sp.add_argument("--json", action="store_true", help="print one JSON object (default: a text summary)")
    add_strict(sp)
    sp.add_argument("--force", action="store_true", help="overwrite an existing plot (default: keep it)")
    sp.set_defaults(func=run)
    return sp
