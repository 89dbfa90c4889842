"""`mtaps simulate`: one run (and its uncontrolled reference) with metrics, a text or
JSON summary, a trajectory CSV with its sidecar, a plot; `--from` reruns a result."""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._memory import check_memory
from .._xla import jit
from ..analysis import metrics as _metrics
from ..analysis.batch import TRAJECTORY_FLOATS
from ..analysis.files import atomic_write, provenance, trajectory_metadata, write_trajectory
from ..analysis.files import software as running
from ..analysis.metrics import run_metrics
from ..model.params import PARAMETERS
from ..model.presets import initial_sway_deg, with_control
from ..model.simulate import SolverConfig, check_status, merge_times, save_times, simulate
from ..sea.states import ENSEMBLE_SEEDS, REALISATION_SCATTER, Irregular, sea_warnings, table_bytes
from ..viz.plots import time_histories_png
from ._common import (
    INITIAL_NAMES,
    add_model_options,
    add_quiet,
    add_solver_options,
    add_validity_options,
    bent_start_warning,
    build_params,
    check_conflicts,
    check_initial,
    check_validity_options,
    command_seas,
    dumps,
    early_warnings,
    enable_compilation_cache,
    metric_grid,
    parse_initial_deg,
    plausibility,
    real,
    reference_params,
    solver_config,
    status,
    warn,
)
from ._outputs import Output, check_outputs, sidecar


@functools.cache
def _batch_simulate():
    """`simulate` over a batch of parameters on the merged grid of the user's save
    times and the metrics' (`merge_times`: one solve, one evaluation of the model per
    sample), with the metrics computed in the same compiled call."""

    def one(p, ts, save_idx, metric_idx, y0, solver, slack_fraction):
        traj = simulate(p, ts, y0, solver=solver, throw=False)  # the caller checks the status
        fine = traj.at(metric_idx)
        return traj.at(save_idx), fine, run_metrics(p, fine, y0, slack_fraction=slack_fraction)

    return jit(jax.vmap(one, in_axes=(0, None, None, None, 0, None, None)))



def _rerun_options(args) -> dict:
    """simulate's options as data, for a result's provenance and `--from`."""
    return {
        "command": "simulate",
        "preset": args.preset, "sea": None if args.sea_record else args.sea, "sea_record": args.sea_record,
        "control": args.control, "set": list(args.set or []),
        **{g: getattr(args, g) for g in ("K", "B", "Ki", "Ko") if getattr(args, g) is not None},
        "initial_deg": args.initial_deg or "",
        "duration": args.duration, "save_rate": args.save_rate, "metric_rate": args.metric_rate,
        "solver": args.solver, "rtol": args.rtol, "atol": args.atol, "max_steps": args.max_steps,
        "clamp": args.clamp, "paper_safe_force": bool(args.paper_safe_force),
        "slack_fraction": args.slack_fraction,
    }


RERUN_KEYS = ("preset", "sea", "sea_record", "control", "set", "K", "B", "Ki", "Ko", "initial_deg", "duration", "save_rate",
              "metric_rate", "solver", "rtol", "atol", "max_steps", "clamp", "rigid_clamp", "paper_safe_force",
              "slack_fraction")
"""The options a result records for `--from`; `rigid_clamp` (true) is how results before `--clamp` recorded
`--clamp rigid`."""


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
    assert isinstance(prov, dict)  # rerun is its block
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
    software = prov.get("software")
    return tokens, software if isinstance(software, dict) else {}


def _named(args) -> set[str]:
    """The parameter names options give: gains by `--K` etc., and `--set` entries."""
    names = {g for g in ("K", "B", "Ki", "Ko") if getattr(args, g) is not None}
    names |= {part.partition("=")[0].strip() for item in args.set or [] for part in item.split(",")}
    return names | ({"safe_force"} if args.paper_safe_force else set())


def _without_overridden(tokens, beside) -> list[str]:
    """The file's option tokens less the parameters that the options given beside
    `--from` set again (they win; giving both would be a conflict)."""
    again, out, i = _named(beside), [], 0
    set_beside = {part.partition("=")[0].strip() for item in beside.set or [] for part in item.split(",")}
    while i < len(tokens):
        option = tokens[i]
        if option == "--set":
            name = tokens[i + 1].partition("=")[0].strip()
            keep = name not in again
            out += [option, tokens[i + 1]] if keep else []
            i += 2
        elif option in ("--K", "--B", "--Ki", "--Ko"):
            out += [option, tokens[i + 1]] if option[2:] not in again else []
            i += 2
        elif option == "--paper-safe-force":
            out += [option] if "safe_force" not in set_beside else []
            i += 1
        elif option in ("--clamp", "--rigid-clamp"):  # the clamp given beside, either way, wins
            width = 2 if option == "--clamp" else 1
            out += tokens[i : i + width] if beside.clamp is None and "rigid_clamp" not in set_beside else []
            i += width
        else:
            out.append(option)
            i += 1
    return out


