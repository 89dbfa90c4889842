"""Every example in README.md runs as written: the library's Python block in a fresh
process (float64 off until its own line), each command line through the real
`mtaps`/`tune` entry point from a folder holding the repository's `data/` and
`tuning/`. The quick commands run to the end and write what they name; the long
jobs (a fit of three records, a tune, the reproduction, an operability chart) run every check of their
input up to their solve, which is stopped there (their full runs are the committed
results the README links to)."""

import contextlib
import io
import re
import shlex
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest
from cli_cases import WouldRun, _stop

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
SETUP = ("python3 -m venv", "python -m pytest")
"""The quick start's install and test lines: CI runs those themselves."""
LONG_JOBS = {
    "identify": "mtaps_jax.identification.identify.least_squares",
    "tune": "mtaps_jax.tuning.table.tune_rows",
    "reproduce": "mtaps_jax.paper.reproduce.reproduce",
    "operability": "mtaps_jax.analysis.operability.chart",
}
"""The jobs stopped at their solve, by the function each calls for it. `identify
--table2` runs to the end."""


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def _command_lines() -> list[str]:
    lines = []
    for block in _blocks("bash"):
        text = re.sub(r"\\\n\s*", " ", block)
        for line in text.splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#") and not line.startswith(SETUP):
                lines.append(line)
    return lines


COMMANDS = _command_lines()


def test_the_readme_has_its_examples():
    assert len(_blocks("python")) == 1
    assert {shlex.split(c)[1] if c.startswith("mtaps ") else shlex.split(c)[0] for c in COMMANDS} >= {
        "simulate", "batch-eval", "identify", "tune", "reproduce"}


@pytest.mark.slow
def test_the_library_example_runs_as_written(tmp_path):
    r = subprocess.run([sys.executable, "-c", _blocks("python")[0]], cwd=tmp_path, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]


@pytest.mark.parametrize("command", COMMANDS)
def test_a_command_line_runs_as_written(command, tmp_path, monkeypatch):
    from mtaps_jax.cli import main, tune

    for folder in ("data",):  # the records the examples name; the rest ships in the package
        (tmp_path / folder).symlink_to(ROOT / folder)
    monkeypatch.chdir(tmp_path)
    argv = shlex.split(command)
    entry, args = (main, argv[1:]) if argv[0] == "mtaps" else (tune, argv[1:])
    job = "tune" if argv[0] == "tune" else args[0]
    stops = job in LONG_JOBS and "--table2" not in args
    err = io.StringIO()
    with contextlib.ExitStack() as stack:
        if stops:
            stack.enter_context(mock.patch(LONG_JOBS[job], _stop))
        stack.enter_context(contextlib.redirect_stderr(err))
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
        try:
            code = entry(args)
        except WouldRun:
            code = "reached its solve"
    assert code == ("reached its solve" if stops else 0), err.getvalue()[-3000:]
    if not stops:  # every file the command names was written
        named = [a for flag, a in zip(args, args[1:]) if flag in ("--csv", "--plot", "--out")]
        for name in named:
            assert any(p.name.startswith(Path(name).name) for p in tmp_path.iterdir()), name
