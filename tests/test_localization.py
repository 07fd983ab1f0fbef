"""The thesis localizer: tracking, the branch rules, novelty, bad frames, never-NaN.

A small synthetic world (a room with furniture, sampled densely) is seen by a pinhole-like
frustum from a known trajectory; frames are the visible points in the camera frame
(optical: x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.config import Config, load_config
from voxslam.core.errors import ConfigError, InputError
from voxslam.core.frame import Frame
from voxslam.localization import BRANCHES, STAGES, ThesisLocalizer, novelty_ratio
from voxslam.mapping.voxelmap import MapView, VoxelMap
from voxslam.pipeline import Session, make_localizer
from voxslam.localization.registration import pose_distance

#: world_T_camera rotation of a camera looking along world +x with world z up
LOOK_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _plane(rng, density, origin, u, v):
    origin, u, v = map(np.asarray, (origin, u, v))
    area = np.linalg.norm(np.cross(u, v))
    n = int(area * density)
    a, b = rng.random((2, n))
    return origin + a[:, None] * u + b[:, None] * v


def _box(rng, density, lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    s = hi - lo
    ex, ey, ez = np.diag(s)
    faces = [(lo, ex, ey), (lo + ez, ex, ey), (lo, ex, ez), (lo + ey, ex, ez), (lo, ey, ez), (lo + ex, ey, ez)]
    return np.vstack([_plane(rng, density, o, u, v) for o, u, v in faces])


#: room bounds (m), deliberately not multiples of the 5 cm voxel so the voxel-centre map
#: does not shift every plane by the same half voxel
X0, X1, Y0, Y1, Z0, Z1 = -2.463, 2.538, -2.441, 2.466, 0.012, 2.487


@pytest.fixture(scope="module")
def world() -> np.ndarray:
    """A 5 x 4.9 x 2.5 m room (walls, floor, ceiling) with boxes: ~130k surface points."""
    rng = np.random.default_rng(0)
    d = 1000.0  # points per m^2
    sx, sy, sz = X1 - X0, Y1 - Y0, Z1 - Z0
    pts = [
        _plane(rng, d, [X0, Y0, Z0], [sx, 0, 0], [0, sy, 0]),     # floor
        _plane(rng, d, [X0, Y0, Z1], [sx, 0, 0], [0, sy, 0]),     # ceiling
        _plane(rng, d, [X1, Y0, Z0], [0, sy, 0], [0, 0, sz]),     # wall +x
        _plane(rng, d, [X0, Y0, Z0], [0, sy, 0], [0, 0, sz]),     # wall -x
        _plane(rng, d, [X0, Y1, Z0], [sx, 0, 0], [0, 0, sz]),     # wall +y
        _plane(rng, d, [X0, Y0, Z0], [sx, 0, 0], [0, 0, sz]),     # wall -y
        _box(rng, d, [1.31, -1.03, Z0], [1.97, -0.28, 0.91]),
        _box(rng, d, [1.72, 0.79, Z0], [2.33, 1.61, 1.57]),
        _box(rng, d, [0.52, 1.47, Z0], [1.04, 2.18, 0.53]),
        _box(rng, d, [0.96, -2.13, 0.71], [1.78, -1.62, 1.13]),
    ]
    return np.vstack(pts)


def view(world_pts: np.ndarray, pose: np.ndarray, max_range: float = 5.0) -> np.ndarray:
    """Points of the world inside the camera frustum (no occlusion), camera frame."""
    p = se3.transform_points(se3.inverse(pose), world_pts)
    z = p[:, 2]
    keep = (z > 0.3) & (z < max_range) & (np.abs(p[:, 0]) < 0.55 * z) & (np.abs(p[:, 1]) < 0.42 * z)
    return p[keep]


def trajectory(n: int, step: float = 0.02, yaw_deg: float = 0.3) -> np.ndarray:
    """Camera at 1.2 m height moving along +x from x = -1.5 while turning left slowly."""
    poses = []
    for i in range(n):
        yaw = np.radians(yaw_deg * i)
        rz = se3.rotvec_to_matrix([0, 0, yaw])
        poses.append(se3.make_pose(rz @ LOOK_X, [-1.5 + step * i, 0.1 * np.sin(0.1 * i), 1.2]))
    return np.array(poses)


def frames(world_pts, poses):
    return [Frame(i, i / 30.0, view(world_pts, p), gt_pose=p) for i, p in enumerate(poses)]


def thesis(**overrides) -> Config:
    return load_config("thesis").with_overrides(overrides)


def run(localizer, frame_list):
    """Step ``localizer`` over the frames through a pipeline :class:`Session` (the map's owner)."""
    session = Session(localizer, localizer.config)
    results, details = [], []
    for f in frame_list:
        results.append(session.step(f))
        details.append(dict(localizer.details))
    return results, details


def aligned_errors(results, poses):
    est = np.array([r.pose for r in results])
    aligned = poses[0] @ est            # the first estimate is the identity: put it on gt[0]
    return np.linalg.norm(aligned[:, :3, 3] - poses[:, :3, 3], axis=1)


def check_branch_rules(results, details, check_every):
    """Every branch is what the rules say, given the map updates that happened."""
    last_update = None
    for r, d in zip(results, details):
        assert r.branch in BRANCHES
        assert np.isfinite(r.pose).all()
        rot = r.pose[:3, :3]
        assert np.abs(rot.T @ rot - np.eye(3)).max() < 1e-12      # stays a rotation
        assert set(STAGES) <= set(r.timings)
        if r.branch == "skipped":
            continue
        if last_update is None:
            assert r.branch == "init" and r.keyframe and r.map_update is not None
        else:
            forced = (r.index - last_update) % check_every == 0
            if forced:
                assert r.branch in ("keyframe_check", "new_keyframe"), r
                assert "f2f" not in d
            elif r.branch != "frame_to_frame":
                assert d["f2f_rejected"], r
            if r.branch == "new_keyframe":
                assert r.keyframe and np.isfinite(r.novelty)
            else:
                assert not r.keyframe and r.map_update is None
        if r.map_update is not None:
            last_update = r.index


@pytest.fixture(scope="module")
def thesis_run(world):
    """The thesis configuration over 24 frames: (localizer, poses, results, details)."""
    poses = trajectory(24)
    loc = ThesisLocalizer(thesis())
    results, details = run(loc, frames(world, poses))
    return loc, poses, results, details


def test_tracks_ground_truth_and_follows_the_rules(thesis_run):
    loc, poses, results, details = thesis_run
    check_branch_rules(results, details, 3)
    branches = [r.branch for r in results]
    assert branches[0] == "init"
    assert "frame_to_frame" in branches and "new_keyframe" in branches
    err = aligned_errors(results, poses)
    assert err.max() < 0.05, err
    # keyframes are the frames reported as such, and the map holds content
    assert [k.index for k in loc.keyframes] == [r.index for r in results if r.keyframe]
    assert len(loc.map.occupied_centers()) > 1000
    np.testing.assert_allclose(results[0].pose, np.eye(4))


def test_forced_check_every_third_frame(world):
    poses = trajectory(13)
    # lenient f2f acceptance, no new keyframes: only the forced checks leave f2f
    cfg = thesis(**{"thesis.min_fitness": 0.0, "thesis.max_rmse": 1.0,
                    "keyframe.min_distance": 50.0, "keyframe.min_angle_deg": 180.0})
    results, details = run(ThesisLocalizer(cfg), frames(world, poses))
    branches = [r.branch for r in results]
    expected = ["init"] + ["keyframe_check" if i % 3 == 0 else "frame_to_frame" for i in range(1, 13)]
    assert branches == expected
    assert sum(r.map_update is not None for r in results) == 1      # only the first frame
    assert aligned_errors(results, poses).max() < 0.05


def test_check_every_one_checks_every_frame(world):
    poses = trajectory(5)
    results, _ = run(ThesisLocalizer(thesis(**{"thesis.check_every": 1})), frames(world, poses))
    assert all(r.branch in ("keyframe_check", "new_keyframe") for r in results[1:])


def test_rejected_frame_to_frame_goes_to_the_keyframe_branch(world):
    poses = trajectory(7)
    cfg = thesis(**{"thesis.max_rmse": 1e-6})          # no real match is that good
    results, details = run(ThesisLocalizer(cfg), frames(world, poses))
    check_branch_rules(results, details, 3)
    for r, d in zip(results[1:], details[1:]):
        assert r.branch in ("keyframe_check", "new_keyframe")
        if "f2f" in d:
            assert "rmse" in d["f2f_rejected"]
    assert aligned_errors(results, poses).max() < 0.05


def test_step_thresholds_reject_big_steps(world):
    poses = trajectory(4, step=0.08)                           # 8 cm per frame > 6 cm
    results, details = run(ThesisLocalizer(thesis()), frames(world, poses))
    assert results[1].branch != "frame_to_frame"
    assert "step" in details[1]["f2f_rejected"]


def test_new_keyframes_when_motion_exceeds_the_threshold(world):
    # pure translation 2 cm/frame, checks every 3rd frame, lenient f2f: motion from the
    # keyframe at the checks is 6 cm, 12 cm, ... so a new keyframe every 6 frames
    poses = trajectory(13, step=0.02, yaw_deg=0.0)
    cfg = thesis(**{"thesis.min_fitness": 0.0, "thesis.max_rmse": 1.0})
    loc = ThesisLocalizer(cfg)
    results, details = run(loc, frames(world, poses))
    check_branch_rules(results, details, 3)
    assert [k.index for k in loc.keyframes] == [0, 6, 12]
    for r, d in zip(results, details):
        if r.branch in ("keyframe_check", "new_keyframe"):
            moved = d["keyframe_motion"][0]
            assert (moved > 0.10) == (r.branch == "new_keyframe")
    # the keyframe pose is the refined pose of its frame
    for k in loc.keyframes:
        np.testing.assert_allclose(k.pose, results[k.index].pose)


def test_angle_threshold_triggers_keyframes(world):
    # rotation only: 1.5 deg per frame -> 4.5 deg at the first check > 3 deg
    poses = trajectory(7, step=0.0, yaw_deg=1.5) @ np.eye(4)
    poses[:, :3, 3] = [-1.5, 0.0, 1.2]
    cfg = thesis(**{"thesis.max_step_angle_deg": 2.0})
    results, details = run(ThesisLocalizer(cfg), frames(world, poses))
    assert results[3].branch == "new_keyframe"
    assert details[3]["keyframe_motion"][1] > 3.0


def test_novelty_threshold_decides_map_insertion(world):
    poses = trajectory(13, step=0.03, yaw_deg=1.0)
    base = {"thesis.min_fitness": 0.0, "thesis.max_rmse": 1.0,
            "thesis.max_step_angle_deg": 5.0}
    never = ThesisLocalizer(thesis(**base, **{"keyframe.novelty_threshold": 1.0}))
    always = ThesisLocalizer(thesis(**base, **{"keyframe.novelty_threshold": 0.0}))
    res_never, _ = run(never, frames(world, poses))
    res_always, det_always = run(always, frames(world, poses))
    check_branch_rules(res_always, det_always, 3)
    kf_never = [r for r in res_never if r.branch == "new_keyframe"]
    kf_always = [r for r in res_always if r.branch == "new_keyframe"]
    assert kf_never and kf_always
    assert all(r.map_update is None for r in kf_never)
    assert all((r.map_update is not None) == (r.novelty > 0.0) for r in kf_always)
    assert any(r.map_update is not None for r in kf_always)
    assert len(always.map.occupied_centers()) > len(never.map.occupied_centers())
    # an inserted frame is in the world frame at the step's pose, ray origin at the sensor
    r = next(r for r in kf_always if r.map_update is not None)
    np.testing.assert_allclose(r.map_update.origin, r.pose[:3, 3])


def test_novelty_ratio_counts_unmatched_samples():
    rng = np.random.default_rng(0)
    map_pts = rng.uniform(0, 1, (5000, 3))
    known = map_pts[:500] + 0.001
    unknown = rng.uniform(10, 11, (500, 3))
    frame_pts = np.vstack([known, unknown])
    assert novelty_ratio(frame_pts, map_pts, 10_000, 0.05, np.random.default_rng(1)) == pytest.approx(0.5)
    r = novelty_ratio(frame_pts, map_pts, 200, 0.05, np.random.default_rng(1))
    assert 0.3 < r < 0.7
    assert r == novelty_ratio(frame_pts, map_pts, 200, 0.05, np.random.default_rng(1))  # seeded
    assert novelty_ratio(frame_pts, np.zeros((0, 3)), 100, 0.05, rng) == 1.0
    assert np.isnan(novelty_ratio(np.zeros((0, 3)), map_pts, 100, 0.05, rng))


def _state(loc):
    return (loc.pose.copy(), loc.previous, len(loc.keyframes), loc.last_map_update,
            len(loc.map.occupied_centers()))


def _same_state(a, b):
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] is b[1] and a[2:] == b[2:]


