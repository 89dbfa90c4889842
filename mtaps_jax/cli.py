"""The `mtaps` command line: simulate, batch-eval, identify, params, safety.

Errors in the input exit with status 2 and a one-line message naming what is wrong
(no traceback); a failed solve exits with status 3; a result that completed but is
not to be trusted (outside the model's validity, or a fit that does not fit) is
reported with warnings on stderr, and exits with status 4 under `--strict`.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import math
import os
import sys
from pathlib import Path

from ._params import PARAMETERS, ParameterError

EXIT_BAD_INPUT = 2
EXIT_SOLVE_FAILED = 3
EXIT_UNTRUSTED = 4
STRICT_HELP = ("exit with status 4 when the result draws a warning: the run (or its uncontrolled reference run) "
               "leaves the model's validity (a slack cable, |psi| > 60 deg, a line past its outlet), a bent start, a "
               "fit that does not fit its noise or is infeasible; notes (on sampling, software) do not count")


def _add_strict(sp):
    sp.add_argument("--strict", action="store_true", help=STRICT_HELP)


def _warn(args, warnings, notes=()) -> int:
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


def _dumps(obj) -> str:
    """Strict JSON: a NaN or infinity is a bug upstream (missing values are null)."""
    return json.dumps(obj, indent=2, allow_nan=False)


def _enable_compilation_cache():
    import jax

    cache = os.environ.get("MTAPS_JAX_CACHE", str(Path.home() / ".cache" / "mtaps-jax" / "jax"))
    if cache and cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _parse_assignments(text_items, what: str) -> list[tuple[str, float]]:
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


_INITIAL_NAMES = ("theta1", "psi1", "theta2", "psi2")
MAX_INITIAL_DEG = 60.0


def parse_initial_deg(text: str | None):
    """`theta1=..,psi1=..,theta2=..,psi2=..` (deg) to a dict; unknown names are errors."""
    if not text:
        return {}
    values = {}
    for name, v in _parse_assignments([text], "--initial-deg entry"):
        if name not in _INITIAL_NAMES:
            raise ParameterError(
                f"--initial-deg: unknown angle {name!r}; use theta1, psi1, theta2, psi2 (deg)"
            )
        if abs(v) > MAX_INITIAL_DEG:
            raise ParameterError(
                f"--initial-deg: {name} = {v:g} deg is outside [-{MAX_INITIAL_DEG:g}, {MAX_INITIAL_DEG:g}] deg"
            )
        values[name] = v
    return values


def _build_params(args, *, sea=None, control=None):
    from ._params import check_params, set_param
    from ._presets import with_payload_mass

    p = _reference_params(args, sea=sea, control=control)
    for name in ("K", "B", "Ki", "Ko"):
        v = getattr(args, name, None)
        if isinstance(v, float):  # batch-eval's comma-separated lists are applied by its grid
            p = set_param(p, name, v)
    if getattr(args, "paper_safe_force", False):
        from ._control import PAPER_SAFE_FORCE

        p = set_param(p, "safe_force", PAPER_SAFE_FORCE)
    assignments = _parse_assignments(args.set or [], "--set")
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


def _reference_params(args, *, sea=None, control=None):
    """The preset as the command names it, before any option changes it: what
    `provenance` compares against."""
    from ._presets import preset

    return preset(args.preset, sea or args.sea, control or getattr(args, "control", "mtaps"))


def _add_model_options(sp, *, control: bool, many_seas: bool = False):
    from ._presets import CONTROLS, PRESETS, SEAS

    sp.add_argument("--preset", default="prototype", help=f"one of {', '.join(PRESETS)}")
    which = "comma-separated seas from" if many_seas else "one of"
    sp.add_argument("--sea", default="stewart-table2", help=f"{which} {', '.join(SEAS)}")
    if control:
        sp.add_argument("--control", default="mtaps", help=f"one of {', '.join(CONTROLS)}")
    sp.add_argument(
        "--set", action="append", metavar="NAME=VALUE",
        help="override a parameter (names and units as in `mtaps params`; angles in deg); repeatable",
    )


@functools.cache
def _batch_simulate():
    """`simulate` over a batch of parameters on the merged grid of the user's save
    times and the metrics' (`merge_times`: one solve, one evaluation of the model per
    sample), with the metrics computed in the same compiled call."""
    import jax

    from ._metrics import run_metrics
    from ._simulate import simulate

    def one(p, ts, save_idx, metric_idx, y0, solver, slack_fraction):
        traj = simulate(p, ts, y0, solver=solver)
        fine = traj.at(metric_idx)
        return traj.at(save_idx), fine, run_metrics(p, fine, y0, slack_fraction=slack_fraction)

    return jax.jit(jax.vmap(one, in_axes=(0,) + (None,) * 6))


def _metric_grid(args, params):
    """The metrics' rate (Hz, from the model's fastest mode unless `--metric-rate`), its
    grid, the fastest mode (Hz) and notes."""
    from . import _metrics
    from ._linear import fastest_mode_hz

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


def _check_slack_fraction(value):
    if not (math.isfinite(value) and 0 < value < 1):
        raise ParameterError(f"--slack-fraction must lie in (0, 1) (a fraction of the static tension), got {value:g}")


def bent_start_warning(initial: dict, rigid: bool) -> list[str]:
    """A start with the joint bent (theta2 != theta1 or psi2 != psi1): released against
    the joint's stiffness, it is a start no lift has (docs/model.md, initial states).
    The rigid clamp has no such start: it is refused."""
    a = {k: initial.get(k, 0.0) for k in _INITIAL_NAMES}
    if a["theta1"] == a["theta2"] and a["psi1"] == a["psi2"]:
        return []
    if rigid:
        raise ParameterError(
            f"--initial-deg: with the rigid clamp the SBP hangs on the cable's angles, so theta2 = theta1 and "
            f"psi2 = psi1 (got theta1 {a['theta1']:g}, theta2 {a['theta2']:g}, psi1 {a['psi1']:g}, psi2 {a['psi2']:g} "
            "deg); give equal angles, or --set rigid_clamp=0 for the elastic joint"
        )
    return [
        f"a bent start: theta1 = {a['theta1']:g}, theta2 = {a['theta2']:g}, psi1 = {a['psi1']:g}, psi2 = {a['psi2']:g} deg "
        "releases the ASPD-SBP joint pre-bent against its stiffness, a start no lift has (its snap can slacken the "
        "hoist cable); the paper's 10 deg sway is theta1 = theta2 = 10 deg"
    ]


def _rerun_options(args) -> dict:
    """simulate's options as data, for a result's provenance and `--from`."""
    return {
        "command": "simulate",
        "preset": args.preset, "sea": args.sea, "control": args.control,
        "set": list(args.set or []),
        **{g: getattr(args, g) for g in ("K", "B", "Ki", "Ko") if getattr(args, g) is not None},
        "initial_deg": args.initial_deg or "",
        "duration": args.duration, "save_rate": args.save_rate, "metric_rate": args.metric_rate,
        "rtol": args.rtol, "atol": args.atol, "max_steps": args.max_steps,
        "rigid_clamp": bool(args.rigid_clamp), "paper_safe_force": bool(args.paper_safe_force),
        "slack_fraction": args.slack_fraction,
    }


RERUN_KEYS = ("preset", "sea", "control", "set", "K", "B", "Ki", "Ko", "initial_deg", "duration", "save_rate",
              "metric_rate", "rtol", "atol", "max_steps", "rigid_clamp", "paper_safe_force", "slack_fraction")


_RERUN_FLAGS = {"rigid_clamp": "--rigid-clamp", "paper_safe_force": "--paper-safe-force"}


def rerun_argv(path) -> tuple[list[str], dict]:
    """The options recorded in a result's provenance (a `simulate --json` summary or a
    `--csv` sidecar) as command-line tokens, for `simulate --from`, and the software
    that wrote it. Parsed as if typed, so every value meets the same checks."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ParameterError(f"--from: {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ParameterError(f"--from: {path} is not a JSON file ({err})") from None
    prov = doc.get("provenance") if isinstance(doc, dict) else None
    rerun = prov.get("rerun") if isinstance(prov, dict) else None
    if not isinstance(rerun, dict) or rerun.get("command") != "simulate":
        raise ParameterError(
            f"--from: {path} holds no simulate run to repeat (no provenance.rerun block); give the JSON summary "
            "of `mtaps simulate --json` or the sidecar FILE.csv.json of `mtaps simulate --csv`"
        )
    unknown = set(rerun) - set(RERUN_KEYS) - {"command"}
    if unknown:
        raise ParameterError(f"--from: {path} has unknown rerun option(s) {sorted(unknown)}")
    tokens = []
    for key in RERUN_KEYS:
        value = rerun.get(key)
        if value is None or value == "" or value is False:
            continue
        option = "--" + key.replace("_", "-")
        if key == "set":
            if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                raise ParameterError(f"--from: {path}: rerun.set must be a list of NAME=VALUE strings, got {value!r}")
            for v in value:
                tokens += ["--set", v]
        elif key in _RERUN_FLAGS:
            if value is not True:
                raise ParameterError(f"--from: {path}: rerun.{key} must be true or false, got {value!r}")
            tokens.append(_RERUN_FLAGS[key])
        elif isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise ParameterError(f"--from: {path}: rerun.{key} must be a string or a number, got {value!r}")
        else:
            tokens += [option, str(value)]
    return tokens, prov.get("software") or {}


def cmd_simulate(args) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import _metrics
    from ._io import atomic_write, provenance, trajectory_metadata, write_trajectory
    from ._presets import initial_sway_deg, with_control
    from ._simulate import SolverConfig, merge_times, save_times

    _check_slack_fraction(args.slack_fraction)
    params = _build_params(args)
    initial = parse_initial_deg(args.initial_deg)
    bent = bent_start_warning(initial, params.rigid_clamp)
    y0 = initial_sway_deg(**initial)
    ts = save_times(args.duration, args.save_rate)
    solver = SolverConfig(rtol=args.rtol, atol=args.atol, max_steps=args.max_steps)
    for out in (args.csv, args.plot):
        if out and Path(out).exists() and not args.force:
            raise ParameterError(f"{out} exists; pass --force to overwrite it")
    _enable_compilation_cache()
    runs = [params] if args.control == "none" else [params, with_control(params, "none")]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    rate, metric_ts, fastest, notes = _metric_grid(args, batch)
    merged, (save_idx, metric_idx) = merge_times(ts, metric_ts)
    saved, fine, metrics = jax.block_until_ready(
        _batch_simulate()(batch, merged, save_idx, metric_idx, y0, solver, jnp.asarray(args.slack_fraction))
    )
    pick = lambda tree, i: jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tree)  # noqa: E731
    traj, none_traj = pick(saved, 0), pick(saved, 1) if len(runs) == 2 else None
    summary = _metrics.summary(
        params, pick(fine, 0), pick(fine, 1) if len(runs) == 2 else None, y0, slack_fraction=args.slack_fraction,
        metrics=pick(metrics, 0), none_metrics=pick(metrics, 1) if len(runs) == 2 else None,
    )
    warnings = bent + summary["validity"]["warnings"]
    summary["validity"]["warnings"] = warnings
    summary["validity"]["notes"] = notes
    prov = provenance(args.argv, params=params, reference=_reference_params(args), rerun=_rerun_options(args))
    result = {"schema_version": 1, "preset": args.preset, "sea": args.sea, "control": args.control}
    result.update(
        duration_s=args.duration,
        initial_state_deg={k: initial.get(k, 0.0) for k in _INITIAL_NAMES},
        amplitude_definition=_metrics.AMPLITUDE_DEFINITION,
        sampling={"save_rate_Hz": args.save_rate, "metric_rate_Hz": rate, "fastest_mode_Hz": fastest},
        solver={"name": solver.solver, "rtol": args.rtol, "atol": args.atol, "max_steps": args.max_steps,
                "steps": int(traj.num_steps)},
    )
    result.update(summary)
    result["provenance"] = prov
    if args.csv:
        meta = trajectory_metadata(
            params, preset=args.preset, sea=args.sea, control=args.control, y0=y0,
            solver=solver, save_rate=args.save_rate, provenance=prov,
        )
        write_trajectory(args.csv, traj, meta, force=args.force)
    if args.plot:
        from ._plot import time_histories_png

        named = {args.control: traj} if none_traj is None else {"none": none_traj, args.control: traj}
        title = f"{args.preset}, sea {args.sea}"
        atomic_write(args.plot, time_histories_png(named, title), force=args.force)
    if args.json:
        print(_dumps(result))
    else:
        _print_summary(result)
    return _warn(args, warnings, notes)


