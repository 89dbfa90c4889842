"""Speed benchmarks: `python -m benchmarks [--quick] [--only identify|batch-eval|compile|cores|work-precision|tune|engine|gradients]`.

Writes benchmarks/results.json and benchmarks/RESULTS.md. Every figure is a median
over repeated runs after compilation (compile times aside), measured side by side in
one process on this machine (except where a table says "one run"); ratios compare
figures from the same run. Settings:
float64, rtol 1e-6, atol 1e-8, the exact control law (the smooth one for gradients),
saving at 10 Hz; the `prototype` preset under `stewart-table2` with MTAPS, from rest,
with its elastic ASPD-SBP joint of 5,000 N m/rad (`BENCH_JOINT`; the presets' default
clamp is rigid).
The identification section (`identify.py`, one run) fits three synthetic records
with `mtaps_jax.identify` and with SciPy's `least_squares` on the NumPy model;
`--only identify` (or `--only batch-eval`, batch-eval's own path on the metrics' grid)
runs just that section and merges it into an existing results.json. The tune section
(`tune.py`, `--only tune [--tune-engines map,vmap]`) runs the packaged full-scale
configuration's whole tune in fresh processes with empty compilation caches.
The batch engine's section (`engine.py`'s `bench_accurate_batch`, `--only engine`)
times the accurate batch on one XLA device per core. A full run (about an hour and a
half, two hours with `--tune-engines default,vmap`) writes its results so far to
`results.partial.json` after each section; `--resume` continues a run that stopped
from there.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mtaps_jax as m
from mtaps_jax._xla import cpu_cores
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.analysis import files as _io
from mtaps_jax.analysis.engine import batch_apply, check_engine

from . import cores as bc
from . import engine as beng
from . import gradients as gr
from . import identify as bi
from . import numpy_model as nm
from . import tune as bt
from . import work_precision as wp
from . import xla_flags as xf

HERE = Path(__file__).resolve().parent
DURATION = 60.0
RATE = 10.0
GRAD_NAMES = ("L1", "cable_damping", "joint_damping", "joint_stiffness", "K", "B")
"""The identifiable parameters the gradient is taken with respect to."""


def median_time(fn, repeats, warmup=2):
    for _ in range(warmup):
        jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def compile_time(fn, *args):
    """Tracing plus XLA compilation of a jitted `fn` for `args` (no execution)."""
    t0 = time.perf_counter()
    fn.lower(*args).compile()
    return time.perf_counter() - t0


BENCH_JOINT = {"rigid_clamp": 0, "joint_stiffness": 5000.0, "joint_damping": 5.0}
"""The ASPD-SBP coupling every figure was measured with: the prototype's elastic joint
(5,000 N m/rad, 5 N m s/rad). The presets' default clamp is rigid (docs/presets.md,
"Clamp"); pinned here so the committed figures keep their meaning."""


def base_params():
    p = m.preset("prototype", "stewart-table2", "mtaps")
    for name, value in BENCH_JOINT.items():
        p = m.set_param(p, name, value)
    return p


def machine():
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu or platform.processor(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "numpy": np.__version__,
        "device": str(jax.devices()[0]),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


# --- single rollout ---------------------------------------------------------------


def bench_rollout(repeats):
    ts = m.save_times(DURATION, RATE)
    run = jax.jit(lambda p: m.simulate(p, ts))
    cases = {
        "default joint": base_params(),
        "free joint": m.set_param(base_params(), "joint_stiffness", 0.0),
        "rigid clamp": dataclasses.replace(base_params(), rigid_clamp=True),
    }
    out = {}
    for name, p in cases.items():
        c = compile_time(run, p) if name == "default joint" else None
        traj = run(p)
        out[name] = {
            "ms": 1e3 * median_time(lambda: run(p), repeats),
            "steps": int(traj.num_steps),
        }
        if c is not None:
            out[name]["compile_s"] = c
    return out, np.asarray(run(base_params()).y)


# --- SciPy baseline ----------------------------------------------------------------


def bench_scipy(repeats, jax_states):
    ts = np.asarray(m.save_times(DURATION, RATE))
    p = base_params()
    args = nm.numpy_args(p)
    out = {}
    for method in ("RK45", "DOP853"):
        ys, nfev, _ = nm.simulate_scipy(p, ts, method=method, args=args)
        t = median_time(lambda: nm.simulate_scipy(p, ts, method=method, args=args).y, repeats)
        out[method] = {
            "ms": 1e3 * t,
            "rhs_calls": int(nfev),
            "max_angle_difference_rad": float(np.max(np.abs(ys[:, :4] - jax_states[:, :4]))),
        }
    return out


def bench_scipy_batch(n_sample=8):
    """SciPy on the varied batch, run one after another: the first `n_sample` runs of
    the N = 256 batch (controls, gains and phases as for JAX), at rtol 1e-6 (against
    float64) and 1e-4 (against float32)."""
    ts = np.asarray(m.save_times(DURATION, RATE))
    b = varied_batch(256)
    runs = [jax.tree_util.tree_map(lambda x: x[i], b) for i in range(n_sample)]
    out = {}
    for rtol, atol in ((1e-6, 1e-8), (1e-4, 1e-6)):
        args = [nm.numpy_args(p) for p in runs]
        t0 = time.perf_counter()
        for p, a in zip(runs, args):
            nm.simulate_scipy(p, ts, method="RK45", rtol=rtol, atol=atol, args=a)
        el = time.perf_counter() - t0
        out[f"rtol {rtol:g}"] = {"runs": n_sample, "s": el, "sim_s_per_s": n_sample * DURATION / el}
    return out


def bench_scipy_gradient():
    ts = np.asarray(m.save_times(DURATION, RATE))
    res = nm.finite_difference_gradient(base_params(), GRAD_NAMES, ts, method="RK45")
    return {"s": res.seconds, "solves": 2 * len(GRAD_NAMES) + 1, "method": "RK45, central differences, exact law, one run"}


# --- batch -----------------------------------------------------------------------


def varied_batch(n, seed=0, rigid=False):
    """n runs with gains, sea phases and controls varying across the batch (with the
    elastic joint, or the rigid clamp)."""
    rng = np.random.default_rng(seed)
    p = dataclasses.replace(base_params(), rigid_clamp=rigid)
    controls = np.array([m.CONTROLS[c] for c in ("none", "mtaps", "hmclm")])[rng.integers(0, 3, n)]
    leaves = {
        "K": rng.uniform(1000.0, 3000.0, n),
        "B": rng.uniform(80.0, 250.0, n),
        "Ki": rng.uniform(0.1, 0.5, n),
        "Ko": rng.uniform(0.1, 0.5, n),
    }
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p)
    for name, v in leaves.items():
        batch = m.set_param(batch, name, jnp.asarray(v), edge_units=False)
    batch = eqx.tree_at(lambda q: q.taglines.enabled, batch, jnp.asarray(controls[:, 0]))
    batch = eqx.tree_at(lambda q: q.operators.enabled, batch, jnp.asarray(controls[:, 1]))
    phase = jnp.asarray(rng.uniform(0, 2 * np.pi, (n,) + p.sea.phase.shape))
    return eqx.tree_at(lambda q: q.sea.phase, batch, phase)


def bench_batch(sizes, repeats, dtype=jnp.float64):
    """Batch throughput; float32 runs at `analysis.batch.FLOAT32_SOLVER`'s tolerances and
    reports its metrics' worst difference to float64 (from the float64 run of the same
    batch, when both are measured)."""
    ts = m.save_times(DURATION, RATE).astype(dtype)
    y0 = jnp.zeros(8, dtype)
    solver = _batch.FLOAT32_SOLVER if dtype == jnp.float32 else m.SolverConfig()
    f = jax.jit(lambda b: jax.vmap(lambda p: _batch.run_metrics(p, ts, y0, solver))(b))
    out = {}
    for n in sizes:
        b = m.as_dtype(varied_batch(n), dtype)
        c = compile_time(f, b)
        first = f(b)
        m.check_status(first["status"])  # run_metrics solves with throw=False: a failed run must not be timed
        reps = repeats if n <= 256 else 1
        t = median_time(lambda: f(b), reps, warmup=0 if n > 256 else 1)
        out[str(n)] = {"s": t, "sim_s_per_s": n * DURATION / t, "compile_s": c, "metrics": first if n == 256 else None}
    return out


ACCURACY_LANES = 8
"""Lanes of the N = 256 batch whose angles are checked against the reference solve."""


@functools.partial(jax.jit, static_argnames=("engine",))
def _lane_q(b, ts, solver, engine="vmap"):
    def one(p):
        tr = m.simulate(p, ts, solver=solver, throw=False)
        return tr.q, tr.status

    return batch_apply(one, b, engine=engine)


def lane_angles(b, ts, solver, engine="vmap"):
    """The four angles (rad) of every run of the batch `b` on `ts`, as a NumPy array,
    solved on the batch `engine` (a vmapped solve steps every lane at once, so its
    lanes' errors differ from independent solves'); a failed run raises
    (`check_status`) instead of entering an error as NaN."""
    q, status = _lane_q(b, ts, solver, engine=engine)
    m.check_status(status, "lane")
    return np.asarray(q)


def bench_batch_accurate(work_precision, n, repeats):
    """The varied batch at each case's fastest setting that is accurate on its first
    `ACCURACY_LANES` lanes (varied gains, controls and phases) as well as on the single
    rollout: our settings that the work against precision found accurate, fastest
    first, each checked on those lanes against the reference until one passes."""
    ts = m.save_times(DURATION, RATE)
    y0 = jnp.zeros(8)
    f = jax.jit(lambda b, s: jax.vmap(lambda p: _batch.run_metrics(p, ts, y0, s))(b))
    out = {}
    for case, v in work_precision.items():
        rigid = case == "rigid"
        lanes = jax.tree_util.tree_map(lambda x: x[:ACCURACY_LANES], varied_batch(256, rigid=rigid))
        ref = lane_angles(lanes, ts, wp.REFERENCE)
        candidates = sorted((r for r in v["rows"] if r["side"] == "mtaps_jax" and r["error_deg"] <= wp.ACCURACY_DEG),
                            key=lambda r: r["ms"])
        tried, chosen = [], {}
        for row in candidates:  # each solver's fastest setting accurate on the lanes
            if row["method"] in chosen:
                continue
            err = wp.error_deg(lane_angles(lanes, ts, wp.solver_of(row)), ref)
            tried.append({"solver": row["method"], "rtol": row["rtol"], "lanes_error_deg": err})
            if err <= wp.ACCURACY_DEG:
                chosen[row["method"]] = (row, err)
        if not chosen:
            out[case] = {"tried": tried}
            continue
        b = varied_batch(n, rigid=rigid)
        timed = []
        for row, err in chosen.values():  # timed side by side: the single run's order need not hold for a batch
            solver = wp.solver_of(row)
            c = compile_time(f, b, solver)
            m.check_status(f(b, solver)["status"])  # throw=False inside: a failed run must not be timed
            t = median_time(lambda: f(b, solver), repeats if n <= 256 else 1, warmup=0 if n > 256 else 1)
            timed.append({"solver": row["method"], "rtol": row["rtol"], "s": t, "sim_s_per_s": n * DURATION / t,
                          "compile_s": c, "accuracy_deg": err})
        best = min(timed, key=lambda v: v["s"])
        out[case] = {"n": n, **best, "tried": tried, "timed": timed}
    return out


BATCH_EVAL_LANES = 64
"""Lanes of the 4,096-run batch (spread evenly) whose metrics are checked against a tight
solve on the same grid."""
BATCH_EVAL_TIGHT = m.SolverConfig(rtol=1e-10, atol=1e-12)
"""The reference of batch-eval's metrics: the same grid and metrics, the solve far
tighter than any setting measured."""


def _metric_errors(fast: dict, ref: dict) -> dict:
    """The worst differences of batch-eval's metrics from the reference's: angles in deg
    (amplitudes, their largest |psi|), tensions and forces relative, shares of time in
    percentage points."""
    def worst(key, relative=False):
        a, b = np.asarray(fast[key], float), np.asarray(ref[key], float)
        d = np.abs(a - b) / (np.maximum(np.abs(b), 1.0) if relative else 1.0)
        return float(np.nanmax(d))

    return {"amplitude_deg": worst("amplitude_deg"), "max_abs_psi_deg": worst("max_abs_psi_deg"),
            "peak_tension_rel": worst("peak_tension_N", True), "peak_operator_force_rel": worst("peak_operator_force_N", True),
            "min_cable_tension_rel": worst("min_cable_tension_N", True),
            "saturation_tension_pct": worst("saturation_tension_pct"),
            "saturation_operator_pct": worst("saturation_operator_pct")}


def _bench_batch_eval_here(sizes, repeats):
    """`bench_batch_eval` in this process (its devices as they are)."""
    from mtaps_jax.analysis import metrics as _metrics

    y0 = jnp.zeros(8)
    out = {"devices": len(jax.devices()), "engine": check_engine(None), "solver": {
        "solver": _batch.BATCH_SOLVER.solver, "rtol": float(_batch.BATCH_SOLVER.rtol)}}
    for clamp in ("joint", "rigid"):
        for n in sizes:
            b = varied_batch(n, rigid=clamp == "rigid")
            rate, _ = _metrics.metric_rate(b)
            row = {"metric_rate_Hz": rate}
            grid = _metrics.metric_times(DURATION, rate)
            for label, ts in (("metric grid", grid), ("10 Hz", m.save_times(DURATION, RATE))):
                t0 = time.perf_counter()
                first_out = _batch.evaluate_batch(b, ts, y0)
                first = time.perf_counter() - t0
                reps = repeats if n <= 256 else 1
                t = median_time(lambda: _batch.evaluate_batch(b, ts, y0), reps, warmup=0 if n > 256 else 1)
                row[label] = {"s": t, "sim_s_per_s": n * DURATION / t, "first_call_s": first,
                              "chunk": _batch.chunk_size(n, len(ts), 8, len(jax.devices()), check_engine(None))}
                if label == "metric grid" and n == max(sizes):
                    lanes = np.unique(np.linspace(0, n - 1, BATCH_EVAL_LANES).round().astype(int))
                    sub = jax.tree_util.tree_map(lambda x: x[lanes], b)
                    ref = _batch.evaluate_batch(sub, grid, y0, solver=BATCH_EVAL_TIGHT)
                    fast = {k: np.asarray(v)[lanes] for k, v in first_out.items()}
                    row["metric_error"] = {"lanes": int(len(lanes)), **_metric_errors(fast, ref)}
            row["slowdown"] = row["metric grid"]["s"] / row["10 Hz"]["s"]
            out[str(n) if clamp == "joint" else f"{n} rigid"] = row
    return out


def bench_batch_eval(sizes, repeats):
    """`mtaps batch-eval`'s own path, as the command runs it: in a fresh process with one
    XLA device per core (`_xla.apply_cpu_devices`), `analysis.batch.evaluate_batch` with
    its defaults (the batch engine, `BATCH_SOLVER`) on the metrics' grid (its rate from
    the batch's fastest linear mode; chunked), beside the same batch saved at 10 Hz
    through the same function; the varied batch with the joint (`BENCH_JOINT`) and with
    the rigid clamp; the largest batch's metrics on `BATCH_EVAL_LANES` lanes against
    `BATCH_EVAL_TIGHT`."""
    env = dict(os.environ)
    cores = cpu_cores()
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={cores}").strip()
    cmd = [sys.executable, "-m", "benchmarks", "--batch-eval-child", ",".join(map(str, sizes)), "--repeats",
           str(repeats)]
    r = subprocess.run(cmd, cwd=HERE.parent, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"batch-eval benchmark failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


BATCH_EVAL_SETTINGS = (m.SolverConfig(), m.SolverConfig(rtol=3e-6, atol=3e-8), m.SolverConfig(rtol=1e-5, atol=1e-7),
                       m.SolverConfig("dopri5", rtol=3e-6, atol=3e-8),
                       m.SolverConfig("rodas5p", rtol=3e-4, atol=3e-6))
"""batch-eval's default (Tsit5 at rtol 1e-6), Tsit5 and Dopri5 a little looser, and the
setting that the prototype's work against precision makes fastest on the joint's
batch (Rodas5P at rtol 3e-4)."""
FULL_SCALE_GRID = {"seas": ("ss3", "ss4", "ss3-irregular"), "controls": ("mtaps", "hmclm"),
                   "K": (64000.0, 256000.0), "B": (38400.0, 153600.0)}
"""A full-scale grid as `mtaps batch-eval --preset full-scale` builds it: the regular
and irregular seas, both laws, default and high gains (the tuner's K and B), 27 runs."""


def bench_batch_eval_settings(repeats, lanes=64, settings=BATCH_EVAL_SETTINGS):
    """Which settings are accurate on batch-eval's batches: for the prototype's varied
    batch (N = 256, `lanes` lanes spread evenly over it checked; `BENCH_JOINT`) and the
    full-scale grid (120 s, every run checked; the full-scale preset's own joint), each
    with the elastic joint and with the rigid clamp, the worst angle difference on the
    metrics' grid from the reference solve, both solved on batch-eval's engine (each
    lane its own steps with independent solves), and `evaluate_batch`'s wall time."""
    from mtaps_jax.analysis import metrics as _metrics
    from mtaps_jax.model import presets as _presets

    out = []
    for rigid in (False, True):
        full = dataclasses.replace(_presets.preset("full-scale", sea="ss3"), rigid_clamp=rigid)  # its own joint
        grid, _ = _batch.grid(full, seas=FULL_SCALE_GRID["seas"], controls=FULL_SCALE_GRID["controls"],
                              preset="full-scale", duration=120.0, K=FULL_SCALE_GRID["K"], B=FULL_SCALE_GRID["B"])
        for name, b, duration, n_check in (("prototype, varied", varied_batch(256, rigid=rigid), DURATION, lanes),
                                            ("full-scale grid", grid, 120.0, None)):
            rate, _ = _metrics.metric_rate(b)
            ts = _metrics.metric_times(duration, rate)
            n = jax.tree_util.tree_leaves(b)[0].shape[0]
            check = b if n_check is None else jax.tree_util.tree_map(lambda x: x[::n // n_check][:n_check], b)
            engine = check_engine(None)
            ref = lane_angles(check, ts, wp.REFERENCE, engine)
            for s in settings:
                err = wp.error_deg(lane_angles(check, ts, s, engine), ref)
                jax.block_until_ready(_batch.evaluate_batch(b, ts, jnp.zeros(8), solver=s))
                t = median_time(lambda: _batch.evaluate_batch(b, ts, jnp.zeros(8), solver=s), repeats, warmup=0)
                out.append({"case": name, "clamp": "rigid" if rigid else "joint", "runs": n, "duration_s": duration,
                            "metric_rate_Hz": rate, "solver": s.solver, "rtol": float(s.rtol), "error_deg": err,
                            "checked_runs": n if n_check is None else n_check, "engine": engine, "s": t,
                            "sim_s_per_s": n * duration / t})
    return out


def _float32_error(b64, b32):
    """Worst metric differences of the float32 batch (N=256) to the float64 one."""
    m64, m32 = b64["256"].pop("metrics"), b32["256"].pop("metrics")
    for d in (b64, b32):
        for v in d.values():
            v.pop("metrics", None)
    return {
        "amplitude_deg": float(np.max(np.abs(np.asarray(m32["amplitude_deg"]) - np.asarray(m64["amplitude_deg"])))),
        "peak_tension_N": float(np.max(np.abs(np.asarray(m32["peak_tension_N"]) - np.asarray(m64["peak_tension_N"])))),
    }


# --- gradient ----------------------------------------------------------------------


def _set(p, x):
    for i, name in enumerate(GRAD_NAMES):
        p = m.set_param(p, name, x[i], edge_units=False)
    return p


def sway_loss(solver, duration=DURATION, throw=True):
    p = dataclasses.replace(base_params(), smooth=True)
    ts = m.save_times(duration, RATE)

    def loss(x):
        return jnp.mean(m.simulate(_set(p, x), ts, solver=solver, throw=throw).q ** 2)

    x0 = jnp.array([float(m.PARAMETERS[n].get(p)) for n in GRAD_NAMES])
    return loss, x0


def bench_gradient(repeats, steps):
    loss, x0 = sway_loss(m.SolverConfig())
    fwd = jax.jit(loss)
    c_fwd = compile_time(fwd, x0)
    t_fwd = median_time(lambda: fwd(x0), repeats)
    out = {"forward_ms": 1e3 * t_fwd, "forward_compile_s": c_fwd, "adjoints": {}}
    variants = {
        "reverse, RecursiveCheckpointAdjoint (diffrax default checkpoints)": m.SolverConfig(),
        f"reverse, RecursiveCheckpointAdjoint(checkpoints={steps})": m.SolverConfig(checkpoints=steps),
    }
    for name, solver in variants.items():
        lf, _ = sway_loss(solver)
        g = jax.jit(jax.grad(lf))
        c = compile_time(g, x0)
        t = median_time(lambda: g(x0), max(3, repeats // 3))
        out["adjoints"][name] = {"ms": 1e3 * t, "ratio_to_forward": t / t_fwd, "compile_s": c}
    lf, _ = sway_loss(m.SolverConfig(adjoint="forward"))
    g = jax.jit(jax.jacfwd(lf))
    c = compile_time(g, x0)
    t = median_time(lambda: g(x0), 3)
    out["adjoints"]["forward mode, jax.jacfwd with ForwardMode"] = {"ms": 1e3 * t, "ratio_to_forward": t / t_fwd, "compile_s": c}
    # peak memory of a gradient through a 120 s solve, from XLA's buffer assignment
    out["memory_120s_MiB"] = {}
    for name, solver in (("default checkpoints", m.SolverConfig()), (f"checkpoints={2 * steps}", m.SolverConfig(checkpoints=2 * steps))):
        lf, _ = sway_loss(solver, duration=120.0)
        out["memory_120s_MiB"][name] = gr.peak_mib(jax.jit(jax.grad(lf)).lower(x0).compile())
    return out


def bench_gradient_accurate(work_precision, repeats):
    """The six-parameter gradient of `sway_loss` at the fastest setting whose gradient
    is accurate (within `wp.GRADIENT_RTOL` of central differences, relative step
    `GRAD_FD_STEP`, of the reference solve): our settings with accurate rollouts, in
    the order of their rollouts' times, each checked in forward mode until one passes
    (the sensitivities are not under the step's error control, so a setting accurate
    for the angles need not be for their derivatives). Forward and reverse mode are
    timed there; the ratio's denominator is the joint's fastest accurate forward
    solve, with the smooth law, timed here too."""
    ref_loss, x0 = sway_loss(wp.REFERENCE)
    ref_loss = jax.jit(ref_loss)
    h = GRAD_FD_STEP * jnp.abs(x0)
    fd = np.array([(ref_loss(x0.at[i].add(h[i])) - ref_loss(x0.at[i].add(-h[i]))) / (2 * h[i]) for i in range(len(x0))])
    rows = sorted((r for r in work_precision["joint"]["rows"] if r["side"] == "mtaps_jax" and r["error_deg"] <= wp.ACCURACY_DEG),
                  key=lambda r: r["ms"])
    fastest = wp.solver_of(rows[0])
    loss, _ = sway_loss(fastest, throw=False)
    fwd = jax.jit(loss)
    c_fwd = compile_time(fwd, x0)
    t_fwd = median_time(lambda: fwd(x0), repeats)
    out = {"forward_solver": rows[0]["method"], "forward_rtol": rows[0]["rtol"], "forward_ms": 1e3 * t_fwd,
           "forward_compile_s": c_fwd, "tried": [], "adjoints": {}}
    chosen = None
    for row in rows:
        solver = wp.solver_of(row)
        g = jax.jit(jax.jacfwd(sway_loss(dataclasses.replace(solver, adjoint="forward"), throw=False)[0]))
        c = compile_time(g, x0)  # before the first call, which then reuses the compiled program
        err = gr._rel(g(x0), fd)
        out["tried"].append({"solver": row["method"], "rtol": row["rtol"], "error_rel": err})
        if err <= wp.GRADIENT_RTOL:
            chosen = (solver, g, c)
            break
    if chosen is None:
        return out
    solver, forward_mode, c_forward_mode = chosen
    out["solver"], out["rtol"] = solver.solver, float(solver.rtol)
    reverse_mode = jax.jit(jax.grad(sway_loss(solver, throw=False)[0]))
    for name, g, c in (("forward mode, jax.jacfwd with ForwardMode", forward_mode, c_forward_mode),
                       ("reverse, RecursiveCheckpointAdjoint", reverse_mode, compile_time(reverse_mode, x0))):
        t = median_time(lambda: g(x0), max(3, repeats // 3))
        out["adjoints"][name] = {"ms": 1e3 * t, "ratio_to_forward": t / t_fwd, "compile_s": c, "error_rel": gr._rel(g(x0), fd)}
    return out


GRAD_FD_STEP = 1e-4
"""Central differences of the reference solve, relative step: truncation about 1e-8 and
the reference's own error (1e-12) over the step, 1e-8, both far below the 1e-3 target."""


# --- compile times in a fresh process ---------------------------------------------------

_COMPILE_SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    import jax, jax.numpy as jnp
    cache = sys.argv[1]
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import mtaps_jax as m
    from benchmarks.__main__ import base_params, varied_batch, sway_loss, DURATION, RATE
    from mtaps_jax.analysis import batch as _batch
    out = {}
    ts = m.save_times(DURATION, RATE)
    p = base_params()
    def timed(f, *a):
        t0 = time.perf_counter(); lowered = f.lower(*a); t1 = time.perf_counter(); lowered.compile()
        return {"total": time.perf_counter() - t0, "trace": t1 - t0, "xla": time.perf_counter() - t1}
    # the commands' form: no host callback (throw=False, the status checked after the call)
    out["forward"] = timed(jax.jit(lambda p: m.simulate(p, ts, throw=False)), p)
    b = varied_batch(256)
    out["batch"] = timed(jax.jit(lambda b: jax.vmap(lambda p: _batch.run_metrics(p, ts, jnp.zeros(8), m.SolverConfig()))(b)), b)
    loss, x0 = sway_loss(m.SolverConfig(), throw=False)
    out["grad"] = timed(jax.jit(jax.grad(loss)), x0)
    # a traced throw=True run raises through a host callback, which the cache does not store
    out["forward, throw=True"] = timed(jax.jit(lambda p: m.simulate(p, ts)), p)
    print(json.dumps(out))
    """
)


def bench_compile():
    """Tracing plus compilation of the forward, batched (N=256) and gradient functions in
    a fresh process: with an empty persistent cache, then with it warm."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for label in ("cold", "warm cache"):
            r = subprocess.run(
                [sys.executable, "-c", _COMPILE_SCRIPT, cache],
                capture_output=True, text=True, cwd=HERE.parent, timeout=900,
            )
            if r.returncode != 0:
                raise RuntimeError(r.stderr[-2000:])
            out[label] = json.loads(r.stdout.strip().splitlines()[-1])
    out["identify"] = bi.first_calls_with_cache()
    return out


# --- report ------------------------------------------------------------------------------


def summarise_identify(ident):
    """The identification section's headline keys."""
    return {k: ident[k] for k in (
        "identify_s", "identify_with_compile_s", "scipy_identify_s", "identify_speedup_vs_scipy",
        "identify_speedup_vs_scipy_with_compile", "identify_cost", "scipy_identify_cost",
        "identify_estimates", "scipy_identify_estimates")}


def summarise_compile(r):
    """The compile section's headline keys: total seconds per function."""
    return {
        "compile_s": {**{k: v["total"] for k, v in r["compile"]["cold"].items()},  # and the identification Jacobian's
                      **({"identify": r["identify_jacobian"]["compile_s"]["jacobian"]} if "identify_jacobian" in r else {})},
        "compile_s_warm_cache": {k: v["total"] for k, v in r["compile"]["warm cache"].items()},
        **({"identify_first_call_s": {k: r["compile"]["identify"][k]["first_call_s"] for k in ("empty cache", "warm cache")}}
           if "identify" in r["compile"] else {}),
    }


def summarise(r):
    roll = r["rollout"]["default joint"]["ms"]
    scipy_best = min(v["ms"] for v in r["scipy"].values())
    sizes = r["batch"]
    big = sizes[max(sizes, key=int)]
    grads = r["gradient"]["adjoints"]
    best_grad = min(v["ratio_to_forward"] for v in grads.values())
    return {
        "rollout_ms": roll,
        "throughput_sim_s_per_s": {n: v["sim_s_per_s"] for n, v in sizes.items()},
        "throughput_sim_s_per_s_float32": {n: v["sim_s_per_s"] for n, v in r["batch_float32"].items()},
        "grad_to_forward_ratio": best_grad,
        **summarise_compile(r),
        "speedup_vs_scipy": {
            "single": scipy_best / roll,
            "batch": big["sim_s_per_s"] / r["scipy_batch"]["rtol 1e-06"]["sim_s_per_s"],
            "batch_float32": r["batch_float32"][max(sizes, key=int)]["sim_s_per_s"]
            / r["scipy_batch"]["rtol 0.0001"]["sim_s_per_s"],
        },
        "speedup_vs_scipy_gradient": r["scipy_gradient"]["s"] * 1e3
        / min(v["ms"] for v in grads.values()),
        **(summarise_identify(r["identify"]) if "identify" in r else {}),
        **(summarise_batch_eval(r["batch_eval"]) if "batch_eval" in r else {}),
        **(summarise_accurate(r) if "work_precision" in r else {}),
        **(summarise_tune(r["tune"]) if "tune" in r else {}),
        **(summarise_engine(r["batch_engine"]) if "batch_engine" in r else {}),
    }


def summarise_engine(e: dict) -> dict:
    """The batch engine's targets (`benchmarks.engine.bench_accurate_batch`): the accurate
    batch's throughput with its metrics per clamp on the backend's engine over every
    device, the setting and its lanes' error, the cost per vector-field evaluation and
    the compiled program's peak memory per N on either engine."""
    res = e["results"]
    return {"batch_sim_s_per_s": {**{c: v["sim_s_per_s"] for c, v in res.items()}, "devices": e["devices"],
                                  "engine": e["engine"], "n": e["n"], "lanes": e["lanes"],
                                  "setting": {c: f"{v['solver']} rtol {v['rtol']:g}" for c, v in res.items()},
                                  "accuracy_deg": {c: v["accuracy_deg"] for c, v in res.items()}},
            "ns_per_rhs": {c: {"single": v["ns_per_rhs"]["ns_single"], "batched": v["ns_per_rhs"]["ns_batched"]}
                           for c, v in res.items()},
            "peak_mib_per_n": {c: v["peak_mib"] for c, v in res.items()}}


def summarise_tune(t: dict) -> dict:
    """`tune_s`: the whole tune's process wall time per engine (`benchmarks.tune`),
    the backend's default engine as `full_scale`."""
    by = {run["engine"]: run["wall_s"] for run in t["runs"]}
    first = t["runs"][0]
    return {"tune_s": {"full_scale": first["wall_s"], "engine": first["engine"], **{f"engine_{k}": v for k, v in by.items()}}}


def summarise_accurate(r):
    """The figures at the accuracy target (docs/performance.md, "Accuracy"): each the
    fastest setting whose angles stay within `wp.ACCURACY_DEG` of the reference.
    `rollout_ms` becomes the joint's fastest accurate rollout; the default-tolerance
    rollout stays in `rollout`."""
    fw = {case: v["fastest"] for case, v in r["work_precision"].items()}
    out, acc = {}, {}
    for case, suffix in (("joint", ""), ("rigid", "_rigid")):
        ours, theirs = fw[case]["mtaps_jax"], fw[case]["scipy"]
        if ours:
            out[f"rollout_ms{suffix}"] = ours["ms"]
            out[f"rollout_setting{suffix}"] = f"{ours['method']} rtol {ours['rtol']:g}"
            acc[f"rollout{suffix}"] = ours["error_deg"]
            if theirs:
                out.setdefault("speedup_vs_scipy_accurate", {})[case] = theirs["ms"] / ours["ms"]
        b = r.get("batch_accurate", {}).get(case, {})
        if "n" in b:
            out["throughput_sim_s_per_s_rigid" if suffix else "throughput_sim_s_per_s_accurate"] = b["sim_s_per_s"]
            acc[f"batch{suffix}"] = b["accuracy_deg"]
    out["accuracy_deg"] = acc
    tg = r.get("tuner_gradient")
    if tg:
        best = tg["methods"][tg["fastest"]]
        out["batch_grad_to_forward_ratio"] = best["ratio_to_forward"]
        out["batch_grad_peak_mib"] = best["peak_mib"]
        out["batch_grad_method"] = tg["fastest"]
        if "map_engine" in tg:
            e = tg["map_engine"]
            out["batch_grad_map_engine"] = {"forward_ms": e["forward_ms"], "forward_mode_ms": e["forward_mode_ms"],
                                            "reverse_ms": e["reverse_ms"], "devices": e["devices"],
                                            "ratio_to_forward": min(e["ratio_to_forward"], e["reverse_ratio_to_forward"])}
        out["accuracy_rel"] = {"batch_grad": best["error_rel"]}
    ga = r.get("gradient_accurate")
    if ga and ga["adjoints"]:
        best = min(ga["adjoints"].values(), key=lambda v: v["ms"])
        out["grad_to_forward_ratio_accurate"] = best["ratio_to_forward"]
        out.setdefault("accuracy_rel", {})["grad"] = best["error_rel"]
    ij = r.get("identify_jacobian")
    if ij:
        out["jacobian_to_forward_ratio"] = ij["ratio"]
        out.setdefault("accuracy_rel", {})["jacobian"] = ij["error_rel"]
    return out


def summarise_batch_eval(be):
    """batch-eval's headline: its throughput on the metrics' grid, per batch size."""
    sizes = {n: v for n, v in be.items() if n.isdigit()}
    rigid = {n.split()[0]: v for n, v in be.items() if n.endswith(" rigid")}
    out = {"batch_eval_sim_s_per_s": {n: v["metric grid"]["sim_s_per_s"] for n, v in sizes.items()},
           "batch_eval_sim_s_per_s_rigid": {n: v["metric grid"]["sim_s_per_s"] for n, v in rigid.items()},
           "batch_eval_metric_rate_Hz": {n: v["metric_rate_Hz"] for n, v in sizes.items()},
           "batch_eval_devices": be.get("devices", 1)}
    errors = {label: v["metric_error"] for label, v in be.items() if isinstance(v, dict) and "metric_error" in v}
    if errors:
        out["batch_eval_metric_error"] = errors
    d = _batch.BATCH_SOLVER
    default = [v for v in be.get("settings", ()) if (v["solver"], v["rtol"]) == (d.solver, float(d.rtol))]
    if default:  # batch-eval's default setting, over every batch checked
        out["batch_eval_default_error_deg"] = max(v["error_deg"] for v in default)
    return out


def _fmt(v) -> str:
    return "" if v is None else f"{v:.4g}"


def markdown_identify(ident) -> list[str]:
    """The identification section of RESULTS.md."""
    st, mc, cc = ident["settings"], ident["model_check"], ident["cost_check"]
    horizons = ", ".join(f"{h:g} s" if h != "full" else "full" for h in ident["horizons_s"])
    span = f"their first {ident['duration_s']:g} s" if ident["duration_s"] else "60 s each, 100 Hz"
    lines = ["", "## Identification (three synthetic records, nine free parameters)", "",
             f"Mode: {'quick' if ident['quick'] else 'full'}, one run on {ident['date']} (one-minute load "
             f"average {ident['load_average'][0]:.1f} before, {ident['load_average'][1]:.1f} after, on "
             f"{ident['machine']['cores']} cores). Records "
             f"{', '.join(ident['records'])} ({span}); free: {', '.join(ident['free'])}; the physical "
             f"parameters start {bi.START_FACTOR - 1:.0%} above the truth, the initial angles at the swing "
             f"record's first sample. Both sides minimise the same cost (sum of squared (model - measured) / "
             f"sigma over angles and, in the MTAPS record, line tensions; the smoothed platform record as "
             f"excitation; the smooth control law), over the same continuation ({horizons}), at rtol "
             f"{st['rtol']:g}, atol {st['atol']:g}. Ours: {st['ours']}. SciPy: {st['scipy']}; its time is "
             f"to the first evaluation within {st['cost_rtol']:g} (relative) of our final cost "
             f"(cap {st['time_cap_s']:.0f} s).", "",
             f"Checks of the SciPy residual: vector field within {mc['vector_field_max_rel_error']:.1e} "
             f"(relative) and line tensions within {mc['tension_max_abs_error_N']:.1e} N of mtaps_jax at "
             f"random states; {mc['trajectory_s']:g} s trajectories within "
             f"{mc['trajectory_max_angle_difference_rad']['fit tolerances']:.1e} rad at the fit's tolerances "
             f"and {mc['trajectory_max_angle_difference_rad']['tight tolerances']:.1e} rad at rtol "
             f"{mc['tight_rtol']:g}; costs "
             + "; ".join(f"at {k}: {v['rel_difference']:.1e} relative to ours" for k, v in cc.items()) + ".", "",
             "| fit | wall time (s) | cost | " + " | ".join(bi.PHYSICAL) + " | initial angles (deg) |",
             "|---|---|---|" + "---|" * (len(bi.PHYSICAL) + 1)]

    def row(label, t, cost, values):
        phys = " | ".join(_fmt(values.get(n)) for n in bi.PHYSICAL)
        ang = ", ".join(_fmt(values.get(n)) for n in bi.INITIAL) if any(n in values for n in bi.INITIAL) else ""
        return f"| {label} | {'' if t is None else f'{t:.1f}'} | {_fmt(cost)} | {phys} | {ang} |"

    lines += [row("truth", None, None, ident["truth"]),
              row("start", None, None, ident["start"]),
              row("ours, first call (with compile)", ident["identify_with_compile_s"], None, {}),
              row(f"ours, second call (warm; {ident['identify_iterations']} iterations)", ident["identify_s"],
                  ident["identify_cost"], ident["identify_estimates"])]
    reach = ("to within the target" if ident["scipy_reached_target"]
             else f"never within the target: capped at {st['time_cap_s']:.0f} s, best cost")
    lines += [row(f"SciPy, {reach} ({ident['scipy_evaluations']} residual evaluations, "
                  f"{ident['scipy_total_s']:.0f} s in all)", ident["scipy_identify_s"],
                  ident["scipy_identify_cost"], ident["scipy_identify_estimates"])]
    bound = "" if ident["scipy_reached_target"] else " (a lower bound: SciPy never reached the target)"
    jac1, jac2 = ident["identify_first_jacobian_s"]
    d = ident.get("identify_defaults")
    if d:
        lines += ["", f"`identify` on its defaults (the data's start, {d['starts']['count']} starts of which "
                  f"{d['starts']['kept']} went on, windows from the model: "
                  + ", ".join(f"{h:.3g}" for h in d["horizons_s"]) + f" s), in a process of its own: "
                  f"{d['with_compile_s']:.1f} s on a first call, {d['s']:.1f} s on a second, "
                  f"{d['ratio_to_same_continuation_with_compile']:.2f}x and {d['ratio_to_same_continuation']:.2f}x "
                  f"the figures above (one start, the fixed windows, SciPy's continuation); cost {d['cost']:.6g}."]
    lines += ["", f"identify_speedup_vs_scipy: {ident['identify_speedup_vs_scipy']:.1f}x warm, "
              f"{ident['identify_speedup_vs_scipy_with_compile']:.1f}x including our compile{bound}. "
              f"Our first Jacobian (tracing, compilation and one evaluation) came after {jac1:.1f} s in the "
              f"first call and {jac2:.1f} s in the second."]
    return lines


def markdown(r) -> str:
    s = r["summary"]
    mach = r["machine"]
    lines = [
        "# Benchmark results",
        "",
        f"Machine: {mach['cpu']}, {mach['cores']} cores; Python {mach['python']}, JAX {mach['jax']}, "
        f"diffrax {mach['diffrax']}, equinox {mach['equinox']}, NumPy {mach['numpy']}; {mach['device']}.",
        f"Mode: {'quick' if r['quick'] else 'full'}. Written by `python -m benchmarks` on {r['date']}.",
        "",
        "Settings: float64, rtol 1e-6, atol 1e-8, Tsit5 with a PID controller, the exact control law "
        "(smooth for gradients), saving at 10 Hz; `prototype` under `stewart-table2` with MTAPS, 60 s from rest, "
        "with the elastic ASPD-SBP joint of 5,000 N m/rad (`BENCH_JOINT`; the presets' default clamp is rigid). "
        "Medians after compilation; the float32 batch ratio to SciPy compares both at rtol 1e-4. "
        "The sections on work against precision, the accurate batch and the derivatives choose or state their own "
        "settings; the headline's figures at the accuracy target come from them.",
        "",
        "## Single rollout (60 s)",
        "",
        "| case | wall time (ms) | solver steps |",
        "|---|---|---|",
    ]
    for name, v in r["rollout"].items():
        lines.append(f"| {name} | {v['ms']:.2f} | {v['steps']} |")
    lines += ["", "## SciPy baseline (same model, NumPy on floats, `solve_ivp`)", "",
              "| method | wall time (ms) | RHS calls | max angle difference to JAX (rad) | JAX speed-up |", "|---|---|---|---|---|"]
    roll = r["rollout"]["default joint"]["ms"]
    for name, v in r["scipy"].items():
        lines.append(f"| {name} | {v['ms']:.1f} | {v['rhs_calls']} | {v['max_angle_difference_rad']:.1e} | {v['ms'] / roll:.1f}x |")
    if "work_precision" in r:
        lines += wp.markdown(r["work_precision"])
        if "work_precision_date" in r:
            lines += [f"The work against precision, the accurate batch and the accurate gradient were measured "
                      f"{r['work_precision_date']}{_on(r.get('work_precision_machine'))} (`python -m benchmarks "
                      "--only work-precision`), side by side with each other but not with the other sections.", ""]
    lines += ["", "## Batch throughput (gains, sea phases and controls varying; metrics reduced in the compiled call)", "",
              "| N | wall time (s) | simulated s per wall s | trace + compile (s) |", "|---|---|---|---|"]
    for n, v in r["batch"].items():
        one = " (one run)" if int(n) > 256 else ""
        lines.append(f"| {n}{one} | {v['s']:.3f} | {v['sim_s_per_s']:.0f} | {v['compile_s']:.1f} |")
    for n, v in r["batch_float32"].items():
        one = ", one run" if int(n) > 256 else ""
        lines.append(f"| {n}, float32 (rtol 1e-4, atol 1e-6{one}) | {v['s']:.3f} | {v['sim_s_per_s']:.0f} | {v['compile_s']:.1f} |")
    for name, v in r["scipy_batch"].items():
        lines.append(f"| SciPy RK45 {name}, {v['runs']} runs of the batch one after another | {v['s']:.3f} | {v['sim_s_per_s']:.0f} | |")
    for case, v in r.get("batch_accurate", {}).items():
        for t in v.get("timed", [v] if "n" in v else []):  # each solver's fastest lane-accurate setting
            best = " (the fastest)" if len(v.get("timed", ())) > 1 and t["solver"] == v["solver"] else ""
            lines.append(f"| {v['n']}, {case}, {t['solver']} at its fastest accurate setting{best} (rtol {t['rtol']:g}; "
                         f"{ACCURACY_LANES} lanes within {t['accuracy_deg']:.1e} deg of the reference) | {t['s']:.3f} | "
                         f"{t['sim_s_per_s']:.0f} | {t['compile_s']:.1f} |")
    fe = r["float32_error"]
    lines += ["", f"float32 against float64 over the N = 256 batch: amplitudes within {fe['amplitude_deg']:.1e} deg, "
              f"peak tensions within {fe['peak_tension_N']:.1e} N (worst case)."]
    lines += beng.markdown_accurate(r.get("batch_engine"))
    if "batch_eval" in r:
        be = r["batch_eval"]
        lines += ["", "## `mtaps batch-eval`'s path: metrics on their own grid", "",
                  f"Measured on {be['date']}. `analysis.batch.evaluate_batch` with its defaults "
                  f"({be.get('engine', 'vmap')} engine on {be.get('devices', 1)} device(s), as `mtaps batch-eval` runs; "
                  f"{be.get('solver', {}).get('solver', 'tsit5')} at rtol {be.get('solver', {}).get('rtol', 1e-6):g}) "
                  "with the metrics' grid (20 samples a period of the batch's fastest linear mode, the "
                  "save-rate-independent metrics of docs/model.md, section 8), beside the same call on a 10 Hz grid, "
                  "one process; the varied batch with the joint and with the rigid clamp.", "",
                  "| N | metric rate (Hz) | chunk | wall time (s) | simulated s per wall s | first call (s) | "
                  "at 10 Hz: wall time (s) | simulated s per wall s | slowdown |", "|---|---|---|---|---|---|---|---|---|"]
        for n, v in ((n, v) for n, v in be.items() if n[:1].isdigit()):
            g, t = v["metric grid"], v["10 Hz"]
            lines.append(f"| {n} | {v['metric_rate_Hz']:.0f} | {g['chunk']} | {g['s']:.3f} | {g['sim_s_per_s']:.0f} | "
                         f"{g['first_call_s']:.1f} | {t['s']:.3f} | {t['sim_s_per_s']:.0f} | {v['slowdown']:.2f}x |")
        for n, v in ((n, v) for n, v in be.items() if n[:1].isdigit() and "metric_error" in v):
            e = v["metric_error"]
            lines += ["", f"N = {n}: its metrics on {e['lanes']} lanes against the same grid solved at rtol "
                      f"{float(BATCH_EVAL_TIGHT.rtol):g}: amplitudes within {e['amplitude_deg']:.1e} deg, largest "
                      f"|psi| {e['max_abs_psi_deg']:.1e} deg, peak tensions {e['peak_tension_rel']:.1e} and operator "
                      f"forces {e['peak_operator_force_rel']:.1e} relative, the cable's minimum "
                      f"{e['min_cable_tension_rel']:.1e}, saturation {e['saturation_tension_pct']:.1e} and "
                      f"{e['saturation_operator_pct']:.1e} percentage points."]
        if "settings" in be:
            lines += ["", "The default setting against the settings that are fastest on the prototype's batches "
                      "(work against precision), on the metrics' grid: the worst angle difference from the "
                      "reference solve over the checked runs, and `evaluate_batch`'s wall time for all runs.", "",
                      "| batch | clamp | runs (checked) | setting | error (deg) | accurate | wall time (s) | "
                      "simulated s per wall s |", "|---|---|---|---|---|---|---|---|"]
            for v in be["settings"]:
                lines.append(f"| {v['case']}, {v['duration_s']:g} s at {v['metric_rate_Hz']:.0f} Hz | {v['clamp']} | "
                             f"{v['runs']} ({v['checked_runs']}) | {v['solver']} {v['rtol']:g} | {v['error_deg']:.1e} | "
                             f"{'yes' if v['error_deg'] <= wp.ACCURACY_DEG else 'no'} | {v['s']:.2f} | "
                             f"{v['sim_s_per_s']:.0f} |")
    g = r["gradient"]
    lines += ["", f"## Gradient of a sway loss (mean q^2) with respect to {', '.join(GRAD_NAMES)}", "",
              f"Forward rollout with the smooth law: {g['forward_ms']:.2f} ms.", "",
              "| method | wall time (ms) | ratio to forward | trace + compile (s) |", "|---|---|---|---|"]
    for name, v in g["adjoints"].items():
        lines.append(f"| {name} | {v['ms']:.1f} | {v['ratio_to_forward']:.1f} | {v['compile_s']:.1f} |")
    sg = r["scipy_gradient"]
    lines.append(f"| SciPy finite differences ({sg['method']}, {sg['solves']} solves) | {1e3 * sg['s']:.0f} | | |")
    lines += ["", "Peak memory of a gradient through a 120 s solve (XLA buffer assignment: temporaries, arguments, outputs):", ""]
    for name, v in g["memory_120s_MiB"].items():
        lines.append(f"- {name}: {v:.1f} MiB")
    ga = r.get("gradient_accurate")
    if ga:
        when = f" Measured {r['work_precision_date']} (`--only work-precision`)." if "work_precision_date" in r else ""
        tried = "; ".join(f"{v['solver']} rtol {v['rtol']:g}: {v['error_rel']:.1e}" for v in ga["tried"])
        lines += ["", f"### The same gradient at the fastest setting whose gradient is accurate "
                      f"({ga.get('solver', 'none')}, rtol {ga.get('rtol', float('nan')):g})", "",
                  f"Denominator: the joint's fastest accurate forward solve ({ga['forward_solver']}, rtol "
                  f"{ga['forward_rtol']:g}) with the smooth law, {ga['forward_ms']:.2f} ms. Errors against central "
                  f"differences (relative step {GRAD_FD_STEP:g}) of the reference solve; accurate: within "
                  f"{wp.GRADIENT_RTOL:g}. Settings tried in forward mode, in the order of their rollouts' times: "
                  f"{tried}.{when}", "",
                  "| method | wall time (ms) | ratio to forward | error (relative) | trace + compile (s) |", "|---|---|---|---|---|"]
        for name, v in ga["adjoints"].items():
            lines.append(f"| {name} | {v['ms']:.1f} | {v['ratio_to_forward']:.2f} | {v['error_rel']:.1e} | {v['compile_s']:.1f} |")
    grads = gr.markdown(r.get("tuner_gradient"), r.get("identify_jacobian"))
    if grads and "gradients_date" in r:  # measured apart from the rest (`--only gradients`)
        grads[2:2] = ["", f"The tuner's gradient and the identification Jacobian were measured {r['gradients_date']} "
                      "(`python -m benchmarks --only gradients`), side by side with each other but not with the other "
                      "sections."]
    lines += grads
    lines += ["", "## Compile time in a fresh process (tracing plus XLA compilation, no run; s)", "",
              *([f"Measured {r['compile']['date']} (`python -m benchmarks --only compile`), not side by side "
                 "with the other sections.", ""] if "date" in r["compile"] else []),
              "JAX's persistent cache stores the XLA part of a program without host callbacks; tracing is "
              "redone in every process. The first three are the commands' form (`throw=False`, the status "
              "checked after the call); a traced `throw=True` run raises through a callback, which the "
              "cache does not store.", "",
              "| function | empty cache: trace | XLA | total | warm cache: trace | XLA | total |",
              "|---|---|---|---|---|---|---|"]
    for k, cold in r["compile"]["cold"].items():
        warm = r["compile"]["warm cache"][k]
        lines.append(f"| {k} | {cold['trace']:.1f} | {cold['xla']:.1f} | {cold['total']:.1f} "
                     f"| {warm['trace']:.1f} | {warm['xla']:.1f} | {warm['total']:.1f} |")
    if "identify" in r["compile"]:
        ci = r["compile"]["identify"]
        lines += ["", "`identify` on its defaults (the three synthetic records, nine parameters) in two fresh "
                  f"processes sharing one persistent cache ({ci['cache_entries']} entries after both), s:", "",
                  "| process | first call (compile and fit) | second call | final cost |", "|---|---|---|---|"]
        for label in ("empty cache", "warm cache"):
            v = ci[label]
            lines.append(f"| {label} | {v['first_call_s']:.1f} | {v['second_call_s']:.1f} | {v['cost']:.6g} |")
    if "xla_flags" in r:
        lines += xf.markdown(r["xla_flags"])
    lines += bc.markdown(r.get("cores"))
    wp_when = f", measured {r['work_precision_date']}" if "work_precision_date" in r else ""
    main_when = f" on {r['date']}" if wp_when else ""
    lines += ["", "## Headline", "",
              f"- rollout_ms: {s['rollout_ms']:.2f}" + (
                  f" (the joint's fastest accurate rollout{wp_when}; at rtol 1e-6{main_when}: "
                  f"{r['rollout']['default joint']['ms']:.2f})" if "rollout_setting" in s else ""),
              f"- speedup_vs_scipy (both at rtol 1e-6, the `rollout` table's joint run): "
              f"single {s['speedup_vs_scipy']['single']:.1f}x, batch {s['speedup_vs_scipy']['batch']:.0f}x "
              f"(float32: {s['speedup_vs_scipy']['batch_float32']:.0f}x)",
              "- throughput_sim_s_per_s: " + ", ".join(f"N={n}: {v:.0f}" for n, v in s["throughput_sim_s_per_s"].items()),
              "- throughput_sim_s_per_s_float32: " + ", ".join(f"N={n}: {v:.0f}" for n, v in s["throughput_sim_s_per_s_float32"].items()),
              f"- grad_to_forward_ratio: {s['grad_to_forward_ratio']:.1f}",
              f"- compile_s: forward {s['compile_s']['forward']:.1f}, batch {s['compile_s']['batch']:.1f}, "
              f"grad {s['compile_s']['grad']:.1f}"
              + (f", identify {s['compile_s']['identify']:.1f} (the identification Jacobian, in this process)"
                 if "identify" in s["compile_s"] else "")
              + (f"; measured {r['compile']['date']}, warm persistent cache: forward "
                 f"{s['compile_s_warm_cache']['forward']:.1f}, batch {s['compile_s_warm_cache']['batch']:.1f}, "
                 f"grad {s['compile_s_warm_cache']['grad']:.1f}" if "date" in r["compile"] else "")]
    if "accuracy_deg" in s:
        lines += [f"- at the accuracy target ({wp.ACCURACY_DEG:g} deg{wp_when}): rollout_ms {s.get('rollout_ms', float('nan')):.2f} "
                  f"({s.get('rollout_setting')}), rollout_ms_rigid {s.get('rollout_ms_rigid', float('nan')):.2f} "
                  f"({s.get('rollout_setting_rigid')}); against SciPy's fastest accurate: "
                  + ", ".join(f"{k} {v:.1f}x" for k, v in s.get("speedup_vs_scipy_accurate", {}).items()),
                  f"- throughput_sim_s_per_s_accurate (joint): {s.get('throughput_sim_s_per_s_accurate', float('nan')):.0f}; "
                  f"throughput_sim_s_per_s_rigid: {s.get('throughput_sim_s_per_s_rigid', float('nan')):.0f}",
                  "- accuracy_deg: " + ", ".join(f"{k} {v:.1e}" for k, v in s["accuracy_deg"].items())]
    if "grad_to_forward_ratio_accurate" in s:
        lines += [f"- grad_to_forward_ratio_accurate (the six-parameter gradient at the fastest setting whose "
                  f"gradient is accurate, against the fastest accurate forward solve{wp_when}): "
                  f"{s['grad_to_forward_ratio_accurate']:.2f}"]
    if "batch_grad_to_forward_ratio" in s:
        lines += [f"- batch_grad_to_forward_ratio: {s['batch_grad_to_forward_ratio']:.2f} ({s['batch_grad_method']}), "
                  f"batch_grad_peak_mib: {s['batch_grad_peak_mib']:.1f}"]
    if "batch_grad_map_engine" in s:
        e = s["batch_grad_map_engine"]
        lines += [f"- batch_grad_map_engine: forward {e['forward_ms']:.0f} ms, forward mode {e['forward_mode_ms']:.0f} ms, "
                  f"reverse {e['reverse_ms']:.0f} ms ({e['devices']} device); the faster's ratio to its own forward "
                  f"{e['ratio_to_forward']:.2f}"]
    if "batch_sim_s_per_s" in s:
        b = s["batch_sim_s_per_s"]
        lines += [f"- batch_sim_s_per_s (N = {b['n']}, metrics included, {b['engine']} engine on {b['devices']} "
                  f"devices, within 1e-3 deg on {b['lanes']} lanes): rigid {b['rigid']:,.0f} ({b['setting']['rigid']}), "
                  f"joint {b['joint']:,.0f} ({b['setting']['joint']})",
                  "- ns_per_rhs (Tsit5, rtol 1e-6): " + ", ".join(f"{c} {v['single']:.0f} single, {v['batched']:.0f} batched"
                                                                 for c, v in s["ns_per_rhs"].items()),
                  "- peak_mib_per_n: " + "; ".join(f"{c} {e}: " + ", ".join(f"N={n} {v:.1f}" for n, v in per.items())
                                                  for c, d in s["peak_mib_per_n"].items() for e, per in d.items())]
    if "jacobian_to_forward_ratio" in s:
        lines += [f"- jacobian_to_forward_ratio: {s['jacobian_to_forward_ratio']:.2f}"]
    if "accuracy_rel" in s:
        lines += ["- accuracy_rel: " + ", ".join(f"{k} {v:.1e}" for k, v in s["accuracy_rel"].items())]
    if "identify" in r:
        lines += [f"- identify_s: {s['identify_s']:.1f} warm, {s['identify_with_compile_s']:.1f} with compile; "
                  f"scipy_identify_s: {s['scipy_identify_s']:.1f}; identify_speedup_vs_scipy: "
                  f"{s['identify_speedup_vs_scipy']:.1f}x ({s['identify_speedup_vs_scipy_with_compile']:.1f}x with compile)"]
        lines += markdown_identify(r["identify"])
    lines += bt.markdown(r.get("tune"))
    return "\n".join(lines + [""])


PARTIAL = "results.partial.json"
"""A full run's results so far, written after each section (`--resume` continues from
it) and removed once results.json is written."""


def _bench_tune(args) -> dict:
    engines = [None if e == "default" else e for e in args.tune_engines.split(",")]
    committed = Path(m.__file__).parent / "resources" / "tuning" / f"gains-{bt.CONFIG}.json"
    return bt.bench_tune(engines, committed=committed, keep=Path(args.tune_keep) if args.tune_keep else None)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, batches up to N=256")
    ap.add_argument("--out", default=str(HERE), help="folder for results.json and RESULTS.md")
    ap.add_argument("--only", choices=("identify", "batch-eval", "compile", "cores", "work-precision", "tune",
                                       "engine", "gradients"),
                    help="run only this section and merge it into the folder's existing results.json")
    ap.add_argument("--batch-eval-child", metavar="SIZES", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--tune-engines", default="default",
                    help="comma-separated batch engines of the whole tune (default, map, vmap), one fresh tune each, "
                    "in this order (default: the backend's)")
    ap.add_argument("--tune-keep", metavar="DIR", help="a folder for the whole tunes' tables (default: none kept)")
    ap.add_argument("--resume", action="store_true",
                    help=f"continue a full run that stopped: keep the sections in --out's {PARTIAL}, run the rest")
    args = ap.parse_args(argv)
    if args.batch_eval_child:  # `bench_batch_eval`'s process, with one device per core
        print(json.dumps(_bench_batch_eval_here(tuple(int(n) for n in args.batch_eval_child.split(",")),
                                                args.repeats)))
        return
    out = Path(args.out)
    if args.only:  # one section, merged into the folder's existing results
        path = out / "results.json"
        if not path.is_file():
            ap.error(f"--only {args.only} merges into an existing {path}; run the full suite first")
        r = json.loads(path.read_text())
        print(f"{args.only} ...", flush=True)
        if args.only == "cores":
            r["cores"] = {**bc.bench_cores(1 if args.quick else 2), "machine": machine(),
                          "date": time.strftime("%Y-%m-%d")}
        elif args.only == "work-precision":  # the work-precision table and what stands on its picks
            repeats = 5 if args.quick else 15
            r["work_precision"] = wp.measure(base_params(), m.save_times(DURATION, RATE), repeats, median_time,
                                             scipy_repeats=1 if args.quick else 3)
            r["batch_accurate"] = bench_batch_accurate(r["work_precision"], 256 if args.quick else 4096, 3)
            r["gradient_accurate"] = bench_gradient_accurate(r["work_precision"], repeats)
            r["work_precision_date"] = time.strftime("%Y-%m-%d")
            r["work_precision_machine"] = machine()
            r["summary"].update(summarise_accurate(r))
        elif args.only == "gradients":  # the tuner's gradient and the identification Jacobian
            r["tuner_gradient"] = gr.bench_tuner(median_time, args.quick)
            r["identify_jacobian"] = gr.bench_identify_jacobian(median_time, args.quick)
            r["gradients_date"] = time.strftime("%Y-%m-%d")
            r["summary"].update(summarise_accurate(r))
        elif args.only == "engine":
            r["batch_engine"] = {**beng.bench_accurate_batch(256 if args.quick else 4096, 1 if args.quick else 3),
                                 "machine": machine()}
            r["summary"].update(summarise_engine(r["batch_engine"]))
        elif args.only == "tune":
            r["tune"] = {**_bench_tune(args), "machine": machine()}
            r["summary"].update(summarise_tune(r["tune"]))
        elif args.only == "compile":
            r["compile"] = {**bench_compile(), "machine": machine(), "date": time.strftime("%Y-%m-%d")}
            r["summary"].update(summarise_compile(r))
        elif args.only == "batch-eval":
            r["batch_eval"] = {**bench_batch_eval((256,) if args.quick else (256, 4096), 3), "machine": machine(),
                               "date": time.strftime("%Y-%m-%d"), "settings": bench_batch_eval_settings(1 if args.quick else 3)}
            r["summary"].update(summarise_batch_eval(r["batch_eval"]))
        else:
            r["identify"] = {**bi.bench_identify(args.quick), "machine": machine()}
            r["summary"].update(summarise_identify(r["identify"]))
        _write(out, r)
        return
    repeats = 5 if args.quick else 15
    sizes = (1, 16, 256) if args.quick else (1, 16, 256, 4096)
    partial = out / PARTIAL
    out.mkdir(parents=True, exist_ok=True)
    r = {"quick": args.quick, "date": time.strftime("%Y-%m-%d"), "machine": machine()}
    if args.resume:
        if not partial.is_file():
            ap.error(f"--resume continues from {partial}, which a full run writes after each section; there is none")
        r = json.loads(partial.read_text())
        if r.get("quick") != args.quick:
            ap.error(f"{partial} is from a {'quick' if r.get('quick') else 'full'} run; resume it the same way")
    states = []

    def rollout():
        roll, y = bench_rollout(repeats)
        states.append(y)
        return {"rollout": roll}

    def scipy():
        if not states:  # resumed after the rollout: its reference states again
            states.append(bench_rollout(1)[1])
        return {"scipy": bench_scipy(max(3, repeats // 3), states[0]), "scipy_gradient": bench_scipy_gradient(),
                "scipy_batch": bench_scipy_batch()}

    def batch():
        b64 = bench_batch(sizes, max(3, repeats // 3))
        b32 = bench_batch(sizes, max(3, repeats // 3), jnp.float32)
        return {"batch": b64, "batch_float32": b32, "float32_error": _float32_error(b64, b32)}

    def work_precision():
        w = wp.measure(base_params(), m.save_times(DURATION, RATE), repeats, median_time,
                       scipy_repeats=1 if args.quick else 3)
        return {"work_precision": w, "batch_accurate": bench_batch_accurate(w, max(sizes), max(3, repeats // 3)),
                "gradient_accurate": bench_gradient_accurate(w, repeats)}

    sections = [
        ("rollout", rollout),
        ("scipy", scipy),
        ("batch", batch),
        ("work against precision", work_precision),
        ("batch engine", lambda: {"batch_engine": {**beng.bench_accurate_batch(max(sizes), max(3, repeats // 5)),
                                                   "machine": machine()}}),
        ("gradient", lambda: {"gradient": bench_gradient(repeats, steps=2 * r["rollout"]["default joint"]["steps"])}),
        ("tuner gradient", lambda: {"tuner_gradient": gr.bench_tuner(median_time, args.quick),
                                    "identify_jacobian": gr.bench_identify_jacobian(median_time, args.quick)}),
        ("compile", lambda: {"compile": bench_compile()}),
        ("XLA flags", lambda: {"xla_flags": xf.bench_xla_flags(1 if args.quick else 2)}),
        ("cores", lambda: {"cores": {**bc.bench_cores(1 if args.quick else 2), "machine": machine(), "date": r["date"]}}),
        ("batch-eval", lambda: {"batch_eval": {
            **bench_batch_eval((256,) if args.quick else (256, 4096), max(3, repeats // 3)), "machine": machine(),
            "date": r["date"], "settings": bench_batch_eval_settings(max(1, repeats // 5))}}),
        ("identify", lambda: {"identify": {**bi.bench_identify(args.quick), "machine": machine()}}),
    ]
    if not args.quick:  # a whole tune takes minutes
        sections.append(("tune", lambda: {"tune": {**_bench_tune(args), "machine": machine()}}))
    for label, fn in sections:
        done = r.setdefault("_sections", [])
        if label in done:
            print(f"{label}: measured before, kept ({partial})", flush=True)
            continue
        t0 = time.perf_counter()
        print(f"{label} ...", flush=True)
        r.update(fn())
        done.append(label)
        print(f"{label}: {time.perf_counter() - t0:.0f} s", flush=True)
        _io.atomic_write(partial, json.dumps(r, indent=1) + "\n", force=True)  # a later failure loses nothing before
    del r["_sections"]
    r["summary"] = summarise(r)
    _write(out, r)
    partial.unlink()


def _on(m: dict | None) -> str:
    """' on <cpu>, <n> cores' for a section measured apart from the file's machine."""
    return f" on {m['cpu']}, {m['cores']} cores" if m else ""


def _write(out: Path, r: dict) -> None:
    """results.json, RESULTS.md and the work-precision plot, together at the end."""
    out.mkdir(parents=True, exist_ok=True)
    _io.atomic_write(out / "results.json", json.dumps(r, indent=2) + "\n", force=True)
    if "work_precision" in r:
        _io.atomic_write(out / "work_precision.png", wp.plot_png(r["work_precision"]), force=True)
    _io.atomic_write(out / "RESULTS.md", markdown(r), force=True)
    print(markdown(r))


if __name__ == "__main__":
    main()
