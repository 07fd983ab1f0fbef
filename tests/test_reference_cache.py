"""The map reference is built from the frames a run reads, once per dataset, and cached.

Runs here use :class:`~voxslam.loops.standin.DriftingGroundTruth` as the localizer where
whole metric dictionaries are compared: the real localizers are not bit-reproducible from
run to run (multi-threaded registration), the stand-in is, so any difference left comes
from the reference.
"""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

import voxslam
from voxslam import pipeline
from voxslam.core.config import load_config
from voxslam.loops.standin import DriftingGroundTruth
from voxslam.sweeps import sweep
from voxslam.validation import reference as refcache
from voxslam.validation.results import write_results

TIMING_KEYS = ("timing", "fps", "wall_time_s", "stage_ms_per_frame")


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    from voxslam.data.simulator import simulate

    return simulate(tmp_path_factory.mktemp("sim") / "ref", seed=2, n_frames=8, resolution=(80, 60),
                    surface_spacing=0.1)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(refcache.CACHE_ENV, str(folder))
    return folder


def _run(data, cfg, **kw):
    return pipeline.run(data, cfg, progress=False, localizer=DriftingGroundTruth(), **kw)


def _without_timings(metrics: dict) -> str:
    return json.dumps({k: v for k, v in metrics.items() if k not in TIMING_KEYS}, sort_keys=True, default=repr)


def _cache_files(folder):
    return sorted(folder.glob("reference-*.npz")) if folder.is_dir() else []


def test_cache_hit_gives_identical_reference_and_metrics(sim_dir, cache):
    data = voxslam.open_dataset(sim_dir)
    cfg = load_config("thesis")
    uncached = pipeline.reference_points(data, cfg, cache=False)  # the former two-pass computation
    cold = _run(data, cfg)
    warm = _run(data, cfg)
    assert (cold.reference_source, warm.reference_source) == ("built", "cache")
    assert len(_cache_files(cache)) == 1
    for r in (cold, warm):
        assert r.reference_points.dtype == np.float64
        assert np.array_equal(r.reference_points, uncached)  # bit-identical, same order
    m_cold, m_warm = cold.metrics(), warm.metrics()
    assert np.isfinite(m_cold["fscore"]["0.05"]["fscore"])
    assert _without_timings(m_cold) == _without_timings(m_warm)
    assert m_cold["timing"]["reference_from"] == "built" and m_warm["timing"]["reference_from"] == "cache"
    assert m_warm["timing"]["reference_s"] < m_cold["timing"]["reference_s"]
    # the public function reads the same cache entry
    assert np.array_equal(pipeline.reference_points(data, cfg), uncached)


def test_reference_built_in_the_run_equals_build_map_on_real_frames(sevenscenes_dir, cache):
    """7-Scenes: no ground-truth surface, the reference is the map from ground-truth poses."""
    data = voxslam.open_dataset(sevenscenes_dir)
    cfg = load_config("thesis")
    uncached = pipeline.reference_points(data, cfg, max_frames=4, cache=False)
    cold = _run(data, cfg, max_frames=4)
    warm = _run(data, cfg, max_frames=4)
    assert (cold.reference_source, warm.reference_source) == ("built", "cache")
    assert np.array_equal(cold.reference_points, uncached) and np.array_equal(warm.reference_points, uncached)
    assert _without_timings(cold.metrics()) == _without_timings(warm.metrics())


