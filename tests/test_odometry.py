"""Behaviour of the default localizer (voxslam.localization.odometry.LocalMapOdometry, issue 6)."""

from __future__ import annotations

import numpy as np
import pytest

import voxslam
from voxslam.validation import metrics
from voxslam.core import se3
from voxslam.core.config import Config, load_config
from voxslam.core.errors import InputError
from voxslam.core.frame import Frame
from voxslam.localization.odometry.local_map import GRID_OFFSET, LocalMap, voxel_centroids
from voxslam.localization import Branch, make_base_localizer
from voxslam.mapping.voxelmap import MapView, VoxelMap
from voxslam.localization.odometry.motion import ConstantVelocity, apply_twist, twist_between
from voxslam.localization.odometry import BRANCHES, STAGES, LocalMapOdometry


# ------------------------------------------------------------------ a synthetic room
def _room_points(rng: np.random.Generator, spacing: float = 0.03) -> np.ndarray:
    """Surface samples (world frame) of a 6 x 5 x 3 m room with two boxes."""
    def plane(origin, u, v, length_u, length_v):
        a, b = np.meshgrid(np.arange(0, length_u, spacing), np.arange(0, length_v, spacing))
        pts = np.asarray(origin, dtype=float) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        return pts + rng.normal(0, 0.002, pts.shape)

    ex, ey, ez = np.eye(3)
    parts = [
        plane([-3, -2.5, 0.0], ex, ey, 6, 5),       # floor
        plane([-3, -2.5, 3.0], ex, ey, 6, 5),       # ceiling
        plane([-3, -2.5, 0.0], ex, ez, 6, 3),       # walls
        plane([-3, 2.5, 0.0], ex, ez, 6, 3),
        plane([-3, -2.5, 0.0], ey, ez, 5, 3),
        plane([3, -2.5, 0.0], ey, ez, 5, 3),
    ]
    for corner, (sx, sy, sz) in (([1.0, 0.5, 0.0], (0.6, 0.8, 0.9)), ([-1.5, -1.2, 0.0], (0.5, 0.5, 1.4))):
        c = np.array(corner)
        parts += [plane(c, ex, ez, sx, sz), plane(c + sy * ey, ex, ez, sx, sz),
                  plane(c, ey, ez, sy, sz), plane(c + sx * ex, ey, ez, sy, sz),
                  plane(c + sz * ez, ex, ey, sx, sy)]
    return np.vstack(parts)


def _look_pose(position, yaw_deg: float) -> np.ndarray:
    """Optical camera (z forward, y down) at ``position`` looking horizontally at ``yaw``."""
    yaw = np.radians(yaw_deg)
    forward = np.array([np.cos(yaw), np.sin(yaw), -0.15])
    forward /= np.linalg.norm(forward)
    down = np.array([0.0, 0.0, -1.0])
    right = np.cross(down, forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return se3.make_pose(np.stack([right, down, forward], axis=1), position)


def _view(world: np.ndarray, pose: np.ndarray, max_range: float = 4.5) -> np.ndarray:
    """Sensor-frame points of ``world`` in a 60 x 45 deg frustum (no occlusion)."""
    pts = se3.transform_points(se3.inverse(pose), world)
    z = pts[:, 2]
    keep = (z > 0.3) & (np.abs(pts[:, 0]) < 0.58 * z) & (np.abs(pts[:, 1]) < 0.42 * z)
    keep &= np.linalg.norm(pts, axis=1) < max_range
    return pts[keep]


@pytest.fixture(scope="module")
def room_sequence():
    """40 frames at 30 Hz: the camera walks 1.2 cm and turns 0.6 deg per frame."""
    rng = np.random.default_rng(7)
    world = _room_points(rng)
    frames = []
    for i in range(40):
        pose = _look_pose(np.array([-1.0 + 0.012 * i, 0.3 * np.sin(i / 12), 1.4]), 20.0 + 0.6 * i)
        frames.append(Frame(i, i / 30.0, _view(world, pose), gt_pose=pose))
    return frames


def _run(frames, config: Config):
    odo = LocalMapOdometry(config)
    results = [odo.step(f) for f in frames]
    gt = np.array([f.gt_pose for f in frames])
    est = gt[0] @ np.array([r.pose for r in results])
    return odo, results, est, gt


def _ate(est, gt) -> float:
    return metrics.ate(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), align="se3").rmse


# -------------------------------------------------------------------- config tests
def test_default_yaml_equals_config():
    assert load_config("default").to_dict() == Config().to_dict()


def test_default_method_is_local_map_and_thesis_keeps_its_own():
    assert Config().localization.method == "local_map"
    assert load_config("thesis").localization.method == "thesis"
    assert isinstance(make_base_localizer(Config()), LocalMapOdometry)


