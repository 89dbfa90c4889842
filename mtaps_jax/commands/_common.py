"""What every command shares: exit statuses, `--strict` and warnings, the model's
options (preset, sea, control, `--set`), initial angles, the metrics' grid, JSON."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path

from .._params import ParameterError

EXIT_BAD_INPUT = 2
EXIT_SOLVE_FAILED = 3
EXIT_UNTRUSTED = 4
STRICT_HELP = ("exit with status 4 when the result draws a warning: the run (or its uncontrolled reference run) "
               "leaves the model's validity (a slack cable, |psi| > 60 deg, a line past its outlet), a bent start, a "
               "fit that does not fit its noise or is infeasible; notes (on sampling, software) do not count")


def add_strict(sp):
    sp.add_argument("--strict", action="store_true", help=STRICT_HELP)


def warn(args, warnings, notes=()) -> int:
    """Print each warning (and note) on stderr; the command's exit status:
    `EXIT_UNTRUSTED` under `--strict` when there is any warning, else 0. One meaning of
    `--strict` for every command; notes never count."""
    for n in notes:
        print(f"mtaps: note: {n}", file=sys.stderr)
    for w in warnings:
        print(f"mtaps: warning: {w}", file=sys.stderr)
    if warnings and getattr(args, "strict", False):
        print(f"mtaps: --strict: {len(warnings)} warning(s), exit status {EXIT_UNTRUSTED}", file=sys.stderr)
        return EXIT_UNTRUSTED
    return 0


def dumps(obj) -> str:
    """Strict JSON: a NaN or infinity is a bug upstream (missing values are null)."""
    return json.dumps(obj, indent=2, allow_nan=False)


def enable_compilation_cache():
    import jax

    cache = os.environ.get("MTAPS_JAX_CACHE", str(Path.home() / ".cache" / "mtaps-jax" / "jax"))
    if cache and cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def parse_assignments(text_items, what: str) -> list[tuple[str, float]]:
    out = []
    for item in text_items:
        for part in filter(None, (s.strip() for s in item.split(","))):
            name, eq, value = part.partition("=")
            if not eq or not name.strip():
                raise ParameterError(f"malformed {what} {part!r}; expected NAME=VALUE")
            try:
                v = float(value)
            except ValueError:
                raise ParameterError(f"malformed {what} {part!r}: {value!r} is not a number") from None
            if not math.isfinite(v):
                raise ParameterError(f"{what} {name.strip()} = {value} is not finite; give a finite number")
            out.append((name.strip(), v))
    return out


INITIAL_NAMES = ("theta1", "psi1", "theta2", "psi2")
MAX_INITIAL_DEG = 60.0


def parse_initial_deg(text: str | None):
    """`theta1=..,psi1=..,theta2=..,psi2=..` (deg) to a dict; unknown names are errors."""
    if not text:
        return {}
    values = {}
    for name, v in parse_assignments([text], "--initial-deg entry"):
        if name not in INITIAL_NAMES:
            raise ParameterError(
                f"--initial-deg: unknown angle {name!r}; use theta1, psi1, theta2, psi2 (deg)"
            )
        if abs(v) > MAX_INITIAL_DEG:
            raise ParameterError(
                f"--initial-deg: {name} = {v:g} deg is outside [-{MAX_INITIAL_DEG:g}, {MAX_INITIAL_DEG:g}] deg"
            )
        values[name] = v
    return values


def build_params(args, *, sea=None, control=None):
    from .._params import check_params, set_param
    from .._presets import with_payload_mass

    p = reference_params(args, sea=sea, control=control)
    for name in ("K", "B", "Ki", "Ko"):
        v = getattr(args, name, None)
        if isinstance(v, float):  # batch-eval's comma-separated lists are applied by its grid
            p = set_param(p, name, v)
    if getattr(args, "paper_safe_force", False):
        from .._control import PAPER_SAFE_FORCE

        p = set_param(p, "safe_force", PAPER_SAFE_FORCE)
    assignments = parse_assignments(args.set or [], "--set")
    # A payload mass is the lift's payload: the band (and the smooth law's width) scale
    # with it first, so that a band given as well wins (`with_payload_mass`).
    for name, v in assignments:
        if name == "m2":
            p = with_payload_mass(p, v)
    for name, v in assignments:
        if name != "m2":
            p = set_param(p, name, v)
    for name, v in assignments:  # an explicit L2 wins over sbp_length's uniform-beam rule
        if name == "L2":
            p = set_param(p, name, v)
    if getattr(args, "rigid_clamp", False):
        p = dataclasses.replace(p, rigid_clamp=True)
    return check_params(p)


def reference_params(args, *, sea=None, control=None):
    """The preset as the command names it, before any option changes it: what
    `provenance` compares against."""
    from .._presets import preset

    return preset(args.preset, sea or args.sea, control or getattr(args, "control", "mtaps"))


def add_model_options(sp, *, control: bool, many_seas: bool = False):
    from .._presets import CONTROLS, PRESETS, SEAS

    sp.add_argument("--preset", default="prototype", help=f"one of {', '.join(PRESETS)}")
    which = "comma-separated seas from" if many_seas else "one of"
    sp.add_argument("--sea", default="stewart-table2", help=f"{which} {', '.join(SEAS)}")
    if control:
        sp.add_argument("--control", default="mtaps", help=f"one of {', '.join(CONTROLS)}")
    sp.add_argument(
        "--set", action="append", metavar="NAME=VALUE",
        help="override a parameter (names and units as in `mtaps params`; angles in deg); repeatable",
    )


def metric_grid(args, params):
    """The metrics' rate (Hz, from the model's fastest mode unless `--metric-rate`), its
    grid, the fastest mode (Hz) and notes."""
    from .. import _metrics
    from .._linear import fastest_mode_hz

    fastest = fastest_mode_hz(params)
    notes = []
    if args.metric_rate is not None:
        if not (math.isfinite(args.metric_rate) and args.metric_rate > 0):
            raise ParameterError(f"--metric-rate must be a finite number of Hz > 0, got {args.metric_rate:g}")
        rate = args.metric_rate
        if rate < _metrics.SAMPLES_PER_FASTEST_PERIOD * fastest:
            notes.append(
                f"--metric-rate {rate:g} Hz samples the model's fastest mode ({fastest:.3g} Hz) fewer than "
                f"{_metrics.SAMPLES_PER_FASTEST_PERIOD} times a period; the metrics may miss its peaks"
            )
    else:
        rate, note = _metrics.metric_rate(params, fastest_hz=fastest)
        notes += [note] if note else []
    return rate, _metrics.metric_times(args.duration, rate), fastest, notes


def check_slack_fraction(value):
    if not (math.isfinite(value) and 0 < value < 1):
        raise ParameterError(f"--slack-fraction must lie in (0, 1) (a fraction of the static tension), got {value:g}")


def bent_start_warning(initial: dict, rigid: bool) -> list[str]:
    """A start with the joint bent (theta2 != theta1 or psi2 != psi1): released against
    the joint's stiffness, it is a start no lift has (docs/model.md, initial states)."""
    if rigid:
        return []
    a = {k: initial.get(k, 0.0) for k in INITIAL_NAMES}
    if a["theta1"] == a["theta2"] and a["psi1"] == a["psi2"]:
        return []
    return [
        f"a bent start: theta1 = {a['theta1']:g}, theta2 = {a['theta2']:g}, psi1 = {a['psi1']:g}, psi2 = {a['psi2']:g} deg "
        "releases the ASPD-SBP joint pre-bent against its stiffness, a start no lift has (its snap can slacken the "
        "hoist cable); the paper's 10 deg sway is theta1 = theta2 = 10 deg"
    ]



def add_validity_options(sp):
    from .._metrics import MIN_METRIC_RATE_HZ, SAMPLES_PER_FASTEST_PERIOD, SLACK_FRACTION

    sp.add_argument(
        "--metric-rate", type=float, metavar="HZ",
        help=f"sampling of the metrics, Hz (default: {SAMPLES_PER_FASTEST_PERIOD} samples a period of the model's "
        f"fastest mode, at least {MIN_METRIC_RATE_HZ:g}); independent of the save rate",
    )
    sp.add_argument(
        "--slack-fraction", type=float, default=SLACK_FRACTION, metavar="F",
        help=f"the hoist cable is slack below this fraction of its static tension (default {SLACK_FRACTION:g}, "
        "DNV-RP-H103)",
    )
    add_strict(sp)