def _print_summary(r):
    init = r["initial_state_deg"]
    start = "from rest" if not any(init.values()) else "from " + ", ".join(f"{k} {v:g}" for k, v in init.items()) + " deg"
    print(f"{r['preset']} under {r['sea']}, control {r['control']}: {r['duration_s']:g} s {start}")
    t0 = 2.0 * r["duration_s"] / 3.0
    print(f"  amplitude: {r['amplitude_definition']} ({t0:.4g} to {r['duration_s']:g} s)")
    amp = r["amplitude_deg"]
    red = r.get("reduction_pct")
    for k, v in amp.items():
        extra = f"  reduction {red[k]:6.1f} %" if red and red[k] is not None else ""
        print(f"  amplitude {k:7s} {v:8.3f} deg{extra}")
    if red and red["mean"] is not None:
        print(f"  mean reduction {red['mean']:.1f} %")
    st = r["settling_time_s"]
    status = r["settling_status"]
    print(f"  settling: {f'{st:.2f} s' if st is not None else status}")
    print(f"  projected area ASPD {r['projected_area_m2']['aspd']:.3e} m^2, SBP {r['projected_area_m2']['sbp']:.3e} m^2")
    print("  peak tension (F, N, S, K) " + ", ".join(f"{v:.1f}" for v in r["peak_tension_N"]) + " N")
    print(f"  saturation: tension {r['saturation_pct']['tension']:.1f} %, operator {r['saturation_pct']['operator']:.1f} %")
    v = r["validity"]
    print(
        f"  hoist cable: min {v['min_cable_tension_N']:.1f} N, {100 * v['min_cable_tension_ratio']:.0f} % of the static "
        f"{v['static_cable_tension_N']:.1f} N; below {100 * v['slack_fraction']:g} % (slack) {v['slack_time_pct']:.2f} % of the time"
    )
    n = len(v["warnings"])
    print(f"  validity: {'ok' if v['valid'] and not n else f'{n} warning(s), on stderr'}")


