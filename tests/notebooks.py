"""Running the notebooks (identification/*.ipynb, tuning/*.ipynb) top to bottom in a fresh
kernel of this Python, with short settings, for the tests that check them.

Each notebook's test sits at the end of the test file of its concept
(test_identify.py, test_presets.py, test_tuning.py), after the tests whose compiled
programs it may share through JAX's persistent compilation cache (a file's tests run
in order in one worker): the tuning notebook's short settings are the shapes of
test_tuning.py's small problem, so that its kernel, a process of its own, compiles
only what those tests did not (63 s against 102 s measured). test_notebooks.py checks
the committed copies.

Each notebook is executed by nbclient with the short-duration environment variables of
`SHORT` (an environment variable already set wins, e.g. MTAPS_NB_DURATION=60 for the
full fit) and JAX's persistent compilation cache of tests/conftest.py. A test-only cell
appended to the in-memory copy prints the notebook's results as JSON (`execute`), which are checked.
"""

import json
import os
import time
from pathlib import Path

import nbformat
from ipykernel.kernelspec import write_kernel_spec
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = {p.name: p for folder in ("identification", "tuning") for p in sorted((ROOT / folder).glob("*.ipynb"))}
"""Every notebook by file name (each runs in its own folder)."""
CELL_TIMEOUT_S = 600
KERNEL = "mtaps-jax-test"
"""A kernelspec written for the test: this interpreter (sys.executable), whatever
python3 kernels the machine has."""
SHORT = {
    # the start alone (test_starts.py tests the multi-start), and its fit of L1 and K is
    # test_gain_in_an_uncontrolled_record_is_unidentifiable's, compiled by that test:
    # 127 s against 153 s measured alone with an empty cache (140 s for the start alone)
    "01_synthetic_records.ipynb": {"MTAPS_NB_DURATION": "10", "MTAPS_NB_STARTS": "1"},
    # 60 s, not test_presets.py's 120 s: the shared programs saved less than the longer
    # runs cost (73 s against 49 s measured)
    "02_table2.ipynb": {"MTAPS_NB_TABLE2_DURATION": "60", "MTAPS_NB_MAX_STEPS": "3"},
    # test_tuning.py's SMALL problem, whose screen, refinement and verification programs
    # the notebook's then are
    "01_tune_full_scale.ipynb": {"MTAPS_NB_TUNE_DURATION": "10", "MTAPS_NB_TUNE_PHASES": "2",
                                 "MTAPS_NB_TUNE_DRAWS": "2", "MTAPS_NB_TUNE_SCREEN": "8",
                                 "MTAPS_NB_TUNE_SCREEN_MEMBERS": "2", "MTAPS_NB_TUNE_ITERATIONS": "4",
                                 "MTAPS_NB_TUNE_VERIFY": "4", "MTAPS_NB_TUNE_VERIFY_DURATION": "10"},
}
MARKER = "MTAPS-NOTEBOOK-TEST "


def setting(name: str, key: str) -> str:
    """The value of notebook `name`'s short setting `key` in this run: the environment's
    where it is set, else `SHORT`'s."""
    return os.environ.get(key, SHORT[name][key])


def execute(name, tmp_path, monkeypatch, results: str, default: str | None = None):
    """Run notebook `name` with a cell appended that prints `results` (the source of a
    Python expression over the notebook's names, JSON-serialisable, with `default` the
    source of json.dumps's `default` where given) after MARKER; return the executed
    notebook and those results."""
    nb = nbformat.read(NOTEBOOKS[name], as_version=4)
    extra = "" if default is None else f", default={default}"
    nb.cells.append(nbformat.v4.new_code_cell(
        f"import json as _json\nprint({MARKER!r} + _json.dumps({results}{extra}))\n"))
    write_kernel_spec(tmp_path / "kernels" / KERNEL, overrides={"display_name": "mtaps-jax tests"})
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    for key in SHORT[name]:
        monkeypatch.setenv(key, setting(name, key))
    cache = os.environ.get("MTAPS_JAX_CACHE", "off")
    if cache != "off":
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", cache)
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.delenv("MPLBACKEND", raising=False)
    client = NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name=KERNEL, resources={"metadata": {"path": str(NOTEBOOKS[name].parent)}}
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError, with the traceback, on any cell's error
    print(f"{name}: executed in {time.perf_counter() - t0:.0f} s")
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    lines = [ln for o in nb.cells[-1].outputs if o.output_type == "stream" for ln in o.text.splitlines()]
    found = [ln[len(MARKER):] for ln in lines if ln.startswith(MARKER)]
    assert len(found) == 1, lines
    return nb, json.loads(found[0])


def text(nb) -> str:
    return "\n".join(
        o.text if o.output_type == "stream" else o.get("data", {}).get("text/plain", "")
        for c in nb.cells if c.cell_type == "code" for o in c.outputs
    )


def images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)
