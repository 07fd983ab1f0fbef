"""A stand-in odometry that drifts in a known way: ground truth plus a deterministic bias.

Measuring loop closure needs an odometry that drifts smoothly, as a good odometry does,
without its occasional failures. :class:`DriftingGroundTruth` replays each frame's
ground-truth motion with

- a scale error (every step's translation multiplied by ``1 + scale_error``),
- a heading bias: a rotation of ``yaw_deg_per_m`` per metre travelled about a vertical
  (world ``up``) axis through a point ``pivot_depth`` metres ahead of the camera on its
  optical axis. With the pivot on the observed scene this is the error ICP actually makes
  (its weakest direction: the scene barely moves, the camera swings); with the pivot at the
  camera (0) the scene would swing by ``depth x angle``, an error registration sees and a
  pose graph weighted by point-cloud information matrices rightly refuses to undo cheaply,
- seeded white noise per step (``noise_deg`` and ``noise_m`` standard deviations),

and starts at the identity like every localizer. Every ``map_every``-th frame is returned
as a map update (its points downsampled at ``voxel_size``, placed at the drifted pose).
It reads ``Frame.gt_pose`` and never the points' content for its poses; use it only to
evaluate what sits downstream of an odometry (loop closure, mapping).
"""

from __future__ import annotations

import numpy as np

from ..core import se3
from ..core.errors import InputError
from ..core.frame import Frame
from ..localization.base import Branch, FinishResult, MapUpdate, StepResult
from ..localization.odometry.local_map import voxel_centroids

__all__ = ["DriftingGroundTruth"]


class DriftingGroundTruth:
    """Ground-truth motion with a known drift (see the module docstring).

    Args:
        yaw_deg_per_m: heading bias (deg per metre travelled) about ``up``.
        pivot_depth: the bias rotates about the vertical through this point ahead of the
            camera (m, along the optical axis ``+z`` of the sensor frame).
        scale_error: relative translation error per step (0.01 = 1 % too long).
        noise_deg, noise_m: per-step standard deviations of the rotation (deg, per axis) and
            translation (m, per axis) noise.
        up: the world's vertical axis in the ground-truth frame.
        map_every: every this many frames a map update is returned.
        voxel_size: map updates are downsampled at this voxel (m); 0 = raw points.
        seed: seed of the noise.
    """

    corrects_poses = False

    def __init__(self, yaw_deg_per_m: float = 0.5, scale_error: float = 0.01, noise_deg: float = 0.0,
                 noise_m: float = 0.0, up=(0.0, 0.0, 1.0), pivot_depth: float = 2.0, map_every: int = 5,
                 voxel_size: float = 0.05, seed: int = 0):
        up = np.asarray(up, dtype=np.float64)
        if up.shape != (3,) or not np.linalg.norm(up) > 0:
            raise InputError(f"DriftingGroundTruth: up must be a non-zero 3-vector, got {up}")
        self.up = up / np.linalg.norm(up)
        self.yaw = np.radians(float(yaw_deg_per_m))
        self.scale = 1.0 + float(scale_error)
        self.noise_rad, self.noise_m = np.radians(float(noise_deg)), float(noise_m)
        self.every, self.voxel = int(map_every), float(voxel_size)
        self.pivot = float(pivot_depth)
        self.rng = np.random.default_rng(seed)
        self.pose = np.eye(4)
        self._prev_gt: np.ndarray | None = None
        self._gt0: np.ndarray | None = None

    def attach_map(self, voxel_map) -> None:
        """The map is not used (poses come from ground truth): ignored."""

    def finish(self) -> FinishResult:
        """Nothing to correct at the end of a run."""
        return FinishResult()

    def step(self, frame: Frame) -> StepResult:
        """The drifted pose of ``frame`` (branch ``"drift"``; ``"skipped"`` when it is empty)."""
        if frame.gt_pose is None:
            raise InputError(f"frame {frame.index}: DriftingGroundTruth needs ground-truth poses")
        gt = np.asarray(frame.gt_pose, dtype=np.float64)
        if self._prev_gt is None:
            self._gt0 = gt
        else:
            rel = se3.inverse(self._prev_gt) @ gt
            length = float(np.linalg.norm(rel[:3, 3]))
            rel[:3, 3] *= self.scale
            if self.noise_rad > 0 or self.noise_m > 0:
                rel = rel @ se3.make_pose(se3.rotvec_to_matrix(self.rng.normal(0, self.noise_rad, 3)),
                                          self.rng.normal(0, self.noise_m, 3))
            pose = self.pose @ rel
            # heading bias about the world's up axis, expressed in the estimate's frame
            # (which starts at the first ground-truth pose's orientation)
            up_est = self._gt0[:3, :3].T @ self.up
            bias = se3.rotvec_to_matrix(up_est * self.yaw * length)
            pivot = pose[:3, :3] @ np.array([0.0, 0.0, self.pivot]) + pose[:3, 3]   # on the optical axis
            pose[:3, :3] = bias @ pose[:3, :3]
            pose[:3, 3] = bias @ (pose[:3, 3] - pivot) + pivot
            self.pose = se3.make_pose(se3.orthonormalize(pose[:3, :3]), pose[:3, 3])
        self._prev_gt = gt
        if len(frame.points) == 0:
            return StepResult(frame.index, frame.stamp, self.pose.copy(), Branch.SKIPPED, flagged=True,
                              message="empty frame")
        update = None
        if frame.index % self.every == 0:
            pts = frame.points
            if self.voxel > 0:
                pts, _ = voxel_centroids(pts, self.voxel)
            update = MapUpdate(se3.transform_points(self.pose, pts), self.pose[:3, 3].copy(), self.pose.copy())
        return StepResult(frame.index, frame.stamp, self.pose.copy(), Branch.DRIFT, keyframe=update is not None,
                          map_update=update)
