import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.errors import InputError


def random_pose(rng):
    rot = se3.rotvec_to_matrix(rng.normal(size=3))
    return se3.make_pose(rot, rng.normal(size=3))


def test_quaternion_roundtrip_and_ros_order():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rot = se3.rotvec_to_matrix(rng.normal(size=3) * 2)
        q = se3.matrix_to_quat(rot)
        assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1)
        np.testing.assert_allclose(se3.quat_to_matrix(q), rot, atol=1e-12)
    # 90 deg about z in xyzw order
    q = np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(se3.quat_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_near_180_degree_rotations_roundtrip():
    for axis in np.eye(3):
        rot = se3.rotvec_to_matrix(axis * (np.pi - 1e-9))
        np.testing.assert_allclose(se3.quat_to_matrix(se3.matrix_to_quat(rot)), rot, atol=1e-7)


def test_zero_quaternion_is_an_error():
    with pytest.raises(InputError):
        se3.quat_to_matrix(np.zeros(4))


def test_inverse_relative_and_distances():
    rng = np.random.default_rng(1)
    a, b = random_pose(rng), random_pose(rng)
    np.testing.assert_allclose(se3.inverse(a) @ a, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(a @ se3.relative(a, b), b, atol=1e-12)
    stack = np.stack([a, b])
    np.testing.assert_allclose(se3.inverse(stack)[1], se3.inverse(b), atol=1e-12)
    step = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(30)]), [3, 4, 0])
    dist, angle = se3.pose_distance(step)
    assert dist == pytest.approx(5.0) and angle == pytest.approx(30.0)


def test_rotation_angle_clips_rounding():
    rot = np.eye(3) * (1 + 1e-12)
    assert se3.rotation_angle_deg(rot) == 0.0


def test_slerp_halfway():
    rot_b = se3.rotvec_to_matrix([0, 0, np.radians(90)])
    mid = se3.slerp_rotation(np.eye(3), rot_b, 0.5)
    assert se3.rotation_angle_deg(mid) == pytest.approx(45.0)


def test_transform_points():
    pose = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.pi / 2]), [1, 0, 0])
    np.testing.assert_allclose(se3.transform_points(pose, [[1, 0, 0]]), [[1, 1, 0]], atol=1e-12)


def test_first_non_rigid_finds_each_kind_of_broken_pose():
    good = np.tile(np.eye(4), (5, 1, 1))
    assert se3.first_non_rigid(good) is None
    for k, broken in ((1, lambda p: p.__setitem__((0, 3), np.nan)),        # NaN in the translation only
                      (2, lambda p: p.__setitem__((slice(0, 3), slice(0, 3)), 2 * np.eye(3))),   # scaled
                      (3, lambda p: p.__setitem__((0, 0), -1.0)),           # mirrored (det -1)
                      (4, lambda p: p.__setitem__((3, 0), 0.5))):           # transposed translation
        poses = good.copy()
        broken(poses[k])
        assert se3.first_non_rigid(poses) == k