def run(args) -> int:

    check_validity_options(args)
    check_conflicts(args, [args.control])
    initial = parse_initial_deg(args.initial_deg)
    sea = command_seas(args)[0]
    params = build_params(args, sea=sea)
    check_initial(initial, params.rigid_clamp)
    reference = reference_params(args, sea=sea)
    y0 = initial_sway_deg(**initial)
    ts = save_times(args.duration, args.save_rate)
    solver = solver_config(args, SolverConfig())
    outputs = [Output("--csv", Path(args.csv)), Output("--csv (sidecar)", sidecar(args.csv))] if args.csv else []
    outputs += [Output("--plot", Path(args.plot), image=True)] if args.plot else []
    check_outputs(outputs, force=args.force)
    early = plausibility(params, reference) + bent_start_warning(initial, params.rigid_clamp) + sea_warnings(sea, args.preset)
    stop = early_warnings(args, early)
    if stop is not None:
        return stop
    args.run_params = (params, reference)
    enable_compilation_cache()
    has_none = args.control != "none"  # the uncontrolled reference of the reductions
    runs = [params, with_control(params, "none")] if has_none else [params]
    y0s = [y0] * len(runs)
    swaying = bool(np.any(np.asarray(y0)))  # an initial sway: the same run from rest too, for its settling
    if swaying:
        runs, y0s = runs + [params], y0s + [jnp.zeros_like(y0)]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runs)
    rate, metric_ts, fastest, notes = metric_grid(args, batch)
    if isinstance(sea, Irregular):
        notes = [*notes, f"{sea.label} is one realisation (seed {sea.seed}): at 20 min its RMS and significant "
                 f"amplitudes scatter by {REALISATION_SCATTER} between seeds; `mtaps batch-eval` averages "
                 f"{ENSEMBLE_SEEDS} seeds with 95 % intervals (docs/seas.md)"]
    merged, (save_idx, metric_idx) = merge_times(ts, metric_ts)
    n_saved = int(merged.shape[0] + ts.shape[0] + metric_ts.shape[0])  # the merged solve, then its two picks
    check_memory(len(runs) * n_saved * TRAJECTORY_FLOATS * 8 + (2 + len(runs)) * table_bytes([sea], args.duration),
                 f"simulate's {len(runs)} run(s) of {args.duration:g} s ({int(merged.shape[0]):,} samples each: "
                 f"the saves at {args.save_rate:g} Hz and the metrics' at {rate:.3g} Hz)",
                 "give a shorter --duration, a lower --save-rate or a lower --metric-rate")
    status(args, f"compiling and solving {len(runs)} run(s) of {args.duration:g} s ({args.control}"
           + (", its uncontrolled reference" if has_none else "")
           + (", the same from rest" if swaying else "") + ")")
    saved, fine, metrics = jax.block_until_ready(
        _batch_simulate()(batch, merged, save_idx, metric_idx, jnp.stack(y0s), solver, jnp.asarray(args.slack_fraction))
    )
    check_status(saved.status)
    pick = lambda tree, i: jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tree)  # noqa: E731
    traj, none_traj = pick(saved, 0), pick(saved, 1) if has_none else None
    summary = _metrics.summary(
        params, pick(fine, 0), pick(fine, 1) if has_none else None, y0, slack_fraction=args.slack_fraction,
        metrics=pick(metrics, 0), none_metrics=pick(metrics, 1) if has_none else None,
        rest_traj=pick(fine, len(runs) - 1) if swaying else None,
    )
    warnings = early + summary["validity"]["warnings"]
    summary["validity"]["warnings"] = warnings
    summary["validity"]["notes"] = notes
    prov = provenance(args.argv, params=params, reference=reference, rerun=_rerun_options(args))
    result = {"schema_version": 1, "preset": args.preset, "sea": sea.label, "control": args.control}
    result.update(
        duration_s=args.duration,
        initial_state_deg={k: initial.get(k, 0.0) for k in INITIAL_NAMES},
        amplitude_definition=_metrics.AMPLITUDE_DEFINITION,
        sampling={"save_rate_Hz": args.save_rate, "metric_rate_Hz": rate, "fastest_mode_Hz": fastest},
        solver={"name": solver.solver, "rtol": args.rtol, "atol": args.atol, "max_steps": args.max_steps,
                "steps": int(traj.num_steps)},
    )
    result.update(summary)
    result["provenance"] = prov
    if args.csv:
        meta = trajectory_metadata(
            params, preset=args.preset, sea=sea.label, control=args.control, y0=y0,
            solver=solver, save_rate=args.save_rate, provenance=prov,
        )
        write_trajectory(args.csv, traj, meta, force=args.force)
    if args.plot:
        named = {args.control: traj} if none_traj is None else {"none": none_traj, args.control: traj}
        title = f"{args.preset}, sea {sea.label}"
        atomic_write(args.plot, time_histories_png(named, title), force=args.force)
    written = ([args.csv, str(sidecar(args.csv))] if args.csv else []) + ([args.plot] if args.plot else [])
    if written:
        status(args, f"wrote {', '.join(written)}")
    if args.json:
        print(dumps(result))
    else:
        _print_summary(result, rigid=bool(params.rigid_clamp))
    return warn(args, warnings, notes, shown=early)


