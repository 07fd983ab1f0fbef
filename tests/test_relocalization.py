"""Localization in a saved map: the map package (round trip, bad files), frame selections,
the free-space check, cold start / kidnapping on the built-in scene, ``voxslam run --map``,
and the real 7-Scenes split (map 0-299, localize 300-599) when ../shared/data is present."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import voxslam
from voxslam import pipeline
from voxslam.cli import main
from voxslam.core.config import Config
from voxslam.core.errors import DatasetError, InputError, MapError, VoxslamWarning
from voxslam.data import FrameWindow, drop_frames
from voxslam.validation.reference import dataset_fingerprint
from voxslam.data.simulator import simulate
from voxslam.localization.base import Branch
from voxslam.relocalization import (FORMAT_VERSION, PACKAGE_FILE, MapLocalizer, MapPackage, load_package,
                                    open_saved_map, save_package)
from voxslam.relocalization import place
from voxslam.relocalization.localizer import TRACKING_PRIOR_WEIGHT
from voxslam.relocalization.relocalize import check_tracked
from voxslam.relocalization.visibility import RangeImage
from voxslam.validation.localization_audit import (FALSE_FIX_ANGLE_DEG, FALSE_FIX_DISTANCE, against_map, map_anchor,
                                                  map_pose_of_truth, tracking_rate, unaligned_errors)

LOCALIZATION_KEYS = {"first_fix_frame", "relocalizations", "frames_without_fix", "false_fixes",
                     "ate_rmse_unaligned_m", "error_first_100_m", "error_last_100_m"}


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def scene_bags(tmp_path_factory):
    """Two hand-held paths through the built-in scene (simulator seeds 3 and 4), 150 frames
    each at 160x120: one to map, one to localize."""
    root = tmp_path_factory.mktemp("reloc")
    return (simulate(root / "a" / "bag", seed=3, n_frames=150, resolution=(160, 120)),
            simulate(root / "b" / "bag", seed=4, n_frames=150, resolution=(160, 120)))


@pytest.fixture(scope="module")
def scene_map(scene_bags):
    """The mapping run of the first path and its map package."""
    result = pipeline.run(voxslam.open_dataset(scene_bags[0]), Config(), progress=False, with_reference=False)
    return result, result.map_package()


def _small_package(k: int = 3, coloured: bool = True) -> MapPackage:
    rng = np.random.default_rng(0)
    clouds = [rng.uniform(-1, 1, (50 + i, 3)).astype(np.float32) for i in range(k)]
    poses = np.tile(np.eye(4), (k, 1, 1))
    poses[:, 0, 3] = np.arange(k) * 0.1
    luma = [rng.uniform(0, 1, len(c)).astype(np.float32) for c in clouds] if coloured else None
    return MapPackage(0.05, 0.05, np.arange(k) * 10, poses, clouds, luma, np.eye(4), "tiny")


def _check_fixes(metrics: dict) -> None:
    for position, distance, angle in metrics["fix_errors"]:
        assert distance <= FALSE_FIX_DISTANCE and angle <= FALSE_FIX_ANGLE_DEG, (position, distance, angle)
    assert metrics["false_fixes"] == 0


# ------------------------------------------------------------------ the package file
@pytest.mark.parametrize("coloured", [True, False])
def test_package_round_trip(tmp_path, coloured):
    pkg = _small_package(coloured=coloured)
    path = save_package(pkg, tmp_path / PACKAGE_FILE)
    back = load_package(tmp_path)  # a results folder resolves to its package
    assert back.voxel_size == pkg.voxel_size and back.cell == pkg.cell and back.source == "tiny"
    np.testing.assert_array_equal(back.frames, pkg.frames)
    np.testing.assert_array_equal(back.poses, pkg.poses)
    np.testing.assert_array_equal(back.world_T_map, np.eye(4))
    for a, b in zip(back.clouds, pkg.clouds):
        np.testing.assert_array_equal(a, b)
    assert (back.luma is None) == (not coloured)
    for a, b in zip(back.luma or [], pkg.luma or []):
        np.testing.assert_array_equal(a, b)
    assert load_package(path).points == pkg.points


def _rewrite(path, **changes):
    with np.load(path) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays.update(changes)
    np.savez(path, **arrays)


@pytest.mark.parametrize("damage", ["truncated", "garbage", "version", "foreign", "sizes", "pose", "reflection",
                                    "empty", "no_points", "anchor", "text", "zero_bytes", "far", "negative_frame"])
def test_bad_package_files_raise_a_map_error_naming_the_file(tmp_path, damage):
    path = save_package(_small_package(), tmp_path / PACKAGE_FILE)
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a zip at all" * 10)
    elif damage == "version":
        _rewrite(path, version=np.array(FORMAT_VERSION + 1))
    elif damage == "foreign":
        np.savez(path, data=np.zeros(3))
    elif damage == "sizes":
        _rewrite(path, cloud_sizes=np.array([1, 2, 3]))
    elif damage == "pose":
        with np.load(path) as archive:
            poses = archive["poses"].copy()
        poses[1, :3, :3] *= 2.0
        _rewrite(path, poses=poses)
    elif damage == "reflection":
        with np.load(path) as archive:
            poses = archive["poses"].copy()
        poses[1, :3, 0] *= -1.0   # orthonormal, but a mirror
        _rewrite(path, poses=poses)
    elif damage == "empty":
        save_package(MapPackage(0.05, 0.05, np.zeros(0, np.int64), np.zeros((0, 4, 4)), [], None, None), path)
    elif damage == "no_points":   # keyframes, but their clouds are empty: the search would crash in FPFH
        save_package(MapPackage(0.05, 0.05, np.arange(2), np.tile(np.eye(4), (2, 1, 1)),
                                [np.zeros((0, 3), np.float32)] * 2, None, np.eye(4)), path)
    elif damage == "anchor":      # a scaled anchor would scale every error in the map's frame
        _rewrite(path, world_T_map=np.diag([2.0, 2.0, 2.0, 1.0]))
    elif damage == "far":         # beyond the tracking map's grid (21-bit cell keys): keys would wrap
        with np.load(path) as archive:
            poses = archive["poses"].copy()
        poses[1, 0, 3] = 1e12
        _rewrite(path, poses=poses)
    elif damage == "negative_frame":
        with np.load(path) as archive:
            frames = archive["frames"].copy()
        frames[0] = -4
        _rewrite(path, frames=frames)
    elif damage == "text":
        path.write_text("map:\n  voxel_size: 0.05\n")
    elif damage == "zero_bytes":
        path.write_bytes(b"")
    with pytest.raises(MapError) as err:
        load_package(path)
    assert str(path) in str(err.value)
    assert "allow_pickle" not in str(err.value)   # no advice to unpickle an unknown file
    if damage == "version":
        assert f"version {FORMAT_VERSION + 1}" in str(err.value)
    expected = {"no_points": "no points", "anchor": "anchor", "far": "beyond", "negative_frame": "negative"}
    if damage in expected:
        assert expected[damage] in str(err.value)


def test_flipped_bytes_give_the_same_package_or_a_map_error(tmp_path):
    """Single damaged bytes anywhere in the file: either they did not matter (the same
    package loads) or a MapError names the file; never another exception."""
    pkg = _small_package()
    path = save_package(pkg, tmp_path / PACKAGE_FILE)
    data = path.read_bytes()
    damaged = tmp_path / "damaged.npz"
    for offset in np.linspace(0, len(data) - 1, 120).astype(int):
        blob = bytearray(data)
        blob[offset] ^= 0xFF
        damaged.write_bytes(bytes(blob))
        try:
            back = load_package(damaged)
        except MapError as err:
            assert str(damaged) in str(err)
            continue
        assert len(back) == len(pkg) and back.points == pkg.points


def test_missing_package_and_folder_without_one(tmp_path):
    with pytest.raises(MapError, match="no such map package"):
        load_package(tmp_path / "nowhere")
    with pytest.raises(MapError, match=PACKAGE_FILE):
        load_package(tmp_path)
    # before: a thesis run's folder was said to be older than map packages; it never writes one
    thesis = tmp_path / "thesis_run"
    thesis.mkdir()
    (thesis / "config.yaml").write_text("localization:\n  method: thesis\n")
    with pytest.raises(MapError, match="a run of the thesis method, which writes none"):
        load_package(thesis)
    (thesis / "config.yaml").write_text("localization:\n  method: local_map\n")
    with pytest.raises(MapError) as err:
        load_package(thesis)
    assert "thesis method" not in str(err.value)


def test_a_folder_that_holds_the_recording_or_a_run_is_named_as_such(tmp_path):
    """Before: the parent of a bag folder, or a results folder given as data, got the generic
    'neither a ROS2 bag nor an RGB-D folder'."""
    from voxslam.data import detect_kind
    (tmp_path / "seq" / "bag").mkdir(parents=True)
    (tmp_path / "seq" / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    with pytest.raises(DatasetError, match=r"the recording in it is .*seq/bag: give that"):
        detect_kind(tmp_path / "seq")
    run = tmp_path / "results" / "20260101-000000.000_x"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text("{}")
    with pytest.raises(DatasetError, match="a results folder of `voxslam run`: to localize in its map, give it as --map"):
        detect_kind(run)
    with pytest.raises(DatasetError) as err:
        detect_kind(tmp_path / "results")
    assert "recording" not in str(err.value) and "results folder" not in str(err.value)


def test_a_failed_save_keeps_the_existing_package(tmp_path, monkeypatch):
    path = save_package(_small_package(), tmp_path / PACKAGE_FILE)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError):
        save_package(_small_package(5), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [PACKAGE_FILE]


def test_a_map_of_another_voxel_size_is_refused():
    config = Config().with_overrides({"map.voxel_size": 0.1})
    with pytest.raises(MapError, match="voxel_size"):
        MapLocalizer(_small_package(), config)


# ------------------------------------------------------------------ frame selections
def test_frame_window_and_dropped_frames_reindex_and_keep_stamps(scene_bags):
    data = voxslam.open_dataset(scene_bags[1])
    window = FrameWindow(data, 100)
    assert len(window) == 50 and window.name.endswith("[100:150]")
    first = window[0]
    assert first.index == 0 and first.meta["source_index"] == 100 and first.stamp == data[100].stamp
    kidnapped = drop_frames(data, 40, 60)
    assert len(kidnapped) == 90
    assert kidnapped[40].meta["source_index"] == 100 and kidnapped[40].index == 40
    assert kidnapped[40].stamp - kidnapped[39].stamp > 60 / 30 * 0.9   # the gap stays in the stamps
    for bad in (lambda: FrameWindow(data, 150), lambda: FrameWindow(data, 10, 5), lambda: drop_frames(data, 100, 60)):
        with pytest.raises(DatasetError):
            bad()


def test_a_slice_of_a_dataset_is_a_selection_of_its_frames(scene_bags):
    data = voxslam.open_dataset(scene_bags[1])
    window = data[100:]
    assert isinstance(window, FrameWindow) and window.name == FrameWindow(data, 100).name and len(window) == 50
    assert window[0].meta["source_index"] == 100 and window[-1].stamp == data[149].stamp
    strided = data[10:20:3]
    assert [f.meta["source_index"] for f in strided] == [10, 13, 16, 19] and [f.index for f in strided] == [0, 1, 2, 3]
    assert np.array_equal(strided[1].points, data[13].points)
    assert [f.meta["source_index"] for f in data[-3:]] == [147, 148, 149]
    # nested slices read other frames and must not share a cached reference (both looked like "[0, 3, 6, 9]")
    assert dataset_fingerprint(data[:24:2][::3])["selection"] == [0, 6, 12, 18]
    assert dataset_fingerprint(data[:24:2][::3]) != dataset_fingerprint(data[::4][::3])
    assert dataset_fingerprint(data[100:][10:20])["window"] == [110, 120]
    for bad, error, match in ((slice(None, None, -1), IndexError, "forwards"), (slice(60, 60), IndexError, "none of"),
                              (1.0, TypeError, "integer position or a slice"), ("3", TypeError, "slice")):
        with pytest.raises(error, match=match):
            data[bad]


# ------------------------------------------------------------------ the free-space check
def test_free_space_check_counts_map_cells_in_front_of_the_measured_surface():
    """A frame sees a wall 2 m ahead: map cells on that wall agree, cells 1 m in front of it
    violate free space, cells behind it are occluded and not compared."""
    a, b = np.meshgrid(np.linspace(-0.8, 0.8, 120), np.linspace(-0.6, 0.6, 90))
    wall = np.column_stack([a.ravel(), b.ravel(), np.full(a.size, 2.0)])
    rays = RangeImage(wall, cell=0.05)
    pose = np.eye(4)
    assert rays.violation(wall[::7], pose, 5.0)[0] == 0.0
    fraction, compared = rays.violation(wall[::7] * 0.5, pose, 5.0)
    assert fraction == 1.0 and compared > 100
    assert rays.violation(wall[::7] * 1.5, pose, 5.0) == (0.0, 0)
    assert rays.violation(wall[::7] * 0.5, pose, 0.0)[0] == 1.0   # max_range 0: no limit, as in the config
    # the same wall seen from 0.5 m to the side (the frame slid along it): no violation either
    shifted = pose.copy()
    shifted[0, 3] = 0.5
    assert rays.violation(wall[::7] + [0.5, 0, 0], shifted, 5.0)[0] == 0.0


@pytest.mark.parametrize("n_rays, dtype, max_range", [(5000, np.float64, 2.0), (5000, np.float32, 0.0),
                                                      (70000, np.float64, 2.0)])
def test_free_space_check_agrees_with_a_direct_count(n_rays, dtype, max_range):
    """The compiled range image and count give what the definition gives, computed directly:
    the rays (thinned evenly to MAX_RAYS) binned by their two angles about the mean viewing
    direction, the nearest range per bin, and the map cells within max_range (0: any) in front
    of it or within the margin counted among those in a bin with a measurement; rays past
    MAX_OFF_AXIS_DEG and non-finite points left out; float32 points as float64 ones."""
    from voxslam.relocalization import visibility as vis
    rng = np.random.default_rng(3)
    rays = rng.normal([0.1, -0.2, 1.0], [2.0, 1.6, 0.1], (n_rays, 3))   # some past 75 deg off the axis
    rays *= rng.uniform(0.5, 4.0, (len(rays), 1)) / np.linalg.norm(rays, axis=1, keepdims=True)
    rays[::97] = np.nan
    rays[5::89] = np.inf
    rays = rays.astype(dtype)
    image = RangeImage(rays, cell=0.05)
    used = rays[np.linspace(0, len(rays) - 1, vis.MAX_RAYS).astype(np.int64)] if len(rays) > vis.MAX_RAYS else rays
    used = used.astype(np.float64)
    used = used[np.isfinite(used).all(axis=1)]
    ranges = np.linalg.norm(used, axis=1)
    z = (used / ranges[:, None]).mean(axis=0)
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    axes = np.stack([x, np.cross(z, x), z])

    def bins(points, r):
        local = points @ axes.T
        step = np.deg2rad(vis.BIN_DEG)
        inside = local[:, 2] > np.cos(np.deg2rad(vis.MAX_OFF_AXIS_DEG)) * r
        a = np.floor(np.arctan2(local[:, 0], local[:, 2]) / step).astype(int)
        b = np.floor(np.arctan2(local[:, 1], local[:, 2]) / step).astype(int)
        return inside, list(zip(a, b))

    inside, keys = bins(used, ranges)
    assert 0.01 < 1 - inside.mean() < 0.5   # the off-axis cut is exercised
    nearest = {}
    for key, r, ok in zip(keys, ranges, inside):
        if ok:
            nearest[key] = min(r, nearest.get(key, np.inf))
    assert len(image) == len(nearest) > 500
    pose = np.eye(4)
    pose[:3, 3] = [0.05, 0.0, -0.1]
    cells = rng.normal([0.1, -0.2, 1.5], [0.6, 0.5, 0.8], (3000, 3))
    local = cells - pose[:3, 3]
    r = np.linalg.norm(local, axis=1)
    inside, keys = bins(local, r)
    front = compared = 0
    for key, rc, ok in zip(keys, r, inside):
        if ok and (max_range <= 0 or rc < max_range) and key in nearest:
            margin = vis.MARGIN_CELLS * 0.05 + vis.MARGIN_FRACTION * nearest[key]
            front += rc < nearest[key] - margin
            compared += rc < nearest[key] - margin or abs(rc - nearest[key]) <= margin
    fraction, n = image.violation(cells, pose, max_range)
    assert n == compared > 100 and fraction == pytest.approx(front / compared)


def test_tracking_leaves_the_frames_cells_for_the_probation_check(scene_bags, scene_map):
    """check_tracked reuses the odometry's cells of the frame it just stepped: they are the
    frame's own (what preprocess gives it), and the check says the same with them or without."""
    localizer = MapLocalizer(scene_map[1], Config())
    frames = list(FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 3))
    for frame in frames:
        step = localizer.step(frame)
    cells = localizer.odometry.details["cells"]
    np.testing.assert_array_equal(cells, localizer.odometry.preprocess(frames[-1])[0])
    assert (check_tracked(frames[-1], localizer.odometry, step.pose, cells=cells)
            == check_tracked(frames[-1], localizer.odometry, step.pose))