def test_background_builder_gives_the_same_map_and_raises_worker_errors(sim_dir):
    from voxslam.core.errors import InputError
    from voxslam.core.frame import Frame

    data = voxslam.open_dataset(sim_dir)
    frames = list(data)
    cfg = load_config("default")
    inline, threaded = refcache.ReferenceBuilder(cfg), refcache.ReferenceBuilder(cfg, background=True, queue_frames=2)
    for frame in frames:
        inline.add(frame)
        threaded.add(frame)
    assert np.array_equal(inline.finish(data), threaded.finish(data))
    assert threaded._worker is None  # finish stopped the thread

    f = frames[1]
    bad_pose = Frame(f.index, f.stamp, f.points, f.colors, f.gt_pose, f.pixels, f.image_shape, f.meta)
    bad_pose.gt_pose = np.full((4, 4), np.nan)   # set after the frame's own check, which refuses it
    checked = refcache.ReferenceBuilder(cfg, background=True)
    checked.add(frames[0])
    with pytest.raises(InputError, match="not finite"):  # a bad pose is reported by its own add
        checked.add(bad_pose)
    checked.close()

    far = f.gt_pose.copy()
    far[:3, 3] += 1e9  # a finite pose the map cannot address
    unaddressable = Frame(f.index, f.stamp, f.points, f.colors, far, f.pixels, f.image_shape, f.meta)
    failing = refcache.ReferenceBuilder(cfg, background=True)
    with pytest.raises(InputError, match="cannot be addressed"):  # the worker's error: a later add or finish
        for frame in [frames[0], unaddressable, *frames[2:]]:
            failing.add(frame)
        failing.finish(data)
    with pytest.raises(InputError, match="cannot be addressed"):  # the failure is permanent
        failing.add(frames[0])
    failing.close()
    assert failing._worker is None
    with pytest.raises(RuntimeError, match="after finish"):
        threaded.add(frames[0])


@pytest.mark.parametrize("threads, queue_frames", [(1, 1), (2, 8), (3, 2)])
def test_parallel_builder_map_is_bit_identical_to_sequential_insertion(sim_dir, threads, queue_frames):
    """Frames cast on several threads, applied in order: the map of build_map (the
    sequential VoxelMap.insert path), cell for cell, bit for bit, in the same block order."""
    from voxslam.mapping import build_map

    data = voxslam.open_dataset(sim_dir)
    frames = list(data)
    cfg = load_config("default")
    sequential = build_map(frames, map_config=cfg.map, max_range=cfg.sensor.max_range)
    builder = refcache.ReferenceBuilder(cfg, background=True, threads=threads, queue_frames=queue_frames)
    for frame in frames:
        builder.add(frame)
    points = builder.finish(data)
    assert builder._worker is None and builder.threads == threads
    a, b = sequential._store, builder.map._store
    nb = a.n_blocks
    assert nb == b.n_blocks and a.scan == b.scan
    assert np.array_equal(a.bkeys[:nb], b.bkeys[:nb])
    assert np.array_equal(a.values[: nb * 512].view(np.uint32), b.values[: nb * 512].view(np.uint32))
    assert np.array_equal(a.flags[: nb * 512], b.flags[: nb * 512])
    assert np.array_equal(points, refcache.reference_from_map(sequential, data, cfg.map.voxel_size))


def test_parallel_builder_on_real_frames(sevenscenes_dir):
    from voxslam.mapping import build_map

    data = voxslam.open_dataset(sevenscenes_dir)
    frames = [data[i] for i in (0, 1, 2, 200, 400)]
    cfg = load_config("thesis")
    sequential = build_map(frames, map_config=cfg.map, max_range=cfg.sensor.max_range)
    builder = refcache.ReferenceBuilder(cfg, background=True, threads=2, queue_frames=3)
    for frame in frames:
        builder.add(frame)
    assert np.array_equal(builder.finish(data), sequential.occupied_centers())
    a, b = sequential._store, builder.map._store
    nb = a.n_blocks
    assert nb == b.n_blocks and np.array_equal(a.bkeys[:nb], b.bkeys[:nb])
    assert np.array_equal(a.values[: nb * 512].view(np.uint32), b.values[: nb * 512].view(np.uint32))
    assert np.array_equal(a.flags[: nb * 512], b.flags[: nb * 512])


def test_failed_run_leaves_no_reference_thread(sim_dir, cache, monkeypatch):
    import threading

    def broken_finish(self):
        raise RuntimeError("finish failed")

    monkeypatch.setattr(pipeline.Session, "finish", broken_finish)
    with pytest.raises(RuntimeError, match="finish failed"):
        _run(voxslam.open_dataset(sim_dir), load_config("default"))
    assert not [t for t in threading.enumerate() if t.name == "voxslam-reference"]


