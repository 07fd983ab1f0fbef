"""Loop closure: the pose graph's robust optimiser, loop verification, the wrapper on a drifted
synthetic sequence, the false-loop audit, and "off = identical to the base localizer".

The synthetic world is a furnished room sampled densely; frames are the points inside a
pinhole-like frustum (camera frame: x right, y down, z forward). The "odometry" is ground
truth with a deterministic drift (:class:`voxslam.loops.DriftingGroundTruth`: a heading
bias and a scale error), so the effect of loop closure is measured against a known truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from voxslam import pipeline

from voxslam.core import se3
from voxslam.core.config import Config, load_config
from voxslam.core.frame import Frame
from voxslam.pipeline import make_localizer
from voxslam.loops import (
    DriftingGroundTruth,
    LoopClosingLocalizer,
    LoopRecord,
    LoopStatus,
    PoseGraph,
    loop_candidates,
    make_node_cloud,
    propagate_corrections,
    verify_loop,
)
from voxslam.loops.graph import information_matrix
from voxslam.validation.loop_audit import false_loops, loop_error
from voxslam.validation.metrics import ate

#: world_T_camera rotation of a camera looking along world +x with world z up
LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
X0, X1, Y0, Y1, Z0, Z1 = -2.463, 2.538, -2.441, 2.466, 0.012, 2.487


def _plane(rng, density, origin, u, v):
    origin, u, v = map(np.asarray, (origin, u, v))
    n = int(np.linalg.norm(np.cross(u, v)) * density)
    a, b = rng.random((2, n))
    return origin + a[:, None] * u + b[:, None] * v


def _box(rng, density, lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ex, ey, ez = np.diag(hi - lo)
    faces = [(lo, ex, ey), (lo + ez, ex, ey), (lo, ex, ez), (lo + ey, ex, ez), (lo, ey, ez), (lo + ex, ey, ez)]
    return np.vstack([_plane(rng, density, o, u, v) for o, u, v in faces])


def room() -> np.ndarray:
    """A 5 x 4.9 x 2.5 m room with boxes along the walls (~100k surface points)."""
    rng = np.random.default_rng(0)
    d = 700.0
    sx, sy, sz = X1 - X0, Y1 - Y0, Z1 - Z0
    return np.vstack([
        _plane(rng, d, [X0, Y0, Z0], [sx, 0, 0], [0, sy, 0]),
        _plane(rng, d, [X0, Y0, Z1], [sx, 0, 0], [0, sy, 0]),
        _plane(rng, d, [X1, Y0, Z0], [0, sy, 0], [0, 0, sz]),
        _plane(rng, d, [X0, Y0, Z0], [0, sy, 0], [0, 0, sz]),
        _plane(rng, d, [X0, Y1, Z0], [sx, 0, 0], [0, 0, sz]),
        _plane(rng, d, [X0, Y0, Z0], [sx, 0, 0], [0, 0, sz]),
        _box(rng, d, [1.31, -1.03, Z0], [1.97, -0.28, 0.91]),
        _box(rng, d, [1.72, 0.79, Z0], [2.33, 1.61, 1.57]),
        _box(rng, d, [0.52, 1.47, Z0], [1.04, 2.18, 0.53]),
        _box(rng, d, [0.96, -2.13, 0.71], [1.78, -1.62, 1.13]),
        _box(rng, d, [-2.0, 1.2, Z0], [-1.4, 1.9, 0.8]),
        _box(rng, d, [-1.9, -1.8, Z0], [-1.2, -1.3, 1.2]),
        _box(rng, d, [-0.6, -2.3, 0.4], [0.3, -2.0, 1.6]),
    ])


@pytest.fixture(scope="module")
def world() -> np.ndarray:
    return room()


def view(world_pts: np.ndarray, pose: np.ndarray, max_range: float = 5.0) -> np.ndarray:
    p = se3.transform_points(se3.inverse(pose), world_pts)
    z = p[:, 2]
    keep = (z > 0.3) & (z < max_range) & (np.abs(p[:, 0]) < 0.55 * z) & (np.abs(p[:, 1]) < 0.42 * z)
    return p[keep]


def circle_path(n: int, radius: float = 0.8, turns: float = 1.0, pitch_deg: float = 30.0) -> np.ndarray:
    """Camera at 1.2 m height on a circle, looking outwards and ``pitch_deg`` down (walls,
    floor and furniture in view); ``turns=1`` returns to the start."""
    pitch = se3.rotvec_to_matrix([-np.radians(pitch_deg), 0, 0])
    poses = []
    for k in range(n):
        phi = 2 * np.pi * turns * k / (n - 1) if turns else 0.0
        rz = se3.rotvec_to_matrix([0, 0, phi])
        poses.append(se3.make_pose(rz @ LOOK_X @ pitch, [radius * np.cos(phi), radius * np.sin(phi), 1.2]))
    return np.array(poses)


def there_and_back_path(n: int, length: float = 2.4, pitch_deg: float = 30.0) -> np.ndarray:
    """Along +x looking at the +y wall, then back along -x looking at the -y wall: the
    positions revisit, the views never overlap."""
    pitch = se3.rotvec_to_matrix([-np.radians(pitch_deg), 0, 0])
    half = n // 2
    out = []
    for k in range(n):
        if k < half:
            x, yaw = -length / 2 + length * k / (half - 1), np.pi / 2
        else:
            x, yaw = length / 2 - length * (k - half) / (n - half - 1), -np.pi / 2
        out.append(se3.make_pose(se3.rotvec_to_matrix([0, 0, yaw]) @ LOOK_X @ pitch, [x, 0.0, 1.2]))
    return np.array(out)


def make_frames(world_pts, poses):
    return [Frame(i, i / 30.0, view(world_pts, p), gt_pose=p) for i, p in enumerate(poses)]


def DriftingOdometry(yaw_deg_per_m: float = 1.5, scale_error: float = 0.01) -> DriftingGroundTruth:
    """The test's drifting odometry: ground-truth motion, 1.5 deg/m heading bias about the
    scene 2 m ahead, 1 % scale error."""
    return DriftingGroundTruth(yaw_deg_per_m=yaw_deg_per_m, scale_error=scale_error, up=(0, 0, 1), pivot_depth=2.0,
                               map_every=5, voxel_size=0.0)


def loop_config(**overrides) -> Config:
    cfg = Config()
    return dataclasses.replace(cfg, loop_closure=dataclasses.replace(cfg.loop_closure, **overrides))


def ate_rmse(poses, gt) -> float:
    return ate(np.asarray(poses), np.asarray(gt)).rmse


# ------------------------------------------------------------------ the pose graph
def _chain_graph(truth: np.ndarray, odometry: np.ndarray) -> PoseGraph:
    g = PoseGraph()
    for p in odometry:
        g.add_node(p)
    info = np.diag([400.0, 400.0, 400.0, 1000.0, 1000.0, 1000.0])
    for k in range(1, len(odometry)):
        g.add_edge(k, k - 1, se3.inverse(odometry[k - 1]) @ odometry[k], info)
    return g


def _square_loop(n: int = 16):
    """Truth: a square loop of ``n`` poses; odometry: the same steps with a yaw bias."""
    truth, odo = [np.eye(4)], [np.eye(4)]
    step = se3.make_pose(se3.rotvec_to_matrix([0, 0, 2 * np.pi / n]), [0.3, 0, 0])
    bias = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.radians(1.0)]), [0.01, 0, 0])
    for _ in range(n - 1):
        truth.append(truth[-1] @ step)
        odo.append(odo[-1] @ step @ bias)
    return np.array(truth), np.array(odo)


def test_correct_loop_edge_reduces_graph_error():
    truth, odo = _square_loop()
    g = _chain_graph(truth, odo)
    n = len(truth)
    info = np.diag([400.0, 400.0, 400.0, 1000.0, 1000.0, 1000.0])
    g.add_edge(n - 1, 0, se3.inverse(truth[0]) @ truth[n - 1], info, loop=True)
    res = g.optimize(max_correspondence_distance=0.075)
    assert res.kept.all()
    before = np.linalg.norm(odo[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    after = np.linalg.norm(res.poses[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    assert after < 0.3 * before
    np.testing.assert_allclose(res.poses[0], odo[0], atol=1e-9)        # the reference node stays


def test_wrong_loop_edge_is_pruned_by_the_robust_optimizer():
    truth, odo = _square_loop()
    g = _chain_graph(truth, odo)
    n = len(truth)
    info = np.diag([400.0, 400.0, 400.0, 1000.0, 1000.0, 1000.0])
    g.add_edge(n - 1, 0, se3.inverse(truth[0]) @ truth[n - 1], info, loop=True)          # correct
    wrong = se3.inverse(truth[0]) @ truth[n // 2] @ se3.make_pose(None, [0.8, -0.5, 0.0])
    g.add_edge(n // 2, 0, wrong, info, loop=True)                                      # 1 m off
    res = g.optimize(max_correspondence_distance=0.075, edge_prune_threshold=0.25)
    assert list(res.kept[-2:]) == [True, False]
    assert res.confidence[-1] < 0.25 < res.confidence[-2]
    after = np.linalg.norm(res.poses[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    before = np.linalg.norm(odo[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    assert after < 0.3 * before                                # the wrong edge did not bend the graph


def test_graph_without_loops_is_unchanged():
    truth, odo = _square_loop(8)
    res = _chain_graph(truth, odo).optimize()
    np.testing.assert_array_equal(res.poses, odo)


# ------------------------------------------------------------------ verification
@pytest.fixture(scope="module")
def clouds(world):
    """Node clouds of the same place seen twice, and of a place elsewhere."""
    cfg = Config()
    a_pose = circle_path(40)[0]
    b_pose = a_pose @ se3.make_pose(se3.rotvec_to_matrix([0.0, np.radians(4), 0.0]), [0.08, 0.02, 0.15])
    far_pose = se3.make_pose(se3.rotvec_to_matrix([0, 0, np.pi]) @ LOOK_X, [0.5, 0.3, 1.2])  # looks the other way
    mk = lambda p: make_node_cloud(view(world, p), cfg.map.voxel_size)  # noqa: E731
    return {"a": (a_pose, mk(a_pose)), "b": (b_pose, mk(b_pose)), "far": (far_pose, mk(far_pose))}


def _verify(clouds, src, dst, guess, allowance=(0.3, 10.0), **overrides):
    cfg = loop_config(**overrides)
    return verify_loop(clouds[src][1], clouds[dst][1], guess, allowance, cfg.loop_closure,
                       cfg.map.voxel_size, seed=0)


def test_verification_accepts_a_true_loop_and_recovers_the_pose(clouds):
    (pa, _), (pb, _) = clouds["a"], clouds["b"]
    truth = se3.inverse(pa) @ pb                                   # a_T_b
    guess = truth @ se3.make_pose(se3.rotvec_to_matrix([0, np.radians(3), 0]), [0.08, -0.05, 0.04])
    check = _verify(clouds, "b", "a", guess)
    assert check.accepted, check.reason
    err_m, err_deg = se3.pose_distance(se3.inverse(truth) @ check.transformation)
    assert err_m < 0.02 and err_deg < 1.0
    assert check.information.shape == (6, 6) and check.information[5, 5] > 100


def test_verification_rejects_places_that_do_not_overlap(clouds):
    (pa, _), (pf, _) = clouds["a"], clouds["far"]
    check = _verify(clouds, "far", "a", se3.inverse(pa) @ pf)
    assert not check.accepted and check.reason


def test_verification_rejects_a_wrong_loop_beyond_the_drift_allowance(clouds):
    """ICP finds the true pose from a guess 0.35 m off, but that is more correction than the
    drift allowance (0.1 m) can explain: rejected."""
    (pa, _), (pb, _) = clouds["a"], clouds["b"]
    truth = se3.inverse(pa) @ pb
    guess = truth @ se3.make_pose(None, [0.0, 0.0, 0.15])
    accepted = _verify(clouds, "b", "a", guess, allowance=(0.3, 10.0))
    rejected = _verify(clouds, "b", "a", guess, allowance=(0.1, 10.0))
    assert accepted.accepted, accepted.reason
    assert not rejected.accepted and "correction" in rejected.reason


def test_verification_rejects_a_single_plane(world):
    """A wall alone cannot fix the translation along it: conditioning rejects it."""
    cfg = Config()
    rng = np.random.default_rng(3)
    wall = _plane(rng, 3000, [X1, Y0, Z0], [0, Y1 - Y0, 0], [0, 0, Z1 - Z0])
    pose = se3.make_pose(LOOK_X, [1.3, 0.0, 1.2])
    cloud = make_node_cloud(view(wall, pose), cfg.map.voxel_size)
    check = verify_loop(cloud, cloud, np.eye(4), (0.3, 10.0), cfg.loop_closure, cfg.map.voxel_size)
    assert not check.accepted and "conditioning" in check.reason


def test_coarse_registration_recovers_a_loop_outside_the_icp_basin(clouds):
    """A guess 0.7 m / 40 deg off: ICP alone fails, FPFH + RANSAC then ICP succeeds."""
    (pa, _), (pb, _) = clouds["a"], clouds["b"]
    truth = se3.inverse(pa) @ pb
    guess = truth @ se3.make_pose(se3.rotvec_to_matrix([0, np.radians(40), 0]), [0.5, 0.0, 0.5])
    never = _verify(clouds, "b", "a", guess, allowance=(1.0, 50.0), coarse="never")
    auto = _verify(clouds, "b", "a", guess, allowance=(1.0, 50.0), coarse="auto")
    assert not never.accepted
    assert auto.accepted and auto.method == "fpfh_ransac+icp", auto.reason
    assert se3.pose_distance(se3.inverse(truth) @ auto.transformation)[0] < 0.03


def test_coarse_registration_is_reproducible_and_seeded(clouds):
    """The FPFH + RANSAC stage is a seeded numpy RANSAC: the same seed gives the same bits
    (Open3D's feature RANSAC does not, even seeded), another seed the same loop."""
    (pa, _), (pb, _) = clouds["a"], clouds["b"]
    truth = se3.inverse(pa) @ pb
    guess = truth @ se3.make_pose(se3.rotvec_to_matrix([0, np.radians(40), 0]), [0.5, 0.0, 0.5])
    cfg = loop_config(coarse="always")
    runs = [verify_loop(clouds["b"][1], clouds["a"][1], guess, (1.0, 50.0), cfg.loop_closure, cfg.map.voxel_size,
                        seed=s) for s in (0, 0, 7)]
    assert all(r.accepted for r in runs), [r.reason for r in runs]
    np.testing.assert_array_equal(runs[0].transformation, runs[1].transformation)
    np.testing.assert_array_equal(runs[0].information, runs[1].information)
    assert se3.pose_distance(se3.inverse(truth) @ runs[2].transformation)[0] < 0.03


def test_ransac_recovers_a_motion_from_correspondences_with_outliers():
    """Half the correspondences wrong: the hypotheses from inliers win, the refit on the
    inliers gives the motion; the same seed gives the same result."""
    from voxslam.loops.ransac import feature_correspondences, ransac_registration
    rng = np.random.default_rng(5)
    src = rng.uniform(-2, 2, (400, 3))
    truth = se3.make_pose(se3.rotvec_to_matrix([0.3, -0.5, 1.2]), [0.4, -1.0, 0.2])
    tgt = se3.transform_points(truth, src) + rng.normal(0, 0.005, src.shape)
    features = rng.normal(size=(400, 33))
    pairs = feature_correspondences(features, features)
    np.testing.assert_array_equal(pairs, np.c_[np.arange(400), np.arange(400)])
    pairs[::2, 1] = rng.permutation(pairs[::2, 1])          # half of them point elsewhere
    a = ransac_registration(src, tgt, pairs, 0.05, seed=3)
    b = ransac_registration(src, tgt, pairs, 0.05, seed=3)
    assert a is not None and 0.45 < a.fitness <= 0.55 and a.iterations < 20000
    assert se3.pose_distance(se3.inverse(truth) @ a.transformation)[0] < 0.005
    np.testing.assert_array_equal(a.transformation, b.transformation)
    assert ransac_registration(src, tgt, pairs[:2], 0.05, seed=3) is None


def test_information_matrix_is_open3d_s_computed_reproducibly():
    import open3d as o3d
    rng = np.random.default_rng(2)
    a = rng.uniform(-2, 2, (3000, 3))
    b = a + rng.normal(0, 0.01, a.shape)
    t = se3.make_pose(None, [0.01, 0.02, -0.01])
    theirs = o3d.pipelines.registration.get_information_matrix_from_point_clouds(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a)), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b)),
        0.05, t)
    ours = information_matrix(a, b, t, 0.05)
    np.testing.assert_allclose(ours, np.asarray(theirs), rtol=1e-9, atol=1e-8)
    np.testing.assert_array_equal(ours, information_matrix(a, b, t, 0.05))