def test_bad_frames_are_flagged_and_do_not_corrupt_state(world):
    poses = trajectory(12)
    good = frames(world, poses)
    loc = ThesisLocalizer(thesis())
    session = Session(loc, loc.config)
    out = [session.step(f) for f in good[:4]]
    rng = np.random.default_rng(0)
    bad = [
        Frame(4, 4 / 30, np.zeros((0, 3))),                                  # empty
        Frame(4, 4 / 30, np.full((500, 3), np.nan)),                         # all invalid
        Frame(4, 4 / 30, rng.normal(size=(10, 3)) * 0.01 + [0, 0, 2]),       # too few points
        Frame(4, 4 / 30, view(world, poses[4]) + [0, 0, 100.0]),             # no overlap
        Frame(4, 4 / 30, np.vstack([rng.uniform(-50, 50, (40, 3))])),        # scattered outliers
    ]
    for frame in bad:
        before = _state(loc)
        r = session.step(frame)
        assert r.flagged and r.branch == "skipped" and r.message
        assert np.isfinite(r.pose).all()
        np.testing.assert_array_equal(r.pose, before[0])
        _same_state(before, _state(loc))
    out += [session.step(f) for f in good[4:]]
    assert not any(r.flagged for r in out)
    assert aligned_errors(out, poses).max() < 0.05


