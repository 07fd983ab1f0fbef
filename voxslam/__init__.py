"""voxslam — localization and probabilistic voxel mapping from RGB-D point clouds.

Quick start::

    import voxslam
    data = voxslam.default_dataset()          # built-in simulated sequence
    frame = next(iter(data))                  # a Frame: points (N,3) in the camera frame
    cfg = voxslam.load_config("thesis")       # the thesis's values exactly
"""

import os as _os
import signal as _signal
import sys as _sys
import time as _time

#: ``time.perf_counter()`` when the package began importing: the command line reports its
#: start-up time (imports, Python to the first line of the command) from it
IMPORT_STARTED = _time.perf_counter()


def _interrupted_while_importing(signum, frame) -> None:
    _sys.stderr.write("voxslam: interrupted\n")
    _sys.stderr.flush()
    _os._exit(130)


# Ctrl-C while the command line imports the package (numpy, Open3D, numba: seconds, before any
# command has started or written anything) ends it with one line and the shell's status 130, not
# a traceback from inside an import. Only for the command line (the `voxslam` script, or
# `python -m voxslam...`, which imports the package while sys.argv[0] is "-m"): a notebook or a
# program importing voxslam keeps its own handler. cli.console_main puts Python's back first.
if _os.path.basename(_sys.argv[0] if _sys.argv else "") in ("voxslam", "-m"):
    _signal.signal(_signal.SIGINT, _interrupted_while_importing)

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
