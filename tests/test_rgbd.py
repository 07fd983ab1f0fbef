"""RGB-D folder readers: 7-Scenes (real data) and TUM RGB-D (synthetic folders)."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
from PIL import Image

from voxslam.core import se3
from voxslam.core.camera import PinholeIntrinsics
from voxslam.data import describe, open_dataset
from voxslam.data import rgbd
from voxslam.data.rgbd import (
    ROS_DEFAULT_INTRINSICS,
    TUM_INTRINSICS,
    SevenScenesDataset,
    TumRgbdDataset,
    depth_from_raw,
    depth_image_to_frame,
    read_depth_png,
)
from voxslam.core.errors import DatasetError, DatasetWarning, EmptyFramesWarning, VoxslamWarning


def _write_png16(path, raw):
    Image.fromarray(np.asarray(raw, dtype=np.uint16)).save(path)


# ------------------------------------------------------------------------- 7-Scenes (real)
def test_sevenscenes_count_intrinsics_and_stamps(sevenscenes_dir):
    data = open_dataset(sevenscenes_dir)
    assert isinstance(data, SevenScenesDataset)
    assert len(data) == 600
    k = data.intrinsics
    assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 585.0, 585.0, 320.0, 240.0)
    np.testing.assert_allclose(data.stamps(), np.arange(600) / 30.0)


def test_sevenscenes_frame_is_plausible_and_backprojected(sevenscenes_dir):
    data = SevenScenesDataset(sevenscenes_dir)
    frame = data[123]
    assert frame.index == 123 and frame.stamp == pytest.approx(123 / 30.0)
    assert frame.image_shape == (480, 640)
    raw = np.asarray(Image.open(sevenscenes_dir / "frame-000123.depth.png")).astype(np.int64)
    valid = (raw > 0) & (raw < 65535)
    # every measured pixel of this frame lies in the default 0.3-5 m range, so all are kept
    assert len(frame) == valid.sum()
    assert 150_000 < len(frame) <= 640 * 480
    z = frame.points[:, 2]
    assert 0.5 < z.min() and z.max() < 4.5
    assert np.all(np.isfinite(frame.points))
    # pixel index -> exact pinhole back-projection of the raw millimetre value
    rows, cols = np.divmod(frame.pixels, 640)
    depth_m = raw[rows, cols] / 1000.0
    np.testing.assert_allclose(z, depth_m)
    np.testing.assert_allclose(frame.points[:, 0], (cols - 320.0) / 585.0 * depth_m)
    np.testing.assert_allclose(frame.points[:, 1], (rows - 240.0) / 585.0 * depth_m)
    assert frame.colors is None


def test_sevenscenes_depth_limits_cut_points(sevenscenes_dir):
    full = SevenScenesDataset(sevenscenes_dir, limit=1)[0]
    near = SevenScenesDataset(sevenscenes_dir, limit=1, min_depth=1.0, max_depth=2.0)[0]
    z = full.points[:, 2]
    assert len(near) == np.count_nonzero((z >= 1.0) & (z <= 2.0))
    assert 0 < len(near) < len(full)
    assert near.points[:, 2].min() >= 1.0 and near.points[:, 2].max() <= 2.0


def test_sevenscenes_stride_limit_and_gt_match_pose_files(sevenscenes_dir):
    data = SevenScenesDataset(sevenscenes_dir, stride=7, limit=5)
    assert len(data) == 5
    frames = list(data)
    assert [f.index for f in frames] == list(range(5))
    assert [f.meta["file_number"] for f in frames] == [0, 7, 14, 21, 28]
    np.testing.assert_allclose([f.stamp for f in frames], np.array([0, 7, 14, 21, 28]) / 30.0)
    for f in frames:
        expected = np.loadtxt(sevenscenes_dir / f"frame-{f.meta['file_number']:06d}.pose.txt")
        np.testing.assert_array_equal(f.gt_pose[:3, 3], expected[:3, 3])
        np.testing.assert_allclose(f.gt_pose, expected, atol=3e-4)  # rotation re-orthonormalised
        rot = f.gt_pose[:3, :3]
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    # random access gives the same frame as streaming
    np.testing.assert_array_equal(data[3].points, frames[3].points)
    np.testing.assert_array_equal(data[-1].pixels, frames[4].pixels)
    with pytest.raises(IndexError):
        data[5]


def test_sevenscenes_len_and_gt_trajectory_read_no_depth(sevenscenes_dir, monkeypatch):
    def refuse(path):
        raise AssertionError(f"depth image read: {path}")

    monkeypatch.setattr(rgbd, "read_depth_png", refuse)
    data = SevenScenesDataset(sevenscenes_dir, stride=2)
    assert len(data) == 300
    traj = data.gt_trajectory()
    assert len(traj) == 300
    np.testing.assert_allclose(traj.stamps, np.arange(0, 600, 2) / 30.0)
    np.testing.assert_allclose(traj.poses[10], np.loadtxt(sevenscenes_dir / "frame-000020.pose.txt"), atol=3e-4)
    # 7-Scenes moves at most ~3.6 cm per frame (30 Hz)
    steps = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1)
    assert steps.max() < 2 * 0.05


def test_sevenscenes_rotation_steps_are_not_biased(sevenscenes_dir):
    """The stored rotations are scaled by ~0.99993; read as-is, every step would measure ~1 deg."""
    traj = SevenScenesDataset(sevenscenes_dir, limit=10).gt_trajectory()
    steps = se3.rotation_angle_deg(se3.relative(traj.poses[:-1], traj.poses[1:]))
    assert steps.max() < 0.5  # the camera barely turns over the first frames
    raw = np.array([np.loadtxt(sevenscenes_dir / f"frame-{i:06d}.pose.txt") for i in range(10)])
    assert se3.rotation_angle_deg(se3.relative(raw[:-1], raw[1:])).min() > 0.9


def test_sevenscenes_poses_align_consecutive_frames(sevenscenes_dir):
    """Points in the optical frame + world_T_camera poses put overlapping frames on each other."""
    from scipy.spatial import cKDTree

    data = SevenScenesDataset(sevenscenes_dir)
    a, b = data[100], data[103]
    world_a = se3.transform_points(a.gt_pose, a.points[::50])
    world_b = se3.transform_points(b.gt_pose, b.points[::7])
    dist, _ = cKDTree(world_b).query(world_a)
    assert np.median(dist) < 0.015
    # a wrong convention (camera_T_world) would scatter them
    wrong = se3.transform_points(se3.inverse(a.gt_pose), a.points[::50])
    assert np.median(cKDTree(world_b).query(wrong)[0]) > 0.1


def test_sevenscenes_describe(sevenscenes_dir):
    text = describe(sevenscenes_dir)
    assert "7-Scenes" in text and "600" in text and "fx=585" in text
    assert "ground truth: yes" in text and "0.3 .. 5 m" in text
    stats = SevenScenesDataset(sevenscenes_dir, limit=10).pairing_stats()
    assert (stats["frames"], stats["paired"], stats["offset_max_s"]) == (10, 10, 0.0)


def test_sevenscenes_colors_optional(sevenscenes_dir):
    frame = SevenScenesDataset(sevenscenes_dir, limit=1, with_color=True)[0]
    assert frame.colors.shape == frame.points.shape
    assert frame.colors.min() >= 0 and frame.colors.max() <= 1 and frame.colors.std() > 0.01


# ------------------------------------------------------------------- 7-Scenes error cases
def _mini_sevenscenes(folder, n=3, with_intrinsics=True, depth_mm=1500, shape=(6, 8)):
    """``n`` frames of a flat wall, ``shape`` (H, W) pixels (6 x 8: too few points to localize; 48 x 64
    is enough), intrinsics with the 6 x 8 image's field of view."""
    folder.mkdir(parents=True, exist_ok=True)
    raw = np.full(shape, depth_mm, np.uint16)
    raw[0, 0] = 0
    raw[0, 1] = 65535
    for i in range(n):
        _write_png16(folder / f"frame-{i:06d}.depth.png", raw)
        pose = se3.make_pose(translation=[0.1 * i, 0, 0])
        np.savetxt(folder / f"frame-{i:06d}.pose.txt", pose)
    if with_intrinsics:
        f = 10.0 * shape[1] / 8
        np.savetxt(folder / "camera-intrinsics.txt", [[f, 0, shape[1] / 2], [0, f, shape[0] / 2], [0, 0, 1]])
    return folder


