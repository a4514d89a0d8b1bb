"""Every notebook in notebooks/ executes without error (python-control style: examples run in CI)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook execution needs the test extra (nbformat, nbclient)")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert any(p.name == "reproduce_paper.ipynb" for p in NOTEBOOKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_executes(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    # run where a notebook writing files cannot touch the repository
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    # a cell that draws a casmm figure must show it: casmm.report.plots leaves the backend to the
    # notebook (%matplotlib inline), so the figure arrives as a display_data PNG
    figure_cells = [c for c in nb.cells if c.cell_type == "code" and "fig_" in c.source]
    for c in figure_cells:
        images = [o for o in c.get("outputs", []) if o.get("output_type") == "display_data"
                  and "image/png" in o.get("data", {})]
        assert images, f"{path.name}: the figure cell {c.source.splitlines()[-1]!r} shows no image"
    if path.name == "reproduce_paper.ipynb":
        assert figure_cells, "reproduce_paper.ipynb: no figure cell found (the Figure 3 cell calls fig_tracking)"