# ------------------------------------------------------------------ detection & correction
def test_candidates_are_far_enough_back_and_near():
    poses = circle_path(30, radius=1.0)
    path = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))])
    cfg = loop_config(min_node_gap=10, search_radius=0.5, drift_per_m=0.0, max_view_angle_deg=30.0)
    assert loop_candidates(poses, path, 5, cfg.loop_closure) == []
    cands = loop_candidates(poses, path, 29, cfg.loop_closure)
    assert cands and cands[0] == 0 and all(j <= 19 for j in cands)


def test_propagate_corrections_keeps_poses_relative_to_their_keyframe():
    rng = np.random.default_rng(1)
    frames = np.array([se3.make_pose(se3.rotvec_to_matrix(rng.normal(0, 0.2, 3)), rng.normal(0, 1, 3))
                       for _ in range(6)])
    nodes = np.array([0, 0, 0, 1, 1, 1])
    before = frames[[0, 3]]
    fix = se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.3]), [0.5, 0, 0])
    after = np.array([before[0], fix @ before[1]])
    out = propagate_corrections(frames, nodes, before, after)
    np.testing.assert_allclose(out[:3], frames[:3], atol=1e-12)
    np.testing.assert_allclose(out[3:], np.einsum("ij,njk->nik", fix, frames[3:]), atol=1e-12)


