"""The 2D navigation grid (voxslam.mapping.navgrid): a synthetic room seen from a tilted
map frame, the map_server pair read back as map_server reads it, the grid in the results bag."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from voxslam.core import se3
from voxslam.data.bag import write_trajectory_bag
from voxslam.mapping.navgrid import (FREE, OCCUPIED, UNKNOWN, camera_up, navigation_grid, pgm_bytes, rasterize,
                                     write_map_server)
from voxslam.mapping.voxelmap import VoxelMap

# The room, in a world frame with z up (m): interior box, a box obstacle on the floor, and a
# shelf overhang at 1.7-1.8 m (above the default band's 1.5 m) along part of the x = -2 wall.
ROOM = (np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.4]))
OBSTACLE = (np.array([0.6, -0.3, 0.0]), np.array([1.0, 0.3, 0.5]))
SHELF = (np.array([-2.0, -1.5, 1.7]), np.array([-1.3, 0.0, 1.8]))
VOXEL = 0.05


def _camera(position, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """``world_T_camera`` of an optical frame (x right, y down, z forward) looking along
    ``yaw`` and pitched up by ``pitch`` (deg)."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    forward = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    return se3.make_pose(np.column_stack([right, np.cross(forward, right), forward]), position)


def _slabs(origin, dirs, box):
    lo, hi = box
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / dirs, (hi - origin) / dirs
    return np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)


def _scan(pose: np.ndarray, width: int = 100, height: int = 80, hfov_deg: float = 80.0) -> np.ndarray:
    """Ray-cast the room from a camera: (N, 3) world points of the first surface per pixel."""
    f = (width / 2) / math.tan(math.radians(hfov_deg / 2))
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    dirs = np.column_stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)]) @ pose[:3, :3].T
    origin = pose[:3, 3]
    t = _slabs(origin, dirs, ROOM)[1]  # leaving the room's inside
    for box in (OBSTACLE, SHELF):
        near, far = _slabs(origin, dirs, box)
        t = np.where((near <= far) & (near > 0) & (near < t), near, t)
    return origin + t[:, None] * dirs


@pytest.fixture(scope="module")
def room():
    """The room mapped in the frame of the first camera (as the localizer does): the map frame
    is pitched 30 deg down and turned 20 deg off the walls. Six views look down, four look up
    (the ceiling, the shelf's underside)."""
    views = [_camera([-0.3 + 0.2 * math.cos(math.radians(a)), 0.2 * math.sin(math.radians(a)), 1.2], a, -30.0)
             for a in (-70, -25, 20, 65, 110, 155)]
    views += [_camera([-0.3, 0.0, 1.2], a, 35.0) for a in (-160, 20)]
    views += [_camera([-1.65, y, 1.2], 180.0, 75.0) for y in (-1.1, -0.4)]  # under the shelf
    world_T_map = views[0]
    map_T_world = se3.inverse(world_T_map)
    vmap = VoxelMap(VOXEL, max_range=8.0)
    for pose in views:
        vmap.insert(se3.transform_points(map_T_world, _scan(pose)), origin=(map_T_world @ pose)[:3, 3])
    poses = map_T_world @ np.stack(views)
    return vmap, poses, world_T_map


def _values_at(grid, world_T_map, xy) -> np.ndarray:
    """Grid values at floor points ``xy`` ((K, 2) world m); -2 outside the grid."""
    pts = np.column_stack([xy, np.zeros(len(xy))])
    local = se3.transform_points(se3.inverse(world_T_map @ grid.map_T_grid), pts)
    ij = np.floor((local[:, :2] - grid.origin_xy) / grid.resolution).astype(int)
    inside = (ij >= 0).all(axis=1) & (ij[:, 0] < grid.width) & (ij[:, 1] < grid.height)
    out = np.full(len(xy), -2, dtype=int)
    out[inside] = grid.data[ij[inside, 1], ij[inside, 0]]
    return out


def _cell_centres_world(grid, world_T_map) -> np.ndarray:
    """(H, W, 3) world positions of the cells' centres on the floor."""
    j, i = np.mgrid[: grid.height, : grid.width]
    xy = grid.origin_xy + (np.stack([i, j], axis=-1) + 0.5) * grid.resolution
    local = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], axis=-1).reshape(-1, 3)
    return se3.transform_points(world_T_map @ grid.map_T_grid, local).reshape(grid.height, grid.width, 3)


def _grid_xy(lo, hi, step=0.05):
    x, y = np.meshgrid(np.arange(lo[0], hi[0] + 1e-9, step), np.arange(lo[1], hi[1] + 1e-9, step))
    return np.column_stack([x.ravel(), y.ravel()])