def test_odometry_fields_are_documented_and_ranged():
    rows = [r for r in Config.describe() if r["key"].startswith("odometry.")]
    assert len(rows) >= 10
    for row in rows:
        assert row["doc"], row["key"]
    with pytest.raises(voxslam.VoxslamError, match="odometry.voxel_factor"):
        Config().with_overrides({"odometry.voxel_factor": 0.0})
    with pytest.raises(voxslam.VoxslamError, match="robust_kernel"):
        Config().with_overrides({"odometry.robust_kernel": "welsch"})


# ----------------------------------------------------------------- building blocks
def test_voxel_centroids_match_a_numpy_reference():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, (5000, 3))
    pts[::97] = np.nan
    cent, counts = voxel_centroids(pts, 0.5, min_range=0.5, max_range=2.5)
    r = np.linalg.norm(pts, axis=1)
    keep = np.isfinite(r) & (r >= 0.5) & (r <= 2.5)
    cells = np.floor(pts[keep] / 0.5).astype(int)
    uniq, inv = np.unique(cells, axis=0, return_inverse=True)
    ref = np.stack([np.bincount(inv.ravel(), weights=pts[keep][:, j]) for j in range(3)], 1)
    ref /= np.bincount(inv.ravel())[:, None]
    assert len(cent) == len(uniq) and counts.sum() == keep.sum()
    order_ref = np.lexsort(ref.T)
    order = np.lexsort(cent.T)
    np.testing.assert_allclose(cent[order], ref[order_ref], atol=1e-12)


def test_local_map_normals_nearest_and_novelty():
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(0, 2, 4000), rng.uniform(0, 2, 4000), np.zeros(4000)])
    lmap = LocalMap(0.05, 0.1)
    assert lmap.insert(floor, np.array([1.0, 1.0, 1.5])) == len(lmap)
    inner = (lmap.points[:, :2] > 0.1).all(1) & (lmap.points[:, :2] < 1.9).all(1)
    np.testing.assert_allclose(lmap.normals[inner], np.tile([0, 0, 1.0], (inner.sum(), 1)), atol=1e-6)
    idx, dist = lmap.nearest(np.array([[1.0, 1.0, 0.03], [1.0, 1.0, 0.5]]), 0.075)
    assert idx[0] >= 0 and dist[0] < 0.06 and idx[1] == -1 and np.isinf(dist[1])
    assert lmap.novelty(floor[:500], 0.05) == 0.0
    assert lmap.novelty(floor[:500] + [0, 0, 1.0], 0.05) == 1.0
    n = len(lmap)
    lmap.insert(floor[:100] + [0, 0, 0.01], np.array([1.0, 1.0, 1.5]))  # known cells: averaged
    assert len(lmap) == n
    assert lmap.remove_far(np.array([0.0, 0.0, 0.0]), 1.0) > 0 and len(lmap) < n


@pytest.mark.parametrize("origin", [0.0, 1000.0])
def test_local_map_searches_find_what_a_brute_force_search_finds(origin):
    """The nearest-point and normal searches look up only the neighbour cells whose nearest face
    lies within their radius: they must find every map point a search over all points finds
    (near the world origin and 1 km from it, where round-off in the cell fractions is larger)."""
    rng = np.random.default_rng(4)
    corner = np.vstack([np.column_stack([rng.uniform(0, 1, 3000), rng.uniform(0, 1, 3000), rng.normal(0, 0.003, 3000)]),
                        np.column_stack([rng.uniform(0, 1, 3000), rng.normal(0, 0.003, 3000), rng.uniform(0, 1, 3000)])])
    corner += origin
    view = np.array([0.5, 0.5, 0.5]) + origin
    lmap = LocalMap(0.05, 0.1, grid_offset=GRID_OFFSET)
    lmap.insert(corner, view)
    pts = lmap.points_view
    # queries on and around the surfaces, some exactly on cell corners of the shifted grid
    queries = np.vstack([corner[:400] + rng.normal(0, 0.02, (400, 3)),
                         (np.floor(corner[400:600] / 0.05 + GRID_OFFSET) - GRID_OFFSET) * 0.05])
    for max_distance in (0.03, 0.05):
        idx, dist = lmap.nearest(queries, max_distance)
        d2 = ((queries[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
        ref = np.where(d2.min(1) < max_distance**2, d2.argmin(1), -1)
        np.testing.assert_array_equal(idx, ref)
        np.testing.assert_allclose(dist[idx >= 0], np.sqrt(d2.min(1))[idx >= 0], rtol=1e-9)
    # normals of planar cells (away from the corner's edge, where two eigenvalues are close): the
    # smallest eigenvector of the covariance of all map points within the radius
    every, normals, planar = lmap.points, lmap.normals, lmap.planarity > 0.5
    for i in rng.choice(np.flatnonzero(planar), 60, replace=False):
        near = every[((every - every[i]) ** 2).sum(1) <= 0.1**2]
        w, v = np.linalg.eigh(np.cov((near - every[i]).T, bias=True))
        ref = v[:, 0] * np.sign(v[:, 0] @ (view - every[i]))
        np.testing.assert_allclose(normals[i], ref, atol=1e-6)


def test_constant_velocity_extrapolates_and_can_be_disabled():
    a = se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.02]), [0.0, 0.0, 0.0])
    b = a @ se3.make_pose(se3.rotvec_to_matrix([0, 0.01, 0]), [0.01, 0.0, 0.002])
    twist = twist_between(a, b, 0.1)
    np.testing.assert_allclose(apply_twist(a, twist, 0.1), b, atol=1e-12)
    cv = ConstantVelocity(True, 0.1)
    cv.update(a, 0.0)
    cv.update(b, 0.1)
    np.testing.assert_allclose(cv.predict(0.2), apply_twist(b, twist, 0.1), atol=1e-12)
    off = ConstantVelocity(False, 0.1)
    off.update(a, 0.0)
    off.update(b, 0.1)
    np.testing.assert_allclose(off.predict(0.2), b)


