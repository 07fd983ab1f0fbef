"""The improved default odometry (beyond the thesis): robust point-to-plane ICP against a
local voxel map of keyframes.

- :mod:`.localizer` — :class:`LocalMapOdometry`, the per-frame algorithm.
- :mod:`.local_map` — the local map (one averaged point, variance and normal per cell) and
  the point-to-plane normal equations (numba).
- :mod:`.motion` — the constant-velocity prior.
- :mod:`.photometric` — colour alignment along the axes geometry leaves unconstrained.
"""

from .localizer import (
    BRANCHES,
    STAGES,
    LocalMapOdometry,
    MapRegistration,
    register_to_map,
)

__all__ = ["BRANCHES", "STAGES", "LocalMapOdometry", "MapRegistration", "register_to_map"]
