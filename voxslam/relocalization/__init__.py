"""Localization in a saved map (beyond the thesis): the map package every run writes, global
relocalization against it (place recognition over its keyframes, FPFH + RANSAC, ICP to the
map, verification), and tracking against the fixed map.

- :mod:`.package` — :class:`MapPackage` (``localization_map.npz`` in a results folder):
  save, load and check; :func:`open_saved_map`: the package and the ``map.vxm`` beside it.
- :mod:`.place` — :class:`PlaceIndex`: the keyframes' clouds, FPFH features and
  bag-of-words descriptors; which keyframes a frame resembles.
- :mod:`.visibility` — :class:`RangeImage`: the free-space check (does a pose put map
  surfaces where the frame saw through?).
- :mod:`.relocalize` — :func:`find_fix`: a verified global pose for one frame
  (:func:`decide`: its verification, pure).
- :mod:`.localizer` — :class:`MapLocalizer`: cold start, tracking in the fixed map,
  relocalization when lost; its :class:`LocalizationReport`.

``voxslam.pipeline.run(..., map_package=)`` and ``voxslam run DATA --map PATH`` use it;
checking fixes against ground truth (false fixes, the error in the map's frame) is
validation (:func:`voxslam.validation.evaluation.evaluate_result`).
"""

from .localizer import LOST_AFTER_FRAMES, FixRecord, LocalizationReport, MapLocalizer
from .package import (FORMAT_VERSION, PACKAGE_FILE, MapPackage, SavedMap, load_package, open_saved_map,
                      resolve_package_path, save_package)
from .place import PlaceIndex
from .visibility import RangeImage
from .relocalize import FIX_MAX_VIOLATION, FIX_MIN_FITNESS, Fix, Hypothesis, decide, find_fix, verify_pose

__all__ = ["FIX_MAX_VIOLATION", "FIX_MIN_FITNESS", "FORMAT_VERSION", "LOST_AFTER_FRAMES", "PACKAGE_FILE", "Fix",
           "FixRecord", "Hypothesis", "LocalizationReport", "MapLocalizer", "MapPackage", "PlaceIndex", "RangeImage",
           "SavedMap", "decide", "find_fix", "load_package", "open_saved_map", "resolve_package_path", "save_package",
           "verify_pose"]
