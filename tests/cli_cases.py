"""Runs one case of tests/cli_cases.toml in-process and classifies its outcome.

A case gives `argv` (with `{tmp}`, a fresh folder, and `{data}`, the committed
records, substituted), its expected outcome `expect` (`error`: exit 2 with one line
`mtaps: error: ...`; `warning`: a `mtaps: warning: ...` line, exit 0 or 4 under
`--strict`; `ok`: exit 0 without a warning) and `match`, text the message must hold.
Optional: `files` ({name: text} written into `{tmp}` first), `record_meta` (a sidecar,
JSON text, for `{tmp}/rec.csv`, a copy of a committed record), `record_meta_patch`
(fields merged into that record's own sidecar), `available_memory` (bytes: the memory
the machine is taken to have available, `mtaps_jax._memory.available_bytes`) and
`run = true` for the few cases that simulate. Other cases stop where the command would start its solve or fit
(`WouldRun`): what got that far was accepted. `solved_expect` and `solved_match`, where
given, are the outcome of the case run to its end (tests/cli_census_subprocess.py):
a fit or batch whose result is rightly warned on (a 2 s record's residuals, a few
seeds' scatter) where this tier, stopping before it, sees no warning.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
import tomllib
import traceback
from pathlib import Path
from unittest import mock

ROOT = Path(__file__).resolve().parent.parent
CASES_FILE = Path(__file__).with_name("cli_cases.toml")
DATA = ROOT / "data" / "synthetic"
RECORD = DATA / "proto_mtaps_table2.csv"
"""The record the sidecar cases copy (short: the fit stops before it starts)."""


class WouldRun(Exception):
    """Raised where a command starts its solve or fit, in a case that does not run."""


def load_cases(path=CASES_FILE) -> list[dict]:
    cases = tomllib.loads(Path(path).read_text())["case"]
    for i, c in enumerate(cases):
        c.setdefault("id", f"{i:03d}-{'-'.join(c['argv'][:3])}")
    return cases


@dataclasses.dataclass(frozen=True)
class Outcome:
    kind: str  # error | warning | ok | traceback | exit N | unclear; hang | crash (a subprocess)
    code: int | None
    stderr: str
    would_run: bool
    timed_out: bool = False
    """A subprocess still running at its timeout, which ended cleanly on a Ctrl-C: its
    kind is what its stderr said until then (an accepted long job)."""
    signal: str | None = None
    """The signal a crashed subprocess died of."""
    wall_s: float | None = None


SHORT_RECORD_LINES = 201
"""Lines kept of `RECORD` for `{short}` (header and 2 s at 100 Hz): enough for a record,
and quick to read and check."""


def _short_record(path: Path) -> None:
    lines = RECORD.read_text().splitlines(keepends=True)[:SHORT_RECORD_LINES]
    path.write_text("".join(lines))
    shutil.copy(RECORD.with_name(RECORD.name + ".json"), path.with_name(path.name + ".json"))


def _stop(*args, **kwargs):
    raise WouldRun


def prepare_case(case: dict, tmp: Path) -> list[str]:
    """Writes the case's files into `tmp` (made if missing) and returns its argv with
    `{tmp}`, `{data}` and `{short}` substituted: the set-up an in-process run
    (`run_case`) and a run of the console script (tests/cli_census_subprocess.py) share."""
    tmp.mkdir(parents=True, exist_ok=True)
    for name, text in case.get("files", {}).items():
        (tmp / name).write_text(text)
    if "record_meta" in case or "record_meta_patch" in case:
        meta = case.get("record_meta")
        if meta is None:
            doc = json.loads(RECORD.with_name(RECORD.name + ".json").read_text())
            doc.update(json.loads(case["record_meta_patch"]))
            meta = json.dumps(doc)
        (tmp / "rec.csv.json").write_text(meta)
        lines = RECORD.read_text().splitlines(keepends=True)[:SHORT_RECORD_LINES]
        (tmp / "rec.csv").write_text("".join(lines))
    if any("{short}" in a for a in case["argv"]):
        _short_record(tmp / "short.csv")
    return [a.replace("{tmp}", str(tmp)).replace("{data}", str(DATA)).replace("{short}", str(tmp / "short.csv"))
            for a in case["argv"]]


def classify(code: int | None, text: str) -> str:
    """The outcome's kind from a command's exit status and stderr: `error` (exit 2 and
    one line, `mtaps: error: ...`, beside notes, warnings and status lines), `warning`
    (a `mtaps: warning:` line, exit 0 or 4), `ok` (exit 0), `exit N` (another status) or
    `unclear`."""
    errors = [line for line in text.splitlines() if not line.startswith(("mtaps: note:", "mtaps: warning:"))
              and not (line.startswith("mtaps: ") and not line.startswith("mtaps: error:"))]
    if code == 2 and len(errors) == 1 and errors[0].startswith("mtaps: error:"):
        return "error"
    if code not in (0, 4, 2):
        return f"exit {code}"
    if "mtaps: warning:" in text and code in (0, 4):
        return "warning"
    if code == 0:
        return "ok"
    return "unclear"


def run_case(case: dict, tmp: Path) -> Outcome:
    from mtaps_jax.cli import main

    argv = prepare_case(case, tmp)
    out, err = io.StringIO(), io.StringIO()
    patches = [] if case.get("run") else [
        mock.patch("mtaps_jax.commands.simulate._batch_simulate", _stop),
        mock.patch("mtaps_jax.analysis.batch.evaluate_batch", _stop),
        mock.patch("mtaps_jax.identification.identify.least_squares", _stop),
        mock.patch("mtaps_jax.paper.table2.least_squares", _stop),
        mock.patch("mtaps_jax.tuning.table.tune_rows", _stop),
        mock.patch("mtaps_jax.commands.rao.box_rao", _stop),
        mock.patch("mtaps_jax.paper.reproduce.reproduce", _stop),
        mock.patch("mtaps_jax.viz.animate.gif", _stop),
        mock.patch("mtaps_jax.analysis.operability.chart", _stop),
    ]
    if "available_memory" in case:
        patches.append(mock.patch("mtaps_jax._memory.available_bytes", lambda: case["available_memory"]))
    would_run = False
    with contextlib.ExitStack() as stack:
        for p in patches:
            stack.enter_context(p)
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        try:
            code = main(argv)
        except WouldRun:
            code, would_run = 0, True
        except SystemExit as exc:  # --help
            code = exc.code if exc.code is None or isinstance(exc.code, int) else 1  # a message: status 1
        except BaseException:  # noqa: BLE001 (a traceback is the outcome to count)
            return Outcome("traceback", None, err.getvalue() + traceback.format_exc(), False)
    text = err.getvalue()
    return Outcome(classify(code, text), code, text, would_run)


def verdict(case: dict, outcome: Outcome) -> str:
    """`pass`, or what went wrong: `traceback`, `hang` or `crash` (a run of the console
    script that did not end on a Ctrl-C, or died of a signal), `silent` (an error or
    warning was expected and the input was accepted without one), or `mismatch`."""
    if outcome.kind in ("traceback", "hang", "crash"):
        return outcome.kind
    if outcome.kind == case["expect"] and case.get("match", "") in outcome.stderr:
        return "pass"
    if case["expect"] in ("error", "warning") and outcome.kind == "ok":
        return "silent"
    return "mismatch"
