"""Figures of the map-localization chapter (notebook 08): the global search of one frame on
the map, the error in the map's frame over time (lost stretches shaded, fixes marked), and
the verification scores of every hypothesis against a threshold.

Every function takes numpy arrays / relocalization records and returns matplotlib axes.
Positions are in one frame the caller chooses (the ground-truth world, through the map's
anchor, in the notebook), metres.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .common import PALETTE, finish_top_view, subsample

__all__ = ["plot_global_search", "plot_map_error_over_time", "plot_hypothesis_scores"]

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def _axes(ax, figsize):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def plot_global_search(map_points: np.ndarray, keyframes: np.ndarray, candidates: list[tuple[int, np.ndarray | None, bool]],
                       ax=None, *, truth: np.ndarray | None = None, accepted: np.ndarray | None = None,
                       plane: str = "xy", max_points: int = 30000, title: str = "global search of one frame"):
    """Top view of one frame's global search.

    Args:
        map_points: (N, 3) map points (grey); keyframes: (K, 3) keyframe positions (small dots).
        candidates: per candidate keyframe ``(keyframe, hypothesis position (3,) or None,
            right)``: the candidate keyframe is ringed and joined to where its registration put
            the frame (green when ``right``, red otherwise; no line when it did not register).
        truth: (3,) the frame's true position (black star); accepted: (3,) the accepted fix.
    """
    ax = _axes(ax, (7, 6))
    i, j = _PLANES[plane]
    pts = subsample(np.asarray(map_points), max_points, 0)
    ax.scatter(pts[:, i], pts[:, j], s=0.3, color=PALETTE["reference"], alpha=0.4, label="map", rasterized=True)
    kf = np.asarray(keyframes)
    # keyframes in a neutral grey here: red means a wrong hypothesis in this plot
    ax.scatter(kf[:, i], kf[:, j], s=6, color="0.35", alpha=0.6, label="map keyframes")
    for n, (k, position, right) in enumerate(candidates):
        color = PALETTE["loop"] if right else "tab:red"
        ax.scatter(kf[k, i], kf[k, j], s=90, facecolor="none", edgecolor="tab:purple", lw=1.2,
                   label="candidate keyframes" if n == 0 else None, zorder=3)
        ax.annotate(str(n + 1), (kf[k, i], kf[k, j]), xytext=(4, 4), textcoords="offset points", fontsize=8,
                    color="tab:purple")
        if position is not None:
            ax.plot([kf[k, i], position[i]], [kf[k, j], position[j]], color=color, lw=0.8, alpha=0.8, zorder=3)
            ax.scatter(position[i], position[j], marker="x", s=40, color=color, zorder=4,
                       label=("hypothesis (right)" if right else "hypothesis (wrong)"))
    if truth is not None:
        ax.scatter(truth[i], truth[j], marker="*", s=200, color=PALETTE["ground truth"], zorder=5, label="true position")
    if accepted is not None:
        ax.scatter(accepted[i], accepted[j], marker="o", s=120, facecolor="none", edgecolor=PALETTE["loop"], lw=2,
                   zorder=6, label="accepted fix")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    finish_top_view(ax, plane, title)
    # below the axes: inside ("best") it covered part of the map
    ax.legend(unique.values(), unique.keys(), loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize=8,
              frameon=False)
    return ax


def plot_map_error_over_time(positions: np.ndarray, errors: np.ndarray, ax=None, *, lost: np.ndarray | None = None,
                             fixes: list[tuple[int, bool]] | None = None, odometry: tuple[np.ndarray, np.ndarray] | None = None,
                             false_fix_m: float | None = None, map_own: tuple[np.ndarray, np.ndarray] | None = None,
                             title: str = "error in the map's frame"):
    """Position error (m) per frame position of a run in a saved map.

    Args:
        positions, errors: (F,) frame positions (in the run, 0 = its first frame) with a
            verified pose and their error (m).
        lost: (T,) bool per frame position: no verified pose (shaded).
        fixes: ``(position, relocalization)`` of each fix (first fix green, relocalizations orange).
        odometry: ``(positions, errors)`` of the same frames tracked by odometry alone (drift).
        false_fix_m: draw the false-fix distance (it judges fixes, not tracked frames).
        map_own: ``(positions, errors)``: the pose the map itself gives those frames against
            their ground truth (:func:`voxslam.validation.localization_audit.against_map`):
            where the map and the ground truth disagree.
    """
    ax = _axes(ax, (9, 3.5))
    if odometry is not None:
        ax.plot(odometry[0], odometry[1], color=PALETTE["odometry"], lw=1.2, label="odometry alone (no map)")
    ax.plot(positions, errors, ".", ms=2.5, color=PALETTE["estimate"], label="in the saved map")
    if map_own is not None:
        ax.plot(map_own[0], map_own[1], "x", ms=5, color=PALETTE["ground truth"],
                label="the map's own pose of the frame, against the truth")
    if lost is not None and np.any(lost):
        lost = np.asarray(lost, dtype=bool)
        edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
        for n, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
            ax.axvspan(a - 0.5, b - 0.5, color="0.85", zorder=0, label="no verified pose" if n == 0 else None)
    for n, (position, relocalization) in enumerate(fixes or []):
        ax.axvline(position, color="tab:orange" if relocalization else PALETTE["loop"], lw=1, ls="--",
                   label=("relocalization" if relocalization else "first fix") if n < 2 else None)
    if false_fix_m is not None:
        ax.axhline(false_fix_m, color=PALETTE["threshold"], lw=0.8, ls=":",
                   label=f"false-fix distance {false_fix_m} m (for fixes)")
    ax.set_xlabel("position in the run [frames]")
    ax.set_ylabel("position error [m]")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return ax


def plot_hypothesis_scores(fitness: np.ndarray, violation: np.ndarray, right: np.ndarray, ax=None, *,
                           min_fitness: float | None = None, max_violation: float | None = None,
                           title: str = "every registered hypothesis"):
    """Fitness versus free-space violation of hypotheses, right (green) or wrong (red) by
    ground truth, with the verification thresholds (the accepted corner is bottom right)."""
    ax = _axes(ax, (5.5, 4.5))
    right = np.asarray(right, dtype=bool)
    ax.scatter(np.asarray(fitness)[~right], np.asarray(violation)[~right], s=14, color="tab:red", alpha=0.7,
               label="wrong (> 10 cm / 5 deg)")
    ax.scatter(np.asarray(fitness)[right], np.asarray(violation)[right], s=14, color=PALETTE["loop"], alpha=0.7,
               label="right")
    if min_fitness is not None:
        ax.axvline(min_fitness, color=PALETTE["threshold"], lw=1, label=f"min fitness {min_fitness:.2f}")
    if max_violation is not None:
        ax.axhline(max_violation, color=PALETTE["threshold"], lw=1, ls="--", label=f"max violation {max_violation:.2f}")
    ax.set_xlabel("fitness (fraction of the frame's cells explained)")
    ax.set_ylabel("free-space violation")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(-0.02, max(0.8, float(np.max(violation, initial=0)) + 0.02))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title)
    return ax
