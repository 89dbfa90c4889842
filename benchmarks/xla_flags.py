"""XLA's CPU runtime and emitters: the same measurements in fresh processes with the
settings `mtaps_jax.configure_cpu` adds (`mtaps_jax._xla.CPU_FLAGS` and `BACKEND_OPTIONS`), without
the backend option, and without either, alternated so that the machine's load falls
on every setting alike; medians over the alternations.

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
import dataclasses, json, sys, time
sys.path.insert(0, sys.argv[1])
import jax, jax.numpy as jnp
import mtaps_jax as m
from mtaps_jax.analysis import batch as _batch
from benchmarks.__main__ import base_params, median_time, sway_loss, varied_batch, DURATION, RATE
from benchmarks import gradients as gr
out = {}
def first_call(f):
    t = time.perf_counter()
    jax.block_until_ready(f())
    return time.perf_counter() - t
ts = m.save_times(DURATION, RATE)
run = jax.jit(lambda p: m.simulate(p, ts))
p = base_params()
out["rollout, joint, first call (s)"] = first_call(lambda: run(p))
out["rollout, joint (ms)"] = 1e3 * median_time(lambda: run(p), 15)
pr = dataclasses.replace(p, rigid_clamp=True)
out["rollout, rigid (ms)"] = 1e3 * median_time(lambda: run(pr), 15)
loss, x0 = sway_loss(m.SolverConfig())
g = jax.jit(jax.grad(loss))
out["reverse gradient, 6 parameters (ms)"] = 1e3 * median_time(lambda: g(x0), 5)
lf, _ = sway_loss(m.SolverConfig(adjoint="forward"))
j = jax.jit(jax.jacfwd(lf))
out["forward-mode Jacobian, first call (s)"] = first_call(lambda: j(x0))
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


def settings() -> dict[str, str]:
    """The compared settings' XLA_FLAGS, the default first."""
    from mtaps_jax._xla import CPU_FLAGS, merged_flags

    return {"default": merged_flags("")[0], "without the loop option": " ".join(CPU_FLAGS), "without either": ""}


def _one(flags: str) -> dict:
    env = dict(os.environ, XLA_FLAGS=flags, MTAPS_XLA_DEFAULTS="0")
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(ROOT)], env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"the XLA-flag measurement with XLA_FLAGS={flags!r} failed:\n" + res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_xla_flags(alternations: int = 2) -> dict:
    named = settings()
    runs = {name: [] for name in named}
    for _ in range(alternations):
        for name, flags in named.items():
            runs[name].append(_one(flags))
    keys = list(runs["default"][0])
    med = {k: {name: statistics.median(r[k] for r in rs) for name, rs in runs.items()} for k in keys}
    return {"alternations": alternations, "settings": named, "median": med, "runs": runs}


def markdown(x: dict) -> list[str]:
    names = list(x.get("settings", {"with": "", "without": ""}))  # results before the loop option: two settings
    base, others = names[0], names[1:]
    lines = ["", "## XLA's CPU runtime and emitters: the settings `configure_cpu` adds, and without them", "",
             f"Fresh processes, alternated {x['alternations']} times; medians. Elastic joint, default tolerances.", ""]
    lines += [f"- {name}: `XLA_FLAGS={flags}`" for name, flags in x.get("settings", {}).items()] + [""]
    lines += ["| quantity | " + " | ".join(names) + " | " + " | ".join(f"{n} / {base}" for n in others) + " |",
              "|---|" + "---|" * (2 * len(names) - 1)]
    for k, v in x["median"].items():
        lines.append(f"| {k} | " + " | ".join(f"{v[n]:.4g}" for n in names) + " | "
                     + " | ".join(f"{v[n] / v[base]:.2f}" for n in others) + " |")
    return lines


if __name__ == "__main__":
    print("\n".join(markdown(bench_xla_flags(int(sys.argv[1]) if len(sys.argv) > 1 else 2))))
