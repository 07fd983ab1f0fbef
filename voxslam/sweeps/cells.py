"""Cell functions: what one sweep cell computes, in a worker process.

A cell function takes a :class:`~voxslam.sweeps.spec.Cell` and returns a dict of metrics
(nested dicts are flattened into table columns; a ``run_dir`` entry is recorded as the
run's results folder). It must be picklable (a module-level function) so a process pool
or a Dask worker can run it, and it should raise on failure: the sweep records the error
text in the cell's row and goes on.

- :func:`run_cell` (the default) runs the whole method: ``pipeline.run`` + metrics +
  the results folder.
- :func:`noise_cell` runs only the noise stage on the first frames and reports how far
  points moved: a cheap experiment (seconds per cell), handy to check a cluster, a spec or
  the noise model itself.
"""

from __future__ import annotations

import contextlib
import importlib
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .. import pipeline
from ..core.errors import ConfigError
from ..data import open_dataset
from ..data.simulator import open_simulated, read_metadata
from ..noise import apply_noise
from ..validation import reference as refcache
from ..validation.results import write_results
from ..viz.validation import save_run_plots
from .spec import Cell

__all__ = ["run_cell", "noise_cell", "open_cell_dataset", "CELL_FUNCTIONS", "resolve_cell_function"]

_DATASETS: "OrderedDict[tuple, object]" = OrderedDict()
_MAX_CACHED = 4


def open_cell_dataset(cell: Cell):
    """The cell's dataset, opened once per worker process and reused by later cells.

    A folder written by the simulator (with its ``sequence.yaml``) opens as a
    :class:`~voxslam.data.simulator.SimulatedDataset` (it knows its ground-truth surface);
    anything else through :func:`voxslam.open_dataset`.
    """
    reader = dict(cell.dataset_options)
    key = (cell.dataset_path, cell.dataset_name, repr(sorted(reader.items())))
    if key in _DATASETS:
        _DATASETS.move_to_end(key)
        return _DATASETS[key]

    path = Path(cell.dataset_path)
    options = {} if cell.dataset_name is None else {"name": cell.dataset_name}
    if path.is_dir() and read_metadata(path) is not None and not reader:
        data = open_simulated(path, **options)
    else:   # reader options: checked against the reader of the dataset's kind (a simulated folder is a bag)
        data = open_dataset(path, **reader)
        if cell.dataset_name is not None:
            data.name = cell.dataset_name
    _DATASETS[key] = data
    while len(_DATASETS) > _MAX_CACHED:
        _DATASETS.popitem(last=False)
    return data


def run_cell(cell: Cell) -> dict:
    """Run localization + mapping for one cell; return ``Result.metrics()`` (+ ``run_dir``).

    Writes the run's results folder under ``cell.run_root`` (plots only if ``cell.plots``)
    unless ``run_root`` is ``None``.

    The map reference comes from the cache (:mod:`voxslam.validation.reference`); when it
    is not there yet, the cell runs under the reference's lock, so cells sharing a dataset
    and map parameters build it once: the first builds it while it runs, the others wait
    for it instead of building it again.
    """
    config = cell.resolved_config()
    data = open_cell_dataset(cell)
    with _reference_guard(data, config, cell.max_frames):
        result = pipeline.run(data, config, noise=cell.noise, seed=cell.seed, max_frames=cell.max_frames,
                              progress=False)
    metrics = result.metrics()
    out = dict(metrics)
    if cell.run_root is not None:
        plots = save_run_plots if cell.plots else None
        out["run_dir"] = str(write_results(result, cell.run_root, metrics=metrics, plots=plots))
    return out


def _reference_guard(data, config, max_frames):
    """The reference's lock when its cache file is missing or invalid, else nothing."""
    key, path = refcache.locate(data, config, max_frames)
    if path is None or refcache.load_reference(path, key)[0]:
        return contextlib.nullcontext()
    return refcache.reference_lock(path)


def noise_cell(cell: Cell) -> dict:
    """Displacement statistics of the configured noise on the dataset's first frames.

    Uses ``max_frames`` frames (default 3) and the pipeline's per-frame generator
    ``rng([seed, frame.index])``, so the numbers are those the pipeline's input would
    have. Returns ``frames``, ``points``, ``touched_fraction`` (share of points moved) and
    the RMS / mean / max displacement in metres (all zero with ``noise`` off).
    """
    config = cell.resolved_config()
    data = open_cell_dataset(cell)
    limit = cell.max_frames or 3
    frames = points = touched = 0
    sq_sum = abs_sum = 0.0
    d_max = 0.0
    for i, frame in enumerate(data):
        if i >= limit:
            break
        frames += 1
        points += len(frame.points)
        if not cell.noise:
            continue
        noisy = apply_noise(frame.points, config.noise, np.random.default_rng([cell.seed, frame.index]))
        d = np.linalg.norm(noisy - frame.points, axis=1)
        touched += int(np.count_nonzero(d > 0))
        sq_sum += float(np.sum(d * d))
        abs_sum += float(np.sum(d))
        d_max = max(d_max, float(d.max(initial=0.0)))
    n = max(points, 1)
    return {"frames": frames, "points": points, "touched_fraction": touched / n,
            "displacement_rms_m": float(np.sqrt(sq_sum / n)), "displacement_mean_m": abs_sum / n,
            "displacement_max_m": d_max}


#: Cell functions by the short names the command line accepts (``--cell NAME``).
CELL_FUNCTIONS = {"pipeline": run_cell, "noise": noise_cell}


def resolve_cell_function(name: str):
    """A cell function from a short name (``pipeline``, ``noise``) or ``package.module:function``."""
    if name in CELL_FUNCTIONS:
        return CELL_FUNCTIONS[name]
    module_name, _, func_name = name.partition(":")
    if not module_name or not func_name:
        raise ConfigError(f"cell function {name!r}: use one of {', '.join(CELL_FUNCTIONS)} or 'package.module:function'")

    try:
        func = getattr(importlib.import_module(module_name), func_name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"cell function {name!r} cannot be imported ({exc})") from None
    if not callable(func):
        raise ConfigError(f"cell function {name!r} is not callable")
    return func
