"""Parameter sweeps: config fields x datasets x noise seeds -> one tidy table.

Quick start::

    from voxslam.sweeps import sweep
    res = sweep("configs/sweeps/sigma.yaml")            # local process pool
    res.table                                           # pandas DataFrame, one row per run

    from dask.distributed import Client
    res = sweep("configs/sweeps/sigma.yaml", client=Client("tcp://scheduler:8786"))

- :mod:`.spec` — the YAML spec, its validation and its expansion into :class:`Cell` s
  (each with a stable id hashed from its resolved config, dataset, seed, noise, frames and
  the code version, :func:`code_digest`).
- :mod:`.cells` — what a cell computes: :func:`run_cell` (``pipeline.run``; the default)
  or the cheap :func:`noise_cell`; any picklable ``cell_fn(cell) -> dict`` works.
- :mod:`.execute` — where cells run: this process, a local process pool, or Dask.
- :mod:`.table` — the table's columns, atomic Parquet/CSV writes, :func:`comparable`,
  :func:`aggregate` (mean and confidence interval over seeds).
- :mod:`.runner` — :func:`sweep`: resume, run, write.

Command line: ``voxslam sweep SPEC.yaml [--workers N] [--scheduler ADDRESS]``.
"""

from ..validation.statistics import aggregate
from .cells import CELL_FUNCTIONS, noise_cell, open_cell_dataset, resolve_cell_function, run_cell
from .execute import execute_cell
from .runner import SweepResult, plan, sweep
from .spec import Cell, RandomSpec, SweepSpec, cell_id, code_digest, load_spec, spec_from_dict
from .table import TIMING_COLUMNS, comparable, flatten_metrics, read_table, write_table

__all__ = [
    "CELL_FUNCTIONS",
    "Cell",
    "RandomSpec",
    "SweepResult",
    "SweepSpec",
    "TIMING_COLUMNS",
    "aggregate",
    "cell_id",
    "code_digest",
    "comparable",
    "execute_cell",
    "flatten_metrics",
    "load_spec",
    "noise_cell",
    "open_cell_dataset",
    "plan",
    "read_table",
    "resolve_cell_function",
    "run_cell",
    "spec_from_dict",
    "sweep",
    "write_table",
]
