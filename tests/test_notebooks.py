"""The notebooks run top to bottom on a fresh kernel (nbclient, headless), and show what they promise."""

import base64
import io
import time
import warnings
from queue import Empty

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellTimeoutError
from PIL import Image

from helpers import ROOT
from jaxview.viz.figures import image_stats

# notebook -> (least figures drawn, text its outputs must contain)
NOTEBOOKS = {
    "cost_maps": (4, ("cheapest cell at EE height", "alternate #1", "arm poses over")),
    "objectives_tour": (4, ("cheapest distance along the line", "good views", "w_c7")),
    "mapping": (1, ("planes (the scene has", "median centre error", "wrote mapping.rrd")),
}


# pyzmq's asyncio poll can miss the wake-up for a message that has already arrived; it then finds
# the message only when its timeout fires. Reproduced here beside test_install: the widget cell of
# cost_maps, done in seconds, waited out nbclient's whole cell timeout (600 s of 600) and then read
# its reply; a suite run had that notebook take 348 s with its kernel idle, probably one cell
# waiting out its 300 s timeout the same way. So the client polls its shell and IOPub channels in
# POLL_S slices: a missed wake-up costs a slice.
POLL_S = 0.5


def sliced_get_msg(get_msg):
    """``get_msg(timeout)`` of a jupyter_client async channel, polled POLL_S at a time."""

    async def get(timeout=None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else deadline - time.monotonic()
            try:
                return await get_msg(timeout=POLL_S if left is None else max(0.0, min(POLL_S, left)))
            except Empty:
                if left is not None and left <= POLL_S:
                    raise

    return get


class SlicedPollClient(NotebookClient):
    async def async_start_new_kernel_client(self):
        kc = await super().async_start_new_kernel_client()
        for channel in (kc.shell_channel, kc.iopub_channel):
            channel.get_msg = sliced_get_msg(channel.get_msg)
        return kc


# The kernel also dumps its threads' stacks every STACKS_EVERY_S seconds, and a slow run reports
# them (a warning, or the timeout's message).
STACKS_EVERY_S = 90
STACKS_CELL = (
    "import faulthandler as _fh\n"
    "_stacks = open({path!r}, 'w')\n"
    "_fh.dump_traceback_later({every}, repeat=True, file=_stacks)"
)


def run(name: str, tmp_path, monkeypatch) -> list:
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    stacks = tmp_path / "kernel-stacks.txt"
    nb.cells.insert(0, nbformat.v4.new_code_cell(STACKS_CELL.format(path=str(stacks), every=STACKS_EVERY_S)))
    monkeypatch.setenv("JAXVIEW_NOTEBOOK_RES", "60")  # the kernel inherits the environment
    client = SlicedPollClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except CellTimeoutError as e:
        raise AssertionError(f"{name}: a cell timed out; the kernel's stacks:\n{_tail(stacks)}") from e
    if stacks.exists() and stacks.stat().st_size:
        warnings.warn(f"{name} ran over {STACKS_EVERY_S} s; the kernel's stacks:\n{_tail(stacks)}", stacklevel=1)
    return [o for cell in nb.cells[1:] if cell.cell_type == "code" for o in cell.get("outputs", [])]


def _tail(path, chars: int = 6000) -> str:
    return path.read_text()[-chars:] if path.exists() else "(none written)"


def pngs(outputs) -> list[np.ndarray]:
    return [
        np.asarray(Image.open(io.BytesIO(base64.b64decode(o["data"]["image/png"]))).convert("RGB"))
        for o in outputs
        if "image/png" in o.get("data", {})
    ]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes(name, tmp_path, monkeypatch):
    outputs = run(name, tmp_path, monkeypatch)
    assert not [o for o in outputs if o.get("output_type") == "error"]
    least, texts = NOTEBOOKS[name]
    images = pngs(outputs)
    assert len(images) >= least
    for img in images:  # no blank figure (empty axes: ~30 colours, 2 % non-white)
        stats = image_stats(img)
        assert stats["colors"] > 100 and stats["nonwhite"] > 0.08, stats
    text = "".join(o.get("text", "") for o in outputs)
    for t in texts:
        assert t in text, t
    if name == "cost_maps":  # the paper's figure: a log-scaled map fills it; the slider is a widget
        assert image_stats(images[0])["colors"] > 200
        assert any("application/vnd.jupyter.widget-view+json" in o.get("data", {}) for o in outputs)
    if name == "mapping":
        assert (tmp_path / "mapping.rrd").stat().st_size > 10_000
