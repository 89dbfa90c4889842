"""The cost of a tabulated sea: one rollout's wall time (after compilation) and
solver steps under a regular sea as `ShipMotion`, the same sea tabulated, and the
irregular presets (256 harmonics, tabulated), each with its own compilation.

    python -m benchmarks.seas [--duration 300] [--preset full-scale]

Prints a markdown table; docs/seas.md quotes its result.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax

from benchmarks.__main__ import median_time


def main(argv=None):
    import mtaps_jax as m
    from mtaps_jax import _seas

    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--preset", default="full-scale")
    args = ap.parse_args(argv)
    ts = m.save_times(args.duration, 10.0)
    rows = []
    regular = _seas.parse_sea("ss3", args.preset)
    cases = [
        ("ss3, ShipMotion", regular.ship_motion()),
        ("ss3, tabulated", _seas.tabulate(regular, args.duration)),
        ("ss3-irregular, tabulated", _seas.motion(_seas.parse_sea("ss3-irregular", args.preset), args.duration)),
        ("ss4-irregular, tabulated", _seas.motion(_seas.parse_sea("ss4-irregular", args.preset), args.duration)),
    ]
    compiled = []
    for name, motion in cases:
        p = m.with_sea(m.preset(args.preset, "ss3", "mtaps"), motion)
        run = jax.jit(lambda q: m.simulate(q, ts).q)
        t0 = time.perf_counter()
        jax.block_until_ready(run(p))
        compiled.append((name, run, p, time.perf_counter() - t0))
    walls = {name: [] for name, *_ in compiled}
    for _ in range(7):  # interleaved, so that a busy machine slows every case alike
        for name, run, p, _ in compiled:
            walls[name].append(median_time(lambda: run(p), repeats=1, warmup=0))
    for name, run, p, compile_s in compiled:
        rows.append((name, statistics.median(walls[name]), int(m.simulate(p, ts).num_steps), compile_s))
    base = rows[0][1]
    print(f"{args.preset}, MTAPS, {args.duration:g} s, float64, rtol 1e-6; medians of 7 interleaved calls after compilation\n")
    print("| sea | wall time (ms) | ratio to ShipMotion | solver steps | first call incl. compile (s) |")
    print("|---|---|---|---|---|")
    for name, wall, steps, compile_s in rows:
        print(f"| {name} | {1e3 * wall:.1f} | {wall / base:.2f} | {steps} | {compile_s:.1f} |")


if __name__ == "__main__":
    main()