def test_bad_first_frame_is_skipped_and_the_next_one_initializes(world):
    poses = trajectory(3)
    loc = ThesisLocalizer(thesis())
    r0 = loc.step(Frame(0, 0.0, np.zeros((0, 3))))
    assert r0.flagged and not loc.initialized and len(loc.keyframes) == 0
    np.testing.assert_array_equal(r0.pose, np.eye(4))
    fs = frames(world, poses)
    r1 = loc.step(fs[1])
    assert r1.branch == "init" and r1.keyframe and loc.last_map_update == 1


def test_same_config_same_result(world):
    poses = trajectory(7, step=0.03, yaw_deg=1.0)
    fs = frames(world, poses)
    a, _ = run(ThesisLocalizer(thesis()), fs)
    b, _ = run(ThesisLocalizer(thesis()), fs)
    for x, y in zip(a, b):
        # Open3D reduces ICP sums in parallel: equal up to floating-point summation order
        np.testing.assert_allclose(x.pose, y.pose, atol=1e-9)
        assert x.branch == y.branch and x.novelty == pytest.approx(y.novelty, nan_ok=True)


def test_make_localizer_dispatches_on_method():
    cfg = thesis()
    assert isinstance(make_localizer(cfg), ThesisLocalizer)
    cfg.localization.method = "no-such-method"
    with pytest.raises(ConfigError, match="localization.method"):
        make_localizer(cfg)