def test_changed_parameters_or_data_rebuild(sim_dir, tmp_path, cache):
    folder = tmp_path / "data"
    shutil.copytree(sim_dir, folder)
    cfg = load_config("thesis")
    assert _run(voxslam.open_dataset(folder), cfg).reference_source == "built"
    assert _run(voxslam.open_dataset(folder), cfg).reference_source == "cache"
    # a parameter of the method only: same reference
    other_method = cfg.with_overrides({"keyframe.min_distance": 0.3})
    assert _run(voxslam.open_dataset(folder), other_method).reference_source == "cache"
    # parameters that define the reference
    coarse = cfg.with_overrides({"map.voxel_size": 0.1})
    assert _run(voxslam.open_dataset(folder), coarse).reference_source == "built"
    assert _run(voxslam.open_dataset(folder), coarse).reference_source == "cache"
    assert _run(voxslam.open_dataset(folder), cfg.with_overrides({"sensor.max_range": 3.0})).reference_source == "built"
    assert _run(voxslam.open_dataset(folder), cfg, max_frames=5).reference_source == "built"
    assert _run(voxslam.open_dataset(folder), cfg, max_frames=50).reference_source == "cache"  # = all 8 frames
    assert _run(voxslam.open_dataset(folder, stride=2), cfg).reference_source == "built"
    # changed data: the ground-truth surface rewritten (new mtime), then a frame file touched
    surface = folder / "surface.npy"
    np.save(surface, np.load(surface)[::2])
    changed = _run(voxslam.open_dataset(folder), cfg)
    assert changed.reference_source == "built"
    assert np.array_equal(changed.reference_points,
                          pipeline.reference_points(voxslam.open_dataset(folder), cfg, cache=False))
    assert _run(voxslam.open_dataset(folder), cfg).reference_source == "cache"
    bag_file = max((p for p in folder.rglob("*") if p.is_file() and p.suffix in (".mcap", ".db3", ".bag")),
                   key=lambda p: p.stat().st_size)
    st = bag_file.stat()
    os.utime(bag_file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert _run(voxslam.open_dataset(folder), cfg).reference_source == "built"


@pytest.mark.parametrize("damage", ["truncated", "garbage", "tampered_points", "other_key", "empty"])
def test_corrupt_cache_file_is_rebuilt_never_trusted(sim_dir, cache, damage):
    data = voxslam.open_dataset(sim_dir)
    cfg = load_config("thesis")
    cold = _run(data, cfg)
    (path,) = _cache_files(cache)
    raw = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x00not a cache file" * 50)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        with np.load(path) as stored:
            points, meta = stored["points"].copy(), stored["meta"].copy()
        if damage == "tampered_points":
            points[0, 0] += 1.0  # a valid file whose checksum no longer matches its points
        else:
            text = json.loads(bytes(meta).decode())
            text["key"] = "0" * 64
            meta = np.frombuffer(json.dumps(text).encode(), dtype=np.uint8)
        with open(path, "wb") as handle:
            np.savez(handle, points=points, meta=meta)
    again = _run(data, cfg)
    assert again.reference_source == "built"
    assert np.array_equal(again.reference_points, cold.reference_points)
    assert _without_timings(again.metrics()) == _without_timings(cold.metrics())
    key = refcache.reference_key(data, cfg)
    assert refcache.load_reference(path, key)[0]  # replaced by a valid file
    assert _run(data, cfg).reference_source == "cache"
    assert not list(cache.glob(".*.part"))  # atomic writes leave no temporary files


def _sweep_spec(sim_dir, out, workers):
    return {"name": "ref", "base": "thesis", "grid": {"keyframe.min_distance": [0.05, 0.1, 0.2, 0.3]},
            "datasets": [str(sim_dir)], "seeds": [0], "max_frames": 6, "out": str(out), "run_folders": False,
            "workers": workers}


def test_sweep_of_four_configs_builds_the_reference_once(sim_dir, tmp_path, cache):
    res = sweep(_sweep_spec(sim_dir, tmp_path / "sw", 0), progress=False)
    assert res.failed == 0, res.table.error.tolist()
    assert len(res.table) == 4
    assert sorted(res.table["timing.reference_from"]) == ["built", "cache", "cache", "cache"]
    assert len(_cache_files(cache)) == 1
    assert res.table["chamfer_ref_to_est_m"].notna().all()


@pytest.mark.slow
def test_sweep_in_two_worker_processes_builds_the_reference_once(sim_dir, tmp_path, cache):
    res = sweep(_sweep_spec(sim_dir, tmp_path / "sw", 2), progress=False)
    assert res.failed == 0, res.table.error.tolist()
    assert sorted(res.table["timing.reference_from"]) == ["built", "cache", "cache", "cache"]
    assert len(_cache_files(cache)) == 1


def test_cache_can_be_turned_off(sim_dir, tmp_path, monkeypatch):
    monkeypatch.setenv(refcache.CACHE_ENV, "off")
    monkeypatch.setenv("HOME", str(tmp_path))
    data = voxslam.open_dataset(sim_dir)
    cfg = load_config("thesis")
    assert refcache.cache_dir() is None
    first, second = _run(data, cfg), _run(data, cfg)
    assert first.reference_source == second.reference_source == "built"
    assert np.array_equal(first.reference_points, second.reference_points)
    assert not (tmp_path / ".cache").exists()


def test_stage_times_in_metrics_and_summary(sim_dir, tmp_path, cache):
    data = voxslam.open_dataset(sim_dir)
    result = pipeline.run(data, load_config("thesis"), progress=False, max_frames=4)
    metrics = result.metrics()
    folder = write_results(result, tmp_path / "out", metrics=metrics)
    written = json.loads((folder / "metrics.json").read_text())
    timing = written["timing"]
    for stage in ("load_s", "method_s", "reference_s", "metrics_s", "writing_s", "total_s"):
        assert timing[stage] >= 0.0, stage
    assert timing["method_s"] == pytest.approx(written["wall_time_s"])
    stages = sum(v for k, v in timing.items() if k.endswith("_s") and k != "total_s")
    assert timing["total_s"] == pytest.approx(stages)
    summary = (folder / "summary.txt").read_text()
    assert "time: reference map [s]" in summary and "time: total [s]" in summary and "built" in summary


# ------------------------------------------------------------ decoding (read once, faster)
def _backprojected(depth, intrinsics, min_depth, max_depth):
    """The former depth_image_to_frame: the whole organized cloud, then the kept rows."""
    organized = intrinsics.backproject(depth)
    z = organized[..., 2].reshape(-1)
    keep = np.isfinite(z)
    if min_depth is not None:
        keep &= z >= min_depth
    if max_depth is not None:
        keep &= z <= max_depth
    pixels = np.flatnonzero(keep)
    return organized.reshape(-1, 3)[pixels], pixels


@pytest.mark.parametrize("limits", [(None, None), (0.3, 4.0), (None, 2.0)])
def test_depth_decoding_is_bit_identical_to_the_full_backprojection(limits):
    from voxslam.core.camera import KINECT_V1
    from voxslam.data.rgbd import depth_from_raw, depth_image_to_frame, raw_depth_to_frame

    rng = np.random.default_rng(4)
    raw = rng.integers(0, 65536, size=(480, 640), dtype=np.uint16)
    raw[rng.random(raw.shape) < 0.2] = 0
    raw[rng.random(raw.shape) < 0.05] = 65535
    for invalid in ((0, 65535), (0,), ()):
        expected = raw.astype(np.float64) / 1000.0
        if invalid:
            expected[np.isin(raw, np.asarray(invalid, dtype=raw.dtype))] = np.nan
        assert np.array_equal(depth_from_raw(raw, 1000.0, invalid=invalid), expected, equal_nan=True)
    depth = depth_from_raw(raw, 1000.0, invalid=(0, 65535))
    depth[0, :5] = [np.inf, -np.inf, -1.0, 0.0, np.nan]
    frame = depth_image_to_frame(depth, KINECT_V1, index=0, stamp=0.0, min_depth=limits[0], max_depth=limits[1])
    points, pixels = _backprojected(depth, KINECT_V1, *limits)
    assert frame.points.dtype == np.float64 and frame.pixels.dtype == np.int64
    assert np.array_equal(frame.points, points) and np.array_equal(frame.pixels, pixels)
    assert frame.image_shape == (480, 640)
    for invalid in ((0, 65535), (0,), ()):
        fast = raw_depth_to_frame(raw, 1000.0, KINECT_V1, invalid=invalid, index=0, stamp=0.0,
                                  min_depth=limits[0], max_depth=limits[1])
        slow = depth_image_to_frame(depth_from_raw(raw, 1000.0, invalid=invalid), KINECT_V1, index=0, stamp=0.0,
                                    min_depth=limits[0], max_depth=limits[1])
        assert fast.points.dtype == np.float64 and fast.pixels.dtype == np.int64
        assert np.array_equal(fast.points, slow.points) and np.array_equal(fast.pixels, slow.pixels)


def test_real_frames_decode_as_before(sevenscenes_dir):
    from voxslam.data.rgbd import SEVEN_SCENES_DEPTH_SCALE, depth_from_raw, read_depth_png

    data = voxslam.open_dataset(sevenscenes_dir)
    for i in (0, len(data) - 1):
        frame = data[i]
        raw = read_depth_png(data.folder / frame.meta["file"])
        depth = depth_from_raw(raw, SEVEN_SCENES_DEPTH_SCALE, invalid=(0, 65535))
        points, pixels = _backprojected(depth, data.intrinsics, data.min_depth, data.max_depth)
        assert np.array_equal(frame.points, points) and np.array_equal(frame.pixels, pixels)



def test_max_frames_reads_no_frame_past_the_prefix(sim_dir, cache):
    frames = list(voxslam.open_dataset(sim_dir))

    class Counted:
        read = 0

        def __len__(self):
            return len(frames)

        def __iter__(self):
            for frame in frames:
                Counted.read += 1
                yield frame

    result = pipeline.run(Counted(), load_config("thesis"), max_frames=3, progress=False,
                          localizer=DriftingGroundTruth())
    assert result.frames == 3 and Counted.read == 3  # the run and its reference read each frame once
    assert result.reference_source == "built"  # not file-backed: no cache key, built from the run's frames


def test_the_cache_keeps_the_most_recently_used_files(tmp_path):
    """Old keys (another copy of the data, another frame count or map setting, changed code)
    do not pile up: the newest KEEP_FILES files stay, whatever their dataset names, a hit
    counts as a use, and the file just written stays even when the others look newer."""
    keep = refcache.KEEP_FILES
    points = np.zeros((4, 3))
    paths = []
    for i in range(keep + 3):
        path = tmp_path / f"reference-{'seq' if i % 2 else 'seq-01'}-{i:024x}.npz"
        assert refcache.save_reference(path, f"key{i}", points)
        os.utime(path, ns=(10**18 + i * 10**9, 10**18 + i * 10**9))   # written in this order
        paths.append(path)
    assert refcache.load_reference(paths[3], "key3")[0]   # a hit: used now, kept
    newest = tmp_path / f"reference-seq-{99:024x}.npz"
    assert refcache.save_reference(newest, "key99", points)
    left = {p.name for p in tmp_path.glob("reference-*.npz")}
    assert len(left) == keep and newest.name in left and paths[3].name in left
    assert paths[0].name not in left and paths[-1].name in left
    future = 2 * 10**18   # the others touched in the future (a clock put back): the new file still stays
    for path in tmp_path.glob("reference-*.npz"):
        os.utime(path, ns=(future, future))
    again = tmp_path / f"reference-seq-{100:024x}.npz"
    assert refcache.save_reference(again, "key100", points) and again.is_file()
    assert len(list(tmp_path.glob("reference-*.npz"))) == keep
