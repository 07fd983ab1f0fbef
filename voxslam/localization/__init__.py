"""Localization (thesis 4.1.3): preprocessing, ICP, keyframes, and the improved odometry.

- :mod:`.base` — the contract every method follows: :class:`Localizer`, :class:`StepResult`
  (with its :class:`Branch`), :class:`MapUpdate`, :class:`FinishResult`.
- :mod:`.preprocess` — range crop, voxel downsampling, outlier removal, normals.
- :mod:`.registration` — ICP (Open3D) and pose distances.
- :mod:`.thesis` — :class:`ThesisLocalizer`, the thesis's frame-to-frame + keyframe scheme
  and its novelty ratio.
- :mod:`.odometry` — :class:`LocalMapOdometry`, the improved default: robust ICP against a
  local voxel map, motion prior, degeneracy handling with colour.
- :mod:`.factory` — :func:`make_base_localizer`, the method ``localization.method`` names.
- :mod:`.sensitivity` — :func:`~.sensitivity.step_sensitivity`: how far one step moves
  when its input moves by a last digit (the stability of a method, step by step).
"""

from .base import Branch, FinishResult, Localizer, MapUpdate, StepResult
from .factory import make_base_localizer
from .odometry import LocalMapOdometry
from .thesis import BRANCHES, STAGES, Keyframe, ThesisLocalizer, novelty_ratio

__all__ = [
    "BRANCHES",
    "Branch",
    "FinishResult",
    "STAGES",
    "Keyframe",
    "LocalMapOdometry",
    "Localizer",
    "MapUpdate",
    "StepResult",
    "ThesisLocalizer",
    "make_base_localizer",
    "novelty_ratio",
]