def add_parser(sub):
    sp = sub.add_parser("simulate", help="simulate a preset under a sea state and control")
    add_model_options(sp, control=True)
    sp.add_argument("--duration", type=real, default=120.0, help="simulated time, s (default 120; 1200 for an irregular sea)")
    sp.add_argument("--save-rate", type=real, default=20.0, help="saved samples per second, Hz (default 20)")
    for g in ("K", "B", "Ki", "Ko"):
        sp.add_argument(f"--{g}", type=real, help=f"gain {g}, {PARAMETERS[g].unit} (default: the preset's)")
    sp.add_argument("--initial-deg", help="theta1=..,psi1=..,theta2=..,psi2=.., deg (default: all 0, at rest)")
    sp.add_argument("--clamp", choices=("rigid", "joint"),
                    help="the ASPD-SBP coupling: rigid (Assumption 2) or the elastic joint with the preset's "
                    "joint_stiffness and joint_damping (default: the preset's, rigid; docs/presets.md)")
    sp.add_argument("--rigid-clamp", dest="clamp", action="store_const", const="rigid",
                    help="the former spelling of --clamp rigid (default: the preset's clamp)")
    sp.add_argument("--paper-safe-force", action="store_true",
                    help="cap operators at 280 N, the paper's figure (default: 239 N from Table 1)")
    add_solver_options(sp)
    add_validity_options(sp)
    sp.add_argument("--from", dest="from_file", metavar="RESULT.json",
                    help="rerun the run a result records (a --json summary or a --csv sidecar); "
                    "options given beside it override the file's (default: none)")
    sp.add_argument("--json", action="store_true", help="print one JSON object (default: a text summary)")
    sp.add_argument("--csv", help="write the whole trajectory and its metadata sidecar FILE.json (default: none)")
    sp.add_argument("--plot", help="write time histories, a .png image (default: none)")
    sp.add_argument("--force", action="store_true", help="overwrite existing output files (default: keep them)")
    add_quiet(sp)
    sp.set_defaults(func=run)
    return sp


def expand_from(argv, args, parse):
    """`--from RESULT.json`: the file's options, then the ones given beside it, parsed
    again by `parse`; a note when other software wrote the file."""
    path = args.from_file
    tokens, software = rerun_argv(path)
    rest = list(argv)
    i = next(k for k, a in enumerate(rest) if a == "--from" or a.startswith("--from="))
    del rest[i:i + (1 if "=" in rest[i] else 2)]
    rest.remove("simulate")
    args = parse(["simulate", *_without_overridden(tokens, parse(["simulate", *rest])), *rest])
    now = running()
    changed = [k for k in ("mtaps_jax", "jax", "diffrax", "git_commit") if software.get(k) != now.get(k)]
    if changed and software:
        print(f"mtaps: note: {path} was written by other software ("
              + ", ".join(f"{k} {software.get(k)} -> {now.get(k)}" for k in changed)
              + "); the rerun may differ", file=sys.stderr)
    return args


SUMMARY_TERMS = "docs/cli.md, \"The text summary\""
"""Where the text summary's terms are explained, named on its last line."""


