"""Bag datasets: ROS1 / sqlite3 / mcap round trips, pairing rules, TF chains, errors, atomic writes."""

from __future__ import annotations

import shutil
import struct
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from _bag_helpers import BagBuilder, pose_at, tiny_cloud
from voxslam.core import se3
from voxslam.data import describe, open_dataset
from voxslam.data.bag import BagDataset, describe_bag, pair_poses, pairing_cost, write_sequence_bag
from voxslam.core.errors import DatasetError, DatasetWarning, EmptyFramesWarning, VoxslamWarning

STORAGES = ("mcap", "sqlite3", "ros1")
N_FRAMES = 5


def sequence_records():
    """5 organized 3x4 clouds (one NaN pixel each, moving), colours and poses at 10 Hz."""
    records = []
    for i in range(N_FRAMES):
        pts, cols = tiny_cloud(seed=i, nan_pixel=i)
        records.append((10.0 + 0.1 * i, pts, cols, pose_at(0.2 * i, yaw=0.1 * i)))
    return records


@pytest.fixture(scope="module")
def sequence_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("seq")
    return {st: write_sequence_bag(root / f"seq_{st}", iter(sequence_records()), storage=st) for st in STORAGES}


# ------------------------------------------------------------------ round trips
def test_same_sequence_in_three_storages_reads_back_identical_frames(sequence_bags):
    records = sequence_records()
    frames = {st: list(BagDataset(path)) for st, path in sequence_bags.items()}
    for st in STORAGES:
        assert len(frames[st]) == N_FRAMES
        for i, (frame, (stamp, pts, cols, pose)) in enumerate(zip(frames[st], records)):
            flat = pts.reshape(-1, 3)
            valid = np.flatnonzero(np.isfinite(flat).all(axis=1))
            assert frame.index == i and frame.stamp == pytest.approx(stamp, abs=1e-9)
            np.testing.assert_array_equal(frame.pixels, valid)
            assert frame.image_shape == (3, 4)
            np.testing.assert_array_equal(frame.points, flat[valid].astype(np.float32))
            assert np.abs(frame.colors - cols.reshape(-1, 3)[valid]).max() <= 0.5 / 255 + 1e-12
            np.testing.assert_allclose(frame.gt_pose, pose, atol=1e-12)
            assert frame.meta["offset_s"] == 0.0 and frame.meta["frame_id"] == "camera_optical_frame"
    for st in ("sqlite3", "ros1"):
        for a, b in zip(frames["mcap"], frames[st]):
            assert a.stamp == b.stamp
            for attr in ("points", "colors", "pixels", "gt_pose"):
                np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))


@pytest.mark.parametrize("storage", STORAGES)
def test_describe_lists_topics_types_counts_and_format(sequence_bags, storage):
    text = describe_bag(sequence_bags[storage])
    assert f"{storage} storage" in text
    assert "duration: 0.400 s" in text
    cloud_line = next(line for line in text.splitlines() if line.startswith("/cloud_in"))
    assert "sensor_msgs/msg/PointCloud2" in cloud_line and f" {N_FRAMES} " in cloud_line
    pose_line = next(line for line in text.splitlines() if line.startswith("/gt_odom"))
    assert "geometry_msgs/msg/PoseWithCovarianceStamped" in pose_line
    assert describe(sequence_bags[storage]) == text  # the `voxslam info` entry point


def test_cli_info_prints_the_topic_table(sequence_bags, capsys):
    from voxslam.cli import main

    assert main(["info", str(sequence_bags["mcap"])]) == 0
    out = capsys.readouterr().out
    assert "/cloud_in" in out and "/gt_odom" in out and "zstd chunk compression" in out


def test_open_dataset_accepts_folder_storage_file_and_metadata(sequence_bags):
    folder = sequence_bags["mcap"]
    for path in (folder, folder / f"{folder.name}.mcap", folder / "metadata.yaml"):
        ds = open_dataset(path)
        assert isinstance(ds, BagDataset) and len(ds) == N_FRAMES and ds.name == folder.name
    assert isinstance(open_dataset(sequence_bags["ros1"]), BagDataset)


@pytest.mark.parametrize("storage", STORAGES)
def test_len_stride_limit_and_random_access(sequence_bags, storage):
    path = sequence_bags[storage]
    ds = BagDataset(path, stride=2)
    assert len(ds) == 3
    frames = list(ds)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.meta["message_index"] for f in frames] == [0, 2, 4]
    for i in (2, 0, 1, -1):
        got = ds[i]
        want = frames[i]
        assert got.index == want.index and got.stamp == want.stamp
        np.testing.assert_array_equal(got.points, want.points)
        np.testing.assert_array_equal(got.gt_pose, want.gt_pose)
    with pytest.raises(IndexError):
        ds[3]
    ds.close()
    assert len(BagDataset(path, limit=2)) == 2 and len(list(BagDataset(path, limit=2))) == 2
    assert len(BagDataset(path, stride=2, limit=10)) == 3


