"""`mtaps identify`: fit parameters to records, or to the paper's Table 2, with
error bars, fit quality and validation."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from .._errors import ParameterError
from .._memory import check_memory
from ..analysis.batch import TRAJECTORY_FLOATS
from ..analysis.files import atomic_write, provenance
from ..identification.experiments import experiment
from ..identification.identify import (
    DEFAULT_STARTS,
    HORIZONS_S,
    KEEP_STARTS,
    MAX_STARTS,
    SCATTER_SEED,
    identify,
)
from ..identification.quality import chi2_range
from ..paper.table2 import TABLE2_FREE, fit_table2
from ..viz.plots import correlation_png, fit_png
from ._common import (
    add_quiet,
    add_strict,
    dumps,
    enable_compilation_cache,
    parse_assignments,
    parse_list,
    progress_bar,
    real,
    status,
    warn,
)
from ._outputs import STDOUT, Output, check_outputs

TABLE2_SIGMA_DEG = 0.1
"""deg, the default stated uncertainty of each Table 2 amplitude (the paper gives two
decimals)."""

def _start_values(text_items) -> dict:
    return dict(parse_assignments(text_items or [], "--start"))


def _quality_warnings(result) -> list[str]:
    """The warnings that say a record fit does not fit (`quality`, `validation`): the
    ones `--strict` turns into exit status 4."""
    return list((result.get("quality") or {}).get("warnings", [])) + list(
        (result.get("validation") or {}).get("warnings", []))


def _print_chi2(result):
    chi2, dof = result["residual_variance"], result["dof"]
    if chi2 is None:
        print(f"reduced chi-square: n/a ({dof} degrees of freedom)")
        return
    expected = chi2_range(dof)
    assert expected is not None  # a residual variance has degrees of freedom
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


def _print_starts(result):
    """The data's start, the multi-start's outcome and the profiles, one line each."""
    data = result.get("start_from_data") or {}
    if data.get("parameters"):
        print("start from the records' spectra: " + ", ".join(
            f"{n} {v['value']:.4g} {v['unit']}" + ("" if v["used"] else " (--start given instead)")
            for n, v in data["parameters"].items()))
    st = result.get("starts") or {}
    if st.get("count", 1) > 1:
        print(f"multi-start: {st['count']} starts, {st['kept']} went on to the full records, "
              f"{st['reached_best']} of them to the lowest cost")
    opt = result.get("optimizer", {})
    if opt.get("horizons_s"):
        print(f"windows ({opt.get('horizons_from')}): " + ", ".join(f"{h:.3g}" for h in opt["horizons_s"])
              + " s, then the full records")
    for name, prof in (result.get("profile") or {}).items():
        bound = lambda b: "unbounded" if b is None else f"{b:.5g}"  # noqa: E731
        gn = result["estimates"][name]["ci95"]
        gn_text = "n/a" if gn is None else f"[{bound(gn[0])}, {bound(gn[1])}]"
        print(f"profile {name}: 95 % interval [{bound(prof['ci95'][0])}, {bound(prof['ci95'][1])}] {prof['unit']} "
              f"(Gauss-Newton {gn_text})")


def _print_initial(result):
    """Each record's initial state: value, standard error and how it was set, one line
    per record."""
    for name, rows in (result.get("initial_state") or {}).items():
        parts = []
        for key, row in rows.items():
            se = "" if row["se"] is None else f" +- {row['se']:.2g}"
            parts.append(f"{key} {row['value']:.4g}{se} {row['unit']} ({row['source']})")
        print(f"initial state {name}: " + ", ".join(parts))


def _check(args) -> None:
    """identify's options checked together, before any record is read or compiled:
    combinations that conflict or do nothing, and values out of range."""
    if args.max_iterations < 1:
        raise ParameterError(f"--max-iterations (optimiser steps) must be >= 1, got {args.max_iterations}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ParameterError(f"--duration must be a finite number of s > 0, got {args.duration:g}")
    if not (math.isfinite(args.sigma_deg) and args.sigma_deg > 0):
        raise ParameterError(f"--sigma-deg must be a finite number of deg > 0, got {args.sigma_deg:g}")
    if not 1 <= args.starts <= MAX_STARTS:
        raise ParameterError(f"--starts must be a whole number from 1 (the start alone) to {MAX_STARTS}, got "
                             f"{args.starts} (the starts are solved together; default {DEFAULT_STARTS})")
    if args.seed < 0:
        raise ParameterError(f"--seed must be a whole number >= 0, got {args.seed}")
    if args.starts == 1 and args.seed != SCATTER_SEED:
        raise ParameterError("--seed draws the multi-start's scatter, and --starts 1 has none; give --starts N > 1 "
                             "or drop --seed")
    if args.table2:
        if args.records:
            raise ParameterError("--table2 fits the paper's Table 2; give no record files with it")
        for option, given in (("--validate", args.validate), ("--plot", args.plot), ("--channels", args.channels),
                              ("--duration", args.duration is not None), ("--starts", args.starts != DEFAULT_STARTS),
                              ("--seed", args.seed != SCATTER_SEED), ("--no-data-start", args.no_data_start),
                              ("--fix-initial-rates", args.fix_initial_rates),
                              ("--fixed-windows", args.fixed_windows), ("--profile", args.profile)):
            if given:
                raise ParameterError(f"--table2 fits no record: {option} does not apply; drop it"
                                     + (" (--corr-plot draws the fit's correlations)" if option == "--plot" else ""))
    else:
        for option, given in (("--clamp", args.clamp), ("--sigma-deg", args.sigma_deg != TABLE2_SIGMA_DEG)):
            if given:
                raise ParameterError(f"{option} is for --table2; a record's clamp and noise come from its metadata "
                                     "(`clamp`, `noise`)")
        if not args.records:
            raise ParameterError("give at least one record (CSV with a .json sidecar), or --table2")
        if not args.free:
            raise ParameterError("name the free parameters, e.g. --free L1,cable_damping,joint_stiffness,K,B")
    outputs = [Output("--out", Path(args.out))] if args.out and args.out != STDOUT else []
    outputs += [Output(o, Path(v), image=True) for o, v in (("--plot", args.plot), ("--corr-plot", args.corr_plot)) if v]
    check_outputs(outputs, force=args.force)


def run(args) -> int:
    _check(args)
    start = _start_values(args.start)
    free = parse_list(args.free, "--free", str, "parameter names")
    channels = parse_list(args.channels, "--channels", str, "channel names")
    progress = FitProgress(args)
    enable_compilation_cache()
    try:
        if args.table2:
            result = fit_table2(free=",".join(free or TABLE2_FREE), clamp=args.clamp or "rigid", start=start,
                                sigma_deg=args.sigma_deg, max_steps=args.max_iterations, progress=progress.stream)
            fit = None
        else:
            exps = [experiment(r, channels=channels, duration=args.duration) for r in args.records]
            vexps = [experiment(r, channels=channels, duration=args.duration) for r in args.validate or ()]
            samples = sum(int(e.ts.size) for e in exps)
            check_memory(args.starts * samples * (1 + len(free or ())) * TRAJECTORY_FLOATS * 8,
                         f"identify's {args.starts} start(s) over {len(exps)} record(s) of {samples:,} samples in "
                         f"all, with {len(free or ())} free parameters",
                         "give fewer --starts, a shorter --duration (each record's first part) or fewer --free "
                         "parameters")
            fit = identify(exps, free, start=start, max_steps=args.max_iterations, validate=vexps,
                           starts=args.starts, seed=args.seed, start_from_data=not args.no_data_start,
                           fix_initial_rates=args.fix_initial_rates,
                           horizons=HORIZONS_S if args.fixed_windows else None, profile=tuple(args.profile or ()),
                           progress=progress.stream)
            result = fit.result
    finally:
        progress.close()
    result["provenance"] = provenance(args.argv)
    if args.out == STDOUT:
        print(dumps(result))
    elif args.out:
        atomic_write(args.out, dumps(result) + "\n", force=args.force)
    if args.plot:
        atomic_write(args.plot, fit_png(fit), force=args.force)
    if args.corr_plot:
        atomic_write(args.corr_plot, correlation_png(result), force=args.force)
    written = ([args.out] if args.out and args.out != STDOUT else []) + [f for f in (args.plot, args.corr_plot) if f]
    if written:
        status(args, f"wrote {', '.join(written)}")
    quality = _quality_warnings(result)
    if args.json and args.out != STDOUT:
        print(dumps(result))
    elif args.out != STDOUT:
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
            _print_starts(result)
            _print_initial(result)
            for name, chans in result["fit"].items():
                _print_channels("fit", name, chans, result["quality"]["channels"][name])
            for name, chans in result["validation"]["records"].items():
                _print_channels("validate", name, chans)
            for note in result["quality"]["notes"]:
                print(f"note: {note}")
    return warn(args, quality)


def _add_record_options(ip):
    ip.add_argument("records", nargs="*", help="record CSV files, each with a FILE.json sidecar (docs/data.md)")
    ip.add_argument("--free", help="comma-separated free parameters: names of `mtaps params`, NAME@RECORD for "
                    "one record, bias_<channel>, <angle>_0 for initial angles (deg), <angle>_dot_0 for initial rates (deg/s) "
                    "(default with --table2: its five)")
    ip.add_argument("--start", action="append", metavar="NAME=VALUE",
                    help="starting values, in the units of `mtaps params` (deg for angles); repeatable "
                    "(default: the record's values)")
    ip.add_argument("--channels", help="comma-separated channels to fit (default: every swing angle and tension present)")
    ip.add_argument("--duration", type=real, help="fit only each record's first DURATION s (default: all of it)")
    ip.add_argument("--validate", action="append", metavar="RECORD",
                    help="a record left out of the fit, predicted with the fitted shared parameters and "
                    "reported per channel; repeatable (default: none)")


def _add_table2_options(ip):
    ip.add_argument("--table2", action="store_true",
                    help="fit the paper's Table 2 amplitudes instead of records (default: fit records)")
    ip.add_argument("--sigma-deg", type=real, default=TABLE2_SIGMA_DEG,
                    help=f"Table 2: stated uncertainty of each amplitude, deg (default {TABLE2_SIGMA_DEG:g})")
    ip.add_argument("--clamp", choices=("rigid", "joint"),
                    help="Table 2: the ASPD-SBP clamp, rigid (Assumption 2) or the elastic joint (default rigid)")


def _add_optimiser_options(ip):
    ip.add_argument("--max-iterations", "--max-steps", dest="max_iterations", type=int, default=50, metavar="N",
                    help="optimiser (Levenberg-Marquardt) iterations at most in the final stage, iterations "
                    "(default 50; --max-steps is the former spelling)")
    ip.add_argument("--starts", type=int, default=DEFAULT_STARTS, metavar="N",
                    help=f"records only: starting points of the multi-start, run as one batch through the first "
                    f"windows; the best {KEEP_STARTS} go on, at most {MAX_STARTS} (default {DEFAULT_STARTS}; 1: the start alone)")
    ip.add_argument("--seed", type=int, default=SCATTER_SEED,
                    help=f"records only: seed of the multi-start's scatter (default {SCATTER_SEED})")
    ip.add_argument("--fix-initial-rates", action="store_true",
                    help="records only: hold the initial rates of records whose initial angles are free at the first window's "
                    "estimate (default: free them with the angles, <angle>_dot_0@RECORD in deg/s)")
    ip.add_argument("--no-data-start", action="store_true",
                    help="records only: do not start the frequency-setting parameters from the records' spectra "
                    "(default: do; an explicit --start wins either way)")
    ip.add_argument("--fixed-windows", action="store_true",
                    help="records only: the fixed windows 2.5, 5, 10, 20, 40 s instead of windows from the "
                    "model's fastest mode (default: from the model)")
    ip.add_argument("--profile", action="append", metavar="NAME",
                    help="records only: the profile-likelihood interval of free parameter NAME, its others "
                    "refitted at each value; repeatable (default: none)")


def _add_output_options(ip):
    ip.add_argument("--out", help="write the result, JSON; - prints it on standard output (default: none)")
    ip.add_argument("--plot", help="write measured against simulated, with residuals, a .png image (default: none)")
    ip.add_argument("--corr-plot", help="write the estimates' correlation matrix, a .png image (default: none)")
    ip.add_argument("--json", action="store_true", help="print the result as JSON (default: a text report)")
    ip.add_argument("--force", action="store_true", help="overwrite existing output files (default: keep them)")
    add_quiet(ip)
    add_strict(ip)


OPTION_GROUPS = (_add_record_options, _add_table2_options, _add_optimiser_options, _add_output_options)
"""identify's options, one function per concern: a new option joins its group (or a
new group joins this tuple) and `_check` checks it with the others."""


def add_parser(sub):
    ip = sub.add_parser(
        "identify", help="fit parameters to records (or to the paper's Table 2) with error bars",
        description="Fit the free parameters to one or more records (docs/identification.md).",
    )
    for group in OPTION_GROUPS:
        group(ip)
    ip.set_defaults(func=run)
    return ip


class FitProgress:
    """What a fit says while it runs, on stderr: the optimiser's line per iteration, or
    on a terminal (or `MTAPS_PROGRESS=1`) a progress bar that counts iterations and
    names the stage and cost; nothing under `--quiet`."""

    def __init__(self, args):
        self.bar = None
        self.stream = None if args.quiet else sys.stderr
        if self.stream is not None:
            bar = progress_bar(args, None, "fit", unit="iteration")
            if not bar.disable:
                self.bar, self.stream = bar, self

    def write(self, text):
        assert self.bar is not None  # the stream is this object only with a bar
        line = text.strip()
        if not line:
            return
        if line.startswith("stage "):
            words = line.split()
            self.bar.set_description(f"mtaps: fit stage {words[1]}")
            self.bar.set_postfix_str(f"cost {words[5]}")
            self.bar.update(1)
        else:
            self.bar.write(line, file=sys.stderr)

    def flush(self):
        pass

    def close(self):
        if self.bar is not None:
            self.bar.close()