def test_step_sizes_match_ground_truth(thesis_run):
    _, poses, results, details = thesis_run
    for i, (r, d) in enumerate(zip(results, details)):
        if r.branch == "frame_to_frame":
            gt_step = pose_distance(poses[i - 1], poses[i])
            assert d["step"][0] == pytest.approx(gt_step[0], abs=0.005)
            assert d["step"][1] == pytest.approx(gt_step[1], abs=0.2)


def test_the_pipeline_is_the_only_writer_of_the_map(world):
    """The localizer holds a read-only view of the session's map, never a map it writes."""
    poses = trajectory(10, step=0.03, yaw_deg=1.0)
    loc = ThesisLocalizer(thesis())
    assert loc.map is None and loc.corrects_poses is False
    session = Session(loc, loc.config)
    assert isinstance(loc.map, MapView) and not hasattr(loc.map, "insert")
    assert not any(isinstance(v, VoxelMap) for v in vars(loc).values())
    seen = 0
    for f in frames(world, poses):
        r = session.step(f)
        if r.map_update is not None:  # inserted by the session right after step: the view sees it
            assert len(loc.map) > seen
        seen = len(loc.map)
        assert len(loc.map.occupied_centers()) == len(session.map.occupied_centers())
    assert loc.finish().poses is None


def test_keyframe_refinement_needs_an_attached_map(world):
    loc = ThesisLocalizer(thesis(**{"thesis.check_every": 1}))
    fs = frames(world, trajectory(6, step=0.05, yaw_deg=0.0))
    with pytest.raises(InputError, match="no map attached"):
        for f in fs:
            loc.step(f)
