"""Cross-checks of voxslam.validation.metrics against evo and the KITTI odometry devkit on real data.

Reference values come from evo's own API (the functions behind ``evo_ape``/``evo_rpe``) and
from a loop-for-loop Python transcription of the devkit's ``evaluate_odometry.cpp`` written
below, independent of the vectorised code under test. Data: ../shared/data/trajectories.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from voxslam.validation import metrics
from voxslam.core.trajectory import Trajectory

evo = pytest.importorskip("evo")
from evo.core import metrics as evo_metrics  # noqa: E402
from evo.core import sync as evo_sync  # noqa: E402
from evo.main_ape import ape as evo_ape  # noqa: E402
from evo.main_rpe import rpe as evo_rpe  # noqa: E402
from evo.tools import file_interface as evo_files  # noqa: E402

TOL = 1e-6
STATS = ("rmse", "mean", "median", "std", "max", "min", "sse")
TUM_PAIRS = {
    "fr1_xyz_rgbdslam": ("freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt"),
    "fr2_desk_orb": ("fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt"),
}


class Pair:
    """One estimate/reference pair, associated by evo and by voxslam."""

    def __init__(self, directory, est_name, ref_name):
        evo_ref = evo_files.read_tum_trajectory_file(str(directory / ref_name))
        evo_est = evo_files.read_tum_trajectory_file(str(directory / est_name))
        # evo_ape / evo_rpe: traj_ref.sync_with(traj_est, max_diff=0.01)
        self.evo_ref, self.evo_est = evo_sync.associate_trajectories(evo_ref, evo_est, max_diff=0.01)
        self.est = Trajectory.read_tum(directory / est_name)
        self.ref = Trajectory.read_tum(directory / ref_name)
        self.idx_est, self.idx_ref = metrics.associate(self.est.stamps, self.ref.stamps, max_diff=0.01)
        self.est_poses = self.est.poses[self.idx_est]
        self.ref_poses = self.ref.poses[self.idx_ref]

    def copies(self):
        return copy.deepcopy(self.evo_ref), copy.deepcopy(self.evo_est)


@pytest.fixture(scope="module", params=sorted(TUM_PAIRS))
def pair(request, trajectories_dir) -> Pair:
    est_name, ref_name = TUM_PAIRS[request.param]
    return Pair(trajectories_dir, est_name, ref_name)


@pytest.fixture(scope="module")
def fr1(trajectories_dir) -> Pair:
    return Pair(trajectories_dir, *TUM_PAIRS["fr1_xyz_rgbdslam"])


def assert_stats_equal(ours, evo_stats, evo_errors):
    np.testing.assert_allclose(ours.errors, evo_errors, rtol=0, atol=TOL)
    for key in STATS:
        assert abs(getattr(ours, key) - float(evo_stats[key])) <= TOL, (key, getattr(ours, key), evo_stats[key])


# ------------------------------------------------------------------ association
def test_association_selects_the_same_poses_as_evo(pair):
    assert len(pair.idx_est) == pair.evo_est.num_poses > 700
    np.testing.assert_array_equal(pair.est.stamps[pair.idx_est], pair.evo_est.timestamps)
    np.testing.assert_array_equal(pair.ref.stamps[pair.idx_ref], pair.evo_ref.timestamps)
    np.testing.assert_allclose(pair.est_poses[:, :3, 3], pair.evo_est.positions_xyz, atol=1e-12)
    np.testing.assert_allclose(pair.ref_poses, np.array(pair.evo_ref.poses_se3), atol=1e-12)


@pytest.mark.parametrize("offset", [0.0, 0.013, -0.02])
@pytest.mark.parametrize("est_longer", [False, True])
@pytest.mark.parametrize("shuffled", [False, True])
def test_association_matches_evo_on_random_stamps(offset, est_longer, shuffled):
    rng = np.random.default_rng(7)
    a = np.cumsum(rng.uniform(0.005, 0.04, 300))
    b = np.cumsum(rng.uniform(0.005, 0.04, 200)) + 0.1
    b[50] = b[49]  # a repeated stamp
    if shuffled:
        b = rng.permutation(b)
    stamps_est, stamps_ref = (a, b) if est_longer else (b, a)
    stamps_ref = stamps_ref.copy()
    stamps_ref[10] = stamps_ref[9] + 0.5 * (stamps_ref[11] - stamps_ref[9])  # exact ties possible
    ie, ir = metrics.associate(stamps_est, stamps_ref, max_diff=0.01, offset=offset)
    # evo: associate_trajectories(traj_ref, traj_est, max_diff, offset_2=offset)
    short_is_ref = len(stamps_est) > len(stamps_ref)
    if short_is_ref:
        i_short, i_long = evo_sync.matching_time_indices(stamps_ref, stamps_est, 0.01, offset)
        want_est, want_ref = i_long, i_short
    else:
        i_short, i_long = evo_sync.matching_time_indices(stamps_est, stamps_ref, 0.01, -offset)
        want_est, want_ref = i_short, i_long
    assert len(ie) > 10
    np.testing.assert_array_equal(ie, want_est)
    np.testing.assert_array_equal(ir, want_ref)


# ------------------------------------------------------------------------- ATE
@pytest.mark.parametrize("align", ["se3", "sim3", "none"])
def test_ate_equals_evo_ape(pair, align):
    ref, est = pair.copies()
    result = evo_ape(
        ref, est, evo_metrics.PoseRelation.translation_part,
        align=align != "none", correct_scale=align == "sim3",
    )
    ours = metrics.ate(pair.est_poses, pair.ref_poses, align=align)
    assert_stats_equal(ours, result.stats, result.np_arrays["error_array"])
    if align == "sim3":
        assert ours.scale != 1.0
        np.testing.assert_allclose(ours.aligned_positions, est.positions_xyz, atol=1e-9)


def test_ate_on_kitti_equals_evo(trajectories_dir):
    evo_ref = evo_files.read_kitti_poses_file(str(trajectories_dir / "KITTI_00_gt.txt"))
    evo_est = evo_files.read_kitti_poses_file(str(trajectories_dir / "KITTI_00_ORB.txt"))
    result = evo_ape(evo_ref, evo_est, evo_metrics.PoseRelation.translation_part, align=True)
    ours = metrics.ate(
        Trajectory.read_kitti(trajectories_dir / "KITTI_00_ORB.txt"),
        Trajectory.read_kitti(trajectories_dir / "KITTI_00_gt.txt"),
        align="se3",
    )
    assert_stats_equal(ours, result.stats, result.np_arrays["error_array"])
    assert ours.rmse == pytest.approx(1.30, abs=0.01)  # ORB-SLAM2 paper, Table II: 1.3 m


# ------------------------------------------------------------------------- RPE
RPE_CASES = [
    (1, "frames", evo_metrics.Unit.frames),
    (10, "frames", evo_metrics.Unit.frames),
    (1.0, "m", evo_metrics.Unit.meters),
]


def _evo_rpe(pair, relation, delta, evo_unit, all_pairs=False, align=False, correct_scale=False):
    ref, est = pair.copies()
    return evo_rpe(
        ref, est, relation, delta=delta, delta_unit=evo_unit, all_pairs=all_pairs,
        align=align, correct_scale=correct_scale,
    )


def _evo_pairs(pair, delta, evo_unit, all_pairs, align):
    """evo's pose pairs, selected on its (aligned) estimate as evo_rpe does."""
    ref, est = pair.copies()
    if align != "none":
        est.align(ref, correct_scale=align == "sim3")
    return np.asarray(evo_metrics.id_pairs_from_delta(est.poses_se3, delta, evo_unit, 0.1, all_pairs))


