"""The dataset contract: a sized iterable of :class:`~voxslam.core.frame.Frame` with a name,
indexed by position (``data[i]``: one frame) or by a slice (``data[300:600]``,
``data[::2]``: a :class:`FrameSelection` of those frames, re-indexed from 0)."""

from __future__ import annotations

import operator
from typing import Iterator

import numpy as np

from ..core.errors import DatasetError
from ..core.frame import Frame
from ..core.trajectory import Trajectory

__all__ = ["Dataset", "FrameSelection", "FrameWindow"]


class Dataset:
    """Base class of every frame source (bag, RGB-D folder, simulator output).

    Subclasses implement :meth:`__len__` and :meth:`__iter__` (streaming, frames in
    order, ``Frame.index`` = 0..len-1 after stride/limit). They may override
    :meth:`frame_at` with a faster random access and :meth:`reference_surface` when a
    ground-truth surface exists (the simulator). ``dataset[i]`` is one frame (negative
    counts from the end); ``dataset[a:b:step]`` (step >= 1) is a :class:`FrameSelection` of
    those frames, read by random access when iterated.
    """

    name: str = "dataset"

    def __len__(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def position(self, index: int) -> int:
        """``index`` as a position in ``0..len-1`` (negative counts from the end); an
        IndexError naming the dataset when out of range, a TypeError when not an integer."""
        n = len(self)
        if isinstance(index, slice):   # reached only through a subclass's own __getitem__ (the old contract)
            raise TypeError(f"{self.name}: {type(self).__name__} overrides __getitem__, which takes no slices; give "
                            "its random access as frame_at(position) instead, and Dataset.__getitem__ slices it")
        try:
            if isinstance(index, (bool, np.bool_)):
                raise TypeError
            given = operator.index(index)   # int, numpy integers, a 0-d integer array
        except TypeError:
            raise TypeError(f"{self.name}: frames are indexed by an integer position or a slice "
                            f"(data[10], data[100:200]), not {type(index).__name__} {index!r}") from None
        index = given + n if given < 0 else given
        if not 0 <= index < n:
            raise IndexError(f"{self.name}: frame {given} out of range (dataset has {n} frames: 0 .. {n - 1}, "
                             f"or -{n} .. -1 from the end)")
        return index

    def __getitem__(self, index: int | slice) -> "Frame | FrameSelection":
        """Frame ``index`` (negative counts from the end), or the frames of a slice as a
        :class:`FrameSelection` (a contiguous one as a :class:`FrameWindow`)."""
        if isinstance(index, slice):
            return self._sliced(index)
        return self.frame_at(self.position(index))

    def frame_at(self, position: int) -> Frame:
        """Frame at ``position`` (0..len-1, checked by the caller); the default streams up to it."""
        for frame in self:
            if frame.index == position:
                return frame
        raise IndexError(f"{self.name}: frame {position} not found")

    def _sliced(self, key: slice) -> "FrameSelection":
        n = len(self)
        if key.step is not None and (not isinstance(key.step, (int, np.integer)) or key.step < 1):
            raise IndexError(f"{self.name}: a slice of frames runs forwards (step >= 1), got step {key.step!r}; "
                             "a sequence played backwards is not a recording")
        try:
            positions = range(n)[key]
        except TypeError:
            raise TypeError(f"{self.name}: a slice of frames takes integer positions, got [{_slice_text(key)}]") from None
        if len(positions) == 0:
            raise IndexError(f"{self.name}: the slice [{_slice_text(key)}] selects none of its {n} frames")
        if positions.step == 1:
            return FrameWindow(self, positions.start, positions.stop)
        return FrameSelection(self, np.arange(positions.start, positions.stop, positions.step),
                              f"{self.name}[{positions.start}:{positions.stop}:{positions.step}]")

    def gt_trajectory(self) -> Trajectory | None:
        """Ground-truth poses of all frames, or ``None`` if any frame lacks one.

        The default implementation streams the frames; subclasses that know the poses
        without decoding clouds override it.
        """
        stamps, poses = [], []
        for frame in self:
            if frame.gt_pose is None:
                return None
            stamps.append(frame.stamp)
            poses.append(frame.gt_pose)
        return Trajectory(np.array(stamps), np.array(poses)) if poses else None

    def reference_surface(self) -> np.ndarray | None:
        """(M, 3) ground-truth surface points in the world frame, if the source has them."""
        return None

    def describe(self) -> str:
        """A human-readable summary (used by ``voxslam info``)."""
        return f"{self.name}: {len(self)} frames"

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}: {len(self)} frames>"


def _slice_text(key: slice) -> str:
    parts = ["" if v is None else str(v) for v in (key.start, key.stop, key.step)]
    return ":".join(parts if key.step is not None else parts[:2])


class FrameSelection(Dataset):
    """The frames of ``dataset`` at the increasing positions ``indices``.

    For localizing one part of a recording in a map built from another part (7-Scenes frames
    0-299 map, 300-599 localize), a run started mid-sequence, or a *kidnapping* (frames
    dropped mid-sequence, :func:`voxslam.data.drop_frames`). Frames are read by random access
    (``dataset[i]``: bags and RGB-D folders decode only that frame) and re-indexed from 0, as
    every dataset's are; ``Frame.meta["source_index"]`` keeps the frame's index in
    ``dataset``, and stamps are the original ones (a dropped stretch leaves a gap).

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

    def frame_at(self, position: int) -> Frame:
        frame = self.inner[int(self.indices[position])]
        return Frame(position, frame.stamp, frame.points, frame.colors, frame.gt_pose, frame.pixels,
                     frame.image_shape, {**frame.meta, "source_index": int(frame.index)})

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame_at(i)

    def describe(self) -> str:
        return f"{self.name}: {len(self)} frames of {getattr(self.inner, 'name', 'dataset')}"


class FrameWindow(FrameSelection):
    """Frames ``start .. stop-1`` of ``dataset`` (``stop=None``: to its end); ``dataset[start:stop]``.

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
