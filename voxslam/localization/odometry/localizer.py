"""The default localizer: robust point-to-plane ICP against a local voxel map.

:class:`LocalMapOdometry` (``localization.method: local_map``, section ``odometry``) keeps
the thesis's structure — keyframes decided by motion from the last keyframe, a novelty
ratio deciding what enters the map — and replaces its registration by what real-time
RGB-D odometry needs (KISS-ICP, KinectFusion):

1. **Preprocess once** (``preprocess`` timing): range crop + voxel centroids in one pass
   over the raw frame (:func:`voxslam.localization.odometry.local_map.voxel_centroids`); the coarse cloud is
   downsampled from those centroids, not from the raw frame.
2. **Motion prior** (``odometry.motion_prior``): the constant-velocity prediction
   (:class:`voxslam.localization.odometry.motion.ConstantVelocity`) is the ICP initial guess.
3. **Registration against the local map** (``odometry.local_map``): one averaged point and
   a normal per map cell, built from the keyframes; with ``local_map: false`` the map holds
   only the previous frame (frame-to-frame, for the ablation).
4. **Robust, coarse-to-fine ICP**: Gauss-Newton on point-to-plane residuals with an IRLS
   kernel (``robust_kernel``, scale ``kernel_scale_factor x map_voxel_size``), first on the
   coarse cloud with a wider basin (``coarse_to_fine``), then on the full cloud. Residuals
   are weighted by their inverse variance (``depth_weighting``): the source point's from
   the depth-noise model (far points of a structured-light camera are much noisier, sigma
   grows with depth squared) plus, with ``map_variance``, the map point's (the variance of
   its running mean over the views that saw it).
5. **Failure handling** (``failure_checks``): too few matches (``min_fitness``), a high
   inlier RMSE, an implausible jump away from the prior (``max_correction``,
   ``max_correction_deg``) or a failed solve flag the frame (branch ``"fallback"``): the
   pose is the motion prior's, the map is not touched, the velocity is kept, and the next
   frame starts its coarse stage with a doubled basin to recover. After ``reset_after_s``
   seconds without an accepted registration the local map restarts from the current frame
   at the predicted pose (branch ``"reset"``), so a lost tracker tracks again (with the
   drift of the gap). An ill-conditioned translation (an eigenvalue of the mean ``n n^T``
   of the matched normals below ``min_conditioning``: a wall, a corridor) falls back to
   the prior only along the unconstrained axes (solution remapping): the position along
   them is the prior's, everything else the registration's (``StepResult.message`` says
   so; the frame is not flagged). The jump test above ignores those axes (the
   registration slides freely along them). With ``photometric`` and a coloured frame, the
   weak axes then get the shift that aligns the frame's colours with the last keyframes'
   (:mod:`voxslam.localization.odometry.photometric`: floor tiles, a skirting board), when the colour has a
   clear minimum there; otherwise the prior stays.
6. **Keyframes and map** (the thesis's test): when the pose moved more than
   ``keyframe.min_distance`` or rotated more than ``keyframe.min_angle_deg`` from the
   last keyframe, the frame becomes a keyframe; if its novelty ratio against the local map
   (points with no map point within ``novelty_match_factor x map_voxel_size``) exceeds
   ``keyframe.novelty_threshold``, it is inserted into the local map and returned as a
   :class:`~voxslam.localization.base.MapUpdate` for the voxel map.

Branches (``StepResult.branch``): ``"init"``, ``"tracking"`` (registered, no keyframe),
``"new_keyframe"``, ``"fallback"`` (registration rejected, prior pose), ``"skipped"`` (too
few points, prior pose). Timings: see :data:`STAGES`. Poses start at the identity (the
first frame defines the world), as for :class:`~voxslam.localization.ThesisLocalizer`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...core import se3
from ...core.config import Config
from ...core.frame import Frame
from ...core.sensor import axial_sigma
from ..base import MapUpdate, StepResult
from ..registration import RegistrationResult, pose_distance
from .local_map import LocalMap, point_to_plane_system, voxel_centroids
from .motion import ConstantVelocity
from .photometric import ColorKeyframes, align_weak_axes, downsample_colored

__all__ = ["LocalMapOdometry", "BRANCHES", "STAGES", "register_to_map", "MapRegistration"]

#: Branch names of :class:`LocalMapOdometry`.
BRANCHES = ("init", "tracking", "new_keyframe", "fallback", "reset", "skipped")

#: Timed stages (keys of ``StepResult.timings``, seconds; 0.0 when a stage did not run).
STAGES = ("preprocess", "icp_coarse", "icp_fine", "checks", "photometric", "novelty", "map_insert")


@dataclass
class MapRegistration(RegistrationResult):
    """A :class:`~voxslam.localization.registration.RegistrationResult` of :func:`register_to_map`, with
    the solver's diagnostics. ``transformation`` is the estimated ``world_T_sensor``.

    Extra attributes:
        iterations: Gauss-Newton iterations over all stages.
        conditioning: smallest eigenvalue of the weighted mean ``n n^T`` of the matched map
            normals in the last stage (1/3 isotropic, 0 = all normals parallel).
        translation_eigenvalues, translation_axes: all three eigenvalues (ascending) and
            the eigenvectors (columns, world frame) of that matrix.
    """

    iterations: int = 0
    conditioning: float = float("nan")
    translation_axes: np.ndarray | None = None
    translation_eigenvalues: np.ndarray | None = None


def _left_update(xi: np.ndarray) -> np.ndarray:
    step = np.eye(4)
    step[:3, :3] = se3.rotvec_to_matrix(xi[:3])
    step[:3, 3] = xi[3:]
    return step


def register_to_map(stages, local_map: LocalMap, init: np.ndarray, *, kernel: str = "tukey",
                    max_iterations: int = 30, tol_translation: float = 1e-4,
                    tol_rotation_deg: float = 0.005, map_variance: bool = True,
                    sigma_scale: float = 0.0) -> MapRegistration:
    """Robust point-to-plane ICP of a sensor-frame cloud onto a :class:`LocalMap`.

    Args:
        stages: sequence of ``(points, variances, max_distance, kernel_scale)``: (N, 3)
            sensor-frame points, (N,) their variances (m^2; residual weights are
            ``1 / (variance + map variance)``), the correspondence distance (m) and the
            kernel scale (m) of each stage, coarse first.
        local_map: the target (world frame).
        init: 4x4 initial ``world_T_sensor``.
        kernel: robust kernel name (:data:`voxslam.localization.odometry.local_map.KERNELS`).
        map_variance: add the map points' variances to the residual variances.
        sigma_scale: > 0 sets each residual's kernel scale to this many of its standard
            deviations (the stage's kernel scale is then unused).
    Returns:
        A :class:`MapRegistration` whose ``transformation`` is the estimated
        ``world_T_sensor`` (not a correction); fitness and RMSE refer to the last stage.
        ``valid`` is false when a stage had fewer than 6 matches or the solve was not
        finite; ``transformation`` is then ``init``.
    """
    pose = np.array(init, dtype=np.float64)
    iterations = 0
    fitness = rmse = float("nan")
    n_in = 0
    cond = float("nan")
    eig_w = eig_v = None
    tol_rot = np.radians(tol_rotation_deg)
    for points, variances, max_distance, scale in stages:
        if len(points) == 0:
            return MapRegistration(np.array(init, dtype=np.float64), 0.0, float("nan"), 0, False,
                                   "empty cloud")
        for _ in range(max_iterations):
            query = points @ pose[:3, :3].T + pose[:3, 3]
            idx, _ = local_map.nearest(query, max_distance, octant=True)
            hess, grad, _, sq, n_in = point_to_plane_system(points, pose, idx, local_map, kernel, scale, variances,
                                                            map_variance, sigma_scale)
            if n_in < 6:
                return MapRegistration(np.array(init, dtype=np.float64), n_in / len(points), float("nan"), n_in,
                                       False, f"no overlap: {n_in} correspondences within {max_distance:.3f} m")
            try:
                xi = np.linalg.solve(hess + 1e-12 * np.trace(hess) * np.eye(6), -grad)
            except np.linalg.LinAlgError:
                xi = np.full(6, np.nan)
            if not np.isfinite(xi).all():
                return MapRegistration(np.array(init, dtype=np.float64), 0.0, float("nan"), n_in, False,
                                       "singular ICP system")
            pose = _left_update(xi) @ pose
            iterations += 1
            if np.linalg.norm(xi[3:]) < tol_translation and np.linalg.norm(xi[:3]) < tol_rot:
                break
        fitness = n_in / len(points)
        rmse = float(np.sqrt(sq / n_in))
        trans_block = hess[3:, 3:] / max(np.trace(hess[3:, 3:]), 1e-300)
        eig_w, eig_v = np.linalg.eigh(trans_block)
        cond = float(eig_w[0])
    pose[:3, :3] = se3.orthonormalize(pose[:3, :3])
    return MapRegistration(pose, fitness, rmse, n_in, True, "", iterations, cond, eig_v, eig_w)


def weak_translation_axes(reg: MapRegistration, min_conditioning: float) -> np.ndarray:
    """(3, K) world-frame translation axes the matched normals do not constrain: the
    eigenvectors of their weighted mean ``n n^T`` with an eigenvalue below
    ``min_conditioning`` (K = 0..3; (3, 0) when the registration has no diagnostics)."""
    if reg.translation_axes is None:
        return np.zeros((3, 0))
    return reg.translation_axes[:, reg.translation_eigenvalues < min_conditioning]


def keep_prior_along_degenerate_axes(estimate: np.ndarray, prior: np.ndarray, reg: MapRegistration,
                                     min_conditioning: float) -> tuple[np.ndarray, np.ndarray]:
    """Solution remapping for translation: along every translation axis the matched normals
    do not constrain (:func:`weak_translation_axes`), the estimate keeps the motion prior's
    position; the constrained axes and the rotation keep the registration's. Returns the
    pose and the (3, K) degenerate axes (K = 0..3)."""
    weak = weak_translation_axes(reg, min_conditioning)
    if weak.shape[1] == 0:
        return estimate, weak
    out = estimate.copy()
    delta = estimate[:3, 3] - prior[:3, 3]
    out[:3, 3] = estimate[:3, 3] - weak @ (weak.T @ delta)
    return out, weak


def _empty_timings() -> dict[str, float]:
    return {stage: 0.0 for stage in STAGES}


class LocalMapOdometry:
    """The default localizer (see the module docstring for the scheme and branches).

    Args:
        config: the configuration (default ``Config()``); reads sections ``odometry`` and
            ``keyframe``.
        voxel_map: unused by the registration (the local map is the target); kept as
            :attr:`map` for callers that insert the returned map updates.

    Attributes:
        map: the long-term :class:`~voxslam.mapping.voxelmap.VoxelMap` the pipeline fills with the
            returned :class:`~voxslam.localization.base.MapUpdate` (``None`` unless given).
        local_map: the :class:`~voxslam.localization.odometry.local_map.LocalMap` registration target.
        pose: current 4x4 ``world_T_sensor`` estimate.
        keyframe_pose: pose of the last keyframe (``None`` before the first frame).
        keyframes: indices of the keyframes; map_updates: indices inserted into the map.
        details: diagnostics of the last step (registration result, prior, correction).
    """

    def __init__(self, config: Config | None = None, voxel_map=None) -> None:
        self.config = config or Config()
        self.cfg = self.config.odometry
        self.map = voxel_map
        c = self.cfg
        self.local_map = LocalMap(c.map_voxel_size, c.normal_radius_factor * c.map_voxel_size,
                                  max_averaged=c.map_max_averaged)
        self.motion = ConstantVelocity(c.motion_prior, 1.0 / c.frame_rate)
        self.pose = np.eye(4)
        self.keyframe_pose: np.ndarray | None = None
        self.keyframes: list[int] = []
        self.map_updates: list[int] = []
        self.details: dict = {}
        self._failed_last = False
        self._failing_since: float | None = None
        self.color_keyframes = ColorKeyframes(c.photometric_keyframes, c.photometric_voxel_factor * c.voxel_size,
                                              c.normal_radius_factor * c.map_voxel_size)

    @property
    def initialized(self) -> bool:
        return self.keyframe_pose is not None

    # ------------------------------------------------------------------ helpers
    def _variances(self, points: np.ndarray) -> np.ndarray:
        """(N,) depth-noise variance (m^2) of sensor-frame points; ones without weighting."""
        if not self.cfg.depth_weighting:
            return np.ones(len(points))
        return axial_sigma(np.maximum(points[:, 2], 1e-3)) ** 2

    def _sigma_scale(self, stage_factor: float) -> float:
        """Kernel scale in residual standard deviations (0 = a fixed scale in metres)."""
        c = self.cfg
        if c.kernel_sigmas <= 0 or not c.depth_weighting:
            return 0.0
        return c.kernel_sigmas * stage_factor * (2.0 if self._failed_last else 1.0)

    def _result(self, frame: Frame, branch: str, timings: dict, **kw) -> StepResult:
        return StepResult(index=frame.index, stamp=frame.stamp, pose=self.pose.copy(), branch=branch,
                          timings=timings, **kw)

    def _insert(self, points: np.ndarray, index: int, timings: dict) -> MapUpdate:
        t0 = time.perf_counter()
        world = points @ self.pose[:3, :3].T + self.pose[:3, 3]
        origin = self.pose[:3, 3].copy()
        if not self.cfg.local_map:
            self.local_map.clear()
        variances = self._variances(points) if self.cfg.depth_weighting else None
        self.local_map.insert(world, origin, variances)
        self.local_map.remove_far(origin, self.cfg.map_radius)
        self.map_updates.append(index)
        timings["map_insert"] = time.perf_counter() - t0
        return MapUpdate(points_world=world, origin=origin)

    def _remember_colors(self, frame: Frame) -> None:
        """Keep the keyframe's coloured cloud for the photometric refinement (if any)."""
        if self.cfg.photometric and self.cfg.failure_checks and frame.colors is not None:
            self.color_keyframes.add(frame.points, frame.colors, self.pose)

    def _photometric(self, frame: Frame, estimate: np.ndarray, weak: np.ndarray, timings: dict):
        """Align ``estimate`` along the weak axes by colour; returns (pose, message)."""
        c = self.cfg
        t0 = time.perf_counter()
        if len(self.color_keyframes) == 0:
            return estimate, "no coloured keyframe yet"
        points, colors = downsample_colored(frame.points, frame.colors, self.color_keyframes.voxel_size)
        out = align_weak_axes(points, colors, estimate, weak, self.color_keyframes.target(),
                              max_distance=c.correspondence_factor * c.map_voxel_size,
                              plane_distance=c.kernel_scale_factor * c.map_voxel_size,
                              max_std=c.photometric_max_std_factor * c.voxel_size, max_shift=c.max_correction)
        timings["photometric"] = time.perf_counter() - t0
        self.details["photometric"] = out
        if out.applied:
            return out.pose, (f"colour moved {out.applied} of them by {100 * np.linalg.norm(out.shift):.1f} cm "
                              f"(std {100 * out.std.min():.2f} cm)")
        return estimate, f"colour not used: {out.message}"

    def _stages(self, points: np.ndarray):
        c = self.cfg
        v = c.map_voxel_size
        fine = (points, self._variances(points), c.correspondence_factor * v, c.kernel_scale_factor * v)
        if not c.coarse_to_fine:
            return [fine]
        coarse_pts, _ = voxel_centroids(points, c.coarse_voxel_factor * c.voxel_size)
        widen = 2.0 if self._failed_last else 1.0
        coarse = (coarse_pts, self._variances(coarse_pts), widen * c.coarse_voxel_factor * fine[2],
                  widen * c.coarse_voxel_factor * fine[3])
        return [coarse, fine]

    def _rejection(self, reg: MapRegistration, prior: np.ndarray) -> str:
        c = self.cfg
        if not reg.valid:
            return reg.message
        if not np.isfinite(reg.transformation).all():
            return "non-finite pose"
        if not c.failure_checks:
            return ""
        if reg.fitness < c.min_fitness:
            return f"low fitness {reg.fitness:.2f} < {c.min_fitness}"
        if reg.inlier_rmse > c.max_rmse_factor * c.map_voxel_size:
            return f"high RMSE {reg.inlier_rmse:.3f} m > {c.max_rmse_factor * c.map_voxel_size:.3f} m"
        # the jump test ignores the unconstrained axes: there the registration slides freely
        # and the estimate keeps the motion prior anyway
        remapped, _ = keep_prior_along_degenerate_axes(reg.transformation, prior, reg, c.min_conditioning)
        dist, angle = pose_distance(prior, remapped)
        if dist > c.max_correction or angle > c.max_correction_deg:
            return (f"implausible jump from the motion prior: {dist:.3f} m / {angle:.2f} deg "
                    f"(max {c.max_correction} m / {c.max_correction_deg} deg)")
        return ""

    # --------------------------------------------------------------------- step
    def step(self, frame: Frame) -> StepResult:
        """Localize one frame (see the module docstring). Never returns a non-finite pose."""
        timings = _empty_timings()
        c = self.cfg
        t0 = time.perf_counter()
        points, _ = voxel_centroids(frame.points, c.voxel_size, c.min_range, c.max_range)
        timings["preprocess"] = time.perf_counter() - t0
        self.details = {"points": len(points)}

        if len(points) < c.min_points:
            self.pose = self.motion.predict(frame.stamp) if self.initialized else self.pose
            self.motion.update(self.pose, frame.stamp, measured=False)
            return self._result(frame, "skipped", timings, flagged=True,
                                message=f"{len(points)} points after preprocessing (need {c.min_points})")

        if not self.initialized:
            self.pose = np.eye(4)
            self.motion.update(self.pose, frame.stamp)
            self.keyframe_pose = self.pose.copy()
            self.keyframes.append(frame.index)
            self._remember_colors(frame)
            update = self._insert(points, frame.index, timings)
            return self._result(frame, "init", timings, keyframe=True, map_update=update, novelty=1.0)

        prior = self.motion.predict(frame.stamp)
        stages = self._stages(points)
        t0 = time.perf_counter()
        if len(stages) == 2:
            coarse = register_to_map(stages[:1], self.local_map, prior, kernel=c.robust_kernel,
                                     max_iterations=c.max_iterations, tol_translation=c.convergence_translation,
                                     tol_rotation_deg=c.convergence_rotation_deg,
                                     map_variance=c.map_variance and c.depth_weighting,
                                     sigma_scale=self._sigma_scale(c.coarse_voxel_factor))
            timings["icp_coarse"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            start = coarse.transformation if coarse.valid else prior
        else:
            coarse, start = None, prior
        reg = register_to_map(stages[-1:], self.local_map, start, kernel=c.robust_kernel,
                              max_iterations=c.max_iterations, tol_translation=c.convergence_translation,
                              tol_rotation_deg=c.convergence_rotation_deg,
                              map_variance=c.map_variance and c.depth_weighting,
                              sigma_scale=self._sigma_scale(1.0))
        if coarse is not None:
            reg.iterations += coarse.iterations
        timings["icp_fine"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        rejection = self._rejection(reg, prior)
        self.details.update(registration=reg, prior=prior, rejection=rejection)
        timings["checks"] = time.perf_counter() - t0
        if rejection:
            self._failed_last = True
            self.pose = prior
            self.motion.update(self.pose, frame.stamp, measured=False)
            if self._failing_since is None:
                self._failing_since = frame.stamp
            if c.reset_after_s > 0 and frame.stamp - self._failing_since >= c.reset_after_s:
                # lost: restart the local map from this frame at the predicted pose
                self.local_map.clear()
                self.color_keyframes.clear()
                self.keyframe_pose = self.pose.copy()
                self.keyframes.append(frame.index)
                self._remember_colors(frame)
                update = self._insert(points, frame.index, timings)
                self._failing_since = None
                return self._result(frame, "reset", timings, keyframe=True, map_update=update, flagged=True,
                                    message=f"{rejection}; tracking lost for {c.reset_after_s} s: local map "
                                            "restarted at the predicted pose", fitness=reg.fitness,
                                    rmse=reg.inlier_rmse)
            return self._result(frame, "fallback", timings, flagged=True, message=rejection,
                                fitness=reg.fitness, rmse=reg.inlier_rmse)
        self._failed_last = False
        self._failing_since = None
        message = ""
        estimate = reg.transformation
        if c.failure_checks:
            estimate, weak = keep_prior_along_degenerate_axes(estimate, prior, reg, c.min_conditioning)
            if weak.shape[1]:
                message = (f"degenerate geometry: {weak.shape[1]} translation axis/axes unconstrained "
                           f"(conditioning {reg.conditioning:.4f} < {c.min_conditioning}), kept from the motion prior")
                if c.photometric and frame.colors is not None:
                    estimate, note = self._photometric(frame, estimate, weak, timings)
                    message += f"; {note}"
        self.details["degenerate_axes"] = message
        self.pose = estimate
        self.motion.update(self.pose, frame.stamp)

        kcfg = self.config.keyframe
        dist, angle = pose_distance(self.keyframe_pose, self.pose)
        if c.local_map and dist <= kcfg.min_distance and angle <= kcfg.min_angle_deg:
            return self._result(frame, "tracking", timings, fitness=reg.fitness, rmse=reg.inlier_rmse,
                                message=message)

        self.keyframe_pose = self.pose.copy()
        self.keyframes.append(frame.index)
        self._remember_colors(frame)
        t0 = time.perf_counter()
        world = points @ self.pose[:3, :3].T + self.pose[:3, 3]
        novelty = self.local_map.novelty(world, c.novelty_match_factor * c.map_voxel_size)
        timings["novelty"] = time.perf_counter() - t0
        update = None
        if novelty > kcfg.novelty_threshold or not c.local_map:
            update = self._insert(points, frame.index, timings)
        return self._result(frame, "new_keyframe", timings, keyframe=True, map_update=update,
                            fitness=reg.fitness, rmse=reg.inlier_rmse, novelty=novelty, message=message)