def _check_rpe(pair, delta, unit, evo_unit, all_pairs=False, align="none"):
    ours = metrics.rpe(pair.est_poses, pair.ref_poses, delta=delta, unit=unit, all_pairs=all_pairs, align=align)
    np.testing.assert_array_equal(ours.pairs, _evo_pairs(pair, delta, evo_unit, all_pairs, align))
    for relation, stats in (
        (evo_metrics.PoseRelation.translation_part, ours.translation),
        (evo_metrics.PoseRelation.rotation_angle_deg, ours.rotation),
    ):
        result = _evo_rpe(pair, relation, delta, evo_unit, all_pairs, align != "none", align == "sim3")
        assert_stats_equal(stats, result.stats, result.np_arrays["error_array"])
    return ours


@pytest.mark.parametrize("delta,unit,evo_unit", RPE_CASES)
def test_rpe_equals_evo_rpe(pair, delta, unit, evo_unit):
    ours = _check_rpe(pair, delta, unit, evo_unit)
    assert ours.translation.count >= 8


@pytest.mark.parametrize("delta,unit,evo_unit", RPE_CASES[1:])
def test_rpe_all_pairs_equals_evo(fr1, delta, unit, evo_unit):
    ours = _check_rpe(fr1, delta, unit, evo_unit, all_pairs=True)
    assert ours.translation.count > 600


