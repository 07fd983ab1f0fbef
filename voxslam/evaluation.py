"""Validation of a run (thesis chapter 5): the ``metrics.json`` dictionary and text tables.

This module glues :mod:`voxslam.metrics` (pure metric functions) to pipeline results and
files; it formats but never plots (plots: :mod:`voxslam.viz.validation`).

Conventions of the numbers:

- Trajectory metrics compare each processed frame's estimate with its ground truth
  (association by frame), after an SE(3) Umeyama alignment (evo's ``--align``).
- Drift follows the KITTI devkit with indoor segment lengths (default 1..5 m, a segment
  starting every 10 frames); KITTI's 100..800 m only suit long outdoor drives.
- Map metrics compare the occupied voxel centres of the estimated map, put in the
  ground-truth frame through the first pose (:func:`voxslam.pipeline.anchor_to_ground_truth`),
  with the reference points (the simulator's ground-truth surface, or the map built from
  ground-truth poses). ``chamfer_est_to_ref_m`` is the accuracy direction (mean distance
  of estimated points to the reference), ``chamfer_ref_to_est_m`` the completeness one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import metrics as M
from .errors import DatasetError, MetricsError, TrajectoryError
from .trajectory import Trajectory

__all__ = [
    "INDOOR_DRIFT_LENGTHS",
    "FSCORE_TAUS",
    "THESIS_PUBLISHED",
    "evaluate_result",
    "evaluate_files",
    "summary_table",
    "format_trajectory_metrics",
    "report_folder",
]

INDOOR_DRIFT_LENGTHS = (1.0, 2.0, 3.0, 4.0, 5.0)
FSCORE_TAUS = (0.2, 0.1, 0.05)

#: The thesis's published results (its own simulated sequence; clean / noisy input).
#: Its notebooks labelled the two Chamfer directions the wrong way round, so only the
#: pair of values is quoted, in the order it printed them.
THESIS_PUBLISHED = {
    "clean": {"ate_rmse_m": 0.319, "drift_trans_pct": 3.15, "fscore@0.2": 0.579, "chamfer_pair_m": (0.273, 0.216)},
    "noisy": {"ate_rmse_m": 0.314, "drift_trans_pct": 4.13, "fscore@0.2": 0.586, "chamfer_pair_m": None},
}

_NAN = float("nan")


def evaluate_result(result, *, drift_lengths=INDOOR_DRIFT_LENGTHS, drift_step: int = 10,
                    taus=FSCORE_TAUS, rpe_delta: float = 1, align: str = "se3") -> dict:
    """The ``metrics.json`` dictionary of a :class:`voxslam.pipeline.Result`.

    Always present (NaN when not computable, e.g. without ground truth): ``frames``,
    ``fps``, ``ate_rmse_m``, ``ate_median_m``, ``ate_max_m``, ``rpe_trans_rmse_m``,
    ``rpe_rot_rmse_deg``, ``drift_trans_pct``, ``drift_rot_deg_per_m``,
    ``chamfer_ref_to_est_m``, ``chamfer_est_to_ref_m``, ``fscore`` (keyed by τ),
    ``keyframes``, ``map_updates``; plus branch counts, per-stage times and map sizes.
    """
    out: dict = {
        "dataset": result.name,
        "method": result.config.localization.method,
        "noise": bool(result.noise),
        "seed": int(result.seed),
        "frames": int(result.frames),
        "fps": float(result.fps),
        "wall_time_s": float(result.wall_time_s),
        "keyframes": len(result.keyframes),
        "map_updates": len(result.map_updates),
        "flagged_frames": len(result.flagged_frames()),
        "branches": result.branch_counts(),
        "stage_ms_per_frame": {k: 1000.0 * v / max(result.frames, 1) for k, v in result.stage_times().items()},
        "map_occupied_voxels": int(len(result.map.occupied_centers())),
        "map_memory_bytes": int(result.map.memory_bytes()),
    }
    for key in ("ate_rmse_m", "ate_median_m", "ate_max_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
                "drift_trans_pct", "drift_rot_deg_per_m", "chamfer_ref_to_est_m", "chamfer_est_to_ref_m"):
        out[key] = _NAN
    out["fscore"] = {M.tau_key(t): {"precision": _NAN, "recall": _NAN, "fscore": _NAN} for t in taus}
    warnings: list[str] = []
    if result.ground_truth is not None and result.frames >= 3:
        traj = M.evaluate_trajectory(result.trajectory, result.ground_truth, association="index", align=align,
                                     rpe_delta=rpe_delta, drift_lengths=drift_lengths, drift_step=drift_step)
        warnings += traj.pop("warnings", [])
        out.update(traj)
    else:
        warnings.append("no ground truth (or fewer than 3 frames): trajectory metrics not computed")
    est_points = result.map_points_world()
    if result.reference_points is not None and len(est_points) and len(result.reference_points):
        out.update(M.evaluate_map(est_points, result.reference_points, taus=taus))
    else:
        warnings.append("no reference map or empty estimated map: map metrics not computed")
    for key in ("loops_accepted", "loops_rejected", "ate_rmse_before_loops_m", "loop_closure_time_s"):
        if key in result.extras:
            out[key] = result.extras[key]
    if "poses_before_loops" in result.extras:  # loop closure ran: the odometry-alone numbers too
        from .loops import loop_metrics

        out.update(loop_metrics(result, taus=taus, align=align))
    out["warnings"] = warnings
    return out


# ----------------------------------------------------------------------- files
def _read_any(path: Path) -> Trajectory:
    return Trajectory.read(path)


def evaluate_files(estimate: str | Path, reference: str | Path | None = None, *, align: str = "se3",
                   max_diff: float = 0.01, drift_lengths=None, rpe_delta: float = 1,
                   rpe_unit: str = "frames") -> dict:
    """Trajectory metrics of two TUM/KITTI files, or of a results folder's estimate vs its
    ground truth. KITTI files (no stamps) are associated by line; TUM files by stamp."""
    est_path = Path(estimate)
    if est_path.is_dir():
        from .results import resolve_run_dir

        run_dir = resolve_run_dir(est_path)
        est_path = run_dir / "trajectory_tum.txt"
        if reference is None:
            reference = run_dir / "groundtruth_tum.txt"
            if not Path(reference).is_file():
                raise DatasetError(f"{run_dir}: the run has no ground truth (groundtruth_tum.txt); "
                                   "pass a reference file")
    if reference is None:
        raise TrajectoryError("evaluate needs a reference trajectory file (or a results folder)")
    est, ref = _read_any(est_path), _read_any(Path(reference))
    kitti = _is_kitti(est_path) or _is_kitti(Path(reference))
    lengths = drift_lengths
    if lengths is None:
        path_length = ref.path_length()
        lengths = M.KITTI_LENGTHS if path_length > 1000 else INDOOR_DRIFT_LENGTHS
    out = M.evaluate_trajectory(est, ref, association="index" if kitti else "stamps", max_diff=max_diff,
                                align=align, rpe_delta=rpe_delta, rpe_unit=rpe_unit, drift_lengths=lengths)
    out["estimate"], out["reference"] = str(est_path), str(reference)
    return out


def _is_kitti(path: Path) -> bool:
    with open(path, encoding="utf-8", errors="replace") as handle:
        for line in handle:
            parts = line.split()
            if parts and not line.lstrip().startswith("#"):
                return len(parts) == 12
    return False


# ---------------------------------------------------------------------- tables
def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def _fscore_at(m: dict, tau: str) -> float | None:
    entry = (m.get("fscore") or {}).get(tau)
    return None if entry is None else entry.get("fscore")


_ROWS = [
    ("frames", "frames", 0),
    ("frames/s (loc+map)", "fps", 1),
    ("ATE RMSE [m]", "ate_rmse_m", 3),
    ("ATE median [m]", "ate_median_m", 3),
    ("ATE max [m]", "ate_max_m", 3),
    ("RPE trans RMSE [m/frame]", "rpe_trans_rmse_m", 4),
    ("RPE rot RMSE [deg/frame]", "rpe_rot_rmse_deg", 3),
    ("drift trans [%]", "drift_trans_pct", 2),
    ("drift rot [deg/m]", "drift_rot_deg_per_m", 3),
    ("Chamfer est->ref (accuracy) [m]", "chamfer_est_to_ref_m", 3),
    ("Chamfer ref->est (completeness) [m]", "chamfer_ref_to_est_m", 3),
    ("F-score@0.2", "fscore@0.2", 3),
    ("F-score@0.1", "fscore@0.1", 3),
    ("F-score@0.05", "fscore@0.05", 3),
    ("keyframes", "keyframes", 0),
    ("map updates", "map_updates", 0),
    ("loops accepted", "loops_accepted", 0),
]


def summary_table(metrics_by_run: dict[str, dict], *, thesis: bool = False) -> str:
    """A text table, one column per run (e.g. clean / noisy), rows in the thesis's order.

    With ``thesis=True`` two columns with the thesis's published numbers are added
    (measured on the thesis's own simulated sequence, not on the same data).
    """
    columns = dict(metrics_by_run)
    headers = list(columns)
    rows = []
    for label, key, digits in _ROWS:
        if key == "loops_accepted" and not any(key in m for m in columns.values()):
            continue
        cells = []
        for m in columns.values():
            value = _fscore_at(m, key.split("@")[1]) if key.startswith("fscore@") else m.get(key)
            cells.append(_fmt(value, digits))
        if thesis:
            for variant in ("clean", "noisy"):
                pub = THESIS_PUBLISHED[variant]
                if key == "chamfer_est_to_ref_m" and pub["chamfer_pair_m"]:
                    cells.append(f"{pub['chamfer_pair_m'][0]:.3f}*")
                elif key == "chamfer_ref_to_est_m" and pub["chamfer_pair_m"]:
                    cells.append(f"{pub['chamfer_pair_m'][1]:.3f}*")
                else:
                    cells.append(_fmt(pub.get(key), digits) if key in pub else "")
        rows.append([label, *cells])
    if thesis:
        headers += ["thesis paper clean", "thesis paper noisy"]
    widths = [max(len(r[i]) for r in rows + [["", *headers]]) for i in range(len(headers) + 1)]
    line = lambda r: "  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r))
    text = [line(["", *headers]), "  ".join("-" * w for w in widths)] + [line(r) for r in rows]
    if thesis:
        text.append("* the thesis printed these two Chamfer means with the directions' labels swapped; "
                    "its numbers come from its own simulated sequence, not this data.")
    return "\n".join(text) + "\n"


def format_trajectory_metrics(m: dict) -> str:
    """Text block for ``voxslam evaluate``."""
    lines = [
        f"estimate:  {m.get('estimate', '')}",
        f"reference: {m.get('reference', '')}",
        f"associated poses: {m['frames_associated']}   alignment: {m['align']} (scale {m['align_scale']:.4f})",
        f"path length: {m['path_length_m']:.3f} m",
        "ATE [m]:   rmse {0}  mean {1}  median {2}  std {3}  max {4}".format(
            *(_fmt(m[k], 4) for k in ("ate_rmse_m", "ate_mean_m", "ate_median_m", "ate_std_m", "ate_max_m"))),
        f"RPE (delta {m['rpe_delta']:g} {m['rpe_unit']}):  trans rmse {_fmt(m['rpe_trans_rmse_m'], 4)} m  "
        f"rot rmse {_fmt(m['rpe_rot_rmse_deg'], 4)} deg",
        f"drift ({', '.join(f'{v:g}' for v in m['drift_lengths_m'])} m, {m['drift_segments']} segments):  "
        f"trans {_fmt(m['drift_trans_pct'], 3)} %  rot {_fmt(m['drift_rot_deg_per_m'], 4)} deg/m",
    ]
    lines += [f"note: {w}" for w in m.get("warnings", [])]
    return "\n".join(lines)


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