def test_up_and_floor_come_from_the_map_not_the_tilted_frame(room):
    vmap, poses, world_T_map = room
    true_up = world_T_map[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    guess = math.degrees(math.acos(np.clip(camera_up(poses) @ true_up, -1, 1)))
    assert guess > 5.0  # the cameras look down on average: their -y is no good as up
    grid = navigation_grid(vmap, poses)
    assert math.degrees(math.acos(np.clip(grid.up @ true_up, -1, 1))) < 0.5
    # the grid frame's z = 0 is the floor, and its x is the first camera's heading
    world_T_grid = world_T_map @ grid.map_T_grid
    assert abs(world_T_grid[2, 3]) < 0.01
    np.testing.assert_allclose(world_T_grid[:2, 0], [math.cos(math.radians(-70)), math.sin(math.radians(-70))],
                               atol=0.01)


def test_walls_and_obstacle_occupied_floor_free_outside_unknown(room):
    vmap, poses, world_T_map = room
    grid = navigation_grid(vmap, poses)
    assert grid.resolution == VOXEL and set(np.unique(grid.data)) == {UNKNOWN, FREE, OCCUPIED}
    # every wall is a line of occupied cells (within one cell of the wall plane)
    (x0, y0, _), (x1, y1, _) = ROOM
    walls = np.vstack([_grid_xy((x0, y0 + 0.1), (x0, y1 - 0.1)), _grid_xy((x1, y0 + 0.1), (x1, y1 - 0.1)),
                       _grid_xy((x0 + 0.1, y0), (x1 - 0.1, y0)), _grid_xy((x0 + 0.1, y1), (x1 - 0.1, y1))])
    normal_offsets = [np.array([dx, dy]) for dx in (-0.05, 0, 0.05) for dy in (-0.05, 0, 0.05)]
    near_wall = np.stack([_values_at(grid, world_T_map, walls + d) for d in normal_offsets])
    assert (near_wall == OCCUPIED).any(axis=0).mean() > 0.98
    # the obstacle's footprint is occupied
    inner = _grid_xy(OBSTACLE[0][:2] + 0.05, OBSTACLE[1][:2] - 0.05)
    assert (_values_at(grid, world_T_map, inner) == OCCUPIED).all()
    # the floor away from walls and obstacle is free (the ceiling at 2.4 m and the shelf at
    # 1.7 m are above the band); nothing there is occupied
    floor = _grid_xy(ROOM[0][:2] + 0.15, ROOM[1][:2] - 0.15)
    clear = ~np.all((floor > OBSTACLE[0][:2] - 0.15) & (floor < OBSTACLE[1][:2] + 0.15), axis=1)
    values = _values_at(grid, world_T_map, floor[clear])
    assert not (values == OCCUPIED).any() and (values == FREE).mean() > 0.97
    under_shelf = _grid_xy(SHELF[0][:2] + 0.15, SHELF[1][:2] - 0.15)
    assert (_values_at(grid, world_T_map, under_shelf) == FREE).all()
    # outside the room (the grid's corners: the room is turned against the grid) is unknown
    centres = _cell_centres_world(grid, world_T_map)[..., :2]
    outside = np.any((centres < ROOM[0][:2] - 0.1) | (centres > ROOM[1][:2] + 0.1), axis=-1)
    assert outside.sum() > 100 and (grid.data[outside] == UNKNOWN).all()


def test_height_band_is_configurable(room):
    vmap, poses, world_T_map = room
    under_shelf = _grid_xy(SHELF[0][:2] + 0.15, SHELF[1][:2] - 0.15)
    tall = navigation_grid(vmap, poses, max_height=1.75)  # a robot taller than the shelf's height
    assert (_values_at(tall, world_T_map, under_shelf) == OCCUPIED).mean() > 0.97
    low = navigation_grid(vmap, poses, min_height=0.6)  # the 0.5 m obstacle becomes drivable
    inner = _grid_xy(OBSTACLE[0][:2] + 0.05, OBSTACLE[1][:2] - 0.05)
    assert (_values_at(low, world_T_map, inner) == FREE).all()
    fine, coarse = navigation_grid(vmap, poses), navigation_grid(vmap, poses, resolution=0.1)
    assert coarse.resolution == 0.1 and abs(coarse.width - fine.width / 2) <= 1
    # before (probe): a band above every surface gave a grid without one obstacle, said nowhere
    from voxslam.core.errors import ConfigWarning
    with pytest.warns(ConfigWarning, match=r"no obstacle in the band nav_grid.min_height 9 .. max_height 10 m .* "
                                           r"highest occupied voxel is 2\.\d\d m above the floor: lower"):
        empty = navigation_grid(vmap, poses, min_height=9.0, max_height=10.0)
    assert not (empty.data == OCCUPIED).any()
    with warnings.catch_warnings():   # a band that meets the geometry: no warning
        warnings.simplefilter("error", ConfigWarning)
        assert (navigation_grid(vmap, poses, min_height=0.1, max_height=2.5).data == OCCUPIED).any()
    # an explicit up is used as given
    true_up = world_T_map[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(navigation_grid(vmap, poses, up=2 * true_up).up, true_up, atol=1e-12)


def _read_pgm(path):
    """(width, height, maxval, (H, W) uint8) of a binary PGM, header comments skipped."""
    raw = path.read_bytes()
    tokens, pos = [], 0
    while len(tokens) < 4:
        while raw[pos:pos + 1].isspace():
            pos += 1
        if raw[pos:pos + 1] == b"#":
            pos = raw.index(b"\n", pos) + 1
            continue
        end = pos
        while not raw[end:end + 1].isspace():
            end += 1
        tokens.append(raw[pos:end])
        pos = end
    assert tokens[0] == b"P5"
    width, height, maxval = (int(t) for t in tokens[1:])
    pixels = np.frombuffer(raw[pos + 1:], dtype=np.uint8)
    assert pixels.size == width * height
    return width, height, maxval, pixels.reshape(height, width)


def test_map_server_pair_reads_back_as_map_server_reads_it(room, tmp_path):
    vmap, poses, _ = room
    grid = navigation_grid(vmap, poses)
    pgm, meta = write_map_server(grid, tmp_path / "grid")
    assert (pgm.name, meta.name) == ("grid.pgm", "grid.yaml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.pgm", "grid.yaml"]  # no temporary left
    width, height, maxval, pixels = _read_pgm(pgm)
    assert (width, height, maxval) == (grid.width, grid.height, 255)
    assert set(np.unique(pixels)) == {0, 205, 254}
    info = yaml.safe_load(meta.read_text())
    assert info["image"] == "grid.pgm" and info["mode"] == "trinary" and info["negate"] == 0
    assert info["resolution"] == pytest.approx(grid.resolution)
    np.testing.assert_allclose(info["origin"], [*grid.origin_xy, 0.0], atol=1e-9)
    # map_server: occupancy = (255 - pixel) / 255 against the thresholds; the first image row
    # is the top of the map, the origin is the lower-left corner
    occ = (255.0 - pixels[::-1]) / 255.0
    loaded = np.where(occ > info["occupied_thresh"], OCCUPIED, np.where(occ < info["free_thresh"], FREE, UNKNOWN))
    np.testing.assert_array_equal(loaded, grid.data)
    assert pgm_bytes(grid).startswith(b"P5\n")


def test_grid_in_the_results_bag(room, tmp_path):
    vmap, poses, world_T_map = room
    grid = navigation_grid(vmap, poses).transformed(world_T_map)
    stamps = np.arange(len(poses)) * 0.1
    write_trajectory_bag(tmp_path / "bag", stamps, world_T_map @ poses, vmap.occupied_centers(), grid=grid)
    with AnyReader([tmp_path / "bag"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == "/voxslam/grid"]
        assert [c.msgtype for c in conns] == ["nav_msgs/msg/OccupancyGrid"]
        (conn, _, raw), = list(reader.messages(connections=conns))
        msg = reader.deserialize(raw, conn.msgtype)
    assert msg.header.frame_id == "map"
    assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(stamps[-1])
    assert (msg.info.width, msg.info.height) == (grid.width, grid.height)
    assert msg.info.resolution == pytest.approx(grid.resolution)
    np.testing.assert_array_equal(np.asarray(msg.data).reshape(grid.height, grid.width), grid.data)
    # the origin is cell (0, 0)'s corner in the world frame: on the floor (z = 0), level
    p, q = msg.info.origin.position, msg.info.origin.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], grid.origin[:3, 3], atol=1e-9)
    assert abs(p.z) < 0.01
    rotation = se3.quat_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    assert rotation[2, 2] > math.cos(math.radians(0.5))


def test_empty_map_gives_one_unknown_cell(tmp_path):
    grid = navigation_grid(VoxelMap(0.1))
    assert grid.data.shape == (1, 1) and grid.data[0, 0] == UNKNOWN
    write_map_server(grid, tmp_path / "grid")
    assert _read_pgm(tmp_path / "grid.pgm")[3].tolist() == [[205]]
    write_trajectory_bag(tmp_path / "bag", [0.0], np.eye(4)[None], np.empty((0, 3)), grid=grid)


def test_the_grid_built_chunk_by_chunk_is_the_grid_of_all_cells(room, monkeypatch):
    """navigation_grid takes the map's cells a chunk of blocks at a time (a fine map's free
    cells need not fit in memory twice): the same grid as rasterizing every cell at once."""
    vmap, poses, _ = room
    whole = navigation_grid(vmap, poses)
    cells = vmap.cells()
    data, origin = rasterize(cells.centers, cells.states, whole.map_T_grid, voxel_size=vmap.voxel_size,
                             resolution=whole.resolution, min_height=whole.min_height, max_height=whole.max_height)
    np.testing.assert_array_equal(whole.data, data)
    np.testing.assert_array_equal(whole.origin_xy, origin)
    chunks = list(vmap.iter_cells(blocks_per_chunk=3))
    assert len(chunks) > 9   # more chunks than the lists are kept before merging
    np.testing.assert_array_equal(np.concatenate([c.keys for c in chunks]), cells.keys)
    np.testing.assert_array_equal(np.concatenate([c.states for c in chunks]), cells.states)
    original = VoxelMap.iter_cells
    monkeypatch.setattr(VoxelMap, "iter_cells", lambda self, blocks_per_chunk=3: original(self, blocks_per_chunk))
    chunked = navigation_grid(vmap, poses)
    np.testing.assert_array_equal(chunked.data, whole.data)
    np.testing.assert_array_equal(chunked.origin_xy, whole.origin_xy)
