"""voxslam — localization and probabilistic voxel mapping from RGB-D point clouds.

Quick start::

    import voxslam
    data = voxslam.default_dataset()          # built-in simulated sequence
    frame = next(iter(data))                  # a Frame: points (N,3) in the camera frame
    cfg = voxslam.load_config("thesis")       # the thesis's values exactly
"""

import os as _os
import time as _time

#: ``time.perf_counter()`` when the package began importing: the command line reports its
#: start-up time (imports, Python to the first line of the command) from it
IMPORT_STARTED = _time.perf_counter()

# Open3D, imported in a Jupyter kernel, starts its WebRTC visualizer and prints a banner in
# every notebook's first cell; voxslam draws with matplotlib and plotly and never uses it (a user
# who does can set OPEN3D_DISABLE_WEB_VISUALIZER=false before importing voxslam)
_os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")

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
