"""The census of tests/cli_cases.toml through the console script: each case runs as its
own process (`_mtaps_jax_cli:main`, as `mtaps` is installed), its solve or fit not
stopped, and its exit status and stderr classified as tests/cli_cases.py classifies an
in-process run. A process still running after `TIMEOUT_S` gets a Ctrl-C (SIGINT): one
that ends with status 130 within `GRACE_S` was a long job, accepted and interrupted
cleanly (its outcome is what its stderr said until then); one that does not is a
**hang**. A process that dies of a signal is a **crash**. Cases with
`available_memory` (an in-process patch of the memory the machine has) are skipped.

A second part, the SIGINT phase study, sends a Ctrl-C to a few representative commands
at start-up, during compilation and during the solve, and records the exit status, the
time from the signal to the exit, any traceback and any output left behind.

    python tests/cli_census_subprocess.py [--limit N] [--jobs N] [--no-cases] [--no-sigint] [--out FILE.json]

Writes tests/cli_census_subprocess.json as it goes (a partial census says so), with the
compilation cache (`MTAPS_JAX_CACHE`) in one temporary folder shared by every run and
`JAX_PLATFORMS=cpu`.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import datetime
import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(ROOT), str(HERE)]

from cli_cases import DATA, Outcome, classify, load_cases, prepare_case, verdict  # noqa: E402
from cli_census import KEYS, census_key  # noqa: E402

LAUNCHER = [sys.executable, "-c", "import signal; signal.signal(signal.SIGINT, signal.SIG_DFL); "
            "import _mtaps_jax_cli; _mtaps_jax_cli.main()"]
"""The console script `mtaps` as installed (`_mtaps_jax_cli:main`), its SIGINT at the
default as in a terminal (a background job of a script ignores it); set in the child
itself, not by `Popen(preexec_fn=...)`, which may deadlock beside the census's threads."""
EXIT_INTERRUPTED = 130
INTERRUPTED = "mtaps: interrupted"
TRACEBACK = "Traceback (most recent call last)"
TIMEOUT_S = 60.0
"""s a case runs before it gets a Ctrl-C."""
GRACE_S = 2.0
"""s an interrupted process has to end with status 130 before it counts as a hang."""
LONG_JOB = ["batch-eval", "--sea", "ss3,ss4", "--control", "mtaps,hmclm", "--K", "1e3,2e3,3e3,4e3,5e3",
            "--duration", "20000", "--quiet"]
"""Minutes of solving (tests/test_cli.py's `LONG_BATCH`): still running at any timeout
of a test."""
RESULTS = HERE / "cli_census_subprocess.json"
STDERR_HEAD = 400
"""Characters of a failing case's stderr kept in the results."""


def environment(cache: Path) -> dict[str, str]:
    """The runs' environment: JAX on the CPU, the compilation cache in `cache` (shared,
    so that a computation compiled once is loaded after) and this checkout importable."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", MTAPS_JAX_CACHE=str(cache))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return env


class Run:
    """The console script on `argv` in folder `cwd`, started at once, its SIGINT at the
    default as in a terminal, its stderr read line by line as it comes (with the time
    each came, s after the start)."""

    def __init__(self, argv: list[str], cwd: Path, env: dict[str, str]):
        self.lines: list[tuple[float, str]] = []
        self.start = time.perf_counter()
        self.proc = subprocess.Popen(
            [*LAUNCHER, *argv], cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True, errors="replace")
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.perf_counter() - self.start, line))

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def stderr(self) -> str:
        return "".join(line for _, line in list(self.lines))

    def first(self, text: str) -> float | None:
        """When a line holding `text` first came on stderr, s after the start; None if none yet."""
        return next((t for t, line in list(self.lines) if text in line), None)

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def interrupt(self, grace: float) -> tuple[int | None, float]:
        """Sends SIGINT; the exit status (None if still running after `grace` s) and the
        s from the signal to the exit."""
        sent = time.perf_counter()
        self.proc.send_signal(signal.SIGINT)
        code = self.wait(grace)
        return code, time.perf_counter() - sent

    def close(self) -> None:
        """Kills the process if still running, and reads the rest of its stderr."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(10)


def run_case_subprocess(case: dict, tmp: Path, env: dict[str, str], timeout: float = TIMEOUT_S,
                        grace: float = GRACE_S) -> Outcome:
    """Runs one case through the console script in `tmp` (its files written there first,
    as `cli_cases.run_case` writes them) and classifies the outcome."""
    argv = prepare_case(case, tmp)
    run = Run(argv, tmp, env)
    try:
        code = run.wait(timeout)
        timed_out = code is None
        if timed_out:
            code, _ = run.interrupt(grace)
        wall = run.elapsed
    finally:
        run.close()
    text = run.stderr()
    if code is None:
        return Outcome("hang", None, text, False, timed_out=True, wall_s=wall)
    if code < 0:
        return Outcome("crash", code, text, False, timed_out=timed_out, signal=signal.Signals(-code).name, wall_s=wall)
    if TRACEBACK in text:
        return Outcome("traceback", code, text, False, timed_out=timed_out, wall_s=wall)
    if timed_out:
        if code != EXIT_INTERRUPTED:
            return Outcome(f"interrupt exit {code}", code, text, True, timed_out=True, wall_s=wall)
        said = "".join(line for line in text.splitlines(keepends=True) if not line.startswith(INTERRUPTED))
        return Outcome(classify(0, said), code, text, True, timed_out=True, wall_s=wall)
    return Outcome(classify(code, text), code, text, False, wall_s=wall)