def test_corrections_between_keyframes_blend_without_a_step():
    """With the keyframes' frames given, the frames between two keyframes blend their
    corrections by the path covered: keyframes keep their own, a uniform correction stays
    rigid, and no frame-to-frame step exceeds the largest odometry step by much."""
    n = 31
    frames = np.array([se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.01 * i]), [0.01 * i, 0.0, 0.0]) for i in range(n)])
    nodes = np.repeat([0, 1, 2], [10, 10, 11])
    starts = np.array([0, 10, 20])
    before = frames[starts]
    fixes = [np.eye(4), se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.02]), [0.0, 0.03, 0.0]),
             se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.03]), [0.0, 0.05, 0.01])]
    after = np.array([f @ b for f, b in zip(fixes, before)])
    out = propagate_corrections(frames, nodes, before, after, starts)
    np.testing.assert_allclose(out[starts], after, atol=1e-12)              # keyframes: their own correction
    np.testing.assert_allclose(out[20:], np.einsum("ij,njk->nik", fixes[2], frames[20:]), atol=1e-12)  # after the last
    piecewise = propagate_corrections(frames, nodes, before, after)
    step = lambda p: np.linalg.norm(np.diff(p[:, :3, 3], axis=0), axis=1)
    assert step(piecewise).max() > 0.03                                     # the step at keyframe 10 (3 cm)
    assert step(out).max() < 0.01 + 0.004                                   # the odometry's 1 cm plus the blend
    mid = out[5]                                                            # halfway: half of keyframe 1's correction
    np.testing.assert_allclose(mid[:3, 3], 0.5 * (frames[5][:3, 3] + (fixes[1] @ frames[5])[:3, 3]), atol=1e-12)
    rigid = propagate_corrections(frames, nodes, before, np.array([fixes[1] @ b for b in before]), starts)
    np.testing.assert_allclose(rigid, np.einsum("ij,njk->nik", fixes[1], frames), atol=1e-12)


