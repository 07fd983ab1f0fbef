"""Localization in a saved map: :class:`MapLocalizer`.

A state machine over two states:

- **lost** (at the start: a cold start, no initial pose): every frame searches the map
  globally (:func:`~voxslam.relocalization.relocalize.find_fix`). Until a fix passes
  verification the frame has no pose of its own (branch ``"lost"``, flagged; its pose is
  the last known one, or the identity before the first fix). A fix is then on **probation**
  until the camera has moved or turned enough (:data:`CONFIRM_DISTANCE`,
  :data:`CONFIRM_ANGLE_DEG`, at least :data:`CONFIRM_FRAMES` frames): each tracked frame must
  pass the fix's tests at its tracked pose (fitness with :data:`PROBATION_FITNESS_MARGIN` less)
  (:func:`~voxslam.relocalization.relocalize.check_tracked`); after
  :data:`PROBATION_STRIKES` failing frames in a row the fix is withdrawn, its frames count as
  without a verified pose (they keep the poses they were tracked at, flagged in the report;
  the frames after hold the pose from before the fix) and the search goes on. Nothing enters
  the map meanwhile.
- **tracking**: the default odometry (:class:`~voxslam.localization.odometry.LocalMapOdometry`)
  registers each frame against the *fixed* tracking map, rebuilt from the package's
  keyframes (their clouds at their saved poses, with their luma): no sliding window, so
  the pose is the map's, without drift (every :data:`TRACKING_POINT_STRIDE`-th frame cell
  suffices against a complete map). Where the camera looks past the map's edge, novel
  keyframes (:data:`EXTEND_NOVELTY`) extend the tracking map (odometry goes on there, and the map's frame holds when
  the view returns to mapped parts). After :data:`LOST_AFTER_FRAMES` consecutive rejected
  registrations (a jump, a covered sensor, frames missing) tracking is lost and the search
  starts again by itself (a *relocalization*).

With ``update_map`` mapping goes on in the saved map's frame: keyframes novel by the
mapping threshold extend the tracking map and are proposed to the voxel map; without, the
run leaves the voxel map as it was.

Poses are ``map_T_sensor`` in the package's frame (the mapping run's localizer frame).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.config import Config, load_config
from ..core.frame import Frame
from ..localization.base import Branch, FinishResult, StepResult
from ..localization.odometry import LocalMapOdometry
from ..localization.registration import pose_distance
from .package import MapPackage, check_package_poses
from .place import PlaceIndex, place_index
from .relocalize import FIX_MIN_FITNESS, Fix, check_tracked, find_fix

__all__ = ["MapLocalizer", "LocalizationReport", "FixRecord", "LOST_AFTER_FRAMES", "CONFIRM_FRAMES",
           "CONFIRM_DISTANCE", "CONFIRM_ANGLE_DEG", "PROBATION_STRIKES", "PROBATION_FITNESS_MARGIN", "EXTEND_NOVELTY", "BRANCHES"]

#: the branches a :class:`MapLocalizer` adds to its odometry's while tracking
BRANCHES = (Branch.RELOCALIZED, Branch.LOST)

LOST_AFTER_FRAMES = 3   #: consecutive rejected registrations after which tracking is lost
#: a new fix is on probation until the camera has moved :data:`CONFIRM_DISTANCE` or turned
#: :data:`CONFIRM_ANGLE_DEG` from it, over at least :data:`CONFIRM_FRAMES` frames counting the
#: fix's own: each tracked frame must pass the fix's fitness, RMSE and free-space tests at its
#: tracked pose against the map (which does not grow meanwhile), or the fix is withdrawn (its
#: frames count as without a verified pose) and the search goes on. Nearly the same view says
#: little; a new view of a wrong place rarely fits it too (simulator frames in a 7-Scenes map:
#: a wrong fix explaining 64 % of the frame held for 5 frames of a slow camera). A camera that
#: stays still stays on probation: its frames add no evidence, and nothing is mapped meanwhile
CONFIRM_FRAMES = 5
CONFIRM_DISTANCE = 0.5     #: m
CONFIRM_ANGLE_DEG = 30.0
#: consecutive failing probation frames that withdraw a fix (one borderline frame does not:
#: fitness 0.60 against 0.60 on a right fix near the map's edge)
PROBATION_STRIKES = 2
#: hysteresis: a frame on probation may explain this much less of itself than a fix must
#: (:data:`~voxslam.relocalization.relocalize.FIX_MIN_FITNESS`): a right fix where the camera
#: turns past the map's edge hovers at the threshold (7-Scenes start 372: 0.598 against 0.6),
#: while a wrong place falls away from it and breaks free space as the view changes
PROBATION_FITNESS_MARGIN = 0.1
#: tracking registers every this-many-th frame cell (simulator seed 1 in a seed-0 map, 901
#: frames, AMD EPYC: unaligned ATE 0.0148 -> 0.0156 m, 23 -> 64 frames/s with the coarse stage
#: only after rejected frames)
TRACKING_POINT_STRIDE = 3
#: tracking in a saved map (and a global search's refinement, which registers with the same
#: odometry): the soft prior's share of the data's information (the odometry's
#: SMOOTH_PRIOR_WEIGHT is 0.01). The prior holds what the data leave free to the constant-velocity
#: prediction; a saved map leaves less free than a sliding window, and where one mode is weak the
#: prior dominated it: simulator seed 1 in a seed-0 map, frames 806-824 (a corner 3-4 m away,
#: sideways translation against a pan), registered from 3 cm off the ground truth sideways or along
#: the coupled mode, ended 1.0-2.5 cm off with the prior, and at one point 0.8-1.7 cm off without
#: it from every start. AMD EPYC, benchmarks/map_localization.py: the sim cold run's error in the
#: map's frame 0.0128 -> 0.0107 m (first / last 100 frames 0.0070 / 0.0167 -> 0.0065 / 0.0136),
#: kidnap relocalized 3 frames after either way; 7-Scenes cold 0.066 -> 0.067 m, starts 17 of 20
#: and one false fix either way. At 1e-4 the sims were the same (0.0109) but 7-Scenes lost a start
#: (16 of 20, three false fixes); a weight keeps a direction the map leaves free (a bare wall) defined
TRACKING_PRIOR_WEIGHT = 1e-3
#: without ``update_map``, a keyframe extends the tracking map only when this fraction of its
#: cells is new to it (the camera looks past the map's edge; the map's own keyframes, seen
#: again from another place, stay as they are)
EXTEND_NOVELTY = 0.3


@dataclass
class FixRecord:
    """One accepted global fix.

    Attributes:
        position: the frame's position in the run; index: its frame index.
        pose: 4x4 ``map_T_sensor`` of the fix.
        relocalization: ``False`` for the run's first fix that stands (none before it, or all
            withdrawn), ``True`` after a loss.
        fitness: its verification fitness; keyframe: the package keyframe it came from.
        withdrawn_at: position of the frame that withdrew it on probation, ``None`` if it stands.
    """

    position: int
    index: int
    pose: np.ndarray
    relocalization: bool
    fitness: float
    keyframe: int
    withdrawn_at: int | None = None


@dataclass
class LocalizationReport:
    """What a run in a saved map did (``Result.localization``).

    Attributes:
        fixes: the accepted fixes that stand (not withdrawn), in order.
        lost: (F,) bool per frame position: the frame has no verified pose in the map (a
            search without a fix, branch ``lost``; a tracking frame whose registration was
            rejected: its pose is the motion prior's prediction; a frame on probation that
            failed, or any frame of a withdrawn fix: its pose is the one it was tracked at).
        attempts: global searches made; search_time_s: their total time (s).
        world_T_map: the package's anchor to the mapping run's ground-truth world, or ``None``.
        keyframes: keyframes in the package; source: the mapping run's dataset.
        min_fitness: the verification threshold used.
        withdrawn: the fixes withdrawn on probation (:data:`PROBATION_STRIKES`), in order.
    """

    fixes: list[FixRecord]
    lost: np.ndarray
    attempts: int
    search_time_s: float
    world_T_map: np.ndarray | None
    keyframes: int
    source: str
    min_fitness: float
    withdrawn: list[FixRecord] = field(default_factory=list)

    @property
    def first_fix_frame(self) -> int | None:
        """Position in the run of the first fix that stands (``None``: never fixed)."""
        return self.fixes[0].position if self.fixes else None

    @property
    def relocalizations(self) -> int:
        """Fixes that stand found after a loss (the run's first fix is not one)."""
        return sum(f.relocalization for f in self.fixes)

    @property
    def frames_without_fix(self) -> int:
        """Frames without a verified pose in the map (:attr:`lost`)."""
        return int(np.count_nonzero(self.lost))


class MapLocalizer:
    """Localize frames in a saved map (see the module docstring).

    Args:
        package: the :class:`~voxslam.relocalization.package.MapPackage` (checked against
            ``config``'s sizes).
        config: the configuration (its odometry settings track; ``seed`` seeds the search).
        update_map: keep mapping: keyframes novel by ``keyframe.novelty_threshold`` (as when
            mapping) extend the tracking map and go into the voxel map.
        min_fitness: the fix's verification threshold (:data:`~.relocalize.FIX_MIN_FITNESS`).

    Attributes:
        corrects_poses: ``False``.
        odometry: the frozen odometry tracking in the map; index: the :class:`PlaceIndex`
            (built on first use).
        last_fix: the last search's :class:`~.relocalize.Fix` (``None`` before any).
    """

    corrects_poses = False

    def __init__(self, package: MapPackage, config: Config | None = None, *, update_map: bool = False,
                 min_fitness: float = FIX_MIN_FITNESS) -> None:
        self.config = load_config(config)   # a Config, a shipped name or a YAML path; None: the default
        package.check_config(self.config)
        check_package_poses(package, "MapLocalizer")
        self.package = package
        self.min_fitness = float(min_fitness)
        self.odometry = LocalMapOdometry(self.config)
        lumas = package.luma if package.luma is not None else [None] * len(package)
        for cloud, pose, luma in zip(package.clouds, package.poses, lumas):
            self.odometry.add_to_map(np.asarray(cloud, dtype=np.float64), pose,
                                     None if luma is None else np.asarray(luma, dtype=np.float64))
        self.update_map = bool(update_map)
        self._extend_above = self.config.keyframe.novelty_threshold if update_map else EXTEND_NOVELTY
        self._freeze(self._extend_above)
        self._index: PlaceIndex | None = None   # built on first use (a localizer that only registers never needs it)
        self.tracking = False
        self.last_fix: Fix | None = None
        self._fixes: list[FixRecord] = []
        self._lost: list[bool] = []
        self._misses = 0
        self._probation = 0          # tracked frames the newest fix must still pass
        self._withdrawn: list[FixRecord] = []
        self._strikes = 0            # consecutive probation frames that failed
        self._probation_steps: list[StepResult] = []   # the steps since the fix on probation
        self._attempts = 0
        self._search_time = 0.0
        self._pose = np.eye(4)
        self._pose_before_fix = self._pose

    @property
    def keyframes(self) -> list[int]:
        return self.odometry.keyframes

    @property
    def index(self) -> PlaceIndex:
        """The package's :class:`PlaceIndex` for the global search, built on first use (the
        keyframes' FPFH features and vocabulary: about 8 s for 194 keyframes, AMD EPYC), or
        the one an earlier localizer in the same keyframes built (:func:`.place.place_index`);
        ``pipeline.run`` builds it before the first frame, with the tracking map."""
        if self._index is None:
            self._index = place_index(self.package, self.config.map.voxel_size, seed=self.config.seed)
        return self._index

    def _freeze(self, extend_above: float | None) -> None:
        """Track in the saved map as this localizer does (its stride and soft prior), extending
        it by keyframes novel above ``extend_above`` (``None``: read only)."""
        self.odometry.freeze(extend_above, point_stride=TRACKING_POINT_STRIDE, prior_weight=TRACKING_PRIOR_WEIGHT)

    def attach_map(self, voxel_map) -> None:
        """The voxel map is not a registration target (the tracking map is): ignored."""

    def step(self, frame: Frame) -> StepResult:
        """Track the frame in the map, or search for it when lost."""
        position = len(self._lost)
        if self.tracking:
            res = self.odometry.step(frame)
            if not self.update_map:
                res.map_update = None
            if self._probation:
                return self._confirm(frame, res)
            self._misses = self._misses + 1 if res.flagged else 0
            if self._misses >= LOST_AFTER_FRAMES:
                self.tracking = False
                self.odometry.forget_failures()   # the searches register as from a cold start
                res.message = (f"{res.message}; tracking lost after {self._misses} rejected frames: "
                               "searching the map again").lstrip("; ")
            self._pose = res.pose.copy()
            self._lost.append(bool(res.flagged))   # a rejected registration's pose is a prediction
            return res
        fix = find_fix(frame, self.odometry, self.index, min_fitness=self.min_fitness, seed=self.config.seed)
        self.last_fix = fix
        self._attempts += 1
        self._search_time += fix.time_s
        timings = {"relocalize": fix.time_s}
        if not fix.accepted:
            self._lost.append(True)
            return StepResult(index=frame.index, stamp=frame.stamp, pose=self._pose.copy(), branch=Branch.LOST,
                              flagged=True, fitness=fix.fitness, rmse=fix.rmse, rejection=fix.reason,
                              message=f"no fix: {fix.reason}", timings=timings)
        self.odometry.relocalize(fix.pose, frame.stamp)
        self._freeze(None)   # nothing enters the map on probation
        self.tracking, self._misses, self._probation = True, 0, CONFIRM_FRAMES
        self._pose_before_fix, self._pose = self._pose, fix.pose.copy()
        self._fixes.append(FixRecord(position, int(frame.index), fix.pose.copy(), bool(self._fixes),
                                     fix.fitness, fix.keyframe))
        self._lost.append(False)
        step = StepResult(index=frame.index, stamp=frame.stamp, pose=fix.pose.copy(), branch=Branch.RELOCALIZED,
                          fitness=fix.fitness, rmse=fix.rmse, timings=timings,
                          message=(f"fix from keyframe {fix.keyframe} (frame {self.package.frames[fix.keyframe]}): "
                                   f"fitness {fix.fitness:.2f}, conditioning {fix.conditioning:.3f}"))
        self._probation_steps = [step]
        return step

    def _confirm(self, frame: Frame, res: StepResult) -> StepResult:
        """A tracked frame of a fix on probation: keep the fix if the frame passes the fix's
        tests at its tracked pose (confirmed, and the map may grow again, once the camera has
        moved or turned enough over :data:`CONFIRM_FRAMES` frames); a frame that fails has no
        verified pose, and :data:`PROBATION_STRIKES` such frames in a row withdraw the fix."""
        reason = res.rejection or ("registration rejected" if res.flagged else "")
        if not reason:
            start = time.perf_counter()
            reason = check_tracked(frame, self.odometry, res.pose,
                                   min_fitness=max(self.min_fitness - PROBATION_FITNESS_MARGIN, 0.0),
                                   cells=self.odometry.details.get("cells"))
            res.timings["probation_check"] = time.perf_counter() - start
        self._pose = res.pose.copy()
        self._probation_steps.append(res)
        if not reason:
            self._strikes = 0
            self._probation = max(self._probation - 1, 1)
            moved, turned = pose_distance(self._fixes[-1].pose, res.pose)
            if self._probation == 1 and (moved >= CONFIRM_DISTANCE or turned >= CONFIRM_ANGLE_DEG):
                self._probation, self._probation_steps = 0, []   # confirmed: the map may grow again
                self._freeze(self._extend_above)
            self._lost.append(False)
            return res
        self._strikes += 1
        self._lost.append(True)
        res.flagged, res.rejection = True, reason
        if self._strikes < PROBATION_STRIKES:
            res.message = f"fix on probation: this frame fails its test ({reason})"
            return res
        withdrawn = replace(self._fixes.pop(), withdrawn_at=len(self._lost) - 1)
        self._lost[withdrawn.position:] = [True] * (len(self._lost) - withdrawn.position)
        for step in self._probation_steps:   # the steps already returned say it too (steps.csv, flagged counts)
            step.flagged = True
            step.rejection = step.rejection or f"fix of frame {withdrawn.index} withdrawn"
        self._probation_steps = []
        self._withdrawn.append(withdrawn)
        self.tracking, self._probation, self._strikes = False, 0, 0
        self._pose = self._pose_before_fix     # the frames until the next fix keep the pose from before it
        self.odometry.forget_failures()
        res.branch, res.pose = Branch.LOST, self._pose.copy()
        res.message = (f"fix of frame {withdrawn.index} withdrawn ({reason}; {PROBATION_STRIKES} "
                       "frames in a row): its frames count as without a verified pose; searching the map again")
        return res

    def report(self) -> LocalizationReport:
        return LocalizationReport(list(self._fixes), np.array(self._lost, dtype=bool), self._attempts,
                                  self._search_time, self.package.world_T_map, len(self.package),
                                  self.package.source, self.min_fitness, list(self._withdrawn))

    def finish(self) -> FinishResult:
        """The poses stand; the report goes to ``FinishResult.localization``."""
        return FinishResult(localization=self.report())
