"""The localization contract shared by every method: the :class:`Localizer` protocol, what
it reports per frame (:class:`StepResult`, :class:`Branch`, :class:`MapUpdate`) and at the end
of a run (:class:`FinishResult`).

One owner per piece of state: a localizer estimates poses and *proposes* map content
(``StepResult.map_update``); the pipeline (:class:`voxslam.pipeline.Session`) alone creates
and writes the voxel map, and gives the localizer a read-only view of it
(:meth:`Localizer.attach_map`) for methods that register against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np

from ..core import se3

__all__ = ["Branch", "FinishResult", "Localizer", "MapUpdate", "StepResult"]


class Branch(StrEnum):
    """Which path a localizer took for a frame (``StepResult.branch``).

    String-valued: ``Branch.INIT == "init"``, and ``str()`` / CSV / JSON keys give the plain
    name (``steps.csv`` and the ``branches`` counts of ``metrics.json``).

    - thesis (:class:`~voxslam.localization.thesis.ThesisLocalizer`): ``INIT``,
      ``FRAME_TO_FRAME``, ``KEYFRAME_CHECK``, ``NEW_KEYFRAME``, ``SKIPPED``;
    - improved odometry (:class:`~voxslam.localization.odometry.LocalMapOdometry`): ``INIT``,
      ``TRACKING``, ``NEW_KEYFRAME``, ``FALLBACK``, ``RESET``, ``SKIPPED``;
    - the loop-closure stand-in (:class:`~voxslam.loops.standin.DriftingGroundTruth`):
      ``DRIFT``, ``SKIPPED``;
    - localization in a saved map (:class:`~voxslam.relocalization.MapLocalizer`):
      ``RELOCALIZED`` (a global fix was found at this frame), ``LOST`` (no fix: the pose is
      the last known one), then the odometry's ``TRACKING`` / ``NEW_KEYFRAME`` / ``FALLBACK``.
    """

    INIT = "init"
    FRAME_TO_FRAME = "frame_to_frame"
    KEYFRAME_CHECK = "keyframe_check"
    NEW_KEYFRAME = "new_keyframe"
    TRACKING = "tracking"
    FALLBACK = "fallback"
    RESET = "reset"
    SKIPPED = "skipped"
    DRIFT = "drift"
    RELOCALIZED = "relocalized"
    LOST = "lost"


@dataclass
class MapUpdate:
    """Points a localizer proposes for the voxel map (the pipeline inserts them).

    Attributes:
        points_world: (N, 3) float64 points in the world frame (m), placed at ``pose``.
        origin: (3,) sensor origin in the world frame (m), for ray casting.
        pose: 4x4 float64 ``world_T_sensor`` the points were placed at (the localizer's own
            estimate at that step, before any loop correction).
        intensities: (N,) luma of the points in [0, 1] (NaN = unknown), or ``None`` for a
            cloud without colour; kept for the map package (:mod:`voxslam.relocalization`).
    """

    points_world: np.ndarray
    origin: np.ndarray
    pose: np.ndarray
    intensities: np.ndarray | None = None

    def points_sensor(self) -> np.ndarray:
        """(N, 3) the points in the sensor frame (m): ``inv(pose)`` applied to ``points_world``."""
        return se3.transform_points(se3.inverse(self.pose), np.asarray(self.points_world, dtype=np.float64))


@dataclass
class StepResult:
    """Outcome of ``Localizer.step(frame)``.

    Attributes:
        index: frame index.
        stamp: frame time (s).
        pose: 4x4 float64 estimated ``world_T_sensor``; always finite.
        branch: which path was taken (:class:`Branch`; each localizer documents its own).
        keyframe: a new keyframe was created at this frame.
        map_update: points proposed for the map at this frame, or ``None``.
        fitness: fitness of the registration that set the pose (fraction in [0, 1]), NaN if none.
        rmse: inlier RMSE of that registration (m), NaN if none.
        novelty: novelty ratio computed at this frame, NaN if not computed.
        flagged: the frame could not be used (empty, no overlap, failed ICP); the pose was
            kept from the motion model / last good pose.
        degenerate_axes: number of translation axes (0..3) the matched geometry left
            unconstrained; along them the pose kept the motion prior (or the colour shift).
        color_moved: colour alignment moved the pose along those axes.
        rejection: why the registration was rejected (branches ``fallback`` / ``reset``;
            empty otherwise).
        message: human-readable notes (why a frame was flagged, what was kept); for
            display only — code reads the fields above.
        timings: seconds spent per stage, e.g. ``{"preprocess": 0.004, "icp": 0.01}``.
    """

    index: int
    stamp: float
    pose: np.ndarray
    branch: Branch
    keyframe: bool = False
    map_update: MapUpdate | None = None
    fitness: float = float("nan")
    rmse: float = float("nan")
    novelty: float = float("nan")
    flagged: bool = False
    degenerate_axes: int = 0
    color_moved: bool = False
    rejection: str = ""
    message: str = ""
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class FinishResult:
    """What ``Localizer.finish()`` reports at the end of a run.

    Attributes:
        poses: (F, 4, 4) corrected ``world_T_sensor`` of every frame of the run, by position
            (they replace the per-step poses), or ``None`` when the step poses stand.
        rebuild_map: the voxel map must be rebuilt from the run's map updates placed at
            ``poses`` (:func:`voxslam.loops.correction.rebuild_map`); only a localizer with
            ``corrects_poses`` may ask for it.
        loops: the loop-closure report (:class:`voxslam.loops.report.LoopClosureReport`,
            a higher layer than this module) of a loop-closing localizer, else ``None``.
        localization: the report of a run in a saved map
            (:class:`voxslam.relocalization.LocalizationReport`), else ``None``.
    """

    poses: np.ndarray | None = None
    rebuild_map: bool = False
    loops: object | None = None
    localization: object | None = None


class Localizer(Protocol):
    """What the pipeline needs from a localization method.

    The pipeline calls :meth:`attach_map` once before the first frame, then :meth:`step` per
    frame (inserting the step's ``map_update`` into the map before the next step), then
    :meth:`finish` once.

    Attributes:
        corrects_poses: :meth:`finish` may return corrected poses with ``rebuild_map``; the
            pipeline then keeps every map update (in its sensor frame) to rebuild the map.
    """

    corrects_poses: bool

    def attach_map(self, voxel_map) -> None:  # pragma: no cover - protocol
        """Receive the pipeline's map as a read-only view
        (:class:`~voxslam.mapping.voxelmap.MapView`) to query; never insert into it."""
        ...

    def step(self, frame) -> StepResult:  # pragma: no cover - protocol
        """Process one frame (a :class:`~voxslam.core.frame.Frame`)."""
        ...

    def finish(self) -> FinishResult:  # pragma: no cover - protocol
        """End of the run: final corrections (if any) and reports."""
        ...