# ------------------------------------------------------------------ the built-in scene
def test_map_package_of_a_run_holds_its_map_updates(scene_map):
    result, pkg = scene_map
    assert len(pkg) == len(result.map_updates) and pkg.luma is not None
    np.testing.assert_array_equal(pkg.frames, result.map_updates)
    np.testing.assert_array_equal(pkg.poses, result.trajectory.poses[result.map_updates])
    # the anchor puts the keyframes on their ground truth (to the mapping run's own error)
    world = pkg.poses[:, :3, 3] @ pkg.world_T_map[:3, :3].T + pkg.world_T_map[:3, 3]
    assert np.abs(world - result.ground_truth.poses[result.map_updates][:, :3, 3]).max() < 0.05
    # the anchor of a trajectory that is its ground truth moved rigidly is that motion
    gt = result.ground_truth.poses
    moved = np.linalg.inv(pkg.world_T_map) @ gt
    np.testing.assert_allclose(map_anchor(moved, gt), pkg.world_T_map, atol=1e-9)


def test_only_the_default_odometry_makes_a_package_and_run_refuses_mixed_arguments(scene_bags, scene_map):
    frames = FrameWindow(voxslam.open_dataset(scene_bags[0]), 0, 10)
    thesis = pipeline.run(frames, voxslam.load_config("thesis"), progress=False, with_reference=False)
    with pytest.raises(InputError, match="local_map"):
        thesis.map_package()
    for bad in ({"voxel_map": scene_map[0].map}, {"update_map": True},
                {"map_package": scene_map[1], "localizer": MapLocalizer(scene_map[1])}, {"map_package": 42}):
        with pytest.raises(InputError):
            pipeline.run(frames, Config(), progress=False, with_reference=False, **bad)
    with pytest.raises(InputError, match="default odometry"):   # the tracker is the default odometry, whatever the config says
        pipeline.run(frames, voxslam.load_config("thesis"), map_package=scene_map[1], progress=False)
    with pytest.raises(MapError, match="no such map package"):   # a path is read as `voxslam run --map` reads it
        pipeline.run(frames, Config(), map_package="nowhere/at/all", progress=False)


