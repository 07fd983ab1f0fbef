"""Execute every notebook headless on a short sequence (the CI parameters below).

Each notebook's first code cell is tagged ``parameters``; the harness inserts a cell
right after it with the overrides from ``CI_PARAMETERS`` (papermill's convention) and
executes the notebook with nbclient. Executed copies are written to
``notebooks/_executed/`` (git-ignored) so a failure can be inspected.
"""

from __future__ import annotations

import os
from pathlib import Path
from queue import Empty
from time import monotonic

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))

#: Overrides that keep each notebook short in CI (names must exist in its parameters cell).
CI_PARAMETERS: dict[str, dict] = {
    "01_data.ipynb": {"MAX_FRAMES": 120},
    "02_noise.ipynb": {},
    "03_localization.ipynb": {"MAX_FRAMES": 60},
    "04_mapping.ipynb": {"MAX_FRAMES": 60},
    "05_validation.ipynb": {"MAX_FRAMES": 100},
    "06_loop_closure.ipynb": {"STRIDE": 3, "MAX_FRAMES": 150, "REF_VOXEL": 0.02, "SEVEN_SCENES": False},
    "07_sweeps.ipynb": {"SIGMAS": [0.0, 0.04], "SEEDS": [0, 1], "MAX_FRAMES": 15, "OUT": "_executed/07_noise_sigma"},
}


class PollingNotebookClient(nbclient.NotebookClient):
    """nbclient with short polls of the shell channel.

    Works around nbclient's intermittent block after cells that display widgets
    (jupyter/nbclient#312): a single long ``get_msg(timeout)`` on the shell channel can
    miss the reply until the whole cell timeout expires; polling in 1 s steps does not.
    """

    async def async_start_new_kernel_client(self, **kwargs):
        kc = await super().async_start_new_kernel_client(**kwargs)
        original = kc.shell_channel.get_msg

        async def get_msg(timeout=None):
            deadline = None if timeout is None else monotonic() + timeout
            while True:
                step = 1.0 if deadline is None else max(0.0, min(1.0, deadline - monotonic()))
                try:
                    return await original(timeout=step)
                except Empty:
                    if deadline is not None and monotonic() >= deadline:
                        raise

        kc.shell_channel.get_msg = get_msg
        return kc


def inject_parameters(nb, overrides: dict) -> None:
    """Insert an ``injected-parameters`` cell after the ``parameters`` cell."""
    cells = nb.cells
    for i, cell in enumerate(cells):
        if cell.cell_type == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            break
    else:
        raise AssertionError("notebook has no code cell tagged 'parameters'")
    if overrides:
        src = "# Parameters injected by tests/test_notebooks.py (CI run)\n" + "\n".join(
            f"{k} = {v!r}" for k, v in overrides.items())
        new = nbformat.v4.new_code_cell(src)
        new.metadata["tags"] = ["injected-parameters"]
        cells.insert(i + 1, new)


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path: Path):
    nb = nbformat.read(path, as_version=4)
    overrides = CI_PARAMETERS.get(path.name, {})
    inject_parameters(nb, overrides)
    out_dir = ROOT / "notebooks" / "_executed"
    out_dir.mkdir(exist_ok=True)
    env_backup = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    client = PollingNotebookClient(nb, timeout=900, kernel_name="python3",
                                   resources={"metadata": {"path": str(path.parent)}})
    try:
        client.execute()
    finally:
        nbformat.write(nb, out_dir / path.name)
        if env_backup is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = env_backup
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, errors[0].get("evalue")
