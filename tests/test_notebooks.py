"""The notebooks in notebooks/ run top to bottom as tests, and are stored without outputs.

Each notebook is executed by nbclient in a fresh kernel (one test per notebook, so pytest-xdist
spreads them), from the notebooks folder, with ``MPLBACKEND=Agg`` and ``AVA_NOTEBOOK_OUT``
pointing at a temporary folder (where the notebooks write their figures and files). The
notebooks assert their key numbers themselves, so a failing assertion fails the test.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import REPO

NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 300  # s per cell; the longest cell (two 12 s runs of the comparison) takes about 40 s on 2 cores


def test_the_notebooks_are_there():
    names = [p.stem for p in NOTEBOOKS]
    assert names == [
        "01_quick_start",
        "02_figure5",
        "03_figures9_11",
        "04_figures12_15",
        "05_figure16",
        "06_can",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path: Path):
    import nbformat

    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for j, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {j} has outputs: clear them before committing"
            assert cell.execution_count is None, f"{path.name} cell {j} has an execution count"
        assert "attachments" not in cell or not cell.attachments, f"{path.name} cell {j} has attachments"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_top_to_bottom(path: Path, tmp_path: Path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    out = tmp_path / "out"
    monkeypatch.setenv("AVA_NOTEBOOK_OUT", str(out))  # the kernel inherits this environment
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()  # raises CellExecutionError (with the cell and traceback) on the first failing cell
    figures = sorted(p.name for p in (out / path.stem).rglob("*.png"))
    assert figures, f"{path.name} wrote no figure into {out}"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
