"""The cost of a tabulated sea: wall time (after compilation) and solver steps under
a regular sea as `ShipMotion`, the same sea tabulated, and the irregular presets (256
harmonics, tabulated), each with its own compilation, in three settings, each in a
fresh process:

- one rollout on both cores (XLA's default thread pool),
- one rollout pinned to one core (`os.sched_setaffinity` before JAX starts),
- a vmapped batch of `--batch` rollouts of `simulate` (gains spread 0.5 to 2 times
  K) on both cores; `batch-eval` and `tune` vmap runs reduced to metrics instead.

    python -m benchmarks.seas [--duration 300] [--preset full-scale] [--batch 64]

Prints a markdown table per setting; docs/seas.md quotes the result. Why the first
setting differs from the others: docs/seas.md, "Cost".
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = (("one rollout, 2 cores", "single", False), ("one rollout, 1 core", "single", True),
            ("batch, 2 cores", "batch", False))
REPEATS = 7


def _cases(duration: float, preset: str):
    import mtaps_jax as m
    from mtaps_jax.sea import states as _seas

    regular = _seas.parse_sea("ss3", preset)
    return m, [
        ("ss3, ShipMotion", regular.ship_motion()),
        ("ss3, tabulated", _seas.tabulate(regular, duration)),
        ("ss3-irregular, tabulated", _seas.motion(_seas.parse_sea("ss3-irregular", preset), duration)),
        ("ss4-irregular, tabulated", _seas.motion(_seas.parse_sea("ss4-irregular", preset), duration)),
    ]


def measure(duration: float, preset: str, kind: str, batch: int) -> list[dict]:
    """One setting's rows (run in the process that measures them)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from benchmarks.__main__ import median_time

    m, cases = _cases(duration, preset)
    ts = m.save_times(duration, 10.0)
    compiled = []
    for name, motion in cases:
        p = m.with_sea(m.preset(preset, "ss3", "mtaps"), motion)
        if kind == "batch":
            scale = jnp.linspace(0.5, 2.0, batch)
            p = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *jnp.shape(x))), p)
            p = dataclasses.replace(p, taglines=dataclasses.replace(p.taglines, K=scale * p.taglines.K))
            run = jax.jit(jax.vmap(lambda q: m.simulate(q, ts).num_steps))
        else:
            run = jax.jit(lambda q: m.simulate(q, ts).num_steps)
        t0 = time.perf_counter()
        steps = jax.block_until_ready(run(p))
        compiled.append((name, run, p, time.perf_counter() - t0, int(jnp.sum(steps))))
    walls = {name: [] for name, *_ in compiled}
    for _ in range(REPEATS):  # interleaved, so that a busy machine slows every case alike
        for name, run, p, *_ in compiled:
            walls[name].append(median_time(lambda: run(p), repeats=1, warmup=0))
    return [{"sea": name, "wall_ms": 1e3 * statistics.median(walls[name]), "steps": steps, "first_call_s": first}
            for name, _, _, first, steps in compiled]


def _child(args):
    if args.one_core:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    print(json.dumps(measure(args.duration, args.preset, args.kind, args.batch)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--preset", default="full-scale")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--kind", choices=("single", "batch"), help=argparse.SUPPRESS)
    ap.add_argument("--one-core", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.kind:
        return _child(args)
    common = ["--duration", str(args.duration), "--preset", args.preset, "--batch", str(args.batch)]
    print(f"{args.preset}, MTAPS, {args.duration:g} s, float64, rtol 1e-6; medians of {REPEATS} interleaved "
          "calls after compilation; each setting in a fresh process\n")
    for title, kind, one_core in SETTINGS:
        cmd = [sys.executable, "-m", "benchmarks.seas", *common, "--kind", kind] + (["--one-core"] if one_core else [])
        out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
        rows = json.loads(out.strip().splitlines()[-1])
        base = rows[0]["wall_ms"]
        print(f"**{title}**" + (f" ({args.batch} runs)" if kind == "batch" else "") + "\n")
        print("| sea | wall time (ms) | ratio to ShipMotion | solver steps | first call incl. compile (s) |")
        print("|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['sea']} | {r['wall_ms']:.1f} | {r['wall_ms'] / base:.2f} | {r['steps']} | "
                  f"{r['first_call_s']:.1f} |")
        print()


if __name__ == "__main__":
    main()
