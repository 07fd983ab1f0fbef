"""VoxelMap: exact ray traversal, OctoMap update rules, queries, export, files, bad input."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from voxslam.core.config import MapConfig
from voxslam.core.errors import InputError, MapError, MapMemoryError
from voxslam.mapping.voxelmap import VoxelMap, logit
from voxslam.mapping.voxelmap.compare import classification_agreement, map_cells, octree_cells


# ----------------------------------------------------------------------------- helpers
def reference_ray_cells(origin_grid, end_grid) -> set[tuple[int, int, int]]:
    """Brute-force exact reference in rational arithmetic (grid units).

    The origin cell plus every cell the open segment passes through with positive length
    (found from the midpoints between consecutive plane crossings), minus the end cell.
    """
    o = [Fraction(float(v)) for v in origin_grid]
    e = [Fraction(float(v)) for v in end_grid]
    d = [e[a] - o[a] for a in range(3)]
    ts = {Fraction(0), Fraction(1)}
    for a in range(3):
        if d[a] == 0:
            continue
        for k in range(math.floor(min(o[a], e[a])), math.floor(max(o[a], e[a])) + 2):
            t = (k - o[a]) / d[a]
            if 0 < t < 1:
                ts.add(t)
    ts = sorted(ts)
    cells = {tuple(math.floor(c) for c in o)}
    for t0, t1 in zip(ts, ts[1:]):
        m = (t0 + t1) / 2
        cells.add(tuple(math.floor(o[a] + m * d[a]) for a in range(3)))
    cells.discard(tuple(math.floor(c) for c in e))
    return cells


def single_ray_cells(voxel: float, origin, end):
    """(free cells, occupied cells) of a fresh map after inserting one ray."""
    vmap = VoxelMap(voxel)
    vmap.insert(np.asarray(end, dtype=np.float64)[None, :], np.asarray(origin, dtype=np.float64))
    cells = vmap.cells()
    free = {tuple(k) for k in cells.keys[cells.states == 0].tolist()}
    occ = {tuple(k) for k in cells.keys[cells.states == 1].tolist()}
    return free, occ


def check_ray(voxel: float, origin, end):
    inv = 1.0 / voxel
    o = np.asarray(origin, dtype=np.float64)
    e = np.asarray(end, dtype=np.float64)
    free, occ = single_ray_cells(voxel, o, e)
    expected = reference_ray_cells(o * inv, e * inv)
    assert free == expected, f"ray {o.tolist()} -> {e.tolist()} at {voxel}: " \
                             f"extra {sorted(free - expected)[:5]}, missing {sorted(expected - free)[:5]}"
    assert occ == {tuple(np.floor(e * inv).astype(np.int64).tolist())}


def room_scan(width: int = 160, height: int = 120, seed: int = 0):
    """A deterministic synthetic depth scan of a box room with a box obstacle.

    Returns world points (N, 3) and the camera origin (3,). About 5% of the rays are
    stretched far beyond the room (to exercise max-range cutting).
    """
    rng = np.random.default_rng(seed)
    origin = np.array([0.13, -0.41, 1.27])
    u, v = np.meshgrid(np.arange(width) + rng.uniform(0, 1, width), np.arange(height) + rng.uniform(0, 1, height))
    f = 0.9 * width
    # camera looking along +y, image x -> world +x, image y -> world -z, slightly tilted
    dirs = np.stack([(u - width / 2) / f, np.ones_like(u), -(v - height / 2) / f + 0.1], axis=-1).reshape(-1, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    room_lo, room_hi = np.array([-2.0, -1.5, 0.0]), np.array([2.1, 2.7, 2.6])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_exit = np.where(dirs > 0, (room_hi - origin) / dirs, (room_lo - origin) / dirs)
        t_room = np.nanmin(np.where(np.isfinite(t_exit), t_exit, np.inf), axis=1)
        box_lo, box_hi = np.array([0.4, 1.0, 0.0]), np.array([1.1, 1.6, 0.9])
        t1, t2 = (box_lo - origin) / dirs, (box_hi - origin) / dirs
        t_near = np.max(np.minimum(t1, t2), axis=1)
        t_far = np.min(np.maximum(t1, t2), axis=1)
    hit_box = (t_near <= t_far) & (t_near > 0)
    t = np.where(hit_box & (t_near < t_room), t_near, t_room)
    t = t * (1 + 0.002 * rng.standard_normal(len(t)))
    far = rng.random(len(t)) < 0.05
    t[far] *= 4.0
    return origin + dirs * t[:, None], origin


def set_octree_params(tree, vmap: VoxelMap) -> None:
    tree.setProbHit(vmap.prob_hit)
    tree.setProbMiss(vmap.prob_miss)
    tree.setClampingThresMin(vmap.clamp_min)
    tree.setClampingThresMax(vmap.clamp_max)
    tree.setOccupancyThres(vmap.occupancy_threshold)


# ------------------------------------------------------------------------- traversal
@pytest.mark.parametrize("voxel", [0.05, 0.25, 1.0])
def test_traversal_matches_exact_reference_on_random_rays(voxel):
    rng = np.random.default_rng(42)
    for _ in range(120):
        origin = rng.uniform(-3, 3, 3) * voxel * 4
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        end = origin + direction * rng.uniform(0.01, 25) * voxel
        check_ray(voxel, origin, end)


def test_traversal_axis_aligned_rays():
    voxel = 0.25  # exact in binary, so boundary cases are really on boundaries
    cases = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            d = np.zeros(3)
            d[axis] = sign
            cases.append((np.array([0.1, -0.3, 0.6]), d * 2.3))       # inside a cell
            cases.append((np.array([0.5, -0.5, 0.25]), d * 1.75))     # origin on boundaries
            cases.append((np.array([0.0, 0.0, 0.0]), d * 2.0))        # on planes, ends on a boundary
    for origin, delta in cases:
        check_ray(voxel, origin, origin + delta)
    # a ray along +x lying exactly in the planes y = 0 and z = 0 stays in cells y = z = 0
    free, _ = single_ray_cells(1.0, [0.5, 0.0, 0.0], [4.5, 0.0, 0.0])
    assert free == {(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)}


def test_traversal_through_voxel_corners_and_edges():
    # through corners only: the cube diagonal visits just the diagonal cells
    free, occ = single_ray_cells(1.0, [0.5, 0.5, 0.5], [4.5, 4.5, 4.5])
    assert free == {(i, i, i) for i in range(4)} and occ == {(4, 4, 4)}
    # through edges: a face diagonal visits only the diagonal cells
    free, _ = single_ray_cells(1.0, [0.5, 0.5, 0.2], [-2.5, 3.5, 0.2])
    assert free == {(-i, i, 0) for i in range(3)}
    # a ray starting exactly on a corner, and rays mixing ties with ordinary crossings
    for origin, end in [([0.0, 0.0, 0.0], [3.0, 3.0, 3.0]), ([0.0, 0.0, 0.0], [-2.5, -2.5, 1.0]),
                        ([0.25, 0.5, 0.5], [3.25, 2.5, 0.5]), ([1.0, 1.0, 1.0], [-3.0, 5.0, -1.0]),
                        ([0.5, 0.5, 0.5], [2.5, 6.5, 4.5])]:
        check_ray(1.0, origin, end)
        check_ray(0.125, np.array(origin) / 8, np.array(end) / 8)


def test_traversal_negative_coordinates_and_far_from_the_world_origin():
    rng = np.random.default_rng(3)
    for _ in range(30):
        origin = np.array([-1234.567, -0.02, 987.3]) + rng.uniform(-1, 1, 3)
        end = origin + rng.uniform(-1.5, 1.5, 3)
        check_ray(0.05, origin, end)


def test_traversal_very_long_rays():
    check_ray(0.05, [-0.0131, 0.0217, 0.3703], [201.3917, -132.2291, 31.1457])   # ~7,300 cells
    # a long ray through many exact lattice corners (dyadic numbers, so they really are
    # corners): from a cell corner along an integer direction with gcd 4
    check_ray(0.25, [-8.0, 4.0, 1.0], [-8.0 + 1012.0, 4.0 - 748.0, 1.0 + 300.0])
    free, _ = single_ray_cells(0.05, [0.01, 0.01, 0.01], [1000.01, 0.01, 0.01])
    assert len(free) == 20000


# ----------------------------------------------------------------------- update rules
def test_each_cell_is_updated_once_per_scan_and_endpoints_are_not_cleared():
    vmap = VoxelMap(0.1)
    origin = np.array([0.05, 0.05, 0.05])
    # ray A ends in cell (5, 0, 0); ray B passes through that cell to (9, 0, 0); A is repeated
    pts = np.array([[0.55, 0.05, 0.05], [0.55, 0.05, 0.05], [0.95, 0.05, 0.05]])
    stats = vmap.insert(pts, origin)
    l_hit, l_miss = logit(0.7), logit(0.4)
    centres = lambda i: np.array([[i * 0.1 + 0.05, 0.05, 0.05]])  # noqa: E731
    assert vmap.log_odds(centres(5))[0] == l_hit           # hit once, not cleared by ray B
    assert vmap.log_odds(centres(9))[0] == l_hit
    for i in (0, 1, 4, 6, 8):
        assert vmap.log_odds(centres(i))[0] == l_miss      # cleared once although two rays cross it
    assert stats.hits == 2 and stats.misses == 8
    vmap.insert(pts, origin)
    assert vmap.log_odds(centres(5))[0] == np.float32(l_hit + l_hit)
    assert vmap.log_odds(centres(2))[0] == np.float32(l_miss + l_miss)


def test_log_odds_are_clamped():
    vmap = VoxelMap(0.1)
    origin = np.zeros(3) + 0.05
    pts = np.array([[1.05, 0.05, 0.05]])
    for _ in range(30):
        vmap.insert(pts, origin)
    assert vmap.log_odds(pts)[0] == logit(0.97)
    assert vmap.log_odds(origin[None])[0] == logit(0.12)
    assert vmap.probability(pts)[0] == pytest.approx(0.97, abs=1e-6)
    assert vmap.probability(origin[None])[0] == pytest.approx(0.12, abs=1e-6)
    # from the upper clamp, one miss moves the cell down by exactly one miss
    vmap.insert(np.array([[2.05, 0.05, 0.05]]), origin)
    assert vmap.log_odds(pts)[0] == np.float32(logit(0.97) + logit(0.4))


def test_max_range_cuts_rays_which_then_only_clear():
    voxel = 0.1
    origin = np.array([0.05, 0.05, 0.05])
    end = np.array([3.05, 0.05, 0.05])
    vmap = VoxelMap(voxel)
    stats = vmap.insert(end[None], origin, max_range=1.03)
    assert stats.cut == 1 and stats.hits == 0
    free = {tuple(k) for k in vmap.cells().keys.tolist()}
    # the cut point 1.08 lies in cell 10, which (as in OctoMap) is not updated
    assert free == {(i, 0, 0) for i in range(10)}
    assert vmap.counts().occupied == 0
    # the map's default max_range applies when the call gives none
    vmap2 = VoxelMap(voxel, max_range=1.03)
    vmap2.insert(end[None], origin)
    assert np.array_equal(vmap2.cells().keys, vmap.cells().keys)


def test_insert_points_marks_endpoints_only():
    vmap = VoxelMap(0.1)
    pts = np.array([[0.05, 0.05, 0.05], [0.06, 0.07, 0.08], [1.0, 2.0, 3.0], [np.nan, 0, 0]])
    stats = vmap.insert_points(pts)
    assert stats.hits == 2 and stats.dropped_nonfinite == 1 and stats.misses == 0
    assert vmap.counts().free == 0 and vmap.counts().occupied == 2
    assert vmap.log_odds(pts[:1])[0] == logit(0.7)


def test_ray_casting_off_in_config_inserts_endpoints_only():
    vmap = VoxelMap.from_config(MapConfig(voxel_size=0.1, ray_casting=False), max_range=2.0)
    assert vmap.voxel_size == 0.1 and vmap.max_range == 2.0 and not vmap.ray_casting
    stats = vmap.insert(np.array([[1.05, 0.05, 0.05], [5.0, 0.0, 0.0]]), [0.05, 0.05, 0.05])
    assert vmap.counts() .free == 0 and vmap.counts().occupied == 1
    assert stats.cut == 1
    cfg_map = VoxelMap.from_config(MapConfig(), max_range=0.0)
    assert cfg_map.max_range is None and cfg_map.ray_casting


def _fan(n: int = 2000, reach: float = 3.0) -> np.ndarray:
    """``n`` ray endpoints ``reach`` m ahead of the origin, spread over a 60-degree cone."""
    rng = np.random.default_rng(3)
    d = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), np.ones(n)])
    return reach * d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("two_step", [False, True])
def test_a_map_refuses_to_grow_past_its_memory_limit_and_keeps_what_it_had(two_step):
    """Before: map.voxel_size 0.001 (allowed by the config) asked numpy for 16 GiB at the first
    frame (a traceback, or the machine's OOM killer). Now the growth is refused first, naming
    the settings, and the scans inserted before stay as they were."""
    vmap = VoxelMap(voxel_size=0.01, max_memory_gb=0.03)   # the fan needs ~41 MiB
    first = _fan(50, reach=0.3)
    vmap.insert(first, np.zeros(3))
    before = vmap.counts()
    assert before.free > 0
    with pytest.raises(MapMemoryError) as info:
        if two_step:
            vmap.apply_cells(vmap.scan_cells(_fan(), np.zeros(3)))
        else:
            vmap.insert(_fan(), np.zeros(3))
    message = str(info.value)
    assert "voxel size 0.01 m" in message and "map.voxel_size" in message and "map.max_memory_gb" in message
    assert "limit is 0.03 GiB" in message and vmap.memory_bytes() <= 0.03 * (1 << 30)
    if two_step:   # the scan's cells were refused before any reached the map
        assert vmap.counts() == before
    roomy = VoxelMap(voxel_size=0.01, max_memory_gb=1.0)
    roomy.insert(_fan(), np.zeros(3))   # the same scan within a larger limit
    assert roomy.counts().free > 10 * before.free


def test_the_memory_limit_comes_from_the_config_or_the_machine():
    from voxslam.mapping.voxelmap.map import default_memory_limit
    assert VoxelMap.from_config(MapConfig(max_memory_gb=2.0)).max_memory_bytes == 2 << 30
    auto = VoxelMap.from_config(MapConfig()).max_memory_bytes
    assert auto == default_memory_limit() and (auto is None or auto > 0)
    for bad in (-1.0, float("nan"), "lots"):
        with pytest.raises(InputError, match="max_memory_gb"):
            VoxelMap(voxel_size=0.05, max_memory_gb=bad)


def test_growth_during_a_scan_gives_the_same_map():
    rng = np.random.default_rng(7)
    origin = np.array([0.3, -0.2, 0.1])
    pts = origin + rng.normal(size=(3000, 3)) * 4.0
    small = VoxelMap(0.05)                 # starts with 64 blocks, grows many times mid-scan
    big = VoxelMap(0.05)
    big._store.reserve(200_000)            # never grows
    s1, s2 = small.insert(pts, origin), big.insert(pts, origin)
    assert s1 == s2
    a, b = small.cells(), big.cells()
    order_a, order_b = np.lexsort(a.keys.T), np.lexsort(b.keys.T)
    assert np.array_equal(a.keys[order_a], b.keys[order_b])
    assert np.array_equal(a.log_odds[order_a], b.log_odds[order_b])


# -------------------------------------------------------------------------- queries
def test_queries_states_probabilities_centres_and_counts():
    pts, origin = room_scan(80, 60)
    vmap = VoxelMap(0.1)
    vmap.insert(pts, origin, max_range=4.0)
    occ, free = vmap.occupied_centers(), vmap.free_centers()
    counts = vmap.counts()
    assert occ.dtype == np.float64 and occ.shape == (counts.occupied, 3) and free.shape == (counts.free, 3)
    assert len(vmap) == counts.known == counts.occupied + counts.free
    assert np.all(vmap.state(occ) == 1) and np.all(vmap.state(free) == 0)
    assert vmap.state(occ).dtype == np.int8
    far = np.array([[50.0, 50.0, 50.0]])
    assert vmap.state(far)[0] == -1 and np.isnan(vmap.probability(far)[0]) and np.isnan(vmap.log_odds(far)[0])
    assert np.all(vmap.probability(occ) > 0.5) and np.all(vmap.probability(free) < 0.5)
    # centres are cell centres: their keys map back to themselves
    assert np.allclose(vmap.centers(vmap.keys(occ)), occ)
    # every endpoint within range is in an occupied cell
    near = np.linalg.norm(pts - origin, axis=1) <= 4.0
    assert np.all(vmap.state(pts[near]) == 1)
    assert 0 < vmap.memory_bytes(used=True) <= vmap.memory_bytes() and vmap.n_blocks > 0


def test_cropped_centres_equal_filtered_full_set():
    pts, origin = room_scan(80, 60)
    vmap = VoxelMap(0.05)
    vmap.insert(pts, origin, max_range=4.0)
    lo, hi = origin - [1.0, 0.2, 0.7], origin + [0.6, 1.9, 0.4]
    for full, crop in ((vmap.occupied_centers(), vmap.occupied_centers(lo, hi)),
                       (vmap.free_centers(), vmap.free_centers(bbox_min=lo, bbox_max=hi))):
        inside = np.all((full >= lo) & (full <= hi), axis=1)
        assert 0 < len(crop) < len(full)
        assert {tuple(p) for p in np.round(full[inside], 6)} == {tuple(p) for p in np.round(crop, 6)}
    assert len(vmap.occupied_centers(bbox_min=origin + 100)) == 0


def test_slice_image_matches_state_queries():
    pts, origin = room_scan(80, 60)
    vmap = VoxelMap(0.1)
    vmap.insert(pts, origin, max_range=4.0)
    sl = vmap.slice(origin[2])
    assert sl.axes == ("x", "y") and sl.states.dtype == np.int8
    assert {0, 1} <= set(np.unique(sl.states).tolist())
    rows, cols = np.indices(sl.states.shape)
    xy = (np.stack([cols.ravel(), rows.ravel()], axis=1) + sl.lo + 0.5) * sl.voxel_size
    query = np.column_stack([xy, np.full(len(xy), sl.height)])
    assert np.array_equal(vmap.state(query), sl.states.ravel())
    left, right, bottom, top = sl.extent
    assert right - left == pytest.approx(sl.states.shape[1] * 0.1)
    side = vmap.slice(origin[0], axis="x")
    assert side.axes == ("y", "z") and side.states.size > 0
    assert vmap.slice(100.0).states.shape == (0, 0)


# --------------------------------------------------------------------------- export
def test_ply_and_pointcloud2_export(tmp_path):
    from voxslam.data.pointcloud2 import decode_pointcloud2

    pts, origin = room_scan(40, 30)
    vmap = VoxelMap(0.1)
    vmap.insert(pts, origin, max_range=4.0)
    occ = vmap.occupied_centers()
    path = vmap.to_ply(tmp_path / "map.ply")
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    assert f"element vertex {len(occ)}".encode() in header
    assert np.array_equal(np.frombuffer(body, dtype="<f8").reshape(-1, 3), occ)
    msg = vmap.to_pointcloud2(stamp=12.5, frame_id="map")
    assert msg.header.frame_id == "map" and msg.width == len(occ)
    decoded = decode_pointcloud2(msg)
    assert np.allclose(decoded.points, occ, atol=1e-6)


# ---------------------------------------------------------------------------- files
def test_save_load_round_trip_is_exact(tmp_path):
    pts, origin = room_scan(80, 60)
    vmap = VoxelMap(0.05, prob_hit=0.8, prob_miss=0.3, clamp_min=0.1, clamp_max=0.95, max_range=4.0)
    vmap.insert(pts, origin)
    vmap.insert(pts[::3] + 0.01, origin + 0.05)
    path = vmap.save(tmp_path / "map.vxm")
    loaded = VoxelMap.load(path)
    assert loaded.params() == vmap.params()
    a, b = vmap.cells(), loaded.cells()
    assert np.array_equal(a.keys, b.keys) and np.array_equal(a.states, b.states)
    assert np.array_equal(a.log_odds, b.log_odds)
    assert np.array_equal(vmap.occupied_centers(), loaded.occupied_centers())
    # both continue identically
    vmap.insert(pts[::2], origin - 0.03)
    loaded.insert(pts[::2], origin - 0.03)
    assert np.array_equal(vmap.cells().log_odds, loaded.cells().log_odds)
    # restore replaces an existing map in place
    other = VoxelMap(0.2)
    other.restore(path)
    assert other.voxel_size == 0.05 and other.counts() == VoxelMap.load(path).counts()


def _write_npz(path, **arrays):
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


def test_corrupt_or_wrong_version_files_fail_and_leave_the_map_untouched(tmp_path):
    pts, origin = room_scan(40, 30)
    good = VoxelMap(0.1)
    good.insert(pts, origin)
    path = good.save(tmp_path / "good.vxm")
    raw = path.read_bytes()
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    bad_files = {}
    bad_files["truncated"] = raw[: len(raw) // 2]
    bad_files["garbage"] = bytes(np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8))
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    bad_files["flipped"] = bytes(flipped)
    for name, content in bad_files.items():
        (tmp_path / f"{name}.vxm").write_bytes(content)
    _write_npz(tmp_path / "version.vxm", **{**arrays, "version": np.array(99)})
    _write_npz(tmp_path / "format.vxm", **{**arrays, "format": np.array("something.else")})
    _write_npz(tmp_path / "missing.vxm", **{k: v for k, v in arrays.items() if k != "log_odds"})
    _write_npz(tmp_path / "shape.vxm", **{**arrays, "log_odds": arrays["log_odds"][:, :100]})
    _write_npz(tmp_path / "values.vxm", **{**arrays, "log_odds": arrays["log_odds"] + np.float32(50)})
    _write_npz(tmp_path / "params.vxm", **{**arrays, "params": arrays["params"] * np.r_[-1.0, np.ones(7)]})
    _write_npz(tmp_path / "nan_flag.vxm", **{**arrays, "params": np.r_[arrays["params"][:7], np.nan]})
    _write_npz(tmp_path / "nan_range.vxm", **{**arrays, "params": np.r_[arrays["params"][:6], np.nan, 1.0]})
    np.save(tmp_path / "plain.npy", np.zeros(3))

    target = VoxelMap(0.07)
    target.insert(pts[::5], origin)
    before = target.cells()
    names = [*bad_files, "version", "format", "missing", "shape", "values", "params", "nan_flag", "nan_range"]
    for name in names:
        with pytest.raises(MapError):
            VoxelMap.load(tmp_path / f"{name}.vxm")
        with pytest.raises(MapError):
            target.restore(tmp_path / f"{name}.vxm")
    with pytest.raises(MapError, match="version 99"):
        VoxelMap.load(tmp_path / "version.vxm")
    with pytest.raises(MapError):
        target.restore(tmp_path / "plain.npy")
    with pytest.raises(MapError, match="no such"):
        target.restore(tmp_path / "absent.vxm")
    after = target.cells()
    assert target.voxel_size == 0.07
    assert np.array_equal(before.keys, after.keys) and np.array_equal(before.log_odds, after.log_odds)


# ------------------------------------------------------------------------- bad input
def test_bad_points_are_dropped_or_rejected():
    vmap = VoxelMap(0.1)
    origin = np.array([0.05, 0.05, 0.05])
    pts = np.array([[1.0, 0.0, 0.0], [np.nan, 1, 1], [np.inf, 0, 0], origin, [0.0, 1.0, 0.0]])
    stats = vmap.insert(pts, origin)
    assert (stats.points, stats.used, stats.dropped_nonfinite, stats.dropped_at_origin) == (5, 2, 2, 1)
    assert vmap.counts().occupied == 2
    # empty clouds are no-ops
    before = vmap.cells()
    for empty in (np.empty((0, 3)), [], np.full((3, 3), np.nan)):
        vmap.insert(empty, origin)
        vmap.insert_points(empty)
    assert np.array_equal(vmap.cells().log_odds, before.log_odds)
    # organized (H, W, 3) clouds are accepted
    assert vmap.insert(pts.reshape(1, 5, 3), origin).used == 2
    with pytest.raises(InputError, match="origin must be finite"):
        vmap.insert(pts, [0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="3 coordinates"):
        vmap.insert(pts, [0.0, 0.0])
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        vmap.insert(np.zeros((4, 2)), origin)
    with pytest.raises(InputError, match="max_range"):
        vmap.insert(pts, origin, max_range=-1.0)
    with pytest.raises(InputError, match="cannot be addressed"):
        vmap.insert(np.array([[1e9, 0.0, 0.0]]), origin)
    with pytest.raises(InputError, match="finite"):
        vmap.state(np.array([[np.nan, 0.0, 0.0]]))
    assert np.array_equal(vmap.cells().log_odds, VoxelMap.copy(vmap).cells().log_odds)


@pytest.mark.parametrize("kwargs", [dict(voxel_size=0.0), dict(voxel_size=-0.05), dict(voxel_size=float("nan")),
                                    dict(voxel_size="big"), dict(prob_hit=0.4), dict(prob_miss=0.6),
                                    dict(clamp_min=0.6), dict(clamp_max=0.3), dict(occupancy_threshold=1.0)])
def test_bad_parameters_raise(kwargs):
    with pytest.raises(InputError):
        VoxelMap(**kwargs)


def test_clear_and_copy():
    pts, origin = room_scan(40, 30)
    vmap = VoxelMap(0.1)
    vmap.insert(pts, origin)
    dup = vmap.copy()
    vmap.clear()
    assert len(vmap) == 0 and vmap.counts().occupied == 0 and len(vmap.occupied_centers()) == 0
    assert len(dup) > 0 and vmap.voxel_size == 0.1
    vmap.insert(pts, origin)
    assert vmap.counts() == dup.counts()


# ------------------------------------------------------------------ OctoMap agreement
def test_agreement_with_pyoctomap_on_a_fixed_scan():
    pyoctomap = pytest.importorskip("pyoctomap")
    pts, origin = room_scan(160, 120)
    for voxel in (0.05, 0.1):
        vmap = VoxelMap(voxel)
        vmap.insert(pts, origin, max_range=3.5)
        tree = pyoctomap.OcTree(voxel)
        set_octree_params(tree, vmap)
        tree.insertPointCloud(pts, origin.copy(), 3.5)
        result = classification_agreement(*map_cells(vmap), *octree_cells(tree))
        assert result.cells > 1000
        assert result.agreement >= 0.98, result.table("voxslam", "octomap")


def test_agreement_with_pyoctomap_on_a_real_7scenes_frame(sevenscenes_dir):
    pyoctomap = pytest.importorskip("pyoctomap")
    from PIL import Image

    depth = np.asarray(Image.open(sevenscenes_dir / "frame-000000.depth.png")).astype(np.float64) / 1000.0
    pose = np.loadtxt(sevenscenes_dir / "frame-000000.pose.txt")
    v, u = np.nonzero((depth > 0) & (depth < 65.0))
    z = depth[v, u]
    cam = np.stack([(u - 320.0) / 585.0 * z, (v - 240.0) / 585.0 * z, z], axis=1)[::2]
    pts = cam @ pose[:3, :3].T + pose[:3, 3]
    origin = pose[:3, 3].copy()
    vmap = VoxelMap(0.05)
    vmap.insert(pts, origin, max_range=3.0)
    tree = pyoctomap.OcTree(0.05)
    set_octree_params(tree, vmap)
    tree.insertPointCloud(pts, origin, 3.0)
    result = classification_agreement(*map_cells(vmap), *octree_cells(tree))
    assert result.agreement >= 0.98, result.table("voxslam", "octomap")


# ------------------------------------------------- two-step insertion (scan_cells + apply_cells)
def _store_arrays(vmap: VoxelMap):
    s = vmap._store
    nb = s.n_blocks
    return (nb, s.bkeys[:nb].copy(), s.values[: nb * 512].view(np.uint32).copy(), s.flags[: nb * 512].copy(),
            s.stamp[:nb].copy(), s.scan)


def _assert_same_maps(a: VoxelMap, b: VoxelMap):
    sa, sb = _store_arrays(a), _store_arrays(b)
    assert sa[0] == sb[0] and sa[5] == sb[5]
    for x, y in zip(sa[1:5], sb[1:5]):
        assert np.array_equal(x, y)  # block order, log-odds bits, flags (incl. scan bits), stamps
    ca, cb = map_cells(a), map_cells(b)
    assert np.array_equal(ca[0], cb[0]) and np.array_equal(ca[1], cb[1])
    assert np.array_equal(a.occupied_centers(), b.occupied_centers())


def _adversarial_scans():
    """Scans mixing a room scan with axis-aligned rays, exact corner / edge crossings, rays
    lying in cell planes, repeated and origin points, and points beyond max_range."""
    voxel = 0.25
    pts, origin = room_scan(60, 45, seed=3)
    special_origin = np.array([0.5, 0.5, 0.25])
    special = [special_origin + d for d in
               ([2.0, 0, 0], [-1.75, 0, 0], [0, 2.25, 0], [0, 0, -3.0], [2.0, 2.0, 2.0], [-1.0, 1.0, 0.0],
                [3.0, 2.0, 0.0], [1.0, -3.0, 2.0], [0.25, 0.25, 0.25], [0, 0, 0], [40.0, 1.0, -3.0],
                [1000.0, 0.0, 0.0])]
    lattice = np.array([[0.0, 0.0, 0.0]]) + np.array([[3.0, 3.0, 3.0], [-2.5, -2.5, 1.0], [4.0, 0.0, 0.0],
                                                       [0.0, -4.0, 0.0], [2.0, 2.0, 0.0]])
    scans = [(pts, origin), (np.asarray(special), special_origin), (pts[::3] + 0.01, origin + 0.02),
             (lattice, np.zeros(3)), (pts[::-2], origin), (np.asarray(special) * 0.5, special_origin * 0.5)]
    return voxel, scans


@pytest.mark.parametrize("max_range", [None, 2.0])
def test_scan_cells_then_apply_equals_insert_bit_for_bit(max_range):
    voxel, scans = _adversarial_scans()
    from voxslam.mapping.voxelmap.map import ScanScratch

    for scratch in (None, ScanScratch(slots=1)):  # also a scratch that must grow many times
        a, b = VoxelMap(voxel, max_range=max_range), VoxelMap(voxel, max_range=max_range)
        for _ in range(2):  # second pass: known cells, clamps, existing blocks
            for pts, origin in scans:
                expected = a.insert(pts, origin)
                assert b.apply_cells(b.scan_cells(pts, origin, scratch=scratch)) == expected
        _assert_same_maps(a, b)
    # cells computed ahead (several scans), applied afterwards in order
    a, b = VoxelMap(voxel, max_range=max_range), VoxelMap(voxel, max_range=max_range)
    pending = [b.scan_cells(pts, origin) for pts, origin in scans]
    assert _store_arrays(b)[0] == 0  # computing the cells does not touch the map
    for (pts, origin), cells in zip(scans, pending):
        assert b.apply_cells(cells) == a.insert(pts, origin)
    _assert_same_maps(a, b)


def test_scan_cells_of_a_huge_scan_falls_back_to_insert():
    rng = np.random.default_rng(7)
    origin = np.array([0.3, -0.2, 0.1])
    pts = origin + rng.normal(size=(500, 3)) * 40.0  # a box of more than 2**21 blocks
    a, b = VoxelMap(0.05), VoxelMap(0.05)
    cells = b.scan_cells(pts, origin)
    assert cells.fallback is not None
    assert b.apply_cells(cells) == a.insert(pts, origin)
    _assert_same_maps(a, b)
    with pytest.raises(InputError, match="cannot be addressed"):
        b.scan_cells(np.array([[1e9, 0.0, 0.0]]), origin)


def test_scan_cells_then_apply_equals_insert_on_real_7scenes_frames(sevenscenes_dir):
    import voxslam
    from voxslam.core.se3 import transform_points

    data = voxslam.open_dataset(sevenscenes_dir)
    a, b = VoxelMap(0.05, max_range=5.0), VoxelMap(0.05, max_range=5.0)
    for i in (0, 1, 150, 420):
        frame = data[i]
        pts = transform_points(frame.gt_pose, frame.points)
        assert b.apply_cells(b.scan_cells(pts, frame.gt_pose[:3, 3])) == a.insert(pts, frame.gt_pose[:3, 3])
    _assert_same_maps(a, b)


def test_a_query_far_outside_the_addressable_range_is_unknown():
    """Before: a point ~1e18 m away overflowed int64 in the lookup and read as a free cell."""
    m = VoxelMap(0.05)
    m.insert(np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), np.zeros(3))
    q = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1e18, 0.0, 0.0], [-1e19, 0.0, 0.0], [0.0, 3e5, 0.0]])
    assert m.state(q).tolist() == [1, 0, -1, -1, -1]
    assert np.isnan(m.log_odds(q)[2:]).all() and np.isnan(m.probability(q)[2:]).all()
