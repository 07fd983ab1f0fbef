"""The photometric residual in image space (voxslam.localization.odometry.image_alignment)."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.camera import PinholeIntrinsics
from voxslam.core.frame import Frame
from voxslam.localization.odometry.image_alignment import (ReferenceImage, edge_points, frame_image, image_system,
                                                           pinhole_from_cloud)
from voxslam.localization.odometry.gauss_newton import left_update
from voxslam.localization.odometry.local_map import LocalMap
from voxslam.localization.odometry.localizer import discounted_by_reference, reference_covariance, register_to_map

CAMERA = PinholeIntrinsics(320, 240, 292.0, 290.0, 159.3, 120.2)  # the built-in camera, principal point off-centre


def _organized(depth: np.ndarray, luma: np.ndarray, index: int = 0) -> Frame:
    """A frame from a depth image (m) and a luma image, the pixels with a depth kept."""
    cloud = CAMERA.backproject(depth).reshape(-1, 3)
    pixels = np.flatnonzero(np.isfinite(cloud[:, 2]))
    colours = np.repeat(luma.reshape(-1)[pixels, None], 3, axis=1)
    return Frame(index, index / 30.0, cloud[pixels], colors=colours, pixels=pixels,
                 image_shape=(CAMERA.height, CAMERA.width))


def _scene():
    """A slanted plane 1.2-1.8 m away with a smooth luma pattern (gradients below the edge
    threshold), a bright rectangle on it (rows 20-80, columns 250-300) and a hole (no depth)."""
    v, u = np.mgrid[0:CAMERA.height, 0:CAMERA.width].astype(np.float64)
    depth = 1.2 + 0.6 * u / CAMERA.width + 0.1 * v / CAMERA.height
    depth[100:120, 60:90] = np.nan
    luma = 0.5 + 0.3 * np.sin(u / 25.0) * np.cos(v / 30.0)
    luma[20:80, 250:300] += 0.3
    return _organized(depth, luma)


def test_pinhole_from_cloud_recovers_the_camera():
    frame = _scene()
    fx, fy, cx, cy = pinhole_from_cloud(frame.points, frame.pixels, CAMERA.width)
    assert (fx, fy, cx, cy) == pytest.approx((CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy), abs=1e-6)
    # the thesis's noise: 30 % of the points moved by N(0, 1 cm) per axis, off their rays
    rng = np.random.default_rng(2)
    moved = frame.points.copy()
    hit = rng.random(len(moved)) < 0.3
    moved[hit] += rng.normal(0.0, 0.01, (int(hit.sum()), 3))
    fitted = pinhole_from_cloud(moved, frame.pixels, CAMERA.width)
    assert fitted == pytest.approx((CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy), abs=0.02)


def test_a_cloud_that_is_not_a_pinhole_image_has_no_frame_image():
    frame = _scene()
    shuffled = Frame(0, 0.0, frame.points, colors=frame.colors,
                     pixels=np.random.default_rng(0).permutation(frame.pixels), image_shape=frame.image_shape)
    assert pinhole_from_cloud(shuffled.points, shuffled.pixels, CAMERA.width) is None
    assert frame_image(shuffled, shuffled.colors[:, 0]) is None
    unorganized = Frame(0, 0.0, frame.points, colors=frame.colors)
    assert frame_image(unorganized, unorganized.colors[:, 0]) is None
    assert frame_image(frame, None) is None


def test_edge_pixels_are_where_the_image_changes_and_fully_covered():
    frame = _scene()
    image = frame_image(frame, frame.colors[:, 0])
    points, luma = edge_points(frame, image, 0.0, 10.0)
    assert 100 < len(points) <= 4000
    uv, _ = CAMERA.project(points)
    col, row = uv[:, 0], uv[:, 1]
    inside = (row > 20 - 5) & (row < 80 + 5) & (col > 250 - 5) & (col < 300 + 5)
    away = (row > 20 + 5) & (row < 80 - 5) & (col > 250 + 5) & (col < 300 - 5)
    assert inside.all() and not away.any()  # on the rectangle's border, not on the smooth pattern
    lum = frame.colors[:, 0]
    assert ((luma >= lum.min()) & (luma <= lum.max())).all()  # a blur of the frame's luma
    flat = np.zeros_like(frame.colors[:, 0]) + 0.4
    none, _ = edge_points(frame, frame_image(frame, flat), 0.0, 10.0)
    assert len(none) == 0  # a uniform image has no edge
    near, _ = edge_points(frame, image, 0.0, 1.9)
    assert 0 < len(near) < len(points) and (np.linalg.norm(near, axis=1) <= 1.9).all()


def test_the_gradient_is_the_derivative_of_the_cost():
    """``g = sum J r / sigma^2`` and the cost ``sum r^2 / sigma^2`` (no kernel): central
    differences of the cost along each left increment give ``2 g``, up to the Jacobian's
    image gradients being interpolated central differences (a few % of the largest
    component; a wrong sign, axis or pixel scale is off by far more)."""
    frame = _scene()
    ref_pose = se3.make_pose(se3.rotvec_to_matrix([0.3, -0.5, 0.2]), [1.0, -2.0, 0.5])  # the reference anywhere
    reference = ReferenceImage(ref_pose, frame_image(frame, frame.colors[:, 0]))
    rng = np.random.default_rng(4)
    points = frame.points[rng.choice(len(frame.points), 2000, replace=False)]
    points = points[np.linalg.norm(points[:, :2], axis=1) < 0.25]  # off the hole and the border
    luma = 0.5 + 0.05 * rng.standard_normal(len(points))
    pose = se3.make_pose(se3.rotvec_to_matrix([0.004, -0.003, 0.002]), [0.006, -0.004, 0.003])
    pose = ref_pose @ pose
    _, g, cost, used = image_system(points, luma, pose, reference, 0.02, 1.0, kernel="none")
    assert used == len(points) > 100
    step = 1e-6
    numeric = np.empty(6)
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = step
        up = image_system(points, luma, left_update(xi, pose), reference, 0.02, 1.0, kernel="none")[2]
        down = image_system(points, luma, left_update(-xi, pose), reference, 0.02, 1.0, kernel="none")[2]
        numeric[k] = (up - down) / (2 * step)
    np.testing.assert_allclose(numeric, 2 * g, atol=0.06 * np.abs(2 * g).max())


def test_points_off_the_reference_image_have_no_say():
    frame = _scene()
    reference = ReferenceImage(np.eye(4), frame_image(frame, frame.colors[:, 0]))
    behind = np.array([[0.0, 0.0, -1.0], [0.1, 0.0, -2.0]])
    outside = np.array([[5.0, 0.0, 1.0], [0.0, -5.0, 1.0]])
    hole = CAMERA.backproject(np.full((CAMERA.height, CAMERA.width), 1.5))[110, 75][None]  # the hole's centre
    for pts in (behind, outside, hole):
        h, g, cost, used = image_system(pts, np.full(len(pts), 0.5), np.eye(4), reference, 0.02, 0.1)
        assert used == 0 and cost == 0.0 and not h.any() and not g.any()


@pytest.mark.slow
def test_the_silhouette_holds_the_axis_along_the_wall(monkeypatch):
    """The built-in sequence's frames 110-160: the camera slides along a grey wall at
    0.6-0.8 m/s past a white radiator, whose silhouette is all that fixes the axis along the
    wall (the local map's plane and intensity fields are flat along it to within noise).
    With the image-space residual the odometry's steps there follow the slide (measured on an
    AMD EPYC: step errors 0.9 mm RMS, 2.1 mm at most), without it they do not (2.7 mm, 9.0 mm)."""
    import voxslam
    from voxslam.core.config import Config
    from voxslam.localization.odometry import LocalMapOdometry, localizer

    frames = list(voxslam.default_dataset(progress=False, limit=161))
    gt = np.array([f.gt_pose for f in frames])

    def step_errors(image_alignment: bool) -> np.ndarray:
        monkeypatch.setattr(localizer, "IMAGE_ALIGNMENT", image_alignment)
        odo = LocalMapOdometry(Config())
        est = np.array([odo.step(f).pose for f in frames])
        return np.array([np.linalg.norm((se3.inverse(se3.inverse(gt[i]) @ gt[i + 1])
                                         @ (se3.inverse(est[i]) @ est[i + 1]))[:3, 3]) for i in range(110, 160)])

    with_image, without = step_errors(True), step_errors(False)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))
    assert rms(with_image) < 0.5 * rms(without), (rms(with_image), rms(without))
    assert with_image.max() < 0.5 * without.max(), (with_image.max(), without.max())


def test_a_point_hidden_behind_what_the_reference_saw_fades_out():
    """A point in front of the reference's surface keeps its say (the reference saw through
    where it is: a silhouette's evidence); one well behind it (hidden there) has none."""
    frame = _scene()
    reference = ReferenceImage(np.eye(4), frame_image(frame, frame.colors[:, 0]))
    ray = CAMERA.backproject(np.ones((CAMERA.height, CAMERA.width)))[150, 200]  # z = 1 on that pixel's ray
    surface = 1.2 + 0.6 * 200 / CAMERA.width + 0.1 * 150 / CAMERA.height
    used = [image_system((ray * z)[None], np.array([0.9]), np.eye(4), reference, 0.02, 0.1)[3]
            for z in (surface - 0.3, surface, surface + 0.03, surface + 0.3)]
    assert used == [1, 1, 1, 0]


