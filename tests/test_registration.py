"""ICP recovers known transforms; failures are reported, never non-finite; pose_distance."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.config import IcpConfig, PreprocessConfig
from voxslam.core.errors import InputError
from voxslam.localization import preprocess as pp
from voxslam.localization.registration import MIN_CORRESPONDENCES, pose_distance, register


def room(n=30000, seed=0):
    """A structured scene: floor, two walls, a box and a ball (no symmetry ICP could slide along)."""
    rng = np.random.default_rng(seed)
    k = n // 6
    floor = np.c_[rng.uniform(0, 3, (k, 2)), np.zeros(k)]
    wall_x = np.c_[np.zeros(k), rng.uniform(0, 3, k), rng.uniform(0, 2, k)]
    wall_y = np.c_[rng.uniform(0, 3, k), np.zeros(k), rng.uniform(0, 2, k)]
    box = rng.uniform(0, 1, (k, 3))
    face = rng.integers(0, 3, k)
    box[np.arange(k), face] = rng.integers(0, 2, k).astype(float)
    box = box * [0.6, 0.4, 0.8] + [1.5, 1.0, 0.0]
    d = rng.normal(size=(2 * k, 3))
    ball = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.3 + [0.8, 2.0, 0.5]
    return np.vstack([floor, wall_x, wall_y, box, ball])


def target_cloud(points):
    return pp.preprocess_frame(points, np.eye(4), PreprocessConfig(voxel_size=0.03, outlier_removal=False))


TRUE = se3.make_pose(se3.rotvec_to_matrix(np.radians([2.0, -3.0, 4.0])), [0.06, -0.04, 0.03])


@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_icp_recovers_known_transform(method):
    target = target_cloud(room(seed=0))
    # the source is a different sample of the same scene, seen from a displaced pose
    source_pts = se3.transform_points(se3.inverse(TRUE), room(seed=1))
    source = pp.preprocess_frame(source_pts, np.eye(4), PreprocessConfig(voxel_size=0.03, outlier_removal=False),
                                 normals=False)
    cfg = IcpConfig(max_iterations=100, relative_fitness=1e-6, relative_rmse=1e-6)
    res = register(source, target, np.eye(4), 0.2, cfg, method=method)
    assert res.valid and res.message == ""
    dt, da = pose_distance(res.transformation, TRUE)
    assert dt < 0.01 and da < 0.3, (dt, da)
    assert res.fitness > 0.95
    assert 0 < res.inlier_rmse < 0.03     # two different samples: nearest-neighbour spacing
    assert res.correspondences == round(res.fitness * len(source))


def test_icp_default_method_comes_from_config():
    target = target_cloud(room(seed=0))
    source = pp.downsample(se3.transform_points(se3.inverse(TRUE), room(seed=1)), 0.03)
    res = register(source, target, None, 0.2, IcpConfig(method="point_to_point", max_iterations=100,
                                                            relative_fitness=1e-6, relative_rmse=1e-6))
    assert res.valid
    dt, da = pose_distance(res.transformation, TRUE)
    assert dt < 0.01 and da < 0.3, (dt, da)


def test_icp_uses_init():
    target = target_cloud(room(seed=0))
    big = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(20)]), [0.5, 0.3, 0.0])
    source = se3.transform_points(se3.inverse(big), room(seed=1))
    cfg = IcpConfig(max_iterations=100)
    near = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(18)]), [0.45, 0.28, 0.0])
    good = register(source, target, near, 0.1, cfg)
    assert good.valid and pose_distance(good.transformation, big)[0] < 0.01


def test_no_overlap_is_invalid_and_keeps_init():
    target = target_cloud(room(seed=0))
    far = room(seed=1) + [100.0, 0, 0]
    init = se3.make_pose(None, [0.01, 0, 0])
    res = register(far, target, init, 0.2, IcpConfig())
    assert not res.valid
    assert res.correspondences < MIN_CORRESPONDENCES
    assert "overlap" in res.message
    np.testing.assert_array_equal(res.transformation, init)
    assert res.fitness == 0.0 and np.isnan(res.inlier_rmse)


def test_empty_clouds_are_invalid():
    target = target_cloud(room(seed=0))
    res = register(np.zeros((0, 3)), target, None, 0.2)
    assert not res.valid and "empty" in res.message
    assert np.isfinite(res.transformation).all()
    res = register(room(seed=1), np.zeros((0, 3)), None, 0.2, method="point_to_point")
    assert not res.valid


def test_point_to_plane_needs_target_normals_and_valid_arguments():
    pts = room(seed=0)
    with pytest.raises(InputError, match="normals"):
        register(pts, pts, None, 0.2, IcpConfig(method="point_to_plane"))
    with pytest.raises(InputError):
        register(pts, pts, None, 0.2, method="plane_to_plane")
    with pytest.raises(InputError):
        register(pts, pts, None, 0.0, method="point_to_point")
    bad = np.eye(4)
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        register(pts, pts, bad, 0.2, method="point_to_point")


def test_pose_distance_values():
    t = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(30)]), [3.0, 4.0, 0.0])
    d, a = pose_distance(t)
    assert d == pytest.approx(5.0) and a == pytest.approx(30.0)
    # trace slightly above 3 from rounding: clipped to 0 degrees, not NaN
    almost = np.eye(4)
    almost[:3, :3] *= 1.0 + 1e-12
    assert pose_distance(almost) == (0.0, 0.0)
    # 180 degrees: trace = -1 (clipped from below)
    flip = se3.make_pose(np.diag([1.0, -1.0, -1.0]) * (1 + 1e-12))
    assert pose_distance(flip)[1] == pytest.approx(180.0)


def test_pose_distance_between_poses_is_independent_of_the_world_frame():
    a = se3.make_pose(se3.rotvec_to_matrix([0.1, 0.2, 0.3]), [1, 2, 3])
    step = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(5)]), [0.1, 0, 0])
    b = a @ step
    d, ang = pose_distance(a, b)
    assert d == pytest.approx(0.1) and ang == pytest.approx(5.0)
    w = se3.make_pose(se3.rotvec_to_matrix([1.0, -0.5, 0.2]), [10, -3, 7])
    assert pose_distance(w @ a, w @ b) == pytest.approx((d, ang))


# ------------------------------------------------------- the iteration is Open3D's, reproducibly
@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_icp_is_open3d_icp_computed_reproducibly(method):
    """register runs Open3D's registration_icp iteration (same correspondences, update and
    stopping rule) in a fixed summation order: equal to Open3D's result to round-off, and
    the same call twice gives the same bits (Open3D's own threads do not)."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    target = target_cloud(room(seed=0))
    source = pp.preprocess_frame(se3.transform_points(se3.inverse(TRUE), room(seed=1)), np.eye(4),
                                 PreprocessConfig(voxel_size=0.03, outlier_removal=False), normals=False)
    cfg = IcpConfig(max_iterations=40, relative_fitness=1e-6, relative_rmse=1e-6)
    estimation = (reg.TransformationEstimationPointToPlane() if method == "point_to_plane"
                  else reg.TransformationEstimationPointToPoint())
    theirs = reg.registration_icp(source.cloud, target.cloud, 0.2, np.eye(4), estimation,
                                  reg.ICPConvergenceCriteria(1e-6, 1e-6, 40))
    ours = register(source, target, np.eye(4), 0.2, cfg, method=method)
    again = register(source, target, np.eye(4), 0.2, cfg, method=method)
    np.testing.assert_allclose(ours.transformation, np.asarray(theirs.transformation), atol=1e-9)
    assert ours.fitness == pytest.approx(theirs.fitness, abs=1e-12)
    assert ours.inlier_rmse == pytest.approx(theirs.inlier_rmse, rel=1e-9)
    assert ours.correspondences == len(theirs.correspondence_set)
    np.testing.assert_array_equal(again.transformation, ours.transformation)
    assert (again.fitness, again.inlier_rmse) == (ours.fitness, ours.inlier_rmse)


def test_icp_stops_on_the_iteration_cap():
    from voxslam.localization.icp import icp
    target = target_cloud(room(seed=0))
    source = se3.transform_points(se3.inverse(TRUE), pp.downsample(room(seed=1), 0.03))
    one = icp(source, target.points, np.eye(4), 0.2, target_normals=target.normals, max_iterations=1)
    many = icp(source, target.points, np.eye(4), 0.2, target_normals=target.normals, max_iterations=60)
    assert one.iterations == 1 and 1 < many.iterations < 60
    assert pose_distance(many.transformation, TRUE)[0] < pose_distance(one.transformation, TRUE)[0]