def test_a_voxel_map_of_another_run_is_refused_beside_a_package(scene_bags, scene_map):
    """The saved map.vxm must be the package's own: its occupied cells hold the keyframes'
    surfaces. A map of another run (here: an empty one, and one of another place) or of
    another voxel size is refused by the API and by `voxslam run --map` alike."""
    from voxslam.mapping.voxelmap import VoxelMap
    result, package = scene_map
    package.check_voxel_map(result.map)   # its own map
    other_place = VoxelMap(result.map.voxel_size)
    other_place.insert(np.random.default_rng(0).uniform(20.0, 21.0, (5000, 3)), np.array([20.5, 20.5, 25.0]))
    for foreign in (VoxelMap(result.map.voxel_size), other_place):
        with pytest.raises(MapError, match="not from the same run|the voxel map is empty"):
            package.check_voxel_map(foreign, where="map.vxm")
    with pytest.raises(MapError, match="voxel map beside a map package"):
        package.check_voxel_map(VoxelMap(2 * result.map.voxel_size))
    frames = FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 5)
    with pytest.raises(MapError, match="not from the same run"):
        pipeline.run(frames, Config(), map_package=package, voxel_map=other_place, progress=False)


def test_a_results_folder_opens_with_its_package_and_map_vxm(scene_bags, scene_map, tmp_path):
    """run(map_package=FOLDER) opens what `voxslam run --map FOLDER` opens (open_saved_map, which
    the CLI calls; its own test is test_cli_localizes_in_a_results_folder_and_reports): the
    package and the map.vxm beside it (the run's map starts from it), each checked; a foreign
    map.vxm there is refused, and keeping on mapping needs one."""
    from voxslam.mapping.voxelmap import VoxelMap
    result, package = scene_map
    folder = tmp_path / "run"
    folder.mkdir()
    save_package(package, folder / PACKAGE_FILE)
    with pytest.warns(VoxslamWarning, match="localizing in the map package alone"):
        saved = open_saved_map(folder, Config())
    assert saved.voxel_map is None and saved.path == folder / PACKAGE_FILE and len(saved.package) == len(package)
    with pytest.raises(MapError, match="--update-map"):
        open_saved_map(folder, Config(), update_map=True)
    result.map.save(folder / "map.vxm")
    saved = open_saved_map(folder, Config())
    assert saved.voxel_map is not None and len(saved.voxel_map.occupied_centers()) == len(result.map.occupied_centers())
    frames = FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 3)
    in_map = pipeline.run(frames, Config(), map_package=str(folder), progress=False)
    np.testing.assert_array_equal(in_map.map.occupied_centers(), result.map.occupied_centers())
    foreign = VoxelMap(result.map.voxel_size)
    foreign.insert(np.random.default_rng(0).uniform(20.0, 21.0, (5000, 3)), np.array([20.5, 20.5, 25.0]))
    foreign.save(folder / "map.vxm")
    with pytest.raises(MapError, match="not from the same run"):
        pipeline.run(frames, Config(), map_package=folder, progress=False)
    with pytest.raises(MapError, match="map.voxel_size"):
        open_saved_map(folder, Config().with_overrides({"map.voxel_size": 0.1}))