def test_loop_error_and_false_loops():
    gi = se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.4]), [1.0, 0.5, 0.0])
    gj = se3.make_pose(None, [0.9, 0.4, 0.1])
    truth = se3.inverse(gj) @ gi
    assert loop_error(truth, gi, gj) == pytest.approx((0.0, 0.0), abs=1e-9)
    off = truth @ se3.make_pose(None, [0.0, 0.12, 0.0])
    assert loop_error(off, gi, gj)[0] == pytest.approx(0.12)
    turned = truth @ se3.make_pose(se3.rotvec_to_matrix([np.radians(6), 0, 0]))
    gt = np.array([gj, gi])
    recs = [LoopRecord(pos_i=1, pos_j=0, status=LoopStatus.ACCEPTED, transformation=t) for t in (truth, off, turned)]
    recs.append(LoopRecord(pos_i=1, pos_j=0, status=LoopStatus.REJECTED, transformation=off))
    bad = false_loops(recs, gt)
    assert len(bad) == 2 and bad[0].error_m == pytest.approx(0.12) and bad[1].error_deg == pytest.approx(6.0)
    assert bad[0].record is recs[1] and len(false_loops(recs, gt, accepted_only=False)) == 3


# ------------------------------------------------------------------ the wrapper
@pytest.fixture(scope="module")
def loop_sequence(world):
    poses = circle_path(64, radius=0.8)
    return poses, make_frames(world, poses)