def _floats(text, what):
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ParameterError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ParameterError(f"{what}: expected finite comma-separated numbers, got {text!r}")
    return values


def cmd_batch_eval(args) -> int:
    from . import _batch
    from ._io import atomic_write, provenance
    from ._presets import initial_sway_deg
    from ._simulate import SolverConfig

    _check_slack_fraction(args.slack_fraction)
    seas = [s.strip() for s in args.sea.split(",") if s.strip()]
    controls = [c.strip() for c in args.control.split(",") if c.strip()]
    if not seas or not controls:
        raise ParameterError("--sea and --control each need at least one name")
    base = _build_params(args, sea=seas[0], control="mtaps")
    gains = {g: _floats(getattr(args, g), f"--{g}") for g in _batch.GAINS if getattr(args, g)}
    masses = _floats(args.m2, "--m2") if args.m2 else ()
    batch, rows = _batch.grid(base, seas=seas, controls=controls, masses=masses, **gains)
    initial = parse_initial_deg(args.initial_deg)
    warnings = bent_start_warning(initial, base.rigid_clamp)
    y0 = initial_sway_deg(**initial)
    outputs = [f"{args.out}.csv", f"{args.out}.json"] if args.out else []
    for out in outputs:
        if Path(out).exists() and not args.force:
            raise ParameterError(f"{out} exists; pass --force to overwrite it")
    _enable_compilation_cache()
    import jax.numpy as jnp

    if args.float32:
        dtype = jnp.float32
        default = _batch.FLOAT32_SOLVER
    else:
        dtype = jnp.float64
        default = SolverConfig()
    solver = SolverConfig(
        rtol=default.rtol if args.rtol is None else args.rtol,
        atol=default.atol if args.atol is None else args.atol,
    )
    rate, ts, fastest, notes = _metric_grid(args, batch)
    metrics = _batch.evaluate_batch(batch, ts, y0, solver=solver, dtype=dtype, slack_fraction=args.slack_fraction)
    records = _batch.table(rows, metrics)
    invalid = [r for r in records if not r["valid"]]
    if invalid:
        reasons = sorted({why for r in invalid for why in r["invalid"].split(";")})
        warnings.append(
            f"{len(invalid)} of {len(records)} runs leave the model's validity ({', '.join(reasons)}); they are "
            "marked valid = false in the table (columns slack, min_cable_tension_ratio, max_abs_psi_deg, "
            "lines_past_outlet)"
        )
    doc = {
        "schema_version": 1,
        "preset": args.preset,
        "duration_s": args.duration,
        "initial_deg": initial,
        "metric_rate_Hz": rate,
        "fastest_mode_Hz": fastest,
        "slack_fraction": args.slack_fraction,
        "devices": len(__import__("jax").devices()),
        "dtype": "float32" if args.float32 else "float64",
        "rtol": float(solver.rtol),
        "atol": float(solver.atol),
        "warnings": warnings,
        "notes": notes,
        "provenance": provenance(args.argv, params=base, reference=_reference_params(args, sea=seas[0], control="mtaps")),
        "runs": records,
    }
    if outputs:
        atomic_write(outputs[0], _records_csv(records), force=args.force)
        atomic_write(outputs[1], _dumps(doc) + "\n", force=args.force)
    if args.json:
        print(_dumps(doc))
    elif not outputs:
        print(_records_csv(records), end="")
    return _warn(args, warnings, notes)


