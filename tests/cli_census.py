"""Census of the command line's answers to tests/cli_cases.toml: how many inputs get a
clear error, a warning, a valid run, a traceback, or are silently accepted (an error
or a warning was due and none came), and which cases do not get what they expect.

    python tests/cli_census.py [--verbose]

tests/cli_census_subprocess.py runs the same cases through the console script, one
process each, and counts hangs and crashes too.
"""

from __future__ import annotations

import collections
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from cli_cases import Outcome, load_cases, run_case, verdict  # noqa: E402

KEYS = ("clear errors", "warnings", "valid runs", "traceback", "silent", "mismatch")
"""The census's counts, in the order it prints them."""


def census_key(outcome: Outcome, v: str) -> str:
    """The count a case's outcome falls in: what a passing case got (a clear error, a
    warning, a valid run), else its verdict (`traceback`, `silent`, `mismatch`, and in
    a subprocess `hang`, `crash`)."""
    if v != "pass":
        return v
    return {"error": "clear errors", "warning": "warnings", "ok": "valid runs"}.get(outcome.kind, outcome.kind)


def main(argv) -> int:
    cases = load_cases()
    counts, bad = collections.Counter(), []
    with tempfile.TemporaryDirectory() as tmp:
        for i, case in enumerate(cases):
            outcome = run_case(case, Path(tmp) / f"case{i}")
            v = verdict(case, outcome)
            counts[census_key(outcome, v)] += 1
            if v != "pass":
                bad.append((case, outcome, v))
    print(f"{len(cases)} cases in tests/cli_cases.toml")
    for key in KEYS:
        print(f"  {key:14s} {counts.get(key, 0)}")
    for case, outcome, v in bad:
        print(f"{v}: {' '.join(case['argv'])}: expected {case['expect']} {case.get('match', '')!r}, got "
              f"{outcome.kind} (exit {outcome.code}): "
              f"{outcome.stderr.strip()[-300:] if '--verbose' in argv else outcome.stderr.strip()[:200]}")
    return 1 if counts.get("traceback") or counts.get("silent") or counts.get("mismatch") else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