def test_constant_velocity_bounds_the_acceleration():
    dt = 0.1
    step = lambda x: se3.make_pose(np.eye(3), [x, 0.0, 0.0])  # noqa: E731
    cv = ConstantVelocity(True, dt, max_gap=10.0, max_acceleration=1.0)
    cv.update(step(0.0), 0.0)
    cv.update(step(0.05), dt)  # the first velocity is taken as measured: 0.5 m/s
    np.testing.assert_allclose(cv.twist[3:], [0.5, 0.0, 0.0], atol=1e-12)
    cv.update(step(0.15), 2 * dt)  # 1.0 m/s measured: the change is clipped to 1 m/s^2 x 0.1 s
    np.testing.assert_allclose(cv.twist[3:], [0.6, 0.0, 0.0], atol=1e-12)
    cv.update(step(0.21), 3 * dt)  # 0.6 m/s: within the bound, unchanged
    np.testing.assert_allclose(cv.twist[3:], [0.6, 0.0, 0.0], atol=1e-12)
    cv.update(step(0.30), 3 * dt + 2.0)  # a gap of 20 periods: the velocity is unknown again ...
    np.testing.assert_array_equal(cv.twist, np.zeros(6))
    cv.update(step(0.40), 3 * dt + 2.0 + dt)  # ... so the next one is taken as measured
    np.testing.assert_allclose(cv.twist[3:], [1.0, 0.0, 0.0], atol=1e-12)