STUDY: list[tuple[str, list[str]]] = [
    ("simulate 1200 s irregular", ["simulate", "--sea", "ss3-irregular", "--duration", "1200", "--csv", "sim.csv",
                                   "--plot", "sim.png"]),
    ("batch-eval small grid", ["batch-eval", "--sea", "ss3,ss4", "--control", "mtaps,hmclm", "--K", "1e3,2e3",
                               "--duration", "300", "--out", "grid"]),
    ("identify --free L1", ["identify", str(DATA / "proto_mtaps_table2.csv"), "--free", "L1", "--out", "fit.json"]),
    ("tune --quick", ["tune", "--quick", "--out", "tune"]),
    ("reproduce --quick", ["reproduce", "--quick", "--out", "report"]),
    ("operability full-scale", ["operability", "--preset", "full-scale", "--control", "none,mtaps", "--tp", "10",
                                "--heading", "120", "--seeds", "2", "--exposure", "300", "--out", "op"]),
    ("sea full-scale ss3-irregular", ["sea", "--preset", "full-scale", "--sea", "ss3-irregular", "--plot", "sea.png"]),
]
"""The SIGINT study's commands (outputs relative to the run's own empty folder)."""
PHASES = ("start-up", "compilation", "solve")
"""The study's phases. `start-up`: 0.5 s after the launch (Python and JAX importing).
`compilation`: the command's first line on stderr (`compiling and solving ...`, or
its first status: it is past its imports and checks, about to compile), else 5 s in.
`solve`: 10 s after that line, else 15 s in. Writing is not observed: each output is written to a temporary name
and renamed, too quickly to aim a signal at."""
STUDY_EXIT_S = 10.0
"""s the study waits for an exit after its Ctrl-C before it kills the process."""


def interrupt_at(argv: list[str], phase: str, cwd: Path, env: dict[str, str]) -> dict:
    """Runs `argv` in the empty folder `cwd` and sends a Ctrl-C at `phase`; what came of it."""
    run = Run(argv, cwd, env)
    trigger = "0.5 s"
    if phase == "start-up":
        run.wait(0.5)
    else:
        while (run.proc.poll() is None and run.first("compil") is None and run.elapsed < 5.0
               and not (run.lines and run.elapsed > run.lines[0][0] + 1.0)):  # a note may come first
            time.sleep(0.05)
        seen = run.first("compil")
        if seen is None and run.lines:
            seen, trigger = run.lines[0][0], f"first stderr line: {run.lines[0][1].strip()[:60]!r}"
        elif seen is not None:
            trigger = "stderr 'compiling'"
        else:
            trigger = "5 s (no stderr line)"
        if phase == "solve":
            until = (seen + 10.0) if seen is not None else 15.0
            trigger = f"10 s after {trigger}" if seen is not None else "15 s (no stderr line)"
            while run.proc.poll() is None and run.elapsed < until:
                time.sleep(0.05)
    row: dict = {"phase": phase, "trigger": trigger, "argv": argv}
    if run.proc.poll() is not None:
        run.close()
        row.update(sent_s=None, exit=run.proc.returncode, exit_s=None, traceback=TRACEBACK in run.stderr(),
                   left=sorted(p.name for p in cwd.iterdir()), note="finished before the phase",
                   stderr_tail=run.stderr().strip().splitlines()[-2:], ok=None)
        return row
    sent = run.elapsed
    code, waited = run.interrupt(STUDY_EXIT_S)
    run.close()
    text = run.stderr()
    row.update(sent_s=round(sent, 2), exit=code if code is not None else run.proc.returncode,
               exit_s=round(waited, 2) if code is not None else None, traceback=TRACEBACK in text,
               left=sorted(p.name for p in cwd.iterdir()),
               note="" if code is not None else f"no exit within {STUDY_EXIT_S:g} s: killed",
               stderr_tail=text.strip().splitlines()[-2:])
    row["ok"] = (row["exit"] == EXIT_INTERRUPTED and code is not None and waited < GRACE_S
                 and not row["traceback"] and not row["left"])
    return row


def _write(path: Path, doc: dict) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(path)


