"""The notebooks (identification/*.ipynb, tuning/*.ipynb) run top to bottom in a fresh
kernel of this Python, with short settings, and their committed copies carry no outputs.

Each notebook is executed by nbclient with the short-duration environment variables of
`SHORT` (an environment variable already set wins, e.g. MTAPS_NB_DURATION=60 for the
full fit) and JAX's persistent compilation cache of tests/conftest.py. A test-only cell
appended to the in-memory copy prints the notebook's results as JSON, which are checked.
"""

import json
import math
import os
import time
from pathlib import Path

import nbformat
import pytest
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
    "01_synthetic_records.ipynb": {"MTAPS_NB_DURATION": "10"},
    "02_table2.ipynb": {"MTAPS_NB_TABLE2_DURATION": "60", "MTAPS_NB_MAX_STEPS": "3"},
    "01_tune_full_scale.ipynb": {"MTAPS_NB_TUNE_DURATION": "10", "MTAPS_NB_TUNE_PHASES": "2",
                                 "MTAPS_NB_TUNE_DRAWS": "2", "MTAPS_NB_TUNE_SCREEN": "8",
                                 "MTAPS_NB_TUNE_ITERATIONS": "4", "MTAPS_NB_TUNE_VERIFY": "4"},
}
MARKER = "MTAPS-NOTEBOOK-TEST "


def _execute(name, tmp_path, monkeypatch, probe: str):
    """Run notebook `name` with `probe` appended; return the executed notebook and the
    JSON the probe printed after MARKER."""
    nb = nbformat.read(NOTEBOOKS[name], as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(probe))
    write_kernel_spec(tmp_path / "kernels" / KERNEL, overrides={"display_name": "mtaps-jax tests"})
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    for key, value in SHORT[name].items():
        monkeypatch.setenv(key, os.environ.get(key, value))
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


def _text(nb) -> str:
    return "\n".join(
        o.text if o.output_type == "stream" else o.get("data", {}).get("text/plain", "")
        for c in nb.cells if c.cell_type == "code" for o in c.outputs
    )


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)


def test_synthetic_records_notebook(tmp_path, monkeypatch):
    probe = (
        "import json as _json\n"
        f"print({MARKER!r} + _json.dumps({{'plain': rows, 'bias': rows_bias, 'duration': DURATION,\n"
        "    'k': fit_k.result['estimates']['K'], 'k_warnings': fit_k.result['warnings'],\n"
        "    'converged': [f.result['optimizer']['converged'] for f in (fit, fit_bias)]}))\n"
    )
    nb, out = _execute("01_synthetic_records.ipynb", tmp_path, monkeypatch, probe)
    assert out["duration"] == float(os.environ.get("MTAPS_NB_DURATION", "10"))
    text = _text(nb)
    assert text.count("error within 2 SE") == 2  # the two estimate tables
    assert text.count("within 1 % of the truth") == 2
    assert _images(nb) >= 4  # fit and correlation figures, inline, for both fits
    swing = [f"{a}_0@proto_swing" for a in ("theta1", "psi1", "theta2", "psi2")]
    physical = ["L1", "cable_damping", "joint_stiffness", "K", "B"]
    biases = [f"bias_{a}" for a in ("theta1", "psi1", "theta2", "psi2")]
    assert list(out["plain"]) == physical + swing
    assert list(out["bias"]) == physical + [f"{s}_bias" for s in swing] + biases
    assert out["converged"] == [True, True]
    for rows in (out["plain"], out["bias"]):
        for name, r in rows.items():
            assert r["truth"] is not None, name  # every free parameter has its truth in the table
            assert r["status"] == "identified", (name, r)
            # The SEs cover the errors (tests of identify check the 1 % accuracy of full fits).
            assert abs(r["err_se"]) < 4.0, (name, r)
        assert abs(rows["L1"]["err_pct"]) < 1.0
    k = out["k"]
    assert k["status"] == "unidentifiable" and k["se"] is None and k["ci95"] is None
    assert any("cannot identify K" in w for w in out["k_warnings"])


