"""voxslam — localization and probabilistic voxel mapping from RGB-D point clouds.

Quick start::

    import voxslam
    data = voxslam.default_dataset()          # built-in simulated sequence
    frame = next(iter(data))                  # a Frame: points (N,3) in the camera frame
    cfg = voxslam.load_config("thesis")       # the thesis's values exactly
"""

import time as _time

#: ``time.perf_counter()`` when the package began importing: the command line reports its
#: start-up time (imports, Python to the first line of the command) from it
IMPORT_STARTED = _time.perf_counter()

from .core.config import Config, load_config  # noqa: E402 (after the clock starts)
from .core.errors import VoxslamError  # noqa: E402
from .core.frame import Frame  # noqa: E402
from .core.trajectory import Trajectory  # noqa: E402
from .data import default_dataset, open_dataset  # noqa: E402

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