def solved(case: dict) -> dict:
    """The case as this tier judges it: run to its end, a case's `solved_expect` and
    `solved_match` (a fit or batch whose result is rightly warned on) stand for its
    `expect` and `match` (tests/cli_cases.py)."""
    if "solved_expect" not in case:
        return case
    return {**case, "expect": case["solved_expect"], "match": case.get("solved_match", "")}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description="the census of tests/cli_cases.toml through the console script")
    ap.add_argument("--limit", type=int, help="run only the first N cases")
    ap.add_argument("--no-cases", action="store_true", help="skip the census of the cases")
    ap.add_argument("--no-sigint", action="store_true", help="skip the SIGINT phase study")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--timeout", type=float, default=TIMEOUT_S)
    ap.add_argument("--shuffle", type=int, metavar="SEED",
                    help="run the cases in an order shuffled with SEED (a partial census then samples them all)")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once, each its own process (default 1)")
    ap.add_argument("--stop-after", type=float, metavar="S",
                    help="start no case after S s of the census: the results say how many ran")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs {args.jobs}: give 1 or more")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # ends the run in progress too (Run.close)
    cases = load_cases()
    if args.shuffle is not None:
        random.Random(args.shuffle).shuffle(cases)
    if args.limit is not None:
        cases = cases[:args.limit]
    doc: dict = json.loads(args.out.read_text()) if args.out.exists() else {}
    doc.update(date=datetime.date.today().isoformat(), machine=f"{platform.machine()}, {os.cpu_count()} CPUs",
               timeout_s=args.timeout, grace_s=GRACE_S)
    with tempfile.TemporaryDirectory() as tmp:
        env = environment(Path(tmp) / "jax-cache")
        if not args.no_sigint:
            rows, start = [], time.perf_counter()
            for name, command in STUDY:
                for phase in PHASES:
                    folder = Path(tmp) / f"sigint-{len(rows)}"
                    folder.mkdir()
                    row = {"command": name, **interrupt_at(command, phase, folder, env)}
                    rows.append(row)
                    print(f"sigint {name} {phase}: sent {row['sent_s']} s, exit {row['exit']} after "
                          f"{row['exit_s']} s, traceback {row['traceback']}, left {row['left']} {row['note']}",
                          flush=True)
            doc["sigint_study"] = {"rows": rows, "wall_s": round(time.perf_counter() - start, 1)}
            _write(args.out, doc)
        if not args.no_cases:
            counts: collections.Counter = collections.Counter()
            failures, long_jobs, start = [], [], time.perf_counter()
            census = doc["census"] = {"complete": False, "cases_total": len(cases), "cases_run": 0,
                                      "order": "file" if args.shuffle is None else f"shuffled, seed {args.shuffle}"}
            lock = threading.Lock()
            envs: dict = {}  # a compilation cache per job: JAX's cache entries are not written atomically, and a
            # process reading one that another is writing warns ("incomplete or truncated stream")

            def run(item):
                i, case = item
                if args.stop_after is not None and time.perf_counter() - start > args.stop_after:
                    return None
                if "available_memory" in case:
                    return "skipped"
                with lock:
                    job = threading.current_thread().name
                    if job not in envs:
                        envs[job] = env if not envs else environment(Path(tmp) / f"jax-cache-{len(envs)}")
                    own = envs[job]
                return run_case_subprocess(case, Path(tmp) / f"case{i}", own, args.timeout)

            stopped = False
            with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:  # results taken in the cases' order
                for i, (case, outcome) in enumerate(zip(cases, pool.map(run, enumerate(cases)))):
                    if outcome is None:
                        stopped = True
                        continue
                    if outcome == "skipped":
                        counts["skipped"] += 1
                        continue
                    v = verdict(solved(case), outcome)
                    counts[census_key(outcome, v)] += 1
                    entry = {"id": case["id"], "argv": case["argv"], "expect": solved(case)["expect"],
                             "match": case.get("match", ""), "got": outcome.kind, "exit": outcome.code,
                             "signal": outcome.signal, "timed_out": outcome.timed_out,
                             "wall_s": round(outcome.wall_s or 0, 1),
                             "messages": [line[:STDERR_HEAD] for line in outcome.stderr.splitlines()
                                          if line.startswith("mtaps:")][:6],
                             "stderr_head": outcome.stderr.strip()[:STDERR_HEAD]}
                    if outcome.timed_out:
                        counts["timed out"] += 1
                        long_jobs.append({k: entry[k] for k in ("id", "argv", "got", "exit", "wall_s")})
                    if v != "pass":
                        failures.append({"verdict": v, **entry})
                    print(f"{i + 1}/{len(cases)} {v} {outcome.kind} exit {outcome.code} {outcome.wall_s:.1f} s"
                          f"{' (timed out)' if outcome.timed_out else ''}: {' '.join(case['argv'])[:100]}", flush=True)
                    census.update(cases_run=i + 1, wall_s=round(time.perf_counter() - start, 1), jobs=args.jobs,
                                  counts={k: counts.get(k, 0) for k in (*KEYS, "hang", "crash", "skipped", "timed out")},
                                  other={k: n for k, n in counts.items()
                                         if k not in (*KEYS, "hang", "crash", "skipped", "timed out")},
                                  failures=failures, timed_out=long_jobs)
                    _write(args.out, doc)
            if not stopped:
                census["complete"] = True
                census["cases_run"] = len(cases)
            _write(args.out, doc)
            print(json.dumps(census["counts"]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
