"""Does a sequence's ground truth agree with its own depth? A frame-to-frame audit.

Ground truth that comes from another tracker (7-Scenes: KinectFusion) carries that tracker's
errors, and no odometry can score below them. This asks the depth alone: for each pair of
consecutive frames ``k -> k+1`` frame ``k+1``'s cloud is registered onto frame ``k``'s by a
fine point-to-plane ICP started at the ground truth's relative pose ``k_T_k+1``. Where the
ground truth is right, the depth moves it by about its noise (millimetres) and the fit does
not improve; where the ground truth jumped, the depth moves it back by the jump and the
fit improves clearly (more of the frame within the inlier distance, a lower RMSE).

Example (``../shared/data/7scenes``: the step 121 -> 122 is corrected by 3.4 cm / 1.6 deg,
fitness 0.67 -> 0.98, where the median step is corrected by a few millimetres)::

    steps = audit_ground_truth(voxslam.open_dataset(folder))
    for s in suspect_steps(steps):
        print(s.frame, s.correction_m, s.fitness_gt, s.fitness_depth)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..core.config import IcpConfig
from ..core.errors import InputError
from ..core.frame import Frame
from ..localization.preprocess import downsample, estimate_normals, range_filter, to_open3d
from ..localization.registration import pose_distance, register

__all__ = ["GroundTruthStep", "audit_ground_truth", "suspect_steps", "AUDIT_VOXEL", "AUDIT_MAX_DISTANCE",
           "AUDIT_MAX_RANGE", "SUSPECT_CORRECTION"]

AUDIT_VOXEL = 0.02          #: clouds are downsampled to this cell (m) before ICP (0.01 finds the same
                            #: 7-Scenes glitch, 3.50 vs 3.44 cm, at 4x the time: ~1.3 s per pair)
AUDIT_MAX_DISTANCE = 0.05   #: ICP correspondence distance (m): wider than a glitch of a few cm
AUDIT_MAX_RANGE = 4.0       #: range crop (m): farther Kinect depth is too noisy for a mm-level audit
SUSPECT_CORRECTION = 0.02   #: a step the depth corrects by more than this (m) is suspect ...
SUSPECT_FITNESS_GAIN = 0.02  #: ... when the correction also explains this much more of the frame


@dataclass(frozen=True)
class GroundTruthStep:
    """The audit of one ground-truth step ``index -> index + 1`` (positions in the sequence).

    Attributes:
        index: position of the first frame of the pair in the audited sequence.
        frame: that frame's index in its recording (``Frame.meta["source_index"]`` for the
            frames of a :class:`~voxslam.data.FrameWindow`, else ``Frame.index``).
        gt_step_m: length of the ground truth's relative translation (m).
        correction_m, correction_deg: how far the depth moves the ground truth's relative pose.
        fitness_gt, fitness_depth: share of frame ``index + 1``'s cells within half the ICP
            distance of frame ``index``'s at the ground truth's relative pose, and after ICP.
        rmse_gt_m, rmse_depth_m: the inlier RMSE (m) at the same two poses.
    """

    index: int
    frame: int
    gt_step_m: float
    correction_m: float
    correction_deg: float
    fitness_gt: float
    fitness_depth: float
    rmse_gt_m: float
    rmse_depth_m: float


def _cloud(points: np.ndarray, voxel: float, max_range: float) -> np.ndarray:
    return downsample(range_filter(points, 0.0, max_range), voxel)


def _fit(source: np.ndarray, tree: cKDTree, transform: np.ndarray, inlier: float) -> tuple[float, float]:
    """(fitness, inlier RMSE m) of ``source`` moved by ``transform`` against the tree's points."""
    moved = source @ transform[:3, :3].T + transform[:3, 3]
    d, _ = tree.query(moved, distance_upper_bound=inlier)
    ok = np.isfinite(d)
    return float(ok.mean()), float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("nan")


def audit_ground_truth(frames: Iterable[Frame], voxel: float = AUDIT_VOXEL, max_distance: float = AUDIT_MAX_DISTANCE,
                       max_range: float = AUDIT_MAX_RANGE) -> list[GroundTruthStep]:
    """Audit every consecutive pair of ``frames`` (each with ``gt_pose``; sensor-frame points,
    m): see the module docstring. Returns one :class:`GroundTruthStep` per pair.

    Raises:
        InputError: a frame without ground truth, or fewer than two frames.
    """
    clouds, poses, indices = [], [], []
    for position, frame in enumerate(frames):
        if frame.gt_pose is None:
            raise InputError(f"frame {frame.index} (position {position}) has no ground-truth pose: the audit compares "
                             "the ground truth with the depth, give a sequence with ground truth")
        clouds.append(_cloud(frame.points, voxel, max_range))
        poses.append(np.asarray(frame.gt_pose, dtype=np.float64))
        indices.append(int((frame.meta or {}).get("source_index", frame.index)))
    if len(clouds) < 2:
        raise InputError(f"the ground-truth audit needs at least two frames, got {len(clouds)}")
    criteria = IcpConfig(max_iterations=60, relative_fitness=1e-9, relative_rmse=1e-9)
    steps, inlier = [], max_distance / 2
    for k in range(len(clouds) - 1):
        target = clouds[k]
        normals = estimate_normals(target, radius=3 * voxel)
        tree = cKDTree(target)
        relative = np.linalg.inv(poses[k]) @ poses[k + 1]
        result = register(clouds[k + 1], to_open3d(target, normals), relative, max_distance, criteria, "point_to_plane")
        depth = result.transformation if result.valid else relative
        dist, angle = pose_distance(relative, depth)
        fit_gt, rmse_gt = _fit(clouds[k + 1], tree, relative, inlier)
        fit_depth, rmse_depth = _fit(clouds[k + 1], tree, depth, inlier)
        steps.append(GroundTruthStep(k, indices[k], float(np.linalg.norm(relative[:3, 3])), dist, angle, fit_gt, fit_depth,
                                     rmse_gt, rmse_depth))
    return steps


def suspect_steps(steps: list[GroundTruthStep], min_correction: float = SUSPECT_CORRECTION,
                  min_fitness_gain: float = SUSPECT_FITNESS_GAIN) -> list[GroundTruthStep]:
    """The steps whose ground truth the depth contradicts: corrected by more than
    ``min_correction`` (m) with a fitness gain of at least ``min_fitness_gain``, largest
    correction first."""
    bad = [s for s in steps if s.correction_m > min_correction and s.fitness_depth - s.fitness_gt >= min_fitness_gain]
    return sorted(bad, key=lambda s: s.correction_m, reverse=True)