def test_rpe_with_sim3_alignment_equals_evo(trajectories_dir):
    orb = Pair(trajectories_dir, *TUM_PAIRS["fr2_desk_orb"])
    ours = _check_rpe(orb, 1.0, "m", evo_metrics.Unit.meters, align="sim3")
    assert ours.scale != 1.0


# ------------------------------------------------------------ KITTI devkit drift
def devkit_errors(poses_gt, poses_result, lengths, step_size):
    """evaluate_odometry.cpp, calcSequenceErrors & co, transcribed line by line (float64)."""

    def trajectory_distances(poses):
        dist = [0.0]
        for i in range(1, len(poses)):
            p1, p2 = poses[i - 1], poses[i]
            dx = p1[0][3] - p2[0][3]
            dy = p1[1][3] - p2[1][3]
            dz = p1[2][3] - p2[2][3]
            dist.append(dist[i - 1] + math.sqrt(dx * dx + dy * dy + dz * dz))
        return dist

    def last_frame_from_segment_length(dist, first_frame, length):
        for i in range(first_frame, len(dist)):
            if dist[i] > dist[first_frame] + length:
                return i
        return -1

    def rotation_error(pose_error):
        a, b, c = pose_error[0][0], pose_error[1][1], pose_error[2][2]
        d = 0.5 * (a + b + c - 1.0)
        return math.acos(max(min(d, 1.0), -1.0))

    def translation_error(pose_error):
        dx, dy, dz = pose_error[0][3], pose_error[1][3], pose_error[2][3]
        return math.sqrt(dx * dx + dy * dy + dz * dz)

    err = []
    dist = trajectory_distances(poses_gt)
    for first_frame in range(0, len(poses_gt), step_size):
        for length in lengths:
            last_frame = last_frame_from_segment_length(dist, first_frame, length)
            if last_frame == -1:
                continue
            pose_delta_gt = np.linalg.inv(poses_gt[first_frame]) @ poses_gt[last_frame]
            pose_delta_result = np.linalg.inv(poses_result[first_frame]) @ poses_result[last_frame]
            pose_error = np.linalg.inv(pose_delta_result) @ pose_delta_gt
            r_err = rotation_error(pose_error)
            t_err = translation_error(pose_error)
            err.append((first_frame, last_frame, r_err / length, t_err / length, length))
    return err


def devkit_stats(err):
    """saveStats: plain means of t_err and r_err over all segments."""
    t_err = sum(e[3] for e in err)
    r_err = sum(e[2] for e in err)
    return t_err / len(err), r_err / len(err)


def devkit_length_curve(err, lengths):
    """saveErrorPlots (path-length part): per-length means, only lengths with >= 3 segments."""
    out = {}
    for length in lengths:
        t_err = r_err = num = 0.0
        for e in err:
            if abs(e[4] - length) < 1.0:
                t_err += e[3]
                r_err += e[2]
                num += 1
        if num > 2.5:
            out[length] = (t_err / num, r_err / num)
    return out


