"""The map's growable storage: blocks of 8x8x8 cells plus the block hash table.

One job: own the numpy arrays the kernels work on, grow them when a kernel asks for more
room, and hand out consistent snapshots (for save, copy and extraction). No occupancy
logic lives here.
"""

from __future__ import annotations

import numpy as np

from . import _kernels as K

__all__ = ["BlockStorage", "bytes_for_capacity", "table_slots", "BLOCK_BYTES", "SLOT_BYTES"]

_MIN_BLOCKS = 64
#: at most this many entries in the per-scan dense block cache (int32, 8 MB)
_DENSE_MAX = 1 << 21


#: bytes of one block's arrays: 512 float32 log-odds, 512 flag bytes, an int64 key and stamp
BLOCK_BYTES = K.LEAF_CELLS * (np.dtype(np.float32).itemsize + np.dtype(np.uint8).itemsize) + 8 + 8
SLOT_BYTES = 8 + 4   #: bytes of one hash-table slot: an int64 key and an int32 value


def table_slots(capacity: int) -> int:
    """Slots of the hash table for ``capacity`` blocks: the power of two >= ``2 * capacity``."""
    size = 1
    while size < 2 * capacity:
        size *= 2
    return size


def bytes_for_capacity(capacity: int) -> int:
    """Bytes :class:`BlockStorage` allocates for ``capacity`` blocks (:data:`BLOCK_BYTES` each)
    and their hash table (:func:`table_slots`, :data:`SLOT_BYTES` each)."""
    return int(capacity * BLOCK_BYTES + table_slots(capacity) * SLOT_BYTES)


