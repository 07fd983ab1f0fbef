"""Loop verification: is keyframe ``i`` really seeing the place of keyframe ``j``, and where from?

A candidate pair comes with a *guess* of the relative pose ``j_T_i`` from the current
trajectory estimate and an *allowance*: how far the drift accumulated between the two
keyframes may have moved that guess (translation m, rotation deg). Verification:

1. **Predicted overlap** (cheap gate): with the guess, the fraction of ``i``'s points that
   lie within ``allowance + fine distance`` of ``j``'s cloud. Views that cannot overlap are
   dropped before any registration.
2. **ICP from the guess**: point-to-plane (:func:`voxslam.localization.registration.register`), first at
   the coarse correspondence distance, then at the fine one, each run to convergence
   (relative criteria :data:`LOOP_ICP_RELATIVE_CRITERIA`, at most :data:`LOOP_ICP`'s iterations).
3. **Coarse global registration** (FPFH features + RANSAC, seeded and reproducible,
   :mod:`.ransac`, on 2x coarser copies of the clouds) when ICP from the guess
   fails and the allowance exceeds the ICP basin (the coarse correspondence distance or
   :data:`ICP_BASIN_ANGLE_DEG`), or always (``coarse = "always"``); its result is refined by
   the same two ICP passes and the better passing result (by fitness) is kept.
4. **Acceptance**, all of:
   - fitness (fraction of ``i``'s points with a partner within the fine distance) >=
     ``min_fitness`` and the reverse overlap (fraction of ``j``'s points explained) >=
     ``min_overlap``: the views share enough surface;
   - inlier RMSE <= :data:`MAX_RMSE_FACTOR` x the fine distance (random pairs within a
     distance ``d`` have an RMSE near ``0.77 d``; aligned views ``0.35..0.55 d`` depending on
     the sensor noise);
   - conditioning >= :data:`MIN_CONDITIONING`: the smallest eigenvalue of the mean
     ``n n^T`` of the matched target normals (1/3 for three orthogonal planes seen
     equally, ~0 for a single plane or a corridor, which cannot fix a translation);
   - the correction ``inv(guess) @ result`` within the allowance: a loop that claims more
     drift than the odometry can have produced is a false match of similar-looking places.

A false loop is worse than a missed one: every test must pass, and the pose graph's line
process (:mod:`.graph`) is a second, independent layer.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from ..core import se3
from ..core.numbers import beside
from ..core.config import IcpConfig, LoopClosureConfig
from ..localization.odometry.local_map import voxel_centroids
from ..localization.preprocess import finite_points, range_filter
from ..localization.registration import pose_distance, register
from .graph import information_matrix
from .ransac import feature_correspondences, ransac_registration

__all__ = ["NodeCloud", "LoopCheck", "make_node_cloud", "verify_loop", "overlap_fraction", "conditioning",
           "refine_icp", "global_registration"]

_reg = o3d.pipelines.registration

#: Fixed settings of loop verification (formerly ``loop_closure.*`` config keys, with the
#: values of the shipped configs). Distances are factors of the keyframe clouds' voxel
#: (``map.voxel_size``).
COARSE_DISTANCE_FACTOR = 4.0     #: coarse ICP correspondence distance = factor x voxel (the ICP basin)
FINE_DISTANCE_FACTOR = 1.5       #: fine ICP / fitness / information distance = factor x voxel
ICP_BASIN_ANGLE_DEG = 10.0       #: ICP from the guess is trusted for rotation errors up to this (deg)
FPFH_RADIUS_FACTOR = 5.0         #: FPFH feature radius = factor x voxel
RANSAC_MAX_ITERATIONS = 20000    #: RANSAC hypotheses at most (stops earlier at RANSAC_CONFIDENCE)
RANSAC_CONFIDENCE = 0.999        #: RANSAC stops once an all-inlier sample is found with this confidence
RANSAC_EDGE_SIMILARITY = 0.9     #: RANSAC edge-length checker: sampled edges agree in length within 10 %
MAX_RMSE_FACTOR = 0.6            #: accept: inlier RMSE <= factor x the fine distance (random pairs: ~0.77)
MIN_CONDITIONING = 0.02          #: accept: smallest eigenvalue of the mean n n^T of the matched normals (1/3 = isotropic)

#: The keyframe clouds' preprocessing: the values the loop closure read from the thesis's
#: ``preprocess`` section before it had its own (they are the thesis's per-frame values).
#: Range crop: none (``NODE_MAX_RANGE`` 0 = no far limit), as before; the odometry crops its
#: frames at ``sensor.max_range`` (5 m). Making the keyframe clouds follow ``sensor`` would
#: change which loops are found and accepted -- left for a later, behaviour-changing change.
NODE_MIN_RANGE = 0.0
NODE_MAX_RANGE = 0.0
NODE_OUTLIER_NB_NEIGHBORS = 20   #: statistical outlier filter: neighbours
NODE_OUTLIER_STD_RATIO = 2.0     #: ... and std-dev multiplier
NODE_NORMAL_RADIUS_FACTOR = 15.0  #: normals within factor x voxel ...
NODE_NORMAL_MAX_NN = 30          #: ... and at most this many neighbours

#: The loop registrations' ICP: point-to-plane, at most 50 iterations (its relative criteria
#: are replaced by :data:`LOOP_ICP_RELATIVE_CRITERIA`).
LOOP_ICP = IcpConfig(method="point_to_plane", max_iterations=50)


class NodeCloud:
    """A keyframe's downsampled cloud in its own sensor frame, with normals and cached search
    structures (KD-tree; FPFH features on a 2x coarser copy, computed on first use).

    Attributes:
        points: (N, 3) float64 sensor-frame points (m).
        normals: (N, 3) float64 unit normals (sensor frame), oriented towards the sensor.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, cloud: o3d.geometry.PointCloud | None = None):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.normals = np.ascontiguousarray(normals, dtype=np.float64)
        if cloud is None:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
            cloud.normals = o3d.utility.Vector3dVector(self.normals)
        self._cloud = cloud
        self._tree: cKDTree | None = None
        self._features = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def features(self, voxel_size: float, radius: float):
        """``(coarse cloud, FPFH features)`` for global registration: the cloud downsampled at
        ``2 x voxel_size`` (normals kept from the nearest fine point), FPFH at ``radius`` (m).
        Computed once (~4x fewer points than the node cloud: RANSAC only needs a coarse
        pose, ICP on the full cloud refines it)."""
        if self._features is None:
            coarse_pts, _ = voxel_centroids(self.points, 2.0 * float(voxel_size))
            _, nearest = self.tree.query(coarse_pts, k=1)
            coarse = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(coarse_pts))
            coarse.normals = o3d.utility.Vector3dVector(self.normals[nearest])
            fpfh = _reg.compute_fpfh_feature(coarse, o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius),
                                                                                          max_nn=100))
            self._features = (coarse, fpfh)
        return self._features

    def __repr__(self) -> str:
        return f"NodeCloud({len(self)} points)"


