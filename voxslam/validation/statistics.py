"""Statistics over repeated runs: the mean of a metric over seeds with its confidence interval."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
import pandas as pd
from scipy import stats

__all__ = ["aggregate"]


def aggregate(frame, x: str, y: str, by: str | Iterable[str] | None = None, *, level: float = 0.95):
    """Mean of ``y`` over seeds (and anything else not in ``x``/``by``), with a t-interval.

    Only rows with ``status == "ok"`` and a finite ``y`` count. Returns one row per
    ``(by..., x)`` with ``n``, ``mean``, ``std`` (sample std-dev), ``lo``/``hi`` (the
    ``level`` confidence interval of the mean: mean ± t·std/√n; equal to the mean when
    ``n == 1``), ``min`` and ``max``.
    """
    groups = [by] if isinstance(by, str) else list(by or [])
    for col in (x, y, *groups):
        if col not in frame.columns:
            raise KeyError(f"sweep table has no column {col!r}; columns: {', '.join(map(str, frame.columns))}")
    ok = frame[frame["status"] == "ok"] if "status" in frame.columns else frame
    ok = ok[np.isfinite(pd.to_numeric(ok[y], errors="coerce"))]
    rows = []
    for key, part in ok.groupby([*groups, x], sort=True, dropna=False):
        values = part[y].to_numpy(dtype=float)
        n = len(values)
        mean = float(values.mean())
        std = float(values.std(ddof=1)) if n > 1 else 0.0
        half = float(stats.t.ppf(0.5 + level / 2, n - 1) * std / math.sqrt(n)) if n > 1 else 0.0
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip([*groups, x], key)), "n": n, "mean": mean, "std": std, "lo": mean - half,
                     "hi": mean + half, "min": float(values.min()), "max": float(values.max())})
    return pd.DataFrame(rows, columns=[*groups, x, "n", "mean", "std", "lo", "hi", "min", "max"])
