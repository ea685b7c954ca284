"""The notebooks run top to bottom (executed with nbclient, a real kernel)."""

import nbformat
from nbclient import NotebookClient

from helpers import ROOT


def test_cost_map_notebook_executes(tmp_path, monkeypatch):
    nb = nbformat.read(ROOT / "notebooks" / "cost_maps.ipynb", as_version=4)
    monkeypatch.setenv("JAXVIEW_NOTEBOOK_RES", "60")  # the kernel inherits the environment
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2  # the cost map and the slice were drawn
    text = "".join(o.get("text", "") for o in outputs)
    assert "cheapest cell at EE height" in text
