"""Every notebook under notebooks/ runs top to bottom on a real Jupyter kernel."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


KERNEL_NAME = "fresnelfit-test-python"


@pytest.fixture(scope="session")
def kernel_path(tmp_path_factory):
    """A ``JUPYTER_PATH`` entry whose only kernel runs this interpreter (``sys.executable``).

    nbclient's plain ``"python3"`` kernel is whatever kernelspec of that name Jupyter finds first,
    and one in the user's home (``~/.local/share/jupyter/kernels/python3``) wins over the running
    environment's: the notebooks would then run on another Python with another fresnelfit.  A
    kernelspec of our own name, first on ``JUPYTER_PATH``, cannot be shadowed that way.
    """
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": "fresnelfit tests", "language": "python"})
    )
    return str(root)


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks found under notebooks/"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, kernel_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    monkeypatch.setenv("JUPYTER_PATH", kernel_path)
    # The assert statements inside the notebook's cells are its checks; a failing cell raises
    # CellExecutionError here.  MPLBACKEND=Agg keeps matplotlib headless.  Notebooks run in
    # their own folder, so relative paths such as ../tests/data work.
    monkeypatch.setenv("MPLBACKEND", os.environ.get("MPLBACKEND", "Agg"))
    client = NotebookClient(
        nb, timeout=600, kernel_name=KERNEL_NAME, resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]


def test_notebook_kernel_runs_this_interpreter_and_this_checkout(kernel_path, monkeypatch):
    """The kernel the notebooks run on is this interpreter, importing the fresnelfit under test."""
    import fresnelfit

    monkeypatch.setenv("JUPYTER_PATH", kernel_path)
    nb = nbformat.v4.new_notebook()
    code = "import sys, fresnelfit; print(sys.executable, fresnelfit.__file__)"
    nb.cells.append(nbformat.v4.new_code_cell(code))
    NotebookClient(nb, timeout=120, kernel_name=KERNEL_NAME).execute()
    executable, module = nb.cells[0].outputs[0]["text"].split()
    assert Path(executable) == Path(sys.executable)
    assert Path(module) == Path(fresnelfit.__file__)
