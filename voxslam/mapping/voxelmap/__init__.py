"""Sparse probabilistic voxel map with ray casting (thesis 4.1.4, the Bonxai role).

``from voxslam.mapping.voxelmap import VoxelMap`` is the entry point; see :mod:`.map` for the
geometry and update rules, :mod:`.io` for the file format, :mod:`.compare` for comparing
against another map (e.g. an OctoMap tree) cell by cell.
"""

from .map import InsertStats, MapCells, MapCounts, MapSlice, VoxelMap, logit, slice_from_cells
from .view import MapView

__all__ = ["VoxelMap", "MapView", "InsertStats", "MapCounts", "MapCells", "MapSlice", "logit", "slice_from_cells"]
