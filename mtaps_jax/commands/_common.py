"""What every command shares: exit statuses, `--strict` and warnings, the model's
options (preset, sea, control, `--set`), initial angles, the metrics' grid, JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, overload

import jax

from .._errors import ParameterError
from .._resources import resource, ship_record
from .._schema import number
from ..analysis import metrics as _metrics
from ..analysis.linear import fastest_mode_hz
from ..analysis.metrics import MIN_METRIC_RATE_HZ, SAMPLES_PER_FASTEST_PERIOD, SLACK_FRACTION
from ..model.control import PAPER_SAFE_FORCE
from ..model.params import PARAMETERS, check_params, plausibility_warnings, set_param
from ..model.presets import CONTROLS, PRESETS, preset, with_payload_mass
from ..model.simulate import _SOLVERS, MAX_SAMPLES, SolverConfig
from ..sea.states import (
    IRREGULAR,
    SEA_TABLE_DURATION_S,
    SEAS,
    SPEC_HELP,
    Irregular,
    parse_sea,
    record_sea,
    sea_warnings,
)

EXIT_BAD_INPUT = 2
EXIT_SOLVE_FAILED = 3
EXIT_UNTRUSTED = 4
EXIT_VIOLATED = 5
"""`tune`: a row's verified gains violate a constraint (a line's command above its band
less the headroom, an operator above the safe force, a slack cable, a diverged run) in
some verification member; the table marks the row."""
STRICT_HELP = ("exit with status 4 when the result draws a warning: the run (or its uncontrolled reference run) "
               "leaves the model's validity (a slack cable, |psi| > 60 deg, a line past its outlet), a bent start, a "
               "fit that does not fit its noise or is infeasible; notes (on sampling, software) do not count")


def add_strict(sp):
    sp.add_argument("--strict", action="store_true", help=STRICT_HELP)


def warn(args, warnings, notes=(), shown=()) -> int:
    """Print each warning (and note) on stderr; the command's exit status:
    `EXIT_UNTRUSTED` under `--strict` when there is any warning, else 0. One meaning of
    `--strict` for every command; notes never count. `shown`: warnings printed before
    the run (`early_warnings`), counted but not printed again."""
    for n in notes:
        print(f"mtaps: note: {n}", file=sys.stderr)
    for w in warnings:
        print(f"mtaps: warning: {w}", file=sys.stderr)
    count = len(warnings) + len(shown)
    if count and getattr(args, "strict", False):
        print(f"mtaps: --strict: {count} warning(s), exit status {EXIT_UNTRUSTED}", file=sys.stderr)
        return EXIT_UNTRUSTED
    return 0


def early_warnings(args, warnings) -> int | None:
    """Warnings about the input (implausible values, harmless conflicts), printed before
    anything runs; under `--strict` they end the command at once with `EXIT_UNTRUSTED`
    (returned), before any compile. None: go on."""
    for w in warnings:
        print(f"mtaps: warning: {w}", file=sys.stderr)
    if warnings and getattr(args, "strict", False):
        print(f"mtaps: --strict: {len(warnings)} warning(s) on the input, exit status {EXIT_UNTRUSTED}; "
              "nothing was run", file=sys.stderr)
        return EXIT_UNTRUSTED
    return None


def status(args, text: str) -> None:
    """Say on stderr what a command is doing (compiling, solving, a fit's stage), unless
    `--quiet`."""
    if not getattr(args, "quiet", False):
        print(f"mtaps: {text}", file=sys.stderr, flush=True)


def progress_bar(args, total: int | None, desc: str, unit: str = "run"):
    """A progress bar on stderr (tqdm), silent under `--quiet` or when stderr is no
    terminal... unless forced by `MTAPS_PROGRESS=1`; close it when done."""
    from tqdm import tqdm

    quiet = getattr(args, "quiet", False)
    forced = os.environ.get("MTAPS_PROGRESS") == "1"
    return tqdm(total=total, desc=f"mtaps: {desc}", unit=unit, file=sys.stderr, leave=False,
                disable=quiet or not (forced or sys.stderr.isatty()))


def add_quiet(sp):
    sp.add_argument("--quiet", action="store_true",
                    help="no progress on stderr (default: say what runs, and a progress bar on a terminal)")


def dumps(obj) -> str:
    """Strict JSON: a NaN or infinity is a bug upstream (missing values are null)."""
    return json.dumps(obj, indent=2, allow_nan=False)


def enable_compilation_cache():
    cache = os.environ.get("MTAPS_JAX_CACHE", str(Path.home() / ".cache" / "mtaps-jax" / "jax"))
    if cache and cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def real(text: str) -> float:
    """argparse's type for a number option: `float`, less the spellings it reads that a
    user does not mean (`1_9` is 19, `_schema.number`); `inf` and `nan` pass, for the
    option's own check to name."""
    try:
        return number(text, finite=False)
    except ParameterError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def read_table(text: str, option: str, example: str) -> dict:
    """A tune's table JSON (`tune --out PREFIX.json`: a gain table or a sea-state
    schedule) by path or by a packaged one's name (mtaps_jax/resources/tuning/, e.g.
    `example`); a missing file or one that is no table is an error naming `option`."""
    path = Path(text)
    source = path if path.exists() or "/" in text else resource(
        "tuning", text if text.endswith(".json") else text + ".json")
    if not source.is_file():
        raise ParameterError(f"{option} {text}: no such file, nor a packaged table (mtaps_jax/resources/tuning/, e.g. "
                             f"{example}); give a tune's PREFIX.json")
    try:
        doc = json.loads(source.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ParameterError(f"{option} {text}: not a tune's table JSON ({err})") from None
    if not (isinstance(doc, dict) and isinstance(doc.get("rows"), list)):
        raise ParameterError(f"{option} {text}: not a tune's table JSON (no 'rows' list); give a tune's PREFIX.json")
    return doc


def parse_assignments(text_items, what: str) -> list[tuple[str, float]]:
    """`NAME=VALUE` entries, comma-separated and over repeated options, as (name, float)
    pairs; a name given twice is an error (which value would win is no one's guess)."""
    out, seen = [], set()
    for item in text_items:
        for part in filter(None, (s.strip() for s in item.split(","))):
            name, eq, value = part.partition("=")
            if not eq or not name.strip():
                raise ParameterError(f"malformed {what} {part!r}; expected NAME=VALUE")
            try:
                v = number(value, finite=False)
            except ParameterError as err:
                raise ParameterError(f"malformed {what} {part!r}: {err}") from None
            if not math.isfinite(v):
                raise ParameterError(f"{what} {name.strip()} = {value} is not finite; give a finite number")
            if name.strip() in seen:
                raise ParameterError(f"{what} {name.strip()} is given twice; give each name once")
            seen.add(name.strip())
            out.append((name.strip(), v))
    return out


@overload
def parse_list(text: str, option: str, convert: Callable[[str], Any] = ...,
               what: str = ...) -> list: ...
@overload
def parse_list(text: None, option: str, convert: Callable[[str], Any] = ...,
               what: str = ...) -> None: ...
def parse_list(text: str | None, option: str, convert: Callable[[str], Any] = real,
               what: str = "numbers") -> list | None:
    """A comma-separated list (`--K 1e3,2e3`, `--sea ss3,ss4`): no empty entry, no entry
    twice, at least one; numbers finite. None: the option was not given."""
    if text is None:
        return None
    parts = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in parts):
        raise ParameterError(f"{option} {text!r}: an empty entry; give comma-separated {what}, e.g. {option} "
                             + ("1e3,2e3" if convert is real else "ss3,ss4"))
    values = []
    for s in parts:
        try:
            v = convert(s)
        except (ValueError, argparse.ArgumentTypeError):
            raise ParameterError(f"{option}: expected comma-separated {what}, got {text!r}") from None
        if convert is real and not math.isfinite(v):
            raise ParameterError(f"{option}: expected finite comma-separated numbers, got {text!r}")
        if v in values:
            raise ParameterError(f"{option} {text!r}: {s} appears twice; give each entry once")
        values.append(v)
    return values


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


GAIN_CONTROLS = {"K": ("mtaps", "hmclm"), "B": ("mtaps", "hmclm"), "Ki": ("hmclm",), "Ko": ("hmclm",)}
"""Which controls use each gain: MTAPS's tension law (K, B: Eq. 24) and the operators'
law of HMCLM (Ki, Ko: Eq. 26)."""


def check_conflicts(args, controls) -> None:
    """Options that contradict each other or do nothing: a gain given twice (`--K` and
    `--set K=`), a gain no chosen control uses, `--paper-safe-force` beside
    `--set safe_force=`, a payload mass given twice."""
    assigned = dict(parse_assignments(args.set or [], "--set"))
    for g, users in GAIN_CONTROLS.items():
        option = getattr(args, g, None)
        if option is not None and g in assigned:
            raise ParameterError(f"--{g} and --set {g}= both give {g}; give it once")
        if (option is not None or g in assigned) and not set(controls) & set(users):
            raise ParameterError(
                f"{g} is a gain of control {' and '.join(users)}; --control {','.join(controls)} does not use it "
                f"(drop {g}, or use --control {users[-1]})"
            )
    if getattr(args, "paper_safe_force", False) and "safe_force" in assigned:
        raise ParameterError("--paper-safe-force and --set safe_force= both set the operators' cap; give one")
    if getattr(args, "m2", None) is not None and "m2" in assigned:
        raise ParameterError("--m2 and --set m2= both give the SBP mass; give it once")


def check_initial(initial: dict, rigid: bool) -> None:
    """A rigid clamp holds theta2 = theta1 and psi2 = psi1: a start that differs is no
    state of that model (the library refuses it too)."""
    a = {k: initial.get(k, 0.0) for k in INITIAL_NAMES}
    if rigid and (a["theta1"] != a["theta2"] or a["psi1"] != a["psi2"]):
        raise ParameterError(
            f"--initial-deg theta1 = {a['theta1']:g}, theta2 = {a['theta2']:g}, psi1 = {a['psi1']:g}, psi2 = "
            f"{a['psi2']:g} deg with the rigid clamp (the presets' default): it keeps theta2 = theta1 and "
            "psi2 = psi1; give equal angles, or the elastic joint (--clamp joint, or --set rigid_clamp=0)"
        )


def plausibility(params, reference, values=()) -> list[str]:
    """Warnings for the parameters outside their plausible range (`model.params.
    plausible_range` for the command's preset), and for `values`, (name, value) pairs in
    edge units the run will set later (a batch's gains and masses), each set alone on
    `params` (a gain's range follows the run's own band and other gains)."""
    out = plausibility_warnings(params, reference)
    for name, v in values:
        out += [w for w in plausibility_warnings(set_param(params, name, v), reference, names=[name])
                if w not in out]
    return out


def build_params(args, *, sea=None, control=None):
    p = reference_params(args, sea=sea, control=control)
    for name in ("K", "B", "Ki", "Ko"):
        v = getattr(args, name, None)
        if isinstance(v, float):  # batch-eval's comma-separated lists are applied by its grid
            p = set_param(p, name, v)
    if getattr(args, "paper_safe_force", False):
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
    clamp = getattr(args, "clamp", None)
    if clamp is not None:
        if any(name == "rigid_clamp" for name, _ in assignments):
            raise ParameterError("--clamp and --set rigid_clamp both set the clamp; give one")
        p = dataclasses.replace(p, rigid_clamp=clamp == "rigid")
    unused = [name for name, _ in assignments if name in JOINT_NAMES]
    if p.rigid_clamp and unused and getattr(args, "command", None) != "params":
        raise ParameterError(
            f"--set {unused[0]}: the joint's values act only with the elastic joint, and the clamp is rigid (the "
            "presets' default); add --clamp joint (simulate) or --set rigid_clamp=0, or drop it")
    return check_params(p)


JOINT_NAMES = ("joint_stiffness", "joint_damping")
"""Parameters of the elastic joint, which the rigid clamp does not use."""


def reference_params(args, *, sea=None, control=None):
    """The preset as the command names it, before any option changes it: what
    `provenance` compares against."""
    return preset(args.preset, sea or getattr(args, "sea", "calm"), control or getattr(args, "control", "mtaps"),
                  duration=getattr(args, "duration", None))


def command_seas(args, many: bool = False) -> list:
    """The seas a command's options give, parsed (`sea.states.parse_sea`) and checked before
    anything runs: `--sea` (a comma-separated list when `many`) and `--sea-record`.
    With a record, `--sea` is added only when typed (its default gives way)."""
    record = getattr(args, "sea_record", None)
    typed = any(a == "--sea" or a.startswith("--sea=") for a in getattr(args, "argv", ()))
    if record and typed and not many:
        raise ParameterError("--sea and --sea-record both give the sea; give one")
    specs = (parse_list(args.sea, "--sea", str, "seas") if many else [args.sea]) if (typed or not record) else []
    seas = [parse_sea(s, args.preset) for s in specs]
    irregular_default_duration(args, seas)
    seas += [record_sea(ship_record(record))] if record else []
    args.run_seas = seas  # for a failed solve's advice (`failure_advice`)
    return seas


def irregular_default_duration(args, seas) -> None:
    """Irregular seas run 20 min (`sea.states.SEA_TABLE_DURATION_S`) unless `--duration` is
    typed: their RMS and significant amplitudes need the length (docs/seas.md)."""
    typed = any(a == "--duration" or a.startswith("--duration=") for a in getattr(args, "argv", ()))
    if hasattr(args, "duration") and not typed and any(isinstance(s, Irregular) for s in seas):
        if args.duration < SEA_TABLE_DURATION_S:
            args.duration = SEA_TABLE_DURATION_S
            status(args, f"an irregular sea: {SEA_TABLE_DURATION_S:g} s by default (--duration to change it)")


def add_model_options(sp, *, control: bool, many_seas: bool = False, sea: bool = True):
    sp.add_argument("--preset", default="prototype", help=f"one of {', '.join(PRESETS)} (default prototype)")
    if sea:
        which = "comma-separated seas, each" if many_seas else "the sea:"
        sp.add_argument("--sea", default="stewart-table2",
                        help=f"{which} one of {', '.join([*SEAS, *IRREGULAR])}, or {SPEC_HELP}; at the preset's "
                        "scale, docs/seas.md (default stewart-table2)")
        sp.add_argument("--sea-record", metavar="FILE.csv",
                        help="the ship's measured roll, pitch (and heave) as a record CSV (docs/data.md; no swing "
                        "angle needed), or a packaged record's name (ship-ss3-irregular)"
                        + (", run beside the --sea list when --sea is given" if many_seas else "") + " (default: none)")
    if control:
        sp.add_argument("--control", default="mtaps", help=f"one of {', '.join(CONTROLS)} (default mtaps)")
    sp.add_argument(
        "--set", action="append", metavar="NAME=VALUE",
        help="override a parameter, in the units of `mtaps params` (m, kg, N, s; angles in deg); repeatable "
        "(default: the preset's values)",
    )


def metric_grid(args, params):
    """The metrics' rate (Hz, from the model's fastest mode unless `--metric-rate`), its
    grid, the fastest mode (Hz) and notes."""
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


def check_validity_options(args):
    """--slack-fraction and --metric-rate, before anything runs."""
    check_slack_fraction(args.slack_fraction)
    if args.metric_rate is not None and not (math.isfinite(args.metric_rate) and args.metric_rate > 0):
        raise ParameterError(f"--metric-rate must be a finite number of Hz > 0, got {args.metric_rate:g}")
    duration = getattr(args, "duration", None)
    if args.metric_rate is not None and isinstance(duration, (int, float)) and math.isfinite(duration):
        n = duration * args.metric_rate + 1
        if n > MAX_SAMPLES:
            raise ParameterError(f"--metric-rate {args.metric_rate:g} Hz over {duration:g} s gives {n:.3g} metric "
                                 f"samples, more than {MAX_SAMPLES:,}; lower --metric-rate (default: 20 samples a "
                                 "period of the model's fastest mode)")


def check_slack_fraction(value):
    if not (math.isfinite(value) and 0 < value < 1):
        raise ParameterError(f"--slack-fraction must lie in (0, 1) (a fraction of the static tension), got {value:g}")


def bent_start_warning(initial: dict, rigid: bool) -> list[str]:
    """A start with the joint bent (theta2 != theta1 or psi2 != psi1): released against
    the joint's stiffness, it is a start no lift has (docs/model.md, initial states)."""
    if rigid:
        return []  # refused before the run (`check_initial`)
    a = {k: initial.get(k, 0.0) for k in INITIAL_NAMES}
    if a["theta1"] == a["theta2"] and a["psi1"] == a["psi2"]:
        return []
    return [
        f"a bent start: theta1 = {a['theta1']:g}, theta2 = {a['theta2']:g}, psi1 = {a['psi1']:g}, psi2 = {a['psi2']:g} deg "
        "releases the ASPD-SBP joint pre-bent against its stiffness, a start no lift has (its snap can slacken the "
        "hoist cable); the paper's 10 deg sway is theta1 = theta2 = 10 deg"
    ]



def add_validity_options(sp):
    sp.add_argument(
        "--metric-rate", type=real, metavar="HZ",
        help=f"sampling of the metrics, Hz (default: {SAMPLES_PER_FASTEST_PERIOD} samples a period of the model's "
        f"fastest mode, at least {MIN_METRIC_RATE_HZ:g}); independent of the save rate",
    )
    sp.add_argument(
        "--slack-fraction", type=real, default=SLACK_FRACTION, metavar="F",
        help=f"the hoist cable is slack below this fraction of its static tension (default {SLACK_FRACTION:g}, "
        "DNV-RP-H103)",
    )
    add_strict(sp)




def add_solver_options(sp, *, rtol: float | None = 1e-6, atol: float | None = 1e-8, rtol_text=None,
                       atol_text=None, max_steps: bool = True):
    """--solver, --rtol, --atol (and --max-steps): the ODE solver's choice and limits;
    defaults `rtol`, `atol` (None: decided by the command, said by `*_text`)."""
    sp.add_argument("--solver", choices=sorted(_SOLVERS), default="tsit5",
                    help="ODE solver (default tsit5; ros34pw2 is linearly implicit, for the elastic joint or "
                         "high gains at rtol 1e-4 to 1e-3; rodas5p, a fifth-order Rosenbrock method, the fastest for the "
                         "prototype's batches with the elastic joint at rtol 3e-4 (check its accuracy on the batch; "
                         "full-scale batches need tighter); kvaerno5 is implicit, for a very "
                         "stiff joint)")
    sp.add_argument("--rtol", type=real, default=rtol,
                    help=f"solver's relative tolerance, 1 (default {rtol_text or format(rtol, 'g')})")
    sp.add_argument("--atol", type=real, default=atol,
                    help=f"solver's absolute tolerance, rad and rad/s (default {atol_text or format(atol, 'g')})")
    if max_steps:
        sp.add_argument("--max-steps", type=int, default=100_000,
                        help="solver's step limit per run, steps (default 100000)")


def solver_config(args, default):
    """The `SolverConfig` the options ask for, `default`'s tolerances where none is given."""
    for name in ("rtol", "atol"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and 0 < v < 1):
            raise ParameterError(f"--{name} must lie in (0, 1), got {v:g}")
    return SolverConfig(
        solver=args.solver,
        rtol=default.rtol if args.rtol is None else args.rtol,
        atol=default.atol if args.atol is None else args.atol,
        max_steps=getattr(args, "max_steps", default.max_steps),
    )


STIFF_JOINT_RATIO = 100.0
"""A joint stiffer than this many times its preset's value makes the equations stiff
(its mode leaves an explicit solver's stable step): the first cause a failed solve names."""


def failure_advice(args) -> str:
    """For a failed solve: the values that are extreme (outside their plausible range,
    or far from the preset's) and the command line's own remedies (the options not
    given yet: --solver, --rtol/--atol, --max-steps)."""
    causes = []
    try:
        params, reference = args.run_params
        causes = [w.split(" is outside")[0].removeprefix("parameter ") for w in plausibility_warnings(params, reference)]
        ratio = float(PARAMETERS["joint_stiffness"].get(params).max() / PARAMETERS["joint_stiffness"].get(reference))
        if ratio > STIFF_JOINT_RATIO and not bool(params.rigid_clamp):
            causes.append(f"joint_stiffness {ratio:.3g} times the preset's (a stiff problem)")
    except (AttributeError, TypeError, ValueError, ZeroDivisionError):
        pass
    for sea in getattr(args, "run_seas", ()):  # an implausible sea comes first: no solver setting fixes it
        preset_name = getattr(args, "preset", "prototype") or "prototype"
        causes[:0] = [f"the sea {sea.label!r} ({w.removeprefix(f'sea {sea.label!r}: ')})"
                      for w in sea_warnings(sea, preset_name)]
    given = {a.split("=")[0] for a in getattr(args, "argv", ())}
    remedies = []
    if "--solver" not in given:
        remedies.append("--solver ros34pw2 --rtol 3e-4 (linearly implicit, for stiff problems) or kvaerno5")
    if not {"--rtol", "--atol"} & given:
        remedies.append("looser --rtol 1e-4 --atol 1e-6")
    if "--max-steps" not in given and hasattr(args, "max_steps"):
        remedies.append("a higher --max-steps")
    text = " Likely cause: " + ("; ".join(causes) if causes else "no parameter or sea is outside its plausible range")
    if remedies:
        text += "; try " + ", or ".join(remedies)
    return text + "."