def _check_drift(est_poses, ref_poses, lengths, step):
    ours = metrics.kitti_drift(est_poses, ref_poses, lengths=lengths, step=step)
    err = devkit_errors(ref_poses, est_poses, lengths, step)
    assert ours.segments == len(err) > 0
    np.testing.assert_array_equal(ours.first_frame, [e[0] for e in err])
    np.testing.assert_array_equal(ours.last_frame, [e[1] for e in err])
    np.testing.assert_allclose(ours.r_err, [e[2] for e in err], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.t_err, [e[3] for e in err], rtol=1e-9, atol=1e-12)
    t_mean, r_mean = devkit_stats(err)
    assert ours.trans_pct == pytest.approx(100.0 * t_mean, rel=1e-9)
    assert ours.rot_deg_per_m == pytest.approx(math.degrees(r_mean), rel=1e-9)
    assert ours.rot_deg_per_100m == pytest.approx(100.0 * math.degrees(r_mean), rel=1e-9)
    assert ours.trans_median_pct == pytest.approx(100.0 * np.median([e[3] for e in err]), rel=1e-9)
    return ours, devkit_length_curve(err, lengths)


def test_kitti_drift_equals_devkit_on_kitti_00(trajectories_dir):
    est = Trajectory.read_kitti(trajectories_dir / "KITTI_00_ORB.txt").poses
    ref = Trajectory.read_kitti(trajectories_dir / "KITTI_00_gt.txt").poses
    ours, curve = _check_drift(est, ref, metrics.KITTI_LENGTHS, metrics.KITTI_STEP)
    assert sorted(curve) == list(metrics.KITTI_LENGTHS)
    for entry in ours.per_length:
        t_mean, r_mean = curve[entry.length]
        assert entry.trans_pct == pytest.approx(100.0 * t_mean, rel=1e-9)
        assert entry.rot_deg_per_m == pytest.approx(math.degrees(r_mean), rel=1e-9)
    # ORB-SLAM2 (stereo) on KITTI 00, as published (Mur-Artal & Tardos 2017, Table II).
    assert round(ours.trans_pct, 2) == 0.70
    assert round(ours.rot_deg_per_100m, 2) == 0.25


def test_kitti_drift_equals_devkit_on_indoor_lengths(fr1):
    lengths = (0.1, 0.2, 0.3, 0.5, 0.8, 1.3)
    ours, _ = _check_drift(fr1.est_poses, fr1.ref_poses, lengths, step=5)
    counts = {e.length: e.count for e in ours.per_length}
    assert counts[0.1] > counts[1.3] > 0


def test_evaluate_trajectory_summary_equals_evo(fr1):
    out = metrics.evaluate_trajectory(fr1.est, fr1.ref, max_diff=0.01, align="se3", rpe_delta=1)
    ref, est = fr1.copies()
    ape = evo_ape(ref, est, evo_metrics.PoseRelation.translation_part, align=True)
    assert out["frames_associated"] == est.num_poses
    for key, stat in (("ate_rmse_m", "rmse"), ("ate_median_m", "median"), ("ate_max_m", "max")):
        assert abs(out[key] - ape.stats[stat]) <= TOL
    for key, relation in (("rpe_trans_rmse_m", evo_metrics.PoseRelation.translation_part),
                          ("rpe_rot_rmse_deg", evo_metrics.PoseRelation.rotation_angle_deg)):
        result = _evo_rpe(fr1, relation, 1, evo_metrics.Unit.frames, align=True)
        assert abs(out[key] - result.stats["rmse"]) <= TOL
    assert 8.0 < out["path_length_m"] < 80.0  # fr1/xyz: metres of hand-held motion
    assert out["drift_lengths_m"] == [float(i) for i in range(1, 9)]  # auto: 1..8 m
    assert out["drift_segments"] > 100 and out["warnings"] == []