def test_constant_velocity_keeps_the_velocity_along_unobserved_axes():
    dt = 0.1
    turned = se3.rotvec_to_matrix([0.0, 0.0, np.pi / 2])  # body x = world y
    pose = lambda x, y: se3.make_pose(turned, [x, y, 0.0])  # noqa: E731
    cv = ConstantVelocity(True, dt)
    cv.update(pose(0.0, 0.0), 0.0)
    cv.update(pose(0.01, 0.02), dt)  # world velocity (0.1, 0.2) m/s = body (0.2, -0.1)
    np.testing.assert_allclose(cv.twist[3:], [0.2, -0.1, 0.0], atol=1e-12)
    # world y was not observed (a wall along y): a 5 cm correction there moves the pose but
    # not the velocity; the observed world x still updates it
    cv.update(pose(0.04, 0.04 + 0.05), 2 * dt, unobserved=np.array([[0.0], [1.0], [0.0]]))
    np.testing.assert_allclose(cv.twist[3:], [0.2, -0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(cv.predict(3 * dt)[:3, 3], [0.07, 0.11, 0.0], atol=1e-12)
    plain = ConstantVelocity(True, dt)
    plain.update(pose(0.01, 0.02), dt)
    plain.update(pose(0.04, 0.09), 2 * dt)  # the same poses, every axis observed
    np.testing.assert_allclose(plain.twist[3:], [0.7, -0.3, 0.0], atol=1e-12)


def test_local_map_window_drops_cells_no_recent_insert_saw():
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(0, 1, 2000), rng.uniform(0, 1, 2000), np.zeros(2000)]
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(wall, np.array([0.5, 0.5, 1.0]))
    lmap.insert(wall + [2.0, 0.0, 0.0], np.array([2.5, 0.5, 1.0]))
    n_both = len(lmap)
    assert lmap.remove_unseen(2) == 0  # both inserts are within the last two
    lmap.insert(wall + [2.0, 0.0, 0.0], np.array([2.5, 0.5, 1.0]))
    dropped = lmap.remove_unseen(2)  # the first wall was seen only by the oldest insert
    assert dropped > 0 and len(lmap) == n_both - dropped
    assert lmap.points[:, 0].min() >= 2.0
    assert lmap.remove_unseen(0) == 0  # 0 keeps everything


def test_local_map_keyframes_sets_the_window(room_sequence):
    """``odometry.local_map_keyframes``: a window of one keyframe holds only what the last
    keyframe saw; 0 keeps every cell the run's keyframes saw (within MAP_RADIUS)."""
    sizes = {}
    for window in (1, 5, 0):
        odo, results, est, gt = _run(room_sequence, Config().with_overrides({"odometry.local_map_keyframes": window}))
        assert len(odo.keyframes) > 5 and _ate(est, gt) < 0.02, window
        sizes[window] = len(odo.local_map)
    assert sizes[1] < sizes[5] < sizes[0]
    with pytest.raises(voxslam.VoxslamError, match="odometry.local_map_keyframes"):
        Config().with_overrides({"odometry.local_map_keyframes": -1})


# ------------------------------------------------------------------- the localizer
def test_tracks_a_synthetic_room(room_sequence):
    odo, results, est, gt = _run(room_sequence, Config())
    assert results[0].branch == "init" and results[0].map_update is not None
    assert all(r.branch in BRANCHES and set(STAGES) <= set(r.timings) for r in results)
    assert not any(r.flagged for r in results)
    assert _ate(est, gt) < 0.01
    err = np.linalg.norm(est[-1, :3, 3] - gt[-1, :3, 3])
    assert err < 0.02
    kf = [r.index for r in results if r.keyframe]
    assert 2 <= len(kf) < len(results) // 2  # the thesis's keyframe test decides, not every frame
    assert odo.map_updates[0] == 0 and set(odo.map_updates) <= set(kf)


@pytest.mark.parametrize("override", [
    {"odometry.motion_prior": False},
    {"odometry.local_map": False},
    {"odometry.coarse_to_fine": False},  # the plane field's basin suffices (the nearest-point 'colour' default slid: 0.110 m)
    {"odometry.coarse_to_fine": False, "odometry.anisotropic_variance": False},
    {"odometry.robust_kernel": "none"},
    {"odometry.robust_kernel": "huber"},
    {"odometry.depth_weighting": False},
    {"odometry.map_variance": False},
    {"odometry.anisotropic_variance": not Config().odometry.anisotropic_variance},
    {"odometry.failure_checks": False},
    {"odometry.weak_axes": "smooth_prior"},
    {"odometry.weak_axes": "colour"},
    {"odometry.weak_axes": "prior"},
])
def test_each_part_can_be_switched_off(room_sequence, override):
    odo, results, est, gt = _run(room_sequence, Config().with_overrides(override))
    assert _ate(est, gt) < 0.03
    if "odometry.local_map" in override:  # frame-to-frame: every frame replaces the map
        assert len(odo.map_updates) == len(room_sequence)
        last = voxel_centroids(room_sequence[-1].points, odo.voxel_size, 0, odo.max_range)[0]
        assert len(odo.local_map) <= len(last)


def test_motion_prior_is_the_initial_guess(room_sequence):
    on = LocalMapOdometry(Config())
    off = LocalMapOdometry(Config().with_overrides({"odometry.motion_prior": False}))
    for frame in room_sequence[:5]:
        on.step(frame)
        off.step(frame)
    previous = off.pose.copy()
    on.step(room_sequence[5])
    off.step(room_sequence[5])
    np.testing.assert_allclose(off.details["prior"], previous)  # without the prior: the last pose
    # with it the guess is much closer to the registered pose
    gap_on = se3.pose_distance(se3.relative(on.details["prior"], on.pose))[0]
    gap_off = se3.pose_distance(se3.relative(off.details["prior"], off.pose))[0]
    assert gap_on < 0.5 * gap_off


def test_degenerate_and_failed_frames_fall_back_to_the_prior_and_recover(room_sequence):
    odo = LocalMapOdometry(Config())
    for frame in room_sequence[:10]:
        odo.step(frame)
    velocity = odo.motion.twist.copy()

    rng = np.random.default_rng(3)
    wall = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 2.0)])
    prior = odo.motion.predict(room_sequence[10].stamp)
    degenerate = odo.step(Frame(10, room_sequence[10].stamp, wall))  # one plane: translation unconstrained
    assert degenerate.branch == Branch.FALLBACK and degenerate.flagged and degenerate.rejection
    np.testing.assert_allclose(degenerate.pose, prior)
    np.testing.assert_allclose(odo.motion.twist, velocity)  # velocity kept

    junk = rng.uniform(-1, 1, (3000, 3)) + [0, 0, 2.5]  # volume noise: no surface matches it
    bad = odo.step(Frame(11, room_sequence[11].stamp, junk))
    assert bad.branch == "fallback" and bad.flagged and np.isfinite(bad.pose).all()

    empty = odo.step(Frame(12, room_sequence[12].stamp, np.zeros((0, 3))))
    assert empty.branch == "skipped" and empty.flagged and np.isfinite(empty.pose).all()
    nan = odo.step(Frame(13, room_sequence[13].stamp, np.full((500, 3), np.nan)))
    assert nan.branch == "skipped" and np.isfinite(nan.pose).all()

    n_map = len(odo.local_map)
    assert all(r.map_update is None for r in (degenerate, bad, empty, nan)) and len(odo.local_map) == n_map
    rest = [odo.step(f) for f in room_sequence[14:]]  # recovers: tracks the remaining frames
    assert not any(r.flagged for r in rest)
    for r, f in zip(rest, room_sequence[14:]):
        err = np.linalg.norm((room_sequence[0].gt_pose @ r.pose)[:3, 3] - f.gt_pose[:3, 3])
        assert err < 0.03


