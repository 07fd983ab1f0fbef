"""The :class:`VoxelMap`: a sparse, unbounded probabilistic voxel map (the Bonxai role).

Geometry. Cell ``(i, j, k)`` is the cube ``[i, i+1) x [j, j+1) x [k, k+1)`` times
``voxel_size`` (metres, world frame); the cell of a point ``p`` is ``floor(p / voxel_size)``
(computed as ``floor(p * (1 / voxel_size))``, as OctoMap does), so cell boundaries are
multiples of the voxel size, and a cell centre is ``(key + 0.5) * voxel_size``. The map is
unbounded in practice: keys may range over ``[-2**23, 2**23)`` cells per axis (+-419 km at
5 cm).

Occupancy. Each observed cell keeps the log-odds ``l = log(p / (1 - p))`` of being occupied
(float32, as OctoMap). A hit adds ``logit(prob_hit)``, a miss adds ``logit(prob_miss)``, and
the result is clamped to ``[logit(clamp_min), logit(clamp_max)]``. A cell is *occupied* when
``l > logit(occupancy_threshold)``, *free* when below, and *unknown* when never observed
(a cell sitting exactly at the threshold carries no evidence and also reads as unknown).

Scan insertion (:meth:`VoxelMap.insert`) follows OctoMap's ``insertPointCloud`` /
``computeUpdate``: within one scan every ray from the sensor origin to an endpoint clears
the cells it passes through (exact voxel traversal: the origin cell and every cell the
segment crosses with positive length, up to but excluding the endpoint cell), the endpoint
cell gets a hit, each cell changes at most once per scan, and a cell that is an endpoint in
the scan is not cleared by it. Rays longer than ``max_range`` are cut at that range and only
clear space (the cell of the cut point is left untouched, as in OctoMap). "Exact" means the
cell sequence of the true segment between the given float64 points, up to the resolution of
double precision: two plane crossings closer than about 1e-16 of the ray length are taken as
one (an edge/corner crossing); see :func:`voxslam.mapping.voxelmap._kernels.insert_scan`.

Storage: blocks of 8x8x8 cells (float32 log-odds + a flag byte per cell) in growable numpy
arrays, found through an open-addressing hash table on packed block coordinates; all work
happens in numba kernels, with no Python loop over points or rays.
"""

from __future__ import annotations

import copy as _copy
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...core.config import SENSOR_MAX_RANGE
from ...core.errors import InputError, MapMemoryError
from ...core.fileio import write_ply
from ...data.pointcloud2 import encode_pointcloud2
from . import _kernels as K
from .io import load_map, save_map
from .storage import BlockStorage, bytes_for_capacity

__all__ = ["VoxelMap", "default_memory_limit", "InsertStats", "ScanCells", "ScanScratch", "MapCounts", "MapCells",
           "MapSlice", "logit", "slice_from_cells"]

_AXES = {"x": 0, "y": 1, "z": 2, 0: 0, 1: 1, 2: 2}


def logit(probability: float) -> np.float32:
    """Log-odds ``log(p / (1 - p))`` of a probability, as float32 (OctoMap's precision)."""
    return np.float32(math.log(probability / (1.0 - probability)))


@dataclass(frozen=True)
class InsertStats:
    """What one :meth:`VoxelMap.insert` / :meth:`VoxelMap.insert_points` call did.

    Attributes:
        points: rows given.
        used: rays (or endpoints) integrated.
        dropped_nonfinite: rows with a NaN/inf coordinate (dropped).
        dropped_at_origin: rows exactly equal to the sensor origin (no direction; dropped).
        cut: rays longer than ``max_range``, cut back to it (they only clear space).
        hits: cells updated as occupied.
        misses: cells updated as free.
    """

    points: int = 0
    used: int = 0
    dropped_nonfinite: int = 0
    dropped_at_origin: int = 0
    cut: int = 0
    hits: int = 0
    misses: int = 0


@dataclass(frozen=True)
class MapCounts:
    """Cell counts: ``occupied`` + ``free`` (+ the rare cells exactly at the threshold) = ``known``."""

    occupied: int
    free: int
    known: int


@dataclass(frozen=True)
class MapCells:
    """Observed cells: ``keys`` (M, 3) int64 cell coordinates, ``states`` (M,) int8
    (1 occupied, 0 free, -1 at threshold), ``log_odds`` (M,) float32, and ``centers``
    (M, 3) float64 in metres (world frame)."""

    keys: np.ndarray
    states: np.ndarray
    log_odds: np.ndarray
    centers: np.ndarray


