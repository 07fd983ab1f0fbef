"""The map (thesis 4.1.4, the Bonxai role).

- :mod:`.voxelmap` — :class:`VoxelMap`, the sparse probabilistic voxel map with ray casting.
- :mod:`.known_poses` — maps built from given poses (e.g. the ground-truth reference map).
"""

from .known_poses import SweepRow, build_map, frame_pose, integrate_frame, sweep_voxel_sizes, world_scans
from .voxelmap import VoxelMap

__all__ = ["SweepRow", "VoxelMap", "build_map", "frame_pose", "integrate_frame", "sweep_voxel_sizes", "world_scans"]
