"""build_map: integrating frames with their poses into a VoxelMap."""

from __future__ import annotations

import numpy as np
import pytest

from voxslam.core.config import MapConfig
from voxslam.core.errors import DatasetError, InputError
from voxslam.core.frame import Frame
from voxslam.mapping import build_map, integrate_frame, sweep_voxel_sizes, world_scans
from voxslam.core.se3 import make_pose, rotvec_to_matrix, transform_points
from voxslam.core.trajectory import Trajectory
from voxslam.mapping.voxelmap import VoxelMap


def make_frames(n: int = 6, seed: int = 0) -> list[Frame]:
    """Frames of a wall 2 m in front of a camera that moves sideways and turns a little."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        pose = make_pose(rotvec_to_matrix(np.array([0.0, 0.05 * i, 0.0])), np.array([0.1 * i, 0.0, 0.0]))
        wall_world = np.column_stack([rng.uniform(-1.5, 1.5, 800), rng.uniform(-1, 1, 800), np.full(800, 2.0)])
        wall_world[:, 0] += 0.1 * i
        points = transform_points(np.linalg.inv(pose), wall_world)
        frames.append(Frame(index=i, stamp=i / 10, points=points, gt_pose=pose))
    return frames


def cells_of(vmap: VoxelMap):
    c = vmap.cells()
    order = np.lexsort(c.keys.T)
    return c.keys[order], c.log_odds[order]


def test_build_map_equals_inserting_each_frame_by_hand():
    frames = make_frames()
    cfg = MapConfig(voxel_size=0.1)
    vmap = build_map(frames, map_config=cfg, max_range=3.0)
    manual = VoxelMap.from_config(cfg, max_range=3.0)
    for f in frames:
        manual.insert(transform_points(f.gt_pose, f.points), f.gt_pose[:3, 3])
    for a, b in zip(cells_of(vmap), cells_of(manual)):
        assert np.array_equal(a, b)
    # the wall is mapped where it is in the world
    occ = vmap.occupied_centers()
    assert np.all(np.abs(occ[:, 2] - 2.0) < 0.1)
    assert vmap.max_range == 3.0


def test_explicit_poses_override_ground_truth():
    frames = make_frames()
    poses = np.array([f.gt_pose for f in frames])
    shifted = poses.copy()
    shifted[:, 2, 3] += 0.5                          # every pose 0.5 m further forward
    traj = Trajectory(np.array([f.stamp for f in frames]), shifted)
    cfg = MapConfig(voxel_size=0.1)
    a = build_map(frames, traj, cfg)
    b = build_map(frames, shifted, cfg)
    for x, y in zip(cells_of(a), cells_of(b)):
        assert np.array_equal(x, y)
    assert np.all(np.abs(a.occupied_centers()[:, 2] - 2.5) < 0.1)
    # frames without ground truth work when poses are given
    bare = [Frame(index=f.index, stamp=f.stamp, points=f.points) for f in frames]
    assert build_map(bare, poses, cfg).counts() == build_map(frames, None, cfg).counts()


def test_stride_and_max_frames_select_frames():
    frames = make_frames(7)
    cfg = MapConfig(voxel_size=0.1)
    strided = build_map(frames, map_config=cfg, stride=3)           # frames 0, 3, 6
    expected = build_map([frames[0], frames[3], frames[6]], map_config=cfg)
    assert cells_of(strided)[0].tolist() == cells_of(expected)[0].tolist()
    seen = []
    limited = build_map(frames, map_config=cfg, stride=2, max_frames=2,  # frames 0, 2
                        callback=lambda f, pose, stats: seen.append((f.index, pose[0, 3], stats.used)))
    assert seen == [(0, 0.0, 800), (2, 0.2, 800)]
    assert limited.counts() == build_map([frames[0], frames[2]], map_config=cfg).counts()
    assert len(build_map(frames, map_config=cfg, max_frames=0)) == 0
    # integrating into an existing map accumulates
    vmap = build_map(frames[:3], map_config=cfg)
    build_map(frames[3:], voxel_map=vmap)
    assert vmap.counts() == build_map(frames, map_config=cfg).counts()


def test_errors_name_the_problem():
    frames = make_frames(3)
    bare = [Frame(index=i, stamp=0.0, points=f.points) for i, f in enumerate(frames)]
    with pytest.raises(DatasetError, match="frame 0 has no ground-truth pose"):
        build_map(bare)
    with pytest.raises(InputError, match="2 poses for 3 frames"):
        build_map(frames, np.array([np.eye(4)] * 2))
    bad = np.array([np.eye(4)] * 3)
    bad[1, 0, 3] = np.nan
    with pytest.raises(InputError, match="not finite"):
        build_map(frames, bad)
    with pytest.raises(InputError, match="stride"):
        build_map(frames, stride=0)
    with pytest.raises(InputError, match="4x4"):
        integrate_frame(VoxelMap(), frames[0], np.eye(3))


def test_world_scans_and_voxel_size_sweep():
    frames = make_frames(4)
    scans = world_scans(frames, stride=2)
    assert len(scans) == 2 and np.allclose(scans[1][1], frames[2].gt_pose[:3, 3])
    rows = sweep_voxel_sizes(scans, [0.05, 0.1, 0.2], MapConfig(), max_range=4.0)
    assert [r.voxel_size for r in rows] == [0.05, 0.1, 0.2]
    # finer voxels: more cells and more memory
    assert rows[0].occupied > rows[1].occupied > rows[2].occupied
    assert rows[0].free > rows[1].free > rows[2].free
    assert rows[0].memory_bytes >= rows[2].memory_bytes and rows[0].used_bytes > rows[2].used_bytes
    assert rows[1].voxel_map.counts().occupied == rows[1].occupied


def test_build_map_from_real_7scenes_frames(sevenscenes_dir):
    import voxslam

    data = voxslam.open_dataset(sevenscenes_dir, stride=50, limit=3)
    vmap = build_map(data, map_config=MapConfig(voxel_size=0.05), max_range=4.0)
    counts = vmap.counts()
    assert counts.occupied > 1000 and counts.free > 2 * counts.occupied
    # the surface seen in each frame lies in occupied cells
    frame = data[0]
    pts = transform_points(frame.gt_pose, frame.points)
    near = np.linalg.norm(pts - frame.gt_pose[:3, 3], axis=1) < 4.0
    assert np.mean(vmap.state(pts[near]) == 1) > 0.9
