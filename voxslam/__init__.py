"""voxslam — localization and probabilistic voxel mapping from RGB-D point clouds.

Quick start::

    import voxslam
    data = voxslam.default_dataset()          # built-in simulated sequence
    frame = next(iter(data))                  # a Frame: points (N,3) in the camera frame
    cfg = voxslam.load_config("thesis")       # the thesis's values exactly
"""

from .config import Config, load_config
from .datasets import default_dataset, open_dataset
from .errors import VoxslamError
from .frame import Frame
from .trajectory import Trajectory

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
