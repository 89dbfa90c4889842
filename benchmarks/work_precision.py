"""Work against accuracy: the wall time of one 60 s prototype rollout against the
accuracy it achieves, for this project's solvers and tolerances and SciPy's, with the
elastic joint (`BENCH_JOINT`) and with the rigid clamp (the presets' default).

Accuracy is measured against a reference solve (`REFERENCE`: Dopri8 at rtol 1e-12,
atol 1e-14): a run's error is the largest difference of its four angles from the
reference's over all its saved samples (10 Hz, the benchmarks' grid), in degrees; a
run is accurate when that is at most `ACCURACY_DEG`. Every headline figure is then the
fastest accurate setting on each side. The SciPy side integrates the NumPy model
(`numpy_model.py`, the same equations; its rigid clamp on two angles as ours) with
`solve_ivp` and is measured against the same reference.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

import mtaps_jax as m

from . import numpy_model as nm

ACCURACY_DEG = 1e-3
"""A run is accurate when its four angles stay within this of the reference (deg)."""
REFERENCE = m.SolverConfig("dopri8", rtol=1e-12, atol=1e-14, max_steps=400_000)
"""The reference solve: far tighter than any setting measured (its own error is below
1e-9 deg, judged by its change from rtol 1e-11)."""
GRADIENT_RTOL = 1e-3
"""A gradient or Jacobian is accurate within this (relative, 2-norm) of central
differences of the reference solve (docs/performance.md, "Accuracy")."""
RTOLS = (3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
ATOL_RATIO = 1e-2
"""atol = rtol x this (the defaults' 1e-6 and 1e-8 keep the same ratio)."""
SOLVERS = ("tsit5", "dopri5", "dopri8", "ros34pw2", "rodas5p")
SCIPY_METHODS = ("RK45", "DOP853", "LSODA")
SCIPY_SLOW_S = 1.0
"""A SciPy setting whose first solve takes longer is timed once."""


def error_deg(q, ref) -> float:
    """The largest difference of the four angles (the last axis' first four: states or
    angles, one run or a batch) from the reference's, deg."""
    return math.degrees(float(np.max(np.abs(np.asarray(q)[..., :4] - ref))))


def cases(base: m.Params) -> dict[str, m.Params]:
    return {"joint": base, "rigid": dataclasses.replace(base, rigid_clamp=True)}


def measure(base: m.Params, ts, repeats: int, median_time, rtols=RTOLS, scipy_repeats: int = 3) -> dict:
    """Every setting's wall time (median after compilation), steps and error, per case."""
    run = jax.jit(lambda p, s: m.simulate(p, ts, solver=s))
    out = {}
    for case, p in cases(base).items():
        ref_traj = m.simulate(p, ts, solver=REFERENCE)
        ref = np.asarray(ref_traj.q)
        check = m.simulate(p, ts, solver=dataclasses.replace(REFERENCE, rtol=1e-11, atol=1e-13))
        rows = []
        for solver in SOLVERS:
            for rtol in rtols:
                s = m.SolverConfig(solver, rtol=rtol, atol=rtol * ATOL_RATIO)
                traj = run(p, s)
                rows.append({"side": "mtaps_jax", "method": solver, "rtol": rtol,
                             "ms": 1e3 * median_time(lambda: run(p, s), repeats),
                             "steps": int(traj.num_steps), "error_deg": error_deg(traj.q, ref)})
        args = nm.numpy_args(p)
        for method in SCIPY_METHODS:
            for rtol in rtols:
                kw = dict(method=method, rtol=rtol, atol=rtol * ATOL_RATIO, args=args)
                try:
                    res = nm.simulate_scipy(p, np.asarray(ts), **kw)
                except RuntimeError as e:
                    rows.append({"side": "scipy", "method": method, "rtol": rtol, "failed": str(e)})
                    continue
                first = median_time(lambda: nm.simulate_scipy(p, np.asarray(ts), **kw).y, 1, warmup=0)
                reps = 1 if first > SCIPY_SLOW_S else scipy_repeats
                ms = 1e3 * (first if reps == 1 else median_time(lambda: nm.simulate_scipy(p, np.asarray(ts), **kw).y, reps, warmup=0))
                rows.append({"side": "scipy", "method": method, "rtol": rtol, "ms": ms,
                             "rhs_calls": res.nfev, "error_deg": error_deg(res.y, ref)})
        out[case] = {"rows": rows, "reference_steps": int(ref_traj.num_steps),
                     "reference_self_error_deg": error_deg(check.q, ref),
                     "fastest": {side: fastest(rows, side) for side in ("mtaps_jax", "scipy")}}
    return out


def fastest(rows, side) -> dict | None:
    """The fastest accurate row of `side` (None: none met `ACCURACY_DEG`)."""
    ok = [r for r in rows if r["side"] == side and "ms" in r and r["error_deg"] <= ACCURACY_DEG]
    return min(ok, key=lambda r: r["ms"]) if ok else None


def solver_of(row: dict) -> m.SolverConfig:
    """The SolverConfig of one of our rows."""
    return m.SolverConfig(row["method"], rtol=row["rtol"], atol=row["rtol"] * ATOL_RATIO)


def plot_png(wp: dict) -> bytes:
    """Wall time against achieved accuracy, one panel per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtaps_jax.viz.plots import _png

    fig, axes = plt.subplots(1, len(wp), figsize=(11, 4.5), sharey=True)
    for ax, (case, v) in zip(np.atleast_1d(axes), wp.items()):
        for side, style in (("mtaps_jax", "-o"), ("scipy", "--s")):
            for method in dict.fromkeys(r["method"] for r in v["rows"] if r["side"] == side):
                pts = sorted((r["error_deg"], r["ms"]) for r in v["rows"]
                             if r["side"] == side and r["method"] == method and "ms" in r)
                if pts:
                    e, t = zip(*pts)
                    label = method if side == "mtaps_jax" else f"SciPy {method}"
                    ax.loglog(np.maximum(e, 1e-12), t, style, label=label, ms=4)
        ax.axvline(ACCURACY_DEG, color="k", lw=0.8, ls=":")
        ax.set_title({"joint": "elastic joint (5,000 N m/rad)", "rigid": "rigid clamp"}.get(case, case))
        ax.set_xlabel("max angle error against the reference (deg)")
        ax.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("wall time of a 60 s rollout (ms)")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.suptitle("Work against precision: prototype, stewart-table2, MTAPS (exact law); dotted: the accuracy target")
    fig.tight_layout()
    return _png(fig)


def markdown(wp: dict) -> list[str]:
    lines = ["", "## Work against precision (60 s prototype rollout)", "",
             f"Error: the largest difference of the four angles from a reference solve (Dopri8, rtol "
             f"{REFERENCE.rtol:g}, atol {REFERENCE.atol:g}) over the 10 Hz samples; accurate: at most "
             f"{ACCURACY_DEG:g} deg. atol = {ATOL_RATIO:g} x rtol. SciPy integrates the NumPy model with "
             "`solve_ivp`. Plot: [work_precision.png](work_precision.png).", ""]
    for case, v in wp.items():
        lines += [f"### {case}", "",
                  f"Reference: {v['reference_steps']} steps; its own error (against rtol 1e-11) "
                  f"{v['reference_self_error_deg']:.1e} deg.", "",
                  "| side | method | rtol | wall time (ms) | steps or RHS calls | error (deg) | accurate |",
                  "|---|---|---|---|---|---|---|"]
        for r in v["rows"]:
            if "failed" in r:
                lines.append(f"| {r['side']} | {r['method']} | {r['rtol']:g} | failed | | | |")
                continue
            work = r.get("steps", r.get("rhs_calls"))
            lines.append(f"| {r['side']} | {r['method']} | {r['rtol']:g} | {r['ms']:.2f} | {work} | "
                         f"{r['error_deg']:.1e} | {'yes' if r['error_deg'] <= ACCURACY_DEG else 'no'} |")
        f = v["fastest"]
        ours, theirs = f["mtaps_jax"], f["scipy"]
        lines.append("")
        if ours and theirs:
            lines.append(f"Fastest accurate: ours {ours['method']} at rtol {ours['rtol']:g}, {ours['ms']:.2f} ms "
                         f"({ours['error_deg']:.1e} deg); SciPy {theirs['method']} at rtol {theirs['rtol']:g}, "
                         f"{theirs['ms']:.1f} ms ({theirs['error_deg']:.1e} deg): {theirs['ms'] / ours['ms']:.1f}x.")
        lines.append("")
    return lines
