"""The example notebooks (examples/notebooks) run top to bottom in a Jupyter kernel, on tiny
grids (VS_NOTEBOOK_GRID), with the API's default cluster (threads: no __main__ guard)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.conftest import ROOT

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

pytestmark = pytest.mark.slow

NOTEBOOKS = sorted((ROOT / "examples" / "notebooks").glob("*.ipynb"))
GRIDS = {"03_compare_monoped_designs.ipynb": 5}  # 5^4 monoped points per design


def test_there_are_at_least_three():
    assert len(NOTEBOOKS) >= 3


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path: Path, tmp_path, monkeypatch):
    book = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in book.cells if c.cell_type == "code"), \
        "commit notebooks without outputs"
    monkeypatch.setenv("VS_NOTEBOOK_GRID", str(GRIDS.get(path.name, 16)))
    monkeypatch.setenv("VS_NOTEBOOK_STORE", str(tmp_path / "cache"))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get(
        "PYTHONPATH", "")]))
    monkeypatch.setenv("CI", "true")
    client = nbclient.NotebookClient(book, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any(o.output_type in ("display_data", "execute_result") and "image/png" in o.data
               for o in outputs if "data" in o), "no figure drawn"
    assert (tmp_path / "cache" / "transition").is_dir()
