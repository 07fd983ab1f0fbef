"""Cell-by-cell comparison of two occupancy maps (e.g. a VoxelMap and an OctoMap tree).

Both maps are reduced to their finest-level cells: integer keys ``floor(p / voxel)`` and a
state per cell (1 occupied, 0 free, -1 unknown). :func:`classification_agreement` then
compares the states over every cell that *either* map knows.

:func:`octree_cells` reads a ``pyoctomap.OcTree`` by duck typing (``getResolution``,
``begin_leafs``, ``isNodeOccupied``); voxslam itself never imports pyoctomap. OctoMap prunes
eight equal children into one bigger leaf, so its leaves are expanded to finest cells. Its
key grid (``floor(p / res) + 2**15``) has the same cell boundaries as ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.errors import InputError

__all__ = ["Agreement", "classification_agreement", "map_cells", "octree_cells"]

_STATES = (1, 0, -1)
_NAMES = ("occupied", "free", "unknown")


@dataclass(frozen=True)
class Agreement:
    """Result of :func:`classification_agreement`.

    Attributes:
        cells: number of cells known by at least one map.
        agreement: fraction of those cells with the same state in both maps.
        confusion: 3x3 counts, rows = state in map A, columns = state in map B, both in the
            order occupied, free, unknown.
    """

    cells: int
    agreement: float
    confusion: np.ndarray

    def per_class(self) -> dict[str, float]:
        """For each state of map A: the fraction of its cells that map B classifies the same."""
        out = {}
        for i, name in enumerate(_NAMES):
            total = self.confusion[i].sum()
            out[name] = float(self.confusion[i, i] / total) if total else float("nan")
        return out

    def table(self, a: str = "A", b: str = "B") -> str:
        """The confusion matrix as text."""
        corner = f"{a} | {b}"
        head = f"{corner:>20}" + "".join(f"{n:>11}" for n in _NAMES)
        rows = [head] + [f"{_NAMES[i]:>20}" + "".join(f"{int(v):>11}" for v in self.confusion[i]) for i in range(3)]
        return "\n".join(rows)


def _pack(keys: np.ndarray) -> np.ndarray:
    keys = np.asarray(keys, dtype=np.int64)
    off = np.int64(1 << 20)
    if len(keys) and (np.abs(keys).max() >= off):
        raise InputError("cell keys beyond +-2**20 cannot be compared")
    return ((keys[:, 0] + off) << 42) | ((keys[:, 1] + off) << 21) | (keys[:, 2] + off)


def classification_agreement(keys_a, states_a, keys_b, states_b) -> Agreement:
    """Compare two maps given as (M, 3) int64 cell keys with (M,) int8 states.

    Cells absent from a map count as unknown there. Each map's keys must be unique.
    """
    pa, pb = _pack(keys_a), _pack(keys_b)
    sa, sb = np.asarray(states_a, dtype=np.int8), np.asarray(states_b, dtype=np.int8)
    if len(pa) != len(sa) or len(pb) != len(sb):
        raise InputError("keys and states must have the same length")
    union = np.union1d(pa, pb)
    full_a = np.full(len(union), -1, dtype=np.int8)
    full_b = np.full(len(union), -1, dtype=np.int8)
    full_a[np.searchsorted(union, pa)] = sa
    full_b[np.searchsorted(union, pb)] = sb
    known = (full_a != -1) | (full_b != -1)
    full_a, full_b = full_a[known], full_b[known]
    confusion = np.zeros((3, 3), dtype=np.int64)
    for i, s in enumerate(_STATES):
        for j, t in enumerate(_STATES):
            confusion[i, j] = np.count_nonzero((full_a == s) & (full_b == t))
    n = int(len(full_a))
    agree = float(np.trace(confusion) / n) if n else 1.0
    return Agreement(cells=n, agreement=agree, confusion=confusion)


def map_cells(vmap) -> tuple[np.ndarray, np.ndarray]:
    """(keys, states) of every observed cell of a :class:`~voxslam.mapping.voxelmap.VoxelMap`."""
    cells = vmap.cells()
    return cells.keys, cells.states


def octree_cells(tree) -> tuple[np.ndarray, np.ndarray]:
    """(keys, states) of every known finest-level cell of an OctoMap tree (duck-typed).

    Leaves are read with ``tree.begin_leafs()``; a pruned leaf of edge ``size`` is expanded
    to its ``(size / res)**3`` finest cells. Occupied follows ``tree.isNodeOccupied``.
    """
    res = float(tree.getResolution())
    corners, sizes, occupied = [], [], []
    for leaf in tree.begin_leafs():
        c = leaf.getCoordinate()
        s = leaf.getSize()
        corners.append((c[0] - s / 2, c[1] - s / 2, c[2] - s / 2))
        sizes.append(s)
        occupied.append(bool(tree.isNodeOccupied(leaf)))
    if not corners:
        return np.empty((0, 3), dtype=np.int64), np.empty(0, dtype=np.int8)
    corners = np.round(np.asarray(corners) / res).astype(np.int64)
    n_side = np.round(np.asarray(sizes) / res).astype(np.int64)
    states = np.where(np.asarray(occupied), 1, 0).astype(np.int8)
    keys_out, states_out = [], []
    for side in np.unique(n_side):
        sel = n_side == side
        offsets = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
        keys_out.append((corners[sel][:, None, :] + offsets[None, :, :]).reshape(-1, 3))
        states_out.append(np.repeat(states[sel], len(offsets)))
    return np.concatenate(keys_out), np.concatenate(states_out)
