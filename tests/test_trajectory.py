import numpy as np
import pytest

from voxslam.core import se3
from voxslam.core.errors import TrajectoryError
from voxslam.core.trajectory import Trajectory


def helix(n=20):
    poses = []
    for i in range(n):
        rot = se3.rotvec_to_matrix([0, 0, 0.1 * i])
        poses.append(se3.make_pose(rot, [np.cos(0.1 * i), np.sin(0.1 * i), 0.05 * i]))
    return Trajectory(np.arange(n) * 0.1 + 100.0, np.array(poses))


def test_tum_roundtrip(tmp_path):
    traj = helix()
    traj.write_tum(tmp_path / "t.txt")
    back = Trajectory.read_tum(tmp_path / "t.txt")
    np.testing.assert_allclose(back.stamps, traj.stamps)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-8)
    assert Trajectory.read(tmp_path / "t.txt").poses.shape == (20, 4, 4)


def test_kitti_roundtrip(tmp_path):
    traj = helix()
    traj.write_kitti(tmp_path / "k.txt")
    back = Trajectory.read_kitti(tmp_path / "k.txt")
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-8)
    np.testing.assert_array_equal(back.stamps, np.arange(20))
    assert len(Trajectory.read(tmp_path / "k.txt")) == 20


def test_malformed_tum_names_the_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="line 3"):
        Trajectory.read_tum(path)
    path.write_text("1 0 0 0 0 0 0 1\n2 0 0 x 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="line 2"):
        Trajectory.read_tum(path)


def test_missing_file():
    with pytest.raises(TrajectoryError, match="no such"):
        Trajectory.read("does/not/exist.txt")


def test_interpolation_exact_at_samples_and_between():
    traj = helix()
    at = traj.interpolate(traj.stamps)
    np.testing.assert_allclose(at.poses, traj.poses, atol=1e-9)
    mid = traj.interpolate([traj.stamps[3] + 0.05])
    expected_pos = 0.5 * (traj.positions[3] + traj.positions[4])
    np.testing.assert_allclose(mid.positions[0], expected_pos, atol=1e-12)
    yaw = se3.matrix_to_rotvec(mid.poses[0, :3, :3])[2]
    assert yaw == pytest.approx(0.35)
    with pytest.raises(TrajectoryError, match="outside"):
        traj.interpolate([0.0])
    clamped = traj.interpolate([0.0], extrapolate=True)
    np.testing.assert_allclose(clamped.poses[0], traj.poses[0])


def test_length_mismatch():
    with pytest.raises(TrajectoryError):
        Trajectory(np.arange(3), np.tile(np.eye(4), (2, 1, 1)))


def test_path_length():
    traj = Trajectory.from_poses([se3.make_pose(translation=[i, 0, 0]) for i in range(5)])
    assert traj.path_length() == pytest.approx(4.0)


def test_unsorted_tum_file_is_sorted_with_a_warning(tmp_path):
    from voxslam.core.trajectory import TrajectoryOrderWarning

    traj = Trajectory(np.arange(5) * 0.1, np.tile(np.eye(4), (5, 1, 1)))
    traj.poses[:, 0, 3] = np.arange(5) * 1.0
    lines = traj.to_tum_string().splitlines()
    (tmp_path / "shuffled.txt").write_text("\n".join([lines[i] for i in (3, 0, 4, 1, 2)]) + "\n")
    with pytest.warns(TrajectoryOrderWarning, match="shuffled.txt: lines are not in time order"):
        read = Trajectory.read_tum(tmp_path / "shuffled.txt")
    np.testing.assert_allclose(read.stamps, traj.stamps)
    assert read.path_length() == pytest.approx(4.0)


def test_duplicated_tum_stamp_is_kept_with_a_warning(tmp_path):
    """Real ground truth has them (fr2_desk: 1311868229.5760 twice); evo keeps both lines."""
    from voxslam.core.trajectory import TrajectoryOrderWarning

    (tmp_path / "dup.txt").write_text("0.0 0 0 0 0 0 0 1\n0.1 1 0 0 0 0 0 1\n0.1 2 0 0 0 0 0 1\n")
    with pytest.warns(TrajectoryOrderWarning, match=r"dup.txt: 1 timestamp\(s\) appear on more than one line"):
        read = Trajectory.read_tum(tmp_path / "dup.txt")
    assert len(read) == 3 and read.positions[1, 0] == 1.0 and read.positions[2, 0] == 2.0


def test_evaluate_shuffled_real_estimate_gives_the_sorted_numbers(tmp_path):
    """A shuffled copy of a real RGBD-SLAM estimate evaluates like the original (path length,
    RPE), with a note that it was sorted (it used to report 184.9 m instead of 8.0 m)."""
    from conftest import shared_path

    from voxslam.validation.evaluation import evaluate_files

    est = shared_path("trajectories", "freiburg1_xyz-rgbdslam.txt")
    ref = shared_path("trajectories", "freiburg1_xyz-groundtruth.txt")
    lines = [ln for ln in est.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    order = np.random.default_rng(0).permutation(len(lines))
    shuffled = tmp_path / "shuffled.txt"
    shuffled.write_text("\n".join(lines[i] for i in order) + "\n")
    plain = evaluate_files(est, ref)
    mixed = evaluate_files(shuffled, ref)
    for key in ("ate_rmse_m", "rpe_trans_rmse_m", "path_length_m", "drift_trans_pct"):
        assert mixed[key] == pytest.approx(plain[key], rel=1e-9, nan_ok=True), key
    assert any("not in time order" in w for w in mixed["warnings"])


def _moving(n=6):
    return np.array([se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.1 * i]), [0.1 * i, 0.01 * i * i, 0.0])
                     for i in range(n)])


