"""Auditing a run in a saved map against ground truth: were its fixes right, and how far is
it from the truth *in the map's frame*?

A run in a saved map (``Result.localization``) estimates ``map_T_sensor``. The map's anchor
``world_T_map`` (from its mapping run's ground truth, in the map package: :func:`map_anchor`,
the mean placement of the whole mapping trajectory, so one drifted frame does not tilt the
map) puts those poses in the ground-truth world without any alignment of the
localization run, so the error of a pose is simply
``|world_T_map @ estimate - ground truth|``: that is ``ate_rmse_unaligned_m``, the honest
number once a map exists (the aligned ATE would hide a map that sits 10 cm off). Both
sequences must share their ground-truth world (the simulator's scene; one 7-Scenes
sequence's frames).

A fix is *false* when its pose is off by more than :data:`FALSE_FIX_DISTANCE` (10 cm) or
:data:`FALSE_FIX_ANGLE_DEG` (5 deg).

That score holds the map to its anchor. Where the map itself (or the ground truth) is off,
a fix can be the right place *in the map* and still score far off, and a frame that looks
mostly past the map's edge cannot be fixed right at all: :func:`map_pose_of_truth` gives the
pose the map itself gives a frame near its ground truth (registered against the saved map
from it, with every frame cell) and how much of the frame it explains, the reference a fix
should be judged against when the targets are missed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import se3
from ..core.errors import InputError
from ..localization.base import Branch
from ..localization.registration import pose_distance
from ..relocalization.relocalize import frame_rays, verify_pose
from . import metrics as M

__all__ = ["localization_metrics", "unaligned_errors", "map_anchor", "is_false_fix", "map_pose_of_truth", "MapPose",
           "against_map", "MapAudit", "steps_rate", "tracking_rate", "FALSE_FIX_DISTANCE", "FALSE_FIX_ANGLE_DEG",
           "WINDOW_FRAMES"]

FALSE_FIX_DISTANCE = 0.10    #: a fix farther than this from ground truth is false (m) ...
FALSE_FIX_ANGLE_DEG = 5.0    #: ... or rotated more than this (deg)
WINDOW_FRAMES = 100          #: drift check: the error over the first vs the last this many fixed frames


def is_false_fix(distance_m: float, angle_deg: float) -> bool:
    """Whether a fix ``distance_m`` (m) and ``angle_deg`` (deg) off its ground truth is false
    (beyond :data:`FALSE_FIX_DISTANCE` or :data:`FALSE_FIX_ANGLE_DEG`)."""
    return bool(distance_m > FALSE_FIX_DISTANCE or angle_deg > FALSE_FIX_ANGLE_DEG)


def map_anchor(estimate: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
    """``world_T_map``: the rigid transform putting a mapping run's estimated poses
    (``estimate`` (N, 4, 4) ``map_T_sensor``) best onto their ``ground_truth`` (N, 4, 4)
    ``world_T_sensor``: the rotation is the chordal mean of the per-frame ``R_gt R_est^T``
    (orientations fix it even where the path is a straight line, which positions alone
    leave free), the translation the mean of ``p_gt - R p_est``."""
    estimate, ground_truth = np.asarray(estimate, dtype=np.float64), np.asarray(ground_truth, dtype=np.float64)
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", ground_truth[:, :3, :3], estimate[:, :3, :3]))
    rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = (ground_truth[:, :3, 3] - estimate[:, :3, 3] @ rotation.T).mean(axis=0)
    return out


@dataclass
class MapPose:
    """The pose a saved map gives a frame near its ground truth (:func:`map_pose_of_truth`).

    Attributes:
        pose: 4x4 ``map_T_sensor``, registered from the ground truth; ``valid``: the
            registration converged (else ``pose`` is the ground truth in the map's frame).
        fitness, violation: the fix verification's fraction of the frame's cells the map
            explains and free-space violation at ``pose`` (a fix needs at least the
            localizer's ``min_fitness``).
        offset_m, offset_deg: ``pose`` against the ground truth put in the map's frame
            through the anchor: where the map and the ground truth disagree.
    """

    pose: np.ndarray
    valid: bool
    fitness: float
    violation: float
    offset_m: float
    offset_deg: float


def map_pose_of_truth(localizer, frame, world_T_sensor: np.ndarray) -> MapPose:
    """The right fix of ``frame`` as the map sees it: its ground truth ``world_T_sensor`` put
    in the map's frame through the package's anchor (``localizer.package.world_T_map``), then
    registered there against the tracking map with the localizer's odometry (a
    :class:`~voxslam.relocalization.MapLocalizer`; every frame cell, the coarse and fine
    stages, the soft prior centred on the ground truth: the map's best pose near the truth,
    not a replay of tracking, which registers a third of the cells from its own prediction),
    and verified as a fix is. A frame whose
    :class:`MapPose` explains less than the localizer's ``min_fitness`` cannot get a right
    fix; a fix near ``pose`` is the map's right place even when it scores false against the
    ground truth (then ``offset_m`` says by how much map and ground truth disagree there).
    Raises :class:`~voxslam.core.errors.InputError` for a package without an anchor (no
    ground truth in its mapping run)."""
    anchor = localizer.package.world_T_map
    if anchor is None or not np.isfinite(anchor).all():
        raise InputError(f"map package of {localizer.package.source!r} has no anchor to a ground truth "
                         "(its mapping run had none): nothing to compare a pose in it with")
    world_T_sensor = None if world_T_sensor is None else np.asarray(world_T_sensor, dtype=np.float64)
    if world_T_sensor is None or world_T_sensor.shape != (4, 4) or not np.isfinite(world_T_sensor).all():
        raise InputError(f"frame {frame.index}: the ground truth to start from must be a finite 4x4 world_T_sensor, "
                         f"got {None if world_T_sensor is None else world_T_sensor.shape}")
    odometry = localizer.odometry
    truth = se3.inverse(anchor) @ world_T_sensor
    points, luma = odometry.preprocess(frame)
    reg = odometry.register(points, truth, luma)
    pose = reg.transformation if reg.valid else truth
    fitness, _, _, violation = verify_pose(odometry, points, pose, frame_rays(frame, odometry))
    distance, angle = pose_distance(truth, pose)
    return MapPose(pose, bool(reg.valid), fitness, violation, float(distance), float(angle))


@dataclass
class MapAudit:
    """A run in a saved map against the poses the map itself gives its frames (:func:`against_map`).

    Attributes:
        positions: (K,) the audited positions in the run.
        map_vs_truth: (K,) m, each frame's :class:`MapPose` against its ground truth (through
            the anchor): where the map and the ground truth disagree; the error in the map's
            frame cannot be expected far below it.
        estimate_vs_map: (K,) m, the run's estimate against that pose: the localization's own error.
    """

    positions: np.ndarray
    map_vs_truth: np.ndarray
    estimate_vs_map: np.ndarray

    def rmse(self) -> dict:
        """``{"map vs truth": m, "est vs map": m}``, the RMSE of each (NaN when nothing was audited)."""
        return {"map vs truth": _rmse(self.map_vs_truth), "est vs map": _rmse(self.estimate_vs_map)}


def against_map(result, frames, localizer, every: int = 10) -> MapAudit:
    """Every ``every``-th frame of a run in a saved map (``result``, of ``frames``: the same
    sequence, by position) that has a verified pose and a ground truth, against
    :func:`map_pose_of_truth` in ``localizer`` (a :class:`~voxslam.relocalization.MapLocalizer`
    of the same package, not the one that ran: this one only registers). Separates the error
    in the map's frame into the map's own part and the localization's."""
    if every < 1:
        raise InputError(f"against_map: every must be >= 1 frame, got {every}")
    lost = result.localization.lost
    positions, offsets, misses = [], [], []
    for position in range(0, len(lost), int(every)):
        frame = frames[position]
        if lost[position] or frame.gt_pose is None:
            continue
        own = map_pose_of_truth(localizer, frame, frame.gt_pose)
        positions.append(position)
        offsets.append(own.offset_m)
        misses.append(float(np.linalg.norm(result.trajectory.poses[position][:3, 3] - own.pose[:3, 3])))
    return MapAudit(np.array(positions, dtype=np.int64), np.array(offsets), np.array(misses))


