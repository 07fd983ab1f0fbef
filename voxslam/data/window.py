"""Some of another dataset's frames: :class:`FrameSelection` and its contiguous case
:class:`FrameWindow`.

For localizing one part of a recording in a map built from another part (7-Scenes frames
0-299 map, 300-599 localize), a run started mid-sequence, or a *kidnapping* (frames dropped
mid-sequence: the camera reappears elsewhere, its stamps jump). Frames are read by random
access (``dataset[i]``: bags and RGB-D folders decode only that frame) and re-indexed from 0,
as every dataset's are; ``Frame.meta["source_index"]`` keeps the frame's index in
``dataset``, and stamps are the original ones (a dropped stretch leaves a gap).
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from ..core.errors import DatasetError
from ..core.frame import Frame
from .base import Dataset

__all__ = ["FrameSelection", "FrameWindow", "drop_frames"]


class FrameSelection(Dataset):
    """The frames of ``dataset`` at the increasing positions ``indices``.

    Attributes:
        inner: the wrapped dataset; indices: (N,) its positions, in order.
        name: ``"<inner name>[...]"`` (set by the caller or by a subclass).
    """

    def __init__(self, dataset, indices, name: str | None = None) -> None:
        n = len(dataset)
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        label = getattr(dataset, "name", "dataset")
        if len(indices) == 0 or indices.min() < 0 or indices.max() >= n or np.any(np.diff(indices) <= 0):
            raise DatasetError(f"{label}: a frame selection needs increasing positions within its {n} frames "
                               f"(0 .. {n - 1})")
        self.inner, self.indices = dataset, indices
        self.name = name or f"{label}[{len(indices)} of {n} frames]"

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> Frame:
        i = self.position(index)
        frame = self.inner[int(self.indices[i])]
        return Frame(i, frame.stamp, frame.points, frame.colors, frame.gt_pose, frame.pixels, frame.image_shape,
                     {**frame.meta, "source_index": int(frame.index)})

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> str:
        return f"{self.name}: {len(self)} frames of {getattr(self.inner, 'name', 'dataset')}"


class FrameWindow(FrameSelection):
    """Frames ``start .. stop-1`` of ``dataset`` (``stop=None``: to its end).

    Attributes:
        start, stop: the window (positions in ``inner``); name: ``"<inner name>[start:stop]"``.
    """

    def __init__(self, dataset, start: int = 0, stop: int | None = None) -> None:
        n = len(dataset)
        stop = n if stop is None else int(stop)
        label = getattr(dataset, "name", "dataset")
        if not (isinstance(start, (int, np.integer)) and 0 <= start < n and start < stop <= n):
            raise DatasetError(f"{label}: frame window {start}:{stop} is outside its {n} frames "
                               f"(first frame 0 .. {n - 1}, and start < stop)")
        self.start, self.stop = int(start), int(stop)
        super().__init__(dataset, np.arange(self.start, self.stop), f"{label}[{self.start}:{self.stop}]")

    def describe(self) -> str:
        return f"{self.name}: frames {self.start}..{self.stop - 1} of {getattr(self.inner, 'name', 'dataset')}"


def drop_frames(dataset, start: int, count: int) -> FrameSelection:
    """``dataset`` without its frames ``start .. start+count-1`` (a kidnapping: the sensor is
    covered or carried elsewhere for ``count`` frames)."""
    n = len(dataset)
    if not (0 < start < n and count > 0 and start + count < n):
        raise DatasetError(f"{getattr(dataset, 'name', 'dataset')}: cannot drop frames {start}..{start + count - 1} "
                           f"of its {n} frames (keep at least one before and one after)")
    keep = np.r_[0:start, start + count:n]
    return FrameSelection(dataset, keep, f"{getattr(dataset, 'name', 'dataset')}[without {start}:{start + count}]")
