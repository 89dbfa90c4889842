"""The notebooks' committed copies: no outputs, a `parameters` cell first, and short
settings for their runs, which the test file of each notebook's concept makes
(tests/notebooks.py)."""

import nbformat
import notebooks as nbrun
import pytest


@pytest.mark.parametrize("name", sorted(nbrun.NOTEBOOKS))
def test_notebook_committed_without_outputs(name):
    """Outputs are stripped in the repository; a `parameters` cell comes first; each
    notebook has its short settings here."""
    assert name in nbrun.SHORT
    nb = nbformat.read(nbrun.NOTEBOOKS[name], as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.outputs == [] and c.execution_count is None for c in code)
    assert "parameters" in code[0].metadata.get("tags", [])
    for key in nbrun.SHORT[name]:
        assert key in code[0].source
