"""What importing the package leaves to the program: one 60 s prototype rollout (the
headline's settings: the elastic joint with ros34pw2 at rtol 1e-3, the rigid clamp
with dopri8 at rtol 3e-3), after compilation, in fresh processes set up four ways,
alternated so that the machine's load falls on every setting alike; medians over the
alternations of each process's median of 15 calls.

- console scripts: `commands.configure_process()`, what `mtaps` and `tune` run first;
- configure_cpu: a library program that calls `mtaps_jax.configure_cpu()`;
- import, COMPILER_OPTIONS: importing only, the program's jit given
  `compiler_options=mtaps_jax.COMPILER_OPTIONS`;
- import only: importing only, a plain `jax.jit`.

    python -m benchmarks.import_settings [--rounds 3] [--out benchmarks/import_settings.json]

Prints a Markdown table and writes the medians, the machine and the date as JSON;
docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

from mtaps_jax.analysis.files import atomic_write

SETTINGS = ("console scripts", "configure_cpu", "import, COMPILER_OPTIONS", "import only")

_SCRIPT = r"""
import dataclasses, json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import mtaps_jax as m
setting = sys.argv[1]
if setting == "console scripts":
    from mtaps_jax import commands
    commands.configure_process()
elif setting == "configure_cpu":
    m.configure_cpu(devices=False)
options = m.COMPILER_OPTIONS if setting != "import only" else {}
ts = m.save_times(60.0, 10.0)
base = m.preset("prototype", "stewart-table2", "mtaps")
out = {}
for name, rigid, solver in (("joint", False, m.SolverConfig(solver="ros34pw2", rtol=1e-3, atol=1e-6)),
                            ("rigid", True, m.SolverConfig(solver="dopri8", rtol=3e-3, atol=3e-6))):
    p = dataclasses.replace(base, rigid_clamp=rigid)
    run = jax.jit(lambda p, solver=solver: m.simulate(p, ts, solver=solver, throw=False).q, compiler_options=options)
    jax.block_until_ready(run(p))
    times = []
    for _ in range(15):
        t = time.perf_counter()
        jax.block_until_ready(run(p))
        times.append(time.perf_counter() - t)
    out[name] = 1e3 * sorted(times)[len(times) // 2]
print(json.dumps(out))
"""


def _one(setting: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MTAPS_XLA_DEFAULTS")}
    res = subprocess.run([sys.executable, "-c", _SCRIPT, setting], env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"the measurement for {setting!r} failed:\n" + res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_import_settings(rounds: int = 3) -> dict:
    runs = {s: [] for s in SETTINGS}
    for _ in range(rounds):
        for s in SETTINGS:
            runs[s].append(_one(s))
    return {s: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for s, rs in runs.items()}


def table(res: dict) -> str:
    base = res["console scripts"]
    lines = ["| setting | joint rollout (ms) | / console scripts | rigid rollout (ms) | / console scripts |",
             "|---|---|---|---|---|"]
    for s, r in res.items():
        lines.append(f"| {s} | {r['joint']:.2f} | {r['joint'] / base['joint']:.2f} | {r['rigid']:.2f} | "
                     f"{r['rigid'] / base['rigid']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the four settings (default 3)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "import_settings.json"),
                    help="the JSON result (default benchmarks/import_settings.json)")
    args = ap.parse_args(argv)
    res = bench_import_settings(args.rounds)
    doc = {"date": datetime.date.today().isoformat(), "machine": platform.processor() or platform.machine(),
           "cores": os.cpu_count(), "rounds": args.rounds, "unit": "ms, median of 15 calls after compilation",
           "settings": res}
    atomic_write(args.out, json.dumps(doc, indent=1) + "\n", force=True)
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
