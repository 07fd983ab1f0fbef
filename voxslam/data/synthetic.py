"""A few synthetic RGB-D frames with no file behind them: a pinhole camera inside a textured box room.

:func:`box_room_frames` ray-casts the room analytically (no renderer, no scene to build), so
the frames cost a few milliseconds: enough for :func:`voxslam.pipeline.warm_up` to run every
compiled kernel of a run once before the run is timed. The frames are organized as a depth
camera's (``pixels``, ``image_shape``), coloured, with ground-truth poses.
"""

from __future__ import annotations

import numpy as np

from ..core.frame import Frame

__all__ = ["box_room_frames", "ROOM_SIZE"]

#: the room's inside, ``(x, y, z)`` extent from the origin (m)
ROOM_SIZE = (4.0, 3.0, 2.5)
_TILE = 0.25          # checker tile on every wall (m)
_STEP = 0.03          # the camera moves this far (m) ...
_TURN_DEG = 1.5       # ... and turns this much (deg) between frames: a new keyframe by the third


def _camera(i: int) -> np.ndarray:
    """``world_T_camera`` of frame ``i``: at (1, 1.5, 1.2) m looking along +x (optical frame:
    z forward, x right, y down), stepping along +x and turning left about the vertical."""
    yaw = np.radians(_TURN_DEG * i)
    c, s = np.cos(yaw), np.sin(yaw)
    forward, right, down = np.array([c, s, 0.0]), np.array([s, -c, 0.0]), np.array([0.0, 0.0, -1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([right, down, forward])
    pose[:3, 3] = (1.0 + _STEP * i, 1.5, 1.2)
    return pose


def box_room_frames(n: int = 5, width: int = 80, height: int = 60, focal: float = 70.0) -> list[Frame]:
    """``n`` frames (``width`` x ``height`` pixels, focal length ``focal`` px) of a camera
    inside the box room :data:`ROOM_SIZE`, every wall a grey checker of 0.25 m tiles; frame
    ``i`` at ``i / 30`` s. Points in the camera frame (m), colours RGB in [0, 1]."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - (width - 1) / 2) / focal, (v - (height - 1) / 2) / focal, np.ones_like(u)], -1).reshape(-1, 3)
    hi = np.array(ROOM_SIZE)
    frames = []
    for i in range(int(n)):
        pose = _camera(i)
        origin, direction = pose[:3, 3], rays @ pose[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(direction > 0, (hi - origin) / direction, -origin / direction)
        depth = np.min(np.where(direction != 0, bound, np.inf), axis=1)   # the first wall along the ray
        world = origin + direction * depth[:, None]
        tile = np.floor(world / _TILE).sum(axis=1) % 2
        grey = np.where(tile > 0, 0.3, 0.8)[:, None] * np.array([1.0, 0.95, 0.9])
        frames.append(Frame(i, i / 30.0, rays * depth[:, None], colors=grey, gt_pose=pose,
                            pixels=np.arange(width * height, dtype=np.int64), image_shape=(height, width)))
    return frames
