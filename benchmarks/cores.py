"""The tuner's and `batch-eval`'s batches on one CPU device and on one per core: the
same measurements in fresh processes with `--xla_force_host_platform_device_count` 1
and the machine's cores (`mtaps_jax._xla.apply_cpu_devices`, which the console scripts
set), alternated so that the machine's load falls on both alike; medians over the
alternations.

The full-scale ss3 MTAPS row of the default tune (`mtaps_jax/resources/tuning/full-scale.toml`: 64
members in both scenarios, 60 s runs, the 0.2 s winch) at its tuned gains (`GAINS`): a
refinement step (the smooth measures' forward-mode Jacobian over the 128 runs), the
exact law's robust values of 8 candidate gain sets, and a verification (256 new
members, both scenarios, 120 s on the metrics' grid). Then `batch-eval`'s path
(`analysis.batch.evaluate_batch`, sharded over the devices) on the speed benchmarks' varied
batch of `BATCH_RUNS` 60 s prototype runs (gains, controls and sea phases varying) on
the metrics' grid.

`python -m benchmarks.cores [ALTERNATIONS]` prints the table; `python -m benchmarks`
records it (`--only cores` alone).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GAINS = {"K": 823851.0, "B": 1666608.0}
"""The full-scale ss3 MTAPS row's gains as tuned on one device, rounded (the table tuned
on two devices has K and B within 0.1 % of them: docs/tuning.md)."""
BATCH_RUNS = 1024
"""Runs of the `batch-eval` measurement, chunked as `batch-eval` chunks them
(`analysis.batch.chunk_size`)."""

_SCRIPT = r"""
import json, os, statistics, sys, time
import numpy as np
import jax
import benchmarks  # float64 and the commands' CPU settings, as every benchmark runs
from mtaps_jax import tuning as T

def timed(fn, repeats):
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = os.times(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        c1 = os.times()
        cpus.append(c1.user - c0.user + c1.system - c0.system)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus)}

gains = json.loads(sys.argv[1])
problem = T.Problem()
tuner = T.Tuner(problem, "ss3", "mtaps", {})
x = tuner.x_of(gains)
xs = np.stack([x + 0.05 * k for k in range(8)])
out = {"devices": jax.device_count()}
out["refinement step"] = timed(lambda: tuner.value_and_jacobian(x), 3)
out["robust values, 8 sets"] = timed(lambda: tuner.robust(xs), 2)
out["verification, 256 members"] = timed(lambda: T.verify(problem, "ss3", "mtaps", gains, ideal=False), 1)

import jax.numpy as jnp
from benchmarks.__main__ import DURATION, varied_batch
from mtaps_jax.analysis import batch as _batch
from mtaps_jax.analysis import metrics as _metrics
runs = int(sys.argv[2])
b = varied_batch(runs)
ts = _metrics.metric_times(DURATION, _metrics.metric_rate(b)[0])
out[f"batch-eval, {runs:,} prototype runs"] = timed(
    lambda: jax.block_until_ready(_batch.evaluate_batch(b, ts, jnp.zeros(8))), 1)
print(json.dumps(out))
"""


def _one(devices: int) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    res = subprocess.run([sys.executable, "-c", _SCRIPT, json.dumps(GAINS), str(BATCH_RUNS)], env=env, capture_output=True, text=True,
                         cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"the {devices}-device measurement failed:\n" + res.stderr[-3000:])
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if out["devices"] != devices:
        raise RuntimeError(f"asked for {devices} CPU devices, XLA made {out['devices']}")
    return out


def bench_cores(alternations: int = 2, cores: int | None = None) -> dict:
    from mtaps_jax._xla import cpu_cores

    cores = cores or cpu_cores()
    runs = {"1": [], str(cores): []}
    for _ in range(alternations):
        for d in (1, cores):
            runs[str(d)].append(_one(d))
    keys = [k for k in runs["1"][0] if k != "devices"]
    med = {k: {d: {f: statistics.median(r[k][f] for r in rs) for f in ("wall_s", "cpu_s")} for d, rs in runs.items()}
           for k in keys}
    return {"alternations": alternations, "cores": cores, "gains": GAINS, "median": med, "runs": runs}


SPREAD_WARN = 1.3
"""Largest to smallest wall time of one call over the alternations, per device count,
above which the table flags the row: the machine's load changed while it was measured
(a loaded two-core machine starves one process of a core), and that row's speed-up
says more about the load than about the devices."""


def spread(x: dict, key: str, devices: str) -> float:
    """Largest over smallest wall time of call `key` on `devices` across the runs."""
    walls = [r[key]["wall_s"] for r in x["runs"][devices]]
    return max(walls) / min(walls)


def markdown(x: dict | None) -> list[str]:
    if not x:
        return []
    c = str(x["cores"])
    lines = ["", f"## The tuner's and batch-eval's batches on one CPU device and on {c} (one per core)", "",
             f"Measured {x.get('date', '')}: fresh processes, alternated {x['alternations']} times; medians. The "
             "full-scale ss3 MTAPS row of the default tune at K = {K:,.0f} N/rad, B = {B:,.0f} N s/rad, and "
             "`batch-eval`'s path on the varied prototype batch (`benchmarks/cores.py`).".format(**x["gains"]),
             "CPU time is user plus system time of the process over the same call; spread is the largest over the "
             "smallest wall time across the alternations.", "",
             f"| call | 1 device: wall (s) | CPU (s) | spread | {c} devices: wall (s) | CPU (s) | spread | speed-up |",
             "|---|---|---|---|---|---|---|---|"]
    noisy = []
    for k, v in x["median"].items():
        a, b = v["1"], v[c]
        sa, sb = spread(x, k, "1"), spread(x, k, c)
        flag = " (load changed)" if max(sa, sb) > SPREAD_WARN else ""
        if flag:
            noisy.append(k)
        lines.append(f"| {k} | {a['wall_s']:.2f} | {a['cpu_s']:.2f} | {sa:.2f} | {b['wall_s']:.2f} | "
                     f"{b['cpu_s']:.2f} | {sb:.2f} | {a['wall_s'] / b['wall_s']:.2f}x{flag} |")
    if noisy:
        lines += ["", f"**Not to be trusted:** {', '.join(noisy)}: a wall time moved by more than "
                  f"{SPREAD_WARN:g}x between alternations, so the machine's load changed during the measurement; "
                  "rerun on a quiet machine (more alternations narrow it)."]
    return lines


if __name__ == "__main__":
    print("\n".join(markdown(bench_cores(int(sys.argv[1]) if len(sys.argv) > 1 else 2))))
