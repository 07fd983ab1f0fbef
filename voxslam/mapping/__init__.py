"""The map (thesis 4.1.4, the Bonxai role).

- :mod:`.voxelmap` — :class:`VoxelMap`, the sparse probabilistic voxel map with ray casting.
- :mod:`.known_poses` — maps built from given poses (e.g. the ground-truth reference map).
- :mod:`.navgrid` — the 2D occupancy grid for a ground robot projected from a voxel map, and
  its ``map_server`` files.
"""

from .known_poses import SweepRow, build_map, frame_pose, integrate_frame, sweep_voxel_sizes, world_scans
from .navgrid import OccupancyGrid2D, navigation_grid
from .voxelmap import VoxelMap

__all__ = ["OccupancyGrid2D", "SweepRow", "VoxelMap", "build_map", "frame_pose", "integrate_frame", "navigation_grid",
           "sweep_voxel_sizes", "world_scans"]