def test_never_returns_a_non_finite_pose():
    odo = LocalMapOdometry(Config())
    rng = np.random.default_rng(5)
    for i in range(12):
        pts = rng.normal(0, 1, (rng.integers(0, 400), 3)) * rng.choice([1e-3, 1.0, 1e3])
        if i % 3 == 0 and len(pts):
            pts[rng.integers(0, len(pts))] = np.inf
        res = odo.step(Frame(i, i / 30.0, pts))
        assert np.isfinite(res.pose).all() and res.pose.shape == (4, 4)
        np.testing.assert_allclose(res.pose[:3, :3] @ res.pose[:3, :3].T, np.eye(3), atol=1e-9)


# ---------------------------------------------------------------------- real data
@pytest.mark.slow
def test_accuracy_on_the_first_150_frames_of_7scenes(sevenscenes_dir):
    """Real Kinect frames: the odometry alone stays within 2 cm ATE (on all 600 frames it
    measured 0.025 m, KISS-ICP 0.053 m at its best setting)."""
    frames = list(voxslam.open_dataset(sevenscenes_dir, limit=150))
    _, results, est, gt = _run(frames, Config())
    assert not any(r.flagged for r in results)
    assert _ate(est, gt) < 0.02
    rpe = metrics.rpe(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), delta=1)
    assert rpe.translation.max < 0.05


def test_step_diagnostics_are_typed_fields(room_sequence):
    """Branch enum, degenerate axes, colour use and the rejection reason are fields (the
    message is prose for display); the odometry holds no voxel map."""
    odo, results, _, _ = _run(room_sequence[:15], Config())
    assert not any(isinstance(v, (VoxelMap, MapView)) for v in vars(odo).values())
    assert odo.corrects_poses is False and odo.finish().poses is None
    for r in results:
        assert isinstance(r.branch, Branch) and r.branch in BRANCHES
        assert 0 <= r.degenerate_axes <= 3 and (not r.color_moved or r.degenerate_axes > 0)
        assert bool(r.rejection) == (r.branch in (Branch.FALLBACK, Branch.RESET))
        if r.map_update is not None:
            np.testing.assert_allclose(r.map_update.pose, r.pose)
            np.testing.assert_allclose(se3.transform_points(r.pose, r.map_update.points_sensor()),
                                       r.map_update.points_world, atol=1e-9)


@pytest.mark.parametrize("angle_deg", [0.0, 60.0])
def test_anisotropic_variance_projects_the_depth_noise_on_the_normal(angle_deg):
    """One match, no kernel: the residual's weight is 1 / variance. Isotropic: the axial
    variance whatever the angle; anisotropic: axial x cos^2(normal, ray) + lateral."""
    from voxslam.localization.odometry.local_map import _point_to_plane_system
    a = np.radians(angle_deg)
    src = np.array([[0.0, 0.0, 2.0]])                 # on the optical axis, 2 m away
    normal = np.array([[np.sin(a), 0.0, -np.cos(a)]])  # tilted by angle_deg from the ray
    axial, lateral, map_var = np.array([4e-4]), np.array([1e-5]), np.array([2e-6])

    def weight(anisotropic):
        hess = _point_to_plane_system(src, np.eye(3), np.zeros(3), np.array([0]), src.copy(), normal, map_var,
                                      0, 1.0, axial, 0.0, anisotropic, lateral)[0]
        return np.trace(hess[3:, 3:])                # w n n^T with |n| = 1

    c2 = np.cos(a) ** 2
    assert weight(False) == pytest.approx(1.0 / (axial[0] + map_var[0]))
    assert weight(True) == pytest.approx(1.0 / (axial[0] * c2 + lateral[0] + map_var[0]))


# ------------------------------------------------- stability building blocks (issue 13)
def test_grid_offset_keeps_quantized_depth_off_the_cell_faces():
    """Depth quantized to 5 mm steps: every tenth level lies on a face of the 5 cm grid, so a
    last-digit change moves points between cells; on the shifted grid it moves none."""
    from voxslam.localization.odometry.local_map import GRID_OFFSET
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(-1, 1, 20000), rng.uniform(-1, 1, 20000),
                           np.round(rng.uniform(0.5, 3.0, 20000) / 0.005) * 0.005])
    nudged = pts + rng.choice([-1e-9, 1e-9], pts.shape)
    plain = voxel_centroids(pts, 0.05)
    np.testing.assert_array_equal(voxel_centroids(pts, 0.05, offset=(0, 0, 0))[0], plain[0])  # bit-identical
    assert len(voxel_centroids(nudged, 0.05)[0]) != len(plain[0])
    shifted, nudged_shifted = voxel_centroids(pts, 0.05, offset=GRID_OFFSET), voxel_centroids(nudged, 0.05,
                                                                                               offset=GRID_OFFSET)
    np.testing.assert_array_equal(shifted[1], nudged_shifted[1])
    np.testing.assert_allclose(shifted[0], nudged_shifted[0], atol=1e-8)
    # the map uses the same shifted cells: each centroid falls into its own map cell
    lmap = LocalMap(0.05, 0.1, grid_offset=GRID_OFFSET)
    assert lmap.insert(shifted[0], np.zeros(3)) == len(shifted[0])
    with pytest.raises(voxslam.VoxslamError, match="grid offset"):
        voxel_centroids(pts, 0.05, offset=(0.1, 0.2))