def test_many_edge_pixels_are_thinned_to_about_the_cap(monkeypatch):
    from voxslam.localization.odometry import image_alignment
    frame = _scene()
    image = frame_image(frame, frame.colors[:, 0])
    every, _ = edge_points(frame, image, 0.0, 10.0)
    monkeypatch.setattr(image_alignment, "MAX_EDGE_POINTS", 400)
    thinned, luma = edge_points(frame, image, 0.0, 10.0)
    assert 300 < len(thinned) < 500 < len(every)
    assert np.isin(thinned, every).all(axis=1).all() and len(luma) == len(thinned)


def _spd(rng, scales):
    """A random 6x6 symmetric positive definite matrix with eigenvalues ``scales``."""
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    return q @ np.diag(scales) @ q.T


def test_an_uncertain_reference_keeps_the_image_minimum_and_lowers_its_information():
    rng = np.random.default_rng(3)
    hess = _spd(rng, [1e6, 3e5, 1e5, 2e4, 5e3, 10.0])      # one direction the image barely sees
    grad = rng.normal(size=6) * 1e3
    cov = _spd(rng, [1e-6, 1e-6, 4e-6, 1e-5, 1e-5, 1e-4])
    h, g = discounted_by_reference(hess, grad, cov)
    np.testing.assert_allclose(h, np.linalg.inv(np.linalg.inv(hess) + cov), rtol=1e-8)
    np.testing.assert_allclose(np.linalg.solve(h, -g), np.linalg.solve(hess, -grad), rtol=1e-8)
    assert np.linalg.eigvalsh(hess - h).min() > -1e-6 * np.abs(hess).max()   # never more certain
    exact = discounted_by_reference(hess, grad, None)                         # an exact reference
    assert exact[0] is hess and exact[1] is grad
    h0, g0 = discounted_by_reference(hess, grad, np.zeros((6, 6)))
    np.testing.assert_allclose(h0, hess), np.testing.assert_allclose(g0, grad)


