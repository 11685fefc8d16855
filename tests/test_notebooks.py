"""Execute every notebook in notebooks/ headless (nbclient, python3 kernel) in a temporary
directory and check that it runs without error and writes its figures into $SLUNG_NB_OUT.

Also checks that the stored notebooks carry no outputs and match notebooks/_build.py (the
generator they are written by), so an edit to one is not lost by regenerating.
"""

import importlib.util
import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NB_DIR = Path(__file__).resolve().parent.parent / "notebooks"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Per-notebook execution budget (s): the notebooks are meant to run in < 1 minute each.
CELL_TIMEOUT = 120


def _build_module():
    spec = importlib.util.spec_from_file_location("slung_nb_build", NB_DIR / "_build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BUILD = _build_module()
NOTEBOOKS = sorted(BUILD.EXPECTED_FIGURES)


def test_every_notebook_is_listed():
    on_disk = sorted(p.name for p in NB_DIR.glob("*.ipynb"))
    assert on_disk == NOTEBOOKS


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_stored_without_outputs_and_in_sync(name):
    nb = nbformat.read(NB_DIR / name, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{name}: a code cell has stored outputs"
            assert cell.execution_count is None, f"{name}: a code cell has an execution count"
    generated = [c.source for c in BUILD.NOTEBOOKS[name]]
    assert [c.source for c in nb.cells] == generated, \
        f"{name} differs from notebooks/_build.py: run python notebooks/_build.py"


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_and_writes_figures(name, tmp_path, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv("SLUNG_NB_OUT", str(out))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NB_DIR / name, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()          # raises CellExecutionError with the traceback on any error
    for cell in nb.cells:
        if cell.cell_type == "code":
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert not errors, errors
    for fig in BUILD.EXPECTED_FIGURES[name]:
        path = out / fig
        assert path.is_file(), f"{name} did not write {fig}"
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, f"{fig} is not a real PNG"
    # figures are displayed inline as well
    n_images = sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code"
                   for o in c.outputs)
    assert n_images >= len(BUILD.EXPECTED_FIGURES[name])
    # nothing was written next to the stored notebooks
    assert not any(os.path.exists(NB_DIR / f) for f in BUILD.EXPECTED_FIGURES[name])