def _noisy_floor(rng, noise=0.002, size=2.0, n=40000):
    return np.column_stack([rng.uniform(0, size, n), rng.uniform(0, size, n), rng.normal(0, noise, n)])


def _field_residual(lmap, point):
    """The plane-field residual at one world point (no kernel, unit variance): sign from g."""
    from voxslam.localization.odometry.local_map import plane_field_system
    hess, grad, _, sq, n = plane_field_system(point[None], np.eye(4), lmap, "none", 1.0, np.ones(1),
                                              map_variance=False)
    return np.sign(grad[5]) * np.sqrt(sq) if n else np.nan


def test_plane_field_is_the_plane_distance_and_continuous():
    rng = np.random.default_rng(5)
    flat = LocalMap(0.05, 0.1)
    flat.insert(np.column_stack([rng.uniform(0, 2, 40000), rng.uniform(0, 2, 40000), np.zeros(40000)]),
                np.array([1.0, 1.0, 1.5]))
    for h in (-0.02, 0.004, 0.03):  # on a noise-free plane: the signed distance, exactly
        assert _field_residual(flat, np.array([0.93, 1.21, h])) == pytest.approx(h, abs=1e-9)
    # along a line through 10 cells of a noisy floor, 10 um apart: the nearest map point's
    # plane distance jumps by millimetres where the match changes; the field does not
    noisy = LocalMap(0.05, 0.1)
    noisy.insert(_noisy_floor(rng), np.array([1.0, 1.0, 1.5]))
    line = np.column_stack([np.linspace(0.5, 1.0, 50001), np.full(50001, 0.77), np.full(50001, 0.01)])
    field = np.array([_field_residual(noisy, p) for p in line[::10]])
    idx, _ = noisy.nearest(line[::10], 0.075)
    nearest = np.einsum("ij,ij->i", line[::10] - noisy.points_view[idx], noisy.normals_view[idx])
    assert np.isfinite(field).all()
    assert np.abs(np.diff(nearest)).max() > 1e-3
    assert np.abs(np.diff(field)).max() < 1e-4


def test_plane_field_registration_converges_to_the_true_pose():
    from voxslam.localization.odometry.localizer import register_to_map
    rng = np.random.default_rng(6)
    world = _room_points(rng, spacing=0.02)
    truth = _look_pose(np.array([0.2, -0.3, 1.4]), 30.0)
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(world, truth[:3, 3])
    sensor = _view(world, truth)
    init = se3.make_pose(se3.rotvec_to_matrix(np.radians([0.6, -0.4, 0.8])) @ truth[:3, :3],
                         truth[:3, 3] + [0.012, -0.01, 0.008])
    reg = register_to_map([(sensor, np.full(len(sensor), 4e-6), 0.075, 0.015)], lmap, init, plane_field=True,
                          max_iterations=30)
    dist, angle = se3.pose_distance(se3.relative(truth, reg.transformation))
    assert reg.valid and dist < 1e-3 and angle < 0.05


def test_soft_prior_decides_only_what_the_data_leaves_free():
    """On a floor alone the translation along x and y is unobservable: with the soft prior
    the pose takes the prior's x, y there; the height comes from the data either way."""
    from voxslam.localization.odometry.localizer import register_to_map
    rng = np.random.default_rng(8)
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(_noisy_floor(rng, noise=0.0), np.array([1.0, 1.0, 1.5]))
    sensor = _noisy_floor(rng, noise=0.0, size=1.5, n=5000) + [0.25, 0.25, 0.0]
    prior = np.eye(4)
    start = se3.make_pose(np.eye(3), [0.02, -0.015, 0.01])  # off the prior along x, y and z
    stage = [(sensor, np.full(len(sensor), 4e-6), 0.075, 0.015)]
    free = register_to_map(stage, lmap, start, max_iterations=30)
    held = register_to_map(stage, lmap, start, max_iterations=30, prior=prior, prior_weight=0.01)
    assert abs(free.transformation[2, 3]) < 1e-4 and abs(held.transformation[2, 3]) < 1e-4
    np.testing.assert_allclose(free.transformation[:2, 3], start[:2, 3], atol=1e-4)  # nothing moves them
    np.testing.assert_allclose(held.transformation[:2, 3], prior[:2, 3], atol=1e-4)  # the prior does


