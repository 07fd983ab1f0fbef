"""The compiled Gauss-Newton update against its definition written out with numpy."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.localization.odometry.gauss_newton import gauss_newton_step, left_error, left_update


def _random_pose(rng, angle=0.4, reach=5.0):
    return se3.make_pose(se3.rotvec_to_matrix(rng.normal(size=3) * angle), rng.normal(size=3) * reach)


def _reference_step(hess, grad, pose, prior, weight):
    """The soft prior's definition: M^-T H M^-1's block traces, M^T L M added to H and
    M^T L M e to g (M: increments about the sensor), a 1e-12 trace ridge, then solve."""
    if weight > 0:
        m = np.eye(6)
        cx, cy, cz = pose[:3, 3]
        m[3:, :3] = -np.array([[0.0, -cz, cy], [cz, 0.0, -cx], [-cy, cx, 0.0]])
        m_inv = np.linalg.inv(m)
        h_c = m_inv.T @ hess @ m_inv
        lam = np.repeat([np.trace(h_c[:3, :3]), np.trace(h_c[3:, 3:])], 3) * (weight / 3.0)
        rot = pose[:3, :3] @ prior[:3, :3].T
        err = np.concatenate([se3.matrix_to_rotvec(rot), pose[:3, 3] - rot @ prior[:3, 3]])
        hess = hess + m.T @ (lam[:, None] * m)
        grad = grad + m.T @ (lam * (m @ err))
    return np.linalg.solve(hess + 1e-12 * np.trace(hess) * np.eye(6), -grad)


def test_step_matches_its_definition():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=(6, 6))
        hess = a @ a.T + 0.1 * np.eye(6)
        grad = rng.normal(size=6)
        pose = _random_pose(rng)
        prior = se3.make_pose(se3.rotvec_to_matrix(rng.normal(size=3) * 0.02) @ pose[:3, :3],
                              pose[:3, 3] + rng.normal(size=3) * 0.03)
        for weight in (0.0, 0.01, 1.0):
            want = _reference_step(hess, grad, pose, prior, weight)
            np.testing.assert_allclose(gauss_newton_step(hess, grad, pose, prior, weight), want,
                                       rtol=1e-8, atol=1e-12 * np.abs(want).max())


def test_prior_pulls_along_a_free_direction():
    """Data that constrain everything but x: the step moves x to the prior's."""
    hess = np.diag([1.0, 1.0, 1.0, 0.0, 1.0, 1.0]) * 100.0
    pose, prior = np.eye(4), se3.make_pose(np.eye(3), [0.02, 0.0, 0.0])
    xi = gauss_newton_step(hess, np.zeros(6), pose, prior, 0.01)
    np.testing.assert_allclose(xi, [0, 0, 0, 0.02, 0, 0], atol=1e-9)


def test_singular_or_non_finite_system_gives_nan():
    assert np.isnan(gauss_newton_step(np.zeros((6, 6)), np.ones(6), np.eye(4), np.eye(4), 0.0)).all()
    bad = np.eye(6)
    bad[2, 2] = np.nan
    assert np.isnan(gauss_newton_step(bad, np.ones(6), np.eye(4), np.eye(4), 0.0)).all()


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 3.0, np.pi - 1e-6])
def test_left_update_and_error_invert_each_other(angle):
    rng = np.random.default_rng(int(angle * 1000))
    axis = rng.normal(size=3)
    xi = np.concatenate([axis / np.linalg.norm(axis) * angle, rng.normal(size=3)])
    pose = _random_pose(rng)
    moved = left_update(xi, pose)
    want = se3.make_pose(se3.rotvec_to_matrix(xi[:3]), xi[3:]) @ pose
    np.testing.assert_allclose(moved, want, atol=1e-12)
    np.testing.assert_allclose(left_error(moved, pose), xi, atol=1e-7)
