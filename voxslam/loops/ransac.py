"""Seeded RANSAC over feature correspondences: a global rigid registration that repeats itself.

The algorithm of Open3D's ``registration_ransac_based_on_feature_matching`` (point-to-point
estimation from 3 correspondences, the edge-length and distance checkers, the 0.999
confidence stop), computed with numpy's seeded generator. Open3D's version is not
reproducible even when seeded (its threads draw from one generator in the order they run,
isl-org/Open3D#7475), and a loop closure built on it gave different maps in two identical
runs. Here the same inputs and seed give the same transform, bit for bit.

1. **Correspondences**: each source feature's nearest target feature (Euclidean, FPFH's 33
   bins) and, with ``mutual``, only pairs that are each other's nearest (as Open3D, the
   one-way pairs are kept when fewer than 9 mutual ones exist).
2. **Hypotheses**, drawn :data:`BATCH` at a time: 3 distinct correspondences; rejected
   unless every edge between their source points and the matching target edge agree in
   length within ``edge_similarity`` (a rigid motion keeps lengths), then the rigid fit
   (:func:`voxslam.localization.icp.rigid_fits`) must bring each of the 3 within
   ``distance`` (m) of its partner.
3. **Score**: the fraction of all correspondences within ``distance`` after the motion
   (fitness), ties broken by the lower inlier RMSE; the first best hypothesis wins.
4. **Stop** after ``max_iterations`` hypotheses, or once ``log(1 - confidence) /
   log(1 - fitness^3)`` have been drawn (the number that finds an all-inlier sample with
   that confidence).
5. **Refit**: the best hypothesis refitted on all its inlier correspondences, kept when it
   scores at least as well.

Frames: source and target points each in their own frame; the result maps source points
onto target points (``target ~ T @ source``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..localization.icp import rigid_fit, rigid_fits

__all__ = ["RansacOutcome", "feature_correspondences", "ransac_registration", "BATCH"]

BATCH = 256            #: hypotheses drawn and scored together
SAMPLE_SIZE = 3        #: correspondences per hypothesis (a rigid motion's minimum)
MIN_MUTUAL = 3 * SAMPLE_SIZE   #: fewer mutual pairs than this: the one-way pairs are used


@dataclass(frozen=True)
class RansacOutcome:
    """Result of :func:`ransac_registration`.

    Attributes:
        transformation: 4x4 float64 ``T`` (target ~ T @ source).
        fitness: fraction of the correspondences within the distance at ``T``.
        inlier_rmse: RMS distance of those inlier correspondences (m).
        inliers: number of inlier correspondences.
        correspondences: number of feature correspondences the hypotheses were drawn from.
        iterations: hypotheses drawn.
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    inliers: int
    correspondences: int
    iterations: int


def feature_correspondences(source_features: np.ndarray, target_features: np.ndarray,
                            mutual: bool = True) -> np.ndarray:
    """(K, 2) index pairs ``(source, target)`` of nearest features (rows are features).

    With ``mutual``, only mutual nearest neighbours, unless fewer than :data:`MIN_MUTUAL`
    are; the pairs are in source order.
    """
    src = np.ascontiguousarray(source_features, dtype=np.float64)
    tgt = np.ascontiguousarray(target_features, dtype=np.float64)
    if len(src) == 0 or len(tgt) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    _, forward = cKDTree(tgt).query(src, k=1)
    pairs = np.column_stack([np.arange(len(src)), forward]).astype(np.int64)
    if mutual:
        _, backward = cKDTree(src).query(tgt, k=1)
        keep = backward[forward] == np.arange(len(src))
        if np.count_nonzero(keep) >= MIN_MUTUAL:
            pairs = pairs[keep]
    return pairs


def _score(transforms: np.ndarray, p: np.ndarray, q: np.ndarray, max_d2: float):
    """Fitness, inlier RMSE and inlier count of each (B, 4, 4) transform on pairs ``p -> q``."""
    moved = np.einsum("bij,nj->bni", transforms[:, :3, :3], p) + transforms[:, None, :3, 3]
    d2 = np.sum((moved - q[None]) ** 2, axis=2)
    inl = d2 < max_d2
    n = inl.sum(axis=1)
    err = np.where(inl, d2, 0.0).sum(axis=1)
    rmse = np.sqrt(np.divide(err, n, out=np.zeros(len(n)), where=n > 0))
    return n / len(p), rmse, n


