"""Numba kernels of the voxel map: block hash table, ray traversal, queries, extraction.

Storage (the Bonxai layout, flattened into numpy arrays):

- The grid is cut into *blocks* of ``8 x 8 x 8`` cells. Block ``(bx, by, bz)`` holds the
  cells ``(x, y, z)`` with ``x >> 3 == bx`` etc.; a cell's slot inside its block is
  ``local = (x & 7) << 6 | (y & 7) << 3 | (z & 7)``.
- ``values`` (float32, ``capacity * 512``) holds each cell's log-odds, ``flags`` (uint8,
  same size) bit 0 "known" (observed at least once) and bit 1 "updated in the current scan".
- A block's three coordinates are packed into one int64 key (21 bits each, offset
  ``2**20``); an open-addressing hash table (linear probing, Fibonacci hashing, load <= 1/2)
  maps a block key to its block index (``tkeys`` / ``tvals``; empty slot = ``EMPTY``).
- ``stamp[b]`` is the scan id that last touched block ``b``: the "updated in this scan" bits
  of a block are cleared lazily the first time a scan touches it, so no per-scan pass over
  the map is needed.

All coordinates given to the kernels are already in *grid units* (``p / voxel_size``), so
cell ``k`` spans ``[k, k + 1)`` on each axis and a cell key is ``floor`` of the coordinate.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LEAF_BITS = 3
LEAF_DIM = 1 << LEAF_BITS  # 8 cells per block edge
LEAF_MASK = LEAF_DIM - 1
LEAF_CELLS = LEAF_DIM**3  # 512 cells per block
KEY_BITS = 21
KEY_OFFSET = 1 << (KEY_BITS - 1)
KEY_FIELD = (1 << KEY_BITS) - 1
#: cell coordinates must lie in [-CELL_LIMIT, CELL_LIMIT) on every axis
CELL_LIMIT = KEY_OFFSET << LEAF_BITS
EMPTY = -1
#: boundary parameters closer than this are re-decided exactly (see insert_scan)
TIE_TOL = 1e-9

_FIB = np.uint64(0x9E3779B97F4A7C15)

FLAG_KNOWN = np.uint8(1)
FLAG_SCAN = np.uint8(2)
FLAG_CLEAR_SCAN = np.uint8(0xFD)


@njit(cache=True, inline="always")
def pack_block(bx, by, bz):
    return ((bx + KEY_OFFSET) << (2 * KEY_BITS)) | ((by + KEY_OFFSET) << KEY_BITS) | (bz + KEY_OFFSET)


@njit(cache=True, inline="always")
def _slot(key, shift):
    return np.int64((np.uint64(key) * _FIB) >> np.uint64(shift))


@njit(cache=True, inline="never")
def _get_block(key, tkeys, tvals, shift, bkeys, flags, stamp, nb, scan):
    """Block index of ``key``, created if new; clears its per-scan bits on first touch."""
    mask = tkeys.shape[0] - 1
    h = _slot(key, shift)
    while True:
        k = tkeys[h]
        if k == key:
            b = np.int64(tvals[h])
            break
        if k == EMPTY:
            b = nb[0]
            nb[0] = b + 1
            tkeys[h] = key
            tvals[h] = b
            bkeys[b] = key
            # values / flags of a never-used block are zero by construction (arrays are
            # allocated with np.zeros and blocks are never removed)
            break
        h = (h + 1) & mask
    if stamp[b] != scan:
        base = b * LEAF_CELLS
        for j in range(LEAF_CELLS):
            flags[base + j] &= FLAG_CLEAR_SCAN
        stamp[b] = scan
    return b


@njit(cache=True, inline="always")
def _local(x, y, z):
    return ((x & LEAF_MASK) << (2 * LEAF_BITS)) | ((y & LEAF_MASK) << LEAF_BITS) | (z & LEAF_MASK)


@njit(cache=True, inline="always")
def _axis_start(end_cell, cell, origin, direction, index_step):
    """One axis of a ray's traversal (grid units): ``(step sign, parameter of the first
    boundary, parameter per cell, flat-index step, in-block coordinate that means "just
    entered a new block")`` for a ray from ``origin`` (in ``cell``) towards ``end_cell``
    along ``direction``."""
    if end_cell > cell:
        return 1, (cell + 1 - origin) / direction, 1.0 / direction, index_step, 0
    if end_cell < cell:
        return -1, (cell - origin) / direction, -1.0 / direction, -index_step, LEAF_MASK
    return 0, np.inf, 0.0, 0, -1


@njit(cache=True, inline="always")
def _next_cell(x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, sx, sy, sz, dx, dy, dz, ix, iy, iz, bx, by, bz,
               o0, o1, o2, d0, d1, d2):
    """One step of the exact traversal (see :func:`insert_scan`): the cell ``(x, y, z)``,
    the steps left per axis and in all (``rx, ry, rz, rem``), the flat index ``idx`` and
    the boundary parameters ``tx, ty, tz`` after the step, and ``crossed`` (a new block was
    entered, or a tie was stepped: look block and slot up from scratch)."""
    inf = np.inf
    # the axis with the smallest boundary parameter. The parameters are accumulated
    # (fast); when two of them are within TIE_TOL the exact-tie path below decides with
    # freshly divided values instead.
    crossed = False
    tie = False
    if tx < ty:
        if tx < tz:
            if ty - tx > TIE_TOL and tz - tx > TIE_TOL:
                x += sx
                rx -= 1
                rem -= 1
                idx += ix
                tx = tx + dx if rx > 0 else inf
                crossed = (x & LEAF_MASK) == bx
            else:
                tie = True
        elif tz < tx and tx - tz > TIE_TOL and ty - tz > TIE_TOL:
            z += sz
            rz -= 1
            rem -= 1
            idx += iz
            tz = tz + dz if rz > 0 else inf
            crossed = (z & LEAF_MASK) == bz
        else:
            tie = True
    elif ty < tx:
        if ty < tz:
            if tx - ty > TIE_TOL and tz - ty > TIE_TOL:
                y += sy
                ry -= 1
                rem -= 1
                idx += iy
                ty = ty + dy if ry > 0 else inf
                crossed = (y & LEAF_MASK) == by
            else:
                tie = True
        elif tz < ty and tx - tz > TIE_TOL and ty - tz > TIE_TOL:
            z += sz
            rz -= 1
            rem -= 1
            idx += iz
            tz = tz + dz if rz > 0 else inf
            crossed = (z & LEAF_MASK) == bz
        else:
            tie = True
    elif tx == inf:
        # x and y are done: only z steps remain
        z += sz
        rz -= 1
        rem -= 1
        idx += iz
        tz = tz + dz if rz > 0 else inf
        crossed = (z & LEAF_MASK) == bz
    else:
        tie = True
    if tie:
        # (near-)tie: recompute every boundary parameter by division, so equal
        # crossings (an exact edge or corner) compare equal, and step every axis at
        # the minimum; then look block and slot up from scratch
        tx = ((x + (sx > 0)) - o0) / d0 if rx > 0 else inf
        ty = ((y + (sy > 0)) - o1) / d1 if ry > 0 else inf
        tz = ((z + (sz > 0)) - o2) / d2 if rz > 0 else inf
        t = min(tx, min(ty, tz))
        if tx == t:
            x += sx
            rx -= 1
            rem -= 1
            tx = ((x + (sx > 0)) - o0) / d0 if rx > 0 else inf
        if ty == t:
            y += sy
            ry -= 1
            rem -= 1
            ty = ((y + (sy > 0)) - o1) / d1 if ry > 0 else inf
        if tz == t:
            z += sz
            rz -= 1
            rem -= 1
            tz = ((z + (sz > 0)) - o2) / d2 if rz > 0 else inf
        crossed = True
    return x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, crossed


@njit(cache=True, nogil=True)
def prepare_scan(points, origin, inv, max_range, drop_origin, ends, hit, bounds):
    """Filter and scale one scan into grid units (one pass, no temporaries).

    Rows with a non-finite coordinate are dropped, and with ``drop_origin`` rows exactly
    equal to ``origin``; with ``max_range > 0`` endpoints farther than it are moved back
    onto the range sphere and flagged ``hit = False``. Kept rows are written, in order, to
    ``ends`` (grid units) and ``hit``; ``bounds`` receives the min / max grid coordinate per
    axis over the kept ends and ``origin * inv``. Returns ``(n_kept, n_nonfinite,
    n_at_origin, n_cut)``.
    """
    o0, o1, o2 = origin[0], origin[1], origin[2]
    limit2 = max_range * max_range
    k = 0
    n_bad = 0
    n_origin = 0
    n_cut = 0
    lo0, lo1, lo2 = o0 * inv, o1 * inv, o2 * inv
    hi0, hi1, hi2 = lo0, lo1, lo2
    for i in range(points.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            n_bad += 1
            continue
        d0, d1, d2 = p0 - o0, p1 - o1, p2 - o2
        r2 = d0 * d0 + d1 * d1 + d2 * d2
        if r2 == 0.0 and drop_origin:
            n_origin += 1
            continue
        h = True
        if max_range > 0.0 and r2 > limit2:
            s = max_range / math.sqrt(r2)
            p0, p1, p2 = o0 + d0 * s, o1 + d1 * s, o2 + d2 * s
            h = False
            n_cut += 1
        g0, g1, g2 = p0 * inv, p1 * inv, p2 * inv
        ends[k, 0], ends[k, 1], ends[k, 2] = g0, g1, g2
        hit[k] = h
        lo0, lo1, lo2 = min(lo0, g0), min(lo1, g1), min(lo2, g2)
        hi0, hi1, hi2 = max(hi0, g0), max(hi1, g1), max(hi2, g2)
        k += 1
    bounds[0, 0], bounds[0, 1], bounds[0, 2] = lo0, lo1, lo2
    bounds[1, 0], bounds[1, 1], bounds[1, 2] = hi0, hi1, hi2
    return k, n_bad, n_origin, n_cut


@njit(cache=True, nogil=True)
def insert_scan(origin, ends, hit, n, cast_rays, phase, start, dense, box,
                tkeys, tvals, shift, bkeys, values, flags, stamp, nb, scan,
                l_hit, l_miss, l_min, l_max, counters):
    """Integrate one scan (``ends[:n]``, grid units); resumable when storage must grow.

    Phase 0 applies a hit to the cell of every endpoint with ``hit[i]``; phase 1 (only when
    ``cast_rays``) walks every ray ``origin -> ends[i]`` (exact voxel traversal, see below)
    and applies a miss to each cell it passes through, from the origin cell up to but not
    including the cell of ``ends[i]``. Each cell changes at most once per scan (the scan
    bit), and endpoint cells are done first, so a cell hit in this scan is never cleared by
    it. Returns ``(phase, index)`` to resume from after growing, or ``(2, 0)`` when done.
    ``counters[0]`` / ``[1]`` count hit / miss updates.

    ``dense`` caches, for the blocks of the box ``box = (g0, g1, g2, gn0, gn1, gn2)``
    (block coordinates ``g + [0, gn)``), the block index already fetched in this scan
    (-1 = not yet), so a ray entering a block costs one array read; blocks outside the box
    go through the hash table. (The lookups are written out in the loops on purpose: a
    helper taking the storage arrays costs reference counting on every call.)

    Traversal (Amanatides & Woo, 1987): along ``origin + t * (end - origin)``, ``t_a`` is
    the parameter where the ray leaves the current cell on axis ``a``; step the axis with
    the smallest ``t_a``. The ``t_a`` are accumulated (``t_a += 1 / |d_a|``); whenever two
    are within ``TIE_TOL`` they are recomputed by division, ``t_a = (boundary_a - o_a) /
    d_a``, which is correctly rounded, so crossings that are mathematically equal compare
    equal. Equal ``t_a`` (the ray crosses an edge or corner exactly) step all those axes
    together, so cells the ray only touches in a point or along an edge are not visited.
    The number of steps per axis is fixed in advance from the end cell, so the walk always
    ends exactly in the end cell whatever the rounding.
    """
    g0, g1, g2, gn0, gn1, gn2 = box[0], box[1], box[2], box[3], box[4], box[5]
    limit = min(values.shape[0] // LEAF_CELLS, tkeys.shape[0] // 2)
    if phase == 0:
        hits = 0
        for i in range(start, n):
            if not hit[i]:
                continue
            if nb[0] + 1 > limit:
                counters[0] += hits
                return 0, i
            x = np.int64(math.floor(ends[i, 0]))
            y = np.int64(math.floor(ends[i, 1]))
            z = np.int64(math.floor(ends[i, 2]))
            u0, u1, u2 = (x >> LEAF_BITS) - g0, (y >> LEAF_BITS) - g1, (z >> LEAF_BITS) - g2
            if 0 <= u0 < gn0 and 0 <= u1 < gn1 and 0 <= u2 < gn2:
                j = (u0 * gn1 + u1) * gn2 + u2
                b = np.int64(dense[j])
                if b < 0:
                    b = _get_block(pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS),
                                   tkeys, tvals, shift, bkeys, flags, stamp, nb, scan)
                    dense[j] = b
            else:
                b = _get_block(pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS),
                               tkeys, tvals, shift, bkeys, flags, stamp, nb, scan)
            idx = b * LEAF_CELLS + _local(x, y, z)
            f = flags[idx]
            if not (f & FLAG_SCAN):
                v = values[idx] + l_hit if f & FLAG_KNOWN else l_hit
                values[idx] = v if v < l_max else l_max
                flags[idx] = f | FLAG_KNOWN | FLAG_SCAN
                hits += 1
        counters[0] += hits
        phase = 1
        start = 0
    if not cast_rays:
        return 2, 0
    o0, o1, o2 = origin[0], origin[1], origin[2]
    kx0 = np.int64(math.floor(o0))
    ky0 = np.int64(math.floor(o1))
    kz0 = np.int64(math.floor(o2))
    misses = 0
    for i in range(start, n):
        ex = np.int64(math.floor(ends[i, 0]))
        ey = np.int64(math.floor(ends[i, 1]))
        ez = np.int64(math.floor(ends[i, 2]))
        rx = abs(ex - kx0)
        ry = abs(ey - ky0)
        rz = abs(ez - kz0)
        rem = rx + ry + rz
        if rem == 0:
            continue  # the endpoint is in the origin cell: nothing to clear
        bound = (abs((ex >> LEAF_BITS) - (kx0 >> LEAF_BITS)) + abs((ey >> LEAF_BITS) - (ky0 >> LEAF_BITS))
                 + abs((ez >> LEAF_BITS) - (kz0 >> LEAF_BITS)) + 1)
        if nb[0] + bound > limit:
            counters[1] += misses
            return 1, i
        d0 = ends[i, 0] - o0
        d1 = ends[i, 1] - o1
        d2 = ends[i, 2] - o2
        x, y, z = kx0, ky0, kz0
        sx, tx, dx, ix, bx = _axis_start(ex, x, o0, d0, LEAF_DIM * LEAF_DIM)
        sy, ty, dy, iy, by = _axis_start(ey, y, o1, d1, LEAF_DIM)
        sz, tz, dz, iz, bz = _axis_start(ez, z, o2, d2, 1)
        crossed = True  # look the block up before the first visit
        idx = 0
        while True:
            if crossed:
                u0, u1, u2 = (x >> LEAF_BITS) - g0, (y >> LEAF_BITS) - g1, (z >> LEAF_BITS) - g2
                if 0 <= u0 < gn0 and 0 <= u1 < gn1 and 0 <= u2 < gn2:
                    j = (u0 * gn1 + u1) * gn2 + u2
                    b = np.int64(dense[j])
                    if b < 0:
                        b = _get_block(pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS),
                                       tkeys, tvals, shift, bkeys, flags, stamp, nb, scan)
                        dense[j] = b
                else:
                    b = _get_block(pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS),
                                   tkeys, tvals, shift, bkeys, flags, stamp, nb, scan)
                idx = b * LEAF_CELLS + _local(x, y, z)
            # visit: one miss per cell per scan, never on a cell hit in this scan
            f = flags[idx]
            if not (f & FLAG_SCAN):
                v = values[idx] + l_miss if f & FLAG_KNOWN else l_miss
                values[idx] = v if v > l_min else l_min
                flags[idx] = f | FLAG_KNOWN | FLAG_SCAN
                misses += 1
            # step to the next cell (exact ties, see _next_cell); a new block is looked up
            x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, crossed = _next_cell(
                x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, sx, sy, sz, dx, dy, dz, ix, iy, iz, bx, by, bz,
                o0, o1, o2, d0, d1, d2)
            if rem == 0:
                break  # reached the endpoint cell, which is not cleared
    counters[1] += misses
    return 2, 0


@njit(cache=True, nogil=True)
def scan_cells(origin, ends, hit, n, cast_rays, box, dense, order, marks):
    """The cells one scan updates, without touching a map (pure: scratch arrays only).

    The same cells, with the same rules, as :func:`insert_scan`: phase 0 marks the cell of
    every endpoint with ``hit[i]`` as a hit (1), phase 1 (with ``cast_rays``) walks every
    ray ``origin -> ends[i]`` with the same exact traversal and marks each cell it passes
    through, up to but not including the end cell, as a miss (2); a cell is marked at most
    once, hits first, so an endpoint cell of the scan is never a miss.

    Scratch storage, private to the call: ``dense`` (int32, ``gn0 * gn1 * gn2`` entries,
    all -1 on entry) maps each block of the box ``box = (g0, g1, g2, gn0, gn1, gn2)``, which
    must contain every cell of the scan (the origin's and the ends'), to its slot in
    ``order``; ``order`` receives the packed keys of the touched blocks in the order
    :func:`insert_scan` touches them first (so :func:`apply_cells` creates new blocks in the
    same order, i.e. with the same block indices); ``marks`` (uint8, zero on entry) holds
    ``512`` cells per slot. Returns ``(slots, hits, misses)``, or ``(-1, 0, 0)`` when
    ``order`` / ``marks`` have too few slots (grow them, reset them and call again).
    """
    g0, g1, g2, gn0, gn1, gn2 = box[0], box[1], box[2], box[3], box[4], box[5]
    cap = min(order.shape[0], marks.shape[0] // LEAF_CELLS)
    used = 0
    hits = 0
    for i in range(n):
        if not hit[i]:
            continue
        x = np.int64(math.floor(ends[i, 0]))
        y = np.int64(math.floor(ends[i, 1]))
        z = np.int64(math.floor(ends[i, 2]))
        j = (((x >> LEAF_BITS) - g0) * gn1 + ((y >> LEAF_BITS) - g1)) * gn2 + ((z >> LEAF_BITS) - g2)
        s = np.int64(dense[j])
        if s < 0:
            if used == cap:
                return -1, 0, 0
            s = used
            used += 1
            dense[j] = s
            order[s] = pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS)
        idx = s * LEAF_CELLS + _local(x, y, z)
        if marks[idx] == 0:
            marks[idx] = 1
            hits += 1
    if not cast_rays:
        return used, hits, 0
    o0, o1, o2 = origin[0], origin[1], origin[2]
    kx0 = np.int64(math.floor(o0))
    ky0 = np.int64(math.floor(o1))
    kz0 = np.int64(math.floor(o2))
    misses = 0
    for i in range(n):
        ex = np.int64(math.floor(ends[i, 0]))
        ey = np.int64(math.floor(ends[i, 1]))
        ez = np.int64(math.floor(ends[i, 2]))
        rx = abs(ex - kx0)
        ry = abs(ey - ky0)
        rz = abs(ez - kz0)
        rem = rx + ry + rz
        if rem == 0:
            continue
        d0 = ends[i, 0] - o0
        d1 = ends[i, 1] - o1
        d2 = ends[i, 2] - o2
        x, y, z = kx0, ky0, kz0
        sx, tx, dx, ix, bx = _axis_start(ex, x, o0, d0, LEAF_DIM * LEAF_DIM)
        sy, ty, dy, iy, by = _axis_start(ey, y, o1, d1, LEAF_DIM)
        sz, tz, dz, iz, bz = _axis_start(ez, z, o2, d2, 1)
        crossed = True
        idx = 0
        while True:
            if crossed:
                j = (((x >> LEAF_BITS) - g0) * gn1 + ((y >> LEAF_BITS) - g1)) * gn2 + ((z >> LEAF_BITS) - g2)
                s = np.int64(dense[j])
                if s < 0:
                    if used == cap:
                        return -1, 0, 0
                    s = used
                    used += 1
                    dense[j] = s
                    order[s] = pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS)
                idx = s * LEAF_CELLS + _local(x, y, z)
            if marks[idx] == 0:
                marks[idx] = 2
                misses += 1
            x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, crossed = _next_cell(  # the step of insert_scan
                x, y, z, rx, ry, rz, rem, idx, tx, ty, tz, sx, sy, sz, dx, dy, dz, ix, iy, iz, bx, by, bz,
                o0, o1, o2, d0, d1, d2)
            if rem == 0:
                break
    return used, hits, misses


@njit(cache=True, nogil=True)
def apply_cells(order, used, marks, tkeys, tvals, shift, bkeys, values, flags, stamp, nb, scan,
                l_hit, l_miss, l_min, l_max):
    """Apply the cells found by :func:`scan_cells` to a map, as :func:`insert_scan` does.

    Blocks are fetched (created when new) in ``order``, i.e. in the order insert_scan
    first touches them, so new blocks get the same indices; each marked cell gets one hit
    (mark 1, clamped at ``l_max``) or one miss (mark 2, clamped at ``l_min``) and the known
    and scan bits. The storage must have room for ``used`` more blocks.
    """
    for k in range(used):
        b = _get_block(order[k], tkeys, tvals, shift, bkeys, flags, stamp, nb, scan)
        base = b * LEAF_CELLS
        src = k * LEAF_CELLS
        for c in range(LEAF_CELLS):
            m = marks[src + c]
            if m == 0:
                continue
            idx = base + c
            f = flags[idx]
            if m == 1:
                v = values[idx] + l_hit if f & FLAG_KNOWN else l_hit
                values[idx] = v if v < l_max else l_max
            else:
                v = values[idx] + l_miss if f & FLAG_KNOWN else l_miss
                values[idx] = v if v > l_min else l_min
            flags[idx] = f | FLAG_KNOWN | FLAG_SCAN


@njit(cache=True)
def rehash(bkeys, nb, tkeys, tvals, shift):
    """Insert the first ``nb`` block keys into an empty table (``tkeys`` all EMPTY)."""
    mask = tkeys.shape[0] - 1
    for b in range(nb):
        key = bkeys[b]
        h = _slot(key, shift)
        while tkeys[h] != EMPTY:
            h = (h + 1) & mask
        tkeys[h] = key
        tvals[h] = b


@njit(cache=True)
def lookup(points, inv, tkeys, tvals, shift, values, flags, out_known, out_value):
    """Known flag and log-odds of the cells of (N, 3) finite points (m; ``inv`` = 1 / voxel).

    Points outside the addressable range read as unknown. (Probing is written out inline.)
    """
    mask = tkeys.shape[0] - 1
    last_key = np.int64(EMPTY)
    b = np.int64(-1)
    lim = CELL_LIMIT - 1
    for i in range(points.shape[0]):
        v0, v1, v2 = points[i, 0] * inv, points[i, 1] * inv, points[i, 2] * inv
        # range test on the floats: math.floor of a huge value overflows int64 (and wrapped to a
        # negative key that passed, so a point ~1e18 m away read as a free cell)
        if not (abs(v0) < lim and abs(v1) < lim and abs(v2) < lim):
            out_known[i] = False
            out_value[i] = 0.0
            continue
        x, y, z = np.int64(math.floor(v0)), np.int64(math.floor(v1)), np.int64(math.floor(v2))
        key = pack_block(x >> LEAF_BITS, y >> LEAF_BITS, z >> LEAF_BITS)
        if key != last_key:
            last_key = key
            h = _slot(key, shift)
            b = np.int64(-1)
            while True:
                k = tkeys[h]
                if k == key:
                    b = np.int64(tvals[h])
                    break
                if k == EMPTY:
                    break
                h = (h + 1) & mask
        if b < 0:
            out_known[i] = False
            out_value[i] = 0.0
            continue
        idx = b * LEAF_CELLS + _local(x, y, z)
        out_known[i] = (flags[idx] & FLAG_KNOWN) != 0
        out_value[i] = values[idx]


@njit(cache=True, inline="always")
def _cell_state(f, v, threshold):
    if not (f & FLAG_KNOWN):
        return -1
    if v > threshold:
        return 1
    if v < threshold:
        return 0
    return -1  # exactly at the threshold: no evidence either way


@njit(cache=True)
def count_states(values, flags, nb, threshold):
    """(occupied, free, known-at-threshold) cell counts over the first ``nb`` blocks."""
    occ = 0
    free = 0
    neutral = 0
    for i in range(nb * LEAF_CELLS):
        f = flags[i]
        if f & FLAG_KNOWN:
            v = values[i]
            if v > threshold:
                occ += 1
            elif v < threshold:
                free += 1
            else:
                neutral += 1
    return occ, free, neutral


@njit(cache=True)
def collect(blocks, bkeys, values, flags, threshold, want, lo, hi):
    """Cells of the listed blocks with state ``want`` (1, 0, or 2 = any known) in a key box.

    ``lo`` / ``hi`` are inclusive (3,) int64 cell-key bounds. Returns cell keys (K, 3)
    int64, their states (K,) int8 and log-odds (K,) float32, in block then slot order.
    """
    total = 0
    for j in range(blocks.shape[0]):
        base = blocks[j] * LEAF_CELLS
        for s in range(LEAF_CELLS):
            st = _cell_state(flags[base + s], values[base + s], threshold)
            if st < 0 and not (want == 2 and (flags[base + s] & FLAG_KNOWN)):
                continue
            if want != 2 and st != want:
                continue
            total += 1
    keys = np.empty((total, 3), dtype=np.int64)
    states = np.empty(total, dtype=np.int8)
    logodds = np.empty(total, dtype=np.float32)
    k = 0
    for j in range(blocks.shape[0]):
        b = blocks[j]
        base = b * LEAF_CELLS
        key = bkeys[b]
        bx = ((key >> (2 * KEY_BITS)) & KEY_FIELD) - KEY_OFFSET
        by = ((key >> KEY_BITS) & KEY_FIELD) - KEY_OFFSET
        bz = (key & KEY_FIELD) - KEY_OFFSET
        for s in range(LEAF_CELLS):
            f = flags[base + s]
            st = _cell_state(f, values[base + s], threshold)
            if st < 0 and not (want == 2 and (f & FLAG_KNOWN)):
                continue
            if want != 2 and st != want:
                continue
            x = (bx << LEAF_BITS) | (s >> (2 * LEAF_BITS))
            y = (by << LEAF_BITS) | ((s >> LEAF_BITS) & LEAF_MASK)
            z = (bz << LEAF_BITS) | (s & LEAF_MASK)
            if x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z < lo[2] or z > hi[2]:
                continue
            keys[k, 0], keys[k, 1], keys[k, 2] = x, y, z
            states[k] = st
            logodds[k] = values[base + s]
            k += 1
    return keys[:k], states[:k], logodds[:k]