def steps_rate(steps) -> float:
    """Steps per second of their own timings (frames/s), the voxel map's insertions left out:
    the localizer's rate, of a mapping run (all its steps) or of tracking (:func:`tracking_rate`)."""
    steps = list(steps)
    seconds = sum(sum(v for k, v in s.timings.items() if k != "map_insert") for s in steps)
    return len(steps) / seconds if seconds > 0 else float("nan")


def tracking_rate(result) -> float:
    """Frames tracked in the map per second of their steps (frames/s): the global searches
    (branches ``lost`` and ``relocalized``) and the voxel map's insertions (``--update-map``)
    left out, so it compares with a mapping run's :func:`steps_rate`."""
    return steps_rate(s for s in result.steps if s.branch not in (Branch.LOST, Branch.RELOCALIZED))


def unaligned_errors(result) -> tuple[np.ndarray, np.ndarray]:
    """``(positions, errors m)``: per frame with ground truth and a verified pose, the distance
    of the estimate put in the world (``Result.world_T_estimate``: through the map's anchor, or
    without one through the run's first verified frame) to its ground truth. Empty arrays
    without ground truth."""
    fixed = result.fixed_positions()
    if fixed is None or len(fixed) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    gt = result.ground_truth_by_position()[fixed]
    est = result.trajectory.poses[fixed]
    anchor = result.world_T_estimate()
    world = anchor[None, :3, :3] @ est[:, :3, 3:] + anchor[None, :3, 3:]
    return fixed, np.linalg.norm(world[:, :, 0] - gt[:, :3, 3], axis=1)


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values ** 2))) if len(values) else float("nan")


