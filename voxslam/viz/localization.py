"""Figures of the localization chapter (thesis 4.1.3): preprocessing steps, an ICP pair,
the branch taken per frame, trajectories against ground truth and stage timings."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .common import PALETTE, plot_trajectories_top, style_3d, subsample

__all__ = [
    "BRANCH_COLORS",
    "plot_preprocess_counts",
    "preprocess_figure",
    "plot_pair_top",
    "plot_branches",
    "plot_run_top",
    "plot_position_errors",
    "plot_stage_times",
]

#: One colour per localizer branch (matplotlib colour names).
BRANCH_COLORS = {
    "init": "black",
    "frame_to_frame": "tab:green",
    "keyframe_check": "tab:orange",
    "new_keyframe": "tab:red",
    "skipped": "tab:gray",
}


def plot_preprocess_counts(counts: dict[str, int], ax=None, *, title: str = "points after each step"):
    """Bar chart of a :class:`~voxslam.localization.preprocess.PreparedCloud`'s ``counts`` (points per step)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3))
    names, values = list(counts), [counts[k] for k in counts]
    bars = ax.bar(names, values, color="tab:blue")
    ax.bar_label(bars, labels=[f"{v:,}" for v in values], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("points")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return ax


def preprocess_figure(raw_points: np.ndarray, prepared_points: np.ndarray, removed_points: np.ndarray | None = None,
                      normals: np.ndarray | None = None, *, normal_length: float = 0.1, max_points: int = 20000,
                      max_normals: int = 600, seed: int = 0, title: str = "", frame: str = "camera"):
    """Plotly 3D view of one frame's preprocessing (all in one frame, metres): the raw cloud
    (grey, subsampled), the downsampled/filtered points (blue), the points the outlier filter
    removed (red) and a sample of normals (short black segments). ``frame``: the points'
    frame, "camera" (preprocessed at the identity, the default) or "world"."""
    import plotly.graph_objects as go

    fig = go.Figure()
    raw = subsample(np.asarray(raw_points), max_points, seed)
    fig.add_trace(go.Scatter3d(x=raw[:, 0], y=raw[:, 1], z=raw[:, 2], mode="markers", name="raw",
                               marker=dict(size=1, color="lightgrey"), opacity=0.5))
    p = np.asarray(prepared_points)
    fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", name="downsampled + filtered",
                               marker=dict(size=2, color="royalblue")))
    if removed_points is not None and len(removed_points):
        r = np.asarray(removed_points)
        fig.add_trace(go.Scatter3d(x=r[:, 0], y=r[:, 1], z=r[:, 2], mode="markers", name="outliers removed",
                                   marker=dict(size=3, color="crimson")))
    if normals is not None and len(p):
        pts, nrm = subsample(p, max_normals, seed, np.asarray(normals))
        tips = pts + normal_length * nrm
        xs = np.column_stack([pts[:, 0], tips[:, 0], np.full(len(pts), np.nan)]).ravel()
        ys = np.column_stack([pts[:, 1], tips[:, 1], np.full(len(pts), np.nan)]).ravel()
        zs = np.column_stack([pts[:, 2], tips[:, 2], np.full(len(pts), np.nan)]).ravel()
        fig.add_trace(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name="normals", line=dict(color="black", width=2)))
    return style_3d(fig, frame=frame, title=title)


def plot_pair_top(target: np.ndarray, before: np.ndarray, after: np.ndarray, axes=None, *, plane: str = "xz",
                  max_points: int = 8000, seed: int = 0, labels=("before ICP", "after ICP"), info=("", "")):
    """Two panels of a registration: target (grey) with the source before and after (m)."""
    i, j = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(12, 5))
    tgt = subsample(np.asarray(target), max_points, seed)
    every = np.vstack([np.asarray(target), np.asarray(before), np.asarray(after)])
    lo, hi = every[:, [i, j]].min(axis=0), every[:, [i, j]].max(axis=0)
    pad = 0.05 * (hi - lo).max()
    for ax, src, label, text in zip(axes, (before, after), labels, info):
        s = subsample(np.asarray(src), max_points, seed + 1)
        ax.scatter(tgt[:, i], tgt[:, j], s=1, color=PALETTE["reference"], alpha=0.5, label="target")
        ax.scatter(s[:, i], s[:, j], s=1, color=PALETTE["source"], alpha=0.5, label="source")
        ax.set_title(f"{label}\n{text}" if text else label, fontsize=10)
        ax.set_xlabel(f"{plane[0]} [m]")
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
        ax.legend(markerscale=8, fontsize=8, loc="upper right")
    axes[0].set_ylabel(f"{plane[1]} [m]")
    return axes