def _records_csv(records) -> str:
    import csv
    import io

    keys = list(dict.fromkeys(k for r in records for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for r in records:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    return buf.getvalue()


def cmd_params(args) -> int:
    from ._params import param_table

    table = param_table(_build_params(args))
    if args.json:
        print(_dumps({"schema_version": 1, "preset": args.preset, "parameters": table}))
    else:
        for name, row in table.items():
            print(f"{name:16s} {row['value']:14.6g} {row['unit']:10s} {row['doc']}")
    return 0


def cmd_safety(args) -> int:
    from ._control import safety

    overrides = {k: v for k, v in vars(args).items() if k in _SAFETY_OPTIONS and v is not None}
    result = safety(**overrides)
    if args.json:
        print(_dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:16s} {v:.1f}")
    return 0


def _start_values(text_items) -> dict:
    return dict(_parse_assignments(text_items or [], "--start"))


def _quality_warnings(result) -> list[str]:
    """The warnings that say a record fit does not fit (`quality`, `validation`): the
    ones `--strict` turns into exit status 4."""
    return list((result.get("quality") or {}).get("warnings", [])) + list(
        (result.get("validation") or {}).get("warnings", []))


def _print_chi2(result):
    from ._quality import chi2_range

    chi2, dof = result["residual_variance"], result["dof"]
    if chi2 is None:
        print(f"reduced chi-square: n/a ({dof} degrees of freedom)")
        return
    expected = chi2_range(dof)
    print(f"reduced chi-square {chi2:.4g} on {dof} degrees of freedom (a correct model with correctly stated "
          f"noise: 99 % within [{expected[0]:.3g}, {expected[1]:.3g}])")


def _print_channels(label, name, chans, quality=None):
    parts = []
    for c, q in chans.items():
        fit = "n/a" if q["fit_pct"] is None else f"{q['fit_pct']:.1f} %"
        text = f"{c} {q['rms']:.3g} {q['unit']} = {q['rms_sigma']:.2f} sigma ({fit}"
        if quality is not None:
            text += f", Ljung-Box p {quality[c]['ljung_box']['p_value']:.2g}"
        parts.append(text + ")")
    print(f"{label} {name}: " + ", ".join(parts))


def _print_estimates(result, skip=()):
    print(f"{'parameter':<24} {'estimate':>12} {'std. error':>11} {'95 % interval':>27}  unit")
    for name, e in result["estimates"].items():
        se = "n/a" if e["se"] is None else f"{e['se']:.4g}"
        bound = lambda b: "unbounded" if b is None else f"{b:.5g}"  # noqa: E731
        ci = "n/a" if e["ci95"] is None else f"[{bound(e['ci95'][0])}, {bound(e['ci95'][1])}]"
        flag = "" if e["status"] == "identified" else f"  ({e['status']})"
        print(f"{name:<24} {e['value']:>12.6g} {se:>11} {ci:>27}  {e['unit']}{flag}")
    for w in result["warnings"]:
        if w not in skip:
            print(f"warning: {w}")


def cmd_identify(args) -> int:
    from ._io import atomic_write

    outputs = [o for o in (args.out, args.plot, args.corr_plot) if o]
    for out in outputs:
        if Path(out).exists() and not args.force:
            raise ParameterError(f"{out} exists; pass --force to overwrite it")
        if not Path(out).parent.exists():
            raise ParameterError(f"folder {Path(out).parent} does not exist; create it first")
    if args.plot and args.table2:
        raise ParameterError("--plot draws records against the model; with --table2 use --corr-plot")
    if args.validate and args.table2:
        raise ParameterError("--validate predicts records; --table2 fits no record")
    start = _start_values(args.start)
    progress = None if args.quiet else sys.stderr
    _enable_compilation_cache()
    if args.table2:
        from ._table2 import TABLE2_FREE, fit_table2

        if args.records:
            raise ParameterError("--table2 fits the paper's Table 2; give no record files with it")
        free = args.free or ",".join(TABLE2_FREE)
        result = fit_table2(free=free, clamp=args.clamp or "rigid", start=start, sigma_deg=args.sigma_deg,
                            max_steps=args.max_steps, progress=progress)
        fit = None
    else:
        from ._identify import experiment, identify

        if not args.records:
            raise ParameterError("give at least one record (CSV with a .json sidecar), or --table2")
        if args.clamp:
            raise ParameterError("--clamp is for --table2; a record's clamp comes from its metadata (`clamp`)")
        if not args.free:
            raise ParameterError("name the free parameters, e.g. --free L1,cable_damping,joint_stiffness,K,B")
        channels = [c.strip() for c in args.channels.split(",")] if args.channels else None
        exps = [experiment(r, channels=channels, duration=args.duration) for r in args.records]
        vexps = [experiment(r, channels=channels, duration=args.duration) for r in args.validate or ()]
        fit = identify(exps, args.free, start=start, max_steps=args.max_steps, validate=vexps, progress=progress)
        result = fit.result
    from ._io import provenance

    result["provenance"] = provenance(args.argv)
    if args.out:
        atomic_write(args.out, _dumps(result) + "\n", force=args.force)
    if args.plot:
        from ._plot import fit_png

        atomic_write(args.plot, fit_png(fit), force=args.force)
    if args.corr_plot:
        from ._plot import correlation_png

        atomic_write(args.corr_plot, correlation_png(result), force=args.force)
    quality = _quality_warnings(result)
    if args.json:
        print(_dumps(result))
    else:
        _print_estimates(result, skip=quality)
        _print_chi2(result)
        if args.table2:
            a = result["amplitudes_deg"]
            print("amplitudes (deg)      theta1   psi1  theta2   psi2")
            for c in ("none", "mtaps"):
                for src in ("paper", "fitted"):
                    v = a[src][c]
                    print(f"  {c:<6} {src:<8} {v['theta1']:7.2f} {v['psi1']:6.2f} {v['theta2']:7.2f} {v['psi2']:6.2f}")
            prof = result.get("stiffness_profile")
            if prof:
                bound = prof["joint_stiffness_lower_bound_95"]
                print("joint stiffness profile (elastic joint, refitted; cost rise over the rigid clamp): " + ", ".join(
                    f"{k:g} N m/rad " + ("failed" if d is None else f"{d:+.2f}")
                    for k, d in zip(prof["joint_stiffness"], prof["delta_cost"])))
                print("  95 % lower bound: " + (prof["bound_note"] if bound is None else f"{bound:g} N m/rad"))
        else:
            for name, chans in result["fit"].items():
                _print_channels("fit", name, chans, result["quality"]["channels"][name])
            for name, chans in result["validation"]["records"].items():
                _print_channels("validate", name, chans)
            for note in result["quality"]["notes"]:
                print(f"note: {note}")
    return _warn(args, quality)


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


def _add_validity_options(sp):
    from ._metrics import MIN_METRIC_RATE_HZ, SAMPLES_PER_FASTEST_PERIOD, SLACK_FRACTION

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
    _add_strict(sp)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mtaps", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("simulate", help="simulate a preset under a sea state and control")
    _add_model_options(sp, control=True)
    sp.add_argument("--duration", type=float, default=120.0, help="s (default 120)")
    sp.add_argument("--save-rate", type=float, default=20.0, help="Hz (default 20)")
    for g in ("K", "B", "Ki", "Ko"):
        sp.add_argument(f"--{g}", type=float, help=f"gain {g} ({PARAMETERS[g].unit})")
    sp.add_argument("--initial-deg", help="theta1=..,psi1=..,theta2=..,psi2=.. (deg)")
    sp.add_argument("--rigid-clamp", action="store_true", help="clamp the SBP rigidly to the ASPD (no joint)")
    sp.add_argument("--paper-safe-force", action="store_true", help="cap operators at 280 N, the paper's figure")
    sp.add_argument("--rtol", type=float, default=1e-6, help="solver's relative tolerance (default 1e-6)")
    sp.add_argument("--atol", type=float, default=1e-8, help="solver's absolute tolerance (default 1e-8)")
    sp.add_argument("--max-steps", type=int, default=100_000, help="solver's step limit (default 100000)")
    _add_validity_options(sp)
    sp.add_argument("--from", dest="from_file", metavar="RESULT.json",
                    help="rerun the run a result records (a --json summary or a --csv sidecar); "
                    "options given beside it override the file's")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--csv", help="write the whole trajectory and a metadata sidecar FILE.json")
    sp.add_argument("--plot", help="write time histories (PNG)")
    sp.add_argument("--force", action="store_true", help="overwrite existing output files")
    sp.set_defaults(func=cmd_simulate)

    bp = sub.add_parser("batch-eval", help="evaluate a grid of gains x seas x masses x controls in one compiled call")
    _add_model_options(bp, control=False, many_seas=True)
    bp.add_argument("--control", default="mtaps", help="comma-separated controls (a none run is always added)")
    for g in ("K", "B", "Ki", "Ko"):
        bp.add_argument(f"--{g}", help=f"comma-separated values of {g} ({PARAMETERS[g].unit})")
    bp.add_argument("--m2", help="comma-separated SBP masses, kg (the tension band scales with m2)")
    bp.add_argument("--duration", type=float, default=60.0, help="s (default 60)")
    bp.add_argument("--initial-deg", help="theta1=..,psi1=..,theta2=..,psi2=.. (deg)")
    bp.add_argument("--rtol", type=float, help="default 1e-6 (1e-4 with --float32)")
    bp.add_argument("--atol", type=float, help="default 1e-8 (1e-6 with --float32)")
    bp.add_argument("--float32", action="store_true", help="float32 state, about twice the throughput (docs/performance.md)")
    _add_validity_options(bp)
    bp.add_argument("--out", help="write OUT.csv and OUT.json")
    bp.add_argument("--json", action="store_true", help="print the JSON table")
    bp.add_argument("--force", action="store_true", help="overwrite existing output files")
    bp.set_defaults(func=cmd_batch_eval)

    pp = sub.add_parser("params", help="list every parameter with value and unit")
    _add_model_options(pp, control=False)
    pp.add_argument("--json", action="store_true")
    pp.set_defaults(func=cmd_params)

    ip = sub.add_parser(
        "identify", help="fit parameters to records (or to the paper's Table 2) with error bars",
        description="Fit the free parameters to one or more records (docs/identification.md).",
    )
    ip.add_argument("records", nargs="*", help="record CSV files, each with a FILE.json sidecar (docs/data.md)")
    ip.add_argument("--free", help="comma-separated free parameters: names of `mtaps params`, NAME@RECORD for "
                    "one record, bias_<channel>, <angle>_0 for initial angles")
    ip.add_argument("--start", action="append", metavar="NAME=VALUE", help="starting values (edge units); repeatable")
    ip.add_argument("--channels", help="comma-separated channels to fit (default: every swing angle and tension present)")
    ip.add_argument("--duration", type=float, help="fit only each record's first DURATION s")
    ip.add_argument("--validate", action="append", metavar="RECORD",
                    help="a record left out of the fit, predicted with the fitted shared parameters and "
                    "reported per channel; repeatable")
    ip.add_argument("--table2", action="store_true", help="fit the paper's Table 2 amplitudes instead of records")
    ip.add_argument("--sigma-deg", type=float, default=0.1, help="Table 2: stated uncertainty of each amplitude, deg")
    ip.add_argument("--clamp", choices=("rigid", "joint"),
                    help="Table 2: the ASPD-SBP clamp, rigid (Assumption 2; default) or the elastic joint")
    ip.add_argument("--max-steps", type=int, default=50, help="Levenberg-Marquardt steps in the final stage")
    ip.add_argument("--out", help="write the result (JSON)")
    ip.add_argument("--plot", help="write measured against simulated, with residuals (PNG)")
    ip.add_argument("--corr-plot", help="write the estimates' correlation matrix (PNG)")
    ip.add_argument("--json", action="store_true", help="print the result as JSON")
    ip.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    ip.add_argument("--force", action="store_true", help="overwrite existing output files")
    _add_strict(ip)
    ip.set_defaults(func=cmd_identify)

    sf = sub.add_parser("safety", help="operator force limits from Table 1 (Eqs. 29, 31, 32)")
    for name, doc in _SAFETY_OPTIONS.items():
        sf.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, help=doc)
    sf.add_argument("--json", action="store_true")
    sf.set_defaults(func=cmd_safety)
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    # A solver failure raises through a JAX callback, which also logs its traceback;
    # the command reports the failure itself, in one line.
    logging.getLogger("jax._src.callback").setLevel(logging.CRITICAL)
    try:
        if getattr(args, "from_file", None):  # the file's options, then the ones given beside it
            tokens, software = rerun_argv(args.from_file)
            rest = list(argv)
            i = next(k for k, a in enumerate(rest) if a == "--from" or a.startswith("--from="))
            del rest[i:i + (1 if "=" in rest[i] else 2)]
            rest.remove("simulate")
            args = build_parser().parse_args(["simulate", *tokens, *rest])
            from ._io import software as running

            now = running()
            changed = [k for k in ("mtaps_jax", "jax", "diffrax", "git_commit") if software.get(k) != now.get(k)]
            if changed:
                print(f"mtaps: note: {args.from_file} was written by other software ("
                      + ", ".join(f"{k} {software.get(k)} -> {now.get(k)}" for k in changed)
                      + "); the rerun may differ", file=sys.stderr)
        args.argv = argv
        return args.func(args)
    except ParameterError as err:
        print(f"mtaps: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # the solver's own error, raised at run time
        text = str(err)
        if "mtaps_jax:" not in text:
            raise
        print(f"mtaps: error: {text[text.index('mtaps_jax:'):].splitlines()[0]}", file=sys.stderr)
        return EXIT_SOLVE_FAILED


if __name__ == "__main__":
    sys.exit(main())