def test_saved_map_paths_that_are_not_a_package_say_what_they_are(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    folder.mkdir()
    for bad in (None, 123):
        with pytest.raises(InputError, match="path of a results folder"):
            open_saved_map(bad)
    (folder / "map.vxm").write_bytes(b"x")
    with pytest.raises(MapError, match="this is a voxel map; pass its results folder"):
        open_saved_map(folder / "map.vxm")
    (folder / PACKAGE_FILE).mkdir()
    with pytest.raises(MapError, match="is a folder, not the map package file"):
        open_saved_map(folder)
    link = tmp_path / "latest"
    link.symlink_to(tmp_path / "gone")
    with pytest.raises(MapError, match="a link to .*gone, which does not exist"):
        open_saved_map(link)
    np.savez(tmp_path / "other.npz", data=np.zeros(3))
    with pytest.raises(MapError, match="without a 'format' entry"):
        open_saved_map(tmp_path / "other.npz")

    def unreadable(self):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(Path, "is_dir", unreadable)
    with pytest.raises(MapError, match="cannot read this map folder: Permission denied"):
        open_saved_map(folder)


def test_a_package_without_its_voxel_map_warns_and_an_empty_one_counts_as_none(scene_bags, scene_map, tmp_path):
    """Localizing in a package alone works, with a warning that the run's own map starts
    empty; the empty map.vxm such a run writes counts as no voxel map when its folder is used
    as a map in turn (it is not "another run's"), and a map.vxm that is a folder is an error."""
    from voxslam.mapping.voxelmap import VoxelMap
    result, package = scene_map
    folder = tmp_path / "only_package"
    folder.mkdir()
    save_package(package, folder / PACKAGE_FILE)
    with pytest.warns(VoxslamWarning, match="localizing in the map package alone"):
        assert open_saved_map(folder, Config()).voxel_map is None
    VoxelMap(result.map.voxel_size).save(folder / "map.vxm")
    with pytest.warns(VoxslamWarning, match="holds no occupied cell"):
        assert open_saved_map(folder, Config()).voxel_map is None
    with pytest.raises(MapError, match="holds no occupied cell: --update-map"):
        open_saved_map(folder, Config(), update_map=True)
    with pytest.raises(MapError, match="the voxel map is empty"):
        package.check_voxel_map(VoxelMap(result.map.voxel_size))
    with pytest.raises(InputError, match="a voxel map is a VoxelMap"):
        package.check_voxel_map("map.vxm")
    (folder / "map.vxm").unlink()
    (folder / "map.vxm").mkdir()
    with pytest.raises(MapError, match="is not a file"):
        open_saved_map(folder, Config())
    # a voxel map given beside a path: the folder's own map.vxm is not even read
    frames = FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 3)
    in_map = pipeline.run(frames, Config(), map_package=folder, voxel_map=result.map, progress=False)
    assert len(in_map.map.occupied_centers()) == len(result.map.occupied_centers())


def test_a_voxel_map_of_another_run_along_the_same_path_is_refused(scene_bags, scene_map):
    """Two runs of nearly the same path share most surfaces, but not as a run's own pair does."""
    result, package = scene_map
    other = pipeline.run(FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 150), Config(), progress=False,
                         with_reference=False)
    with pytest.raises(MapError, match="not from the same run"):
        package.check_voxel_map(other.map)
    other.map_package().check_voxel_map(other.map)


