"""Auditing accepted loops against ground truth: which loop closures were false?

A loop between frames ``i`` and ``j`` claims a relative pose ``j_T_i`` (it maps frame
``i``'s sensor points into frame ``j``'s). Ground truth has its own, ``inv(G_j) @ G_i``. The
loop is *false* when the two disagree by more than ``max_distance`` (default 10 cm) or
``max_angle_deg`` (default 5 deg): measured as the size of ``inv(gt) @ claimed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import se3
from ..core.errors import InputError
from ..core.trajectory import Trajectory, anchor_to_ground_truth
from ..loops.report import LoopRecord, LoopStatus
from . import metrics as M

__all__ = ["FalseLoop", "loop_error", "false_loops", "loop_metrics", "FALSE_LOOP_DISTANCE", "FALSE_LOOP_ANGLE_DEG"]

#: A loop whose relative pose is off by more than this from ground truth is false (m).
FALSE_LOOP_DISTANCE = 0.10
#: ... or by more than this rotation (deg).
FALSE_LOOP_ANGLE_DEG = 5.0


def loop_error(claimed_j_T_i: np.ndarray, gt_pose_i: np.ndarray, gt_pose_j: np.ndarray) -> tuple[float, float]:
    """``(m, deg)``: disagreement of a loop's relative pose with ground truth.

    Args:
        claimed_j_T_i: 4x4 relative pose the loop asserts (frame ``i`` -> frame ``j``).
        gt_pose_i, gt_pose_j: 4x4 ground-truth ``world_T_sensor`` of the two frames.
    """
    claimed = np.asarray(claimed_j_T_i, dtype=np.float64)
    gi, gj = np.asarray(gt_pose_i, dtype=np.float64), np.asarray(gt_pose_j, dtype=np.float64)
    for name, m in (("claimed loop pose", claimed), ("ground-truth pose i", gi), ("ground-truth pose j", gj)):
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise InputError(f"loop_error: {name} must be a finite 4x4 matrix, got shape {m.shape}")
    gt_rel = se3.inverse(gj) @ gi
    return se3.pose_distance(se3.inverse(gt_rel) @ claimed)


@dataclass
class FalseLoop:
    """A loop record that disagrees with ground truth by ``error_m`` (m) / ``error_deg`` (deg)."""

    record: LoopRecord
    error_m: float
    error_deg: float


def false_loops(loops: list[LoopRecord], ground_truth: np.ndarray, *, max_distance: float = FALSE_LOOP_DISTANCE,
                max_angle_deg: float = FALSE_LOOP_ANGLE_DEG, accepted_only: bool = True) -> list[FalseLoop]:
    """The loops whose relative pose disagrees with ground truth beyond the thresholds.

    Args:
        loops: :class:`~voxslam.loops.report.LoopRecord` list (``Result.loops.loops``); a
            record's ``transformation`` is its ``j_T_i``.
        ground_truth: (F, 4, 4) ground-truth poses indexed by *position in the run*
            (``Result.ground_truth_by_position()``, NaN where a frame has none: such loops
            cannot be audited and are skipped); a record's frames are looked up through its
            ``pos_i`` / ``pos_j`` (the positions of its frames in the run).
        max_distance, max_angle_deg: the false-loop thresholds (10 cm, 5 deg).
        accepted_only: only audit loops whose ``status`` is ``LoopStatus.ACCEPTED`` (those
            that survived verification and the optimiser); otherwise every record that has
            a registered transformation.
    Returns:
        One :class:`FalseLoop` per false record, in input order.
    """
    gt = np.asarray(ground_truth, dtype=np.float64)
    out = []
    for rec in loops:
        if accepted_only and rec.status != LoopStatus.ACCEPTED:
            continue
        if rec.transformation is None or not (np.isfinite(gt[rec.pos_i]).all() and np.isfinite(gt[rec.pos_j]).all()):
            continue
        err_m, err_deg = loop_error(rec.transformation, gt[rec.pos_i], gt[rec.pos_j])
        if err_m > max_distance or err_deg > max_angle_deg:
            out.append(FalseLoop(rec, err_m, err_deg))
    return out


def loop_metrics(result, *, taus=(0.2, 0.1, 0.05), align: str = "se3") -> dict:
    """Before/after numbers of a run with loop closure (keys for ``metrics.json``).

    Needs ``result.loops`` (a :class:`~voxslam.loops.report.LoopClosureReport`: the
    odometry alone in ``poses_before_loops``); returns ``{}`` otherwise. Keys: ``ate_rmse_before_loops_m`` (same alignment as ``ate_rmse_m``),
    ``loops_false`` (accepted loops off by more than 10 cm / 5 deg from ground truth), and
    with a reference map ``chamfer_est_to_ref_before_loops_m``,
    ``chamfer_ref_to_est_before_loops_m`` and ``fscore_before_loops`` (the odometry's map,
    ``result.loops.map_before_loops``, anchored through the odometry's first pose). NaN /
    absent when ground truth is missing.
    """
    report = result.loops
    if report is None:
        return {}
    out: dict = {"ate_rmse_before_loops_m": float("nan")}
    gt = result.ground_truth
    if gt is None or len(gt) < 3:
        return out
    before = Trajectory(result.trajectory.stamps, np.array(report.poses_before_loops))[result.gt_positions]
    out["ate_rmse_before_loops_m"] = float(M.ate(before.poses, gt.poses, align=align).rmse)
    out["loops_false"] = len(false_loops(report.loops, result.ground_truth_by_position()))
    vmap = report.map_before_loops
    ref = result.reference_index()
    if vmap is not None and ref is not None:
        pts = vmap.occupied_centers()
        if len(pts):
            pts = se3.transform_points(anchor_to_ground_truth(before, gt), pts)
            m = M.evaluate_map(pts, ref, taus=taus)
            out["chamfer_est_to_ref_before_loops_m"] = m["chamfer_est_to_ref_m"]
            out["chamfer_ref_to_est_before_loops_m"] = m["chamfer_ref_to_est_m"]
            out["fscore_before_loops"] = m["fscore"]
    return out
