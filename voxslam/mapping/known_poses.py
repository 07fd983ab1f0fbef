"""Mapping from known poses: integrate a sequence of frames into a :class:`VoxelMap`.

With the ground-truth poses this builds the thesis's "original map", the reference the
localizer's map is compared against. Each frame's points (sensor frame) are moved into
the world by their ``world_T_sensor`` pose and inserted with ray casting from the pose's
origin (the sensor position), under the map's ``max_range`` (the config's ``sensor.max_range``) /
``ray_casting`` settings.

Example::

    from voxslam.mapping import build_map
    vmap = build_map(voxslam.default_dataset(limit=100), map_config=cfg.map, max_range=cfg.sensor.max_range,
                     stride=5)
    centres = vmap.occupied_centers()
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..core.config import MapConfig
from ..core.errors import DatasetError, InputError
from ..core.frame import Frame
from ..core.progress import ProgressBar
from ..core.se3 import transform_points
from .voxelmap import InsertStats, VoxelMap

__all__ = ["build_map", "integrate_frame", "frame_pose", "world_scan", "world_scans", "sweep_voxel_sizes", "SweepRow"]


def _check_pose(pose, where: str) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise InputError(f"{where}: pose must be a 4x4 world_T_sensor matrix, got shape {pose.shape}")
    if not np.isfinite(pose).all():
        raise InputError(f"{where}: pose is not finite; drop this frame or fix its pose")
    return pose


def frame_pose(frame: Frame, poses=None, position: int | None = None) -> np.ndarray:
    """The pose used for ``frame``: ``poses[position]`` when poses are given, else its
    ``gt_pose`` (raises :class:`DatasetError` when it has none)."""
    if poses is None:
        if frame.gt_pose is None:
            raise DatasetError(f"frame {frame.index} has no ground-truth pose; pass poses=... (a Trajectory "
                               "or (N, 4, 4) array aligned with the frames) to build_map")
        return _check_pose(frame.gt_pose, f"frame {frame.index}")
    return _check_pose(poses[position], f"frame {frame.index} (pose #{position})")


def world_scan(frame: Frame, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``frame`` seen from ``pose`` (4x4 ``world_T_sensor``, already checked) as a world-frame
    scan: ``(points (N, 3), sensor origin (3,))``, both in metres."""
    return transform_points(pose, frame.points), pose[:3, 3]


def integrate_frame(vmap: VoxelMap, frame: Frame, pose: np.ndarray, max_range: float | None = None) -> InsertStats:
    """Insert one frame seen from ``pose`` (4x4 ``world_T_sensor``) into ``vmap``."""
    pose = _check_pose(pose, f"frame {frame.index}")
    return vmap.insert(*world_scan(frame, pose), max_range=max_range)


def _pose_array(poses):
    if poses is None:
        return None
    arr = getattr(poses, "poses", poses)  # a Trajectory or an array
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"poses must be a Trajectory or an (N, 4, 4) array, got shape {arr.shape}")
    return arr