def test_warm_up_in_a_saved_map_runs_once_and_changes_no_result(scene_bags, scene_map, monkeypatch):
    """A run in a saved map warms its own kernels too (tracking map, place index, a global
    search, on the synthetic run's package) before it builds the real ones: once per process,
    and the runs give the same poses, bit for bit, as one without any warm-up."""
    frames = FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 8)
    with monkeypatch.context() as patch:
        patch.setattr(pipeline, "warm_up", lambda *args, **kwargs: 0.0)
        cold = pipeline.run(frames, Config(), map_package=scene_map[1], progress=False)
    first = pipeline.run(frames, Config(), map_package=scene_map[1], progress=False)
    np.testing.assert_array_equal(cold.trajectory.poses, first.trajectory.poses)
    assert "compile" in first.timings and first.timings["map_open"] > 0
    pipeline._WARMED.discard((Config().localization.method, Config().odometry.weak_axes, "in map"))
    assert pipeline.warm_up(Config(), in_map=True) > 0.0
    assert pipeline.warm_up(Config(), in_map=True) == 0.0 and pipeline.warm_up(Config()) == 0.0
    again = pipeline.run(frames, Config(), map_package=scene_map[1], progress=False)
    assert again.timings["compile"] == 0.0
    np.testing.assert_array_equal(first.trajectory.poses, again.trajectory.poses)
    assert again.localization.first_fix_frame == first.localization.first_fix_frame


def test_tracking_without_a_sliding_window_keeps_the_saved_map(scene_bags, scene_map):
    """odometry.local_map off (frame-to-frame) must not clear the saved map it tracks in."""
    config = Config().with_overrides({"odometry.local_map": False})
    localizer = MapLocalizer(scene_map[1], config)
    cells = len(localizer.odometry.local_map)
    for frame in FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 12):
        localizer.step(frame)
    assert localizer.tracking and len(localizer.odometry.local_map) >= cells


def _sideways_starts(localizer, frame, offsets):
    """The frame registered against the localizer's frozen map from its ground truth moved
    sideways (camera x) by each offset (m), the soft prior centred at each start: the
    converged positions in the map's frame."""
    odometry, world_T_map = localizer.odometry, localizer.package.world_T_map
    points, intensities = odometry.preprocess(frame)
    out = []
    for dx in offsets:
        start = np.linalg.inv(world_T_map) @ frame.gt_pose @ np.array(
            [[1, 0, 0, dx], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        out.append(odometry.register(points, start, intensities, {}, coarse=False).transformation[:3, 3])
    return np.array(out)


def test_tracking_in_a_saved_map_takes_a_lighter_soft_prior(scene_bags, scene_map):
    """In a saved map the data decide what a sliding window left to the prediction: with the
    tracking weight (TRACKING_PRIOR_WEIGHT), a frame registered from 3 cm either side ends
    closer to one point than with the odometry's own weight; a bad weight is refused."""
    frame = next(iter(FrameWindow(voxslam.open_dataset(scene_bags[1]), 60, 61)))
    tracking = MapLocalizer(scene_map[1], Config())
    default = MapLocalizer(scene_map[1], Config())
    default.odometry.freeze(None, point_stride=3)          # the odometry's own soft prior
    spread = {name: np.linalg.norm(np.ptp(_sideways_starts(loc, frame, (-0.03, 0.03)), axis=0))
              for name, loc in (("tracking", tracking), ("default", default))}
    assert spread["tracking"] < 0.5 * spread["default"], spread
    for later in FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 8):   # a fix, then probation: the same weight
        tracking.step(later)
    assert tracking.tracking and tracking.odometry._registration_prior_weight == TRACKING_PRIOR_WEIGHT
    with pytest.raises(InputError, match="prior_weight"):
        tracking.odometry.freeze(None, prior_weight=-1.0)


def test_tracking_in_a_saved_map_discounts_the_image_reference_by_its_uncertainty(scene_bags, scene_map):
    """In a saved map the photometric reference (the last tracked frame) carries its pose's
    covariance, the inverse of that registration's information (discounted_by_reference);
    while mapping it is taken as exact."""
    frames = list(FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 12))
    tracking = MapLocalizer(scene_map[1], Config())
    for frame in frames:
        tracking.step(frame)
    assert tracking.tracking
    reference = tracking.odometry.reference
    assert reference is not None, "the simulated frames are coloured and organized: an image reference"
    cov = reference.covariance
    assert cov.shape == (6, 6) and np.isfinite(cov).all() and np.linalg.eigvalsh(cov).min() > 0
    assert np.sqrt(np.diag(cov)[3:]).max() < 0.01     # a frame in a complete map: known to well under 1 cm
    mapping = pipeline.make_localizer(Config())
    for frame in frames:
        mapping.step(frame)
    assert mapping.reference is not None and mapping.reference.covariance is None
    extending = MapLocalizer(scene_map[1], Config(), update_map=True)   # mapping on in the saved map, once confirmed
    for frame in FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 60):
        extending.step(frame)
    assert extending.tracking and extending.odometry._extend_above is not None, "the fix is confirmed by frame 60"
    assert extending.odometry.reference.covariance is None


def test_the_pose_the_map_gives_a_frame_shows_where_map_and_truth_disagree(scene_bags, scene_map):
    """map_pose_of_truth registers a frame from its ground truth in the map's frame: it lands
    where the map puts the frame whatever the anchor says, so an anchor moved 4 cm is found
    whole in ``offset_m`` while the pose stays; the frame is explained as a right fix is; a
    package without an anchor is refused."""
    data = voxslam.open_dataset(scene_bags[1])
    frame = next(iter(FrameWindow(data, 60, 61)))
    localizer = MapLocalizer(scene_map[1], Config())
    own = map_pose_of_truth(localizer, frame, frame.gt_pose)
    assert own.valid and own.fitness >= 0.8 and own.violation <= 0.08 and own.offset_m < 0.02
    moved = dataclasses.replace(scene_map[1], world_T_map=scene_map[1].world_T_map @ _shift(0.04, 0.0, 0.0))
    localizer.package = moved
    off = map_pose_of_truth(localizer, frame, frame.gt_pose)
    assert off.offset_m == pytest.approx(0.04, abs=0.01)
    assert np.linalg.norm(off.pose[:3, 3] - own.pose[:3, 3]) < 0.005
    with pytest.raises(InputError, match="finite 4x4"):
        map_pose_of_truth(localizer, frame, None)
    localizer.package = dataclasses.replace(scene_map[1], world_T_map=None)
    with pytest.raises(InputError, match="anchor"):
        map_pose_of_truth(localizer, frame, frame.gt_pose)
    assert localizer._index is None   # registering frames never builds the place index (only a search does)


