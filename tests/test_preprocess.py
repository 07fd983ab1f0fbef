"""Preprocessing steps: counts, centroid per cell, outliers, normals, crop, transform."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.config import PreprocessConfig
from voxslam.core.errors import InputError
from voxslam.localization import preprocess as pp


def _sphere_cap(n=3000, radius=1.0, seed=0):
    """Points on a sphere cap in front of the sensor (z > 0), sensor at the origin."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > 0.5]
    return d * radius + np.array([0.0, 0.0, 2.0])


def test_downsample_is_centroid_per_open3d_cell():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 0.5, size=(5000, 3))
    voxel = 0.1
    out = pp.downsample(pts, voxel)
    # Open3D's grid: anchored at min_bound - voxel/2
    anchor = pts.min(axis=0) - voxel / 2
    cells = np.floor((pts - anchor) / voxel).astype(np.int64)
    uniq, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    centroids = np.zeros((len(uniq), 3))
    np.add.at(centroids, inverse, pts)
    centroids /= np.bincount(inverse)[:, None]
    assert len(out) == len(uniq)
    # same set of points (order unspecified)
    a = out[np.lexsort(out.T)]
    b = centroids[np.lexsort(centroids.T)]
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_downsample_rejects_bad_input_and_handles_empty():
    assert pp.downsample(np.zeros((0, 3)), 0.05).shape == (0, 3)
    with pytest.raises(InputError):
        pp.downsample(np.zeros((5, 2)), 0.05)
    with pytest.raises(InputError):
        pp.downsample(np.zeros((5, 3)), 0.0)


def test_statistical_outliers_remove_isolated_points():
    rng = np.random.default_rng(2)
    plane = np.c_[rng.uniform(0, 1, (2000, 2)), np.zeros(2000)]
    far = np.array([[5.0, 5.0, 5.0], [-4.0, 3.0, 2.0], [0.5, 0.5, 3.0]])
    pts = np.vstack([plane, far])
    kept, idx = pp.remove_statistical_outliers(pts, 20, 2.0)
    assert not np.isin(np.arange(2000, 2003), idx).any()       # the three isolated points go
    assert len(idx) > 0.95 * 2000                                # the plane stays
    np.testing.assert_array_equal(kept, pts[idx])


def _reference_normals(pts, radius, max_nn):
    out = np.zeros_like(pts)
    count = np.zeros(len(pts), dtype=int)
    for i, p in enumerate(pts):
        d = np.linalg.norm(pts - p, axis=1)
        nb = np.argsort(d)
        nb = nb[d[nb] <= radius][:max_nn]
        q = pts[nb]
        count[i] = len(nb)
        cov = np.cov((q - q.mean(axis=0)).T, bias=True)
        out[i] = np.linalg.eigh(cov)[1][:, 0]
    return out, count


@pytest.mark.parametrize("radius,max_nn", [(0.15, 30), (0.6, 30), (0.6, 8)])
def test_normals_follow_radius_and_max_nn(radius, max_nn):
    pts = _sphere_cap(4000)
    normals = pp.estimate_normals(pts, radius, max_nn)
    ref, count = _reference_normals(pts, radius, max_nn)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    well_posed = count >= 6        # fewer neighbours: the covariance does not define a plane
    assert well_posed.mean() > 0.8
    cos = np.abs(np.sum(normals * ref, axis=1))[well_posed]
    assert np.median(cos) > 0.999
    assert np.mean(cos > 0.99) > 0.97


def test_normals_radius_changes_the_result_on_a_curved_surface():
    pts = _sphere_cap(800)
    radial = (pts - np.array([0, 0, 2.0])) / 1.0
    small = np.abs(np.sum(pp.estimate_normals(pts, 0.15, 30) * radial, axis=1))
    large = np.abs(np.sum(pp.estimate_normals(pts, 3.0, 500) * radial, axis=1))
    # a small neighbourhood sees the local tangent plane: normals almost radial; a radius
    # spanning the whole cap fits one plane to it: normals near the cap axis, far from radial
    assert np.median(small) > 0.99
    assert np.median(large) < 0.95


def test_normals_oriented_towards_sensor():
    pts = _sphere_cap(1500)   # sphere surface seen from the origin: its near side
    normals = pp.estimate_normals(pts, 0.2, 30, orient_towards=np.zeros(3))
    to_sensor = -pts
    assert np.all(np.sum(normals * to_sensor, axis=1) >= 0)


def test_crop_box_with_point_and_pose_centre():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-10, 10, size=(4000, 3))
    c = np.array([1.0, -2.0, 0.5])
    mask = pp.crop_box_mask(pts, c, 3.0)
    np.testing.assert_array_equal(mask, np.all(np.abs(pts - c) <= 3.0, axis=1))
    pose = se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.7]), c)
    np.testing.assert_array_equal(pp.crop_box(pts, pose, 3.0), pts[mask])
    with pytest.raises(InputError):
        pp.crop_box(pts, np.zeros(2), 1.0)


def test_transform_matches_se3():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(100, 3))
    pose = se3.make_pose(se3.rotvec_to_matrix([0.1, -0.2, 0.3]), [1, 2, 3])
    np.testing.assert_allclose(pp.transform(pts, pose), pts @ pose[:3, :3].T + pose[:3, 3])


def test_range_filter():
    pts = np.array([[0, 0, 0.2], [0, 0, 1.0], [0, 3.0, 4.0]])
    np.testing.assert_array_equal(pp.range_filter(pts, 0.5, 0.0), pts[1:])
    np.testing.assert_array_equal(pp.range_filter(pts, 0.0, 4.0), pts[:2])
    np.testing.assert_array_equal(pp.range_filter(pts), pts)