def make_node_cloud(points: np.ndarray, voxel_size: float, max_points: int | None = None,
                    seed: int = 0) -> NodeCloud:
    """A keyframe's :class:`NodeCloud` from raw sensor-frame points, kept in the sensor frame.

    The thesis's preprocessing chain at ``voxel_size`` (this module's ``NODE_*`` constants):
    non-finite points and the range crop (none) dropped, voxel centroids (one fused pass, :func:`voxslam.localization.odometry.local_map.voxel_centroids`,
    cells ``floor(p / voxel_size)``), a seeded random thinning to at most ``max_points``
    (bounds the cost of every later registration whatever the sensor's resolution),
    statistical outlier removal, normals at ``voxel_size x NODE_NORMAL_RADIUS_FACTOR`` (at
    most ``NODE_NORMAL_MAX_NN`` neighbours) oriented towards the sensor.
    """
    pts = finite_points(points)
    if len(pts):
        pts, _ = voxel_centroids(pts, float(voxel_size), NODE_MIN_RANGE, NODE_MAX_RANGE)
    else:
        pts = range_filter(pts, NODE_MIN_RANGE, NODE_MAX_RANGE)
    if max_points is not None and len(pts) > max_points:
        keep = np.random.default_rng(seed).choice(len(pts), size=int(max_points), replace=False)
        pts = pts[np.sort(keep)]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts, dtype=np.float64)))
    if len(cloud.points) > NODE_OUTLIER_NB_NEIGHBORS:
        cloud, _ = cloud.remove_statistical_outlier(NODE_OUTLIER_NB_NEIGHBORS, NODE_OUTLIER_STD_RATIO)
    if len(cloud.points):
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
            radius=float(voxel_size) * NODE_NORMAL_RADIUS_FACTOR, max_nn=NODE_NORMAL_MAX_NN))
        cloud.orient_normals_towards_camera_location(np.zeros(3))
    normals = np.asarray(cloud.normals) if cloud.has_normals() else np.zeros((0, 3))
    return NodeCloud(np.asarray(cloud.points), normals, cloud)