def test_step_sensitivity_measures_one_step_at_a_time(room_sequence):
    from voxslam.localization.sensitivity import step_sensitivity
    frames = room_sequence[:6]
    none = step_sensitivity(frames, Config(), sigma=0.0, seeds=(1, 2))
    assert none.shape == (5, 2) and (none == 0).all()   # an unjittered copy steps exactly as the original
    some = step_sensitivity(frames, Config(), sigma=1e-5)  # the default: a registration continuous in its input
    assert some.shape == (5, 3) and (some > 0).all() and some.max() < 1e-3


# ------------------------------------------------------------------ the intensity field
def _checker_floor(n: int = 6000, seed: int = 0):
    """Points of the floor z = 0 (x, y in [0, 1] m) with a 0.25 m luma checker (0.35 / 0.75)."""
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(0, 1, n), rng.uniform(0, 1, n), np.zeros(n)]
    luma = np.where((np.floor(pts[:, 0] / 0.25) + np.floor(pts[:, 1] / 0.25)) % 2 > 0, 0.35, 0.75)
    return pts, luma


def test_voxel_centroids_average_values_per_cell():
    pts = np.array([[0.01, 0.01, 1.0], [0.02, 0.03, 1.0], [0.31, 0.0, 1.0]])
    cent, counts, means = voxel_centroids(pts, 0.1, values=np.array([0.2, 0.4, 0.9]))
    np.testing.assert_allclose(means, [0.3, 0.9])
    np.testing.assert_array_equal(counts, [2, 1])
    plain = voxel_centroids(pts, 0.1)
    np.testing.assert_array_equal(plain[0], cent)  # the values do not change the centroids
    with pytest.raises(InputError, match="values"):
        voxel_centroids(pts, 0.1, values=np.zeros(2))
    holes = voxel_centroids(pts, 0.1, values=np.array([np.nan, 0.4, np.nan]))[2]
    assert holes[0] == 0.4 and np.isnan(holes[1])  # unknown values are left out of the mean


def test_local_map_keeps_intensity_and_its_tangent_gradient():
    pts, luma = _checker_floor()
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(pts, np.array([0.5, 0.5, 1.0]), None, luma)
    assert np.isfinite(lmap.intensities).all() and 0.35 - 1e-9 <= lmap.intensities.min() <= lmap.intensities.max() <= 0.75 + 1e-9
    grad = lmap.intensity_gradients
    np.testing.assert_allclose(grad[:, 2], 0.0, atol=1e-9)  # on the floor's plane
    # next to the tile edge x = 0.25 (from dark 0.35 to bright 0.75 is a rise along -x ... here
    # the tile [0, 0.25) x [0, 0.25) is bright, [0.25, 0.5) dark): the gradient points into the bright side
    q = lmap.points
    near = (np.abs(q[:, 0] - 0.25) < 0.04) & (q[:, 1] > 0.05) & (q[:, 1] < 0.2)
    assert near.sum() > 3 and (grad[near, 0] < -1.0).all()
    interior = (np.abs(q[:, 0] - 0.125) < 0.03) & (np.abs(q[:, 1] - 0.125) < 0.03)
    np.testing.assert_allclose(grad[interior], 0.0, atol=1e-9)  # flat colour: no gradient
    unlit = LocalMap(0.05, 0.1)
    unlit.insert(pts, np.array([0.5, 0.5, 1.0]))
    assert np.isnan(unlit.intensities).all()  # no colour given: none invented
    holed = LocalMap(0.05, 0.1)
    one_cell = np.array([[0.01, 0.01, 0.0], [0.02, 0.02, 0.0], [0.03, 0.01, 0.0]])
    holed.insert(one_cell, np.array([0.0, 0.0, 1.0]), None, np.array([0.2, np.nan, 0.4]))
    np.testing.assert_allclose(holed.intensities, [0.3])  # an unknown intensity is left out of the mean


def test_photometric_residual_gradient_matches_finite_differences():
    from voxslam.localization.odometry.local_map import plane_field_system
    from voxslam.localization.odometry.gauss_newton import left_update
    pts, luma = _checker_floor(20000)
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(pts, np.array([0.5, 0.5, 1.0]), None, luma)
    src, src_luma = _checker_floor(3000, seed=1)
    src, src_luma = src[(src[:, :2] > 0.1).all(1) & (src[:, :2] < 0.9).all(1)], None
    src_luma = np.where((np.floor(src[:, 0] / 0.25) + np.floor(src[:, 1] / 0.25)) % 2 > 0, 0.35, 0.75)
    pose = se3.make_pose(np.eye(3), [0.012, -0.007, 0.001])
    var = np.full(len(src), 1e-6)

    def colour_part(p):  # (gradient, cost) of the photometric term alone
        with_c = plane_field_system(src, p, lmap, "none", 1.0, var, False, 0.0, None, src_luma, 0.02, 10.0)
        without = plane_field_system(src, p, lmap, "none", 1.0, var, False, 0.0, None, None)
        return with_c[1] - without[1], with_c[2] - without[2]

    grad, _ = colour_part(pose)
    assert np.abs(grad[3:5]).max() > 0  # the checker pulls along x and y, which the floor's geometry leaves free
    fd = np.zeros(6)
    for k in (3, 4):
        e = np.zeros(6)
        e[k] = 1e-5
        fd[k] = (colour_part(left_update(e, pose))[1] - colour_part(left_update(-e, pose))[1]) / 4e-5
    np.testing.assert_allclose(grad[3:5], fd[3:5], rtol=0.15)  # Gauss-Newton's gradient is the cost's (weights held)
    # and a Gauss-Newton step from the offset pose moves back towards the truth along x and y
    hess, g = plane_field_system(src, pose, lmap, "cauchy", 0.1, var, False, 0.0, None, src_luma, 0.02, 0.1)[:2]
    step = np.linalg.lstsq(hess + 1e-9 * np.eye(6), -g, rcond=None)[0]
    assert step[3] < 0 and step[4] > 0


