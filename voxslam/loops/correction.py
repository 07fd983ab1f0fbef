"""Propagating an optimised pose graph to every frame, and rebuilding the map.

Every frame ``f`` is attached to the latest keyframe ``k`` at or before it; its pose
relative to that keyframe comes from the odometry and is kept:
``corrected_f = corrected_k @ inv(odometry_k) @ odometry_f``.

The map is rebuilt by inserting the same clouds the odometry inserted (its map updates),
each re-expressed in its sensor frame and placed at its frame's corrected pose, with the
corrected sensor position as the ray origin. With unchanged poses this reproduces the
odometry's map exactly, so before/after map metrics compare poses, not content.
"""

from __future__ import annotations

import numpy as np

from ..core import se3
from ..mapping.voxelmap import VoxelMap

__all__ = ["propagate_corrections", "rebuild_map"]


def propagate_corrections(frame_poses: np.ndarray, frame_nodes: np.ndarray, node_poses_before: np.ndarray,
                          node_poses_after: np.ndarray) -> np.ndarray:
    """Corrected poses of every frame from the corrections of their keyframes.

    Args:
        frame_poses: (F, 4, 4) odometry ``world_T_sensor`` per frame.
        frame_nodes: (F,) the keyframe (node id) each frame is attached to.
        node_poses_before: (N, 4, 4) keyframe poses the frames were measured against
            (the odometry poses of the keyframes).
        node_poses_after: (N, 4, 4) optimised keyframe poses.
    Returns:
        (F, 4, 4) corrected poses.
    """
    frame_poses = np.asarray(frame_poses, dtype=np.float64)
    nodes = np.asarray(frame_nodes, dtype=np.int64)
    before = np.asarray(node_poses_before, dtype=np.float64)
    after = np.asarray(node_poses_after, dtype=np.float64)
    corrections = np.einsum("nij,njk->nik", after, np.array([se3.inverse(p) for p in before]))
    return np.einsum("fij,fjk->fik", corrections[nodes], frame_poses)


def rebuild_map(updates: list[tuple[int, np.ndarray]], poses: np.ndarray, map_config,
                max_range: float | None = None):
    """A new :class:`~voxslam.mapping.voxelmap.VoxelMap` from sensor-frame clouds at new poses.

    Args:
        updates: ``(position, sensor_points)`` per map update, in insertion order:
            the frame's position in the run and its (N, 3) points in its sensor frame (m).
        poses: (F, 4, 4) ``world_T_sensor`` per position (the corrected trajectory).
        map_config: the ``map`` config section.
        max_range: the rays' cut (m): the config's ``sensor.max_range`` (see
            :meth:`~voxslam.mapping.voxelmap.VoxelMap.from_config`).
    """
    vmap = VoxelMap.from_config(map_config, max_range)
    for pos, pts in updates:
        pose = poses[pos]
        vmap.insert(se3.transform_points(pose, np.asarray(pts, dtype=np.float64)), pose[:3, 3].copy())
    return vmap