def _shift(x: float, y: float, z: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = x, y, z
    return out


def test_cold_start_in_a_map_of_another_path(scene_bags, scene_map):
    result = pipeline.run(voxslam.open_dataset(scene_bags[1]), Config(), map_package=scene_map[1], progress=False,
                          with_reference=False)
    m = result.metrics()
    assert LOCALIZATION_KEYS <= set(m)
    assert m["first_fix_frame"] is not None and m["first_fix_frame"] <= 15
    _check_fixes(m)
    assert m["ate_rmse_unaligned_m"] <= 0.03
    assert result.steps[m["first_fix_frame"]].branch == Branch.RELOCALIZED
    assert m["map_updates"] == 0  # without update_map the saved map stays as it was
    # the error in the map's frame, split: the map's own pose of each audited frame against the
    # truth, and the estimate against that pose; both parts of the same few centimetres
    data = voxslam.open_dataset(scene_bags[1])
    audit = against_map(result, data, MapLocalizer(scene_map[1], Config()), every=25)
    assert len(audit.positions) >= 5 and not result.localization.lost[audit.positions].any()
    positions, errors = unaligned_errors(result)
    total = errors[np.searchsorted(positions, audit.positions)]
    np.testing.assert_array_less(total, audit.map_vs_truth + audit.estimate_vs_map + 1e-9)  # triangle inequality
    assert audit.rmse()["est vs map"] < 0.02
    assert tracking_rate(result) > 0
    with pytest.raises(InputError, match="every"):
        against_map(result, data, MapLocalizer(scene_map[1], Config()), every=0)


def test_kidnapping_is_detected_and_relocalized(scene_bags, scene_map):
    data = drop_frames(voxslam.open_dataset(scene_bags[1]), 60, 40)
    result = pipeline.run(data, Config(), map_package=scene_map[1], progress=False, with_reference=False)
    m = result.metrics()
    fixes = result.localization.fixes
    assert m["relocalizations"] >= 1
    after = [f.position for f in fixes if f.relocalization and f.position >= 60]
    assert after and after[0] - 60 <= 15
    _check_fixes(m)
    assert m["ate_rmse_unaligned_m"] <= 0.03


def test_a_fix_the_next_frames_contradict_is_withdrawn(scene_bags, scene_map):
    """Kidnapped 3 frames after a (right) cold-start fix: the fix is still on probation, the
    frames after the jump fail its tests, so it is withdrawn and its frames count as without a
    verified pose (in the report and in their steps);
    the search goes on (on this path it also finds and withdraws a wrong fix, 2 m off, that a
    bare wall held for a dozen frames) and what stands in the end is right."""
    data = drop_frames(voxslam.open_dataset(scene_bags[1]), 3, 60)
    result = pipeline.run(data, Config(), map_package=scene_map[1], progress=False, with_reference=False)
    report, m = result.localization, result.metrics()
    assert m["fixes_withdrawn"] == len(report.withdrawn) >= 1
    assert report.withdrawn[0].position == 0
    assert report.lost[:3].all()                       # the withdrawn fix's frames have no verified pose
    assert not any(f.position == 0 for f in report.fixes)
    assert [p for p, _, _ in m["withdrawn_fix_errors"]] == [f.position for f in report.withdrawn]
    assert report.fixes and report.fixes[-1].position > report.withdrawn[-1].position
    _check_fixes(m)
    for fix in report.withdrawn:
        assert fix.position < fix.withdrawn_at and report.lost[fix.position:fix.withdrawn_at + 1].all()
        step = result.steps[fix.withdrawn_at]
        assert step.branch == Branch.LOST and step.flagged
        assert all(s.flagged for s in result.steps[fix.position:fix.withdrawn_at + 1])
    assert m["flagged_frames"] >= m["frames_without_fix"]
    assert all(f.withdrawn_at is None for f in report.fixes)
    # after the withdrawal the lost frames hold the pose from before the fix (the identity at a cold start)
    np.testing.assert_array_equal(result.steps[report.withdrawn[0].withdrawn_at].pose, np.eye(4))


def test_update_map_keeps_mapping_in_the_saved_frame(scene_bags, scene_map):
    mapping, base = scene_map
    window = FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 60)
    result = pipeline.run(window, Config(), map_package=base, voxel_map=mapping.map, update_map=True, progress=False)
    extended = result.map_package()
    assert len(result.map_updates) > 0
    assert len(extended) == len(base) + len(result.map_updates)
    assert len(result.map.occupied_centers()) > len(mapping.map.occupied_centers())
    np.testing.assert_array_equal(extended.poses[:len(base)], base.poses)
    _check_fixes(result.metrics())


def test_cli_localizes_in_a_results_folder_and_reports(scene_bags, tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(scene_bags[0]), "--out", str(out / "map"), "--no-plots", "--quiet", "--no-loops"]) == 0
    folder = out / "map" / "latest"
    assert (folder / PACKAGE_FILE).is_file()
    capsys.readouterr()
    assert main(["run", str(scene_bags[1]), "--max-frames", "40", "--map", str(folder), "--out", str(out / "loc"),
                 "--no-plots", "--quiet", "--no-loops"]) == 0
    text = capsys.readouterr().out
    assert "first fix at frame" in text and "0 false fixes" in text
    metrics = json.loads((out / "loc" / "latest" / "metrics.json").read_text())
    assert metrics["first_fix_frame"] <= 15 and metrics["false_fixes"] == 0
    # the summary table has the run's localization and the time the saved map took to open
    summary = (out / "loc" / "latest" / "summary.txt").read_text()
    row = next(line for line in summary.splitlines() if line.startswith("in the map: first fix (frame)"))
    assert row.split()[-1] == str(metrics["first_fix_frame"])
    assert "in the map: ATE in its frame (unaligned) [m]" in summary and "time: opening the saved map [s]" in summary
    assert metrics["timing"]["map_open_s"] > 0
    assert any("a run in a saved map: no map metrics" in w for w in metrics["warnings"])


