"""What loop closure reports: one :class:`LoopRecord` per verified candidate and the run's
:class:`LoopClosureReport` (``Result.loops``; ``FinishResult.loops`` of
:class:`~voxslam.loops.localizer.LoopClosingLocalizer`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..mapping.voxelmap import VoxelMap
from .verification import LoopCheck

__all__ = ["LoopStatus", "LoopRecord", "LoopGraphSummary", "LoopClosureReport"]


class LoopStatus(StrEnum):
    """Fate of a verified loop candidate (string-valued: ``LoopStatus.ACCEPTED == "accepted"``)."""

    ACCEPTED = "accepted"    #: passed verification and (so far) kept by the optimiser
    REJECTED = "rejected"    #: failed verification (or was gated out before registration)
    PRUNED = "pruned"        #: passed verification, dropped by the optimiser's line process


@dataclass
class LoopRecord:
    """One verified candidate: source graph node ``i`` (the newer keyframe) against ``j``.

    Attributes:
        pos_i, pos_j: positions of the two keyframes' frames in the run (0-based; index
            ``Result.trajectory`` / ``Result.ground_truth`` with them).
        status: :class:`LoopStatus`; updated by later optimisations (accepted <-> pruned).
        transformation: 4x4 registered ``j_T_i`` (maps frame ``i``'s sensor points into frame
            ``j``'s), ``None`` when no registration ran (``method == "none"``).
        node_i, node_j: graph node ids; frame_i, frame_j: frame indices.
        method: ``"icp"``, ``"fpfh_ransac+icp"`` or ``"none"`` (see :class:`~voxslam.loops.verification.LoopCheck`).
        fitness, overlap: matched fractions of source / target points at the fine distance.
        rmse_m: inlier RMSE (m). conditioning: smallest matched-normal eigenvalue (0..1/3).
        predicted_overlap: the gate's overlap fraction at the guess.
        correction_m, correction_deg: size of ``inv(guess) @ transformation``.
        allowance_m, allowance_deg: the drift allowance the correction had to stay within.
        path_m: odometry path length between the two keyframes (m).
        reason: why it was rejected (empty when accepted).
        guess: 4x4 ``j_T_i`` from the trajectory estimate at verification time.
        confidence: the optimiser's line-process confidence of its edge (NaN before any
            optimisation saw it).
    """

    pos_i: int
    pos_j: int
    status: LoopStatus
    transformation: np.ndarray | None = None
    node_i: int = -1
    node_j: int = -1
    frame_i: int = -1
    frame_j: int = -1
    method: str = "none"
    fitness: float = 0.0
    overlap: float = 0.0
    rmse_m: float = float("nan")
    conditioning: float = 0.0
    predicted_overlap: float = 0.0
    correction_m: float = float("nan")
    correction_deg: float = float("nan")
    allowance_m: float = 0.0
    allowance_deg: float = 0.0
    path_m: float = 0.0
    reason: str = ""
    guess: np.ndarray | None = None
    confidence: float = float("nan")

    @classmethod
    def from_check(cls, check: LoopCheck, *, node_i: int, node_j: int, frame_i: int, frame_j: int,
                   pos_i: int, pos_j: int, path_m: float) -> "LoopRecord":
        """The record of :func:`~voxslam.loops.verification.verify_loop`'s verdict ``check``."""
        return cls(pos_i=pos_i, pos_j=pos_j,
                   status=LoopStatus.ACCEPTED if check.accepted else LoopStatus.REJECTED,
                   transformation=check.transformation.copy() if check.method != "none" else None,
                   node_i=node_i, node_j=node_j, frame_i=frame_i, frame_j=frame_j, method=check.method,
                   fitness=check.fitness, overlap=check.overlap, rmse_m=check.rmse,
                   conditioning=check.conditioning, predicted_overlap=check.predicted_overlap,
                   correction_m=check.correction[0], correction_deg=check.correction[1],
                   allowance_m=check.allowance[0], allowance_deg=check.allowance[1], path_m=path_m,
                   reason=check.reason, guess=check.guess.copy())


@dataclass
class LoopGraphSummary:
    """The keyframe pose graph at the end of a run.

    Attributes:
        poses_before: (N, 4, 4) node ``world_T_sensor`` from the odometry.
        poses_after: (N, 4, 4) node poses after the final optimisation.
        edges: ``(source, target, is_loop)`` per edge.
    """

    poses_before: np.ndarray
    poses_after: np.ndarray
    edges: list[tuple[int, int, bool]] = field(default_factory=list)


@dataclass
class LoopClosureReport:
    """Loop closure of one run (``Result.loops``).

    Attributes:
        poses_before_loops: (F, 4, 4) the odometry's ``world_T_sensor`` per frame position
            (what a run without loop closure returns).
        loops: one :class:`LoopRecord` per verified candidate, in verification order.
        accepted: loops accepted at the end (verified and kept by the optimiser).
        rejected: the other verified candidates (rejected, or pruned by the optimiser).
        candidates_gated: candidates dropped by the predicted-overlap gate before registration.
        nodes: frame positions of the graph's keyframes.
        graph: the pose graph before / after the final optimisation.
        time_s: wall seconds spent on loop closure (graph, verification, optimisation, and the
            pipeline's map rebuild), included in the run's wall time.
        cpu_s: process CPU seconds of the same intervals.
        map_before_loops: the voxel map as built from the odometry's map updates (before any
            correction); set by the pipeline, which owns the map.
    """

    poses_before_loops: np.ndarray
    loops: list[LoopRecord]
    accepted: int
    rejected: int
    candidates_gated: int
    nodes: list[int]
    graph: LoopGraphSummary
    time_s: float
    cpu_s: float
    map_before_loops: VoxelMap | None = None

    def accepted_loops(self) -> list[LoopRecord]:
        """The records whose status is :attr:`LoopStatus.ACCEPTED`."""
        return [r for r in self.loops if r.status == LoopStatus.ACCEPTED]
