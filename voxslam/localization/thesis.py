"""Localization (thesis 4.1.3): frame-to-frame ICP, keyframes, map refinement, novelty.

:class:`ThesisLocalizer` is the thesis's method, faithfully, with every threshold from the
config (sections ``thesis``, ``keyframe``, ``map``; the values nobody tunes are this
module's constants: :data:`FRAME_MIN_RANGE`, :data:`MAP_CROP_HALF_EXTENT`, ...). Poses
are estimated relative to the first frame, which is placed at the identity; compare with
ground truth after aligning the first pose (``gt[0] @ est[i]``).

Per frame (``step``):

1. **First usable frame** (branch ``"init"``): preprocessed at the identity; it becomes the
   previous frame, the first keyframe and the first map content (its ``map_update``); the
   index of the last map update is its index.
2. **Later frames** are preprocessed at the current pose. Unless
   ``(index - last_map_update) % thesis.check_every == 0``, frame-to-frame ICP
   against the previous frame runs; it is accepted when fitness >= ``min_fitness``, inlier
   RMSE <= ``max_rmse``, step distance <= ``max_step_distance`` and step angle <=
   ``max_step_angle_deg`` (branch ``"frame_to_frame"``): the pose advances, the aligned frame
   becomes the previous frame, the map is unchanged.
3. **Keyframe check** (a forced check, or frame-to-frame rejected): the frame is placed at
   the keyframe pose and registered to the keyframe. If the motion from the keyframe
   exceeds ``keyframe.min_distance`` or ``keyframe.min_angle_deg``, the pose is refined
   against the map (occupied voxel centres cropped to +-:data:`MAP_CROP_HALF_EXTENT` around
   the keyframe pose, normals at map voxel size x ``thesis.normal_radius_factor``); the
   result becomes the pose and the new keyframe (branch ``"new_keyframe"``); then the
   novelty ratio ``r = 1 - matched / sampled`` (at most :data:`NOVELTY_MAX_SAMPLES` seeded
   samples, matched within ``thesis.correspondence_distance`` of the cropped map) decides: if
   ``r > novelty_threshold`` the frame is returned as a map update and its index becomes the
   last map update. If the keyframe test fails, the keyframe registration's pose is taken
   without a new keyframe (branch ``"keyframe_check"``). Either way the aligned frame
   becomes the previous frame.
4. **Bad frames** (branch ``"skipped"``, ``flagged=True``): empty / all-invalid / fewer than
   ``min_points`` points after preprocessing, or a keyframe registration that fails
   (no overlap, non-finite result). The pose and all state stay as they were.

Choices the thesis text leaves open, made here and documented:

- step and keyframe motions are measured as ``inv(A) @ B`` between the two poses (the
  sensor's own motion, independent of the world origin), see
  :func:`voxslam.localization.registration.pose_distance`;
- "preprocess the raw frame at the keyframe pose" re-places the same filtered cloud (the
  filters run in the sensor frame, so the result is identical and cheaper);
- the map is the pipeline's :class:`~voxslam.mapping.voxelmap.VoxelMap`: this localizer
  proposes map updates and queries the map through the read-only view
  :meth:`ThesisLocalizer.attach_map` gives it; the pipeline inserts each update (rays cut at
  the map's ``max_range``, i.e. ``sensor.max_range`` of the config, 0 = unlimited) right after
  ``step`` returns, so the next frame's refinement sees it;
- the cloud inserted into the map is the preprocessed (downsampled, outlier-free) frame in
  the world frame, with the sensor position as the ray origin;
- if the map refinement itself fails (empty crop, no overlap), the keyframe registration's
  pose is used, the new keyframe is still made and the result's ``message`` says so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ..core import se3
from ..core.config import Config, IcpConfig, PreprocessConfig
from ..core.frame import Frame
from ..core.errors import InputError
from .base import Branch, FinishResult, MapUpdate, StepResult
from .preprocess import PreparedCloud, prepare_map_cloud, preprocess_frame, to_open3d
from .registration import RegistrationResult, pose_distance, register

__all__ = [
    "Keyframe",
    "ThesisLocalizer",
    "frame_preprocessing",
    "novelty_ratio",
    "BRANCHES",
    "STAGES",
]

#: Fixed values of the thesis's method (formerly config keys; the thesis's values).
#: Range crop of the frames: none. The thesis registers every point the sensor returns; the
#: other stages crop at ``sensor.max_range`` (5 m: the odometry's frames, the map's rays).
#: Making these follow ``sensor`` would change this method's results (points beyond 5 m
#: would no longer be registered) -- left for a later, behaviour-changing change.
FRAME_MIN_RANGE = 0.0
FRAME_MAX_RANGE = 0.0                 #: 0 = no far limit
FRAME_DOWNSAMPLE = True               #: frames are voxel-downsampled to ``map.voxel_size``
OUTLIER_REMOVAL = True                #: statistical outlier removal after downsampling
NORMAL_MAX_NN = 30                    #: at most this many neighbours for a normal (frames, map cloud)
MAP_CROP_HALF_EXTENT = 5.0            #: map refinement target: occupied cells within +-5 m of the keyframe (m)
NOVELTY_MAX_SAMPLES = 2000            #: the novelty ratio samples at most this many points (seeded)


def frame_preprocessing(config: Config) -> PreprocessConfig:
    """The per-frame preprocessing of the thesis's method: cell ``map.voxel_size``, the
    ``thesis`` section's outlier filter and normal factor, this module's constants."""
    t = config.thesis
    return PreprocessConfig(voxel_size=config.map.voxel_size, downsample=FRAME_DOWNSAMPLE,
                            outlier_removal=OUTLIER_REMOVAL, outlier_nb_neighbors=t.outlier_nb_neighbors,
                            outlier_std_ratio=t.outlier_std_ratio, normal_radius_factor=t.normal_radius_factor,
                            normal_max_nn=NORMAL_MAX_NN, min_range=FRAME_MIN_RANGE, max_range=FRAME_MAX_RANGE)


#: Branch names of :class:`ThesisLocalizer` (``StepResult.branch``).
BRANCHES = (Branch.INIT, Branch.FRAME_TO_FRAME, Branch.KEYFRAME_CHECK, Branch.NEW_KEYFRAME, Branch.SKIPPED)

#: Timed stages (keys of ``StepResult.timings``, seconds; 0.0 when a stage did not run).
#: ``map_prepare`` is the crop + normals of the map target, ``novelty`` the novelty ratio,
#: ``map_insert`` the pipeline's insertion of the frame's map update (added by the pipeline).
STAGES = ("preprocess", "icp_f2f", "icp_keyframe", "map_prepare", "icp_map", "novelty", "map_insert")


@dataclass
class Keyframe:
    """A keyframe: the frame index, its time (s), its pose (4x4 ``world_T_sensor``) and its
    preprocessed cloud placed at that pose (the registration target of later checks)."""

    index: int
    stamp: float
    pose: np.ndarray
    cloud: PreparedCloud = field(repr=False)


def novelty_ratio(points_world: np.ndarray, map_points: np.ndarray, max_samples: int,
                  match_distance: float, rng: np.random.Generator) -> float:
    """Fraction of a frame that the map does not explain: ``1 - matched / sampled``.

    Args:
        points_world: (N, 3) frame points in the world frame (m).
        map_points: (M, 3) map points (e.g. occupied voxel centres) in the world frame (m),
            or an Open3D cloud of them.
        max_samples: at most this many frame points are sampled (without replacement).
        match_distance: a sampled point is matched when a map point lies within this (m).
        rng: generator for the sample (seeded by the caller).
    Returns:
        r in [0, 1]; 1.0 when the map is empty, NaN when the frame is empty.
    """
    pts = np.asarray(points_world, dtype=np.float64)
    target = map_points if isinstance(map_points, o3d.geometry.PointCloud) else to_open3d(map_points)
    if len(pts) == 0:
        return float("nan")
    if len(target.points) == 0:
        return 1.0
    if len(pts) > max_samples:
        pts = pts[np.sort(rng.choice(len(pts), size=int(max_samples), replace=False))]
    dist = np.asarray(to_open3d(pts).compute_point_cloud_distance(target))
    return float(1.0 - np.count_nonzero(dist <= match_distance) / len(pts))


def _rigid(pose: np.ndarray) -> np.ndarray:
    """``pose`` with its rotation re-projected onto SO(3): products of many ICP results
    would otherwise drift away from a rotation (and inverses by transpose amplify it)."""
    out = np.array(pose, dtype=np.float64)
    out[:3, :3] = se3.orthonormalize(out[:3, :3])
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _empty_timings() -> dict[str, float]:
    return {stage: 0.0 for stage in STAGES}


class ThesisLocalizer:
    """The thesis's localizer (see the module docstring for the exact scheme).

    Args:
        config: the configuration (default ``Config()``; ``load_config("thesis")`` for the
            thesis's file).
        min_points: frames with fewer points after preprocessing are skipped (flagged).

    Attributes:
        map: the read-only :class:`~voxslam.mapping.voxelmap.MapView` of the pipeline's map
            (localizer frame = first frame) it registers against; ``None`` until
            :meth:`attach_map`.
        corrects_poses: ``False`` (:meth:`finish` changes nothing).
        keyframes: list of :class:`Keyframe`, oldest first.
        pose: current 4x4 pose estimate (identity before the first frame).
        last_map_update: index of the frame of the last map update (``None`` before init).
        map_updates: indices of every frame returned as a map update, in order.
        details: diagnostics of the last step: the registration results that ran
            (``"f2f"``, ``"keyframe"``, ``"map"``), the step and keyframe motions and the
            reason a frame-to-frame result was rejected (``"f2f_rejected"``).
    """

    corrects_poses = False

    def __init__(self, config: Config | None = None, *, min_points: int = 30):
        self.config = config or Config()
        self.map = None
        self.min_points = int(min_points)
        self.keyframes: list[Keyframe] = []
        self.pose = np.eye(4)
        self.previous: PreparedCloud | None = None
        self.last_map_update: int | None = None
        self.map_updates: list[int] = []
        self.details: dict = {}
        self._rng = np.random.default_rng(self.config.seed)
        self._preprocess = frame_preprocessing(self.config)
        self._icp = IcpConfig(method=self.config.thesis.icp_method)   # the thesis's convergence settings

    # ------------------------------------------------------------------ helpers
    @property
    def keyframe(self) -> Keyframe | None:
        """The current (latest) keyframe."""
        return self.keyframes[-1] if self.keyframes else None

    @property
    def initialized(self) -> bool:
        return self.previous is not None

    def attach_map(self, voxel_map) -> None:
        """Register new keyframes against ``voxel_map`` (a read-only
        :class:`~voxslam.mapping.voxelmap.MapView` of the pipeline's map)."""
        self.map = voxel_map

    def finish(self) -> FinishResult:
        """Nothing to correct at the end of a run."""
        return FinishResult()

    def _result(self, frame: Frame, branch: Branch, timings: dict, **kw) -> StepResult:
        return StepResult(index=frame.index, stamp=frame.stamp, pose=self.pose.copy(), branch=branch,
                          timings=timings, **kw)

    def _skip(self, frame: Frame, timings: dict, message: str) -> StepResult:
        return self._result(frame, Branch.SKIPPED, timings, flagged=True, message=message)

    def _map_update(self, cloud: PreparedCloud, index: int) -> MapUpdate:
        """``cloud`` (world frame, at its pose) as the map update of frame ``index``."""
        self.last_map_update = index
        self.map_updates.append(index)
        return MapUpdate(points_world=np.asarray(cloud.cloud.points).copy(), origin=cloud.origin,
                         pose=cloud.pose.copy())

    def _f2f_rejection(self, res: RegistrationResult, step: tuple[float, float]) -> str:
        c = self.config.thesis
        if not res.valid:
            return res.message
        reasons = []
        if not res.fitness >= c.min_fitness:
            reasons.append(f"fitness {res.fitness:.3f} < {c.min_fitness}")
        if not res.inlier_rmse <= c.max_rmse:
            reasons.append(f"rmse {res.inlier_rmse:.4f} m > {c.max_rmse}")
        if not step[0] <= c.max_step_distance:
            reasons.append(f"step {step[0]:.3f} m > {c.max_step_distance}")
        if not step[1] <= c.max_step_angle_deg:
            reasons.append(f"step {step[1]:.2f} deg > {c.max_step_angle_deg}")
        return "; ".join(reasons)

    # --------------------------------------------------------------------- step
    def step(self, frame: Frame) -> StepResult:
        """Process one frame; returns the pose and what was done (never a non-finite pose)."""
        cfg = self.config
        timings = _empty_timings()
        self.details = {}
        if len(frame.points) == 0:
            return self._skip(frame, timings, "empty frame (no points)")
        t0 = time.perf_counter()
        cloud = preprocess_frame(frame.points, self.pose, self._preprocess)
        timings["preprocess"] = time.perf_counter() - t0
        if len(cloud) < self.min_points:
            counts = cloud.counts
            culprit = ""
            if counts["inliers"] < self.min_points <= counts["downsampled"]:   # the outlier filter emptied it
                t = cfg.thesis
                culprit = (f"; the outlier filter left {counts['inliers']} of {counts['downsampled']} "
                           f"(thesis.outlier_nb_neighbors {t.outlier_nb_neighbors}, thesis.outlier_std_ratio "
                           f"{t.outlier_std_ratio:g})")
            return self._skip(frame, timings, f"too few points after preprocessing: {len(cloud)} < "
                                              f"{self.min_points} ({counts}){culprit}")
        if not self.initialized:
            return self._initialize(frame, cloud, timings)

        forced = (frame.index - self.last_map_update) % cfg.thesis.check_every == 0
        self.details["forced_check"] = bool(forced)
        if not forced:
            t0 = time.perf_counter()
            res = register(cloud, self.previous, None, cfg.thesis.correspondence_distance, self._icp)
            timings["icp_f2f"] = time.perf_counter() - t0
            new_pose = res.transformation @ self.pose
            step = pose_distance(self.pose, new_pose)
            self.details.update(f2f=res, step=step)
            rejection = self._f2f_rejection(res, step)
            if not rejection:
                self.pose = _rigid(new_pose)
                self.previous = cloud.at_pose(self.pose)
                return self._result(frame, Branch.FRAME_TO_FRAME, timings, fitness=res.fitness, rmse=res.inlier_rmse)
            self.details["f2f_rejected"] = rejection
        return self._keyframe_check(frame, cloud, timings)

    def _initialize(self, frame: Frame, cloud: PreparedCloud, timings: dict) -> StepResult:
        # the first usable frame defines the world: identity pose
        self.pose = np.eye(4)
        self.previous = cloud
        self.keyframes.append(Keyframe(frame.index, frame.stamp, self.pose.copy(), cloud))
        update = self._map_update(cloud, frame.index)
        return self._result(frame, Branch.INIT, timings, keyframe=True, map_update=update)

    def _keyframe_check(self, frame: Frame, cloud: PreparedCloud, timings: dict) -> StepResult:
        cfg, kcfg = self.config, self.config.keyframe
        kf = self.keyframe
        at_kf = cloud.at_pose(kf.pose)
        t0 = time.perf_counter()
        res_kf = register(at_kf, kf.cloud, None, cfg.thesis.correspondence_distance, self._icp)
        timings["icp_keyframe"] = time.perf_counter() - t0
        self.details["keyframe"] = res_kf
        if not res_kf.valid:
            why = self.details.get("f2f_rejected")
            message = f"keyframe registration failed: {res_kf.message}" + (f" (frame-to-frame: {why})" if why else "")
            return self._skip(frame, timings, message)
        pose_kf = res_kf.transformation @ kf.pose
        motion = pose_distance(kf.pose, pose_kf)
        self.details["keyframe_motion"] = motion
        if not (motion[0] > kcfg.min_distance or motion[1] > kcfg.min_angle_deg):
            self.pose = _rigid(pose_kf)
            self.previous = cloud.at_pose(self.pose)
            return self._result(frame, Branch.KEYFRAME_CHECK, timings, fitness=res_kf.fitness, rmse=res_kf.inlier_rmse)

        # new keyframe: refine against the map around the (old) keyframe pose
        t0 = time.perf_counter()
        centre, half = kf.pose[:3, 3], MAP_CROP_HALF_EXTENT
        if self.map is None:
            raise InputError("ThesisLocalizer: no map attached; run it through voxslam.pipeline (run / Session), "
                             "which owns the voxel map and calls attach_map")
        cropped = self.map.occupied_centers(bbox_min=centre - half, bbox_max=centre + half)
        target = prepare_map_cloud(cropped, kf.pose, half,
                                   cfg.map.voxel_size * cfg.thesis.normal_radius_factor,
                                   NORMAL_MAX_NN)
        timings["map_prepare"] = time.perf_counter() - t0
        source = cloud.at_pose(_rigid(pose_kf))
        t0 = time.perf_counter()
        res_map = register(source, target, None, cfg.thesis.correspondence_distance, self._icp)
        timings["icp_map"] = time.perf_counter() - t0
        self.details["map"] = res_map
        message = ""
        if res_map.valid:
            aligned, used = cloud.at_pose(_rigid(res_map.transformation @ source.pose)), res_map
        else:
            aligned, used = source, res_kf
            message = f"map refinement failed ({res_map.message}); kept the keyframe registration"
        self.pose = aligned.pose.copy()
        self.previous = aligned
        self.keyframes.append(Keyframe(frame.index, frame.stamp, self.pose.copy(), aligned))

        t0 = time.perf_counter()
        novelty = novelty_ratio(np.asarray(aligned.cloud.points), target.cloud, NOVELTY_MAX_SAMPLES,
                                cfg.thesis.correspondence_distance, self._rng)
        timings["novelty"] = time.perf_counter() - t0
        update = self._map_update(aligned, frame.index) if novelty > kcfg.novelty_threshold else None
        return self._result(frame, Branch.NEW_KEYFRAME, timings, keyframe=True, map_update=update,
                            fitness=used.fitness, rmse=used.inlier_rmse, novelty=novelty, message=message)