def _results_folder(folder: Path, verified: list[int], off: np.ndarray) -> tuple:
    """A results folder of a run in a saved map, as write_results lays it out: its frames with
    ``verified`` 0 hold a pose ``off`` (m) away from the truth; returns (estimate, truth)."""
    from voxslam.core.trajectory import Trajectory
    folder.mkdir()
    n = len(verified)
    stamps = np.arange(n) / 15.0
    truth = np.tile(np.eye(4), (n, 1, 1))
    truth[:, 0, 3] = np.linspace(0.0, 1.0, n)
    truth[:, 1, 3] = 0.2 * np.sin(np.arange(n) / 3.0)
    est = truth.copy()
    est[:, :3, 3] += 0.003 * np.cos(np.arange(n))[:, None]
    est[np.asarray(verified) == 0, :3, 3] += off
    Trajectory(stamps, est).write_tum(folder / "trajectory_tum.txt")
    Trajectory(stamps, truth).write_tum(folder / "groundtruth_tum.txt")
    (folder / "metrics.json").write_text(json.dumps({"frames_without_fix": n - int(sum(verified))}))
    rows = ["index,stamp,branch,keyframe,flagged,verified,fitness,rmse_m,novelty,message"]
    rows += [f"{i},{stamps[i]:.6f},{'tracking' if v else 'lost'},0,{1 - v},{v},0.9,0.01,0.0," for i, v in enumerate(verified)]
    (folder / "steps.csv").write_text("\n".join(rows) + "\n")
    return Trajectory(stamps, est), Trajectory(stamps, truth)


def test_evaluate_leaves_out_the_frames_without_a_verified_pose(tmp_path, capsys):
    from voxslam.validation.evaluation import evaluate_files
    from voxslam.validation import metrics as M
    verified = [0] * 5 + [1] * 20 + [0] * 4 + [1] * 11
    est, truth = _results_folder(tmp_path / "run", verified, np.array([0.5, -0.3, 0.2]))
    keep = np.flatnonzero(verified)
    scored = evaluate_files(tmp_path / "run")
    expected = M.ate(est[keep], truth[keep], align="se3").rmse
    assert scored["ate_rmse_m"] == pytest.approx(expected, abs=1e-9)
    # paired by line (--association index), the folder's ground truth keeps the same frames
    assert evaluate_files(tmp_path / "run", association="index")["ate_rmse_m"] == pytest.approx(expected, abs=1e-9)
    # its RPE pairs now span the 4 frames left out in the middle: evaluate says so
    assert any("1 of the RPE's 30 pairs span frames" in w for w in scored["warnings"])
    mm = truth.poses.copy()
    mm[:, :3, 3] *= 1000.0
    from voxslam.core.trajectory import Trajectory
    Trajectory(truth.stamps, mm).write_tum(tmp_path / "gt_mm.txt")
    in_mm = evaluate_files(tmp_path / "run", tmp_path / "gt_mm.txt")
    assert any("are both in metres?" in w for w in in_mm["warnings"])
    assert expected < 0.01 < M.ate(est, truth, align="se3").rmse   # the held poses would have counted
    _results_folder(tmp_path / "none", [0] * 12, np.zeros(3))
    assert main(["evaluate", str(tmp_path / "none")]) != 0
    assert "no frame of this run has a verified pose" in capsys.readouterr().err
    (tmp_path / "run" / "steps.csv").write_text((tmp_path / "run" / "steps.csv").read_text().rsplit("\n", 2)[0] + "\n")
    assert main(["evaluate", str(tmp_path / "run")]) != 0
    assert "39 frames, but" in capsys.readouterr().err
    # before: without steps.csv every line was scored, the unverified poses too (ATE of held poses)
    (tmp_path / "run" / "steps.csv").unlink()
    assert main(["evaluate", str(tmp_path / "run")]) != 0
    assert "counts 9 frames without a verified pose, but steps.csv, which says which, is missing" in \
        capsys.readouterr().err


def test_cli_bad_map_arguments(scene_bags, tmp_path, capsys):
    bag = str(scene_bags[1])
    assert main(["run", bag, "--update-map", "--out", str(tmp_path)]) != 0
    assert "--update-map needs --map" in capsys.readouterr().err
    assert main(["run", bag, "--map", str(tmp_path / "nowhere"), "--out", str(tmp_path)]) != 0
    assert "no such map package" in capsys.readouterr().err
    broken = tmp_path / PACKAGE_FILE
    broken.write_bytes(b"PK\x03\x04 truncated")
    assert main(["run", bag, "--map", str(broken), "--out", str(tmp_path / "r")]) != 0
    err = capsys.readouterr().err
    assert str(broken) in err and "corrupted or truncated" in err
    written = tmp_path / "r"
    assert not written.exists()   # no results folder, not even an empty one, for a run that could not start
    folder = tmp_path / "map"
    folder.mkdir()
    save_package(_small_package(), folder / PACKAGE_FILE)
    assert main(["run", bag, "--map", str(folder), "--config", "thesis", "--out", str(written)]) != 0
    assert "drop --config" in capsys.readouterr().err and not written.exists()
    for args in (["run", str(tmp_path / "no_data_here")], ["run", bag, "--first-frame", "100000"]):
        assert main([*args, "--out", str(tmp_path / "r" / "deeper")]) != 0
        assert not (tmp_path / "r").exists()   # the folders --out would have created are gone again
    kept = tmp_path / "kept"
    kept.mkdir()
    assert main(["run", str(tmp_path / "no_data_here"), "--out", str(kept)]) != 0
    assert kept.is_dir()   # a folder that was there stays


# ------------------------------------------------------------------ real data
def test_a_map_of_another_scene_gives_no_fix_and_exit_1(sevenscenes_dir, scene_bags, tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(scene_bags[0]), "--out", str(out / "map"), "--no-plots", "--quiet"]) == 0
    capsys.readouterr()
    status = main(["run", str(sevenscenes_dir), "--max-frames", "8", "--map", str(out / "map"), "--out",
                   str(out / "loc"), "--no-plots", "--quiet"])
    assert status == 1
    assert "no fix in the map" in capsys.readouterr().out
    metrics = json.loads((out / "loc" / "latest" / "metrics.json").read_text())
    assert metrics["first_fix_frame"] is None and metrics["frames_without_fix"] == 8
    assert main(["evaluate", str(out / "loc")]) != 0   # its held poses are not scored either
    assert "no frame of this run has a verified pose" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sevenscenes_map(sevenscenes_dir):
    data = voxslam.open_dataset(sevenscenes_dir)
    result = pipeline.run(FrameWindow(data, 0, 300), Config(), progress=False, with_reference=False)
    return data, result.map_package()


@pytest.mark.slow
def test_sevenscenes_second_half_localizes_cold_in_the_first_halfs_map(sevenscenes_map):
    """Map from frames 0-299, frames 300-599 from a cold start (measured, AMD EPYC: first fix
    at frame 0, no false fix, 0.063 m in the map's frame, which is the map's own error there:
    its mapping run's poses sit 0.039 m RMSE from the ground truth under the same anchor)."""
    data, pkg = sevenscenes_map
    result = pipeline.run(FrameWindow(data, 300), Config(), map_package=pkg, progress=False, with_reference=False)
    m = result.metrics()
    assert m["first_fix_frame"] is not None and m["first_fix_frame"] <= 15
    _check_fixes(m)
    assert m["ate_rmse_unaligned_m"] <= 0.08
    assert m["error_last_100_m"] <= m["error_first_100_m"]