def test_table2_notebook(tmp_path, monkeypatch):
    probe = (
        "import json as _json\n"
        f"print({MARKER!r} + _json.dumps({{'result': result, 'steps': MAX_STEPS, 'duration': DURATION}}))\n"
    )
    nb, out = _execute("02_table2.ipynb", tmp_path, monkeypatch, probe)
    r = out["result"]
    assert r["duration_s"] == out["duration"] == float(os.environ.get("MTAPS_NB_TABLE2_DURATION", "60"))
    assert r["optimizer"]["steps"] <= out["steps"]
    free = ["K", "roll_axis_z", "pitch_axis_z"]
    assert list(r["estimates"]) == free and r["clamp"] == "rigid"
    assert all(math.isfinite(e["value"]) for e in r["estimates"].values())
    angles = {"theta1", "psi1", "theta2", "psi2"}
    for kind in ("paper", "start", "fitted"):
        assert set(r["amplitudes_deg"][kind]) == {"none", "mtaps"}
        assert all(set(r["amplitudes_deg"][kind][c]) == angles for c in ("none", "mtaps"))
    assert r["cost"] <= r["optimizer"]["history"][0]["cost"]  # the optimiser never goes uphill
    assert len(r["jacobian"]["singular_values"]) == len(free)
    text = _text(nb)
    for heading in ("reduction (%)", "95 % interval", "ranked by total influence", "singular values",
                    "95 % lower bound on the joint stiffness"):
        assert heading in text, heading
    assert _images(nb) >= 1  # the correlation figure


def test_tuning_notebook(tmp_path, monkeypatch):
    probe = (
        "import json as _json\n"
        f"print({MARKER!r} + _json.dumps({{'screened': len(xs), 'screen': SCREEN, 'history': state.history,\n"
        "    'best': state.best, 'violations': violations, 'kept': kept, 'points': points, 'row': nominal,\n"
        "    'committed': committed is not None, 'span': list(problem.search.span)}, default=float))\n"
    )
    nb, out = _execute("01_tune_full_scale.ipynb", tmp_path, monkeypatch, probe)
    assert out["screened"] == out["screen"] + 1  # the preset's gains first
    hist = out["history"]
    assert 1 <= len(hist) <= int(os.environ.get("MTAPS_NB_TUNE_ITERATIONS", "4"))
    if out["best"] is not None:  # the kept iterate is the refinement's best feasible one
        feasible = [h["objective"] for h in hist if h["feasible"]]
        assert out["best"]["objective"] == min(feasible)
    assert set(out["violations"]) == {"diverged", "band", "operator", "slack"}
    assert all(v > 0 and math.isfinite(v) for v in out["kept"].values())
    assert [p["weight"] for p in out["points"]] == [0.0, 0.25, 1.0, 4.0]
    assert all(math.isfinite(p["reduction_mean_pct"]) and math.isfinite(p["line_swing_pct"]) for p in out["points"])
    assert math.isfinite(out["row"]["reduction_mean_pct"])
    assert out["committed"]  # the notebook runs in tuning/, beside the committed table
    text = _text(nb)
    for heading in ("screened", "iterations in", "violations per constraint", "Pareto points", "mtaps (this run)"):
        assert heading in text, heading
    assert _images(nb) >= 4  # the screen, the convergence, the verification and the Pareto front


@pytest.mark.parametrize("name", sorted(NOTEBOOKS))
def test_notebook_committed_without_outputs(name):
    """Outputs are stripped in the repository; a `parameters` cell comes first; each
    notebook has its short settings here."""
    assert name in SHORT
    nb = nbformat.read(NOTEBOOKS[name], as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.outputs == [] and c.execution_count is None for c in code)
    assert "parameters" in code[0].metadata.get("tags", [])
    for key in SHORT[name]:
        assert key in code[0].source