def test_gt_trajectory_and_pairing_stats_without_decoding(sequence_bags):
    ds = BagDataset(sequence_bags["sqlite3"])
    traj = ds.gt_trajectory()
    records = sequence_records()
    np.testing.assert_allclose(traj.stamps, [r[0] for r in records])
    np.testing.assert_allclose(traj.poses, [r[3] for r in records], atol=1e-12)
    stats = ds.pairing_stats()
    assert stats["paired"] == N_FRAMES and stats["unpaired"] == 0 and stats["offset_max_s"] == 0.0
    assert stats["pose_source"] == "topic /gt_odom" and stats["poses"] == N_FRAMES


# ------------------------------------------------------------------ pairing
def test_pair_poses_latest_and_interpolate_by_hand():
    pose_stamps = np.array([1.0, 2.0, 3.0])
    poses = np.stack([pose_at(1.0), pose_at(2.0, yaw=0.4), pose_at(3.0)])
    clouds = np.array([0.5, 1.0, 1.5, 3.5])
    paired, out, off = pair_poses(clouds, pose_stamps, poses, "latest")
    assert paired.tolist() == [False, True, True, True]
    np.testing.assert_array_equal(out[1], poses[0])
    np.testing.assert_array_equal(out[2], poses[0])
    np.testing.assert_array_equal(out[3], poses[2])
    np.testing.assert_allclose(off[1:], [0.0, 0.5, 0.5])
    assert np.isnan(off[0]) and np.isnan(out[0]).all()
    paired, out, off = pair_poses(clouds, pose_stamps, poses, "interpolate")
    assert paired.tolist() == [False, True, True, False]
    np.testing.assert_allclose(out[1], poses[0], atol=1e-12)
    mid = out[2]
    np.testing.assert_allclose(mid[:3, 3], (poses[0][:3, 3] + poses[1][:3, 3]) / 2)
    assert se3.rotation_angle_deg(mid[:3, :3]) == pytest.approx(np.degrees(0.2))
    np.testing.assert_allclose(off[1:3], [0.0, 0.5])
    with pytest.raises(DatasetError, match="pairing must be one of"):
        pair_poses(clouds, pose_stamps, poses, "nearest")


def test_pairing_cost_of_a_pose_stream_on_its_own_clock():
    """Clouds at 30 Hz along a straight line at 1 m/s, poses at 100 Hz half a period off: the
    latest pose is up to one pose period old, so up to 1 cm behind; interpolation is exact on a line."""
    from voxslam.core.trajectory import Trajectory
    stamps = np.arange(90) / 30.0
    poses = np.stack([se3.make_pose(np.eye(3), [t, 0.0, 0.0]) for t in stamps])
    truth = Trajectory(stamps, poses)
    latest = pairing_cost(truth, 100.0, "latest")
    assert latest["paired"] == 89   # the first cloud comes before the first pose sample
    assert 0.005 < latest["offset_max_s"] < 0.01 and 0.0 < latest["offset_mean_s"] < latest["offset_max_s"]
    assert latest["position_max_m"] == pytest.approx(latest["offset_max_s"], rel=1e-6)   # 1 m/s
    assert latest["position_mean_m"] == pytest.approx(latest["offset_mean_s"], rel=1e-6)
    assert latest["angle_max_deg"] == pytest.approx(0.0, abs=1e-9)
    interpolated = pairing_cost(truth, 100.0, "interpolate")
    assert interpolated["position_max_m"] < 1e-9 and interpolated["paired"] == 88   # nor the last after the last
    for bad in (0.0, -5, float("nan"), "100", True):
        with pytest.raises(DatasetError, match="pose_rate_hz must be a positive number"):
            pairing_cost(truth, bad)
    assert pairing_cost(truth, np.int64(100))["paired"] == 89
    with pytest.raises(DatasetError, match="phase must be a finite fraction"):
        pairing_cost(truth, 100.0, phase=float("nan"))


def _pairing_bag(tmp_path, storage, pose_kind):
    """Clouds at 0.5, 1.0, 1.5, 3.5 s (logged 50 ms late), poses at 1, 2, 3 s."""
    b = BagBuilder(storage)
    for i, t in enumerate([0.5, 1.0, 1.5, 3.5]):
        pts, cols = tiny_cloud(seed=10 + i)
        b.cloud("/camera/points", t, pts, cols, log_stamp=t + 0.05)
    for t, pose in [(1.0, pose_at(1.0)), (2.0, pose_at(2.0, yaw=0.4)), (3.0, pose_at(3.0))]:
        if pose_kind == "odom":
            b.odometry("/odom", t, pose)
        else:
            b.pose_stamped("/pose", t, pose)
    b.string("/chatter", 0.1, "hello")
    return b.write(tmp_path / ("pairing.bag" if storage == "ros1" else "pairing"))


