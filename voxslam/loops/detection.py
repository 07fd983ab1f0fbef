"""Loop candidates: earlier keyframes the current one may be seeing again.

A keyframe ``j`` is a candidate for the newest keyframe ``i`` when

- it is at least ``min_node_gap`` keyframes back (recent keyframes are already tied by
  odometry; a "loop" to them adds nothing),
- its estimated position lies within the search radius of ``i``'s:
  ``search_radius + drift_per_m x path(j -> i)`` (m), i.e. the distance at which two views
  still overlap, grown by the drift the odometry may have accumulated along the path
  between them,
- and its estimated orientation differs by at most
  ``max_view_angle_deg + drift_angle_deg_per_m x path(j -> i)`` (views facing different
  ways do not overlap, whatever their positions).

The same ``path(j -> i)`` gives the *allowance* a verified loop's correction must respect
(:func:`drift_allowance`). Frame conventions do not matter: positions and relative rotation
angles only.

:func:`rank_candidates` then orders them by how much of the keyframe's cloud the
candidate's cloud would explain at the estimated relative pose (within the coarse
correspondence distance, the ICP basin), after dropping those that explain less than
``min_fitness`` even within the whole allowance: the nearest keyframe is not the one that
sees the same surfaces when the camera looks another way.
"""

from __future__ import annotations

import numpy as np

from ..core import se3
from ..core.config import LoopClosureConfig
from .verification import COARSE_DISTANCE_FACTOR, FINE_DISTANCE_FACTOR, overlap_fraction

#: Fixed settings of loop detection (formerly ``loop_closure.*`` config keys, with the values
#: of the shipped configs).
MAX_CANDIDATES = 2               #: verify at most this many candidates per keyframe (nearest first)
DRIFT_ANGLE_DEG_PER_M = 2.0      #: largest rotation drift per metre of path (deg/m)
CORRECTION_MARGIN = 0.05         #: a loop may correct the guess by this much plus the drift allowance (m) ...
CORRECTION_MARGIN_DEG = 2.0      #: ... and rotate it by this much plus the drift allowance (deg)

__all__ = ["drift_allowance", "loop_candidates", "rank_candidates"]


def drift_allowance(path_length: float, cfg: LoopClosureConfig) -> tuple[float, float]:
    """``(m, deg)``: how far drift over ``path_length`` metres may move a relative pose.

    ``correction_margin + drift_per_m x path`` and
    ``correction_margin_deg + drift_angle_deg_per_m x path``.
    """
    path = max(float(path_length), 0.0)
    return (CORRECTION_MARGIN + cfg.drift_per_m * path,
            CORRECTION_MARGIN_DEG + DRIFT_ANGLE_DEG_PER_M * path)


def loop_candidates(poses: np.ndarray, path: np.ndarray, query: int, cfg: LoopClosureConfig,
                    exclude: set[int] | None = None, limit: int | None = None) -> list[int]:
    """Earlier keyframes worth verifying against keyframe ``query``.

    Args:
        poses: (N, 4, 4) current ``world_T_node`` estimates of the keyframes.
        path: (N,) path length travelled up to each keyframe (m), non-decreasing.
        query: the keyframe looking for a loop (usually the newest, ``N - 1``).
        cfg: the ``loop_closure`` section (``min_node_gap``, ``search_radius``,
            ``drift_per_m``, ``max_view_angle_deg``, ``drift_angle_deg_per_m``).
        exclude: node ids not to return (e.g. already tried).
        limit: at most this many (default: all).
    Returns:
        Candidate node ids, nearest (in position) first.
    """
    poses = np.asarray(poses, dtype=np.float64)
    path = np.asarray(path, dtype=np.float64)
    last = query - int(cfg.min_node_gap)
    if last < 0:
        return []
    exclude = exclude or set()
    earlier = np.arange(last + 1)
    travelled = path[query] - path[earlier]
    dist = np.linalg.norm(poses[earlier, :3, 3] - poses[query, :3, 3], axis=1)
    radius = cfg.search_radius + cfg.drift_per_m * travelled
    rel = np.einsum("nji,jk->nik", poses[earlier, :3, :3], poses[query, :3, :3])  # R_j^T R_i
    angle = se3.rotation_angle_deg(rel)
    max_angle = cfg.max_view_angle_deg + DRIFT_ANGLE_DEG_PER_M * travelled
    ok = (dist <= radius) & (angle <= max_angle)
    order = earlier[ok][np.argsort(dist[ok], kind="stable")]
    out = [int(j) for j in order if int(j) not in exclude]
    return out if limit is None else out[: int(limit)]


def rank_candidates(source, targets: dict, guesses: dict, allowances: dict, cfg: LoopClosureConfig,
                    voxel_size: float) -> list[tuple[int, float, float]]:
    """Order candidates by predicted overlap; keep at most ``max_candidates``.

    Args:
        source: the keyframe's :class:`~voxslam.loops.verification.NodeCloud`.
        targets: candidate id -> its NodeCloud.
        guesses: candidate id -> 4x4 ``j_T_i`` from the estimate.
        allowances: candidate id -> ``(m, deg)`` drift allowance.
        cfg: the ``loop_closure`` section.
        voxel_size: the keyframe clouds' voxel (m).
    Returns:
        ``(id, overlap within the coarse distance, overlap within the allowance)`` for the
        kept candidates, best first. Candidates whose allowance overlap is below
        ``min_fitness`` are dropped (they cannot pass verification).
    """
    fine = FINE_DISTANCE_FACTOR * voxel_size
    coarse = COARSE_DISTANCE_FACTOR * voxel_size
    scored = []
    for j, target in targets.items():
        gate = overlap_fraction(source, target, guesses[j], allowances[j][0] + fine)
        if gate < cfg.min_fitness:
            continue
        scored.append((j, overlap_fraction(source, target, guesses[j], coarse), gate))
    scored.sort(key=lambda x: (-x[1], -x[2]))
    return scored[:MAX_CANDIDATES]
