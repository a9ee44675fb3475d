"""examples/quickstart.ipynb runs in a Jupyter kernel with inline figures (nbclient, extra `notebook`)."""
import base64
import os
import pathlib

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

import spherevs  # noqa: E402

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _pngs(cell):
    return [base64.b64decode(o["data"]["image/png"]) for o in cell.get("outputs", [])
            if "data" in o and "image/png" in o["data"]]


@pytest.mark.slow                 # starts a Jupyter kernel (10-40 s on a loaded 2-core machine)
def test_quickstart_notebook_runs_with_inline_figures(monkeypatch):
    # the kernel imports this spherevs (the source tree under test), whatever the notebook's folder
    src = str(pathlib.Path(spherevs.__file__).resolve().parents[1])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([src] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    monkeypatch.delenv("MPLBACKEND", raising=False)      # the kernel's own (inline) backend
    nb = nbformat.read(EXAMPLES / "quickstart.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=120,
                                     resources={"metadata": {"path": str(EXAMPLES)}})
    client.execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(o.get("output_type") != "error" for c in code for o in c.get("outputs", []))
    # the version cell shows this package's version
    assert spherevs.__version__ in code[0].outputs[0]["data"]["text/plain"]
    # the result shows itself: an HTML summary (status, iterations) and a PNG of its panels
    res = code[1].outputs[0]["data"]
    assert "<table>" in res["text/html"] and "iterations" in res["text/html"]
    assert base64.b64decode(res["image/png"]).startswith(PNG_MAGIC)
    # each plot_* cell is an inline figure, shown once (a Figure outside pyplot)
    for cell in code[2:4] + code[-1:]:
        pngs = _pngs(cell)
        assert len(pngs) == 1 and pngs[0].startswith(PNG_MAGIC), cell.source
        assert len(pngs[0]) > 5000                      # a drawn figure, not an empty canvas