def build_map(frames: Iterable[Frame], poses=None, map_config: MapConfig | None = None, *,
              max_range: float | None = None, stride: int = 1,
              max_frames: int | None = None, voxel_map: VoxelMap | None = None, progress: bool = False,
              callback=None) -> VoxelMap:
    """Integrate a sequence of frames into a voxel map.

    Args:
        frames: any iterable of :class:`~voxslam.core.frame.Frame` (a dataset, a list).
        poses: ``None`` to use each frame's ``gt_pose``; or a
            :class:`~voxslam.core.trajectory.Trajectory` / (N, 4, 4) array of ``world_T_sensor``
            poses, the k-th pose belonging to the k-th frame of ``frames``.
        map_config: settings of a new map (default ``MapConfig()``); ignored with ``voxel_map``.
        max_range: ray cut of a new map (m; the config's ``sensor.max_range``, 0 = unlimited;
            default :data:`voxslam.core.config.SENSOR_MAX_RANGE`); ignored with ``voxel_map``.
        stride: integrate every ``stride``-th frame (positions 0, stride, 2*stride, ...).
        max_frames: integrate at most this many frames.
        voxel_map: integrate into this existing map instead of a new one.
        progress: show a tqdm progress bar.
        callback: called as ``callback(frame, pose, stats)`` after each inserted frame
            (``stats`` = :class:`~voxslam.mapping.voxelmap.InsertStats`), e.g. to collect the
            camera path or keep a few frames without reading the sequence twice.

    Returns:
        The map. Raises :class:`DatasetError` when a frame has no pose to use and
        :class:`InputError` for a bad stride, a non-finite pose or too few poses.
    """
    if int(stride) != stride or stride < 1:
        raise InputError(f"stride must be an integer >= 1, got {stride!r}")
    if max_frames is not None and (int(max_frames) != max_frames or max_frames < 0):
        raise InputError(f"max_frames must be an integer >= 0 or None, got {max_frames!r}")
    vmap = voxel_map if voxel_map is not None else VoxelMap.from_config(map_config or MapConfig(), max_range)
    pose_arr = _pose_array(poses)
    try:
        total = len(frames)  # type: ignore[arg-type]
    except TypeError:
        total = None
    if pose_arr is not None and total is not None and len(pose_arr) < total:
        raise InputError(f"{len(pose_arr)} poses for {total} frames; give one pose per frame")
    bar = None
    if progress:
        n_expected = None if total is None else -(-total // stride)
        if max_frames is not None and n_expected is not None:
            n_expected = min(n_expected, max_frames)
        bar = ProgressBar(n_expected, "mapping", "frame")
    done = 0
    try:
        for position, frame in enumerate(frames):
            if max_frames is not None and done >= max_frames:
                break
            if position % stride:
                continue
            if pose_arr is not None and position >= len(pose_arr):
                raise InputError(f"only {len(pose_arr)} poses for more frames; give one pose per frame")
            pose = frame_pose(frame, pose_arr, position)
            stats = integrate_frame(vmap, frame, pose)
            if callback is not None:
                callback(frame, pose, stats)
            done += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return vmap


@dataclass(frozen=True)
class SweepRow:
    """One map of :func:`sweep_voxel_sizes`: voxel size (m), cell counts, memory (bytes,
    allocated and in use, see :meth:`VoxelMap.memory_bytes`), total insertion time (s) and
    the map itself."""

    voxel_size: float
    occupied: int
    free: int
    memory_bytes: int
    used_bytes: int
    insert_seconds: float
    voxel_map: VoxelMap


def world_scans(frames, poses=None, *, stride: int = 1, max_frames: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The frames as world-frame scans ``(points (N, 3), origin (3,))``, same selection
    rules as :func:`build_map` (decode once, insert into many maps)."""
    scans: list[tuple[np.ndarray, np.ndarray]] = []
    collector = _ScanCollector(scans)
    build_map(frames, poses, stride=stride, max_frames=max_frames, voxel_map=collector)  # type: ignore[arg-type]
    return scans


class _ScanCollector:
    """Stands in for a map in :func:`build_map` and keeps the scans instead."""

    def __init__(self, scans: list):
        self.scans = scans

    def insert(self, points, origin, max_range=None):
        self.scans.append((np.asarray(points, dtype=np.float64), np.asarray(origin, dtype=np.float64)))
        return InsertStats(points=len(points), used=len(points))


def sweep_voxel_sizes(scans, voxel_sizes, map_config: MapConfig | None = None,
                      max_range: float | None = None) -> list[SweepRow]:
    """Build one map per voxel size from the same world scans (see :func:`world_scans`)
    and report cell counts, memory and insertion time (rays cut at ``max_range``, as in
    :func:`build_map`)."""
    base = map_config or MapConfig()
    rows = []
    for voxel in voxel_sizes:
        vmap = VoxelMap.from_config(dataclasses.replace(base, voxel_size=float(voxel)), max_range)
        started = time.perf_counter()
        for points, origin in scans:
            vmap.insert(points, origin)
        elapsed = time.perf_counter() - started
        counts = vmap.counts()
        rows.append(SweepRow(float(voxel), counts.occupied, counts.free, vmap.memory_bytes(),
                             vmap.memory_bytes(used=True), elapsed, vmap))
    return rows