def plot_branches(steps, ax=None, *, map_updates=None, title: str = "branch taken per frame"):
    """Per-frame branch of a run (``StepResult`` list) as coloured marks on one row per
    branch; keyframes get a ring and map updates a triangle (``map_updates``: frame indices,
    default the steps whose ``map_update`` is set)."""
    if ax is None:
        _, ax = plt.subplots(figsize=(12, 2.6))
    names = [b for b in BRANCH_COLORS if any(s.branch == b for s in steps)]
    names += sorted({s.branch for s in steps} - set(names))
    row = {b: k for k, b in enumerate(names)}
    idx = np.array([s.index for s in steps])
    y = np.array([row[s.branch] for s in steps])
    for b in names:
        m = y == row[b]
        ax.scatter(idx[m], y[m], s=10, marker="|", color=BRANCH_COLORS.get(b, "tab:purple"), label=b)
    kf = np.array([s.keyframe for s in steps])
    if map_updates is None:
        upd = np.array([s.map_update is not None for s in steps])
    else:
        upd = np.isin(idx, np.asarray(list(map_updates), dtype=int))
    ax.scatter(idx[kf], y[kf], s=30, facecolors="none", edgecolors="black", lw=0.8, label="keyframe")
    if upd.any():
        ax.scatter(idx[upd], y[upd] + 0.3, s=14, marker="v", color="tab:blue", label="map update")
    ax.set_yticks(range(len(names)), names)
    ax.set_ylim(-0.6, len(names) - 0.2)
    ax.set_xlabel("frame")
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, ncol=7, loc="lower center", bbox_to_anchor=(0.5, 1.12))
    return ax


def plot_run_top(gt_positions: np.ndarray, estimates: dict[str, np.ndarray], ax=None, *,
                 keyframes: dict[str, np.ndarray] | None = None, plane: str = "xy", title: str = "top view"):
    """Top view: ground truth and one or more estimates (N, 3) in the ground-truth world
    frame, keyframe positions as dots (``keyframes`` maps a label to (K, 3) positions)."""
    trajs = {"ground truth": np.asarray(gt_positions)}
    trajs.update({k: np.asarray(v) for k, v in estimates.items()})
    return plot_trajectories_top(trajs, ax, plane=plane, markers=keyframes, title=title)


def plot_position_errors(errors: dict[str, np.ndarray], ax=None, *, index: np.ndarray | None = None,
                         title: str = "position error (first pose aligned)"):
    """Position error (m) per frame for several runs."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 3))
    for label, e in errors.items():
        e = np.asarray(e)
        x = np.arange(len(e)) if index is None else index
        ax.plot(x, e, lw=1.2, label=f"{label} (final {e[-1]:.3f} m)")
    ax.set_xlabel("frame")
    ax.set_ylabel("error [m]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax


def plot_stage_times(stage_ms: dict[str, dict[str, float]], ax=None, *, title: str = "time per frame by stage"):
    """Stacked horizontal bars: for each run label, milliseconds per frame of each stage."""
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 1.2 + 0.6 * len(stage_ms)))
    labels = list(stage_ms)
    stages = list(dict.fromkeys(k for v in stage_ms.values() for k in v))
    left = np.zeros(len(labels))
    for k, stage in enumerate(stages):
        vals = np.array([stage_ms[lab].get(stage, 0.0) for lab in labels])
        ax.barh(labels, vals, left=left, label=stage, color=f"C{k}")
        left += vals
    for y, total in enumerate(left):
        ax.text(total, y, f" {total:.0f} ms", va="center", fontsize=8)
    ax.set_xlabel("ms per frame")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.15))
    ax.grid(axis="x", alpha=0.3)
    return ax
