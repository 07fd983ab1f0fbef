"""The simulated sequence as a :class:`~voxslam.data.bag.BagDataset` that also knows
its ground-truth surface (``reference_surface()``) and generation metadata."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...core.errors import DatasetError
from ..bag import BagDataset
from .generate import METADATA_FILE, SURFACE_FILE, data_dir, describe_metadata, read_metadata, simulate_default

__all__ = ["SimulatedDataset", "open_simulated", "default_sequence_dataset"]


class SimulatedDataset(BagDataset):
    """A bag written by :func:`~voxslam.data.simulator.simulate`: frames stream from the bag;
    :meth:`reference_surface` loads ``surface.npy`` and :attr:`metadata` is
    ``sequence.yaml`` (seed, resolution, rate, intrinsics, noise model, statistics)."""

    def __init__(self, path, *, name: str | None = None, **options) -> None:
        super().__init__(path, **options)
        folder = Path(path)
        self.metadata = read_metadata(folder)
        if self.metadata is None:
            raise DatasetError(f"{folder}: no readable {METADATA_FILE}; this is not a complete simulated sequence "
                               "(regenerate it with `voxslam simulate --out PATH`)")
        self._surface_path = folder / SURFACE_FILE
        self._surface: np.ndarray | None = None
        if name is not None:
            self.name = name

    def reference_surface(self) -> np.ndarray:
        """(M, 3) float64 ground-truth surface points in the world frame (m), cached."""
        if self._surface is None:
            try:
                self._surface = np.load(self._surface_path).astype(np.float64)
            except (OSError, ValueError) as exc:
                raise DatasetError(f"{self._surface_path}: cannot load the ground-truth surface ({exc}); "
                                   "regenerate the sequence with `voxslam simulate`") from None
        return self._surface

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        state["_surface"] = None  # reload in the worker instead of pickling ~70 MB
        return state

    def describe(self) -> str:
        return f"{super().describe()}\n{describe_metadata(self.metadata)}"


def open_simulated(path, **options) -> SimulatedDataset:
    """Open a simulated bag folder (with its ``surface.npy`` and ``sequence.yaml``)."""
    return SimulatedDataset(path, **options)


def default_sequence_dataset(seed: int = 0, **options) -> SimulatedDataset:
    """The built-in sequence (``name = "sim_default"``), simulating it first if needed;
    ``seed`` > 0: the built-in scene along another hand-held path (``"sim_seed<seed>"``,
    cached in ``<data>/sim_seed<seed>/bag``).

    Options go to :class:`~voxslam.data.bag.BagDataset` (``stride``, ``limit``,
    ``pairing``, ...); ``progress`` (default True) shows the bar if it must be generated.
    """
    progress = options.pop("progress", True)
    seed = int(seed)
    name = "sim_default" if seed == 0 else f"sim_seed{seed}"
    options.setdefault("name", name)
    out = None if seed == 0 else data_dir() / name / "bag"
    return SimulatedDataset(simulate_default(out, seed=seed, progress=progress), **options)