@pytest.fixture(scope="module")
def loop_run(loop_sequence):
    """The drifted loop; its first frame is empty (flagged, no keyframe): frames before the
    first graph node must still be corrected consistently."""
    poses, frames = loop_sequence
    frames = [dataclasses.replace(frames[0], points=np.zeros((0, 3)))] + frames[1:]
    loc = LoopClosingLocalizer(DriftingOdometry(), loop_config())
    return pipeline.run(frames, loc.config, localizer=loc, progress=False, with_reference=False)


def test_a_correct_loop_reduces_the_error_of_a_drifted_sequence(loop_sequence, loop_run):
    poses, _ = loop_sequence
    r = loop_run
    before = ate_rmse(r.loops.poses_before_loops, poses)
    after = ate_rmse(r.trajectory.poses, poses)
    assert r.loops.accepted >= 1 and r.loops.accepted == len(r.loops.accepted_loops())
    assert r.loops.accepted + r.loops.rejected == len(r.loops.loops)
    assert after < 0.5 * before, (before, after)
    assert false_loops(r.loops.loops, poses) == []
    assert len(r.trajectory) == len(poses) == len(r.loops.poses_before_loops)
    for rec in r.loops.loops:
        assert isinstance(rec, LoopRecord) and isinstance(rec.status, LoopStatus)
        if rec.status == LoopStatus.ACCEPTED:
            assert rec.frame_i - rec.frame_j > 20 and rec.fitness >= 0.6