@pytest.mark.parametrize("storage,pose_kind", [("mcap", "odom"), ("ros1", "pose_stamped"), ("sqlite3", "odom")])
def test_pairing_rules_on_a_bag_use_header_stamps(tmp_path, storage, pose_kind):
    path = _pairing_bag(tmp_path, storage, pose_kind)
    latest = list(BagDataset(path))  # cloud and pose topics chosen automatically
    assert [f.stamp for f in latest] == pytest.approx([0.5, 1.0, 1.5, 3.5])
    assert latest[0].gt_pose is None and np.isnan(latest[0].meta["offset_s"])
    np.testing.assert_allclose(latest[1].gt_pose, pose_at(1.0), atol=1e-12)
    np.testing.assert_allclose(latest[2].gt_pose, pose_at(1.0), atol=1e-12)
    np.testing.assert_allclose(latest[3].gt_pose, pose_at(3.0), atol=1e-12)
    assert [f.meta["offset_s"] for f in latest[1:]] == pytest.approx([0.0, 0.5, 0.5])
    ds = BagDataset(path, pairing="interpolate")
    interp = list(ds)
    assert [f.gt_pose is None for f in interp] == [True, False, False, True]
    np.testing.assert_allclose(interp[2].gt_pose[:3, 3], (pose_at(1.0)[:3, 3] + pose_at(2.0)[:3, 3]) / 2)
    stats = ds.pairing_stats()
    assert (stats["paired"], stats["unpaired"]) == (2, 2)
    assert stats["offset_mean_s"] == pytest.approx(0.25) and stats["offset_max_s"] == pytest.approx(0.5)
    stats = BagDataset(path).pairing_stats()
    assert (stats["paired"], stats["unpaired"]) == (3, 1)
    assert stats["offset_median_s"] == pytest.approx(0.5)
    assert BagDataset(path).gt_trajectory() is None  # one frame lacks a pose
    partial = BagDataset(path).gt_trajectory(require_all=False)
    np.testing.assert_allclose(partial.stamps, [1.0, 1.5, 3.5])


# ------------------------------------------------------------------ TF chain
@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_tf_chain_composes_static_and_dynamic_transforms(tmp_path, storage):
    map_T_odom = se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.3]), [1.0, 2.0, 0.0])
    base_T_cam = se3.make_pose(se3.rotvec_to_matrix([-np.pi / 2, 0, -np.pi / 2]), [0.1, 0.0, 0.5])
    odom_T_base = {t: se3.make_pose(se3.rotvec_to_matrix([0, 0, 0.1 * t]), [t, 0.0, 0.0]) for t in (1.0, 2.0, 3.0)}
    b = BagBuilder(storage)
    b.tf("/tf_static", 0.0, [("map", "odom", map_T_odom), ("/base_link", "camera", base_T_cam)])
    for t, pose in odom_T_base.items():
        b.tf("/tf", t, [("odom", "base_link", pose)])
    for i, t in enumerate([0.5, 1.0, 2.5]):
        b.cloud("/cloud", t, *tiny_cloud(seed=i))
    path = b.write(tmp_path / ("tf.bag" if storage == "ros1" else "tf"))
    frames = list(BagDataset(path, tf_frames=("map", "camera")))
    assert frames[0].gt_pose is None
    np.testing.assert_allclose(frames[1].gt_pose, map_T_odom @ odom_T_base[1.0] @ base_T_cam, atol=1e-12)
    np.testing.assert_allclose(frames[2].gt_pose, map_T_odom @ odom_T_base[2.0] @ base_T_cam, atol=1e-12)
    # walks the chain the other way, and says that WORLD comes first (before: swapped frames, no word)
    with pytest.warns(DatasetWarning, match=r"'odom' is a parent of 'camera'.*did you mean --tf-frames odom camera"):
        inverse = list(BagDataset(path, tf_frames=("camera", "odom")))
    np.testing.assert_allclose(inverse[2].gt_pose, se3.inverse(odom_T_base[2.0] @ base_T_cam), atol=1e-12)
    static_only = BagDataset(path, tf_frames=("base_link", "camera"))
    np.testing.assert_allclose(static_only[0].gt_pose, base_T_cam, atol=1e-12)
    assert BagDataset(path, tf_frames=("map", "camera")).pairing_stats()["pose_source"] == "tf map->camera"
    with pytest.raises(DatasetError, match=r"TF frame 'lidar' not found.*base_link, camera, map, odom"):
        list(BagDataset(path, tf_frames=("map", "lidar")))


