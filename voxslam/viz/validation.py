"""Figures of the validation chapter (notebook 05 and the run folders' ``plots/``).

Every function takes arrays or metric results and returns a matplotlib Axes/Figure; the
metrics themselves come from :mod:`voxslam.validation.metrics`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from ..validation import metrics as M
from .common import ESTIMATE_COLORS, PALETTE
from .render import FigureJob, save_figures

__all__ = [
    "plot_trajectory_overlay",
    "plot_ate_over_time",
    "plot_rpe_histograms",
    "plot_rpe_distributions",
    "run_colors",
    "plot_drift_per_length",
    "plot_map_error_histograms",
    "plot_fscore_vs_tau",
    "plot_ground_truth_audit",
    "run_curves",
    "keyframe_rows",
    "run_figures",
    "save_run_plots",
]


def _axes(ax, figsize=(6, 4)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def run_colors(labels) -> dict:
    """One colour per run label, in order (:data:`~voxslam.viz.common.ESTIMATE_COLORS`), so a run
    keeps its colour in every figure of a chapter."""
    return {label: ESTIMATE_COLORS[k % len(ESTIMATE_COLORS)] for k, label in enumerate(labels)}


def plot_trajectory_overlay(gt_positions, est_positions, ax=None, *, keyframes=None, label="estimate", title="",
                            color=None):
    """Top view (x-y, m) of the ground truth and the aligned estimate; keyframes as dots."""
    ax = _axes(ax, (6, 6))
    ax.plot(gt_positions[:, 0], gt_positions[:, 1], "-", color=PALETTE["ground truth"], lw=2.5, alpha=0.45,
            label="ground truth")
    ax.plot(est_positions[:, 0], est_positions[:, 1], "-", lw=1.3, label=label, color=color or PALETTE["estimate"])
    if keyframes is not None and len(keyframes):
        ax.scatter(est_positions[keyframes, 0], est_positions[keyframes, 1], s=10, c=PALETTE["keyframes"], zorder=3,
                   label="keyframes")
    ax.scatter(*gt_positions[0, :2], marker="o", s=80, facecolor="none", edgecolor=PALETTE["start"], lw=1.5,
               zorder=5, label="start")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    # below the axes: a path fills any corner of its own top view (the legend covered its end)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    ax.set_title(title or "trajectory (SE(3)-aligned)")
    return ax


def plot_ate_over_time(stamps, errors, ax=None, *, label="ATE", title="absolute trajectory error", color=None):
    """Per-frame position error (m) against time (s)."""
    ax = _axes(ax)
    t = np.asarray(stamps) - stamps[0]
    ax.plot(t, errors, lw=1.2, color=color, label=f"{label} (RMSE {np.sqrt(np.mean(np.square(errors))):.3f} m)")
    ax.set_xlabel("time [s]"), ax.set_ylabel("error [m]")
    ax.grid(alpha=0.3), ax.legend(fontsize=8)
    ax.set_title(title)
    return ax


def plot_rpe_histograms(rpe_result, axes=None, *, label=""):
    """Histograms of RPE translation (m) and rotation (deg) errors."""
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    axes[0].hist(rpe_result.translation.errors, bins=40, alpha=0.6, label=label or None)
    axes[0].set_xlabel(f"RPE translation [m per {rpe_result.delta:g} {rpe_result.unit}]")
    axes[1].hist(rpe_result.rotation.errors, bins=40, alpha=0.6, label=label or None)
    axes[1].set_xlabel(f"RPE rotation [deg per {rpe_result.delta:g} {rpe_result.unit}]")
    for ax in axes:
        ax.set_ylabel("pairs"), ax.grid(alpha=0.3)
        if label:
            ax.legend(fontsize=8)
    return axes


def plot_rpe_distributions(rpes: dict, axes=None, *, colors: dict | None = None, bins: int = 40):
    """RPE translation (cm) and rotation (deg) errors of several runs (label -> RPE result) as
    outlined histograms on shared bins, one colour per run, the RMSE in the legend.

    Outlines instead of stacked translucent bars keep four runs readable; shared bins make
    the heights comparable (pairs per bin).
    """
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    colors = colors or run_colors(rpes)
    first = next(iter(rpes.values()), None)
    for ax, part, scale, unit in ((axes[0], "translation", 100.0, "cm"), (axes[1], "rotation", 1.0, "deg")):
        values = {k: scale * np.asarray(getattr(r, part).errors, dtype=float) for k, r in rpes.items()}
        finite = np.concatenate([v[np.isfinite(v)] for v in values.values()]) if values else np.zeros(0)
        top = float(np.quantile(finite, 0.995)) if len(finite) else 1.0
        edges = np.linspace(0.0, max(top, 1e-9), bins + 1)
        for label, v in values.items():
            rmse = float(np.sqrt(np.mean(np.square(v[np.isfinite(v)])))) if np.isfinite(v).any() else float("nan")
            ax.hist(np.clip(v, 0, edges[-1]), bins=edges, histtype="step", lw=1.6, color=colors.get(label),
                    label=f"{label}: RMSE {rmse:.2f} {unit}")
        per = f"{first.delta:g} {first.unit}" if first is not None else "step"
        ax.set_xlabel(f"RPE {part} [{unit} per {per}] (last bin: larger)")
        ax.set_ylabel("pairs")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return axes


def plot_drift_per_length(drift_result, ax=None, *, label="", color=None):
    """Translational drift (%) per segment length (m), KITTI devkit style."""
    ax = _axes(ax)
    lengths = [d.length for d in drift_result.per_length]
    values = [d.trans_pct for d in drift_result.per_length]
    ax.plot(lengths, values, "o-", color=color, label=label or f"mean {drift_result.trans_pct:.2f} %")
    ax.set_xlabel("segment length [m]"), ax.set_ylabel("translational drift [%]")
    ax.grid(alpha=0.3), ax.legend(fontsize=8)
    ax.set_title("drift per segment length")
    return ax


def plot_map_error_histograms(chamfer_result, ax=None, *, clip: float = 0.5):
    """Histograms of nearest-neighbour distances in both Chamfer directions (m)."""
    ax = _axes(ax)
    bins = np.linspace(0, clip, 50)
    ax.hist(np.minimum(chamfer_result.est_to_ref, clip), bins=bins, histtype="step", lw=1.6, density=True,
            color=PALETTE["estimate"], label=f"accuracy (est→ref), mean {chamfer_result.accuracy_m:.3f} m")
    ax.hist(np.minimum(chamfer_result.ref_to_est, clip), bins=bins, histtype="step", lw=1.6, density=True,
            color=PALETTE["odometry"], label=f"completeness (ref→est), mean {chamfer_result.completeness_m:.3f} m")
    ax.set_xlabel(f"distance [m] (last bin: ≥ {clip} m)"), ax.set_ylabel("density [1/m]")
    ax.grid(alpha=0.3), ax.legend(fontsize=8, loc="upper right")
    ax.set_title("map errors (Chamfer directions)")
    return ax


def plot_fscore_vs_tau(chamfer_result, ax=None, *, taus=None, label=""):
    """Precision, recall and F-score as functions of the tolerance τ (m)."""
    ax = _axes(ax)
    taus = np.linspace(0.01, 0.3, 30) if taus is None else np.asarray(taus)
    scores = M.fscore_from_distances(chamfer_result.est_to_ref, chamfer_result.ref_to_est, list(taus))
    values = list(scores.values())
    prefix = f"{label} " if label else ""
    ax.plot(taus, [s.fscore for s in values], "-", lw=2, label=f"{prefix}F-score")
    ax.plot(taus, [s.precision for s in values], "--", label=f"{prefix}precision")
    ax.plot(taus, [s.recall for s in values], ":", label=f"{prefix}recall")
    ax.set_xlabel("τ [m]"), ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3), ax.legend(fontsize=8)
    ax.set_title("F-score vs tolerance")
    return ax


def plot_ground_truth_audit(steps, ax=None, *, suspects=(), title="the ground truth against the depth"):
    """Per step of :func:`voxslam.validation.ground_truth_audit.audit_ground_truth`: the
    ground truth's step length and how far the depth corrects it (cm), the ``suspects``
    (:func:`~voxslam.validation.ground_truth_audit.suspect_steps`) in red, steps the depth
    could not test (``valid`` false) as grey marks at the axis."""
    ax = _axes(ax, (9, 3.2))
    frames = np.array([s.frame for s in steps])
    ax.plot(frames, [100 * s.gt_step_m for s in steps], color=PALETTE["ground truth"], lw=1, label="ground-truth step")
    tested = [s for s in steps if s.valid]
    ax.bar([s.frame for s in tested], [100 * s.correction_m for s in tested], color="0.55", width=0.8,
           label="correction by the depth")
    untested = [s.frame for s in steps if not s.valid]
    if untested:
        ax.plot(untested, np.zeros(len(untested)), "x", color="0.3", label="not tested (no overlap)")
    for s in suspects:
        ax.bar([s.frame], [100 * s.correction_m], color="tab:red", width=0.8)
        ax.annotate(f"{s.frame}->{s.next_frame}: {100 * s.correction_m:.1f} cm / {s.correction_deg:.1f} deg, "
                    f"fitness {s.fitness_gt:.2f} -> {s.fitness_depth:.2f}", (s.frame + 0.5, 100 * s.correction_m),
                    textcoords="offset points", xytext=(8, -10), fontsize=8, color="tab:red",
                    bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "edgecolor": "none", "alpha": 0.8})
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("frame (its step to the next)")
    ax.set_ylabel("step / correction [cm]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    return ax


def run_curves(result, *, drift_lengths=(1.0, 2.0, 3.0, 4.0, 5.0), drift_step: int = 10) -> dict:
    """Metric objects behind the plots of one run: ``ate``, ``rpe``, ``drift``, ``chamfer``
    (each ``None`` when not computable)."""
    out = {"ate": None, "rpe": None, "drift": None, "chamfer": None}
    if result.ground_truth is not None and len(result.ground_truth) >= 3:
        est, gt = result.estimate_at_ground_truth().poses, result.ground_truth.poses
        out["ate"] = M.ate(est, gt, align="se3")
        out["rpe"] = M.rpe(est, gt, delta=1, unit="frames")
        path = result.ground_truth.path_length()
        lengths = [L for L in drift_lengths if L < path]
        if lengths:
            try:
                out["drift"] = M.kitti_drift(est, gt, lengths=lengths, step=drift_step, align="se3")
            except Exception:  # too few segments on a short run: no drift plot
                out["drift"] = None
    out["chamfer"] = result.map_errors()
    return out


def save_run_plots(result, folder: str | Path, *, processes: int | None = None,
                   beside: Callable[[], None] | None = None) -> list[Path]:
    """Write the standard plots of one run as PNG files into ``folder``; returns the paths.

    ``processes`` and ``beside`` as in :func:`voxslam.viz.render.save_figures` (by default two
    processes where the machine allows: the files are the same, drawn in about half the
    time; ``beside`` is the caller's other work, run while the second process draws)."""
    matplotlib.use("Agg", force=False)

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return save_figures(run_figures(result, run_curves(result)), folder, processes=processes, beside=beside)


def run_figures(result, curves: dict) -> list[FigureJob]:
    """The standard plots of one run (see :func:`save_run_plots`) as ``(file name, draw)``
    jobs, from :func:`run_curves`' ``curves``; only those whose curves exist."""
    jobs: list[FigureJob] = []

    def figure(name, size, plot, ncols=1):
        def draw():
            fig, ax = plt.subplots(1, ncols, figsize=size)
            plot(ax)
            return fig
        jobs.append((name, draw))

    ate = curves["ate"]
    if ate is not None:
        figure("trajectory.png", (6, 6), lambda ax: plot_trajectory_overlay(
            result.ground_truth.positions, ate.aligned_positions, ax, keyframes=keyframe_rows(result),
            title=f"{result.name}: trajectory"))
        figure("ate_over_time.png", (7, 3.5), lambda ax: plot_ate_over_time(result.ground_truth.stamps, ate.errors, ax))
        figure("rpe_histograms.png", (9, 3.5), lambda axes: plot_rpe_histograms(curves["rpe"], axes), ncols=2)
    if curves["drift"] is not None:
        figure("drift.png", (6, 3.5), lambda ax: plot_drift_per_length(curves["drift"], ax))
    if curves["chamfer"] is not None:
        figure("map_errors.png", (7, 3.5), lambda ax: plot_map_error_histograms(curves["chamfer"], ax))
        figure("fscore_vs_tau.png", (6, 3.5), lambda ax: plot_fscore_vs_tau(curves["chamfer"], ax))
    return jobs


def keyframe_rows(result) -> np.ndarray:
    """Rows of the keyframes among the frames with ground truth (the rows of the aligned estimate)."""
    row_of_position = {int(pos): row for row, pos in enumerate(result.gt_positions)}
    position_of_index = {s.index: i for i, s in enumerate(result.steps)}
    rows = [row_of_position.get(position_of_index.get(k, -1)) for k in result.keyframes]
    return np.array([r for r in rows if r is not None], dtype=int)
