"""Figures of the loop-closure chapter (notebook 06): trajectories before/after with loop
edges, ATE over time, loop scores, and the map before/after.

Every function takes numpy arrays / loop records and returns matplotlib axes; the only
helper that reads a :class:`~voxslam.pipeline.Result` is :func:`before_after`, which
aligns both trajectories to the ground truth the way ATE does (Umeyama SE(3)).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..validation import metrics as M
from ..validation.metrics import fscore_from_distances
from .common import PALETTE, finish_top_view, subsample

__all__ = [
    "before_after",
    "plot_loop_trajectories",
    "plot_ate_before_after",
    "plot_loop_scores",
    "plot_map_error_top",
    "plot_fscore_before_after",
    "STATUS_COLORS",
]

#: Colour of a loop record by status.
STATUS_COLORS = {"accepted": PALETTE["loop"], "pruned": "tab:red", "rejected": PALETTE["rejected"]}

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def before_after(result) -> dict:
    """Ground truth and both estimates of a loop-closure run, aligned like ATE.

    Returns a dict with ``stamps`` (F,), ``gt`` / ``before`` / ``after`` (F, 3) positions in
    the ground-truth frame (each estimate aligned by its own Umeyama SE(3) fit, as ATE
    does), ``ate_before`` / ``ate_after`` (F,) per-frame errors (m) and ``loops``
    (:class:`~voxslam.loops.report.LoopRecord` list; empty without loop closure, when
    ``before`` is the trajectory itself).
    """
    if result.ground_truth is None:
        raise ValueError("before_after needs a run with ground truth")
    gt, at = result.ground_truth.poses, result.gt_positions  # the frames with ground truth
    report = result.loops
    out = {"stamps": np.asarray(result.trajectory.stamps)[at], "gt": gt[:, :3, 3].copy(),
           "loops": list(report.loops) if report is not None else []}
    before = report.poses_before_loops if report is not None else result.trajectory.poses
    for key, poses in (("before", np.array(before)[at]), ("after", result.trajectory.poses[at])):
        a = M.ate(poses, gt)
        out[key] = np.asarray(a.aligned_positions)
        out[f"ate_{key}"] = np.asarray(a.errors)
    return out


def _axes(ax, figsize=(6, 6)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def plot_loop_trajectories(gt: np.ndarray, before: np.ndarray, after: np.ndarray, loops: list, ax=None, *,
                           plane: str = "xy", show_rejected: bool = False, title: str = "loop closure (top view)"):
    """Top view of ground truth, odometry alone and the corrected trajectory (m), with each
    loop edge drawn between the corrected positions of its two frames (green accepted, red
    pruned by the optimiser, grey rejected by verification if ``show_rejected``); ``loops``
    are :class:`~voxslam.loops.report.LoopRecord` (``Result.loops.loops``)."""
    ax = _axes(ax)
    i, j = _PLANES[plane]
    ax.plot(gt[:, i], gt[:, j], color=PALETTE["ground truth"], lw=2.5, alpha=0.45, label="ground truth")
    ax.plot(before[:, i], before[:, j], color=PALETTE["odometry"], lw=1.2, label="odometry alone")
    ax.plot(after[:, i], after[:, j], color=PALETTE["estimate"], lw=1.5, label="with loop closure")
    drawn = set()
    for rec in loops:
        status = str(rec.status)
        if status == "rejected" and (not show_rejected or rec.transformation is None):
            continue
        a, b = after[rec.pos_i], after[rec.pos_j]
        ax.plot([a[i], b[i]], [a[j], b[j]], color=STATUS_COLORS[status], lw=1.0,
                ls="--" if status != "accepted" else "-",
                label=f"loop ({status})" if status not in drawn else None, zorder=4)
        drawn.add(status)
    ax.scatter(*gt[0, [i, j]], marker="o", s=80, facecolor="none", edgecolor=PALETTE["start"], lw=1.5, zorder=5,
               label="start")
    return finish_top_view(ax, plane, title)


def plot_ate_before_after(stamps: np.ndarray, ate_before: np.ndarray, ate_after: np.ndarray, ax=None, *,
                          loop_stamps: np.ndarray | None = None, title: str = "ATE over time"):
    """Per-frame position error (m) of odometry alone and with loop closure; vertical lines
    at the times accepted loops were found (``loop_stamps``, s)."""
    ax = _axes(ax, (8, 3.5))
    t = np.asarray(stamps) - stamps[0]
    ax.plot(t, ate_before, color=PALETTE["odometry"], label=f"odometry alone (RMSE {np.sqrt(np.mean(ate_before**2)):.3f} m)")
    ax.plot(t, ate_after, color=PALETTE["estimate"], label=f"with loop closure (RMSE {np.sqrt(np.mean(ate_after**2)):.3f} m)")
    for k, s in enumerate(np.asarray(loop_stamps if loop_stamps is not None else [])):
        ax.axvline(s - stamps[0], color=PALETTE["loop"], lw=0.8, alpha=0.6, label="loop found" if k == 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return ax


def plot_loop_scores(loops: list, ax=None, *, min_fitness: float | None = None,
                     max_rmse: float | None = None, title: str = "verified loop candidates"):
    """Fitness vs inlier RMSE of every registered candidate, coloured by status, with the
    acceptance thresholds as lines."""
    ax = _axes(ax, (5, 4))
    for status, color in STATUS_COLORS.items():
        recs = [r for r in loops if r.status == status and r.transformation is not None]
        if recs:
            ax.scatter([r.fitness for r in recs], [r.rmse_m for r in recs], color=color, s=18,
                       label=f"{status} ({len(recs)})")
    if min_fitness is not None:
        ax.axvline(min_fitness, color="k", ls=":", lw=0.8)
    if max_rmse is not None:
        ax.axhline(max_rmse, color="k", ls=":", lw=0.8)
    ax.set_xlabel("fitness (matched fraction)")
    ax.set_ylabel("inlier RMSE [m]")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no candidate was registered", ha="center", va="center", transform=ax.transAxes)
    ax.set_title(title)
    return ax


def plot_map_error_top(points: np.ndarray, distances: np.ndarray, ax=None, *, plane: str = "xy", clip: float = 0.2,
                       max_points: int = 40000, seed: int = 0, title: str = "map error"):
    """Top view of map points (m) coloured by their distance to the reference (m, clipped)."""
    ax = _axes(ax)
    i, j = _PLANES[plane]
    pts, d = subsample(np.asarray(points), max_points, seed, np.asarray(distances))
    order = np.argsort(d)                      # large errors drawn last, on top
    sc = ax.scatter(pts[order, i], pts[order, j], c=np.minimum(d[order], clip), s=0.5, cmap="viridis",
                    vmin=0, vmax=clip)
    ax.figure.colorbar(sc, ax=ax, shrink=0.7, label=f"distance to reference [m] (clipped at {clip})")
    ax.set_xlabel(f"{plane[0]} [m]")
    ax.set_ylabel(f"{plane[1]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    return ax


def plot_fscore_before_after(before, after, ax=None, *, taus=None, title: str = "map F-score vs tolerance"):
    """F-score vs tolerance of two :class:`~voxslam.validation.metrics.map_errors.ChamferResult` (before, after)."""
    ax = _axes(ax, (5, 4))
    taus = np.asarray(taus if taus is not None else np.linspace(0.01, 0.2, 20))
    for label, ch, color in (("odometry alone", before, PALETTE["odometry"]),
                             ("with loop closure", after, PALETTE["estimate"])):
        scores = fscore_from_distances(ch.est_to_ref, ch.ref_to_est, list(taus))
        ax.plot(taus, [scores[t].fscore for t in taus], color=color, label=label)
    ax.axvline(0.05, color="k", ls=":", lw=0.8)
    ax.set_xlabel("tolerance tau [m]")
    ax.set_ylabel("F-score")
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return ax