def _print_summary(r, rigid: bool):
    """The text summary of a result (`--json` prints it whole): each term named with
    its unit, the angles and lines said once, the rigid clamp's identical rows noted,
    an irregular sea's significant amplitudes beside the amplitudes; the terms are
    tabulated in `SUMMARY_TERMS`."""
    init = r["initial_state_deg"]
    start = "from rest" if not any(init.values()) else "from " + ", ".join(f"{k} {v:g}" for k, v in init.items()) + " deg"
    print(f"{r['preset']} under {r['sea']}, control {r['control']}: {r['duration_s']:g} s {start}")
    print("  angles (crane frame): theta1, psi1 the hoist cable's (the ASPD's) swing in the boom's vertical plane "
          "(+ toward the boom's tip) and across it (+ toward -y2); theta2, psi2 the SBP's")
    if rigid:
        print("  rigid clamp (the presets' default): the SBP moves with the ASPD, so theta2 = theta1 and psi2 = psi1, "
              "and their rows agree (--clamp joint for the elastic joint)")
    t0 = 2.0 * r["duration_s"] / 3.0
    print(f"  amplitude: {r['amplitude_definition']} ({t0:.4g} to {r['duration_s']:g} s); reduction: "
          "100 (1 - amplitude / the same run's without control)")
    amp = r["amplitude_deg"]
    red = r.get("reduction_pct")
    for k, v in amp.items():
        extra = f"  reduction {red[k]:6.1f} %" if red and red[k] is not None else ""
        print(f"  amplitude {k:7s} {v:8.3f} deg{extra}")
    if red and red["mean"] is not None:
        print(f"  mean reduction {red['mean']:.1f} %")
    if "significant_amplitude_deg" in r:  # an irregular sea
        sig, rms, peak = r["significant_amplitude_deg"], r["rms_deg"], r["most_probable_max_deg"]
        red_sig = r.get("reduction_significant_pct")
        hours = r["exposure_s"] / 3600.0
        print(f"  irregular sea: significant amplitude 2 x RMS about the mean over the last third; most probable "
              f"max: the most probable largest |angle| in {hours:g} h")
        for k, v in sig.items():
            extra = f"  reduction {red_sig[k]:6.1f} %" if red_sig and red_sig[k] is not None else ""
            print(f"  significant {k:7s} {v:8.3f} deg (RMS {rms[k]:.3f} deg){extra}  most probable max "
                  f"{peak[k]:.3f} deg")
        if red_sig and red_sig["mean"] is not None:
            print(f"  mean significant reduction {red_sig['mean']:.1f} %")
    st = r["settling_time_s"]
    status = r["settling_status"]
    print(f"  settling: {f'{st:.2f} s' if st is not None else status}")
    tt = r["transient_settling_s"]
    print(f"  transient settling (within {r['transient_band_deg']:g} deg of the run from rest): "
          f"{f'{tt:.2f} s' if tt is not None else r['transient_status']}")
    print(f"  projected area (the horizontal path's convex hull over the last third): ASPD "
          f"{r['projected_area_m2']['aspd']:.3e} m^2, SBP's lower tip {r['projected_area_m2']['sbp']:.3e} m^2")
    lo, hi = r["tension_band_N"][0]
    band = (f"band {lo:.1f} to {hi:.1f} N" if all(b == [lo, hi] for b in r["tension_band_N"])
            else "bands " + ", ".join(f"{a:.1f} to {b:.1f}" for a, b in r["tension_band_N"]) + " N")
    print("  peak tension of the taglines F (front arm), N, S (side arms), K (boom): "
          + ", ".join(f"{v:.1f}" for v in r["peak_tension_N"]) + f" N; {band}")
    print(f"  saturation (share of the time a command left its band or the safe force): tension "
          f"{r['saturation_pct']['tension']:.1f} %, operator {r['saturation_pct']['operator']:.1f} %")
    v = r["validity"]
    print(
        f"  hoist cable: min {v['min_cable_tension_N']:.1f} N, {100 * v['min_cable_tension_ratio']:.0f} % of the static "
        f"{v['static_cable_tension_N']:.1f} N; below {100 * v['slack_fraction']:g} % (slack) {v['slack_time_pct']:.2f} % of the time"
    )
    n = len(v["warnings"])
    print(f"  validity: {'ok' if v['valid'] and not n else f'{n} warning(s), on stderr'}")
    print(f"  terms: {SUMMARY_TERMS}; every value: --json")