def test_sevenscenes_invalid_values_dropped(tmp_path):
    data = SevenScenesDataset(_mini_sevenscenes(tmp_path / "seq"))
    frame = data[1]
    assert len(frame) == 6 * 8 - 2
    assert 0 not in frame.pixels and 1 not in frame.pixels
    np.testing.assert_allclose(frame.points[:, 2], 1.5)
    np.testing.assert_allclose(frame.gt_pose[:3, 3], [0.1, 0, 0])


def test_sevenscenes_two_files_of_one_frame_number_are_refused(tmp_path):
    """Before (probe): frame-3.depth.png beside frame-000003.depth.png counted 15 of 16 images and
    dropped one without a word."""
    import shutil
    folder = _mini_sevenscenes(tmp_path / "seq", n=4)
    shutil.copy(folder / "frame-000003.depth.png", folder / "frame-3.depth.png")
    with pytest.raises(DatasetError, match=r"frame-000003.depth.png and frame-3.depth.png are the same frame number 3"):
        SevenScenesDataset(folder)


def test_sevenscenes_missing_intrinsics_is_clear(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq", with_intrinsics=False)
    with pytest.raises(DatasetError, match=r"camera-intrinsics\.txt.*missing.*fx=fy=585"):
        SevenScenesDataset(folder)
    data = SevenScenesDataset(folder, intrinsics=(10.0, 10.0, 4.0, 3.0))
    assert data.intrinsics == PinholeIntrinsics(8, 6, 10.0, 10.0, 4.0, 3.0)


def test_sevenscenes_8bit_png_is_rejected(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq")
    Image.fromarray(np.full((6, 8), 150, np.uint8)).save(folder / "frame-000002.depth.png")
    data = SevenScenesDataset(folder)
    data[0]  # the 16-bit frames still read
    with pytest.raises(DatasetError, match=r"frame-000002\.depth\.png.*8-bit.*16-bit"):
        data[2]
    Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(folder / "frame-000001.depth.png")
    with pytest.raises(DatasetError, match=r"frame-000001\.depth\.png.*RGB"):
        data[1]


def test_sevenscenes_garbled_or_missing_pose(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq")
    (folder / "frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0 zero\n")
    data = SevenScenesDataset(folder)
    with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt.*garbled"):
        data[1]
    with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt"):
        data.gt_trajectory()
    (folder / "frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt.*12 numbers, expected 16"):
        data[1]
    for text, why in (("-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "mirror image"),
                      ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not orthonormal"),
                      ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0.5 0 0 1\n", "transposed")):
        (folder / "frame-000001.pose.txt").write_text(text)
        with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt: pose is not a rigid .*" + why):
            data[1]
    (folder / "frame-000001.pose.txt").unlink()
    with pytest.raises(DatasetError, match=r"frame-000001\.pose\.txt.*missing"):
        SevenScenesDataset(folder)


def test_sevenscenes_without_any_pose_has_no_gt(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq")
    for p in folder.glob("*.pose.txt"):
        p.unlink()
    data = SevenScenesDataset(folder)
    assert data[0].gt_pose is None and data.gt_trajectory() is None


def test_missing_and_empty_folders(tmp_path):
    with pytest.raises(DatasetError, match="no such"):
        open_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no such folder"):
        SevenScenesDataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no such folder"):
        TumRgbdDataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"no frame-NNNNNN\.depth\.png"):
        SevenScenesDataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match=r"depth\.txt.*missing"):
        TumRgbdDataset(tmp_path / "empty")
    with pytest.raises(DatasetError):
        open_dataset(tmp_path / "empty")


def test_bad_arguments(tmp_path):
    folder = _mini_sevenscenes(tmp_path / "seq")
    with pytest.raises(DatasetError, match="stride"):
        SevenScenesDataset(folder, stride=0)
    with pytest.raises(DatasetError, match="min_depth"):
        SevenScenesDataset(folder, min_depth=2.0, max_depth=1.0)
    with pytest.raises(DatasetError, match="intrinsics are for 640 x 480"):
        SevenScenesDataset(folder, intrinsics="kinect")
    with pytest.raises(DatasetError, match="unknown intrinsics name"):
        SevenScenesDataset(folder, intrinsics="fr9")


# ------------------------------------------------------------------------ TUM (synthetic)
W, H = 80, 60
K_TEST = (60.0, 62.0, 39.5, 29.5)
T0 = 1305031102.0


def _plane_raw(z0=1.2, slope=0.01):
    """A tilted plane: depth grows by ``slope`` m per image column, TUM units (5000 = 1 m)."""
    cols = np.arange(W)[None, :].repeat(H, axis=0)
    return np.round((z0 + slope * cols) * 5000).astype(np.uint16)


def _gt_pose(t):
    """Constant-velocity motion: 0.5 m/s along x and 30 deg/s about z."""
    dt = t - T0
    return se3.make_pose(se3.rotvec_to_matrix([0.0, 0.0, np.radians(30.0) * dt]), [0.5 * dt, 0.1, 1.0])


def _make_tum(folder, n=6, gt_start=T0 - 1.0, rgb_missing=(), with_gt=True):
    (folder / "depth").mkdir(parents=True)
    (folder / "rgb").mkdir()
    depth_lines = ["# depth maps", "# timestamp filename"]
    rgb_lines = ["# color images"]
    for i in range(n):
        t = T0 + 0.0333 * i
        raw = _plane_raw(z0=1.0 + 0.1 * i)
        raw[5, 7] = 0  # one hole per image
        _write_png16(folder / "depth" / f"{t:.6f}.png", raw)
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
        if i not in rgb_missing:
            tr = t + 0.004 * (1 if i % 2 else -1)
            Image.fromarray(np.full((H, W, 3), (10 * i, 100, 200), np.uint8)).save(folder / "rgb" / f"{tr:.6f}.png")
            rgb_lines.append(f"{tr:.6f} rgb/{tr:.6f}.png")
    # shuffled order in the list files must not matter
    (folder / "depth.txt").write_text("\n".join(depth_lines[:2] + depth_lines[2:][::-1]) + "\n")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    if with_gt:
        stamps = np.arange(gt_start, T0 + 0.0333 * n + 0.5, 0.01)
        lines = ["# ground truth trajectory"]
        for t in stamps:
            p = _gt_pose(t)
            q = se3.matrix_to_quat(p[:3, :3])
            lines.append(f"{t:.4f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], *q)))
        (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return folder


def test_tum_plane_backprojection_exact(tmp_path):
    folder = _make_tum(tmp_path / "seq")
    data = open_dataset(folder, intrinsics=K_TEST)
    assert isinstance(data, TumRgbdDataset) and len(data) == 6
    fx, fy, cx, cy = K_TEST
    for frame in data:
        i = frame.index
        assert frame.stamp == pytest.approx(T0 + 0.0333 * i, abs=1e-6)
        assert frame.image_shape == (H, W) and len(frame) == W * H - 1
        assert 5 * W + 7 not in frame.pixels
        rows, cols = np.divmod(frame.pixels, W)
        z = np.round((1.0 + 0.1 * i + 0.01 * cols) * 5000) / 5000.0
        np.testing.assert_allclose(frame.points[:, 2], z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(frame.points[:, 0], (cols - cx) / fx * z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(frame.points[:, 1], (rows - cy) / fy * z, rtol=0, atol=1e-12)
        # the points lie on the plane z = z0 + 0.01 * u with u = fx * x / z + cx
        u = fx * frame.points[:, 0] / frame.points[:, 2] + cx
        np.testing.assert_allclose(frame.points[:, 2], 1.0 + 0.1 * i + 0.01 * u, atol=1e-4)


def test_tum_gt_interpolated_at_depth_stamps(tmp_path):
    data = TumRgbdDataset(_make_tum(tmp_path / "seq"), intrinsics=K_TEST)
    traj = data.gt_trajectory()
    assert traj is not None and len(traj) == len(data)
    for t, pose, frame in zip(traj.stamps, traj.poses, data):
        expected = _gt_pose(t)  # constant velocity: interpolation is exact up to file rounding
        np.testing.assert_allclose(pose[:3, 3], expected[:3, 3], atol=1e-6)
        assert se3.rotation_angle_deg(pose[:3, :3].T @ expected[:3, :3]) < 1e-4
        np.testing.assert_array_equal(frame.gt_pose, pose)
        assert frame.meta["offset_s"] <= 0.005 + 1e-6
    stats = data.pairing_stats()
    assert stats["frames"] == stats["paired"] == 6 and stats["unpaired"] == 0
    assert 0 < stats["offset_max_s"] <= 0.005 + 1e-6 and stats["poses"] > 100


def test_tum_gt_missing_before_start_and_absent_file(tmp_path):
    # ground truth starts between frame 1 and frame 2
    data = TumRgbdDataset(_make_tum(tmp_path / "a", gt_start=T0 + 0.05), intrinsics=K_TEST)
    has = [f.gt_pose is not None for f in data]
    assert has == [False, False, True, True, True, True]
    assert data.gt_trajectory() is None
    assert "4 of 6 frames" in data.describe()
    assert data.pairing_stats()["unpaired"] == 2 and np.isnan(data[0].meta["offset_s"])
    # without groundtruth.txt every gt_pose is None
    data = TumRgbdDataset(_make_tum(tmp_path / "b", with_gt=False), intrinsics=K_TEST)
    assert all(f.gt_pose is None for f in data) and data.gt_trajectory() is None
    assert "groundtruth.txt absent" in data.describe()


def test_tum_gt_gap_is_not_bridged(tmp_path):
    folder = _make_tum(tmp_path / "seq")
    lines = (folder / "groundtruth.txt").read_text().splitlines()
    keep = [ln for ln in lines if ln.startswith("#") or not (T0 + 0.05 < float(ln.split()[0]) < T0 + 0.09)]
    (folder / "groundtruth.txt").write_text("\n".join(keep) + "\n")
    data = TumRgbdDataset(folder, intrinsics=K_TEST)  # frame 2 (t0 + 0.0666) falls in the gap
    assert [f.gt_pose is None for f in data] == [False, False, True, False, False, False]
    wide = TumRgbdDataset(folder, intrinsics=K_TEST, max_time_diff=0.05)
    assert wide[2].gt_pose is not None


def test_tum_color_association_by_nearest_stamp(tmp_path):
    folder = _make_tum(tmp_path / "seq", rgb_missing=(3,))
    data = TumRgbdDataset(folder, intrinsics=K_TEST, with_color=True)
    # frame 3 has no colour image within 0.02 s (its neighbours are 0.029 s away): dropped
    assert len(data) == 5
    for frame, i in zip(data, [0, 1, 2, 4, 5]):
        assert frame.stamp == pytest.approx(T0 + 0.0333 * i, abs=1e-6)
        assert frame.meta["rgb_dt"] == pytest.approx(0.004, abs=1e-5)
        np.testing.assert_allclose(frame.colors[0], np.array([10 * i, 100, 200]) / 255.0)
    # depth only: every depth image is a frame
    assert len(TumRgbdDataset(folder, intrinsics=K_TEST)) == 6
    # a wide tolerance associates frame 3 with the nearer neighbour
    wide = TumRgbdDataset(folder, intrinsics=K_TEST, with_color=True, max_time_diff=0.05)
    assert len(wide) == 6 and wide[3].meta["rgb_dt"] < 0.05


def test_tum_stride_limit_and_depth_range(tmp_path):
    folder = _make_tum(tmp_path / "seq")
    data = TumRgbdDataset(folder, intrinsics=K_TEST, stride=2, limit=2)
    assert len(data) == 2
    assert [f.stamp for f in data] == pytest.approx([T0, T0 + 0.0666], abs=1e-6)
    near = TumRgbdDataset(folder, intrinsics=K_TEST, max_depth=1.3)[0]  # z = 1.0 .. 1.79
    assert near.points[:, 2].max() <= 1.3 and len(near) == H * np.count_nonzero(1.0 + 0.01 * np.arange(W) <= 1.3) - 1  # minus the hole


def test_tum_default_intrinsics_from_folder_name(tmp_path):
    def one_frame(name):
        folder = tmp_path / name
        (folder / "depth").mkdir(parents=True)
        _write_png16(folder / "depth" / "1.0.png", np.full((480, 640), 5000, np.uint16))
        (folder / "depth.txt").write_text("1.0 depth/1.0.png\n")
        return folder

    assert TumRgbdDataset(one_frame("rgbd_dataset_freiburg2_desk")).intrinsics == TUM_INTRINSICS["fr2"]
    assert TumRgbdDataset(one_frame("fr3_office")).intrinsics == TUM_INTRINSICS["fr3"]
    plain = TumRgbdDataset(one_frame("my_kinect_run"))
    assert plain.intrinsics == ROS_DEFAULT_INTRINSICS
    assert "ROS default" in plain.describe()
    assert TumRgbdDataset(one_frame("freiburg1_x"), intrinsics="ros").intrinsics == ROS_DEFAULT_INTRINSICS
    frame = plain[0]
    np.testing.assert_allclose(frame.points[:, 2], 1.0)


def test_tum_errors(tmp_path):
    folder = _make_tum(tmp_path / "seq")
    (folder / "depth.txt").write_text("1305031102.0\n")
    with pytest.raises(DatasetError, match=r"depth\.txt, line 1.*timestamp filename"):
        TumRgbdDataset(folder)
    (folder / "depth.txt").write_text("# nothing\n")
    with pytest.raises(DatasetError, match=r"depth\.txt.*no depth images"):
        TumRgbdDataset(folder)
    (folder / "depth.txt").write_text(f"{T0} depth/missing.png\n")
    with pytest.raises(DatasetError, match=r"missing\.png.*not found"):
        TumRgbdDataset(folder, intrinsics=K_TEST)


# ------------------------------------------------------------------------------ helpers
def test_read_depth_png_roundtrip_and_non_png(tmp_path):
    raw = np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000
    _write_png16(tmp_path / "d.png", raw)
    np.testing.assert_array_equal(read_depth_png(tmp_path / "d.png"), raw)
    (tmp_path / "x.png").write_bytes(b"not a png at all, just text" * 3)
    with pytest.raises(DatasetError, match=r"x\.png: not a PNG"):
        read_depth_png(tmp_path / "x.png")
    shutil.copy(tmp_path / "d.png", tmp_path / "t.png")
    data = (tmp_path / "t.png").read_bytes()
    (tmp_path / "t.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"t\.png"):
        read_depth_png(tmp_path / "t.png")


def test_depth_image_to_frame_limits_and_colors():
    k = PinholeIntrinsics(4, 2, 2.0, 2.0, 1.5, 0.5)
    depth = depth_from_raw(np.array([[0, 100, 1000, 6000], [65535, 300, 2000, 4000]], np.uint16), 1000.0,
                           invalid=(0, 65535))
    color = np.arange(24, dtype=np.uint8).reshape(2, 4, 3)
    frame = depth_image_to_frame(depth, k, index=3, stamp=0.5, min_depth=0.3, max_depth=5.0, color=color)
    np.testing.assert_array_equal(frame.pixels, [2, 5, 6, 7])
    np.testing.assert_allclose(frame.points[:, 2], [1.0, 0.3, 2.0, 4.0])
    np.testing.assert_allclose(frame.points[0], [(2 - 1.5) / 2.0, (0 - 0.5) / 2.0, 1.0])
    np.testing.assert_allclose(frame.colors, color.reshape(-1, 3)[[2, 5, 6, 7]] / 255.0)
    unlimited = depth_image_to_frame(depth, k, index=0, stamp=0.0, min_depth=None, max_depth=None)
    assert len(unlimited) == 6


# ------------------------------------------------------------------- empty frames (as bags)
def test_all_zero_depth_frame_is_kept_counted_and_warned_like_bags(tmp_path):
    # Before: an all-zero depth image was yielded silently as an empty frame (no count, no
    # warning) and on_empty= was not accepted, while a bag refused the same empty frame.
    folder = _mini_sevenscenes(tmp_path / "seq", n=4)
    _write_png16(folder / "frame-000002.depth.png", np.zeros((6, 8), np.uint16))
    data = SevenScenesDataset(folder)
    with pytest.warns(EmptyFramesWarning, match=r"1 of 4 frames had no valid points \(no depth in 0\.3 \.\. 5 m\).*"
                                                 r"frame 2 \(frame-000002\.depth\.png\).*--on-empty error"):
        frames = list(data)
    assert [f.index for f in frames] == [0, 1, 2, 3] and len(data) == 4
    assert [len(f) for f in frames] == [46, 46, 0, 46] and frames[2].gt_pose is not None
    assert data.empty_frames == {2: "frame-000002.depth.png"}
    with pytest.raises(DatasetError, match=r"frame 2 \(frame-000002\.depth\.png\) has no valid points.*"
                                           r"--on-empty keep"):
        list(open_dataset(folder, on_empty="error"))
    with pytest.raises(DatasetError, match="on_empty must be 'keep' or 'error'"):
        SevenScenesDataset(folder, on_empty="drop")

    tum = _make_tum(tmp_path / "tum")
    first = sorted((tum / "depth").iterdir())[0]
    _write_png16(first, np.zeros((H, W), np.uint16))
    data = TumRgbdDataset(tum, intrinsics=K_TEST)
    with pytest.warns(EmptyFramesWarning, match=r"1 of 6 frames.*frame 0 \(depth/"):
        assert len(data[0]) == 0
    with pytest.raises(DatasetError, match=r"frame 0 \(depth/.*no valid points"):
        TumRgbdDataset(tum, intrinsics=K_TEST, on_empty="error")[0]
    with warnings.catch_warnings():  # describe() says "0 valid points" itself
        warnings.simplefilter("error", EmptyFramesWarning)
        assert "frame 0: 0 valid points" in data.describe()


def test_rgbd_intrinsics_messages_say_what_to_type(tmp_path):
    # Before: "pass intrinsics= explicitly ... (intrinsics='kinect')" named only the Python keyword.
    folder = _mini_sevenscenes(tmp_path / "seq", with_intrinsics=False)
    with pytest.raises(DatasetError, match=r"--intrinsics kinect \(or --intrinsics fx,fy,cx,cy; Python: "
                                           r"intrinsics='kinect'"):
        SevenScenesDataset(folder)
    with pytest.raises(DatasetError, match=r"unknown intrinsics name 'fr9'.*--intrinsics 585,585,320,240"):
        SevenScenesDataset(folder, intrinsics="fr9")
    with pytest.raises(DatasetError, match=r"--intrinsics NAME or --intrinsics fx,fy,cx,cy"):
        SevenScenesDataset(folder, intrinsics=(1.0, 2.0))


def test_real_sevenscenes_frames_are_unchanged_and_silent(sevenscenes_dir):
    # Before: (guard) the new empty-frame handling must not change or flag real frames.
    data = SevenScenesDataset(sevenscenes_dir, stride=100)
    with warnings.catch_warnings():
        warnings.simplefilter("error", VoxslamWarning)
        frames = list(data)
    assert len(frames) == 6 and not data.empty_frames and min(len(f) for f in frames) > 100_000


def test_tum_repeated_depth_stamps_are_refused(tmp_path):
    """Before: a repeated line (or stamp) in depth.txt was read as another frame with the same
    stamp, taking another image's ground truth and writing repeated stamps to the trajectory."""
    folder = _make_tum(tmp_path / "seq", n=4)
    lines = (folder / "depth.txt").read_text().splitlines()
    (folder / "depth.txt").write_text("\n".join(lines + [lines[-1]]) + "\n")
    with pytest.raises(DatasetError, match=r"depth\.txt: stamp .* does not follow .*remove the repeated lines"):
        open_dataset(folder, intrinsics=K_TEST)


def test_tum_ground_truth_that_pairs_with_no_frame_warns(tmp_path):
    """Before: a groundtruth.txt on another clock gave a run without any metric, silently."""
    folder = _make_tum(tmp_path / "seq", n=4)
    gt = folder / "groundtruth.txt"
    gt.write_text("\n".join(f"{float(line.split()[0]) + 100.0:.4f} {line.split(' ', 1)[1]}" if line[0] != "#" else line
                            for line in gt.read_text().splitlines()) + "\n")   # another clock: 100 s later
    with pytest.warns(DatasetWarning, match=r"groundtruth\.txt: none of its \d+ poses pairs with a depth image"):
        data = open_dataset(folder, intrinsics=K_TEST)
    assert data.gt_trajectory() is None


@pytest.mark.parametrize("k, words", [
    ("585 0 320\n0 585 240\n0 0 1\n", "on or outside the edge.*--intrinsics 292.5,292.5,160,120"),   # 640x480 K
    ("146.25 0 80\n0 146.25 60\n0 0 1\n", "25 % of the image away.*--intrinsics 292.5,292.5,160,120"),  # 160x120 K
])
def test_intrinsics_of_another_image_size_are_refused_with_the_scaled_ones(tmp_path, k, words):
    """Before: 7-Scenes depth decimated to 320x240 beside the original 640x480 camera-intrinsics.txt
    ran without a word (principal point in the image's corner; ATE 0.031 against 0.008 m)."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=2, shape=(240, 320))
    (folder / "camera-intrinsics.txt").write_text(k)
    with pytest.raises(DatasetError, match=words):
        open_dataset(folder)


def test_tum_ground_truth_at_30_hz_is_interpolated(tmp_path):
    """Before: interpolation wanted both neighbours within max_time_diff (0.02 s), so ground
    truth slower than 25 Hz never paired, even 2 ms from every depth stamp (and the warning
    blamed another clock). Now the nearer within 0.02 s and the two within 1.5 periods."""
    folder = _make_tum(tmp_path / "seq")
    lines = ["# ground truth at 30 Hz, 2 ms before each depth image"]
    for t in T0 - 0.002 + 0.0333 * np.arange(-1, 8):
        p = _gt_pose(t)
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], *se3.matrix_to_quat(p[:3, :3]))))
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    data = TumRgbdDataset(folder, intrinsics=K_TEST)
    assert all(f.gt_pose is not None for f in data)
    for f in data:   # the pose moves smoothly: interpolated over 33 ms to well under a millimetre
        np.testing.assert_allclose(f.gt_pose[:3, 3], _gt_pose(f.stamp)[:3, 3], atol=5e-4)


def test_camera_intrinsics_file_takes_comments_and_commas_and_names_what_it_found(tmp_path):
    """Before: a '# K' comment line or commas were refused with "expected 9 numbers" without
    saying what was found."""
    folder = _mini_sevenscenes(tmp_path / "seq", n=2, shape=(48, 64))
    (folder / "camera-intrinsics.txt").write_text("# K of the depth camera\n80, 0, 32\n0, 80, 24  # fy cy\n0, 0, 1\n")
    assert open_dataset(folder).intrinsics.fx == 80.0
    for text, words in (("80 0 32\n0 80 24\n", "found 6 numbers"), ("80 0 32\n0 f 24\n0 0 1\n", "found 'f'"),
                        ("0 0 32\n0 80 24\n0 0 1\n", "found fx = 0, fy = 80")):
        (folder / "camera-intrinsics.txt").write_text(text)
        with pytest.raises(DatasetError, match=words):
            open_dataset(folder)
