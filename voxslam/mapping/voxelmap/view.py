"""A read-only view of a :class:`~voxslam.mapping.voxelmap.VoxelMap`: what the pipeline hands a
localizer that registers against the map (queries only; the pipeline alone inserts)."""

from __future__ import annotations

import numpy as np

__all__ = ["MapView"]


class MapView:
    """Queries of ``voxel_map`` without its writers (``insert``, ``clear``, ``restore``...).

    The view follows the map: what the owner inserts is visible at the next query.

    Args:
        voxel_map: the :class:`~voxslam.mapping.voxelmap.VoxelMap` to expose.
    """

    __slots__ = ("_map",)

    def __init__(self, voxel_map) -> None:
        self._map = voxel_map

    @property
    def voxel_size(self) -> float:
        """Cell edge length (m)."""
        return self._map.voxel_size

    def occupied_centers(self, bbox_min=None, bbox_max=None) -> np.ndarray:
        """(M, 3) float64 centres (m, world frame) of occupied cells, optionally in a box."""
        return self._map.occupied_centers(bbox_min=bbox_min, bbox_max=bbox_max)

    def state(self, points) -> np.ndarray:
        """int8 per (N, 3) world point (m): 1 occupied, 0 free, -1 unknown."""
        return self._map.state(points)

    def __len__(self) -> int:
        return len(self._map)
