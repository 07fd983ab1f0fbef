"""Per-frame preprocessing (thesis 4.1.3): the cloud the registration works on.

The thesis prepares every frame the same way before ICP:

1. drop invalid points (non-finite) and, optionally, points outside ``[min_range, max_range]``;
2. voxel-grid downsampling to the map resolution (one centroid per occupied cell);
3. statistical outlier removal *after* downsampling (20 neighbours, std ratio 2.0);
4. normals from the local covariance (radius = voxel size x normal factor, at most 30
   neighbours), oriented towards the sensor;
5. transform to a given pose (``world_T_sensor``) so the cloud lives in the world frame.

The map cloud used for frame-to-map refinement gets its own preparation
(:func:`prepare_map_cloud`): occupied voxel centres cropped to a box around a pose, with
normals at the map normal radius.

Every step is a small function on numpy arrays (``downsample``, ``remove_statistical_outliers``,
``estimate_normals``, ``crop_box``, ``transform``) so other localizers can reuse them; the
Open3D cloud only lives inside :class:`PreparedCloud`, which exposes numpy accessors.

Voxel grid convention: Open3D's, i.e. cells of edge ``voxel_size`` anchored at the cloud's
minimum corner minus half a cell (``min_bound - voxel_size / 2``); each output point is the
mean of the input points of its cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ..core import se3
from ..core.config import PreprocessConfig
from ..core.errors import InputError

__all__ = [
    "PreparedCloud",
    "PreprocessStages",
    "preprocess_frame",
    "preprocess_stages",
    "prepare_map_cloud",
    "to_open3d",
    "as_open3d",
    "finite_points",
    "range_filter",
    "downsample",
    "remove_statistical_outliers",
    "estimate_normals",
    "crop_box_mask",
    "crop_box",
    "transform",
]


# ------------------------------------------------------------------ the prepared cloud
@dataclass
class PreparedCloud:
    """A preprocessed cloud placed in the world frame at ``pose``.

    Attributes:
        cloud: the Open3D point cloud (world frame, normals if estimated). Internal: use the
            numpy accessors :attr:`points` / :attr:`normals` outside registration code.
        pose: 4x4 ``world_T_sensor`` the sensor-frame points were transformed with.
        counts: number of points after each step, keys ``raw``, ``finite``, ``in_range``,
            ``downsampled``, ``inliers`` (a skipped step repeats the previous count).
        sensor_points: (N, 3) the same points in the sensor frame (before the transform), so
            the cloud can be re-placed at another pose without redoing the filters.
    """

    cloud: o3d.geometry.PointCloud
    pose: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)
    sensor_points: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.cloud.points)

    @property
    def points(self) -> np.ndarray:
        """(N, 3) float64 world-frame points (m); a copy."""
        return np.asarray(self.cloud.points).copy()

    @property
    def normals(self) -> np.ndarray | None:
        """(N, 3) float64 unit normals in the world frame, or ``None`` if not estimated."""
        return np.asarray(self.cloud.normals).copy() if self.cloud.has_normals() else None

    @property
    def has_normals(self) -> bool:
        return bool(self.cloud.has_normals())

    @property
    def origin(self) -> np.ndarray:
        """(3,) sensor position in the world frame (m)."""
        return self.pose[:3, 3].copy()

    def transformed(self, correction: np.ndarray) -> "PreparedCloud":
        """A copy moved by a world-frame ``correction`` (new pose = correction @ pose)."""
        correction = np.asarray(correction, dtype=np.float64)
        cloud = o3d.geometry.PointCloud(self.cloud)
        cloud.transform(correction)
        return PreparedCloud(cloud, correction @ self.pose, dict(self.counts), self.sensor_points)

    def at_pose(self, pose: np.ndarray) -> "PreparedCloud":
        """A copy of the same filtered cloud placed at another ``world_T_sensor`` pose.

        The copy's ``pose`` is ``pose`` itself (not a product that could drift away from
        SE(3) when clouds are re-placed over and over)."""
        pose = np.asarray(pose, dtype=np.float64)
        cloud = o3d.geometry.PointCloud(self.cloud)
        cloud.transform(pose @ se3.inverse(self.pose))
        return PreparedCloud(cloud, pose.copy(), dict(self.counts), self.sensor_points)

    def __repr__(self) -> str:
        steps = " -> ".join(f"{k} {v}" for k, v in self.counts.items())
        return f"PreparedCloud({len(self)} points, normals={self.has_normals}; {steps})"


# ------------------------------------------------------------------- numpy building blocks
def _check_points(points: np.ndarray, what: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {pts.shape}")
    return pts


def to_open3d(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """An Open3D cloud from (N, 3) points (and optional (N, 3) normals)."""
    pts = _check_points(points)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts)))
    if normals is not None:
        nrm = _check_points(normals, "normals")
        if len(nrm) != len(pts):
            raise InputError(f"normals ({len(nrm)}) and points ({len(pts)}) differ in length")
        cloud.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(nrm))
    return cloud


def as_open3d(cloud) -> o3d.geometry.PointCloud:
    """The Open3D cloud of a :class:`PreparedCloud`, an Open3D cloud, or (N, 3) points."""
    if isinstance(cloud, PreparedCloud):
        return cloud.cloud
    if isinstance(cloud, o3d.geometry.PointCloud):
        return cloud
    return to_open3d(cloud)


def finite_points(points: np.ndarray) -> np.ndarray:
    """Rows of (N, 3) ``points`` whose three coordinates are finite."""
    pts = _check_points(points)
    finite = np.isfinite(pts).all(axis=1)
    return pts if finite.all() else pts[finite]


def range_filter(points: np.ndarray, min_range: float = 0.0, max_range: float = 0.0) -> np.ndarray:
    """Sensor-frame points whose distance to the sensor lies in ``[min_range, max_range]`` (m).

    ``max_range <= 0`` disables the upper bound; ``min_range <= 0`` the lower one.
    """
    pts = _check_points(points)
    if min_range <= 0 and max_range <= 0:
        return pts
    dist = np.linalg.norm(pts, axis=1)
    keep = np.ones(len(pts), dtype=bool)
    if min_range > 0:
        keep &= dist >= min_range
    if max_range > 0:
        keep &= dist <= max_range
    return pts[keep]


def downsample(points: np.ndarray, voxel_size: float, colors: np.ndarray | None = None):
    """Voxel-grid downsampling: one point per occupied cell, the centroid of its points.

    Args:
        points: (N, 3) points (any frame), metres.
        voxel_size: cell edge (m), > 0. Cells follow Open3D's anchoring (see module doc).
        colors: optional (N, 3) RGB in [0, 1]; each cell then also gets the mean colour.
    Returns:
        (M, 3) float64 centroids, M <= N (order unspecified); with ``colors``, the pair
        ``(centroids, mean colours (M, 3))``.

    The odometry's fused crop + downsampling (:func:`voxslam.localization.odometry.local_map.voxel_centroids`)
    is a different computation on purpose: Bonxai's cell anchoring and a single numba pass; this
    one is Open3D's, as the thesis used it.
    """
    pts = _check_points(points)
    if voxel_size <= 0:
        raise InputError(f"voxel_size must be > 0 m, got {voxel_size}")
    cloud = to_open3d(pts)
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
    if len(pts) == 0:
        return (pts.copy(), np.empty((0, 3))) if colors is not None else pts.copy()
    down = cloud.voxel_down_sample(float(voxel_size))
    if colors is not None:
        return np.asarray(down.points).copy(), np.asarray(down.colors).copy()
    return np.asarray(down.points).copy()


def remove_statistical_outliers(points: np.ndarray, nb_neighbors: int = 20,
                                std_ratio: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's statistical outlier filter.

    A point is kept when its mean distance to its ``nb_neighbors`` nearest neighbours is at
    most ``mean + std_ratio * std`` of that quantity over the cloud.

    Returns:
        ``(inliers, indices)``: the (K, 3) kept points and their (K,) indices into ``points``.
    """
    pts = _check_points(points)
    if len(pts) == 0:
        return pts.copy(), np.zeros(0, dtype=np.int64)
    _, index = to_open3d(pts).remove_statistical_outlier(int(nb_neighbors), float(std_ratio))
    index = np.asarray(index, dtype=np.int64)
    return pts[index], index


