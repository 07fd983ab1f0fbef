"""Some of another dataset's frames: :class:`FrameSelection` and its contiguous case
:class:`FrameWindow` (defined with the dataset contract, :mod:`voxslam.data.base`: a slice
``dataset[a:b]`` is one), and :func:`drop_frames`, a *kidnapping*: frames dropped
mid-sequence, the camera reappears elsewhere and its stamps jump.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import DatasetError
from .base import FrameSelection, FrameWindow

__all__ = ["FrameSelection", "FrameWindow", "drop_frames"]


def drop_frames(dataset, start: int, count: int) -> FrameSelection:
    """``dataset`` without its frames ``start .. start+count-1`` (a kidnapping: the sensor is
    covered or carried elsewhere for ``count`` frames)."""
    n = len(dataset)
    if not (0 < start < n and count > 0 and start + count < n):
        raise DatasetError(f"{getattr(dataset, 'name', 'dataset')}: cannot drop frames {start}..{start + count - 1} "
                           f"of its {n} frames (keep at least one before and one after)")
    keep = np.r_[0:start, start + count:n]
    return FrameSelection(dataset, keep, f"{getattr(dataset, 'name', 'dataset')}[without {start}:{start + count}]")