def test_cell_cache_gives_the_same_bits_across_iterations():
    """The scratch of a registration's surrounding map cells (reused from one Gauss-Newton
    iteration to the next) changes no bit of the system, also once points move into other
    cells and after the map changed (an insert adds cells, a removal renumbers them); a
    scratch of another size is refused."""
    from voxslam.localization.odometry.local_map import CellCache, plane_field_system
    pts, luma = _checker_floor(20000)
    lmap = LocalMap(0.05, 0.1)
    lmap.insert(pts[pts[:, 0] < 0.6], np.array([0.5, 0.5, 1.0]), None, luma[pts[:, 0] < 0.6])
    src, src_luma = _checker_floor(3000, seed=1)
    var = np.full(len(src), 1e-6)
    cells = CellCache(len(src))

    def same_bits(pose):
        fresh = plane_field_system(src, pose, lmap, "cauchy", 0.1, var, True, 0.0, None, src_luma)
        cached = plane_field_system(src, pose, lmap, "cauchy", 0.1, var, True, 0.0, None, src_luma, cells=cells)
        for a, b in zip(fresh, cached):
            assert np.array_equal(a, b)
        return fresh[4]

    for shift in ([0.0, 0.0, 0.0], [0.0004, -0.0003, 0.0], [0.03, 0.02, 0.001], [0.03, 0.02, 0.001]):
        assert same_bits(se3.make_pose(np.eye(3), shift)) > 1000  # the points lie on the map
    before = same_bits(np.eye(4))
    lmap.insert(pts[pts[:, 0] >= 0.6], np.array([0.5, 0.5, 1.0]), None, luma[pts[:, 0] >= 0.6])
    assert same_bits(np.eye(4)) > before  # the new cells are found, not the old slots reused
    lmap.remove_far(np.array([0.2, 0.2, 0.0]), 0.4)
    assert 0 < same_bits(np.eye(4)) < before
    with pytest.raises(InputError, match="CellCache"):
        plane_field_system(src, np.eye(4), lmap, "cauchy", 0.1, var, cells=CellCache(len(src) - 1))


def test_unknown_colours_do_not_break_the_registration(room_sequence):
    """Points whose colour is NaN (a driver's invalid pixels) have no photometric residual; the
    frame still registers as without colour."""
    frames = room_sequence[:8]
    rng = np.random.default_rng(5)
    holed = []
    for f in frames:
        colors = np.full((len(f.points), 3), 0.5) if f.colors is None else f.colors.copy()
        colors[rng.random(len(colors)) < 0.2] = np.nan
        holed.append(Frame(f.index, f.stamp, f.points, colors=colors, gt_pose=f.gt_pose))
    odo, results, est, gt = _run(holed, Config())
    assert not any(r.flagged for r in results)
    assert _ate(est, gt) < 0.01
    assert np.isfinite(odo.local_map.intensities).mean() > 0.9  # the cells keep their known pixels' luma


def test_plane_field_and_normals_are_the_same_bits_on_one_and_two_threads():
    """The per-point passes run on numba's threads; the sums are taken in point order on one."""
    import numba

    from voxslam.localization.odometry.local_map import CHUNK, plane_field_system
    pts, luma = _checker_floor(20000)
    rng = np.random.default_rng(8)
    pts = pts + rng.normal(0.0, 0.002, pts.shape)  # normals and field not trivially flat
    src, src_luma = _checker_floor(4 * CHUNK + 37, seed=2)  # several tasks, the last one short
    pose = se3.make_pose(se3.rotvec_to_matrix([0.002, -0.003, 0.004]), [0.012, -0.007, 0.004])
    var = np.full(len(src), 1e-6)
    before = numba.get_num_threads()
    out = {}
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            lmap = LocalMap(0.05, 0.1)
            lmap.insert(pts, np.array([0.5, 0.5, 1.0]), None, luma)
            system = plane_field_system(src, pose, lmap, "tukey", 0.015, var, True, 0.0, None, src_luma)
            out[threads] = (lmap.normals, lmap.intensity_gradients, *system)
    finally:
        numba.set_num_threads(before)
    (a, b) = out.values()
    assert a[-1] > 0.8 * len(src)  # most points kept
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