@dataclass(frozen=True)
class MapSlice:
    """One layer of cells as an image for plots.

    Attributes:
        states: (rows, cols) int8; 1 occupied, 0 free, -1 unknown. Row ``r`` / column ``c``
            is the cell with first in-plane key ``lo[0] + c`` and second ``lo[1] + r``
            (plot with ``origin="lower"``).
        axes: the two in-plane axis names, e.g. ``("x", "y")`` for a height slice along z.
        lo: (2,) int64 in-plane keys of cell ``[0, 0]``.
        layer: key of the sliced layer along the slice axis.
        voxel_size: cell edge (m).
    """

    states: np.ndarray
    axes: tuple[str, str]
    lo: np.ndarray
    layer: int
    voxel_size: float

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(left, right, bottom, top)`` in metres, for ``imshow(..., extent=...)``."""
        rows, cols = self.states.shape
        x0, y0 = self.lo * self.voxel_size
        return (float(x0), float(x0 + cols * self.voxel_size), float(y0), float(y0 + rows * self.voxel_size))

    @property
    def height(self) -> float:
        """Centre of the sliced layer along the slice axis (m)."""
        return (self.layer + 0.5) * self.voxel_size


#: at most this many blocks in the box of a scan computed by VoxelMap.scan_cells (8 MB of int32)
_SCAN_BOX_MAX = 1 << 21
#: without a limit of its own a map may take this fraction of the machine's RAM (a run can
#: hold two or three maps at once: the reference map, the map, the map before loop closure)
DEFAULT_MEMORY_FRACTION = 0.25
_GIB = 1 << 30


def default_memory_limit() -> int | None:
    """Bytes one map may take when no ``max_memory_gb`` is given:
    :data:`DEFAULT_MEMORY_FRACTION` of this machine's physical memory (``None``, no limit,
    where the system does not tell)."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return int(total * DEFAULT_MEMORY_FRACTION) if total > 0 else None


class ScanScratch:
    """Reusable scratch buffers of :meth:`VoxelMap.scan_cells` (one per thread)."""

    def __init__(self, slots: int = 4096):
        self.dense = np.empty(0, dtype=np.int32)
        self.order = np.empty(slots, dtype=np.int64)
        self.marks = np.zeros(slots * K.LEAF_CELLS, dtype=np.uint8)
        self.used = 0

    def buffers(self, box_blocks: int):
        """Buffers reset for a new scan (``dense[:box_blocks]`` all -1, marks all 0)."""
        self.marks[: self.used * K.LEAF_CELLS] = 0
        self.used = 0
        if len(self.dense) < box_blocks:
            self.dense = np.empty(max(box_blocks, 2 * len(self.dense)), dtype=np.int32)
        dense = self.dense[:box_blocks]
        dense.fill(-1)
        return dense, self.order, self.marks

    def bytes_after_grow(self) -> int:
        """Bytes of the buffers after :meth:`grow` (keys and 512 marks per slot, and the box)."""
        return 2 * len(self.order) * (8 + K.LEAF_CELLS) + self.dense.nbytes

    def grow(self) -> None:
        slots = 2 * len(self.order)
        self.order = np.empty(slots, dtype=np.int64)
        self.marks = np.zeros(slots * K.LEAF_CELLS, dtype=np.uint8)
        self.used = 0


@dataclass(frozen=True)
class ScanCells:
    """What one scan changes (from :meth:`VoxelMap.scan_cells`): ``order`` (packed keys of
    the touched blocks, first-touch order) and ``marks`` (512 cells per block: 0 untouched,
    1 hit, 2 miss) for ``used`` blocks; or ``fallback`` (the prepared scan) for a scan too
    large for the scratch box; ``stats`` as in :class:`InsertStats`."""

    stats: dict
    cast_rays: bool
    order: np.ndarray | None
    used: int
    marks: np.ndarray | None
    fallback: tuple | None