@pytest.mark.slow
def test_sevenscenes_starts_the_targets_miss_are_the_maps_own(sevenscenes_map):
    """The two ways the 20-start target is missed (benchmarks/map_localization.py), each the
    map's and not the search's: at frame 383 the frame looks mostly past the map of 0-299, so
    even the map's own pose explains too little of it for any right fix; at frame 459 the fix
    scored false (0.119 m off the ground truth) is the map's own pose, to 2 cm, a pose that
    passes as a fix must and lies more than 10 cm off the ground truth under the map's anchor."""
    data, pkg = sevenscenes_map
    localizer = MapLocalizer(pkg, Config())
    truth = data.gt_trajectory().poses
    assert map_pose_of_truth(localizer, data[383], truth[383]).fitness < localizer.min_fitness
    own = map_pose_of_truth(localizer, data[459], truth[459])
    assert own.fitness >= localizer.min_fitness and own.offset_m > 0.1
    result = pipeline.run(FrameWindow(data, 459, 460), Config(), map_package=pkg, progress=False,
                          with_reference=False)
    assert result.localization.first_fix_frame == 0
    assert np.linalg.norm(result.trajectory.poses[0][:3, 3] - own.pose[:3, 3]) < 0.02


@pytest.mark.slow
def test_sevenscenes_random_cold_starts(sevenscenes_map):
    """Cold starts at 8 seeded random frames of the second half, 16 frames each: a fix in
    the first 15 frames, none false (the 20-start measurement is in the issue's note)."""
    data, pkg = sevenscenes_map
    starts = np.sort(np.random.default_rng(1).choice(np.arange(470, 584), 8, replace=False))
    for start in starts:
        result = pipeline.run(FrameWindow(data, int(start), int(start) + 16), Config(), map_package=pkg,
                              progress=False, with_reference=False)
        m = result.metrics()
        assert m["first_fix_frame"] is not None and m["first_fix_frame"] <= 15, start
        _check_fixes(m)


def test_save_package_refuses_poses_load_package_would_refuse(tmp_path):
    """Before: a package built in memory with non-rigid poses was written, and its own loader then
    called the file corrupted."""
    package = _small_package()
    package.poses = np.asarray(package.poses).copy()
    package.poses[0, :3, :3] *= 2.0
    target = tmp_path / PACKAGE_FILE
    with pytest.raises(MapError, match="not written: the package's keyframe poses must be finite rigid"):
        save_package(package, target)
    assert not target.exists()


def test_map_localizer_refuses_a_package_with_bad_poses_in_memory():
    """Before: NaN (or transposed) keyframe poses built in memory gave a run that never fixed,
    with NaN metrics and no word about the package."""
    package = _small_package()
    package.poses = np.asarray(package.poses).copy()
    package.poses[0] = np.nan
    with pytest.raises(MapError, match="keyframe poses must be finite rigid"):
        MapLocalizer(package, Config())
    package.poses = np.asarray(_small_package().poses).copy()
    package.poses[0, 0, 3] = np.nan   # NaN in the translation alone passed the rigidity test
    with pytest.raises(MapError, match="keyframe poses must be finite rigid"):
        MapLocalizer(package, Config())
    assert MapLocalizer(_small_package(), "default").config == Config()


def test_localizers_in_one_map_share_its_place_index(scene_map):
    """The place index is built once per process for the same keyframes, voxel and seed; a
    copy of the package with one point moved, another seed or another voxel gets its own."""
    package = scene_map[1]
    first = MapLocalizer(package, Config()).index
    assert MapLocalizer(package, Config()).index is first
    moved = dataclasses.replace(package, clouds=[c.copy() for c in package.clouds])
    moved.clouds[0][0, 0] += np.float32(1e-3)
    assert place.place_index(moved, package.voxel_size, seed=0) is not first
    assert place.place_index(package, package.voxel_size, seed=1) is not first
    assert len(place._cache) <= place.CACHED_INDEXES
    fresh = place.PlaceIndex(package, package.voxel_size, seed=0)         # the shared one is what a new one is
    query = fresh.cloud(np.asarray(package.clouds[3], dtype=np.float64), 3)
    assert first.rank(query) == fresh.rank(query)


def test_a_rejection_reason_never_shows_the_value_equal_to_its_threshold():
    """Before: a loop rejected at conditioning 0.0198 read "conditioning 0.020 < 0.02" (notebook
    06's table), and a fix at fitness 0.598 "fitness 0.60 < 0.60"."""
    from voxslam.core.numbers import beside
    from voxslam.relocalization.relocalize import Hypothesis, _rejection
    assert beside(0.0198, 0.02, 3) == "0.0198" and beside(0.5, 0.6) == "0.50" and beside(0.6, 0.6) == "0.60"
    assert beside(float("nan"), 0.6) == "nan"
    near = Hypothesis(0, 1.0, np.eye(4), fitness=0.598, rmse=0.001, conditioning=0.0199, violation=0.0805)
    reason = _rejection(near, [], 0.6, 0.08, 0.05)
    assert "fitness 0.598 < 0.60" in reason and "conditioning 0.0199 < 0.02" in reason
    assert "0.081 of the visible map" in reason and "(> 0.08)" in reason


def test_a_frame_without_valid_points_while_lost_is_no_fix_not_a_crash(scene_bags, scene_map):
    """Before: a frame with every pixel invalid (a covered sensor) at a cold start reached the
    global search's FPFH features, which Open3D refuses for a cloud without normals (a traceback
    of ``voxslam run --map``). Now the search says why there is no fix, and the next frame fixes."""
    frames = list(FrameWindow(voxslam.open_dataset(scene_bags[1]), 0, 8))
    f = frames[0]
    frames[0] = voxslam.Frame(points=np.zeros((0, 3)), stamp=f.stamp, index=f.index, gt_pose=f.gt_pose,
                              colors=np.zeros((0, 3)), pixels=np.zeros(0, dtype=np.int64), image_shape=f.image_shape)
    result = pipeline.run(frames, Config(), map_package=scene_map[1], progress=False, with_reference=False)
    assert result.steps[0].branch == Branch.LOST and "0 points after preprocessing" in result.steps[0].message
    assert result.localization.first_fix_frame is not None and result.localization.first_fix_frame <= 5