def _required_iterations(fitness: float, confidence: float, max_iterations: int) -> float:
    if fitness <= 0.0:
        return float(max_iterations)
    inlier_sample = fitness ** SAMPLE_SIZE
    if inlier_sample >= 1.0:
        return 1.0
    return min(float(max_iterations), np.log(1.0 - confidence) / np.log(1.0 - inlier_sample))


def ransac_registration(source_points: np.ndarray, target_points: np.ndarray, pairs: np.ndarray,
                        distance: float, *, seed: int, max_iterations: int = 20000,
                        confidence: float = 0.999, edge_similarity: float = 0.9) -> RansacOutcome | None:
    """Rigid ``T`` from (K, 2) correspondences ``pairs`` between (N, 3) ``source_points``
    and (M, 3) ``target_points`` (see the module for the steps).

    Args:
        distance: inlier distance (m) of the distance checker and the score.
        seed: seed of the hypotheses' generator; the same seed gives the same result.
        max_iterations, confidence: the stopping rule.
        edge_similarity: edge-length checker ratio (0..1).
    Returns:
        The best :class:`RansacOutcome`, or ``None`` when fewer than 3 correspondences
        exist or no hypothesis passed the checkers.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) < SAMPLE_SIZE:
        return None
    p = np.ascontiguousarray(source_points, dtype=np.float64)[pairs[:, 0]]
    q = np.ascontiguousarray(target_points, dtype=np.float64)[pairs[:, 1]]
    max_d2 = float(distance) ** 2
    rng = np.random.default_rng(int(seed))
    edges = [(0, 1), (0, 2), (1, 2)]
    best: tuple[float, float, int, np.ndarray] | None = None
    drawn, required = 0, float(max_iterations)
    while drawn < required:
        count = int(min(BATCH, max_iterations - drawn))
        sample = rng.integers(0, len(pairs), size=(count, SAMPLE_SIZE))
        drawn += count
        ok = (sample[:, 0] != sample[:, 1]) & (sample[:, 0] != sample[:, 2]) & (sample[:, 1] != sample[:, 2])
        ps, qs = p[sample], q[sample]
        for a, b in edges:
            ls = np.linalg.norm(ps[:, a] - ps[:, b], axis=1)
            lt = np.linalg.norm(qs[:, a] - qs[:, b], axis=1)
            ok &= (ls >= lt * edge_similarity) & (lt >= ls * edge_similarity)
        if not ok.any():
            continue
        transforms = rigid_fits(ps[ok], qs[ok])
        moved = np.einsum("bij,bnj->bni", transforms[:, :3, :3], ps[ok]) + transforms[:, None, :3, 3]
        close = np.all(np.sum((moved - qs[ok]) ** 2, axis=2) < max_d2, axis=1)
        if not close.any():
            continue
        transforms = transforms[close]
        fitness, rmse, n = _score(transforms, p, q, max_d2)
        order = np.lexsort((np.arange(len(fitness)), rmse, -fitness))[0]   # best fitness, then rmse, then first
        candidate = (float(fitness[order]), float(rmse[order]), int(n[order]), transforms[order])
        if best is None or _better(candidate, best):
            best = candidate
            required = _required_iterations(best[0], confidence, max_iterations)
    if best is None:
        return None
    inl = np.sum((p @ best[3][:3, :3].T + best[3][:3, 3] - q) ** 2, axis=1) < max_d2
    refit = rigid_fit(p[inl], q[inl])
    fitness, rmse, n = _score(refit[None], p, q, max_d2)
    candidate = (float(fitness[0]), float(rmse[0]), int(n[0]), refit)
    if not _better(best, candidate):
        best = candidate
    return RansacOutcome(best[3].copy(), best[0], best[1], best[2], len(pairs), drawn)


def _better(a, b) -> bool:
    """Open3D's ``IsBetterRANSACThan``: higher fitness, or equal fitness and lower RMSE."""
    return a[0] > b[0] or (a[0] == b[0] and a[1] < b[1])
