"""The batch engine (`mtaps_jax.analysis.engine`): independent solves (`"map"`, a
`lax.map` on each device inside a `shard_map`) against one vectorised solve
(`"vmap"`), side by side in one process per device count, on the benchmarks' varied
prototype batch (`varied_batch`: gains, sea phases and controls varying across the
batch), rigid clamp and elastic joint, 60 s runs, float64, Tsit5 at rtol 1e-6 (the
default `SolverConfig`):

- solve: the batch's trajectories at 10 Hz (`simulate` on the engine), simulated
  seconds per wall second;
- evaluate_batch: the package's batch evaluation, the metrics on their own grid
  (199 Hz with the joint, 40 Hz rigid), as `mtaps batch-eval` runs it, at the same
  rtol 1e-6 (batch-eval's own default, rtol 3e-6, is measured in `python -m
  benchmarks --only batch-eval`);
- accuracy: the worst angle error, deg, of 64 lanes spread across the batch against
  the same lanes solved at rtol 1e-10.

    python -m benchmarks.engine [--solve-runs 1024] [--eval-runs 256] [--repeats 3] [--out benchmarks/engine.json]
    python -m benchmarks.engine --tuner --devices 2   # the tuner's calls on each engine
    python -m benchmarks.engine --breakdown --devices 2 --eval-runs 128   # where evaluate_batch's time goes

`--tuner`: the default tune's full-scale ss3 MTAPS row (128 runs of 60 s) on each
engine: a refinement step, the robust values of 8 gain sets, the screen (257 sets on
4 members) and a verification.

Medians of `--repeats` calls after one warm-up call (compilation excluded); each
device count runs in a fresh process (`--xla_force_host_platform_device_count`, set
before JAX starts). Prints a Markdown table; docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

from mtaps_jax._xla import cpu_cores
from mtaps_jax.analysis.files import atomic_write

HERE = Path(__file__).resolve().parent
DURATION = 60.0
SAVE_HZ = 10.0
LANES = 64
"""Lanes of the accuracy check, spread evenly across the batch."""
REFERENCE = {"rtol": 1e-10, "atol": 1e-12}
ENGINES = ("map", "vmap")
CLAMPS = ("rigid", "joint")


def _child(args) -> dict:
    import dataclasses

    import jax
    import numpy as np

    import mtaps_jax as m
    from mtaps_jax.analysis import batch as _batch
    from mtaps_jax.analysis import metrics as _metrics
    from mtaps_jax.analysis.engine import batch_apply

    from .__main__ import median_time, varied_batch

    out = {"devices": len(jax.devices()), "results": {}}
    ts = m.save_times(DURATION, SAVE_HZ)
    solver = m.SolverConfig()
    for clamp in CLAMPS:
        rigid = clamp == "rigid"
        batch = varied_batch(args.solve_runs, seed=0, rigid=rigid)
        lanes = np.unique(np.linspace(0, args.solve_runs - 1, LANES).round().astype(int))
        sub = jax.tree_util.tree_map(lambda x: x[lanes], batch)
        tight = dataclasses.replace(solver, **REFERENCE)
        ref = jax.jit(lambda b: jax.lax.map(lambda p: m.simulate(p, ts, solver=tight).q, b))(sub)
        small = jax.tree_util.tree_map(lambda x: x[:args.eval_runs], batch)
        rate = _metrics.metric_rate(small)[0]
        mts = _metrics.metric_times(DURATION, rate)
        res = {"metric_rate_Hz": rate}
        for engine in ENGINES:
            solve = jax.jit(lambda b, e=engine: batch_apply(lambda p: m.simulate(p, ts, solver=solver, throw=False).q, b,
                                                            engine=e))
            t = median_time(lambda: solve(batch), args.repeats, warmup=1)
            q = np.asarray(solve(batch))[lanes]
            err = float(np.degrees(np.max(np.abs(q - np.asarray(ref)))))
            te = median_time(lambda e=engine: _batch.evaluate_batch(small, mts, solver=solver, engine=e)["status"],
                             args.repeats, warmup=1)
            res[engine] = {
                "solve_s": t, "solve_sim_s_per_s": args.solve_runs * DURATION / t,
                "evaluate_batch_s": te, "evaluate_batch_sim_s_per_s": args.eval_runs * DURATION / te,
                "worst_error_deg": err,
            }
        res["map_speedup"] = {k: res["vmap"][f"{k}_s"] / res["map"][f"{k}_s"] for k in ("solve", "evaluate_batch")}
        out["results"][clamp] = res
    return out


def _breakdown_child(args) -> dict:
    """Where `evaluate_batch`'s time goes on independent solves (`"map"`), side by side
    in one process: `--eval-runs` runs of the varied batch, the metrics' grid, rtol
    1e-6: the solve alone (saved at its two ends), the solve saved on the grid (the
    angles only: the forces' evaluation is dead code), and the whole `run_metrics`
    with the samples' forces evaluated vectorised or in a loop (`simulate`'s
    `sample_loop`)."""
    import jax
    import jax.numpy as jnp

    import mtaps_jax as m
    from mtaps_jax.analysis import batch as _batch
    from mtaps_jax.analysis import metrics as _metrics
    from mtaps_jax.analysis.engine import batch_apply

    from .__main__ import median_time, varied_batch

    solver = m.SolverConfig()
    out = {"devices": len(jax.devices()), "results": {}}
    for clamp in CLAMPS:
        batch = varied_batch(args.eval_runs, seed=0, rigid=clamp == "rigid")
        rate = _metrics.metric_rate(batch)[0]
        ts = _metrics.metric_times(DURATION, rate)
        ends = ts[jnp.array([0, -1])]
        y0 = jnp.zeros(8)
        calls = {
            "solve": lambda p: m.simulate(p, ends, solver=solver, throw=False).q,
            "solve on the grid": lambda p: m.simulate(p, ts, solver=solver, throw=False).q,
            "metrics, vectorised": lambda p: _batch.run_metrics(p, ts, y0, solver, sample_loop=False),
            "metrics, loop": lambda p: _batch.run_metrics(p, ts, y0, solver, sample_loop=True),
        }
        res = {"metric_rate_Hz": rate, "samples": int(ts.shape[0])}
        for name, f in calls.items():
            g = jax.jit(lambda b, f=f: batch_apply(f, b, engine="map"))
            t = median_time(lambda: g(batch), args.repeats, warmup=1)
            res[name] = {"s": t, "sim_s_per_s": args.eval_runs * DURATION / t}
        res["rhs"] = ns_per_rhs(batch, ends, solver, "map", args.repeats, batch_s=res["solve"]["s"])
        out["results"][clamp] = res
    return out


TUNER_GAINS = {"K": 823851.0, "B": 1666608.0}
"""The full-scale ss3 MTAPS row's tuned gains (benchmarks/cores.py's)."""


def _tuner_child(args) -> dict:
    """The default tune's full-scale ss3 MTAPS row (64 members, both scenarios: 128
    runs of 60 s) on each engine: a refinement step (values and forward-mode Jacobian
    in K and B), the exact robust values of 8 gain sets, the screen (257 sets, 4
    members each, both scenarios: 2,056 runs) and a verification (256 members, 120
    s); first calls (compilation included) and medians after."""
    import dataclasses
    import statistics
    import time

    import jax
    import numpy as np

    from mtaps_jax import tuning as T

    def timed(fn, repeats):
        t0 = time.perf_counter()
        first = fn()
        first_s = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            walls.append(time.perf_counter() - t0)
        return {"first_s": first_s, "wall_s": statistics.median(walls) if walls else None}, first

    out = {"devices": len(jax.devices())}
    values = {}
    for engine in ENGINES:
        base = T.Problem()
        problem = dataclasses.replace(base, search=dataclasses.replace(base.search, engine=engine))
        tuner = T.Tuner(problem, "ss3", "mtaps", {})
        x = tuner.x_of(TUNER_GAINS)
        xs = np.stack([x + 0.05 * k for k in range(8)])
        res = {}
        res["refinement step"], (v, _, jac) = timed(lambda: tuner.value_and_jacobian(x), args.repeats)
        res["robust values, 8 sets"], robust = timed(lambda: tuner.robust(xs), max(1, args.repeats - 1))
        res["screen, 257 sets of 4 members"], _ = timed(lambda: tuner.screen(), 1)
        res["verification, 256 members"], _ = timed(
            lambda p=problem: T.verify(p, "ss3", "mtaps", TUNER_GAINS, ideal=False), 0)
        values[engine] = (np.asarray(v), np.asarray(jac), np.asarray(robust))
        out[engine] = res
    a, b = values["map"], values["vmap"]
    out["agreement"] = {name: float(np.max(np.abs(x - y) / np.maximum(1.0, np.abs(y))))
                        for name, x, y in zip(("values", "jacobian", "robust"), a, b)}
    return out


ACCURATE_SIZES = (16, 256, 4096)
"""Batch sizes of the accurate batch's peak-memory figures, per engine."""


