"""`mtaps identify`: fit parameters to records, or to the paper's Table 2, with
error bars, fit quality and validation."""

from __future__ import annotations

import sys
from pathlib import Path

from .._params import ParameterError
from ._common import add_strict, dumps, enable_compilation_cache, parse_assignments, warn

def _start_values(text_items) -> dict:
    return dict(parse_assignments(text_items or [], "--start"))


def _quality_warnings(result) -> list[str]:
    """The warnings that say a record fit does not fit (`quality`, `validation`): the
    ones `--strict` turns into exit status 4."""
    return list((result.get("quality") or {}).get("warnings", [])) + list(
        (result.get("validation") or {}).get("warnings", []))


def _print_chi2(result):
    from .._quality import chi2_range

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


def run(args) -> int:
    from .._io import atomic_write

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
    enable_compilation_cache()
    if args.table2:
        from .._table2 import TABLE2_FREE, fit_table2

        if args.records:
            raise ParameterError("--table2 fits the paper's Table 2; give no record files with it")
        free = args.free or ",".join(TABLE2_FREE)
        result = fit_table2(free=free, clamp=args.clamp or "rigid", start=start, sigma_deg=args.sigma_deg,
                            max_steps=args.max_steps, progress=progress)
        fit = None
    else:
        from .._identify import experiment, identify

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
    from .._io import provenance

    result["provenance"] = provenance(args.argv)
    if args.out:
        atomic_write(args.out, dumps(result) + "\n", force=args.force)
    if args.plot:
        from .._plot import fit_png

        atomic_write(args.plot, fit_png(fit), force=args.force)
    if args.corr_plot:
        from .._plot import correlation_png

        atomic_write(args.corr_plot, correlation_png(result), force=args.force)
    quality = _quality_warnings(result)
    if args.json:
        print(dumps(result))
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
    return warn(args, quality)


def add_parser(sub):
    """identify's options, one group of `add_argument` calls per concern (records,
    Table 2, optimiser, outputs), so that an option joins its group."""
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
    add_strict(ip)
    ip.set_defaults(func=run)
    return ip

