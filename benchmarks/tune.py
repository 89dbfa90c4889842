"""A whole tune, timed as a user runs it: `tune --config CONFIG` in a fresh process
with an empty compilation cache (`MTAPS_JAX_CACHE` pointed at a new folder), once per
batch engine asked, one after another (`python -m benchmarks --only tune`). Records the
process's wall time, the tune's own clock and each row's stages (screen, refine,
verify, nominal), its exit status and each row's figures, so that two engines' tables
can be set side by side (every row within `ROW_POINTS` of the other's reductions)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = "full-scale"
"""The packaged configuration the benchmark tunes (`tune --config`)."""
ROW_POINTS = 0.5
"""Percentage points: how far a row's nominal and worst mean reductions may lie from
the other engine's (or the committed table's) for the two tables to count as the
same result."""
FIGURES = ("K", "B", "Ki", "Ko", "reduction_mean_pct", "worst_reduction_mean_pct", "worst_transient_settling_s")


def run_tune(config: str, engine: str | None, out: Path) -> dict:
    """`tune --config config [--engine engine] --out out/gains` in a fresh process with an
    empty compilation cache: wall time, exit status, the tune's clock and its rows'
    stages and figures."""
    with tempfile.TemporaryDirectory(prefix="mtaps-tune-cache-") as cache:
        env = dict(os.environ, MTAPS_JAX_CACHE=cache)
        cmd = [sys.executable, "-c", "import _mtaps_jax_cli; _mtaps_jax_cli.main()", "tune", "--config", config,
               "--out", str(out / "gains"), "--force", "--quiet"] + (["--engine", engine] if engine else [])
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    doc_path = out / "gains.json"
    if proc.returncode not in (0, 5) or not doc_path.is_file():  # 5: a row still violates a constraint
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    doc = json.loads(doc_path.read_text())
    rows = [{"sea": r["sea"], "kind": r["kind"], "stages_s": r["stages_s"], **{k: r.get(k) for k in FIGURES}}
            for r in doc["rows"]]
    return {"engine": doc["config"]["problem"]["search"]["engine"], "wall_s": wall, "tune_clock_s": doc["wall_s"],
            "exit_status": proc.returncode, "rows": rows}


def compare(rows, other) -> float:
    """The largest gap, in points, between two tables' nominal and worst mean
    reductions, row by row (matched by sea and kind)."""
    by = {(r["sea"], r["kind"]): r for r in other}
    gaps = [abs(r[k] - by[(r["sea"], r["kind"])][k]) for r in rows if (r["sea"], r["kind"]) in by
            for k in ("reduction_mean_pct", "worst_reduction_mean_pct")]
    return max(gaps, default=float("nan"))


def bench_tune(engines=(None,), config: str = CONFIG, committed: Path | None = None,
               keep: Path | None = None) -> dict:
    """`run_tune` for each of `engines` (None: the backend's default), one after
    another, and each table's largest gap to the committed one (`compare`); `keep`, a
    folder, gets each run's table files as `gains-CONFIG-ENGINE.*`."""
    runs = []
    for engine in engines:
        with tempfile.TemporaryDirectory(prefix="mtaps-tune-") as out:
            print(f"  tune --config {config} --engine {engine or 'default'} ...", flush=True)
            runs.append(run_tune(config, engine, Path(out)))
            print(f"  {runs[-1]['engine']}: {runs[-1]['wall_s']:.0f} s", flush=True)
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                for f in Path(out).glob("gains*"):
                    if f.is_file():
                        shutil.copy2(f, keep / f.name.replace("gains", f"gains-{config}-{runs[-1]['engine']}", 1))
    if committed is not None and committed.is_file():
        ref = [r for r in json.loads(committed.read_text())["rows"]]
        for run in runs:
            run["gap_to_committed_points"] = compare(run["rows"], ref)
    return {"config": config, "runs": runs, "row_points": ROW_POINTS, "date": time.strftime("%Y-%m-%d")}


def markdown(r: dict | None) -> list[str]:
    """RESULTS.md's section on a whole tune, and the `earlier` runs kept beside it
    (each a note, its date and its runs: the same tune by an earlier version of the
    code)."""
    if not r:
        return []
    lines = ["", f"## A whole tune: `tune --config {r['config']}`", "",
             f"Measured {r['date']} (`python -m benchmarks --only tune`): a fresh process per engine, an empty "
             "compilation cache, alone on the machine. Stages are the tune's own clock, summed over its rows.", "",
             *_runs_table(r["runs"], r["row_points"])]
    for earlier in r.get("earlier", ()):
        lines += ["", f"{earlier['note']} (measured {earlier['date']}):", "",
                  *_runs_table(earlier["runs"], r["row_points"])]
    return lines


def _runs_table(runs, row_points: float) -> list[str]:
    lines = ["| engine | process s | tune's clock s | screen s | refine s | verify s | nominal s | exit | "
             f"largest gap to the table committed when it ran, points (within {row_points:g}?) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for run in runs:
        st = {k: sum(row["stages_s"].get(k, 0.0) for row in run["rows"])
              for k in ("screen_s", "refine_s", "verify_s", "nominal_s")}
        gap = run.get("gap_to_committed_points")
        gap_text = "-" if gap is None else f"{gap:.2f} ({'yes' if gap <= row_points else 'no'})"
        lines.append(f"| {run['engine']} | {run['wall_s']:.0f} | {run['tune_clock_s']:.0f} | {st['screen_s']:.0f} | "
                     f"{st['refine_s']:.0f} | {st['verify_s']:.0f} | {st['nominal_s']:.0f} | {run['exit_status']} | "
                     f"{gap_text} |")
    return lines
