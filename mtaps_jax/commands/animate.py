"""`mtaps animate`: a GIF of one to three `mtaps simulate --csv` runs side by side
(`viz.animate`)."""

from __future__ import annotations

from pathlib import Path

from .._errors import ParameterError
from ..analysis.files import atomic_write
from ..viz import animate as _animate
from ..viz.animate import DEFAULT_FPS, DEFAULT_FRAMES
from ._common import add_quiet, real, status
from ._outputs import Output, check_outputs


def run(args) -> int:
    if not 1 <= len(args.runs) <= 3:
        raise ParameterError(f"give 1 to 3 runs to draw side by side, got {len(args.runs)}")
    if not Path(args.out).name.lower().endswith(".gif"):
        raise ParameterError(f"--out {args.out}: the animation is a GIF; name it with .gif")
    if not 2 <= args.frames <= _animate.MAX_FRAMES:
        raise ParameterError(f"--frames must be from 2 to {_animate.MAX_FRAMES}, got {args.frames}")
    if not 1 <= args.fps <= 50:
        raise ParameterError(f"--fps must be from 1 to 50, got {args.fps}")
    if args.until is not None and not (args.until > 0 and args.until < float("inf")):
        raise ParameterError(f"--until must be a positive number of s, got {args.until:g}")
    check_outputs([Output("--out", Path(args.out))], force=args.force)
    scenes = [_animate.scene_of_record(path) for path in args.runs]
    status(args, f"drawing {args.frames} frames of {len(scenes)} run(s)")
    data = _animate.gif(scenes, frames=args.frames, fps=args.fps, until=args.until)
    atomic_write(args.out, data, force=args.force)
    status(args, f"wrote {args.out} ({_animate.gif_frames(data)} frames, {len(data) / 2**20:.2f} MB)")
    return 0


def add_parser(sub):
    sp = sub.add_parser("animate", help="a GIF of simulate --csv runs: deck, boom, cable, taglines by tension, "
                        "operators, ASPD and SBP")
    sp.add_argument("runs", nargs="+", metavar="RUN.csv", help="1 to 3 `mtaps simulate --csv` outputs (with sidecars)")
    sp.add_argument("--out", default="lift.gif", help="the GIF to write, .gif (default lift.gif)")
    sp.add_argument("--frames", type=int, default=DEFAULT_FRAMES,
                    help=f"frames, uniform over the shortest run, at most 300 (default {DEFAULT_FRAMES})")
    sp.add_argument("--fps", type=int, default=DEFAULT_FPS, help=f"frames per second (default {DEFAULT_FPS})")
    sp.add_argument("--until", type=real, help="draw the runs up to this time, s (default: the shortest run's end)")
    sp.add_argument("--force", action="store_true", help="overwrite an existing GIF (default: keep it)")
    add_quiet(sp)
    sp.set_defaults(func=run)
    return sp