def localization_metrics(result) -> dict:
    """The keys a run in a saved map adds to ``metrics.json``:

    ``first_fix_frame`` (position in the run of the first fix, ``None`` if never fixed),
    ``relocalizations`` (fixes after a loss), ``frames_without_fix``,
    ``relocalization_attempts`` and ``relocalization_time_s`` (the global searches),
    ``fixes_withdrawn`` (fixes a frame on probation contradicted),
    ``map_keyframes``, ``map_source``; with ground truth and the map's anchor also
    ``false_fixes`` and ``fix_errors`` (``[frame position, m, deg]`` per fix that stands),
    ``withdrawn_fix_errors`` (the same per withdrawn fix: a right one withdrawn cost frames,
    a wrong one was caught),
    ``ate_rmse_unaligned_m`` / ``ate_max_unaligned_m`` (the error in the map's frame) and
    ``error_first_100_m`` / ``error_last_100_m`` (its RMSE over the first and last
    :data:`WINDOW_FRAMES` fixed frames: no drift means the second is not larger).
    """
    report = result.localization
    out = {
        "first_fix_frame": report.first_fix_frame,
        "relocalizations": int(report.relocalizations),
        "frames_without_fix": int(report.frames_without_fix),
        "relocalization_attempts": int(report.attempts),
        "fixes_withdrawn": len(report.withdrawn),
        "relocalization_time_s": float(report.search_time_s),
        "map_keyframes": int(report.keyframes),
        "map_source": report.source,
        "verification_min_fitness": float(report.min_fitness),
    }
    nan = float("nan")
    out.update(false_fixes=None, fix_errors=[], withdrawn_fix_errors=[], ate_rmse_unaligned_m=nan, ate_max_unaligned_m=nan,
               error_first_100_m=nan, error_last_100_m=nan)
    if result.ground_truth is None or report.world_T_map is None:
        return out
    truth = result.ground_truth_by_position()
    map_T_world = se3.inverse(report.world_T_map)

    def fix_errors(fixes) -> list:
        errors = []
        for fix in fixes:
            gt = truth[fix.position]
            if np.isfinite(gt).all():
                d, a = pose_distance(map_T_world @ gt, fix.pose)
                errors.append([int(fix.position), float(d), float(a)])
        return errors

    out["fix_errors"] = errors = fix_errors(report.fixes)
    out["withdrawn_fix_errors"] = fix_errors(report.withdrawn)
    out["false_fixes"] = sum(is_false_fix(d, a) for _, d, a in errors)
    _, err = unaligned_errors(result)
    if len(err):
        out["ate_rmse_unaligned_m"], out["ate_max_unaligned_m"] = _rmse(err), float(err.max())
        out["error_first_100_m"] = _rmse(err[:WINDOW_FRAMES])
        out["error_last_100_m"] = _rmse(err[-WINDOW_FRAMES:])
    return out