def test_tf_frames_without_tf_topic_is_an_error(sequence_bags):
    with pytest.raises(DatasetError, match="no tf2_msgs/msg/TFMessage topic"):
        list(BagDataset(sequence_bags["mcap"], tf_frames=("map", "camera")))


# ------------------------------------------------------------------ no poses
@pytest.mark.parametrize("storage", ["mcap", "ros1"])
def test_bag_without_pose_topic_yields_frames_without_gt(tmp_path, storage):
    records = [(1.0 + i, *tiny_cloud(seed=i), None) for i in range(3)]
    path = write_sequence_bag(tmp_path / "nopose", records, storage=storage)
    assert path.suffix == (".bag" if storage == "ros1" else "")
    ds = BagDataset(path)
    frames = list(ds)
    assert len(frames) == 3 and all(f.gt_pose is None for f in frames)
    assert ds.gt_trajectory() is None
    stats = ds.pairing_stats()
    assert (stats["paired"], stats["unpaired"], stats["pose_source"]) == (0, 3, "none")
    assert "/gt_odom" not in describe_bag(path)
    # poses can be switched off explicitly too
    assert all(f.gt_pose is None for f in BagDataset(_seq(tmp_path), pose_topic=False))


def _seq(tmp_path):
    return write_sequence_bag(tmp_path / "seq_small", sequence_records()[:2], storage="mcap")


def test_a_bag_folder_named_bag_takes_its_parents_name(tmp_path):
    """Run folders and tables name the data; 'bag' (as `voxslam simulate --out data/sim_seed1/bag`
    writes it) says nothing, its parent does."""
    assert BagDataset(_seq(tmp_path)).name == "seq_small"
    generic = write_sequence_bag(tmp_path / "corridor" / "bag", sequence_records()[:2], storage="mcap")
    assert BagDataset(generic).name == "corridor"


