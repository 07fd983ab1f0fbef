"""A contiguous range of another dataset's frames: ``FrameWindow(dataset, start, stop)``.

For localizing one part of a recording in a map built from another part (7-Scenes frames
0-299 map, 300-599 localize), or a run started mid-sequence. Frames are read by random access
(``dataset[i]``: bags and RGB-D folders decode only that frame) and re-indexed from 0, as
every dataset's are; ``Frame.meta["source_index"]`` keeps the frame's index in ``dataset``.
"""

from __future__ import annotations

from typing import Iterator

from ..core.errors import DatasetError
from ..core.frame import Frame
from .base import Dataset

__all__ = ["FrameWindow"]


class FrameWindow(Dataset):
    """Frames ``start .. stop-1`` of ``dataset`` (``stop=None``: to its end).

    Attributes:
        inner: the wrapped dataset; start, stop: the window (positions in ``inner``).
        name: ``"<inner name>[start:stop]"``.
    """

    def __init__(self, dataset, start: int = 0, stop: int | None = None) -> None:
        n = len(dataset)
        stop = n if stop is None else int(stop)
        if not (isinstance(start, int) and 0 <= start < n and start < stop <= n):
            raise DatasetError(f"{getattr(dataset, 'name', 'dataset')}: frame window {start}:{stop} is outside "
                               f"its {n} frames (first frame 0 .. {n - 1}, and start < stop)")
        self.inner, self.start, self.stop = dataset, int(start), int(stop)
        self.name = f"{getattr(dataset, 'name', 'dataset')}[{self.start}:{self.stop}]"

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, index: int) -> Frame:
        i = self.position(index)
        frame = self.inner[self.start + i]
        return Frame(i, frame.stamp, frame.points, frame.colors, frame.gt_pose, frame.pixels, frame.image_shape,
                     {**frame.meta, "source_index": int(frame.index)})

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def describe(self) -> str:
        return f"{self.name}: frames {self.start}..{self.stop - 1} of {getattr(self.inner, 'name', 'dataset')}"