def slice_from_cells(keys, states, voxel_size: float, height: float, axis: str = "z", *, box=None,
                     like: "MapSlice | None" = None) -> MapSlice:
    """A :class:`MapSlice` from any cell list (e.g. another map's cells, for comparisons).

    Args:
        keys: (M, 3) int64 cell keys; states: (M,) int8 (1 / 0 / -1).
        voxel_size: cell edge (m); height: coordinate (m) along ``axis`` of the layer.
        box: optional ``(lo, hi)`` inclusive (3,) cell-key bounds of the image.
        like: give the image the same layer, axes and extent as this slice.
    Cells outside the layer are ignored; the image spans the layer's cells (or ``box`` /
    ``like``).
    """
    if axis not in _AXES:
        raise InputError(f"slice axis must be 'x', 'y' or 'z', got {axis!r}")
    a = _AXES[axis]
    plane = [i for i in range(3) if i != a]
    names = ("x", "y", "z")
    axes = (names[plane[0]], names[plane[1]])
    layer = int(math.floor(float(height) * (1.0 / voxel_size))) if like is None else like.layer
    keys = np.asarray(keys, dtype=np.int64).reshape(-1, 3)
    states = np.asarray(states, dtype=np.int8).reshape(-1)
    sel = keys[:, a] == layer
    keys, states = keys[sel], states[sel]
    if like is not None:
        lo = like.lo
        hi = like.lo + np.array(like.states.shape[::-1]) - 1
    elif box is not None:
        lo, hi = np.asarray(box[0])[plane], np.asarray(box[1])[plane]
    elif len(keys):
        lo, hi = keys[:, plane].min(axis=0), keys[:, plane].max(axis=0)
    else:
        return MapSlice(np.empty((0, 0), dtype=np.int8), axes, np.zeros(2, dtype=np.int64), layer, voxel_size)
    rc = keys[:, plane] - lo
    inside = np.all((rc >= 0) & (rc <= hi - lo), axis=1)
    image = np.full((int(hi[1] - lo[1] + 1), int(hi[0] - lo[0] + 1)), -1, dtype=np.int8)
    image[rc[inside, 1], rc[inside, 0]] = states[inside]
    return MapSlice(image, axes, np.asarray(lo, dtype=np.int64), layer, float(voxel_size))


def _check_probability(name: str, value, lo: float, hi: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"VoxelMap: {name} must be a number in ({lo}, {hi}), got {value!r}") from None
    if not (lo < v < hi):
        raise InputError(f"VoxelMap: {name} must lie strictly between {lo} and {hi}, got {value!r}")
    return v


