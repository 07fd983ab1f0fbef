"""Map metrics on point sets: Chamfer distances, precision/recall/F-score, percentiles.

Naming (the thesis swapped the two labels; these are the standard ones, e.g. Tanks and
Temples, Knapitsch et al. 2017):

- ``est_to_ref``: for every *estimated* point, the distance to the nearest reference point.
  Its mean is the **accuracy** error (are the mapped points where the truth is?), and the
  fraction below τ is the **precision**.
- ``ref_to_est``: for every *reference* point, the distance to the nearest estimated point.
  Its mean is the **completeness** error (is every part of the truth mapped?), and the
  fraction below τ is the **recall**.
- ``symmetric_sq``: the thesis's Chamfer formula,
  ``mean_a min_b ||a - b||^2 + mean_b min_a ||b - a||^2`` (m^2).

A point counts as within τ when its distance is strictly less than τ.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ...core.errors import MetricsError
from ._inputs import as_points

__all__ = [
    "PointIndex",
    "ChamferResult",
    "FScore",
    "nearest_distances",
    "chamfer",
    "fscore",
    "fscore_from_distances",
    "error_percentiles",
    "DEFAULT_PERCENTILES",
]

DEFAULT_PERCENTILES = (50, 90, 95, 99)


class PointIndex:
    """A nearest-neighbour index over a fixed (K, 3) point set (metres), built once.

    Pass it wherever a target or reference point set is taken (:func:`nearest_distances`,
    :func:`chamfer`, :func:`fscore`, ``evaluate_map``) to query the same points many times
    without rebuilding the tree, e.g. one reference against the final map and the
    odometry-alone map. The distances are those of a fresh tree: the nearest distance is
    unique even where two points tie for nearest.

    Raises:
        MetricsError: an empty or non-finite point set (named by ``name``).
    """

    def __init__(self, points, name: str = "target points") -> None:
        self.points = as_points(points, name)
        # unbalanced, uncompacted: about 2x faster to build on voxel-centre and surface-sample
        # clouds, with the same (exact) distances
        self._tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)

    def __len__(self) -> int:
        return len(self.points)

    def distances(self, query, name: str = "query points") -> np.ndarray:
        """(M,) distance (m) from each ``query`` point to its nearest indexed point."""
        q = as_points(query, name)
        dist, _ = self._tree.query(q, k=1, workers=-1)
        return np.asarray(dist, dtype=np.float64)


def _index(points, name: str) -> PointIndex:
    return points if isinstance(points, PointIndex) else PointIndex(points, name)


def nearest_distances(query, target) -> np.ndarray:
    """(M,) distance (m) from each ``query`` point to its nearest ``target`` point
    (``target``: (K, 3) points or a :class:`PointIndex`)."""
    return _index(target, "target points").distances(query)


@dataclass(frozen=True)
class ChamferResult:
    """Nearest-neighbour distances both ways (m) and their summaries.

    Attributes:
        est_to_ref: (M,) distance of each estimated point to the reference (accuracy errors).
        ref_to_est: (K,) distance of each reference point to the estimate (completeness errors).
        accuracy_m: ``mean(est_to_ref)``; completeness_m: ``mean(ref_to_est)``.
        symmetric_sq_m2: ``mean(est_to_ref**2) + mean(ref_to_est**2)`` (the thesis's formula).
    """

    est_to_ref: np.ndarray = field(repr=False)
    ref_to_est: np.ndarray = field(repr=False)
    accuracy_m: float
    completeness_m: float
    symmetric_sq_m2: float

    @property
    def est_to_ref_mean_m(self) -> float:
        return self.accuracy_m

    @property
    def ref_to_est_mean_m(self) -> float:
        return self.completeness_m


def chamfer(est_points, ref_points) -> ChamferResult:
    """Chamfer distances between an estimated (M, 3) and a reference (K, 3) point set
    (either may be given as a :class:`PointIndex`, reused instead of rebuilt).

    Raises:
        MetricsError: an empty or non-finite point set.
    """
    est = _index(est_points, "estimated points")
    ref = _index(ref_points, "reference points")
    e2r = ref.distances(est.points)
    r2e = est.distances(ref.points)
    return ChamferResult(
        est_to_ref=e2r,
        ref_to_est=r2e,
        accuracy_m=float(e2r.mean()),
        completeness_m=float(r2e.mean()),
        symmetric_sq_m2=float(np.mean(e2r**2) + np.mean(r2e**2)),
    )


@dataclass(frozen=True)
class FScore:
    """Precision, recall and F-score at one tolerance ``tau`` (m); values in [0, 1]."""

    tau: float
    precision: float
    recall: float
    fscore: float

    def as_dict(self) -> dict[str, float]:
        return {"precision": self.precision, "recall": self.recall, "fscore": self.fscore}


def _one_fscore(e2r: np.ndarray, r2e: np.ndarray, tau: float) -> FScore:
    if not (np.isfinite(tau) and tau > 0):
        raise MetricsError(f"F-score tolerance tau must be a positive distance in metres, got {tau}")
    p = float(np.mean(e2r < tau))
    r = float(np.mean(r2e < tau))
    f = 2.0 * p * r / (p + r) if p + r > 0 else 0.0
    return FScore(tau=float(tau), precision=p, recall=r, fscore=float(f))


def fscore_from_distances(est_to_ref, ref_to_est, tau):
    """F-score from precomputed nearest distances (see :func:`fscore`)."""
    e2r = np.asarray(est_to_ref, dtype=np.float64).reshape(-1)
    r2e = np.asarray(ref_to_est, dtype=np.float64).reshape(-1)
    if len(e2r) == 0 or len(r2e) == 0:
        raise MetricsError("F-score needs non-empty distance arrays in both directions")
    for name, d in (("est_to_ref", e2r), ("ref_to_est", r2e)):
        if np.isnan(d).any() or (d < 0).any():   # +inf is a miss (no neighbour within a search bound)
            bad = int(np.flatnonzero(np.isnan(d) | (d < 0))[0])
            raise MetricsError(f"{name}: distance {bad} is {d[bad]}; nearest-neighbour distances are metres >= 0 "
                               "(inf for none within a search bound)")
    if np.ndim(tau) == 0:
        return _one_fscore(e2r, r2e, float(tau))
    return {float(t): _one_fscore(e2r, r2e, float(t)) for t in tau}


def fscore(est_points, ref_points, tau):
    """Precision (est points within τ of the reference), recall (ref points within τ of the
    estimate) and their harmonic mean, at one τ (returns :class:`FScore`) or several τ
    (returns ``{tau: FScore}`` in the given order). τ in metres.
    """
    ch = chamfer(est_points, ref_points)
    return fscore_from_distances(ch.est_to_ref, ch.ref_to_est, tau)


def error_percentiles(distances, percentiles=DEFAULT_PERCENTILES) -> dict[float, float]:
    """``{p: value}`` percentiles (numpy's linear interpolation) of a distance array (m)."""
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    if len(d) == 0:
        raise MetricsError("cannot take percentiles of an empty distance array")
    if not np.isfinite(d).all():
        raise MetricsError("distance array holds NaN or infinite values")
    ps = [p.item() if isinstance(p, np.generic) else p for p in np.atleast_1d(percentiles).tolist()]
    if not all(0.0 <= float(p) <= 100.0 for p in ps):
        raise MetricsError(f"percentiles must be within [0, 100], got {percentiles}")
    values = np.percentile(d, [float(p) for p in ps])
    return {p: float(v) for p, v in zip(ps, values)}
