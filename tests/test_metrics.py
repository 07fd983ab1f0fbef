"""Unit tests of voxslam.validation.metrics on synthetic trajectories and point sets with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from voxslam.validation import metrics

from voxslam.core import se3
from voxslam.core.errors import MetricsError
from voxslam.core.trajectory import Trajectory


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def wavy_path(n: int = 60, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) poses along a non-planar curve with turning orientation."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 6.0, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = np.stack([t, np.sin(t), 0.3 * np.cos(2 * t)], axis=1)
    rotvecs = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)
    poses[:, :3, :3] = se3.rotvec_to_matrix(rotvecs)
    return poses


def straight_line(n: int, step: float = 1.0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = step * np.arange(n)
    return poses


RIGID = se3.make_pose(se3.rotvec_to_matrix(np.array([0.3, -0.2, 1.1])), [2.0, -1.0, 0.5])


# ------------------------------------------------------------------ association
def test_associate_nearest_within_max_diff_and_earlier_wins_ties():
    ref = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    est = np.array([0.0078125, 0.375, 0.7578125, 1.25])
    ie, ir = metrics.associate(est, ref, max_diff=0.125)
    # 0.375 is exactly as far from 0.25 as from 0.5 -> the earlier one; 1.25 is too far from 1.0.
    np.testing.assert_array_equal(ie, [0, 1, 2])
    np.testing.assert_array_equal(ir, [0, 1, 3])
    ie, ir = metrics.associate(est, ref, max_diff=0.0078125)  # the bound is inclusive
    np.testing.assert_array_equal(ie, [0, 2])
    np.testing.assert_array_equal(ir, [0, 3])
    with pytest.raises(MetricsError, match="no matching timestamps"):
        metrics.associate(est, ref, max_diff=0.007)


def test_associate_offset_shifts_the_estimate_clock():
    ref = np.arange(10) * 0.1
    est = ref[:5] + 100.0  # the estimate's clock is 100 s ahead
    with pytest.raises(MetricsError, match="no matching timestamps"):
        metrics.associate(est, ref)
    ie, ir = metrics.associate(est, ref, offset=-100.0)
    np.testing.assert_array_equal(ie, np.arange(5))
    np.testing.assert_array_equal(ir, np.arange(5))


def test_associate_keeps_every_pose_of_the_shorter_trajectory():
    ref = np.arange(3) * 1.0
    est = np.arange(31) * 0.1
    ie, ir = metrics.associate(est, ref, max_diff=0.01)
    np.testing.assert_array_equal(ir, [0, 1, 2])
    np.testing.assert_array_equal(est[ie], [0.0, 1.0, 2.0])


def test_associate_trajectories_returns_paired_subtrajectories():
    ref = Trajectory.from_poses(wavy_path(20), stamps=np.arange(20) * 0.1)
    est = Trajectory.from_poses(wavy_path(20)[::2], stamps=np.arange(10) * 0.2 + 0.003)
    e, r = metrics.associate_trajectories(est, ref, max_diff=0.01)
    assert len(e) == len(r) == 10
    np.testing.assert_allclose(e.stamps - r.stamps, 0.003)
    np.testing.assert_array_equal(r.poses, ref.poses[::2])


# -------------------------------------------------------------------- alignment
@pytest.mark.parametrize("scale", [1.0, 0.37, 2.5])
def test_umeyama_recovers_a_known_similarity(scale):
    src = np.random.default_rng(1).normal(size=(40, 3))
    rot = RIGID[:3, :3]
    dst = scale * src @ rot.T + RIGID[:3, 3]
    r, t, s = metrics.umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, RIGID[:3, 3], atol=1e-10)
    assert s == pytest.approx(scale, rel=1e-10)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_umeyama_returns_a_rotation_for_mirrored_points():
    src = np.random.default_rng(2).normal(size=(30, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a reflection: no rotation fits exactly
    r, _, _ = metrics.umeyama_alignment(src, dst)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_umeyama_rejects_too_few_points_and_a_scale_of_a_point():
    with pytest.raises(MetricsError, match="at least 3"):
        metrics.umeyama_alignment(np.zeros((2, 3)), np.zeros((2, 3)))
    still = np.ones((10, 3))
    with pytest.raises(MetricsError, match="scale is not determined"):
        metrics.umeyama_alignment(still, np.random.default_rng(0).normal(size=(10, 3)), with_scale=True)


def test_umeyama_on_collinear_points_is_still_a_least_squares_minimiser():
    t = np.arange(10.0)
    src = np.stack([t, np.zeros(10), np.zeros(10)], axis=1)  # a straight run along x
    dst = src @ RIGID[:3, :3].T + RIGID[:3, 3]
    r, tr, _ = metrics.umeyama_alignment(src, dst)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(src @ r.T + tr, dst, atol=1e-10)  # rotation about x is free


# -------------------------------------------------------------------------- ATE
def test_ate_is_zero_for_a_rigidly_moved_estimate_after_se3_alignment():
    ref = wavy_path()
    est = se3.inverse(RIGID) @ ref
    result = metrics.ate(est, ref, align="se3")
    assert result.rmse < 1e-10 and result.max < 1e-10
    np.testing.assert_allclose(result.transform, RIGID, atol=1e-10)
    assert result.scale == 1.0
    unaligned = metrics.ate(est, ref, align="none")
    assert unaligned.min > 0.1


def test_ate_without_alignment_is_the_position_offset():
    ref = wavy_path()
    est = ref.copy()
    est[:, :3, 3] += [0.3, 0.0, 0.4]  # 0.5 m everywhere
    result = metrics.ate(est, ref, align="none")
    np.testing.assert_allclose(result.errors, 0.5)
    assert (result.rmse, result.mean, result.median, result.max, result.min) == pytest.approx((0.5,) * 5)
    assert result.std == pytest.approx(0.0, abs=1e-12)
    assert result.sse == pytest.approx(0.25 * len(ref))


def test_ate_statistics_of_known_errors():
    ref = straight_line(4)
    est = ref.copy()
    est[:, 1, 3] = [0.0, 1.0, 2.0, 3.0]  # errors 0, 1, 2, 3 m
    result = metrics.ate(est, ref, align="none")
    np.testing.assert_allclose(result.errors, [0, 1, 2, 3])
    assert result.rmse == pytest.approx(math.sqrt(14 / 4))
    assert result.mean == pytest.approx(1.5)
    assert result.median == pytest.approx(1.5)
    assert result.std == pytest.approx(math.sqrt(1.25))
    assert result.sse == pytest.approx(14.0)


def test_sim3_recovers_a_known_scale():
    ref = wavy_path()
    est = ref.copy()
    est[:, :3, 3] = 0.25 * ref[:, :3, 3] @ RIGID[:3, :3] + [1.0, 2.0, 3.0]  # monocular-like: scale 1/4
    sim3 = metrics.ate(est, ref, align="sim3")
    assert sim3.scale == pytest.approx(4.0, rel=1e-10)
    assert sim3.rmse < 1e-9
    assert metrics.ate(est, ref, align="se3").rmse > 0.5  # a rigid motion cannot fix the scale


def test_ate_accepts_trajectories_and_positions():
    ref = wavy_path()
    est = ref.copy()
    est[:, 2, 3] += 0.1
    a = metrics.ate(Trajectory.from_poses(est), Trajectory.from_poses(ref), align="none").rmse
    b = metrics.ate(est[:, :3, 3], ref[:, :3, 3], align="none").rmse
    assert a == b == pytest.approx(0.1)


def test_ate_alignment_on_the_first_poses_only():
    ref = wavy_path()
    est = ref.copy()
    est[30:, :3, 3] += [0.0, 0.0, 1.0]  # the second half jumps by 1 m
    result = metrics.ate(est, ref, align="se3", n_align=30)
    np.testing.assert_allclose(result.errors[:30], 0.0, atol=1e-9)
    np.testing.assert_allclose(result.errors[30:], 1.0, atol=1e-9)


# -------------------------------------------------------------------------- RPE
def test_rpe_of_a_constant_per_frame_translation_error():
    ref = straight_line(11)
    est = straight_line(11, step=1.1)  # 10 cm too far per frame
    result = metrics.rpe(est, ref, delta=1)
    np.testing.assert_allclose(result.translation.errors, 0.1, atol=1e-12)
    np.testing.assert_allclose(result.rotation.errors, 0.0, atol=1e-9)
    np.testing.assert_array_equal(result.pairs, np.stack([np.arange(10), np.arange(1, 11)], axis=1))
    five = metrics.rpe(est, ref, delta=5)
    np.testing.assert_allclose(five.translation.errors, 0.5, atol=1e-12)
    np.testing.assert_array_equal(five.pairs, [[0, 5], [5, 10]])


def test_rpe_of_a_constant_per_frame_heading_error():
    ref = np.tile(np.eye(4), (20, 1, 1))
    est = ref.copy()
    est[:, :3, :3] = [rot_z(0.5 * i) for i in range(20)]  # 0.5 deg extra per frame, no motion
    result = metrics.rpe(est, ref, delta=1)
    np.testing.assert_allclose(result.rotation.errors, 0.5, rtol=1e-9)
    assert result.rotation.rmse == pytest.approx(0.5, rel=1e-9)
    np.testing.assert_allclose(result.translation.errors, 0.0, atol=1e-12)
    assert metrics.rpe(est, ref, delta=4).rotation.mean == pytest.approx(2.0, rel=1e-9)


def test_rpe_tiny_rotation_angles_are_accurate():
    ref = np.tile(np.eye(4), (3, 1, 1))
    est = ref.copy()
    est[:, :3, :3] = [rot_z(1e-7 * i) for i in range(3)]  # arccos(trace) would give ~1e-6 noise
    result = metrics.rpe(est, ref)
    np.testing.assert_allclose(result.rotation.errors, 1e-7, rtol=1e-6)


def test_rpe_all_pairs_and_metre_deltas():
    ref = straight_line(13, step=0.25)
    est = ref.copy()
    frames = metrics.rpe(est, ref, delta=4, all_pairs=True)
    np.testing.assert_array_equal(frames.pairs, [[i, i + 4] for i in range(9)])
    metres = metrics.rpe(est, ref, delta=1.0, unit="m")  # 4 steps of 0.25 m make 1 m
    np.testing.assert_array_equal(metres.pairs, [[0, 4], [4, 8], [8, 12]])
    every = metrics.rpe(est, ref, delta=1.0, unit="m", all_pairs=True)
    np.testing.assert_array_equal(every.pairs, [[i, i + 4] for i in range(9)])
    assert every.translation.max == pytest.approx(0.0, abs=1e-12)


def test_rpe_metre_all_pairs_respects_the_tolerance():
    ref = straight_line(6, step=0.5)
    # 0.5 m and 1.0 m ahead are equally far from 0.75 m: the nearer index wins the tie.
    loose = metrics.rpe(ref, ref, delta=0.75, unit="m", all_pairs=True, rel_tol=0.4)
    np.testing.assert_array_equal(loose.pairs, [[i, i + 1] for i in range(5)])
    with pytest.raises(MetricsError, match="no pose pairs"):  # 0.25 m off > 0.3 * 0.75 m
        metrics.rpe(ref, ref, delta=0.75, unit="m", all_pairs=True, rel_tol=0.3)


def test_rpe_sim3_alignment_removes_a_scale_error():
    ref = wavy_path()
    est = ref.copy()
    est[:, :3, 3] *= 0.5
    assert metrics.rpe(est, ref, align="none").translation.rmse > 0.01
    fixed = metrics.rpe(est, ref, align="sim3")
    assert fixed.scale == pytest.approx(2.0)
    assert fixed.translation.rmse < 1e-9
    # A rigid alignment does not change relative errors.
    a = metrics.rpe(est, ref, align="se3").translation.errors
    np.testing.assert_allclose(a, metrics.rpe(est, ref).translation.errors, atol=1e-12)


def test_rpe_rejects_bad_deltas():
    ref = straight_line(5)
    with pytest.raises(MetricsError, match="no pose pairs"):
        metrics.rpe(ref, ref, delta=10)
    with pytest.raises(MetricsError, match="no pose pairs.*4.000 m"):
        metrics.rpe(ref, ref, delta=50.0, unit="m")
    with pytest.raises(MetricsError, match="positive integer"):
        metrics.rpe(ref, ref, delta=1.5)
    with pytest.raises(MetricsError, match="unit"):
        metrics.rpe(ref, ref, delta=1, unit="seconds")


def test_rpe_without_pairs_names_the_path_its_pairs_are_chosen_on():
    """The pairs walk the estimate's path (evo's default): the message gives that path's length,
    not the reference's (a report printing the reference's 8.015 m beside '8.632 m of path')."""
    ref = straight_line(5)                      # 4 m
    est = ref.copy()
    est[:, :3, 3] *= 1.5                        # 6 m
    with pytest.raises(MetricsError, match="6.000 m of the estimated path"):
        metrics.rpe(est, ref, delta=50.0, unit="m", align="none")
    with pytest.raises(MetricsError, match="4.000 m of the reference path"):
        metrics.rpe(est, ref, delta=50.0, unit="m", align="none", pairs_from="ref")


# ------------------------------------------------------------------ KITTI drift
def test_drift_of_a_scale_error_on_a_straight_line():
    ref = straight_line(101)  # 100 m, 1 m per frame
    est = straight_line(101, step=1.02)  # 2 % too long
    result = metrics.kitti_drift(est, ref, lengths=(10.0, 20.0), step=10)
    # A 10 m segment ends at the first frame *beyond* 10 m: 11 frames later, 11 m travelled.
    first_10 = result.segment_length == 10.0
    np.testing.assert_array_equal(result.last_frame[first_10] - result.first_frame[first_10], 11)
    np.testing.assert_allclose(result.t_err[first_10], 0.02 * 11 / 10)
    np.testing.assert_allclose(result.t_err[~first_10], 0.02 * 21 / 20)
    np.testing.assert_allclose(result.r_err, 0.0, atol=1e-9)
    assert result.per_length[0].count == 9  # starts 0..80
    assert result.per_length[1].count == 8  # starts 0..70
    assert result.per_length[0].trans_pct == pytest.approx(2.2)
    expected = 100 * (9 * 0.022 + 8 * 0.021) / 17  # the devkit's mean over all segments
    assert result.trans_pct == pytest.approx(expected)
    assert result.path_length == pytest.approx(100.0)


def test_drift_of_a_heading_error():
    ref = straight_line(51)
    est = ref.copy()
    est[:, :3, :3] = [rot_z(0.1 * i) for i in range(51)]  # 0.1 deg extra yaw per frame
    result = metrics.kitti_drift(est, ref, lengths=(5.0,), step=5)
    # Each segment spans 6 frames (first frame beyond 5 m): 0.6 deg over a 5 m segment.
    assert result.rot_deg_per_m == pytest.approx(0.6 / 5.0, rel=1e-6)
    assert result.rot_deg_per_100m == pytest.approx(12.0, rel=1e-6)
    assert result.rot_median_deg_per_m == pytest.approx(0.12, rel=1e-6)


def test_drift_segments_start_every_step_frames():
    ref = wavy_path(200)
    result = metrics.kitti_drift(ref, ref, lengths=(1.0, 2.0), step=7)
    assert set(result.first_frame.tolist()) <= set(range(0, 200, 7))
    assert result.first_frame[0] == 0 and result.trans_pct == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(result.first_frame) >= 0)


def test_drift_lengths_longer_than_the_path():
    ref = straight_line(31)  # 30 m
    result = metrics.kitti_drift(ref, ref, lengths=(10.0, 100.0))
    too_long = result.per_length[1]
    assert too_long.count == 0 and math.isnan(too_long.trans_pct) and math.isnan(too_long.rot_deg_per_m)
    assert result.per_length[0].count == 2  # starts 0 and 10; 20 + 10 m is not exceeded
    with pytest.raises(MetricsError, match=r"30\.000 m long"):
        metrics.kitti_drift(ref, ref)  # KITTI's 100..800 m on a 30 m path
    few = metrics.kitti_drift(ref, ref, lengths=(27.0,), step=1)  # starts 0, 1, 2: enough
    assert few.per_length[0].count == 3 and not math.isnan(few.per_length[0].trans_pct)
    few = metrics.kitti_drift(ref, ref, lengths=(28.0,), step=1)  # 2 segments < 3 (devkit rule)
    assert few.per_length[0].count == 2 and math.isnan(few.per_length[0].trans_pct)
    assert not math.isnan(few.trans_pct)


def test_drift_sim3_alignment_fixes_a_scale():
    ref = straight_line(101)
    ref[:, 1, 3] = np.sin(np.arange(101) / 10.0)
    est = ref.copy()
    est[:, :3, 3] *= 3.0
    assert metrics.kitti_drift(est, ref, lengths=(10.0,)).trans_pct > 100
    assert metrics.kitti_drift(est, ref, lengths=(10.0,), align="sim3").trans_pct < 1e-8


def test_auto_drift_lengths():
    assert metrics.auto_drift_lengths(3724.0) == metrics.KITTI_LENGTHS
    assert metrics.auto_drift_lengths(100000.0) == metrics.KITTI_LENGTHS
    assert metrics.auto_drift_lengths(10.0) == tuple(float(i) for i in range(1, 9))
    assert metrics.auto_drift_lengths(3.0) == pytest.approx([0.1 * i for i in range(1, 9)])


def test_drift_rejects_bad_parameters():
    ref = straight_line(20)
    for bad in [(0.0,), (-1.0,), (), (2.0, 2.0)]:
        with pytest.raises(MetricsError, match="lengths"):
            metrics.kitti_drift(ref, ref, lengths=bad)
    with pytest.raises(MetricsError, match="step"):
        metrics.kitti_drift(ref, ref, lengths=(1.0,), step=0)


# ------------------------------------------------------------------- bad input
def test_bad_trajectory_inputs_raise_metrics_errors():
    ref = wavy_path(10)
    with pytest.raises(MetricsError, match="associate them by timestamps"):
        metrics.ate(ref[:9], ref)
    with pytest.raises(MetricsError, match="9 poses but reference has 10"):
        metrics.rpe(ref[:9], ref)
    with pytest.raises(MetricsError, match="associate"):
        metrics.kitti_drift(ref[:9], ref, lengths=(1.0,))
    with pytest.raises(MetricsError, match="at least 3"):
        metrics.ate(ref[:2], ref[:2], align="se3")
    assert metrics.ate(ref[:2], ref[:2], align="none").rmse == 0.0  # no alignment, no minimum
    bad = ref.copy()
    bad[4, 0, 3] = np.nan
    for fn in (metrics.ate, metrics.rpe):
        with pytest.raises(MetricsError, match="estimate: pose 4 holds NaN"):
            fn(bad, ref)
    with pytest.raises(MetricsError, match="reference: pose 4 holds NaN"):
        metrics.kitti_drift(ref, bad, lengths=(1.0,))
    with pytest.raises(MetricsError, match="align="):
        metrics.ate(ref, ref, align="similarity")
    with pytest.raises(MetricsError, match="shape"):
        metrics.ate(np.zeros((10, 3, 4)), ref)
    with pytest.raises(MetricsError, match="empty"):
        metrics.ate(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(MetricsError, match="timestamp 1 is NaN"):
        metrics.associate([0.0, np.nan], [0.0, 1.0])


# ------------------------------------------------------------------ map metrics
def brute_force_nn(query, target):
    return np.sqrt(((query[:, None, :] - target[None, :, :]) ** 2).sum(axis=2)).min(axis=1)


@pytest.fixture
def clouds():
    rng = np.random.default_rng(42)
    ref = rng.uniform(-1.0, 1.0, (300, 3))
    est = ref[:200] + rng.normal(0.0, 0.05, (200, 3))  # noisy and incomplete
    est = np.vstack([est, rng.uniform(2.0, 3.0, (20, 3))])  # plus some spurious points
    return est, ref


def test_chamfer_equals_brute_force(clouds):
    est, ref = clouds
    result = metrics.chamfer(est, ref)
    e2r, r2e = brute_force_nn(est, ref), brute_force_nn(ref, est)
    np.testing.assert_allclose(result.est_to_ref, e2r, rtol=1e-12)
    np.testing.assert_allclose(result.ref_to_est, r2e, rtol=1e-12)
    assert result.accuracy_m == pytest.approx(e2r.mean(), rel=1e-12)
    assert result.completeness_m == pytest.approx(r2e.mean(), rel=1e-12)
    assert result.symmetric_sq_m2 == pytest.approx(np.mean(e2r**2) + np.mean(r2e**2), rel=1e-12)


def test_a_point_index_queried_twice_gives_a_fresh_trees_distances(clouds):
    est, ref = clouds
    index = metrics.PointIndex(ref)
    first, again = metrics.chamfer(est, index), metrics.chamfer(est[::2], index)
    np.testing.assert_array_equal(first.est_to_ref, metrics.chamfer(est, ref).est_to_ref)
    np.testing.assert_array_equal(again.ref_to_est, metrics.chamfer(est[::2], ref).ref_to_est)
    np.testing.assert_allclose(metrics.nearest_distances(est, index), brute_force_nn(est, ref), rtol=1e-12)
    assert metrics.evaluate_map(est, index) == metrics.evaluate_map(est, ref)
    with pytest.raises(MetricsError, match="reference points"):
        metrics.PointIndex(np.full((3, 3), np.nan), "reference points")


def test_chamfer_direction_names():
    ref = np.random.default_rng(3).uniform(0.0, 1.0, (100, 3))
    partial = ref[:30]  # every estimated point is exact, but most of the truth is missing
    result = metrics.chamfer(partial, ref)
    assert result.accuracy_m == 0.0 and result.est_to_ref_mean_m == 0.0
    assert result.completeness_m > 0.05 and result.ref_to_est_mean_m == result.completeness_m
    score = metrics.fscore(partial, ref, 1e-6)
    assert score.precision == 1.0 and score.recall == pytest.approx(0.3)
    summary = metrics.evaluate_map(partial, ref)
    assert summary["chamfer_est_to_ref_m"] == 0.0 and summary["chamfer_ref_to_est_m"] > 0.05


def test_fscore_equals_brute_force_at_several_taus(clouds):
    est, ref = clouds
    e2r, r2e = brute_force_nn(est, ref), brute_force_nn(ref, est)
    taus = (0.2, 0.1, 0.05)
    scores = metrics.fscore(est, ref, taus)
    assert list(scores) == list(taus)
    for tau in taus:
        p, r = np.mean(e2r < tau), np.mean(r2e < tau)
        assert scores[tau].precision == pytest.approx(p)
        assert scores[tau].recall == pytest.approx(r)
        assert scores[tau].fscore == pytest.approx(2 * p * r / (p + r))
    one = metrics.fscore(est, ref, 0.1)
    assert isinstance(one, metrics.FScore) and one == scores[0.1]
    assert 0.0 < one.fscore < 1.0


def test_fscore_edge_cases():
    a = np.zeros((5, 3))
    b = np.full((5, 3), 10.0)
    assert metrics.fscore(a, b, 0.5).fscore == 0.0  # no point within tau either way
    assert metrics.fscore(a, a, 0.5).fscore == 1.0
    with pytest.raises(MetricsError, match="tau"):
        metrics.fscore(a, a, 0.0)


def test_error_percentiles():
    d = np.random.default_rng(5).exponential(0.1, 1000)
    got = metrics.error_percentiles(d)
    assert list(got) == [50, 90, 95, 99]
    np.testing.assert_allclose(list(got.values()), np.percentile(d, [50, 90, 95, 99]))
    assert metrics.error_percentiles([1.0, 2.0, 3.0], (0, 50, 100)) == {0: 1.0, 50: 2.0, 100: 3.0}
    with pytest.raises(MetricsError, match="empty"):
        metrics.error_percentiles([])
    with pytest.raises(MetricsError, match=r"\[0, 100\]"):
        metrics.error_percentiles([1.0], (101,))


def test_map_metrics_reject_empty_and_nan_sets():
    pts = np.zeros((4, 3))
    with pytest.raises(MetricsError, match="estimated points: the point set is empty"):
        metrics.chamfer(np.zeros((0, 3)), pts)
    with pytest.raises(MetricsError, match="reference points: the point set is empty"):
        metrics.evaluate_map(pts, np.zeros((0, 3)))
    bad = pts.copy()
    bad[2, 1] = np.nan
    with pytest.raises(MetricsError, match="point 2 holds NaN"):
        metrics.fscore(bad, pts, 0.1)
    with pytest.raises(MetricsError, match=r"\(M, 3\)"):
        metrics.chamfer(np.zeros((4, 2)), pts)


def test_evaluate_map_keys(clouds):
    est, ref = clouds
    out = metrics.evaluate_map(est, ref)
    ch = metrics.chamfer(est, ref)
    assert out["chamfer_ref_to_est_m"] == ch.completeness_m
    assert out["chamfer_est_to_ref_m"] == ch.accuracy_m
    assert out["chamfer_symmetric_sq_m2"] == ch.symmetric_sq_m2
    assert list(out["fscore"]) == ["0.2", "0.1", "0.05"]
    assert set(out["fscore"]["0.05"]) == {"precision", "recall", "fscore"}
    assert list(out["percentiles_est_to_ref_m"]) == ["p50", "p90", "p95", "p99"]
    assert out["percentiles_ref_to_est_m"]["p99"] >= out["percentiles_ref_to_est_m"]["p50"]
    assert (out["est_points"], out["ref_points"]) == (220, 300)


# -------------------------------------------------------------------- summaries
def test_evaluate_trajectory_on_a_rigidly_moved_estimate():
    poses = wavy_path(120)
    ref = Trajectory.from_poses(poses, stamps=np.arange(120) / 30.0)
    est = Trajectory.from_poses(se3.inverse(RIGID) @ poses, stamps=ref.stamps + 0.002)
    out = metrics.evaluate_trajectory(est, ref)
    for key in ("ate_rmse_m", "ate_median_m", "ate_max_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
                "drift_trans_pct"):
        assert out[key] == pytest.approx(0.0, abs=1e-8), key
    # The devkit's acos(trace) resolves ~1e-8 rad, i.e. ~1e-6 deg/m on 0.8..6 m segments.
    assert out["drift_rot_deg_per_m"] == pytest.approx(0.0, abs=1e-5)
    assert out["frames_associated"] == 120
    assert out["path_length_m"] == pytest.approx(ref.path_length())
    assert out["drift_lengths_m"] == pytest.approx(metrics.auto_drift_lengths(ref.path_length()))
    assert out["drift_segments"] > 0 and out["warnings"] == []
    assert metrics.evaluate_trajectory(est, ref, drift_lengths=None)["drift_lengths_m"] == out["drift_lengths_m"]


def test_evaluate_trajectory_numbers_match_the_functions():
    poses = wavy_path(90)
    ref = Trajectory.from_poses(poses)
    noisy = poses.copy()
    noisy[:, :3, 3] += np.random.default_rng(9).normal(0.0, 0.02, (90, 3))
    est = Trajectory.from_poses(noisy)
    out = metrics.evaluate_trajectory(est, ref, association="index", rpe_delta=5, drift_lengths=(1.0, 2.0), drift_step=3)
    a = metrics.ate(noisy, poses)
    r = metrics.rpe(noisy, poses, delta=5, align="se3")
    d = metrics.kitti_drift(noisy, poses, lengths=(1.0, 2.0), step=3, align="se3")
    assert out["ate_rmse_m"] == a.rmse and out["ate_max_m"] == a.max and out["ate_median_m"] == a.median
    assert out["rpe_trans_rmse_m"] == r.translation.rmse and out["rpe_rot_rmse_deg"] == r.rotation.rmse
    assert out["drift_trans_pct"] == d.trans_pct and out["drift_rot_deg_per_m"] == d.rot_deg_per_m
    assert out["drift_segments"] == d.segments


def test_evaluate_trajectory_reports_nan_drift_on_a_too_short_path():
    ref = Trajectory.from_poses(straight_line(10, step=0.01))  # 9 cm
    out = metrics.evaluate_trajectory(ref, ref, association="index", drift_lengths=(1.0,))
    assert math.isnan(out["drift_trans_pct"]) and math.isnan(out["drift_rot_deg_per_m"])
    assert out["drift_segments"] == 0 and "0.090 m long" in out["warnings"][0]
    assert out["ate_rmse_m"] < 1e-12  # a straight line still aligns (see Umeyama test)


def test_evaluate_trajectory_bad_association():
    ref = Trajectory.from_poses(wavy_path(10))
    with pytest.raises(MetricsError, match="association='index'"):
        metrics.evaluate_trajectory(ref[:8], ref, association="index")
    with pytest.raises(MetricsError, match="no matching timestamps"):
        far = Trajectory(ref.stamps + 50.0, ref.poses)
        metrics.evaluate_trajectory(far, ref)


def test_poses_that_are_not_rigid_are_refused_by_name():
    """Before: transposed poses gave ATE 0 (their translations read as zero) and a rotation
    block scaled by 2 gave 52 % of 'drift' on identical positions, without a word."""
    poses = np.array([se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.1 * i]), [0.1 * i, 0.02 * i * i, 0.0])
                      for i in range(20)])
    with pytest.raises(MetricsError, match="estimate: pose 1 is not a rigid transform.*looks transposed"):
        metrics.ate(poses.transpose(0, 2, 1), poses)
    scaled = poses.copy()
    scaled[:, :3, :3] *= 2.0
    with pytest.raises(MetricsError, match="reference: pose 0 is not a rigid transform"):
        metrics.rpe(poses, scaled)
    assert metrics.ate(poses, poses).rmse < 1e-12


def test_bad_distances_and_alignment_arguments_are_refused():
    eye = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(MetricsError, match="est_to_ref: distance 1 is nan"):
        metrics.fscore_from_distances(np.r_[0.01, np.nan], np.r_[0.01], 0.05)
    with pytest.raises(MetricsError, match="ref_to_est: distance 0 is -0.01"):
        metrics.fscore_from_distances(np.r_[0.01], np.r_[-0.01], 0.05)
    with pytest.raises(MetricsError, match="n_align must be a positive whole number"):
        metrics.ate(eye, eye, n_align=2.5)
    with pytest.raises(MetricsError, match=r"rel_tol must be a fraction of delta in \(0, 1\]"):
        metrics.rpe(eye, eye, delta=0.1, unit="m", rel_tol=-1)


def test_rounded_poses_pass_and_an_inf_distance_is_a_miss():
    """The rigidity check refuses transposed or scaled poses, not a file's rounding: rotations
    written with 3 decimals deviate from orthonormal by about 1e-3. An infinite nearest distance
    (none within a search bound, as cKDTree reports it) counts as a miss."""
    poses = np.array([se3.make_pose(se3.rotvec_to_matrix([0.3, -0.2, 0.1 * i]), [0.1 * i, 0.0, 0.0]) for i in range(10)])
    rounded = poses.copy()
    rounded[:, :3, :3] = np.round(rounded[:, :3, :3], 3)
    assert metrics.ate(rounded, poses).rmse < 1e-3
    f = metrics.fscore_from_distances(np.r_[0.01, np.inf], np.r_[0.01, 0.01], 0.05)
    assert f.precision == 0.5 and f.recall == 1.0


def test_sim3_against_a_reference_that_never_moves_is_refused_not_perfect():
    """The best scale onto a motionless reference is 0: every error would vanish (ATE 0.0000)."""
    stamps = np.arange(20) / 10.0
    moving = np.tile(np.eye(4), (20, 1, 1))
    moving[:, 0, 3] = np.linspace(0.0, 2.0, 20)
    moving[:, 1, 3] = np.sin(stamps)
    still = np.tile(np.eye(4), (20, 1, 1))
    still[:, :3, 3] = (1.0, 2.0, 3.0)
    est, ref = Trajectory(stamps, moving), Trajectory(stamps, still)
    with pytest.raises(MetricsError, match="target .*identical"):
        metrics.ate(est, ref, align="sim3")
    inexact = still[:7].copy()
    inexact[:, :3, 3] = (0.1, 0.7, 1.3)   # its mean is not exact: ~1e-16 of spread remains
    with pytest.raises(MetricsError, match="target .*identical"):
        metrics.ate(Trajectory(stamps[:7], moving[:7]), Trajectory(stamps[:7], inexact), align="sim3")
    assert metrics.ate(est, ref, align="se3").rmse > 0.5
    mirrored = moving.copy()
    mirrored[:, :3, 3] *= -1.0   # the planar path turned by 180 deg about z: scale 1 after a rotation
    assert metrics.ate(Trajectory(stamps, mirrored), est, align="sim3").rmse < 1e-9


def test_a_run_warns_when_its_rpe_pairs_span_frames_left_out():
    """The RPE pairs every rpe_delta-th scored frame; frames without ground truth (or a
    verified pose) in between make a pair a longer step: the run's metrics say so."""
    from voxslam.validation.evaluation import _rpe_gap_note

    assert _rpe_gap_note(np.arange(20), 1) == ""
    assert _rpe_gap_note(np.arange(3, 20), 1) == ""          # frames left out at the start only
    assert _rpe_gap_note(None, 1) == ""                      # no ground truth
    note = _rpe_gap_note(np.array([0, 1, 2, 25, 26, 27, 28]), 1)
    assert note.startswith("1 of the RPE's 6 pairs") and "up to 23 frames apart instead of 1" in note
    assert _rpe_gap_note(np.arange(20), 2) == "" and "3 of the RPE's 3" in _rpe_gap_note(np.array([0, 2, 4, 6]), 1)