def as_points(points, what: str = "points") -> np.ndarray:
    """(N, 3) float64 view/copy of ``points``; (H, W, 3) organized clouds are flattened."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a numeric (N, 3) array, got {type(points).__name__}") from None
    if arr.size == 0:
        return np.empty((0, 3), dtype=np.float64)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr.reshape(-1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {arr.shape}")
    return arr


class VoxelMap:
    """Sparse probabilistic voxel map with ray-cast free space (OctoMap / Bonxai semantics).

    Args:
        voxel_size: cell edge length (m), > 0.
        prob_hit: occupancy probability of a ray endpoint, in (0.5, 1).
        prob_miss: occupancy probability of a traversed cell, in (0, 0.5).
        clamp_min, clamp_max: probability clamps, ``0 < clamp_min < occupancy_threshold <
            clamp_max < 1``.
        occupancy_threshold: a cell is occupied above this probability.
        max_range: default ray cut (m) for :meth:`insert`; ``None`` or 0 = unlimited.
        ray_casting: when False, :meth:`insert` integrates endpoints only (like
            :meth:`insert_points`); mirrors ``MapConfig.ray_casting``.
        max_memory_gb: the most memory (GiB) the map's cells may take; an insertion that would
            grow it further raises :class:`~voxslam.core.errors.MapMemoryError` before
            allocating (the scans inserted before stay). ``None`` or 0: a quarter
            of this machine's RAM (:func:`default_memory_limit`). Free space fills
            ``1 / voxel_size**3`` cells per cubic metre the rays cross: a 4 x 4 x 3 m room
            holds 0.4 million cells at 5 cm, 48 million at 1 cm and 48 billion at 1 mm.

    Example::

        vmap = VoxelMap(voxel_size=0.05)
        vmap.insert(points_world, origin=pose[:3, 3], max_range=5.0)
        centres = vmap.occupied_centers()          # (M, 3) float64, metres
        vmap.state(query_points)                   # int8: 1 occupied, 0 free, -1 unknown
    """

    def __init__(self, voxel_size: float = 0.05, prob_hit: float = 0.7, prob_miss: float = 0.4,
                 clamp_min: float = 0.12, clamp_max: float = 0.97, occupancy_threshold: float = 0.5,
                 *, max_range: float | None = None, ray_casting: bool = True,
                 max_memory_gb: float | None = None):
        try:
            vs = float(voxel_size)
        except (TypeError, ValueError):
            raise InputError(f"VoxelMap: voxel_size must be a number of metres > 0, got {voxel_size!r}") from None
        if not (math.isfinite(vs) and vs > 0):
            raise InputError(f"VoxelMap: voxel_size must be a finite number of metres > 0, got {voxel_size!r}")
        self._voxel_size = vs
        self._inv = 1.0 / vs
        self._prob_hit = _check_probability("prob_hit", prob_hit, 0.5, 1.0)
        self._prob_miss = _check_probability("prob_miss", prob_miss, 0.0, 0.5)
        self._clamp_min = _check_probability("clamp_min", clamp_min, 0.0, 1.0)
        self._clamp_max = _check_probability("clamp_max", clamp_max, 0.0, 1.0)
        self._threshold = _check_probability("occupancy_threshold", occupancy_threshold, 0.0, 1.0)
        if not self._clamp_min < self._threshold < self._clamp_max:
            raise InputError("VoxelMap: clamp_min < occupancy_threshold < clamp_max must hold, got "
                             f"{clamp_min} / {occupancy_threshold} / {clamp_max}")
        self.max_range = max_range
        self.ray_casting = bool(ray_casting)
        try:
            gb = 0.0 if max_memory_gb is None else float(max_memory_gb)
        except (TypeError, ValueError):
            raise InputError(f"VoxelMap: max_memory_gb must be a number of GiB >= 0, got {max_memory_gb!r}") from None
        if not (math.isfinite(gb) and gb >= 0):
            raise InputError(f"VoxelMap: max_memory_gb must be a finite number of GiB >= 0 (0: a quarter of "
                             f"the RAM), got {max_memory_gb!r}")
        self.max_memory_bytes = int(gb * _GIB) if gb > 0 else default_memory_limit()
        self._l_hit = logit(self._prob_hit)
        self._l_miss = logit(self._prob_miss)
        self._l_min = logit(self._clamp_min)
        self._l_max = logit(self._clamp_max)
        self._l_thr = logit(self._threshold)
        self._store = BlockStorage()

    @classmethod
    def from_config(cls, map_config, max_range: float | None = None) -> "VoxelMap":
        """A map from a :class:`voxslam.core.config.MapConfig` and the ray cut ``max_range``
        (m; the config's ``sensor.max_range``; 0 = unlimited; ``None`` = the default sensor
        range :data:`voxslam.core.config.SENSOR_MAX_RANGE`)."""
        c = map_config
        max_range = SENSOR_MAX_RANGE if max_range is None else max_range
        return cls(c.voxel_size, c.prob_hit, c.prob_miss, c.clamp_min, c.clamp_max, c.occupancy_threshold,
                   max_range=max_range or None, ray_casting=c.ray_casting, max_memory_gb=c.max_memory_gb)

    # ---------------------------------------------------------------- parameters
    @property
    def voxel_size(self) -> float:
        """Cell edge length (m)."""
        return self._voxel_size

    @property
    def prob_hit(self) -> float:
        return self._prob_hit

    @property
    def prob_miss(self) -> float:
        return self._prob_miss

    @property
    def clamp_min(self) -> float:
        return self._clamp_min

    @property
    def clamp_max(self) -> float:
        return self._clamp_max

    @property
    def occupancy_threshold(self) -> float:
        return self._threshold

    @property
    def max_range(self) -> float | None:
        """Default ray cut of :meth:`insert` (m), ``None`` = unlimited."""
        return self._max_range

    @max_range.setter
    def max_range(self, value) -> None:
        self._max_range = self._check_max_range(value)

    def params(self) -> dict:
        """Constructor arguments that rebuild an empty map like this one."""
        return dict(voxel_size=self._voxel_size, prob_hit=self._prob_hit, prob_miss=self._prob_miss,
                    clamp_min=self._clamp_min, clamp_max=self._clamp_max,
                    occupancy_threshold=self._threshold, max_range=self._max_range,
                    ray_casting=self.ray_casting)

    @staticmethod
    def _check_max_range(value) -> float | None:
        if value is None:
            return None
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(f"max_range must be a number of metres >= 0 or None, got {value!r}") from None
        if math.isnan(v) or v < 0:
            raise InputError(f"max_range must be a number of metres >= 0 or None (unlimited), got {value!r}")
        return None if v == 0 or math.isinf(v) else v

    # ------------------------------------------------------------------ insertion
    def insert(self, points, origin, max_range: float | None = None) -> InsertStats:
        """Integrate one scan with ray casting.

        Args:
            points: (N, 3) float64 endpoints in the world frame (m); (H, W, 3) organized
                clouds are accepted. Rows with NaN/inf are dropped (they mark invalid pixels
                of depth images); rows exactly equal to ``origin`` are dropped (a zero-length
                ray has no direction). An empty cloud is a no-op.
            origin: (3,) sensor position in the world frame (m); must be finite.
            max_range: cut rays at this range (m); ``None`` uses the map's ``max_range``,
                0 or inf = unlimited. Endpoints farther than this only clear space.

        Returns:
            :class:`InsertStats` of the call.

        Raises:
            InputError: bad shapes, a non-finite origin, a negative ``max_range``, or a point
                outside the addressable range (+-2**23 cells from the world origin).
        """
        pts = as_points(points)
        o = self._as_origin(origin)
        limit = self._max_range if max_range is None else self._check_max_range(max_range)
        return self._integrate(pts, o, limit or 0.0, drop_origin=True, cast_rays=self.ray_casting)

    def insert_points(self, points) -> InsertStats:
        """Mark the cells of ``points`` (N, 3, world frame, m) occupied; no free space.

        Each cell gets at most one hit per call. Non-finite rows are dropped.
        """
        return self._integrate(as_points(points), np.zeros(3), 0.0, drop_origin=False, cast_rays=False)

    def _integrate(self, pts: np.ndarray, origin: np.ndarray, max_range: float, drop_origin: bool,
                   cast_rays: bool) -> InsertStats:
        stats, scan = self._prepare(pts, origin, max_range, drop_origin, cast_rays)
        if scan is None:
            return InsertStats(**stats)
        origin_grid, ends, hit, n, bounds = scan
        hits, misses = self._run(origin_grid, ends, hit, n, cast_rays, bounds)
        return InsertStats(**stats, hits=hits, misses=misses)

    def _prepare(self, pts: np.ndarray, origin: np.ndarray, max_range: float, drop_origin: bool,
                 cast_rays: bool):
        """Filter and scale one scan (see :func:`_kernels.prepare_scan`): ``(stats, scan)``
        with ``scan = (origin_grid, ends, hit, n, bounds)``, or ``None`` when nothing is
        left. Reads only the map's parameters (safe beside an insertion in another thread)."""
        n_in = len(pts)
        if n_in == 0:
            return {}, None
        pts = np.ascontiguousarray(pts)
        ends = np.empty((n_in, 3), dtype=np.float64)
        hit = np.empty(n_in, dtype=np.bool_)
        bounds = np.empty((2, 3), dtype=np.float64)
        n, n_bad, n_origin, n_cut = K.prepare_scan(pts, origin, self._inv, float(max_range), drop_origin,
                                                   ends, hit, bounds)
        stats = dict(points=n_in, used=n, dropped_nonfinite=n_bad, dropped_at_origin=n_origin, cut=n_cut)
        if n == 0:
            return stats, None
        if not (np.abs(bounds).max() < K.CELL_LIMIT - 1):
            reach = (K.CELL_LIMIT - 1) * self._voxel_size
            raise InputError(f"VoxelMap: points or origin farther than {reach:.4g} m from the world origin on "
                             f"some axis cannot be addressed at voxel size {self._voxel_size} m; use a larger "
                             "voxel size or a max_range")
        origin_grid = origin * self._inv
        if not cast_rays:
            n_cut = stats["cut"]
            stats["used"] = n - n_cut  # endpoints beyond max_range are not hits
        return stats, (origin_grid, ends, hit, n, bounds)

    # ------------------------------------------------- insertion in two steps
    def scan_cells(self, points, origin, max_range: float | None = None,
                   scratch: "ScanScratch | None" = None) -> "ScanCells":
        """The cells :meth:`insert` would update for this scan, without changing the map.

        ``vmap.apply_cells(vmap.scan_cells(points, origin))`` is :meth:`insert`, bit for bit
        (same cells, values, flags and block order); in between the map is not read, so the
        cells of several scans can be computed at the same time on other threads (the kernel
        releases the GIL) and applied afterwards in scan order. Only the map's parameters
        are read. With ``scratch`` (one per thread) its buffers are reused; the result is
        then valid until the next call with the same scratch.
        """
        pts = as_points(points)
        o = self._as_origin(origin)
        limit = self._max_range if max_range is None else self._check_max_range(max_range)
        cast = self.ray_casting
        stats, scan = self._prepare(pts, o, limit or 0.0, drop_origin=True, cast_rays=cast)
        if scan is None:
            return ScanCells(stats, cast, None, 0, None, None)
        origin_grid, ends, hit, n, bounds = scan
        lo = np.floor(bounds[0]).astype(np.int64) >> K.LEAF_BITS
        hi = np.floor(bounds[1]).astype(np.int64) >> K.LEAF_BITS
        size = hi - lo + 1
        if int(np.prod(size)) > _SCAN_BOX_MAX:  # a huge scan: inserted the classic way by apply_cells
            return ScanCells(stats, cast, None, 0, None, scan)
        scratch = ScanScratch() if scratch is None else scratch
        box = np.concatenate([lo, size]).astype(np.int64)
        while True:
            dense, order, marks = scratch.buffers(int(np.prod(size)))
            used, hits, misses = K.scan_cells(origin_grid, ends, hit, n, cast, box, dense, order, marks)
            if used >= 0:
                scratch.used = used
                break
            self._check_memory(scratch.bytes_after_grow(), "the scan's cells")
            scratch.grow()
        stats.update(hits=int(hits), misses=int(misses))
        return ScanCells(stats, cast, order, int(used), marks, None)

    def apply_cells(self, cells: "ScanCells") -> InsertStats:
        """Apply :meth:`scan_cells`' result (scans in the order they are to be inserted)."""
        if cells.fallback is not None:
            origin_grid, ends, hit, n, bounds = cells.fallback
            hits, misses = self._run(origin_grid, ends, hit, n, cells.cast_rays, bounds)
            return InsertStats(**cells.stats, hits=hits, misses=misses)
        if cells.order is None:
            return InsertStats(**cells.stats)
        store = self._store
        self._reserve(store.n_blocks + cells.used)
        store.scan += 1
        K.apply_cells(cells.order, cells.used, cells.marks, store.tkeys, store.tvals, store.shift, store.bkeys,
                      store.values, store.flags, store.stamp, store.nb, store.scan, self._l_hit, self._l_miss,
                      self._l_min, self._l_max)
        return InsertStats(**cells.stats)

    def _run(self, origin_grid, ends, hit, n, cast_rays, bounds) -> tuple[int, int]:
        store = self._store
        store.scan += 1
        box, dense = store.scan_cache(bounds, origin_grid)
        counters = np.zeros(2, dtype=np.int64)
        phase, start = 0, 0
        while True:
            phase, start = K.insert_scan(
                origin_grid, ends, hit, n, cast_rays, phase, start, dense, box,
                store.tkeys, store.tvals, store.shift, store.bkeys, store.values, store.flags, store.stamp,
                store.nb, store.scan, self._l_hit, self._l_miss, self._l_min, self._l_max, counters)
            if phase == 2:
                break
            self._reserve(2 * store.capacity)
        return int(counters[0]), int(counters[1])

    def _reserve(self, n_blocks: int) -> None:
        """Room for ``n_blocks`` blocks, within :attr:`max_memory_bytes` (the old and the
        grown arrays live side by side while the cells are copied)."""
        store = self._store
        capacity = store.grown_capacity(n_blocks)
        if capacity == store.capacity:
            return
        grown, what = bytes_for_capacity(capacity), f"{capacity:,} blocks of 8^3 cells"
        self._check_memory(store.memory_bytes() + grown, what)
        try:
            store.reserve(n_blocks)
        except MemoryError:
            raise self._memory_error(grown, what, "the system refused the allocation") from None

    def _check_memory(self, needed: int, what: str) -> None:
        if self.max_memory_bytes is not None and needed > self.max_memory_bytes:
            raise self._memory_error(needed, what, f"its limit is {self.max_memory_bytes / _GIB:.3g} GiB")

    def _memory_error(self, needed: int, what: str, why: str) -> MapMemoryError:
        room = 4.0 * 4.0 * 3.0 / self._voxel_size ** 3
        return MapMemoryError(
            f"VoxelMap: {what} at voxel size {self._voxel_size:g} m would take {needed / _GIB:.3g} GiB; {why} "
            f"(map.max_memory_gb, 0: a quarter of this machine's RAM). Free space fills 1/voxel_size^3 cells: a "
            f"4 x 4 x 3 m room is {room:.3g} cells at {self._voxel_size:g} m. Use a larger map.voxel_size (0.01 m "
            "and up for a room), map.ray_casting: false (endpoints only, no free space), or raise "
            "map.max_memory_gb. Nothing was allocated past the limit")

    def _as_origin(self, origin) -> np.ndarray:
        try:
            o = np.asarray(origin, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"origin must be a (3,) array of metres, got {origin!r}") from None
        if o.shape != (3,):
            raise InputError(f"origin must have 3 coordinates (m), got shape {np.shape(origin)}")
        if not np.isfinite(o).all():
            raise InputError(f"origin must be finite, got {o.tolist()}; check the pose of this scan")
        return o

    # -------------------------------------------------------------------- queries
    def keys(self, points) -> np.ndarray:
        """(N, 3) int64 cell keys ``floor(p / voxel_size)`` of finite (N, 3) points (m)."""
        pts = self._finite_queries(points)
        return np.floor(pts * self._inv).astype(np.int64)

    def centers(self, keys) -> np.ndarray:
        """(N, 3) float64 centres (m) of (N, 3) integer cell keys."""
        return (np.asarray(keys, dtype=np.float64) + 0.5) * self._voxel_size

    def _finite_queries(self, points) -> np.ndarray:
        pts = as_points(points, "query points")
        if not np.isfinite(pts).all():
            bad = int(np.count_nonzero(~np.isfinite(pts).all(axis=1)))
            raise InputError(f"query points must be finite; {bad} row(s) contain NaN or inf")
        return pts

    def _lookup(self, points) -> tuple[np.ndarray, np.ndarray]:
        pts = np.ascontiguousarray(self._finite_queries(points))
        known = np.empty(len(pts), dtype=bool)
        value = np.empty(len(pts), dtype=np.float32)
        s = self._store
        K.lookup(pts, self._inv, s.tkeys, s.tvals, s.shift, s.values, s.flags, known, value)
        return known, value

    def state(self, points) -> np.ndarray:
        """Occupancy state of the cells containing (N, 3) finite world points (m).

        Returns (N,) int8: 1 occupied, 0 free, -1 unknown (never observed, or exactly at
        the threshold).
        """
        known, value = self._lookup(points)
        out = (value > self._l_thr).astype(np.int8)
        out[~known | (value == self._l_thr)] = -1
        return out

    def log_odds(self, points) -> np.ndarray:
        """(N,) float32 log-odds of the cells of (N, 3) points; NaN for unknown cells."""
        known, value = self._lookup(points)
        return np.where(known, value, np.float32(np.nan)).astype(np.float32)

    def probability(self, points) -> np.ndarray:
        """(N,) float64 occupancy probability of the cells of (N, 3) points; NaN if unknown."""
        known, value = self._lookup(points)
        p = 1.0 - 1.0 / (1.0 + np.exp(value.astype(np.float64)))
        return np.where(known, p, np.nan)

    def _blocks_in(self, bbox_min, bbox_max, axis_layer=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices of in-use blocks meeting a cell-key box, and the box (lo, hi) itself."""
        big = np.int64(K.CELL_LIMIT)
        lo = np.full(3, -big, dtype=np.int64)
        hi = np.full(3, big, dtype=np.int64)
        if bbox_min is not None:
            bmin = self._box_corner(bbox_min, "bbox_min")
            lo = np.ceil(bmin * self._inv - 0.5).clip(-big, big).astype(np.int64)
        if bbox_max is not None:
            bmax = self._box_corner(bbox_max, "bbox_max")
            hi = np.floor(bmax * self._inv - 0.5).clip(-big, big).astype(np.int64)
        if axis_layer is not None:
            axis, layer = axis_layer
            lo[axis] = hi[axis] = layer
        n = self._store.n_blocks
        if bbox_min is None and bbox_max is None and axis_layer is None:
            return np.arange(n, dtype=np.int64), lo, hi
        coords = self._store.block_coords()
        sel = ((coords << K.LEAF_BITS) + K.LEAF_MASK >= lo).all(axis=1) & ((coords << K.LEAF_BITS) <= hi).all(axis=1)
        return np.flatnonzero(sel).astype(np.int64), lo, hi

    @staticmethod
    def _box_corner(value, name: str) -> np.ndarray:
        try:
            v = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be 3 coordinates (m), got {value!r}") from None
        if v.shape != (3,) or np.isnan(v).any():
            raise InputError(f"{name} must be 3 non-NaN coordinates (m), got {value!r}")
        return v

    def _collect(self, want: int, bbox_min=None, bbox_max=None, axis_layer=None):
        blocks, lo, hi = self._blocks_in(bbox_min, bbox_max, axis_layer)
        s = self._store
        return K.collect(blocks, s.bkeys, s.values, s.flags, self._l_thr, want, lo, hi)

    def occupied_centers(self, bbox_min=None, bbox_max=None) -> np.ndarray:
        """(M, 3) float64 centres (m) of the occupied cells (the ``bonxai_point_cloud_centers``).

        With ``bbox_min`` / ``bbox_max`` ((3,) m, world frame) only cells whose centre lies
        in that box are returned; blocks outside the box are skipped, so a crop around the
        current pose costs in proportion to the crop, not to the map. Order: deterministic
        (storage order), not sorted.
        """
        keys, _, _ = self._collect(1, bbox_min, bbox_max)
        return self.centers(keys)

    def free_centers(self, bbox_min=None, bbox_max=None) -> np.ndarray:
        """(M, 3) float64 centres (m) of the free cells (optionally cropped like
        :meth:`occupied_centers`)."""
        keys, _, _ = self._collect(0, bbox_min, bbox_max)
        return self.centers(keys)

    def cells(self, bbox_min=None, bbox_max=None) -> MapCells:
        """Every observed cell (optionally cropped) with its state and log-odds."""
        keys, states, log_odds = self._collect(2, bbox_min, bbox_max)
        return MapCells(keys=keys, states=states, log_odds=log_odds, centers=self.centers(keys))

    def iter_cells(self, blocks_per_chunk: int = 16384):
        """:meth:`cells` in chunks of at most ``blocks_per_chunk`` 8^3 blocks (storage order),
        a :class:`MapCells` each: the whole map's cells without holding them all at once
        (at 16384 blocks, at most 8.4 M cells, ~0.45 GB, a chunk)."""
        if blocks_per_chunk < 1:
            raise InputError(f"iter_cells: blocks_per_chunk must be >= 1, got {blocks_per_chunk}")
        _, lo, hi = self._blocks_in(None, None)
        s = self._store
        for start in range(0, s.n_blocks, int(blocks_per_chunk)):
            blocks = np.arange(start, min(s.n_blocks, start + int(blocks_per_chunk)), dtype=np.int64)
            keys, states, log_odds = K.collect(blocks, s.bkeys, s.values, s.flags, self._l_thr, 2, lo, hi)
            yield MapCells(keys=keys, states=states, log_odds=log_odds, centers=self.centers(keys))

    def counts(self) -> MapCounts:
        """Occupied / free / known cell counts."""
        s = self._store
        occ, free, neutral = K.count_states(s.values, s.flags, s.n_blocks, self._l_thr)
        return MapCounts(occupied=int(occ), free=int(free), known=int(occ + free + neutral))

    def __len__(self) -> int:
        """Number of observed (known) cells."""
        return self.counts().known

    def memory_bytes(self, used: bool = False) -> int:
        """Bytes allocated by the map's storage (cells in 8^3 blocks, block keys, hash
        table, per-scan cache; arrays grow by doubling). With ``used=True``: only what the
        blocks in use need (5 bytes per cell of every touched 8^3 block, plus keys and a
        hash table at load 1/2)."""
        return self._store.memory_bytes(used)

    @property
    def n_blocks(self) -> int:
        """Blocks of 8x8x8 cells in use."""
        return self._store.n_blocks

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Axis-aligned bounds (min corner, max corner) in metres of the observed cells, or None."""
        keys, _, _ = self._collect(2)
        if len(keys) == 0:
            return None
        return keys.min(axis=0) * self._voxel_size, (keys.max(axis=0) + 1) * self._voxel_size

    def slice(self, height: float, axis: str = "z", bbox_min=None, bbox_max=None) -> MapSlice:
        """The layer of cells containing coordinate ``height`` (m) along ``axis`` as an image.

        The image covers the observed cells of that layer (or the given box, (3,) m).
        """
        if axis not in _AXES:
            raise InputError(f"slice axis must be 'x', 'y' or 'z', got {axis!r}")
        a = _AXES[axis]
        h = float(height)
        if not math.isfinite(h):
            raise InputError(f"slice height must be finite, got {height!r}")
        layer = int(math.floor(h * self._inv))
        keys, states, _ = self._collect(2, bbox_min, bbox_max, axis_layer=(a, layer))
        box = None
        if bbox_min is not None and bbox_max is not None:
            _, lo3, hi3 = self._blocks_in(bbox_min, bbox_max)
            box = (lo3, hi3)
        return slice_from_cells(keys, states, self._voxel_size, h, axis, box=box)

    # --------------------------------------------------------------------- export
    def to_ply(self, path, bbox_min=None, bbox_max=None) -> Path:
        """Write the occupied centres as a binary PLY point cloud (x, y, z doubles, m)."""
        return write_ply(path, self.occupied_centers(bbox_min, bbox_max), "voxel map occupied cell centres (m)")

    def to_pointcloud2(self, *, stamp: float = 0.0, frame_id: str = "map", bbox_min=None, bbox_max=None,
                       typestore=None):
        """The occupied centres as a ``sensor_msgs/msg/PointCloud2`` (rosbags message), the
        equivalent of the thesis's ``bonxai_point_cloud_centers`` topic."""
        return encode_pointcloud2(self.occupied_centers(bbox_min, bbox_max), stamp=stamp, frame_id=frame_id,
                                  typestore=typestore)

    def save(self, path) -> Path:
        """Save the whole map (parameters and every cell, exactly) to one ``.vxm`` file."""
        return save_map(self, path)

    @classmethod
    def load(cls, path) -> "VoxelMap":
        """Load a map written by :meth:`save`; raises :class:`~voxslam.core.errors.MapError` on a
        missing, corrupted or wrong-version file."""
        return load_map(path, cls)

    def restore(self, path) -> None:
        """Replace this map's contents by a saved map; on any error this map is untouched."""
        other = self.load(path)
        self.__dict__.update(other.__dict__)

    # ---------------------------------------------------------------------- misc
    def clear(self) -> None:
        """Forget every cell (parameters are kept)."""
        self._store = BlockStorage()

    def copy(self) -> "VoxelMap":
        """An independent deep copy."""
        return _copy.deepcopy(self)

    def __repr__(self) -> str:
        c = self.counts()
        return (f"VoxelMap(voxel_size={self._voxel_size:g} m, occupied={c.occupied}, free={c.free}, "
                f"memory={self.memory_bytes() / 1e6:.1f} MB)")
