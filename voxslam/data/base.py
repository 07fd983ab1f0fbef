"""The dataset contract: a sized iterable of :class:`~voxslam.core.frame.Frame` with a name."""

from __future__ import annotations

from typing import Iterator

import numpy as np

from ..core.frame import Frame
from ..core.trajectory import Trajectory

__all__ = ["Dataset"]


class Dataset:
    """Base class of every frame source (bag, RGB-D folder, simulator output).

    Subclasses implement :meth:`__len__` and :meth:`__iter__` (streaming, frames in
    order, ``Frame.index`` = 0..len-1 after stride/limit). They may override
    :meth:`__getitem__` with a faster random access and :meth:`reference_surface` when a
    ground-truth surface exists (the simulator).
    """

    name: str = "dataset"

    def __len__(self) -> int:  # pragma: no cover - abstract
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def position(self, index: int) -> int:
        """``index`` as a position in ``0..len-1`` (negative counts from the end); an
        IndexError naming the dataset when out of range."""
        n = len(self)
        index = int(index)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"{self.name}: frame {index} out of range (dataset has {n} frames)")
        return index

    def __getitem__(self, index: int) -> Frame:
        """Frame ``index`` (negative counts from the end); default streams up to it."""
        index = self.position(index)
        for frame in self:
            if frame.index == index:
                return frame
        raise IndexError(f"{self.name}: frame {index} not found")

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