# ------------------------------------------------------------------ errors
def test_missing_path_and_non_bags(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        BagDataset(tmp_path / "nothing.bag")
    fake = tmp_path / "fake.bag"
    fake.write_text("this is not a rosbag\n")
    with pytest.raises(DatasetError, match="cannot read bag"):
        BagDataset(fake)
    fake_mcap = tmp_path / "fake.mcap"
    fake_mcap.write_bytes(b"\x00" * 100)
    with pytest.raises(DatasetError, match="cannot read bag"):
        BagDataset(fake_mcap)
    text = tmp_path / "notes.txt"
    text.write_text("hi")
    with pytest.raises(DatasetError, match="not a bag"):
        BagDataset(text)
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(DatasetError, match="not a ROS2 bag"):
        BagDataset(tmp_path / "empty_dir")


@pytest.mark.parametrize("storage", STORAGES)
def test_truncated_bag_gives_a_clear_error(sequence_bags, tmp_path, storage):
    src = sequence_bags[storage]
    if storage == "ros1":
        dst = tmp_path / src.name
        data = src.read_bytes()
        dst.write_bytes(data[: len(data) // 2])
    else:
        dst = tmp_path / src.name
        shutil.copytree(src, dst)
        storage_file = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
        data = storage_file.read_bytes()
        storage_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="truncated|corrupt"):
        list(BagDataset(dst))


def test_unknown_topic_lists_available_ones(sequence_bags):
    with pytest.raises(DatasetError, match=r"no topic '/points'.*/cloud_in \(sensor_msgs/msg/PointCloud2, 5 msgs\)"):
        BagDataset(sequence_bags["mcap"], cloud_topic="/points")
    with pytest.raises(DatasetError, match=r"no topic '/odom'.*/gt_odom"):
        BagDataset(sequence_bags["ros1"], pose_topic="/odom")


def test_wrong_message_type_on_a_topic(sequence_bags):
    with pytest.raises(DatasetError, match=r"'/gt_odom' has type geometry_msgs/msg/PoseWithCovarianceStamped, "
                                           r"expected sensor_msgs/msg/PointCloud2"):
        BagDataset(sequence_bags["sqlite3"], cloud_topic="/gt_odom")
    with pytest.raises(DatasetError, match=r"'/cloud_in' has type sensor_msgs/msg/PointCloud2; a pose topic"):
        BagDataset(sequence_bags["sqlite3"], pose_topic="/cloud_in")


def _two_clouds_two_poses(tmp_path):
    """A bag with two PointCloud2 topics (/front, /back) and two pose topics (/pose_a, /pose_b)."""
    b = BagBuilder("mcap")
    b.cloud("/front", 1.0, *tiny_cloud(seed=1))
    b.cloud("/back", 1.0, *tiny_cloud(seed=2))
    b.pose_stamped("/pose_a", 1.0, pose_at(0.0))
    b.pose_stamped("/pose_b", 1.0, pose_at(1.0))
    return b.write(tmp_path / "two")


def test_ambiguous_and_missing_cloud_topics(tmp_path):
    path = _two_clouds_two_poses(tmp_path)
    with pytest.raises(DatasetError, match=r"several PointCloud2 topics \(/back \(1 message\), /front \(1 message\)\)"):
        BagDataset(path)
    with pytest.raises(DatasetError, match=r"several pose topics \(/pose_a \(1 message\), /pose_b \(1 message\)\)"):
        BagDataset(path, cloud_topic="/front")
    frame = BagDataset(path, cloud_topic="/back", pose_topic="/pose_b")[0]
    np.testing.assert_allclose(frame.gt_pose, pose_at(1.0), atol=1e-12)
    only_text = BagBuilder("mcap")
    only_text.string("/chatter", 1.0, "x")
    with pytest.raises(DatasetError, match=r"no sensor_msgs/msg/PointCloud2 topic.*/chatter"):
        BagDataset(only_text.write(tmp_path / "text"))


def test_empty_cloud_is_kept_counted_and_warned_by_default_or_refused(tmp_path):
    # Before: one all-NaN cloud raised DatasetError by default ("pass on_empty='keep'", no CLI flag).
    pts, cols = tiny_cloud(seed=0)
    nan = np.full_like(pts, np.nan)
    records = [(1.0, pts, cols, pose_at(0)), (2.0, nan, cols, pose_at(1)), (3.0, pts, cols, pose_at(2)),
               (4.0, nan, cols, pose_at(3))]
    path = write_sequence_bag(tmp_path / "empty", records, storage="mcap")
    ds = BagDataset(path)
    assert len(ds[0]) == 11
    with pytest.warns(EmptyFramesWarning, match=r"2 of 4 frames had no valid points.*frame 1 \(topic /cloud_in "
                                                 r"message 1, stamp 2\.000000 s\), 3 .*--on-empty error"):
        frames = list(ds)
    assert [f.index for f in frames] == [0, 1, 2, 3] and len(ds) == 4
    assert [len(f) for f in frames] == [11, 0, 11, 0] and frames[1].gt_pose is not None
    assert sorted(ds.empty_frames) == [1, 3]
    with pytest.warns(EmptyFramesWarning, match="1 of 4 frames"):
        assert len(ds[1]) == 0
    strict = BagDataset(path, on_empty="error")
    with pytest.raises(DatasetError, match=r"frame 1 \(topic /cloud_in message 1.*no valid points.*"
                                           r"--on-empty keep \(Python: on_empty='keep'"):
        list(strict)
    with pytest.raises(DatasetError, match="on_empty must be 'keep' or 'error'.*--on-empty"):
        BagDataset(path, on_empty="skip")


def test_good_bags_give_no_warning(sequence_bags):
    # Before: (guard for the new checks) good data must stay silent and unchanged.
    with warnings.catch_warnings():
        warnings.simplefilter("error", VoxslamWarning)
        for path in sequence_bags.values():
            ds = BagDataset(path)
            assert len(list(ds)) == N_FRAMES and not ds.empty_frames
            assert ds.gt_trajectory() is not None


def test_all_zero_header_stamps_warn_once_and_say_what_happens(tmp_path):
    # Before: a bag whose header stamps were never set (all 0) was read without a word.
    b = BagBuilder("mcap")
    for i in range(4):
        b.cloud("/cloud", 0.0, *tiny_cloud(seed=i), log_stamp=1.0 + i)
        b.odometry("/odom", 0.0, pose_at(0.1 * i))
    path = b.write(tmp_path / "zero")
    ds = BagDataset(path)
    with pytest.warns(DatasetWarning) as record:
        frames = list(ds)
    texts = [str(w.message) for w in record if issubclass(w.category, DatasetWarning)]
    assert any("all 4 clouds on /cloud have the same header stamp (0.000000 s -- header stamps never set)" in t
               and "pairing clouds with poses by time is meaningless" in t for t in texts)
    assert any("all 4 poses (topic /odom) have the same header stamp" in t for t in texts)
    assert [f.index for f in frames] == [0, 1, 2, 3]  # the frames themselves are unchanged
    with warnings.catch_warnings():
        warnings.simplefilter("error", DatasetWarning)
        list(ds)  # warned once per dataset, not per pass


def test_poses_on_another_clock_warn_with_both_time_ranges(tmp_path):
    # Before: every frame silently got gt_pose=None and all metrics came out blank.
    b = BagBuilder("sqlite3")
    for i in range(3):
        b.cloud("/cloud", 1000.0 + 0.1 * i, *tiny_cloud(seed=i))  # wall clock
        b.odometry("/odom", 5.0 + 0.1 * i, pose_at(0.1 * i))  # sim time
    path = b.write(tmp_path / "clocks")
    ranges = (r"do not overlap in time: clouds on /cloud span 1000\.000 \.\. 1000\.200 s but the poses \(topic "
              r"/odom\) span 5\.000 \.\. 5\.200 s -- the poses are on another clock, ")
    with pytest.warns(DatasetWarning, match=ranges + r"so no cloud pairs.*every metric will be blank.*"
                                                     r"--pose-topic TOPIC or --tf-frames WORLD SENSOR"):
        stats = BagDataset(path, pairing="interpolate").pairing_stats()
    assert stats["paired"] == 0
    with pytest.warns(DatasetWarning, match=ranges + r"with latest pairing every cloud gets the last pose"):
        frames = list(BagDataset(path))  # the thesis rule pairs them all with the stale last pose
    assert all(f.meta["offset_s"] > 990 for f in frames)


def _mcap_chunks(mcap_file):
    """``(number, record offset, crc, compression, data length)`` of each MCAP Chunk record
    (opcode 0x06: start u64, end u64, uncompressed_size u64, uncompressed_crc u32, compression
    string, compressed_size u64, records), read independently of voxslam."""
    blob = Path(mcap_file).read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(blob) and blob[pos] not in (0x02, 0x0F):
        opcode, length = blob[pos], struct.unpack_from("<Q", blob, pos + 1)[0]
        if opcode == 0x06:
            crc, name_len = struct.unpack_from("<II", blob, pos + 9 + 24)
            compression = blob[pos + 9 + 32: pos + 9 + 32 + name_len].decode()
            (data_len,) = struct.unpack_from("<Q", blob, pos + 9 + 32 + name_len)
            out.append((len(out), pos, crc, compression, data_len))
        pos += 9 + length
    return out


def _corrupt_middle_of_chunk(mcap_file, n_bytes=4096, seed=0):
    number, offset, crc, compression, data_len = max(_mcap_chunks(mcap_file), key=lambda c: c[4])
    assert compression == "" and data_len > 3 * n_bytes
    start = offset + 1 + 8 + 32 + 8 + data_len // 2  # inside the chunk's records
    with open(mcap_file, "r+b") as handle:
        handle.seek(start)
        handle.write(np.random.default_rng(seed).bytes(n_bytes))
    return number, crc


def test_mcap_chunk_crcs_are_written_and_a_corrupt_chunk_is_named(tmp_path):
    # Before: 4 KB of random bytes inside an uncompressed mcap chunk decoded without complaint
    # (the writer left every chunk CRC at 0, so nothing could be checked).
    rng = np.random.default_rng(1)
    records = [(1.0 + i, rng.normal(size=(2000, 3)) + [0, 0, 3], None, pose_at(0.1 * i)) for i in range(4)]
    path = write_sequence_bag(tmp_path / "raw", records, storage="mcap", compression="none")
    mcap_file = next(path.glob("*.mcap"))
    good = [f.points.copy() for f in BagDataset(path)]
    number, crc = _corrupt_middle_of_chunk(mcap_file)
    assert crc != 0  # the writer records the CRC of each chunk
    with pytest.raises(DatasetError, match=rf"{mcap_file.name}: MCAP chunk {number} \(record at byte \d+, "
                                           r"uncompressed, \d+ bytes\) fails its CRC check"):
        list(BagDataset(path))
    zstd = write_sequence_bag(tmp_path / "zstd", records, storage="mcap")  # compressed chunks get a CRC too
    assert all(c[2] != 0 and c[3] == "zstd" for c in _mcap_chunks(next(zstd.glob("*.mcap"))))
    for frame, points in zip(BagDataset(zstd), good):
        np.testing.assert_array_equal(frame.points, points)


def test_bag_messages_say_what_to_type_on_the_cli_and_in_python(tmp_path, sequence_bags):
    # Before: messages named only Python keywords (cloud_topic=..., pose_topic=False, tf_frames=(world, sensor)).
    path = _two_clouds_two_poses(tmp_path)
    with pytest.raises(DatasetError, match=r"choose one with --cloud-topic TOPIC \(Python: cloud_topic='/back'\)"):
        BagDataset(path)
    with pytest.raises(DatasetError, match=r"--pose-topic TOPIC, or --pose-topic none .*pose_topic=False"):
        BagDataset(path, cloud_topic="/front")
    assert BagDataset(path, cloud_topic="/front", pose_topic="none").pose_topic is None  # what --pose-topic none gives
    with pytest.raises(DatasetError, match=r"--tf-frames WORLD SENSOR \(Python: tf_frames=\('map', 'camera'\)\)"):
        BagDataset(path, cloud_topic="/front", pose_topic="/front")
    with pytest.raises(DatasetError, match=r"--tf-frames / tf_frames=.*no tf2_msgs/msg/TFMessage.*--pose-topic"):
        list(BagDataset(sequence_bags["mcap"], tf_frames=("map", "camera")))
    with pytest.raises(DatasetError, match=r"--pairing latest\|interpolate"):
        BagDataset(path, cloud_topic="/front", pairing="nearest")


# ------------------------------------------------------------------ writing
def test_write_is_atomic_and_never_destroys_an_existing_bag(tmp_path):
    path = write_sequence_bag(tmp_path / "seq", sequence_records(), storage="mcap")

    def failing():
        yield from sequence_records()[:3]
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError, match="simulator crashed"):
        write_sequence_bag(path, failing(), storage="mcap")
    assert len(BagDataset(path)) == N_FRAMES  # old bag intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]  # no temporary leftovers
    write_sequence_bag(path, sequence_records()[:2], storage="mcap")  # a completed write replaces it
    assert len(BagDataset(path)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


def test_write_accepts_objects_unorganized_clouds_and_compression_choices(tmp_path):
    rng = np.random.default_rng(0)
    smooth = np.repeat(np.linspace(0, 1, 400)[:, None], 3, axis=1)  # compressible
    records = [SimpleNamespace(stamp=1.0 + i, points=smooth + i, colors=None, pose=None) for i in range(3)]
    small = write_sequence_bag(tmp_path / "zstd", records, storage="mcap")
    big = write_sequence_bag(tmp_path / "raw", records, storage="mcap", compression="none")
    size = lambda p: sum(f.stat().st_size for f in p.iterdir())  # noqa: E731
    assert size(small) < size(big)
    for path in (small, big):
        frame = BagDataset(path)[2]
        assert frame.pixels is None and frame.image_shape is None
        np.testing.assert_allclose(frame.points, smooth + 2, rtol=1e-6)
    lz = write_sequence_bag(tmp_path / "lz", records, storage="ros1", compression="bz2")
    assert lz.name == "lz.bag" and len(list(BagDataset(lz))) == 3
    with pytest.raises(DatasetError, match="compression 'lz4' is not available for mcap"):
        write_sequence_bag(tmp_path / "x", records, storage="mcap", compression="lz4")
    with pytest.raises(DatasetError, match="storage must be one of"):
        write_sequence_bag(tmp_path / "x", records, storage="hdf5")
    with pytest.raises(DatasetError, match="a ROS2 bag is a folder"):
        write_sequence_bag(tmp_path / "x.mcap", records, storage="mcap")
    bad_pose = [(1.0, rng.normal(size=(5, 3)), None, np.full((4, 4), np.nan))]
    with pytest.raises(DatasetError, match="record 0: pose must be a finite 4x4"):
        write_sequence_bag(tmp_path / "x", bad_pose, storage="sqlite3")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("topic, kind", [("/gt", "pose"), ("/tf", "tf")])
def test_a_pose_or_tf_message_that_does_not_decode_is_named(tmp_path, topic, kind):
    """Before: one truncated /gt_odom message (or a ROS1 bag holding another message definition)
    gave rosbags' AnyReaderError as a traceback; a corrupt cloud already got a message naming it."""
    b = BagBuilder()
    for k in range(4):
        b.cloud("/cloud", 0.1 * k, *tiny_cloud(k))
        if kind == "pose":
            b.odometry("/gt", 0.1 * k, pose_at(0.01 * k))
        else:
            b.tf("/tf", 0.1 * k, [("map", "cam", pose_at(0.01 * k))])
    path = b.write(tmp_path / "bag", damage=lambda t, k, raw: raw[:30] if (t, k) == (topic, 2) else raw)
    options = {} if kind == "pose" else {"tf_frames": ("map", "cam")}
    with pytest.raises(DatasetError, match=f"topic {topic} message 2 .*cannot be deserialized.*--pose-topic none"):
        list(open_dataset(path, **options))


def test_latest_pairing_warns_about_a_pose_stream_that_stops_early(tmp_path):
    """Before: /gt_odom ending after 10 of 60 clouds gave every later cloud the last pose (up to
    3.3 s old) with no word: ATE 0.165 m against 0.002 m on the same frames."""
    b = BagBuilder()
    for k in range(20):
        b.cloud("/cloud", 0.1 * k, *tiny_cloud(k))
        if k < 5:
            b.odometry("/gt", 0.1 * k, pose_at(0.01 * k))
    path = b.write(tmp_path / "bag")
    with pytest.warns(DatasetWarning, match=r"10 of 20 clouds on /cloud are paired with a pose more than 0\.5 s older "
                                            r"\(up to 1\.50 s\).*--pairing interpolate"):
        open_dataset(path).frame_stamps()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DatasetWarning)
        open_dataset(path, pairing="interpolate").frame_stamps()   # interpolation pairs none of them
        full = BagBuilder()
        for k in range(20):
            full.cloud("/cloud", 1.0 + 0.1 * k, *tiny_cloud(k))
            full.odometry("/gt", 0.95 + 0.1 * k, pose_at(0.01 * k))
        open_dataset(full.write(tmp_path / "full")).frame_stamps()   # poses half a period older: fine


def test_interpolation_bridges_no_gap_in_the_pose_stream(tmp_path):
    """Before: a pose stream with a 1 s hole had every cloud in it paired with a straight line
    between the poses around the hole (probe: ATE 0.162 against 0.009 m, no word), and the
    stale-pose warning of latest pairing recommended exactly that."""
    b = BagBuilder()
    for k in range(30):
        b.cloud("/cloud", 0.1 * k, *tiny_cloud(k))
        if not 10 <= k < 20:
            b.odometry("/gt", 0.1 * k, pose_at(0.01 * k))
    path = b.write(tmp_path / "bag")
    with pytest.warns(DatasetWarning, match=r"5 of 30 clouds on /cloud are paired with a pose more than 0\.5 s older"
                                            r".*bridges no gap wider than 0\.5 s"):
        open_dataset(path).frame_stamps()
    with pytest.warns(DatasetWarning, match=r"10 of 30 clouds on /cloud fall in gaps of the pose stream .* wider "
                                            r"than 0\.5 s"):
        data = open_dataset(path, pairing="interpolate")
        data.frame_stamps()
    truth = [f.gt_pose for f in data]
    assert [k for k, pose in enumerate(truth) if pose is None] == list(range(10, 20))
    # `voxslam info` with reader options says what the reader takes (before: the options were ignored)
    with pytest.warns(DatasetWarning, match="fall in gaps"):
        text = describe(path, pairing="interpolate")
    assert "read as: 30 frames from /cloud, poses: topic /gt (20 samples); 20 of 30 clouds paired (interpolate)" in text
    with pytest.raises(DatasetError, match="no topic '/nope'"):
        describe(path, cloud_topic="/nope")
    assert "read as" not in describe(path)   # without options: the index alone, as before
    # a short hole (3 poses missing at 10 Hz: 0.4 s < 5 periods) is still interpolated
    b = BagBuilder()
    for k in range(30):
        b.cloud("/cloud", 0.1 * k, *tiny_cloud(k))
        if not 10 <= k < 13:
            b.odometry("/gt", 0.1 * k, pose_at(0.01 * k))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DatasetWarning)
        short = open_dataset(b.write(tmp_path / "short"), pairing="interpolate")
        assert all(f.gt_pose is not None for f in short)
    stamps = np.arange(5.0)
    poses = np.stack([pose_at(0.1 * k) for k in range(5)])
    paired, _, _ = pair_poses([0.5, 2.0, 3.5], stamps[[0, 1, 2, 4]], poses[[0, 1, 2, 4]], "interpolate",
                              max_bracket=1.5)
    assert paired.tolist() == [True, True, False]   # 3.5 lies between poses 2 s apart; 2.0 is stamped exactly
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(DatasetError, match="max_bracket must be a time >= 0"):
            pair_poses([0.5], stamps, poses, "interpolate", max_bracket=bad)


