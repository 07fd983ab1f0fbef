"""Propagating an optimised pose graph to every frame, and rebuilding the map.

Every frame ``f`` is attached to the latest keyframe ``k`` at or before it; its pose
relative to that keyframe comes from the odometry: ``corrected_k @ inv(odometry_k) @
odometry_f``; between two keyframes the two keyframes' corrections are blended by the share
of the path covered, so the corrected trajectory has no step at a keyframe.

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
                          node_poses_after: np.ndarray, node_frames: np.ndarray | None = None) -> np.ndarray:
    """Corrected poses of every frame from the corrections of their keyframes.

    Args:
        frame_poses: (F, 4, 4) odometry ``world_T_sensor`` per frame.
        frame_nodes: (F,) the keyframe (node id) each frame is attached to.
        node_poses_before: (N, 4, 4) keyframe poses the frames were measured against
            (the odometry poses of the keyframes).
        node_poses_after: (N, 4, 4) optimised keyframe poses.
        node_frames: (N,) the frame (position in ``frame_poses``) of each keyframe,
            increasing. With it, a frame between keyframes ``k`` and ``k + 1`` blends the
            two corrections: its pose under ``k``'s correction and under ``k + 1``'s,
            interpolated (position linearly, rotation along the geodesic) by the share of
            the odometry's path from ``k`` to ``k + 1`` it has covered (its share of the
            frames when the path has no length). Each keyframe keeps its own correction and
            the trajectory has no step at a keyframe (with the frame's own keyframe's
            correction alone, the difference of two consecutive corrections, centimetres
            after a loop, is one frame's step). Without it each frame takes its keyframe's
            correction (``corrected_f = corrected_k @ inv(odometry_k) @ odometry_f``).
    Returns:
        (F, 4, 4) corrected poses.
    """
    frame_poses = np.asarray(frame_poses, dtype=np.float64)
    nodes = np.asarray(frame_nodes, dtype=np.int64)
    before = np.asarray(node_poses_before, dtype=np.float64)
    after = np.asarray(node_poses_after, dtype=np.float64)
    corrections = np.einsum("nij,njk->nik", after, np.array([se3.inverse(p) for p in before]))
    own = np.einsum("fij,fjk->fik", corrections[nodes], frame_poses)
    if node_frames is None or len(corrections) < 2:
        return own
    starts = np.asarray(node_frames, dtype=np.int64)
    share = _path_share(frame_poses[:, :3, 3], nodes, starts)
    blend = share > 0.0
    if not blend.any():
        return own
    idx = np.flatnonzero(blend)
    nxt = np.einsum("fij,fjk->fik", corrections[nodes[idx] + 1], frame_poses[idx])
    out = own.copy()
    for i, f in enumerate(idx):
        a, b, w = own[f], nxt[i], share[f]
        rot = a[:3, :3] @ se3.rotvec_to_matrix(w * se3.matrix_to_rotvec(a[:3, :3].T @ b[:3, :3]))
        out[f] = se3.make_pose(se3.orthonormalize(rot), (1.0 - w) * a[:3, 3] + w * b[:3, 3])
    return out


def _path_share(positions: np.ndarray, nodes: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """(F,) how far each frame has come from its keyframe towards the next one: its share of
    the odometry's path length between them, in [0, 1) (0 at a keyframe, before the first
    and after the last; the share of frames when the path has no length)."""
    n = len(positions)
    arc = np.cumsum(np.r_[0.0, np.linalg.norm(np.diff(positions, axis=0), axis=1)])
    frame = np.arange(n)
    has_next = nodes < len(starts) - 1
    a = starts[nodes]
    b = np.where(has_next, starts[np.minimum(nodes + 1, len(starts) - 1)], n)
    inside = has_next & (frame > a) & (frame < b)
    share = np.zeros(n)
    if inside.any():
        a, b, f = a[inside], b[inside], frame[inside]
        length = arc[b] - arc[a]
        share[inside] = np.where(length > 1e-9, (arc[f] - arc[a]) / np.maximum(length, 1e-300), (f - a) / (b - a))
    return np.clip(share, 0.0, 1.0)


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
