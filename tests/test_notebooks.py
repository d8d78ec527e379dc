"""Every notebook under notebooks/ runs top to bottom in a fresh kernel (nbclient)."""
from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
# Shorter data for the test run (the committed outputs are the notebooks' own settings): the line to
# replace must be in the notebook, so a notebook edit that drops it fails here instead of running long.
PARAMETERS = {"hidden_effect.ipynb": ('HIDDEN, DURATION, SEED = "time_offset", 10.0, 0',
                                      'HIDDEN, DURATION, SEED = "time_offset", 8.0, 0'),
              "iterations.ipynb": ("DURATION, SEED, WINDOW = 5.0, 0, 15", "DURATION, SEED, WINDOW = 4.0, 0, 15")}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    if path.name in PARAMETERS:
        old, new = PARAMETERS[path.name]
        cells = [c for c in nb.cells if c.cell_type == "code" and old in c.source]
        assert len(cells) == 1, f"{path.name}: the parameter line {old!r} is not in one code cell"
        cells[0].source = cells[0].source.replace(old, new)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
