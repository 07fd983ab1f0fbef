"""Results folders: everything a run produced, written atomically.

Layout of one run folder (``OUT/<YYYYmmdd-HHMMSS>_<name>/``, with ``OUT/latest`` pointing
at the newest complete run)::

    config.yaml            the resolved configuration
    metrics.json           trajectory and map metrics (see voxslam.validation.evaluation)
    summary.txt            the human-readable summary table
    trajectory_tum.txt     estimated poses (TUM: t x y z qx qy qz qw), ground-truth frame
    trajectory_kitti.txt   the same in KITTI format (3x4 row-major per line)
    groundtruth_tum.txt    ground truth of the same frames (TUM), if known
    groundtruth_kitti.txt
    steps.csv              per-frame branch, fitness, RMSE, novelty, timings
    map.ply                occupied voxel centres (ground-truth world frame)
    map.vxm                the saved voxel map (localizer frame; VoxelMap.load)
    results_bag/           ROS2 bag (mcap): /voxslam/pose (PoseStamped), /voxslam/map (PointCloud2)
    plots/*.png            trajectory, ATE over time, RPE histogram, drift, map errors

The folder is assembled under a hidden temporary name and renamed when complete, so an
interrupted run never leaves a folder that looks finished, and an existing run is never
overwritten.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from pathlib import Path
from typing import Callable


from ..core.errors import DatasetError, MetricsError
from ..core.fileio import atomic_write, atomic_write_text, jsonable, write_ply
from ..data.bag import write_trajectory_bag
from .tables import summary_table

__all__ = ["write_results", "run_folder_name", "resolve_run_dir", "update_latest_link", "report_folder"]


def run_folder_name(name: str, now: float | None = None) -> str:
    """``YYYYmmdd-HHMMSS_<name>`` with characters unsafe in paths replaced."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name.replace("+", "_"))
    return f"{stamp}_{safe}"


def _unique_dir(parent: Path, name: str) -> Path:
    candidate, k = parent / name, 1
    while candidate.exists():
        k += 1
        candidate = parent / f"{name}-{k}"
    return candidate


def update_latest_link(out_root: Path, run_dir: Path) -> None:
    """Point ``out_root/latest`` at ``run_dir`` (atomic replace of the symlink)."""
    link = out_root / "latest"
    tmp = out_root / f".latest.{os.getpid()}"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(run_dir.name, tmp)
    os.replace(tmp, link)


def resolve_run_dir(path: str | Path) -> Path:
    """A run folder from ``path``: the folder itself, or ``path/latest``."""
    path = Path(path)
    if (path / "metrics.json").is_file():
        return path
    if (path / "latest" / "metrics.json").is_file():
        return (path / "latest").resolve()
    raise DatasetError(f"{path}: not a results folder (no metrics.json here or in {path}/latest)")


def _write_steps_csv(path: Path, result) -> None:
    stage_keys = sorted({k for s in result.steps for k in s.timings})
    with atomic_write(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "stamp", "branch", "keyframe", "flagged", "fitness", "rmse_m", "novelty",
                         *[f"t_{k}_s" for k in stage_keys], "message"])
        for s in result.steps:
            writer.writerow([s.index, f"{s.stamp:.6f}", s.branch, int(s.keyframe), int(s.flagged),
                             f"{s.fitness:.6f}", f"{s.rmse:.6f}", f"{s.novelty:.6f}",
                             *[f"{s.timings.get(k, 0.0):.6f}" for k in stage_keys], s.message])


def write_results(result, out_root: str | Path, *, metrics: dict | None = None, summary: str | None = None,
                  plots: Callable[[object, Path], None] | None = None) -> Path:
    """Write a complete run folder under ``out_root`` and return its path.

    Args:
        result: a :class:`voxslam.pipeline.Result`.
        out_root: parent folder; created if missing. ``out_root/latest`` is updated.
        metrics: the metrics dictionary (default ``result.metrics()``).
        summary: text for ``summary.txt`` (default: the single-run summary table).
        plots: writes the run's figures into a folder, ``plots(result, folder)`` (e.g.
            :func:`voxslam.viz.validation.save_run_plots`), called with ``<run>/plots``;
            ``None`` writes none. Passed in so that results stay free of plotting code.
    """
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    final = _unique_dir(out_root, run_folder_name(result.name))
    tmp = out_root / f".partial-{final.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        metrics = result.metrics() if metrics is None else metrics
        result.config.save(tmp / "config.yaml")
        atomic_write_text(tmp / "metrics.json", json.dumps(jsonable(metrics), indent=2) + "\n")
        atomic_write_text(tmp / "summary.txt", summary or summary_table({result.name: metrics}))
        anchored = result.anchored_trajectory()
        anchored.write_tum(tmp / "trajectory_tum.txt")
        anchored.write_kitti(tmp / "trajectory_kitti.txt")
        if result.ground_truth is not None:
            result.ground_truth.write_tum(tmp / "groundtruth_tum.txt")
            result.ground_truth.write_kitti(tmp / "groundtruth_kitti.txt")
        _write_steps_csv(tmp / "steps.csv", result)
        map_world = result.map_points_world()
        write_ply(tmp / "map.ply", map_world, "voxel map occupied cell centres, world frame (m)")
        result.map.save(tmp / "map.vxm")
        write_trajectory_bag(tmp / "results_bag", anchored.stamps, anchored.poses, map_world)
        if plots is not None:
            plots(result, tmp / "plots")
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    update_latest_link(out_root, final)
    return final


def report_folder(path: str | Path, *, thesis: bool = False) -> str:
    """Summary table of every run folder in ``path`` (or of ``path`` itself)."""
    path = Path(path)
    if (path / "metrics.json").is_file():
        runs = [path]
    else:
        runs = sorted(p for p in path.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")
                      and (p / "metrics.json").is_file()) if path.is_dir() else []
    if not runs:
        raise DatasetError(f"{path}: no results folders (folders with metrics.json) found")
    table = {}
    for run in runs:
        try:
            table[run.name] = json.loads((run / "metrics.json").read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise MetricsError(f"{run / 'metrics.json'}: not valid JSON ({exc})") from None
    return summary_table(table, thesis=thesis)