def test_topics_without_messages_are_not_chosen_and_an_empty_pose_topic_is_said(tmp_path):
    """Before: beside a full cloud topic, an empty one made the choice ambiguous and the message
    suggested the empty one; a pose topic without messages gave no ground truth without a word."""
    b = BagBuilder()
    for k in range(3):
        b.cloud("/cloud", 0.1 * k, *tiny_cloud(k))
    b.empty_topic("/cloud_old", "sensor_msgs/msg/PointCloud2")
    b.empty_topic("/gt", "nav_msgs/msg/Odometry")
    path = b.write(tmp_path / "bag")
    with pytest.warns(DatasetWarning, match="the pose topic /gt has no messages"):
        data = open_dataset(path)
    assert data.cloud_topic == "/cloud" and len(data) == 3 and all(f.gt_pose is None for f in data)
    assert [line.split()[-1] for line in describe_bag(path).splitlines() if line.startswith("/gt")] == ["-"]  # not nan
    two = BagBuilder()
    for k in range(3):
        two.cloud("/a", 0.1 * k, *tiny_cloud(k))
        two.cloud("/b", 0.1 * k, *tiny_cloud(k))
    two.cloud("/b", 0.5, *tiny_cloud(9))
    with pytest.raises(DatasetError, match=r"several PointCloud2 topics \(/a \(3 messages\), /b \(4 messages\)\).*"
                                           r"cloud_topic='/b'"):
        open_dataset(two.write(tmp_path / "two"))