def test_a_singular_image_term_stays_finite_under_an_uncertain_reference():
    """Edge pixels along one line constrain fewer than six directions: H is singular, and the
    discount needs no inverse of it."""
    direction = np.zeros(6)
    direction[4] = 1.0
    hess = 1e4 * np.outer(direction, direction)
    h, g = discounted_by_reference(hess, 2.0 * direction, np.eye(6) * 1e-4)
    assert np.isfinite(h).all() and np.isfinite(g).all()
    assert h[4, 4] == pytest.approx(1e4 / (1 + 1e4 * 1e-4)) and g[4] == pytest.approx(2.0 / (1 + 1.0))


def test_the_reference_covariance_is_the_inverse_information_and_finite_when_singular():
    rng = np.random.default_rng(4)
    info = _spd(rng, [1e6, 1e5, 1e4, 1e4, 1e3, 1e2])
    np.testing.assert_allclose(reference_covariance(info), np.linalg.inv(info), rtol=1e-4)   # the ridge: 1e-9 trace
    free = np.diag([1e6, 1e6, 1e6, 1e5, 1e5, 0.0])          # a wall: one translation free
    cov = reference_covariance(free)
    assert np.isfinite(cov).all() and cov[5, 5] > 1e3 * cov[3, 3]


def _registration_with_reference(covariance):
    """The scene's frame registered onto a local map of itself from 1 cm off, with its own
    image as the reference at the true pose carrying ``covariance`` (``"none"``: no image term)."""
    frame = _scene()
    luma = frame.colors[:, 0]
    local_map = LocalMap(0.05, 0.1)
    local_map.insert(frame.points, np.zeros(3), np.full(len(frame.points), 1e-6), luma)
    points, variances = frame.points[::7], np.full(len(frame.points[::7]), 1e-6)
    image = None if isinstance(covariance, str) else (
        *edge_points(frame, frame_image(frame, luma), 0.1, 10.0),
        ReferenceImage(np.eye(4), frame_image(frame, luma), covariance))
    start = se3.make_pose(np.eye(3), [0.01, -0.005, 0.0])
    return register_to_map([(points, variances, 0.15, 0.05)], local_map, start, kernel="cauchy", plane_field=True,
                           prior=start, prior_weight=0.01, intensities=luma[::7], image=image).transformation


def test_the_reference_covariance_is_applied_in_the_registration():
    """A zero covariance is the exact reference (the same pose, bit for bit); a huge one takes
    the image term out (the pose without it); a moderate one lands in between."""
    exact = _registration_with_reference(None)
    np.testing.assert_array_equal(_registration_with_reference(np.zeros((6, 6))), exact)
    without = _registration_with_reference("none")
    gone = _registration_with_reference(np.eye(6) * 1e6)
    np.testing.assert_allclose(gone, without, atol=1e-6)
    assert np.abs(exact[:3, 3] - without[:3, 3]).max() > 1e-5, "the image term must move this pose"
    middle = _registration_with_reference(np.eye(6) * 1e-6)
    assert (np.linalg.norm(middle[:3, 3] - exact[:3, 3]) > 1e-7
            and np.linalg.norm(middle[:3, 3] - without[:3, 3]) > 1e-7)