def test_the_map_is_rebuilt_from_corrected_poses(loop_sequence, loop_run, world):
    """The rebuilt map lies closer to the true surface than the drifted odometry's map."""
    from voxslam.validation.metrics.map_errors import chamfer

    poses, _ = loop_sequence
    r = loop_run
    before = se3.transform_points(poses[0], r.loops.map_before_loops.occupied_centers())
    after = se3.transform_points(poses[0], r.map.occupied_centers())
    assert r.map is not r.loops.map_before_loops
    assert chamfer(after, world).accuracy_m < 0.7 * chamfer(before, world).accuracy_m


def test_no_loop_when_places_do_not_overlap(world):
    """The path revisits its positions looking the other way: with every candidate filter
    open (any view angle), candidates are found, but none is accepted."""
    poses = there_and_back_path(40)
    frames = make_frames(world, poses)
    cfg = loop_config(max_view_angle_deg=180.0, min_node_gap=4)
    loc = LoopClosingLocalizer(DriftingOdometry(yaw_deg_per_m=0.4), cfg)
    r = pipeline.run(frames, cfg, localizer=loc, progress=False, with_reference=False)
    assert r.loops.loops or r.loops.candidates_gated > 0     # candidates were considered
    assert r.loops.accepted == 0
    np.testing.assert_array_equal(r.trajectory.poses, np.array(r.loops.poses_before_loops))
    assert r.map is r.loops.map_before_loops                 # nothing to rebuild


