"""The sweep table: one tidy row per run, written atomically as Parquet (or CSV).

Columns, in order:

- ``cell_id``, ``status`` (``"ok"`` / ``"failed"``), ``base``, ``dataset``, ``noise``,
  ``seed``, ``max_frames``;
- every swept key (``noise.std``, ..., and ``sample`` for random samples);
- the flattened metrics, sorted by name: nested dicts join with ``.``
  (``branches.f2f``, ``stage_ms_per_frame.icp``); the F-score block becomes
  ``fscore@0.2``, ``precision@0.2``, ``recall@0.2``; lists become JSON text; metric names
  that clash with the columns above get a ``result.`` prefix (``result.dataset``);
- ``error`` (exception type, message and the last traceback lines), ``duration_s``
  (wall time of the cell), ``run_dir`` (results folder, relative to the sweep folder),
  ``code_version`` (voxslam version + git commit), ``cell_fn`` (the cell function that
  computed the row, ``module:name``; one table holds one function's rows) and ``config``
  (the resolved configuration as JSON).

Timing columns (``duration_s``, ``fps``, ``wall_time_s``, ``stage_ms_per_frame.*``, ``timing.*``) and
``run_dir`` differ between otherwise identical runs; :func:`comparable` drops them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd

from ..core.errors import DatasetError
from ..core.fileio import atomic_write, jsonable
from .spec import RESERVED_COLUMNS

__all__ = ["flatten_metrics", "make_row", "rows_to_frame", "read_table", "write_table", "comparable",
           "TIMING_COLUMNS", "LEADING_COLUMNS", "TRAILING_COLUMNS"]

LEADING_COLUMNS = ("cell_id", "status", "base", "dataset", "noise", "seed", "max_frames")
TRAILING_COLUMNS = ("error", "duration_s", "run_dir", "code_version", "cell_fn", "config")
#: Columns that measure time (or name a timestamped folder): equal runs still differ here.
TIMING_COLUMNS = ("duration_s", "fps", "wall_time_s", "run_dir")
TIMING_PREFIXES = ("stage_ms_per_frame.", "timing.")


def _scalar(value):
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return json.dumps(jsonable(value))
    return str(value)


def flatten_metrics(metrics: dict, prefix: str = "") -> dict[str, Any]:
    """Flatten a (nested) metrics dict into ``{column: scalar}`` (see the module docstring)."""
    flat: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if key == "fscore" and not prefix and isinstance(value, dict) and all(isinstance(v, dict) for v in value.values()):
            for tau, entry in value.items():
                for what, number in entry.items():
                    flat[f"{what}@{tau}"] = _scalar(number)
        elif key == "warnings" and isinstance(value, (list, tuple)):
            flat[name] = "; ".join(str(v) for v in value)
        elif isinstance(value, dict):
            flat.update(flatten_metrics(value, prefix=f"{name}."))
        else:
            flat[name] = _scalar(value)
    return flat


def make_row(cell_columns: dict, outcome: dict, *, config: dict | None = None,
             out_dir: Path | None = None) -> dict[str, Any]:
    """A table row from a cell's identifying columns, its outcome and its resolved config.

    ``outcome`` is what :func:`voxslam.sweeps.execute.execute_cell` returns: ``status``,
    ``error``, ``duration_s``, ``metrics`` (flat) and ``run_dir``. ``run_dir`` is stored
    relative to ``out_dir`` when inside it.
    """
    row = dict(cell_columns)
    row["status"] = outcome["status"]
    for key, value in outcome.get("metrics", {}).items():
        row[f"result.{key}" if key in RESERVED_COLUMNS or key in row else key] = value
    run_dir = outcome.get("run_dir")
    if run_dir and out_dir is not None:
        try:
            run_dir = str(Path(run_dir).relative_to(out_dir))
        except ValueError:
            pass
    row.update(error=outcome.get("error", ""), duration_s=float(outcome.get("duration_s", math.nan)),
               run_dir=run_dir, config=None if config is None else json.dumps(config, sort_keys=True))
    return row


def rows_to_frame(rows: Iterable[dict], param_keys: Iterable[str] = ()):
    """A pandas DataFrame with the column order of the module docstring."""
    rows = list(rows)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=[*LEADING_COLUMNS, *param_keys, *TRAILING_COLUMNS])
    params = [k for k in param_keys if k in frame.columns]
    fixed = set(LEADING_COLUMNS) | set(TRAILING_COLUMNS) | set(params)
    others = sorted(c for c in frame.columns if c not in fixed)
    order = [c for c in LEADING_COLUMNS if c in frame.columns] + params + others + \
        [c for c in TRAILING_COLUMNS if c in frame.columns]
    return frame[order].reset_index(drop=True)


def read_table(path: str | Path):
    """Read a sweep table (``.parquet`` or ``.csv``) as a DataFrame."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no sweep table here (run `voxslam sweep SPEC.yaml` first)")
    try:
        if path.suffix == ".csv":
            return pd.read_csv(path, keep_default_na=True)
        return pd.read_parquet(path)
    except Exception as exc:  # pyarrow / parser errors: name the file
        raise DatasetError(f"{path}: cannot read the sweep table ({type(exc).__name__}: {exc}); "
                           "move it away to start the sweep afresh") from None


def write_table(frame, path: str | Path) -> Path:
    """Write ``frame`` atomically (temporary file + rename): Parquet, or CSV for ``*.csv``."""
    path = Path(path)
    if path.suffix == ".csv":
        with atomic_write(path, "w", newline="", encoding="utf-8") as handle:
            frame.to_csv(handle, index=False)
    else:
        with atomic_write(path, "wb") as handle:
            frame.to_parquet(handle, index=False, engine="pyarrow")
    return path


def comparable(frame, *, drop: Iterable[str] = ()):
    """``frame`` without timing columns, rows sorted by ``cell_id``: for equality checks."""
    cols = [c for c in frame.columns
            if c not in TIMING_COLUMNS and not c.startswith(TIMING_PREFIXES) and c not in set(drop)]
    return frame[cols].sort_values("cell_id", kind="stable").reset_index(drop=True)
