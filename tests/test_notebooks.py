"""Execute every notebook headless on a short sequence (the CI parameters below).

Each notebook's first code cell is tagged ``parameters``; the harness inserts a cell
right after it with the overrides from ``CI_PARAMETERS`` (papermill's convention) and
executes the notebook with stock nbclient (what ``jupyter nbconvert --execute`` and
papermill run), with a finite cell timeout. Executed copies are written to
``notebooks/_executed/`` (git-ignored) so a failure can be inspected.

A notebook whose client waited much longer than its kernel worked fails: that is the
signature of the lost execute_reply wake-up (jupyter/nbclient#312), which nbclient only
recovers from when the cell timeout expires. voxslam's widgets avoid it by filling their
``Output`` from the kernel (``voxslam.widgets.output``) instead of ``with out:`` /
``ipywidgets.interact``, whose headless capture makes nbclient send comm messages to the
kernel on the shell channel while it awaits the reply there.
"""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path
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
    "03_localization.ipynb": {"MAX_FRAMES": 40},
    "04_mapping.ipynb": {"MAX_FRAMES": 60},
    "05_validation.ipynb": {"MAX_FRAMES": 80},
    # the whole loop at every 3rd frame on a 10 cm map: it closes (frames ~820-880 against ~20-50) in seconds
    "06_loop_closure.ipynb": {"STRIDE": 3, "OVERRIDES": {"map.voxel_size": 0.1}, "REF_VOXEL": 0.02,
                              "SEVEN_SCENES": False},
    "07_sweeps.ipynb": {"SIGMAS": [0.0, 0.04], "SEEDS": [0, 1], "MAX_FRAMES": 15, "OUT": "_executed/07_noise_sigma"},
    "08_map_localization.ipynb": {"MAP_FRAMES": 150, "LOC_FRAMES": 120, "SEARCH_FRAME": 33, "SCORE_FRAMES": 3,
                                  "KIDNAP_AT": 50, "KIDNAP_FRAMES": 30, "ODOMETRY_BASELINE": False,
                                  "SEVEN_SCENES": False, "OUT": "_executed/08_maps"},
}


#: Per-cell execution timeout (s), as ``--ExecutePreprocessor.timeout``; finite so a hung
#: cell fails instead of hanging CI.
CELL_TIMEOUT = int(os.environ.get("VOXSLAM_NOTEBOOK_TIMEOUT", "600"))
#: Largest allowed gap (s) between the client's wall time and the kernel's busy time plus
#: start-up: a stalled reply shows up here even when nbclient carries on after the timeout.
MAX_CLIENT_WAIT = 60.0


def kernel_busy_seconds(nb) -> float:
    """Sum over code cells of execute_input -> execute_reply (kernel timestamps)."""
    total = 0.0
    for cell in nb.cells:
        ex = cell.get("metadata", {}).get("execution", {})
        if "iopub.execute_input" in ex and "shell.execute_reply" in ex:
            t0, t1 = (datetime.fromisoformat(ex[k].replace("Z", "+00:00"))
                      for k in ("iopub.execute_input", "shell.execute_reply"))
            total += (t1 - t0).total_seconds()
    return total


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


def test_every_cell_has_a_unique_id():
    """nbformat 4.5 requires cell ids: a cell without one is a validation warning now and an
    error in later nbformat versions (and links to a cell need a stable id). Read as JSON:
    ``nbformat.read`` fills a missing id in with a random one."""
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        nb = json.loads(path.read_text(encoding="utf-8"))
        ids = [cell.get("id") for cell in nb["cells"]]
        assert (nb["nbformat"], nb["nbformat_minor"]) >= (4, 5), path.name
        assert all(ids) and len(set(ids)) == len(ids), (path.name, [i for i, x in enumerate(ids) if not x])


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
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3", record_timing=True,
                                     resources={"metadata": {"path": str(path.parent)}})
    started = monotonic()
    try:
        client.execute()
        wall = monotonic() - started
    finally:
        nbformat.write(nb, out_dir / path.name)
        if env_backup is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = env_backup
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, errors[0].get("evalue")
    busy = kernel_busy_seconds(nb)
    # kernel start-up and shutdown take a few seconds; a stalled execute_reply takes the timeout
    assert wall - busy < MAX_CLIENT_WAIT, (
        f"client waited {wall - busy:.0f} s longer than the kernel worked ({busy:.0f} s of {wall:.0f} s): "
        "a stalled execute_reply (jupyter/nbclient#312)?")
