"""XLA's CPU emitters: the same measurements in fresh processes with and without the
flag `mtaps_jax` adds (`mtaps_jax._xla.CPU_FLAGS`), alternated so that the machine's
load falls on both alike; medians over the alternations.

`python -m benchmarks.xla_flags` prints the table; `python -m benchmarks` records it.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_SCRIPT = r"""
import dataclasses, json, sys
sys.path.insert(0, sys.argv[1])
import jax, jax.numpy as jnp
import mtaps_jax as m
from mtaps_jax import _batch
from benchmarks.__main__ import base_params, median_time, sway_loss, varied_batch, DURATION, RATE
from benchmarks import gradients as gr
out = {}
ts = m.save_times(DURATION, RATE)
run = jax.jit(lambda p: m.simulate(p, ts))
p = base_params()
out["rollout, joint (ms)"] = 1e3 * median_time(lambda: run(p), 15)
pr = dataclasses.replace(p, rigid_clamp=True)
out["rollout, rigid (ms)"] = 1e3 * median_time(lambda: run(pr), 15)
loss, x0 = sway_loss(m.SolverConfig())
g = jax.jit(jax.grad(loss))
out["reverse gradient, 6 parameters (ms)"] = 1e3 * median_time(lambda: g(x0), 5)
lf, _ = sway_loss(m.SolverConfig(adjoint="forward"))
j = jax.jit(jax.jacfwd(lf))
out["forward-mode Jacobian, 6 parameters (ms)"] = 1e3 * median_time(lambda: j(x0), 5)
b = varied_batch(256)
bf = jax.jit(lambda b: jax.vmap(lambda p: _batch.run_metrics(p, ts, jnp.zeros(8), m.SolverConfig()))(b))
m.check_status(bf(b)["status"])  # run_metrics solves with throw=False: a failed run must not be timed
out["batch N = 256, joint (s)"] = median_time(lambda: bf(b), 3, warmup=1)
tb = gr.tuner_batch(2)
tl = jax.jit(gr.tuner_loss(tb, m.SolverConfig()))
x = jnp.log(jnp.asarray(gr.TUNER_GAINS))
out["tuner batch of 8, forward (ms)"] = 1e3 * median_time(lambda: tl(x), 3, warmup=1)
print(json.dumps(out))
"""


def _one(with_flag: bool) -> dict:
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["MTAPS_XLA_DEFAULTS"] = "1" if with_flag else "0"
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(ROOT)], env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"the XLA-flag measurement ({'with' if with_flag else 'without'} the flag) failed:\n"
                           + res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_xla_flags(alternations: int = 2) -> dict:
    runs = {"with": [], "without": []}
    for _ in range(alternations):
        runs["with"].append(_one(True))
        runs["without"].append(_one(False))
    keys = list(runs["with"][0])
    med = {k: {side: statistics.median(r[k] for r in rs) for side, rs in runs.items()} for k in keys}
    return {"alternations": alternations, "median": med, "runs": runs}


def markdown(x: dict) -> list[str]:
    from mtaps_jax._xla import CPU_FLAGS

    lines = ["", f"## XLA's CPU emitters: with and without `{' '.join(CPU_FLAGS)}`", "",
             f"Fresh processes, alternated {x['alternations']} times; medians. Elastic joint, default tolerances.", "",
             "| quantity | with the flag (the default) | without | without / with |", "|---|---|---|---|"]
    for k, v in x["median"].items():
        lines.append(f"| {k} | {v['with']:.4g} | {v['without']:.4g} | {v['without'] / v['with']:.2f} |")
    return lines


if __name__ == "__main__":
    print("\n".join(markdown(bench_xla_flags(int(sys.argv[1]) if len(sys.argv) > 1 else 2))))
