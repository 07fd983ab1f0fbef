"""The localization contract shared by every method: the :class:`Localizer` protocol and
what it reports per frame (:class:`StepResult`, :class:`MapUpdate`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["Localizer", "StepResult", "MapUpdate"]


@dataclass
class MapUpdate:
    """Points a localizer asks to insert into the voxel map.

    Attributes:
        points_world: (N, 3) float64 points in the world frame (m).
        origin: (3,) sensor origin in the world frame (m), for ray casting.
    """

    points_world: np.ndarray
    origin: np.ndarray


@dataclass
class StepResult:
    """Outcome of ``Localizer.step(frame)``.

    Attributes:
        index: frame index.
        stamp: frame time (s).
        pose: 4x4 float64 estimated ``world_T_sensor``; always finite.
        branch: which path was taken, e.g. ``"init"``, ``"frame_to_frame"``,
            ``"keyframe_check"``, ``"new_keyframe"``, ``"skipped"`` (method-specific names
            are documented by each localizer).
        keyframe: a new keyframe was created at this frame.
        map_update: points inserted into the map at this frame, or ``None``.
        fitness: fitness of the registration that set the pose (fraction in [0, 1]), NaN if none.
        rmse: inlier RMSE of that registration (m), NaN if none.
        novelty: novelty ratio computed at this frame, NaN if not computed.
        flagged: the frame could not be used (empty, no overlap, failed ICP); the pose was
            kept from the motion model / last good pose.
        message: why a frame was flagged (empty otherwise).
        timings: seconds spent per stage, e.g. ``{"preprocess": 0.004, "icp": 0.01}``.
    """

    index: int
    stamp: float
    pose: np.ndarray
    branch: str
    keyframe: bool = False
    map_update: MapUpdate | None = None
    fitness: float = float("nan")
    rmse: float = float("nan")
    novelty: float = float("nan")
    flagged: bool = False
    message: str = ""
    timings: dict[str, float] = field(default_factory=dict)


class Localizer(Protocol):
    """What the pipeline needs from a localization method."""

    map: object

    def step(self, frame) -> StepResult:  # pragma: no cover - protocol
        """Process one frame (a :class:`~voxslam.core.frame.Frame`)."""
        ...
