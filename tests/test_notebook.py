"""notebooks/constraint_satisfaction.ipynb runs from top to bottom (on a 3 s excerpt)."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "constraint_satisfaction.ipynb"


def test_constraint_satisfaction_notebook(tmp_path, monkeypatch):
    monkeypatch.setenv("CJIK_NOTEBOOK_DURATION", "3")  # the kernel inherits the environment
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert not any(cell.get("outputs") for cell in nb.cells if cell.cell_type == "code"), (
        "commit it cleared"
    )
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    text = "".join(
        out.get("text", "") for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs
    )
    assert "paper_sine_x" in text and "same input, no bound active" in text
    images = sum(
        "image/png" in out.get("data", {}) for cell in nb.cells for out in cell.get("outputs", [])
    )
    assert images == 5
    assert "rank 6 at 100% of samples" in text  # J_r regular all along the paper's run
    relative = float(text.split("largest relative difference ")[1].split()[0])
    assert relative < 1e-5  # the two solvers agree where no bound is active (issue 3's tolerance)
