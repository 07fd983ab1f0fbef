"""Colour along degenerate axes (voxslam.localization.odometry.photometric, and its use in the default odometry)."""

from __future__ import annotations

import numpy as np
import pytest

import voxslam
from voxslam.core import se3
from voxslam.core.config import Config
from voxslam.core.frame import Frame
from voxslam.localization.odometry import LocalMapOdometry
from voxslam.localization.odometry.photometric import ColorKeyframes, align_weak_axes
from voxslam.localization.preprocess import downsample
from voxslam.validation import metrics


def _camera(position, yaw_deg: float = -90.0, pitch_deg: float = -30.0) -> np.ndarray:
    """Optical camera pose (z forward, y down) at ``position`` (world z up)."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return se3.make_pose(np.stack([right, down, forward], axis=1), position)


def _render(pose: np.ndarray, tiles: bool, rng: np.random.Generator, width: int = 192, height: int = 144):
    """Sensor-frame points and colours of the wall ``y = 0`` and the floor ``z = 0``
    (the only geometry: translation along x is unobservable from depth). With ``tiles``
    the floor is a 0.25 m checker; the wall is plain above a dark skirting band."""
    f = 0.9 * width
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    rays = np.stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)], axis=1)
    dirs = rays @ pose[:3, :3].T
    origin = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = -origin[1] / dirs[:, 1]
        t_floor = -origin[2] / dirs[:, 2]
    t_wall[~(t_wall > 0)] = np.inf
    t_floor[~(t_floor > 0)] = np.inf
    t = np.minimum(t_wall, t_floor)
    keep = np.isfinite(t) & (t < 6.0)
    world = origin + dirs[keep] * t[keep, None]
    on_floor = (t_floor <= t_wall)[keep]
    intensity = np.where(world[:, 2] < 0.12, 0.25, 0.7)                      # wall: skirting band
    if tiles:
        checker = (np.floor(world[:, 0] / 0.25) + np.floor(world[:, 1] / 0.25)) % 2
        intensity = np.where(on_floor, np.where(checker > 0, 0.35, 0.75), intensity)
    else:
        intensity = np.where(on_floor, 0.5, intensity)
    sensor = (rays[keep] * t[keep, None]) * (1.0 + rng.normal(0.0, 0.001, (int(keep.sum()), 1)))
    return sensor, np.repeat(intensity[:, None], 3, axis=1)


def _weak_x_case(tiles: bool, error: float):
    rng = np.random.default_rng(3)
    key_pose = _camera([0.0, 1.6, 1.4])
    frame_pose = _camera([0.05, 1.6, 1.4])
    keyframes = ColorKeyframes(3, 0.025, 0.1)
    keyframes.add(*_render(key_pose, tiles, rng), key_pose)
    raw_points, raw_colors = _render(frame_pose, tiles, rng)
    points, colors = downsample(raw_points, 0.025, colors=raw_colors)
    estimate = frame_pose.copy()
    estimate[0, 3] += error
    out = align_weak_axes(points, colors, estimate, np.array([[1.0], [0.0], [0.0]]), keyframes.target(),
                          max_distance=0.075, plane_distance=0.015, max_std=0.005, max_shift=0.1)
    return out, frame_pose


@pytest.mark.parametrize("error", [-0.03, 0.02])
def test_colour_recovers_the_shift_geometry_cannot_see(error):
    out, truth = _weak_x_case(tiles=True, error=error)
    assert out.applied == 1, out.message
    assert abs(out.pose[0, 3] - truth[0, 3]) < 0.004
    np.testing.assert_allclose(out.pose[1:3, 3], truth[1:3, 3], atol=1e-12)   # other axes untouched
    np.testing.assert_allclose(out.pose[:3, :3], truth[:3, :3], atol=1e-12)
    assert out.std[0] < 0.005


def test_plain_colour_moves_nothing():
    out, truth = _weak_x_case(tiles=False, error=0.03)
    assert out.applied == 0
    assert out.message
    np.testing.assert_allclose(out.shift, 0.0)
    assert out.pose[0, 3] == pytest.approx(truth[0, 3] + 0.03)


def _sliding_sequence(tiles: bool, n: int = 45):
    """The camera slides along the wall with a changing speed (the constant-velocity
    prior is wrong), 30 Hz."""
    rng = np.random.default_rng(11)
    frames = []
    for i in range(n):
        x = 0.02 * i + 0.15 * np.sin(i / 6.0)
        pose = _camera([x, 1.6, 1.4])
        points, colors = _render(pose, tiles, rng, 160, 120)
        frames.append(Frame(i, i / 30.0, points, colors=colors, gt_pose=pose))
    return frames


def _ate(frames, config):
    odo = LocalMapOdometry(config)
    est = [odo.step(f).pose for f in frames]
    gt = np.array([f.gt_pose for f in frames])
    est = gt[0] @ np.array(est)
    return metrics.ate(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), align="none").rmse


def test_default_odometry_uses_colour_in_front_of_a_wall():
    frames = _sliding_sequence(tiles=True)
    with_colour = _ate(frames, Config())
    without = _ate(frames, Config().with_overrides({"odometry.weak_axes": "prior"}))
    assert without > 0.05          # the prior alone drifts along the wall
    assert with_colour < 0.02
    assert with_colour < 0.3 * without