def test_a_run_warns_when_the_ground_truths_scale_is_not_the_estimates():
    """Poses in millimetres (or a depth scale off) gave an ATE of metres without a word."""
    from voxslam.core.trajectory import Trajectory
    from voxslam.validation.evaluation import _scale_note

    t = np.linspace(0.0, 4.0, 60)
    poses = np.tile(np.eye(4), (60, 1, 1))
    poses[:, 0, 3], poses[:, 1, 3] = np.cos(t), np.sin(t)
    est = Trajectory(t, poses)
    assert _scale_note(est, est) == ""
    in_mm = poses.copy()
    in_mm[:, :3, 3] *= 1000.0
    note = _scale_note(est, Trajectory(t, in_mm))
    assert "1,000 times the estimate's" in note and "are both in metres?" in note
    depth_off = poses.copy()
    depth_off[:, :3, 3] /= 5.0    # TUM depth read in mm: the estimate 5x the truth
    assert "0.2 times" in _scale_note(est, Trajectory(t, depth_off))
    still = np.tile(np.eye(4), (60, 1, 1))
    still[:, 0, 3] = 0.001 * np.sin(np.arange(60))   # a camera that hardly moves: no scale to compare
    assert _scale_note(Trajectory(t, still), Trajectory(t, np.tile(np.eye(4), (60, 1, 1)))) == ""
    jittery = poses.copy()   # jitter that doubles the path length leaves the extent as it was
    jittery[:, :3, 3] += 0.06 * np.random.default_rng(0).standard_normal((60, 3))
    assert Trajectory(t, jittery).path_length() > 2 * est.path_length() and _scale_note(Trajectory(t, jittery), est) == ""