def test_preprocess_frame_counts_pose_and_normals():
    rng = np.random.default_rng(5)
    pts = np.vstack([_sphere_cap(20000), [[np.nan, 0, 1], [np.inf, 1, 1]], [[0, 0, 40.0]]])
    cfg = PreprocessConfig(voxel_size=0.05, max_range=10.0)
    pose = se3.make_pose(se3.rotvec_to_matrix(rng.normal(size=3) * 0.3), [0.5, -1.0, 2.0])
    cloud = pp.preprocess_frame(pts, pose, cfg)
    c = cloud.counts
    assert c["raw"] == len(pts)
    assert c["finite"] == len(pts) - 2
    assert c["in_range"] == c["finite"] - 1
    assert c["in_range"] > c["downsampled"] >= c["inliers"] == len(cloud) > 0.9 * c["downsampled"]
    # world points are the sensor-frame points moved by the pose
    np.testing.assert_allclose(cloud.points, se3.transform_points(pose, cloud.sensor_points), atol=1e-9)
    # normals are unit and face the sensor origin
    n = cloud.normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.all(np.sum(n * (cloud.origin - cloud.points), axis=1) >= 0)
    # no point closer than a voxel to another (downsampled)
    from scipy.spatial import cKDTree
    d, _ = cKDTree(cloud.points).query(cloud.points, k=2)
    assert d[:, 1].min() > 0.0


def test_preprocess_frame_steps_optional():
    pts = _sphere_cap(5000)
    cfg = PreprocessConfig(voxel_size=0.05, outlier_removal=False)
    cloud = pp.preprocess_frame(pts, None, cfg, normals=False)
    assert cloud.counts["inliers"] == cloud.counts["downsampled"]
    assert not cloud.has_normals and cloud.normals is None
    np.testing.assert_array_equal(cloud.pose, np.eye(4))
    cfg2 = PreprocessConfig(voxel_size=0.05, outlier_removal=False, downsample=False)
    assert len(pp.preprocess_frame(pts, None, cfg2, normals=False)) == len(pts)


def test_preprocess_frame_empty_and_bad_pose():
    cloud = pp.preprocess_frame(np.zeros((0, 3)), np.eye(4), PreprocessConfig())
    assert len(cloud) == 0 and cloud.counts["inliers"] == 0
    cloud = pp.preprocess_frame(np.full((10, 3), np.nan), np.eye(4), PreprocessConfig())
    assert len(cloud) == 0
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InputError):
        pp.preprocess_frame(np.ones((10, 3)), bad, PreprocessConfig())


def test_prepared_cloud_at_pose_and_transformed():
    pts = _sphere_cap(5000)
    cloud = pp.preprocess_frame(pts, np.eye(4), PreprocessConfig())
    pose = se3.make_pose(se3.rotvec_to_matrix([0, 0.3, 0]), [1, 0, 0])
    moved = cloud.at_pose(pose)
    np.testing.assert_allclose(moved.pose, pose)
    np.testing.assert_allclose(moved.points, se3.transform_points(pose, cloud.points), atol=1e-9)
    np.testing.assert_allclose(moved.normals, cloud.normals @ pose[:3, :3].T, atol=1e-9)
    np.testing.assert_allclose(cloud.pose, np.eye(4))           # the original is untouched


def test_prepare_map_cloud_crops_and_has_normals():
    rng = np.random.default_rng(6)
    xy = rng.uniform(-8, 8, size=(20000, 2))
    floor = np.c_[xy, np.zeros(len(xy))]
    pose = se3.make_pose(None, [2.0, 1.0, 1.0])
    target = pp.prepare_map_cloud(floor, pose, 3.0, normal_radius=0.75, max_nn=30)
    p = target.points
    assert len(p) == np.sum(pp.crop_box_mask(floor, pose, 3.0)) > 0
    assert np.all(np.abs(p[:, :2] - [2.0, 1.0]) <= 3.0)
    n = target.normals
    assert np.all(n[:, 2] > 0.999)       # floor normals point up, towards the crop centre above it


def test_replacing_a_cloud_many_times_does_not_drift():
    pts = _sphere_cap(3000)
    # a pose whose rotation is off SO(3) by 1e-9 (as long products of ICP results become)
    a = se3.make_pose(se3.rotvec_to_matrix([0.2, 0.1, -0.3]) * (1 + 1e-9), [0.3, 0.0, 0.1])
    b = se3.make_pose(se3.rotvec_to_matrix([-0.1, 0.4, 0.2]), [-0.5, 0.2, 0.0])
    cloud = pp.preprocess_frame(pts, a, PreprocessConfig())
    start = cloud.points
    for _ in range(200):
        cloud = cloud.at_pose(b).at_pose(a)
    np.testing.assert_array_equal(cloud.pose, a)
    np.testing.assert_allclose(cloud.points, start, atol=1e-6)


def test_preprocess_stages_match_preprocess_frame():
    rng = np.random.default_rng(8)
    pts = np.vstack([_sphere_cap(20000), rng.uniform(-3, 3, (30, 3)) + [0, 0, 6]])
    cfg = PreprocessConfig(voxel_size=0.05)
    stages = pp.preprocess_stages(pts, cfg)
    cloud = pp.preprocess_frame(pts, np.eye(4), cfg)
    assert stages.counts == cloud.counts
    assert len(stages.removed) == stages.counts["downsampled"] - stages.counts["inliers"] > 0
    a, b = stages.inliers, cloud.points
    np.testing.assert_allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-12)
    assert stages.normals.shape == stages.inliers.shape
