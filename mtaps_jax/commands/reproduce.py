"""`mtaps reproduce`: the paper's figures and tables beside the simulator's, a Markdown
report (`OUT/README.md`), `OUT/reproduction.json` and an animation of the lift
(`paper.reproduce`, `paper.report`; docs/reproduction.md)."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

from .._errors import ParameterError
from ..paper import calibration as _calibration
from ..paper import inputs as _inputs
from ..paper import report as _report
from ..paper import reproduce as _reproduce
from ..viz import animate as _animate
from ..viz.animate import DEFAULT_FRAMES
from ._common import add_quiet, add_strict, enable_compilation_cache, real, status, warn
from ._outputs import Output, check_outputs


def run(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out}: is a file; give a folder (it is created if missing)")
    if not (isinstance(args.frames, int) and 2 <= args.frames <= _animate.MAX_FRAMES):
        raise ParameterError(f"--frames must be a whole number from 2 to {_animate.MAX_FRAMES}, got {args.frames}")
    settings = _inputs.QUICK if args.quick else _inputs.FULL
    if args.calibration:
        if not args.quick:
            raise ParameterError("--calibration FILE is for --quick (a full run calibrates); drop one of them")
        settings = dataclasses.replace(settings, calibration_from=Path(args.calibration))
    if args.duration is not None:
        shortest = _inputs.QUICK_MIN_DURATION_S if args.quick else _inputs.MIN_DURATION_S
        if not (args.duration >= shortest and args.duration < float("inf")):
            raise ParameterError(
                f"--duration must be at least {shortest:g} s" + (" with --quick" if args.quick else
                " (a steady third of at least 20 s, longer than the seas' 13 s roll; --quick allows 20 s)")
                + f", got {args.duration:g}")
        settings = dataclasses.replace(settings, duration_s=float(args.duration))
    # every input is read and checked before anything compiles or the folder is made
    _inputs.paper_numbers()
    _inputs.read_table2_fit()
    _inputs.tuned_rows()
    _inputs.prototype_tuned_gains()
    if not settings.calibrate:
        _calibration.read_calibration(settings.calibration_from)
    parent = out.resolve().parent
    if not parent.is_dir():
        raise ParameterError(f"--out {out}: folder {parent} does not exist; create it first")
    made = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        check_outputs([Output("--out", out / name, image=name.endswith(".png")) for name in _report.OUTPUTS],
                      force=args.force)
        enable_compilation_cache()
        t0 = time.perf_counter()
        progress = None if args.quiet else sys.stderr
        status(args, "reproducing the paper" + (" (--quick)" if args.quick else ""))
        result, art = _reproduce.reproduce(settings, progress=progress)
        result["command_line"] = "mtaps " + " ".join(args.argv)
        files = _report.write(out, result, art, force=args.force, frames=args.frames, progress=progress, started=t0)
    except BaseException:  # an error or Ctrl-C before any file: the folder this run made goes too
        if made and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise
    wall = time.perf_counter() - t0
    status(args, f"wrote {len(files)} files to {out}/ in {wall:.0f} s ({out / 'README.md'})")
    return warn(args, result["warnings"])


def add_parser(sub):
    sp = sub.add_parser("reproduce", help="the paper's figures and tables beside the simulator's, a report and an "
                        "animation of the lift")
    sp.add_argument("--out", default="report", help="folder of the report (default report; created if missing)")
    sp.add_argument("--quick", action="store_true",
                    help="CI settings: 30 s runs, the committed calibration (the packaged report/reproduction.json), no elastic-"
                         "joint or winch variants; writes every file (default: the full run, about 1 min)")
    sp.add_argument("--calibration", metavar="FILE", help="with --quick: the reproduction.json whose calibration "
                    "to use (default: the committed, packaged report/reproduction.json)")
    sp.add_argument("--duration", type=real, help="length of every run, s, at least 60 (20 with --quick) "
                    "(default 120; 30 with --quick)")
    sp.add_argument("--frames", type=int, default=DEFAULT_FRAMES,
                    help=f"frames of the animation, at most 300 (default {DEFAULT_FRAMES})")
    sp.add_argument("--force", action="store_true", help="overwrite the folder's existing files (default: keep them)")
    add_quiet(sp)
    add_strict(sp)
    sp.set_defaults(func=run)
    return sp