@dataclass
class LoopCheck:
    """Verdict of :func:`verify_loop` for the pair (source ``i``, target ``j``).

    Attributes:
        accepted: every acceptance test passed.
        transformation: 4x4 registered ``j_T_i`` (the guess when no registration ran).
        guess: 4x4 ``j_T_i`` from the trajectory estimate.
        fitness: fraction of source points with a target partner within the fine distance.
        overlap: fraction of target points with a source partner within the fine distance.
        rmse: inlier RMSE at the fine distance (m).
        conditioning: smallest eigenvalue of the mean matched-normal scatter (0..1/3).
        correction: ``(m, deg)`` of ``inv(guess) @ transformation``.
        allowance: ``(m, deg)`` the correction had to stay within.
        predicted_overlap: the gate's overlap fraction at the guess.
        method: ``"icp"`` (from the guess), ``"fpfh_ransac+icp"`` or ``"none"`` (gated out).
        reason: why it was rejected (empty when accepted).
        information: 6x6 information matrix of the registered pose (zeros if not computed).
    """

    accepted: bool
    transformation: np.ndarray
    guess: np.ndarray
    fitness: float = 0.0
    overlap: float = 0.0
    rmse: float = float("nan")
    conditioning: float = 0.0
    correction: tuple[float, float] = (float("nan"), float("nan"))
    allowance: tuple[float, float] = (0.0, 0.0)
    predicted_overlap: float = 0.0
    method: str = "none"
    reason: str = ""
    information: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))


def overlap_fraction(source: NodeCloud, target: NodeCloud, target_T_source: np.ndarray, distance: float) -> float:
    """Fraction of ``source`` points that, moved by ``target_T_source``, lie within
    ``distance`` (m) of a ``target`` point."""
    if len(source) == 0 or len(target) == 0:
        return 0.0
    moved = se3.transform_points(target_T_source, source.points)
    d, _ = target.tree.query(moved, k=1, distance_upper_bound=float(distance))
    return float(np.count_nonzero(np.isfinite(d)) / len(source))


def _match(source: NodeCloud, target: NodeCloud, target_T_source: np.ndarray, distance: float):
    moved = se3.transform_points(target_T_source, source.points)
    d, idx = target.tree.query(moved, k=1, distance_upper_bound=float(distance))
    ok = np.isfinite(d)
    return d[ok], idx[ok]


def conditioning(normals: np.ndarray) -> float:
    """Smallest eigenvalue of the mean ``n n^T`` of unit normals: how well point-to-plane
    residuals on these normals fix a translation (1/3 isotropic, 0 for a single plane)."""
    n = np.asarray(normals, dtype=np.float64)
    if len(n) < 3:
        return 0.0
    scatter = n.T @ n / len(n)
    return float(max(np.linalg.eigvalsh(scatter)[0], 0.0))


#: Loop registrations run to convergence: a loop is registered once, its accuracy matters
#: more than its cost (the odometry's relative criteria, e.g. the thesis's 1e-3, stop ICP
#: centimetres short of the minimum).
LOOP_ICP_RELATIVE_CRITERIA = 1e-6


def refine_icp(source: NodeCloud, target: NodeCloud, init: np.ndarray, coarse: float,
               fine: float) -> np.ndarray | None:
    """``target_T_source`` by point-to-plane ICP from ``init`` (4x4), run to convergence at
    the ``coarse`` then the ``fine`` correspondence distance (m); ``None`` if it fails."""
    icp_cfg = dataclasses.replace(LOOP_ICP, relative_fitness=LOOP_ICP_RELATIVE_CRITERIA,
                                  relative_rmse=LOOP_ICP_RELATIVE_CRITERIA)
    res = register(source._cloud, target._cloud, init, coarse, icp_cfg)
    if not res.valid:
        return None
    res = register(source._cloud, target._cloud, res.transformation, fine, icp_cfg)
    return res.transformation if res.valid else None


def global_registration(source: NodeCloud, target: NodeCloud, voxel: float, seed: int) -> np.ndarray | None:
    """``target_T_source`` without a guess: FPFH features on 2x coarser copies of the clouds
    (:meth:`NodeCloud.features`), mutual feature correspondences and the seeded RANSAC of
    :mod:`.ransac`; ``None`` when the clouds are too small or no hypothesis holds."""
    radius = FPFH_RADIUS_FACTOR * voxel
    dist = FINE_DISTANCE_FACTOR * 2.0 * voxel          # the features' cloud is 2x coarser
    src, src_f = source.features(voxel, radius)
    tgt, tgt_f = target.features(voxel, radius)
    if len(src.points) < 10 or len(tgt.points) < 10:
        return None
    pairs = feature_correspondences(np.asarray(src_f.data).T, np.asarray(tgt_f.data).T, mutual=True)
    result = ransac_registration(np.asarray(src.points), np.asarray(tgt.points), pairs, dist, seed=seed,
                                 max_iterations=RANSAC_MAX_ITERATIONS, confidence=RANSAC_CONFIDENCE,
                                 edge_similarity=RANSAC_EDGE_SIMILARITY)
    if result is None or result.inliers < 3 or not np.isfinite(result.transformation).all():
        return None
    return result.transformation