def _accurate_child(args) -> dict:
    """The issue's batch targets on the devices of this process: `varied_batch(n,
    seed=0)` prototype runs of 60 s with their metrics (`run_metrics` at 10 Hz, reduced
    in the compiled call) on the backend's engine, at the fastest setting whose angles
    stay within `wp.ACCURACY_DEG` of `wp.REFERENCE` on `LANES` lanes spread evenly
    across the batch, each lane solved as the batch solves it. Per solver, its loosest
    rtol of `wp.RTOLS` accurate on those lanes; each solver's pick timed on the whole
    batch, the fastest kept. Beside it: the cost per vector-field evaluation (Tsit5 at
    the default rtol, single run and batched, core time) and the peak memory of the
    batch's compiled program per N on either engine (XLA's buffer assignment)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mtaps_jax as m
    from mtaps_jax.analysis import batch as _batch
    from mtaps_jax.analysis.engine import batch_apply, check_engine, samples_in_loop

    from . import gradients as gr
    from . import work_precision as wp
    from .__main__ import compile_time, lane_angles, median_time, varied_batch

    engine = check_engine(None)
    devices = len(jax.devices())
    ts = m.save_times(DURATION, SAVE_HZ)
    y0 = jnp.zeros(8)

    def program(e):
        loop = samples_in_loop(e)
        return jax.jit(lambda b, s: batch_apply(lambda p: _batch.run_metrics(p, ts, y0, s, sample_loop=loop), b,
                                                engine=e))

    run = program(engine)
    n = args.solve_runs
    out = {"devices": devices, "engine": engine, "n": n, "lanes": LANES, "results": {}}
    for clamp in CLAMPS:
        rigid = clamp == "rigid"
        b = varied_batch(n, seed=0, rigid=rigid)
        lanes = np.unique(np.linspace(0, n - 1, LANES).round().astype(int))
        sub = jax.tree_util.tree_map(lambda x: x[lanes], b)
        ref = lane_angles(sub, ts, wp.REFERENCE, engine)
        tried, picks = [], []
        for solver in wp.SOLVERS:  # each solver's loosest rtol accurate on every lane
            for rtol in wp.RTOLS:
                s = m.SolverConfig(solver, rtol=rtol, atol=rtol * wp.ATOL_RATIO)
                err = wp.error_deg(lane_angles(sub, ts, s, engine), ref)
                tried.append({"solver": solver, "rtol": rtol, "lanes_error_deg": err})
                if err <= wp.ACCURACY_DEG:
                    picks.append((s, err))
                    break
        timed = []
        for s, err in picks:
            c = compile_time(run, b, s)
            m.check_status(run(b, s)["status"])  # throw=False inside: a failed run must not be timed
            t = median_time(lambda s=s: run(b, s), args.repeats, warmup=0)
            timed.append({"solver": s.solver, "rtol": float(s.rtol), "s": t, "sim_s_per_s": n * DURATION / t,
                          "compile_s": c, "accuracy_deg": err})
        best = min(timed, key=lambda v: v["s"])
        rhs = ns_per_rhs(b, ts[jnp.array([0, -1])], m.SolverConfig(), engine, args.repeats)
        memory = {}
        for e in ("map", "vmap"):  # compiled only: XLA's buffer assignment
            f = program(e)
            memory[e] = {str(k): gr.peak_mib(f.lower(varied_batch(k, seed=0, rigid=rigid), best_solver(best)).compile())
                         for k in ACCURATE_SIZES}
        out["results"][clamp] = {**best, "tried": tried, "timed": timed, "ns_per_rhs": rhs, "peak_mib": memory}
    return out


def ns_per_rhs(batch, ends, solver, engine: str, repeats: int, batch_s: float | None = None) -> dict:
    """A solve's cost per evaluation of the vector field, core time, saved at its two
    `ends` only: Tsit5 evaluates the field 6 times a step (first same as last),
    accepted or rejected, and once to start. Batched: the whole `batch` on `engine`
    (timed here, or `batch_s` where the caller timed the same solve) times the
    devices over its evaluations; single: its first member alone, jitted."""
    import jax
    import jax.numpy as jnp

    import mtaps_jax as m
    from mtaps_jax.analysis.engine import batch_apply

    from .__main__ import median_time

    steps_of = jax.jit(lambda b: batch_apply(lambda p: m.simulate(p, ends, solver=solver, throw=False).num_steps, b,
                                             engine=engine))
    n = int(jax.tree_util.tree_leaves(batch)[0].shape[0])
    evaluations = 6 * int(jnp.sum(steps_of(batch))) + n
    if batch_s is None:
        batch_s = median_time(lambda: steps_of(batch), repeats, warmup=1)
    one = jax.tree_util.tree_map(lambda x: x[0], batch)
    single = jax.jit(lambda p: m.simulate(p, ends, solver=solver).num_steps)
    t_one = median_time(lambda: single(one), 5 * repeats, warmup=1)
    return {"solver": f"{solver.solver} rtol {float(solver.rtol):g}", "evaluations_per_run": evaluations / n,
            "ns_single": t_one / (6 * int(single(one)) + 1) * 1e9,
            "ns_batched": batch_s * len(jax.devices()) / evaluations * 1e9}


def best_solver(row: dict):
    """The `SolverConfig` of a timed row."""
    import mtaps_jax as m

    from . import work_precision as wp

    return m.SolverConfig(row["solver"], rtol=row["rtol"], atol=row["rtol"] * wp.ATOL_RATIO)


def bench_accurate_batch(n: int = 4096, repeats: int = 3) -> dict:
    """`_accurate_child` in a fresh process with one XLA device per core (as the
    commands run), for `python -m benchmarks`."""
    cores = cpu_cores()
    args = argparse.Namespace(solve_runs=n, eval_runs=0, repeats=repeats, tuner=False, breakdown=False,
                              accurate=True)
    return {**_run(cores, args), "date": datetime.date.today().isoformat()}


def markdown_accurate(e: dict | None) -> list[str]:
    """The accurate batch on the batch engine, for RESULTS.md."""
    if not e:
        return []
    lines = ["", f"## The accurate batch on the batch engine ({e['engine']}, {e['devices']} devices)", "",
             f"Measured {e['date']} (`python -m benchmarks.engine`'s `bench_accurate_batch`, in a process with one "
             f"XLA device per core, as the commands run). `varied_batch({e['n']}, seed=0)`: 60 s prototype runs with "
             "their metrics reduced in the compiled call (10 Hz), each solver at its loosest rtol whose angles stay "
             f"within 1e-3 deg of the reference on {e['lanes']} lanes spread evenly across the batch (every lane "
             "solved as the batch solves it), timed on the whole batch; the fastest is the headline.", "",
             "| clamp | solver | rtol | lanes' worst error (deg) | wall time (s) | simulated s per wall s | "
             "trace + compile (s) |", "|---|---|---|---|---|---|---|"]
    for clamp, v in e["results"].items():
        for t in v["timed"]:
            best = " (the fastest)" if t["solver"] == v["solver"] else ""
            lines.append(f"| {clamp} | {t['solver']}{best} | {t['rtol']:g} | {t['accuracy_deg']:.1e} | {t['s']:.2f} | "
                         f"{t['sim_s_per_s']:,.0f} | {t['compile_s']:.1f} |")
    lines += ["", "Per evaluation of the vector field (Tsit5 at rtol 1e-6, 6 evaluations a step, accepted or "
              "rejected; batched: the batch's solve time x devices / its evaluations, core time):", "",
              "| clamp | evaluations a run | single run (ns) | batched (ns) |", "|---|---|---|---|"]
    for clamp, v in e["results"].items():
        r = v["ns_per_rhs"]
        lines.append(f"| {clamp} | {r['evaluations_per_run']:,.0f} | {r['ns_single']:.0f} | {r['ns_batched']:.0f} |")
    sizes = list(next(iter(e["results"].values()))["peak_mib"]["map"])
    lines += ["", "Peak memory of the batch's compiled program (XLA's buffer assignment: temporaries, arguments, "
              "outputs; MiB, per device) at the headline's setting:", "",
              "| clamp | engine | " + " | ".join(f"N = {n}" for n in sizes) + " |", "|---|---|" + "---|" * len(sizes)]
    for clamp, v in e["results"].items():
        for engine, per in v["peak_mib"].items():
            lines.append(f"| {clamp} | {engine} | " + " | ".join(f"{per[n]:.1f}" for n in sizes) + " |")
    return lines


def _run(devices: int, args) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    cmd = [sys.executable, "-m", "benchmarks.engine", "--child", "--solve-runs", str(args.solve_runs),
           "--eval-runs", str(args.eval_runs), "--repeats", str(args.repeats)] + (["--tuner"] if args.tuner else []) \
        + (["--breakdown"] if args.breakdown else []) + (["--accurate"] if getattr(args, "accurate", False) else [])
    r = subprocess.run(cmd, cwd=HERE.parent, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"engine benchmark ({devices} devices) failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def markdown(doc: dict) -> str:
    lines = [f"Batch engine, {doc['solve_runs']} runs solved, {doc['eval_runs']} evaluated (60 s each, sim s per "
             f"wall s; {doc['machine']}, {doc['date']}):", "",
             "| devices | clamp | engine | solve | evaluate_batch | worst error, deg (64 lanes) |",
             "|---|---|---|---|---|---|"]
    for d in doc["runs"]:
        for clamp, res in d["results"].items():
            for e in ENGINES:
                r = res[e]
                lines.append(f"| {d['devices']} | {clamp} | {e} | {r['solve_sim_s_per_s']:,.0f} | "
                             f"{r['evaluate_batch_sim_s_per_s']:,.0f} | {r['worst_error_deg']:.1e} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--solve-runs", type=int, default=1024)
    ap.add_argument("--eval-runs", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", default="1,2", help="comma-separated device counts, one process each")
    ap.add_argument("--out", default=str(HERE / "engine.json"))
    ap.add_argument("--tuner", action="store_true",
                    help="the tuner's calls on each engine instead (merged into --out's `tuner`)")
    ap.add_argument("--breakdown", action="store_true",
                    help="where evaluate_batch's time goes instead (merged into --out's `breakdown`)")
    ap.add_argument("--accurate", action="store_true", help=argparse.SUPPRESS)  # `bench_accurate_batch`'s child
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child = (_tuner_child if args.tuner else _breakdown_child if args.breakdown
                 else _accurate_child if args.accurate else _child)
        print(json.dumps(child(args)))
        return
    out = Path(args.out)
    doc = json.loads(out.read_text()) if out.is_file() else {}
    part = "tuner" if args.tuner else "breakdown" if args.breakdown else None
    if part is not None:  # merged beside the other parts
        doc[part] = {"date": datetime.date.today().isoformat(), "repeats": args.repeats, "eval_runs": args.eval_runs,
                     "runs": [_run(int(d), args) for d in args.devices.split(",")]}
        atomic_write(out, json.dumps(doc, indent=1) + "\n", force=True)
        print(json.dumps(doc[part], indent=1))
        return
    runs = [_run(int(d), args) for d in args.devices.split(",")]
    doc.update({"date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
                "solve_runs": args.solve_runs, "eval_runs": args.eval_runs, "repeats": args.repeats,
                "duration_s": DURATION, "save_hz": SAVE_HZ, "reference": REFERENCE, "runs": runs})
    atomic_write(out, json.dumps(doc, indent=1) + "\n", force=True)
    print(markdown(doc))


if __name__ == "__main__":
    main()
