"""Sweep plots: a metric versus a swept key, one line per group, confidence band over seeds.

Takes the table of :func:`voxslam.sweeps.sweep` (a pandas DataFrame); the statistics come
from :func:`voxslam.validation.statistics.aggregate` (mean and t-interval of the mean over seeds).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ..validation.statistics import aggregate

__all__ = ["plot_metric_vs", "plot_sweep_panels", "metric_label", "numeric_columns", "value_range"]

_AT_LABELS = {"fscore": "F-score", "precision": "precision", "recall": "recall"}
_MARKERS = ("o", "s", "^", "D", "v", "P")
_DASHES = ("-", "--", "-.", ":")
_LABELS = {
    "ate_rmse_m": "ATE RMSE [m]",
    "ate_median_m": "ATE median [m]",
    "ate_max_m": "ATE max [m]",
    "rpe_trans_rmse_m": "RPE trans RMSE [m/frame]",
    "rpe_rot_rmse_deg": "RPE rot RMSE [deg/frame]",
    "drift_trans_pct": "drift trans [%]",
    "drift_rot_deg_per_m": "drift rot [deg/m]",
    "chamfer_est_to_ref_m": "Chamfer est→ref (accuracy) [m]",
    "chamfer_ref_to_est_m": "Chamfer ref→est (completeness) [m]",
    "noise.std": "noise σ [m]",
    "noise.probability": "noise probability",
    "map.voxel_size": "map voxel size [m]",
    "odometry.voxel_factor": "odometry cell / map voxel",
}


def metric_label(column: str) -> str:
    """A readable axis label for a table column (units in brackets when known)."""
    if column in _LABELS:
        return _LABELS[column]
    if "@" in column:
        what, tau = column.split("@", 1)
        return f"{_AT_LABELS.get(what, what)} @ τ = {tau} m"
    return column


def value_range(column: str) -> tuple[float, float]:
    """The values ``column`` can take: [0, 1] for fractions (F-score, precision, recall at a
    τ), [0, inf) for errors, distances, percentages, times and counts, else unbounded.

    A band (a t-interval or ± one std-dev of few seeds) can reach outside it; the plots clip
    it there, because an ATE below 0 m or an F-score above 1 is not a possible outcome.
    """
    what = column.split("@", 1)[0]
    if what in _AT_LABELS:
        return 0.0, 1.0
    if column.endswith(("_m", "_deg", "_pct", "_deg_per_m", "_s", "_ms", "_bytes")) or column in (
            "frames", "keyframes", "map_updates", "flagged", "loops_accepted", "loops_rejected", "loops_false"):
        return 0.0, np.inf
    return -np.inf, np.inf


def numeric_columns(table, *, exclude=("seed", "duration_s", "max_frames")) -> list[str]:
    """Columns with at least one finite number (for axis pickers)."""
    out = []
    for col in table.columns:
        if col in exclude or table[col].dtype == bool:
            continue
        values = pd.to_numeric(table[col], errors="coerce")
        if np.isfinite(values.to_numpy(dtype=float)).any():
            out.append(col)
    return out


def plot_metric_vs(table, x: str, y: str, hue: str | None = "base", *, ax=None, band: str = "ci",
                   level: float = 0.95, show_points: bool = True, title: str | None = None):
    """``y`` (mean over seeds) versus ``x``, one line per value of ``hue``, with a band.

    Args:
        table: a sweep table (only ``status == "ok"`` rows count).
        x, y: column names (e.g. ``"noise.std"``, ``"ate_rmse_m"``, ``"fscore@0.2"``).
        hue: column that splits lines (``None``: one line).
        band: ``"ci"`` (``level`` confidence interval of the mean), ``"std"`` (± one
            sample std-dev), ``"minmax"`` or ``None``.
        show_points: draw each run as a faint dot.
    Returns:
        the matplotlib Axes.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    by = hue if hue is not None and hue in table.columns else None
    stats = aggregate(table, x, y, by=by, level=level)
    groups = [(None, stats)] if by is None else list(stats.groupby(by, sort=True))
    ok = table[table["status"] == "ok"] if "status" in table.columns else table
    for k, (key, part) in enumerate(groups):
        label = None if key is None else f"{by} = {key[0] if isinstance(key, tuple) else key}"
        part = part.sort_values(x)
        xs = part[x].to_numpy(dtype=float)
        # distinct markers and dashes keep coinciding curves visible
        line, = ax.plot(xs, part["mean"], marker=_MARKERS[k % len(_MARKERS)], ls=_DASHES[k % len(_DASHES)],
                        lw=1.8, ms=7 - 1.5 * (k % 3), label=label)
        if band == "ci":
            lo, hi = part["lo"], part["hi"]
        elif band == "std":
            lo, hi = part["mean"] - part["std"], part["mean"] + part["std"]
        elif band == "minmax":
            lo, hi = part["min"], part["max"]
        else:
            lo = hi = None
        if lo is not None:  # clipped to the values y can take (see value_range)
            vmin, vmax = value_range(y)
            lo = np.clip(lo.to_numpy(dtype=float), vmin, vmax)
            hi = np.clip(hi.to_numpy(dtype=float), vmin, vmax)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        if show_points:
            runs = ok if key is None else ok[ok[by] == (key[0] if isinstance(key, tuple) else key)]
            ax.scatter(runs[x].astype(float), runs[y].astype(float), s=10, color=line.get_color(), alpha=0.35)
    ax.set_xlabel(metric_label(x))
    ax.set_ylabel(metric_label(y))
    n = int(stats["n"].max()) if len(stats) else 0
    what = {"ci": f"{int(level * 100)}% CI of the mean", "std": "±1 std", "minmax": "min–max"}.get(band, "")
    if what and band != "minmax" and np.isfinite(value_range(y)).any():
        what += ", clipped to the valid range"
    ax.set_title(title if title is not None else f"{metric_label(y)} vs {metric_label(x)}"
                 + (f"  (band: {what}, n ≤ {n})" if what else ""), fontsize=10)
    ax.grid(True, alpha=0.3)
    if by is not None:
        ax.legend(fontsize=8)
    return ax


def plot_sweep_panels(table, x: str, ys, hue: str | None = "base", *, band: str = "ci", level: float = 0.95,
                      figsize_per_panel=(5.0, 3.6)):
    """One :func:`plot_metric_vs` panel per column in ``ys``, side by side; returns the Figure."""
    ys = [ys] if isinstance(ys, str) else list(ys)
    fig, axes = plt.subplots(1, len(ys), figsize=(figsize_per_panel[0] * len(ys), figsize_per_panel[1]),
                             squeeze=False)
    for ax, y in zip(axes[0], ys):
        plot_metric_vs(table, x, y, hue, ax=ax, band=band, level=level, title=metric_label(y))
    fig.tight_layout()
    return fig