class BlockStorage:
    """Sparse block storage; ``n_blocks`` blocks in use, ``capacity`` allocated."""

    def __init__(self, capacity: int = _MIN_BLOCKS):
        self._allocate(max(int(capacity), _MIN_BLOCKS))
        self.scan = 0  # id of the last scan (per-scan update bits are tied to it)
        self._dense = np.empty(0, dtype=np.int32)

    # ------------------------------------------------------------------ allocation
    def _allocate(self, capacity: int) -> None:
        self.capacity = capacity
        self.bkeys = np.full(capacity, K.EMPTY, dtype=np.int64)
        self.values = np.zeros(capacity * K.LEAF_CELLS, dtype=np.float32)
        self.flags = np.zeros(capacity * K.LEAF_CELLS, dtype=np.uint8)
        self.stamp = np.full(capacity, -1, dtype=np.int64)
        self.nb = np.zeros(1, dtype=np.int64)
        self._new_table(capacity)

    def _new_table(self, capacity: int) -> None:
        size = table_slots(capacity)
        self.tkeys = np.full(size, K.EMPTY, dtype=np.int64)
        self.tvals = np.zeros(size, dtype=np.int32)
        self.shift = 64 - int(size).bit_length() + 1

    @property
    def n_blocks(self) -> int:
        return int(self.nb[0])

    def grown_capacity(self, n_blocks: int) -> int:
        """The capacity :meth:`reserve` would allocate for ``n_blocks`` blocks (amortized
        doubling; the current one when they fit)."""
        capacity = self.capacity
        while capacity < n_blocks:
            capacity *= 2
        return capacity

    def reserve(self, n_blocks: int) -> None:
        """Make room for at least ``n_blocks`` blocks in total (amortized doubling)."""
        if n_blocks <= self.capacity:
            return
        capacity = self.grown_capacity(n_blocks)
        nb = self.n_blocks
        cells = nb * K.LEAF_CELLS
        old = (self.bkeys, self.values, self.flags, self.stamp)
        self.capacity = capacity
        self.bkeys = np.full(capacity, K.EMPTY, dtype=np.int64)
        self.bkeys[:nb] = old[0][:nb]
        self.values = np.zeros(capacity * K.LEAF_CELLS, dtype=np.float32)
        self.values[:cells] = old[1][:cells]
        self.flags = np.zeros(capacity * K.LEAF_CELLS, dtype=np.uint8)
        self.flags[:cells] = old[2][:cells]
        self.stamp = np.full(capacity, -1, dtype=np.int64)
        self.stamp[:nb] = old[3][:nb]
        self._new_table(capacity)
        K.rehash(self.bkeys, nb, self.tkeys, self.tvals, self.shift)

    def scan_cache(self, bounds: np.ndarray, origin_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The dense block cache of one scan: box ``(g0, g1, g2, n0, n1, n2)`` (block
        coordinates) and a buffer of ``n0 * n1 * n2`` entries set to -1.

        The box covers the scan's grid-unit ``bounds`` (2, 3); when that is more than
        ``_DENSE_MAX`` blocks it is shrunk to a cube around the origin (rays leaving it are
        still handled, through the hash table).
        """
        lo = np.floor(bounds[0]).astype(np.int64) >> K.LEAF_BITS
        hi = np.floor(bounds[1]).astype(np.int64) >> K.LEAF_BITS
        if int(np.prod(hi - lo + 1)) > _DENSE_MAX:
            half = int(round(_DENSE_MAX ** (1.0 / 3.0))) // 2 - 1
            centre = np.floor(origin_grid).astype(np.int64) >> K.LEAF_BITS
            lo = np.maximum(lo, centre - half)
            hi = np.minimum(hi, centre + half)
        size = hi - lo + 1
        total = int(np.prod(size))
        if len(self._dense) < total:
            self._dense = np.empty(max(total, 2 * len(self._dense)), dtype=np.int32)
        dense = self._dense[:total]
        dense.fill(-1)
        return np.concatenate([lo, size]).astype(np.int64), dense

    def memory_bytes(self, used: bool = False) -> int:
        """Bytes of every allocated array (capacity, including the per-scan block cache),
        or with ``used`` only what the blocks in use need (cells, keys, stamps and a hash
        table at load 1/2)."""
        if used:
            return int(self.n_blocks * (BLOCK_BYTES + 2 * SLOT_BYTES))
        return int(sum(a.nbytes for a in (self.bkeys, self.values, self.flags, self.stamp,
                                          self.tkeys, self.tvals, self.nb, self._dense)))

    # ----------------------------------------------------------------- snapshots
    def used(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views of the in-use block keys (B,), log-odds (B, 512) and known mask (B, 512)."""
        nb = self.n_blocks
        values = self.values[: nb * K.LEAF_CELLS].reshape(nb, K.LEAF_CELLS)
        known = (self.flags[: nb * K.LEAF_CELLS] & K.FLAG_KNOWN).reshape(nb, K.LEAF_CELLS).astype(bool)
        return self.bkeys[:nb], values, known

    @classmethod
    def from_blocks(cls, bkeys: np.ndarray, values: np.ndarray, known: np.ndarray) -> "BlockStorage":
        """Storage holding exactly these blocks (arrays as returned by :meth:`used`)."""
        nb = len(bkeys)
        store = cls(capacity=nb)
        store.bkeys[:nb] = bkeys
        store.values[: nb * K.LEAF_CELLS] = values.reshape(-1)
        store.flags[: nb * K.LEAF_CELLS] = known.reshape(-1).astype(np.uint8)
        store.nb[0] = nb
        K.rehash(store.bkeys, nb, store.tkeys, store.tvals, store.shift)
        return store

    def block_coords(self) -> np.ndarray:
        """(B, 3) int64 block coordinates of the blocks in use."""
        keys = self.bkeys[: self.n_blocks]
        return unpack_block_keys(keys)


def unpack_block_keys(keys: np.ndarray) -> np.ndarray:
    """(B,) packed block keys -> (B, 3) int64 block coordinates."""
    keys = np.asarray(keys, dtype=np.int64)
    out = np.empty((len(keys), 3), dtype=np.int64)
    out[:, 0] = ((keys >> (2 * K.KEY_BITS)) & K.KEY_FIELD) - K.KEY_OFFSET
    out[:, 1] = ((keys >> K.KEY_BITS) & K.KEY_FIELD) - K.KEY_OFFSET
    out[:, 2] = (keys & K.KEY_FIELD) - K.KEY_OFFSET
    return out