def test_poses_of_another_shape_are_refused_not_reshaped():
    """Before: (N, 3, 4) KITTI-style poses or (N, 12) rows were reshaped into fewer,
    scrambled 4x4 poses."""
    kitti = _moving(4)[:, :3, :]
    for bad in (kitti, kitti.reshape(4, 12)):
        with pytest.raises(TrajectoryError, match="last row 0 0 0 1 appended"):
            Trajectory.from_poses(bad)
    with pytest.raises(TrajectoryError, match=r"got shape \(5, 4\)"):
        Trajectory(np.arange(5.0), np.zeros((5, 4)))
    assert len(Trajectory.from_poses(np.eye(4))) == 1 and len(Trajectory.from_poses([])) == 0


def test_stamps_must_be_finite_and_in_order_and_indexing_stays_in_range():
    poses = _moving(4)
    with pytest.raises(TrajectoryError, match="stamp 2 is nan"):
        Trajectory(np.array([0.0, 1.0, np.nan, 3.0]), poses)
    with pytest.raises(TrajectoryError, match="go backwards at pose 2"):   # it bracketed the wrong pair
        Trajectory(np.array([0.0, 2.0, 1.0, 3.0]), poses).interpolate([1.5])
    t = Trajectory(np.arange(4.0), poses)
    with pytest.raises(TrajectoryError, match="non-finite stamp"):
        t.interpolate([np.nan])
    assert len(t[3]) == 1 and np.array_equal(t[-1].poses, t[3].poses)
    with pytest.raises(IndexError):
        t[4]


def test_writers_refuse_what_the_readers_refuse_and_keep_the_old_file(tmp_path):
    """Before: NaN or non-rigid poses were written over an existing file, which read_tum then
    refused (NaN) or read back as other poses (a scaled rotation)."""
    target = tmp_path / "est.txt"
    target.write_text("0 0 0 0 0 0 0 1\n")
    nan = _moving(4)
    nan[2, 0, 3] = np.nan
    scaled = _moving(4)
    scaled[1, :3, :3] *= 2.0
    for poses, words in ((nan, "pose 2 holds NaN"), (scaled, "pose 1 is not a rigid")):
        for write in ("write_tum", "write_kitti"):
            with pytest.raises(TrajectoryError, match=words):
                getattr(Trajectory(np.arange(4.0), poses), write)(target)
    assert target.read_text() == "0 0 0 0 0 0 0 1\n"


def test_a_byte_order_mark_and_comments_after_the_numbers_are_read_as_evo_reads_them(tmp_path):
    """Before: a UTF-8 BOM gave "not a number in '\\ufeff...'" and an inline '# note' "got 10 numbers"."""
    path = tmp_path / "est.txt"
    path.write_text("\ufeff# timestamp tx ty tz qx qy qz qw\n0.0 1 2 3 0 0 0 1  # start\n0.1 1 2 3.5 0 0 0 1\n",
                    encoding="utf-8")
    traj = Trajectory.read(path)
    assert len(traj) == 2 and traj.positions[1, 2] == 3.5
    kitti = tmp_path / "est_kitti.txt"
    kitti.write_text("\ufeff1 0 0 0 0 1 0 0 0 0 1 0 # first\n1 0 0 1 0 1 0 0 0 0 1 0\n", encoding="utf-8")
    assert len(Trajectory.read(kitti)) == 2