def _estimate_normals_o3d(cloud: o3d.geometry.PointCloud, radius: float, max_nn: int,
                          orient_towards: np.ndarray | None) -> None:
    if len(cloud.points) == 0:
        return
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn)))
    if orient_towards is not None:
        cloud.orient_normals_towards_camera_location(np.asarray(orient_towards, dtype=np.float64).reshape(3))


def estimate_normals(points: np.ndarray, radius: float, max_nn: int = 30,
                     orient_towards: np.ndarray | None = None) -> np.ndarray:
    """Unit normals from the covariance of each point's neighbourhood.

    Args:
        points: (N, 3) points, metres.
        radius: neighbourhood radius (m); the thesis uses voxel size x normal factor.
        max_nn: at most this many neighbours per normal.
        orient_towards: (3,) location the normals are flipped to face (e.g. the sensor
            origin); ``None`` leaves Open3D's arbitrary sign.
    Returns:
        (N, 3) float64 unit normals (a point with fewer than 3 neighbours gets a default).
    """
    pts = _check_points(points)
    if radius <= 0 or max_nn < 3:
        raise InputError(f"normals need radius > 0 m and max_nn >= 3, got radius={radius}, max_nn={max_nn}")
    cloud = to_open3d(pts)
    _estimate_normals_o3d(cloud, radius, max_nn, orient_towards)
    return np.asarray(cloud.normals).copy() if len(pts) else np.zeros((0, 3))


