"""Noise models: the thesis mask's statistics, the sensor model along rays, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core.config import NoiseConfig
from voxslam.core.errors import InputError
from voxslam.core.frame import Frame
from voxslam.noise import apply_noise, as_generator, mask_noise, noisy_frame, sensor_noise


def cloud(n=100_000, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(0.5, 4.0, n)]


def test_mask_statistics():
    pts = cloud()
    res = mask_noise(pts, mean=0.02, std=0.01, probability=0.3, rng=1)
    n = len(pts)
    # fraction touched ~ Binomial(n, 0.3): 5 sigma band
    assert abs(res.fraction_touched - 0.3) < 5 * np.sqrt(0.3 * 0.7 / n)
    # untouched points are exactly unchanged; touched ones moved on all three axes
    np.testing.assert_array_equal(res.points[~res.touched], pts[~res.touched])
    d = res.points[res.touched] - pts[res.touched]
    assert np.all(d != 0)
    k = len(d)
    np.testing.assert_allclose(d.mean(axis=0), 0.02, atol=5 * 0.01 / np.sqrt(k))
    np.testing.assert_allclose(d.std(axis=0), 0.01, rtol=0.02)
    # independent axes
    corr = np.corrcoef(d.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.02)


def test_mask_extremes_and_validation():
    pts = cloud(1000)
    assert not mask_noise(pts, probability=0.0, rng=0).touched.any()
    np.testing.assert_array_equal(mask_noise(pts, probability=0.0, rng=0).points, pts)
    assert mask_noise(pts, probability=1.0, rng=0).touched.all()
    assert mask_noise(np.zeros((0, 3)), rng=0).points.shape == (0, 3)
    assert mask_noise(np.zeros((0, 3)), rng=0).fraction_touched == 0.0
    with pytest.raises(InputError):
        mask_noise(pts, std=-1.0)
    with pytest.raises(InputError):
        mask_noise(np.zeros((3, 2)))


def test_seeding_is_reproducible():
    pts = cloud(5000)
    a = mask_noise(pts, rng=42).points
    b = mask_noise(pts, rng=42).points
    c = mask_noise(pts, rng=43).points
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    g1, g2 = np.random.default_rng(7), np.random.default_rng(7)
    np.testing.assert_array_equal(mask_noise(pts, rng=g1).points, mask_noise(pts, rng=g2).points)
    gen = np.random.default_rng(0)
    assert as_generator(gen) is gen
    with pytest.raises(InputError):
        as_generator("seed")
    cfg = NoiseConfig(model="both")
    np.testing.assert_array_equal(apply_noise(pts, cfg, 3), apply_noise(pts, cfg, 3))


def test_input_is_not_modified():
    pts = cloud(1000)
    before = pts.copy()
    apply_noise(pts, NoiseConfig(model="both", probability=1.0), 0)
    np.testing.assert_array_equal(pts, before)


def test_sensor_noise_moves_points_along_their_rays_with_axial_sigma():
    from voxslam.core.sensor import axial_sigma

    rng = np.random.default_rng(0)
    n = 50_000
    dirs = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), np.ones(n)]
    z = 3.0
    pts = dirs * z
    res = sensor_noise(pts, rng=1)
    assert res.touched.all()
    # still on the same ray: direction unchanged
    np.testing.assert_allclose(np.cross(res.points, dirs), 0.0, atol=1e-12)
    dz = res.points[:, 2] - z
    assert abs(dz.mean()) < 5 * axial_sigma(z) / np.sqrt(n)
    assert dz.std() == pytest.approx(axial_sigma(z), rel=0.02)
    # deeper points are noisier
    near = sensor_noise(dirs * 1.0, rng=1).points[:, 2] - 1.0
    assert near.std() < dz.std()


def test_sensor_noise_leaves_invalid_depth_alone():
    pts = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.2, 2.0]])
    res = sensor_noise(pts, rng=0)
    np.testing.assert_array_equal(res.touched, [False, False, True])
    np.testing.assert_array_equal(res.points[:2], pts[:2])
    custom = sensor_noise(pts, rng=0, sigma=lambda z: np.zeros_like(z))
    np.testing.assert_array_equal(custom.points, pts)


def test_apply_noise_dispatches_on_model():
    pts = cloud(20_000)
    mask = apply_noise(pts, NoiseConfig(model="mask", probability=0.5), 0, return_touched=True)
    assert 0.45 < mask.fraction_touched < 0.55
    np.testing.assert_array_equal(mask.points, mask_noise(pts, 0.0, 0.01, 0.5, 0).points)
    sensor = apply_noise(pts, NoiseConfig(model="sensor"), 0, return_touched=True)
    assert sensor.touched.all()
    np.testing.assert_array_equal(sensor.points, sensor_noise(pts, 0).points)
    both = apply_noise(pts, NoiseConfig(model="both", probability=0.5), 0, return_touched=True)
    assert both.touched.all()
    assert isinstance(apply_noise(pts, NoiseConfig(), 0), np.ndarray)


def test_noisy_frame_keeps_everything_but_points():
    pts = cloud(500)
    frame = Frame(3, 0.1, pts, colors=np.full((500, 3), 0.5), gt_pose=np.eye(4), meta={"a": 1})
    out = noisy_frame(frame, NoiseConfig(probability=1.0), 0)
    assert out.index == 3 and out.stamp == 0.1
    np.testing.assert_array_equal(out.colors, frame.colors)
    np.testing.assert_array_equal(out.gt_pose, frame.gt_pose)
    assert not np.array_equal(out.points, frame.points)
    np.testing.assert_array_equal(frame.points, pts)