def test_loop_closure_off_is_identical_to_the_base_localizer(loop_sequence):
    _, frames = loop_sequence
    frames = frames[:25]
    thesis = load_config("thesis")
    assert not thesis.loop_closure.enabled and Config().loop_closure.enabled
    off = dataclasses.replace(Config(), loop_closure=dataclasses.replace(Config().loop_closure, enabled=False))
    assert not isinstance(make_localizer(off), LoopClosingLocalizer)
    assert isinstance(make_localizer(Config()), LoopClosingLocalizer)
    base = pipeline.run(frames, off, localizer=DriftingOdometry(), progress=False, with_reference=False)
    # the wrapper in "end" mode returns the base's per-frame poses unchanged while running
    wrapped = LoopClosingLocalizer(DriftingOdometry(), loop_config(optimize="end"))
    steps = [wrapped.step(f) for f in frames]
    np.testing.assert_array_equal(np.array([s.pose for s in steps]), base.trajectory.poses)
    # with the thesis localizer: the pipeline's default localizer is the plain thesis one
    from voxslam.localization import ThesisLocalizer

    off_thesis = thesis.with_overrides({"loop_closure.enabled": False})
    a = pipeline.run(frames[:8], off_thesis, progress=False, with_reference=False)
    b = pipeline.run(frames[:8], off_thesis, localizer=ThesisLocalizer(off_thesis), progress=False,
                     with_reference=False)
    np.testing.assert_allclose(a.trajectory.poses, b.trajectory.poses, atol=1e-9)
    assert a.loops is None and "loops_accepted" not in a.metrics()


def test_metrics_report_before_and_after(loop_run):
    m = loop_run.metrics()
    assert m["loops_accepted"] == loop_run.loops.accepted >= 1
    assert m["loops_rejected"] == loop_run.loops.rejected
    assert m["loops_false"] == 0
    assert m["ate_rmse_m"] < 0.5 * m["ate_rmse_before_loops_m"]
    assert 0 < m["loop_closure_time_s"] <= loop_run.wall_time_s


def test_a_wrong_loop_that_passes_verification_is_pruned_in_the_wrapper(world, monkeypatch):
    """Second layer: on a path that closes its loop several times (1.3 turns), the second
    accepted loop has its registered pose corrupted by 0.5 m *after* verification passed. It
    reaches the graph, contradicts the correct loops, and the line process prunes it; the
    correct loops survive and still fix the drift."""
    import voxslam.loops.localizer as L

    poses = circle_path(84, radius=0.8, turns=1.3)
    frames = make_frames(world, poses)
    real, count = L.verify_loop, {"accepted": 0}

    def corrupt_second(*args, **kwargs):
        check = real(*args, **kwargs)
        if check.accepted:
            count["accepted"] += 1
            if count["accepted"] == 2:
                check.transformation = check.transformation @ se3.make_pose(None, [0.4, 0.0, 0.3])
        return check

    monkeypatch.setattr(L, "verify_loop", corrupt_second)
    loc = LoopClosingLocalizer(DriftingOdometry(), loop_config())
    r = pipeline.run(frames, loc.config, localizer=loc, progress=False, with_reference=False)
    statuses = [rec.status for rec in r.loops.loops if rec.method != "none"]
    verified = [st for st in statuses if st in ("accepted", "pruned")]
    assert len(verified) >= 3 and verified[1] == "pruned"
    assert verified.count("pruned") == 1
    assert ate_rmse(r.trajectory.poses, poses) < 0.5 * ate_rmse(r.loops.poses_before_loops, poses)


def test_the_pipeline_rebuilds_the_map_from_the_updates_it_kept(loop_sequence):
    """finish() only reports corrections; the session, which kept every map update because
    the wrapper corrects poses, rebuilds the map with rebuild_map at the corrected poses."""
    from voxslam.loops.correction import rebuild_map

    poses, frames = loop_sequence
    frames = [dataclasses.replace(frames[0], points=np.zeros((0, 3)))] + frames[1:]
    loc = LoopClosingLocalizer(DriftingOdometry(), loop_config())
    session = pipeline.Session(loc, loc.config)
    steps = [session.step(f) for f in frames]
    before = session.map
    fin = session.finish()
    assert fin.rebuild_map and fin.loops.accepted >= 1 and fin.poses.shape == (len(frames), 4, 4)
    assert fin.loops.map_before_loops is before and session.map is not before
    updates = [(k, s.map_update.points_sensor()) for k, s in enumerate(steps) if s.map_update is not None]
    again = rebuild_map(updates, fin.poses, loc.config.map)
    np.testing.assert_array_equal(again.occupied_centers(), session.map.occupied_centers())
