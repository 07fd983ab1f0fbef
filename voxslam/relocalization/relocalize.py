"""A global fix: where in the saved map is this frame, with no initial guess?

:func:`find_fix` for one frame:

1. **Candidates**: the keyframes the frame's bag of words resembles most
   (:meth:`~voxslam.relocalization.place.PlaceIndex.rank`).
2. **Registration** to each candidate's cloud without a guess (FPFH + seeded RANSAC, then
   point-to-plane ICP: :func:`voxslam.loops.verification.global_registration`,
   :func:`~voxslam.loops.verification.refine_icp`), giving ``map_T_sensor = map_T_keyframe @
   keyframe_T_sensor``; then the odometry's own registration to the tracking map from there
   (:meth:`voxslam.localization.odometry.LocalMapOdometry.register`).
3. **Verification** against the whole tracking map (not only the keyframe it came from):
   - ``fitness``: the fraction of the frame's cells with a map cell within
     :data:`FIX_DISTANCE_FACTOR` x the cell, at least ``min_fitness`` (the verification
     threshold);
   - ``rmse`` of those matches at most :data:`FIX_MAX_RMSE_FACTOR` x that distance;
   - ``conditioning`` (smallest eigenvalue of the mean ``n n^T`` of the matched map normals)
     at least :data:`FIX_MIN_CONDITIONING`: a bare wall fits anywhere along itself;
   - ``violation`` (:mod:`.visibility`): at most :data:`FIX_MAX_VIOLATION` of the map cells
     the frame could see lie in front of what it measured (from a wrong place the camera
     would have seen through map surfaces; on 7-Scenes right fixes gave <= 0.03 and wrong
     ones that explained 60-75 % of the frame 0.2-0.4);
   - **unique**: no other hypothesis (that passes the free-space test) farther than :data:`DISTINCT_M` /
     :data:`DISTINCT_DEG` from the best reaches :data:`AMBIGUITY_RATIO` x its fitness (two
     similar rooms: wait for a frame that tells them apart).

A false fix costs more than a late one (every later pose is wrong until tracking fails), so
every test must pass; a frame without a fix keeps the search going on the next frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..core.frame import Frame
from ..core.numbers import beside
from ..localization.odometry.localizer import MIN_POINTS
from ..localization.registration import pose_distance
from ..loops.verification import (COARSE_DISTANCE_FACTOR, FINE_DISTANCE_FACTOR, conditioning, global_registration,
                                  refine_icp)
from .place import CANDIDATES, PlaceIndex
from .visibility import RangeImage

__all__ = ["Fix", "Hypothesis", "find_fix", "decide", "check_tracked", "verify_pose", "frame_rays", "FIX_MIN_FITNESS",
           "FIX_MAX_VIOLATION"]

FIX_MIN_FITNESS = 0.6         #: verification threshold: fraction of the frame's cells explained by the map
FIX_DISTANCE_FACTOR = 1.5     #: a frame cell is explained by a map cell within factor x the odometry cell
FIX_MAX_RMSE_FACTOR = 0.6     #: ... with an RMSE of at most factor x that distance (random pairs: ~0.77)
FIX_MIN_CONDITIONING = 0.02   #: smallest eigenvalue of the matched normals' mean n n^T (1/3 = isotropic)
FIX_MAX_VIOLATION = 0.08      #: fraction of the visible map cells in front of the frame's surfaces
AMBIGUITY_RATIO = 0.9         #: a distinct hypothesis with this fraction of the best fitness: ambiguous
DISTINCT_M = 0.3              #: hypotheses farther apart than this (m) ...
DISTINCT_DEG = 15.0           #: ... or than this (deg) are distinct places


@dataclass
class Hypothesis:
    """One candidate keyframe's registered pose.

    Attributes:
        keyframe: index of the candidate in the package.
        similarity: its bag-of-words similarity with the frame (cosine of the two idf-weighted
            word histograms, in [0, 1]; 1 = the same words in the same proportions).
        pose: 4x4 ``map_T_sensor`` (``None`` when the registration failed).
        fitness, rmse, conditioning, violation: the verification's measures (see the module
            docstring): fraction of the frame's cells explained, RMSE of their matches (m),
            smallest eigenvalue of the matched normals' mean ``n n^T`` (0..1/3), fraction of the
            visible map cells in front of the frame's surfaces.
    """

    keyframe: int
    similarity: float
    pose: np.ndarray | None = None
    fitness: float = 0.0
    rmse: float = float("nan")
    conditioning: float = 0.0
    violation: float = 1.0


@dataclass
class Fix:
    """Outcome of :func:`find_fix`.

    Attributes:
        accepted: every test passed; ``pose`` is then the frame's ``map_T_sensor``.
        pose: the best hypothesis's pose (``None`` if none registered).
        fitness, rmse, conditioning, violation: its verification measures (as
            :class:`Hypothesis`; ``rmse`` in m).
        keyframe: the package keyframe it came from (-1 if none).
        reason: why it was rejected (empty when accepted).
        hypotheses: every candidate tried, best ranked first (for display).
        time_s: seconds the search took.
    """

    accepted: bool
    pose: np.ndarray | None = None
    fitness: float = 0.0
    rmse: float = float("nan")
    conditioning: float = 0.0
    violation: float = 1.0
    keyframe: int = -1
    reason: str = ""
    hypotheses: list[Hypothesis] = field(default_factory=list)
    time_s: float = 0.0


def frame_rays(frame: Frame, odometry) -> RangeImage:
    """The free-space test's :class:`RangeImage` of ``frame`` for ``odometry``'s tracking map
    (its margin in that map's cells), as :func:`verify_pose` takes it."""
    return RangeImage(frame.points, odometry.local_map.voxel_size)


def verify_pose(odometry, points: np.ndarray, pose: np.ndarray,
                rays: RangeImage | None = None) -> tuple[float, float, float, float]:
    """``(fitness, rmse m, conditioning, violation)`` of the frame cells ``points`` (sensor
    frame) at ``pose`` (``map_T_sensor``) against ``odometry``'s tracking map (its
    ``local_map``); ``violation`` needs the frame's ``rays`` (:class:`RangeImage`, else 0)."""
    local_map = odometry.local_map
    distance = FIX_DISTANCE_FACTOR * local_map.voxel_size
    if len(points) == 0 or len(local_map) == 0:
        return 0.0, float("nan"), 0.0, 1.0
    world = points @ pose[:3, :3].T + pose[:3, 3]
    idx, dist = local_map.nearest(world, distance)
    matched = idx >= 0
    if not matched.any():
        return 0.0, float("nan"), 0.0, 1.0
    fitness = float(np.count_nonzero(matched) / len(points))
    rmse = float(np.sqrt(np.mean(dist[matched] ** 2)))
    violation = 0.0 if rays is None else rays.violation(local_map.points_view, pose, odometry.max_range)[0]
    return fitness, rmse, conditioning(local_map.normals_view[idx[matched]]), violation


def check_tracked(frame: Frame, odometry, pose: np.ndarray, *, min_fitness: float = FIX_MIN_FITNESS,
                  max_violation: float = FIX_MAX_VIOLATION, cells: np.ndarray | None = None) -> str:
    """Why the tracked ``pose`` (``map_T_sensor``) of ``frame`` fails the fix's fitness, RMSE
    and free-space tests against the tracking map (empty: it passes). A new fix is confirmed
    this way on the frames after it (:class:`~voxslam.relocalization.MapLocalizer`): a wrong
    place that happened to explain one frame rarely explains the next ones too. ``cells``:
    the frame's cells when the caller has them (``odometry.preprocess(frame)[0]``, which
    the odometry's step leaves in ``details["cells"]``)."""
    points = odometry.preprocess(frame)[0] if cells is None else cells
    fitness, rmse, _, violation = verify_pose(odometry, points, pose, frame_rays(frame, odometry))
    # not the conditioning test: tracking holds weak axes by its prior; one pose, no rivals to be unique among
    probe = Hypothesis(-1, 0.0, pose, fitness, rmse, FIX_MIN_CONDITIONING, violation)
    return _rejection(probe, [], min_fitness, max_violation, odometry.local_map.voxel_size)


def find_fix(frame: Frame, odometry, index: PlaceIndex, *, min_fitness: float = FIX_MIN_FITNESS,
             max_violation: float = FIX_MAX_VIOLATION, candidates: int = CANDIDATES, seed: int = 0) -> Fix:
    """Search the map for ``frame`` (see the module docstring).

    Args:
        frame: the frame (sensor-frame points, optional colours).
        odometry: a frozen :class:`~voxslam.localization.odometry.LocalMapOdometry` holding
            the tracking map (its :meth:`preprocess` and :meth:`register` are used).
        index: the map's :class:`~voxslam.relocalization.place.PlaceIndex`.
        min_fitness: the verification threshold (fraction of the frame's cells explained).
        max_violation: the free-space threshold (fraction of the visible map cells in front of
            the frame's surfaces).
        candidates: keyframes to register at most.
        seed: seed of the RANSAC stages (with the keyframe: a fix repeats itself).
    Returns:
        The :class:`Fix` (``accepted`` or not, with every hypothesis tried and ``time_s``).
    """
    t0 = time.perf_counter()
    voxel = index.voxel_size
    points, intensities = odometry.preprocess(frame)
    if len(points) < MIN_POINTS:   # a covered sensor, an empty frame: nothing to search with
        return Fix(False, reason=f"{len(points)} points after preprocessing (need {MIN_POINTS})",
                   time_s=time.perf_counter() - t0)
    query = index.cloud(points, frame.index)   # the frame's cells, as the keyframes' clouds are
    rays = frame_rays(frame, odometry)
    hypotheses = []
    for k, similarity in index.rank(query, candidates):
        h = Hypothesis(k, similarity)
        hypotheses.append(h)
        guess = global_registration(query, index.nodes[k], voxel, seed=int(seed) + k)
        if guess is None:
            continue
        local = refine_icp(query, index.nodes[k], guess, COARSE_DISTANCE_FACTOR * voxel, FINE_DISTANCE_FACTOR * voxel)
        if local is None:
            continue
        reg = odometry.register(points, index.poses[k] @ local, intensities)
        if not reg.valid or not np.isfinite(reg.transformation).all():
            continue
        h.pose = reg.transformation
        h.fitness, h.rmse, h.conditioning, h.violation = verify_pose(odometry, points, h.pose, rays)
    fix = decide(hypotheses, odometry.local_map.voxel_size, min_fitness=min_fitness, max_violation=max_violation)
    fix.time_s = time.perf_counter() - t0
    return fix


def decide(hypotheses: list[Hypothesis], cell: float, *, min_fitness: float = FIX_MIN_FITNESS,
           max_violation: float = FIX_MAX_VIOLATION) -> Fix:
    """The verification of :func:`find_fix` over its registered ``hypotheses`` (``cell``: the
    tracking map's cell, m): the best hypothesis that does not see through the map (the best
    of all when none passes), accepted when every test of the module docstring passes with
    these thresholds. Pure: the notebook re-decides stored hypotheses with other thresholds."""
    fix = Fix(False, hypotheses=list(hypotheses))
    registered = [h for h in hypotheses if h.pose is not None]
    if not registered:
        fix.reason = f"no candidate registered ({len(hypotheses)} tried)"
        return fix
    # a hypothesis that sees through the map is no explanation: the best of the others
    plausible = [h for h in registered if h.violation <= max_violation] or registered
    best = max(plausible, key=lambda h: (h.fitness, -h.keyframe))
    fix.pose, fix.fitness, fix.rmse = best.pose.copy(), best.fitness, best.rmse
    fix.conditioning, fix.violation, fix.keyframe = best.conditioning, best.violation, best.keyframe
    fix.reason = _rejection(best, plausible, min_fitness, max_violation, cell)
    fix.accepted = not fix.reason
    return fix


def _rejection(best: Hypothesis, rivals: list[Hypothesis], min_fitness: float, max_violation: float,
               cell: float) -> str:
    reasons = []
    if not best.fitness >= min_fitness:
        reasons.append(f"fitness {beside(best.fitness, min_fitness)} < {min_fitness:.2f}")
    max_rmse = FIX_MAX_RMSE_FACTOR * FIX_DISTANCE_FACTOR * cell
    if not best.rmse <= max_rmse:
        reasons.append(f"rmse {best.rmse:.4f} m > {max_rmse:.4f}")
    if not best.conditioning >= FIX_MIN_CONDITIONING:
        reasons.append(f"conditioning {beside(best.conditioning, FIX_MIN_CONDITIONING, 3)} < {FIX_MIN_CONDITIONING}")
    if not best.violation <= max_violation:
        reasons.append(f"free space violated: {beside(best.violation, max_violation)} of the visible map in front of "
                       f"the frame (> {max_violation})")
    for h in rivals:
        if h is best or h.fitness < AMBIGUITY_RATIO * best.fitness:
            continue
        d, a = pose_distance(best.pose, h.pose)
        if d > DISTINCT_M or a > DISTINCT_DEG:
            reasons.append(f"ambiguous: keyframe {h.keyframe} explains {h.fitness:.2f} at {d:.2f} m / {a:.0f} deg "
                           "from the best")
            break
    return "; ".join(reasons)