def _box_center(center: np.ndarray) -> np.ndarray:
    c = np.asarray(center, dtype=np.float64)
    if c.shape == (4, 4):
        return c[:3, 3]
    if c.shape == (3,):
        return c
    raise InputError(f"crop box centre must be a 4x4 pose or a 3-vector, got shape {c.shape}")


def crop_box_mask(points: np.ndarray, center: np.ndarray, half_extent: float) -> np.ndarray:
    """(N,) mask of points inside the axis-aligned cube ``|p - c|_inf <= half_extent``.

    ``center`` is a 3-vector or a 4x4 pose (its translation is used), same frame as points.
    """
    pts = _check_points(points)
    c = _box_center(center)
    return np.all(np.abs(pts - c) <= float(half_extent), axis=1)


def crop_box(points: np.ndarray, center: np.ndarray, half_extent: float) -> np.ndarray:
    """Points inside the axis-aligned cube of half side ``half_extent`` (m) around ``center``."""
    pts = _check_points(points)
    return pts[crop_box_mask(pts, center, half_extent)]


def transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by a 4x4 pose (e.g. sensor frame -> world with ``world_T_sensor``)."""
    return se3.transform_points(np.asarray(pose, dtype=np.float64), _check_points(points))


# ------------------------------------------------------------------------ whole pipelines
def preprocess_frame(points: np.ndarray, pose: np.ndarray | None, cfg: PreprocessConfig, *,
                     normals: bool = True, voxel_size: float | None = None) -> PreparedCloud:
    """Prepare a sensor-frame cloud for registration and place it at ``pose``.

    Steps (each optional through ``cfg``): finite -> range filter (``min_range``/``max_range``)
    -> voxel downsampling (``downsample``, ``voxel_size``) -> statistical outliers
    (``outlier_removal``, ``outlier_nb_neighbors``, ``outlier_std_ratio``) -> normals
    (radius ``voxel_size * normal_radius_factor``, ``normal_max_nn``, oriented towards the
    sensor) -> transform by ``pose``.

    Args:
        points: (N, 3) sensor-frame points (m); non-finite rows are dropped.
        pose: 4x4 ``world_T_sensor`` (``None`` = identity).
        cfg: the ``preprocess`` config section.
        normals: estimate normals (needed by point-to-plane targets).
        voxel_size: override of ``cfg.voxel_size`` (m).
    Returns:
        A :class:`PreparedCloud`; it may be empty, callers decide what is too few points.
    """
    pts = _check_points(points, "frame points")
    pose = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InputError(f"pose must be a finite 4x4 world_T_sensor matrix, got shape {pose.shape}")
    voxel = float(cfg.voxel_size if voxel_size is None else voxel_size)
    counts = {"raw": len(pts)}
    pts = finite_points(pts)
    counts["finite"] = len(pts)
    pts = range_filter(pts, cfg.min_range, cfg.max_range)
    counts["in_range"] = len(pts)
    cloud = to_open3d(pts)
    if cfg.downsample and len(pts):
        cloud = cloud.voxel_down_sample(voxel)
    counts["downsampled"] = len(cloud.points)
    if cfg.outlier_removal and len(cloud.points):
        cloud, _ = cloud.remove_statistical_outlier(cfg.outlier_nb_neighbors, cfg.outlier_std_ratio)
    counts["inliers"] = len(cloud.points)
    sensor_points = np.asarray(cloud.points).copy()
    if normals:
        _estimate_normals_o3d(cloud, voxel * cfg.normal_radius_factor, cfg.normal_max_nn, np.zeros(3))
    cloud.transform(pose)
    return PreparedCloud(cloud, pose.copy(), counts, sensor_points)


@dataclass
class PreprocessStages:
    """The intermediate clouds of :func:`preprocess_stages` (sensor frame, metres).

    Attributes:
        valid: (N0, 3) finite points within the range limits.
        downsampled: (N1, 3) voxel centroids.
        inliers: (N2, 3) centroids kept by the outlier filter.
        removed: (N1 - N2, 3) centroids the outlier filter removed.
        normals: (N2, 3) unit normals of ``inliers`` (oriented towards the sensor) or ``None``.
        counts: the same keys as :attr:`PreparedCloud.counts`.
    """

    valid: np.ndarray
    downsampled: np.ndarray
    inliers: np.ndarray
    removed: np.ndarray
    normals: np.ndarray | None
    counts: dict[str, int]


def preprocess_stages(points: np.ndarray, cfg: PreprocessConfig, *, normals: bool = True) -> PreprocessStages:
    """The steps of :func:`preprocess_frame` one by one, keeping every intermediate cloud
    (for teaching and debugging; same filters, same results, no transform)."""
    pts = _check_points(points, "frame points")
    counts = {"raw": len(pts)}
    valid = finite_points(pts)
    counts["finite"] = len(valid)
    valid = range_filter(valid, cfg.min_range, cfg.max_range)
    counts["in_range"] = len(valid)
    down = downsample(valid, cfg.voxel_size) if cfg.downsample else valid
    counts["downsampled"] = len(down)
    if cfg.outlier_removal:
        inliers, index = remove_statistical_outliers(down, cfg.outlier_nb_neighbors, cfg.outlier_std_ratio)
        removed = np.delete(down, index, axis=0)
    else:
        inliers, removed = down, np.zeros((0, 3))
    counts["inliers"] = len(inliers)
    nrm = None
    if normals:
        nrm = estimate_normals(inliers, cfg.voxel_size * cfg.normal_radius_factor, cfg.normal_max_nn, np.zeros(3))
    return PreprocessStages(valid, down, inliers, removed, nrm, counts)


def prepare_map_cloud(points_world: np.ndarray, center: np.ndarray, half_extent: float,
                      normal_radius: float, max_nn: int = 30) -> PreparedCloud:
    """The registration target built from the map: points cropped around a pose, with normals.

    Args:
        points_world: (M, 3) world-frame map points, e.g. ``VoxelMap.occupied_centers()``.
        center: 4x4 pose (or 3-vector) the crop box is centred on (the keyframe pose).
        half_extent: half side of the axis-aligned crop cube (m).
        normal_radius: normal neighbourhood radius (m), the thesis uses map voxel size x
            ``thesis.normal_radius_factor``.
        max_nn: at most this many neighbours per normal.
    Returns:
        A :class:`PreparedCloud` with ``pose`` = identity (points are already in the world).
    """
    pts = crop_box(points_world, center, half_extent)
    cloud = to_open3d(pts)
    _estimate_normals_o3d(cloud, normal_radius, max_nn, _box_center(center))
    counts = {"raw": len(np.asarray(points_world)), "cropped": len(pts)}
    return PreparedCloud(cloud, np.eye(4), counts, None)
