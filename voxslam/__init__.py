"""voxslam — localization and probabilistic voxel mapping from RGB-D point clouds.

Quick start::

    import voxslam
    data = voxslam.default_dataset()          # built-in simulated sequence
    frame = next(iter(data))                  # a Frame: points (N,3) in the camera frame
    cfg = voxslam.load_config("thesis")       # the thesis's values exactly
"""

from .core.config import Config, load_config
from .core.errors import VoxslamError
from .core.frame import Frame
from .core.trajectory import Trajectory
from .data import default_dataset, open_dataset

__version__ = "0.1.0"

__all__ = [
    "Config",
    "Frame",
    "Trajectory",
    "VoxslamError",
    "default_dataset",
    "load_config",
    "open_dataset",
    "__version__",
]