def _evaluate(source: NodeCloud, target: NodeCloud, transformation: np.ndarray, guess: np.ndarray,
              allowance: tuple[float, float], voxel: float, cfg: LoopClosureConfig) -> dict:
    fine = FINE_DISTANCE_FACTOR * voxel
    d, idx = _match(source, target, transformation, fine)
    fitness = len(d) / max(len(source), 1)
    overlap = overlap_fraction(target, source, se3.inverse(transformation), fine)
    rmse = float(np.sqrt(np.mean(d ** 2))) if len(d) else float("nan")
    cond = conditioning(target.normals[idx]) if len(idx) else 0.0
    correction = pose_distance(guess, transformation)
    reasons = []
    if not fitness >= cfg.min_fitness:
        reasons.append(f"fitness {beside(fitness, cfg.min_fitness)} < {cfg.min_fitness}")
    if not overlap >= cfg.min_overlap:
        reasons.append(f"overlap {beside(overlap, cfg.min_overlap)} < {cfg.min_overlap}")
    max_rmse = MAX_RMSE_FACTOR * fine
    if not rmse <= max_rmse:
        reasons.append(f"rmse {rmse:.4f} m > {max_rmse:.4f}")
    if not cond >= MIN_CONDITIONING:
        reasons.append(f"conditioning {beside(cond, MIN_CONDITIONING, 3)} < {MIN_CONDITIONING}")
    if not correction[0] <= allowance[0]:
        reasons.append(f"correction {correction[0]:.3f} m > allowed {allowance[0]:.3f}")
    if not correction[1] <= allowance[1]:
        reasons.append(f"correction {correction[1]:.2f} deg > allowed {allowance[1]:.2f}")
    return {"fitness": float(fitness), "overlap": float(overlap), "rmse": rmse, "conditioning": cond,
            "correction": correction, "reason": "; ".join(reasons)}


def verify_loop(source: NodeCloud, target: NodeCloud, guess: np.ndarray, allowance: tuple[float, float],
                cfg: LoopClosureConfig, voxel_size: float, *, seed: int = 0) -> LoopCheck:
    """Verify a loop candidate (see the module docstring for the tests).

    Args:
        source: keyframe ``i``'s cloud (the newer one), sensor frame.
        target: keyframe ``j``'s cloud, sensor frame.
        guess: 4x4 ``j_T_i`` from the current estimate (``inv(P_j) @ P_i``).
        allowance: ``(m, deg)``: the largest correction of the guess the drift can explain.
        cfg: the ``loop_closure`` config section.
        voxel_size: the clouds' voxel size (m); correspondence distances scale with it.
        seed: seed of the RANSAC stage.
    Returns:
        A :class:`LoopCheck` (``accepted`` and the registered ``j_T_i`` with its information).
    """
    guess = np.asarray(guess, dtype=np.float64)
    coarse_d = COARSE_DISTANCE_FACTOR * voxel_size
    fine_d = FINE_DISTANCE_FACTOR * voxel_size
    check = LoopCheck(False, guess.copy(), guess.copy(), allowance=(float(allowance[0]), float(allowance[1])))
    gate_d = allowance[0] + fine_d
    check.predicted_overlap = overlap_fraction(source, target, guess, gate_d)
    if check.predicted_overlap < cfg.min_fitness:
        check.reason = f"no predicted overlap ({check.predicted_overlap:.2f} within {gate_d:.2f} m at the guess)"
        return check

    tried: list[tuple[str, np.ndarray, dict]] = []
    t = refine_icp(source, target, guess, coarse_d, fine_d)
    if t is not None:
        tried.append(("icp", t, _evaluate(source, target, t, guess, allowance, voxel_size, cfg)))
    basin_exceeded = allowance[0] > coarse_d or allowance[1] > ICP_BASIN_ANGLE_DEG
    need_coarse = cfg.coarse == "always" or (cfg.coarse == "auto" and basin_exceeded
                                             and not any(not ev["reason"] for _, _, ev in tried))
    if need_coarse:
        t0 = global_registration(source, target, voxel_size, seed)
        t = refine_icp(source, target, t0, coarse_d, fine_d) if t0 is not None else None
        if t is not None:
            tried.append(("fpfh_ransac+icp", t, _evaluate(source, target, t, guess, allowance, voxel_size, cfg)))
    if not tried:
        check.reason = "registration failed (no valid ICP result)"
        return check
    passing = [x for x in tried if not x[2]["reason"]]
    method, t, ev = max(passing or tried, key=lambda x: x[2]["fitness"])
    check.method, check.transformation = method, t.copy()
    check.fitness, check.overlap, check.rmse = ev["fitness"], ev["overlap"], ev["rmse"]
    check.conditioning, check.correction, check.reason = ev["conditioning"], ev["correction"], ev["reason"]
    check.accepted = not ev["reason"]
    if check.accepted:
        check.information = information_matrix(source.points, target.points, t, fine_d)
    return check
