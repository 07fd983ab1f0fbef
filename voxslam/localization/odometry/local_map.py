"""The local map the odometry registers against: a voxel-hashed point map with normals.

KISS-ICP's idea (a hash map of voxels around the sensor, queried by the 27 neighbouring
cells) with what point-to-plane ICP needs: every occupied cell of edge ``voxel_size`` keeps
one point (the running mean of the points that fell into it, so repeated views average the
depth noise) and a unit normal from the covariance of the map points around it.

Voxel convention: Bonxai's, cell ``floor(p / voxel_size)`` (integer coordinates), the same
as :class:`voxslam.mapping.voxelmap.VoxelMap`. All points are in the world frame, metres.

The hashing kernels are compiled with numba (open addressing, linear probing, a
splitmix64 finaliser as hash) and release the GIL, so the frame reader and the reference
map's threads run beside them. The per-point passes of the plane field's residuals, of the
map's normals and of the novelty's nearest-point search run on all of numba's threads, in fixed tasks of
:data:`CHUNK` points, each point on its own; every sum over points is then taken in point
order on one thread, so the results are the same bits at any thread count (and the same as
a serial loop's). They are exported for the odometry:

- :func:`voxel_centroids` — voxel-grid downsampling (centroid per cell) fused with the
  range crop, one pass over the raw frame;
- :meth:`LocalMap.nearest` — nearest map point within the 27 neighbouring cells;
- :func:`point_to_plane_system` — the Gauss-Newton normal equations of robust
  point-to-plane ICP against the map;
- :func:`plane_field_system` — the same against the map's continuous plane field, with the
  photometric residual of its intensity field (each cell's mean luma and its tangent-plane
  gradient, :meth:`LocalMap.insert` with ``intensities``) when the points have a luma.
"""

from __future__ import annotations

import os

import numba as nb
import numpy as np

from ...core.errors import InputError


def _prefer_openmp() -> None:
    """Numba's threading layer for the parallel kernels: OpenMP, else numba's workqueue.
    Numba tries TBB first, and a process that has loaded Open3D has Open3D's bundled TBB
    (interface 12050), too old for numba: it warns on the first parallel kernel and falls
    back anyway. This order skips that try; ``NUMBA_THREADING_LAYER`` or
    ``NUMBA_THREADING_LAYER_PRIORITY`` set by the user are left alone. (The workqueue layer
    must not run kernels from two threads at once: the odometry calls them from the thread
    that steps it only.)"""
    if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
        nb.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


_prefer_openmp()

__all__ = [
    "LocalMap",
    "voxel_centroids",
    "point_to_plane_system",
    "plane_field_system",
    "KERNELS",
    "GRID_OFFSET",
    "GRID_EXTENT_CELLS",
    "CellCache",
]

#: Robust kernels understood by :func:`point_to_plane_system` (name -> kernel id).
KERNELS = {"none": 0, "huber": 1, "tukey": 2, "cauchy": 3}

#: Grid shift of the odometry's frame downsampling and local map (``weak_axes: smooth``), in cells (generic fractions: powers of
#: 1/phi). Depth cameras quantize depth (Kinect: disparity steps, mm in the PNGs), and on an
#: unshifted 5 cm grid many of those depth levels lie exactly on a cell face (z = k x 5 cm):
#: 5.8 % of the built-in sequence's points within 1 um of one. A point on a face changes its
#: cell, and so its centroid, with the last digit of its coordinates (10 um of jitter changed
#: ~3 % of a frame's cells); on the shifted grid quantized levels keep clear of the faces.
GRID_OFFSET = (0.381966, 0.236068, 0.145898)

#: points per task of the parallel per-point passes (:func:`_plane_field_terms`, :func:`_normals`, :func:`_nearest`):
#: a fixed split, so the work, not the thread count, decides the tasks
CHUNK = 256

_EMPTY = np.int64(-9223372036854775807)
_OFFSET = 1 << 20  # cell coordinates in [-2^20, 2^20) are packed into 21 bits each
#: the local map's cell coordinates must lie in [-GRID_EXTENT_CELLS, GRID_EXTENT_CELLS) on every
#: axis (21 bits each in a key: +-52 km at 5 cm cells)
GRID_EXTENT_CELLS = _OFFSET


# ---------------------------------------------------------------------- hashing kernels
@nb.njit(cache=True, inline="always")
def _key(ix, iy, iz):
    return ((ix + _OFFSET) << 42) | ((iy + _OFFSET) << 21) | (iz + _OFFSET)


@nb.njit(cache=True, inline="always")
def _hash(k, mask):
    h = np.uint64(k)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return np.int64(h & np.uint64(mask))


@nb.njit(cache=True, inline="always")
def _lookup(tkeys, tslot, k):
    mask = tkeys.shape[0] - 1
    h = _hash(k, mask)
    while True:
        kk = tkeys[h]
        if kk == k:
            return tslot[h]
        if kk == _EMPTY:
            return -1
        h = (h + 1) & mask


@nb.njit(cache=True, nogil=True)
def _voxel_keys(points, inv, off):
    out = np.empty(points.shape[0], np.int64)
    for i in range(points.shape[0]):
        out[i] = _key(np.int64(np.floor(points[i, 0] * inv + off[0])), np.int64(np.floor(points[i, 1] * inv + off[1])),
                      np.int64(np.floor(points[i, 2] * inv + off[2])))
    return out


@nb.njit(cache=True, nogil=True)
def _build_table(keys):
    cap = 16
    while cap < 2 * keys.shape[0] + 2:
        cap <<= 1
    mask = cap - 1
    tkeys = np.full(cap, _EMPTY, np.int64)
    tslot = np.full(cap, -1, np.int64)
    for i in range(keys.shape[0]):
        k = keys[i]
        h = _hash(k, mask)
        while tkeys[h] != _EMPTY and tkeys[h] != k:
            h = (h + 1) & mask
        tkeys[h] = k
        tslot[h] = i
    return tkeys, tslot


@nb.njit(cache=True, nogil=True)
def _table_lookup_many(tkeys, tslot, keys):
    out = np.empty(keys.shape[0], np.int64)
    for i in range(keys.shape[0]):
        out[i] = _lookup(tkeys, tslot, keys[i])
    return out


@nb.njit(cache=True, nogil=True)
def _voxel_centroids(points, voxel, min_range, max_range, off, values):
    n = points.shape[0]
    nv = values.shape[1]
    inv = 1.0 / voxel
    lo2 = min_range * min_range
    hi2 = max_range * max_range if max_range > 0.0 else 1e300
    keys = np.empty(n, np.int64)
    last = _EMPTY
    changes = 0
    for i in range(n):  # pass 1: cell keys, range crop; key changes bound the cell count
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        r2 = x * x + y * y + z * z
        if r2 >= lo2 and r2 <= hi2:  # False for NaN / inf
            k = _key(np.int64(np.floor(x * inv + off[0])), np.int64(np.floor(y * inv + off[1])),
                     np.int64(np.floor(z * inv + off[2])))
            if k != last:
                changes += 1
                last = k
            keys[i] = k
        else:
            keys[i] = _EMPTY
    cap = 16
    while cap < 2 * changes + 2:
        cap <<= 1
    mask = cap - 1
    tkeys = np.full(cap, _EMPTY, np.int64)
    tslot = np.empty(cap, np.int64)
    sums = np.zeros((changes, 3))
    vsums = np.zeros((changes, nv))
    vcnt = np.zeros((changes, nv), np.int64)
    cnt = np.zeros(changes, np.int64)
    m = 0
    last = _EMPTY
    s = -1
    ax = ay = az = 0.0
    ac = 0
    for i in range(n):  # pass 2: accumulate runs of equal keys (consecutive pixels), then hash
        k = keys[i]
        if k == _EMPTY:
            continue
        if k != last:
            if s >= 0:
                sums[s, 0] += ax
                sums[s, 1] += ay
                sums[s, 2] += az
                cnt[s] += ac
            ax = ay = az = 0.0
            ac = 0
            h = _hash(k, mask)
            while True:
                kk = tkeys[h]
                if kk == k:
                    s = tslot[h]
                    break
                if kk == _EMPTY:
                    tkeys[h] = k
                    tslot[h] = m
                    s = m
                    m += 1
                    break
                h = (h + 1) & mask
            last = k
        ax += points[i, 0]
        ay += points[i, 1]
        az += points[i, 2]
        ac += 1
        for v in range(nv):
            if values[i, v] == values[i, v]:  # a NaN value (unknown) is left out of its cell's mean
                vsums[s, v] += values[i, v]
                vcnt[s, v] += 1
    if s >= 0:
        sums[s, 0] += ax
        sums[s, 1] += ay
        sums[s, 2] += az
        cnt[s] += ac
    out = np.empty((m, 3))
    vout = np.empty((m, nv))
    for j in range(m):
        c = cnt[j]
        out[j, 0] = sums[j, 0] / c
        out[j, 1] = sums[j, 1] / c
        out[j, 2] = sums[j, 2] / c
        for v in range(nv):
            vout[j, v] = vsums[j, v] / vcnt[j, v] if vcnt[j, v] > 0 else np.nan
    return out, cnt[:m].copy(), vout


@nb.njit(cache=True, inline="always")
def _cell_of(x, y, z, inv, off):
    """The cell ``(ix, iy, iz)`` of point ``(x, y, z)`` on the grid of cell ``1 / inv`` shifted by
    ``off`` (cells), and the point's fractions ``(fx, fy, fz)`` within it, in [0, 1] (1.0 only by
    round-off, for a point a hair below a face)."""
    gx, gy, gz = x * inv + off[0], y * inv + off[1], z * inv + off[2]
    ix, iy, iz = np.int64(np.floor(gx)), np.int64(np.floor(gy)), np.int64(np.floor(gz))
    return ix, iy, iz, gx - ix, gy - iy, gz - iz


@nb.njit(cache=True, inline="always")
def _gap(f, d):
    """Distance, in cells, along one axis from a point at fraction ``f`` of its cell to the
    cell ``d`` cells over (0 for its own cell)."""
    if d > 0:
        return d - f
    if d < 0:
        return f - d - 1.0
    return 0.0


#: a neighbour cell is skipped only when its nearest face is farther than the search radius
#: by this much (cells^2): a margin over the round-off of the grid coordinates, so skipping
#: never drops a point the distance test would keep (the results are those of the full search)
_SKIP_MARGIN = 1e-6


@nb.njit(cache=True, inline="always")
def _closer(tkeys, tslot, map_pts, k, x, y, z, best, bi):
    """The map point of cell key ``k`` if it is closer to (x, y, z) than the current best
    (squared distance ``best``, slot ``bi``): returns the updated ``(best, bi)``."""
    s = _lookup(tkeys, tslot, k)
    if s >= 0:
        ex = map_pts[s, 0] - x
        ey = map_pts[s, 1] - y
        ez = map_pts[s, 2] - z
        d = ex * ex + ey * ey + ez * ez
        if d < best:
            return d, s
    return best, bi


@nb.njit(cache=True, inline="always")
def _search_outputs(n, voxel, max_dist):
    """``(1 / voxel, max_dist^2, idx, dist2)`` of a nearest-point search over ``n`` queries:
    ``idx`` all -1 (no match), ``dist2`` all infinite."""
    return 1.0 / voxel, max_dist * max_dist, np.full(n, -1, np.int64), np.full(n, np.inf)


@nb.njit(cache=True, nogil=True, parallel=True)
def _nearest(query, tkeys, tslot, map_pts, voxel, off, max_dist):
    """Nearest map point of every query within the 27 cells around it (squared distance below
    ``max_dist^2``); each query alone, on all threads (the same result at any thread count)."""
    n = query.shape[0]
    inv, md2, idx, dist2 = _search_outputs(n, voxel, max_dist)
    reach = md2 * inv * inv + _SKIP_MARGIN  # the search radius, in cells^2: farther cells are not looked up
    for task in nb.prange((n + CHUNK - 1) // CHUNK):
        for i in range(task * CHUNK, min(n, (task + 1) * CHUNK)):
            _nearest_one(i, query, tkeys, tslot, map_pts, inv, off, md2, reach, idx, dist2)
    return idx, dist2


@nb.njit(cache=True, inline="always")
def _nearest_one(i, query, tkeys, tslot, map_pts, inv, off, md2, reach, idx, dist2):
    """Query ``i`` of :func:`_nearest`: writes ``idx[i]``, ``dist2[i]`` when a map point is nearer
    than ``md2``; neighbour cells farther than ``reach`` (cells^2) are not looked up."""
    x, y, z = query[i, 0], query[i, 1], query[i, 2]
    ix, iy, iz, fx, fy, fz = _cell_of(x, y, z, inv, off)
    best = md2
    bi = -1
    for dx in range(-1, 2):
        ex = _gap(fx, dx) ** 2
        for dy in range(-1, 2):
            ey = ex + _gap(fy, dy) ** 2
            for dz in range(-1, 2):
                if ey + _gap(fz, dz) ** 2 > reach:  # no point of that cell can be within max_dist
                    continue
                best, bi = _closer(tkeys, tslot, map_pts, _key(ix + dx, iy + dy, iz + dz), x, y, z,
                                   best, bi)
    if bi >= 0:
        idx[i] = bi
        dist2[i] = best


@nb.njit(cache=True, nogil=True)
def _nearest_octant(query, tkeys, tslot, map_pts, voxel, off, max_dist):
    """As :func:`_nearest` over the 8 cells of the query's octant (its cell and the
    neighbours on the side of the nearer faces): finds every map point within half a
    cell, 3.4x fewer lookups than the full 27-cell search. One thread: its clouds (the
    coarse stage's) are small, and on the thread pool it ran slower (under cProfile, 2510 calls
    over 300 frames: 0.69 s on one thread, 1.20 s on two)."""
    n = query.shape[0]
    inv, md2, idx, dist2 = _search_outputs(n, voxel, max_dist)
    for i in range(n):
        x, y, z = query[i, 0], query[i, 1], query[i, 2]
        ix, iy, iz, fx, fy, fz = _cell_of(x, y, z, inv, off)
        sx = 1 if fx >= 0.5 else -1
        sy = 1 if fy >= 0.5 else -1
        sz = 1 if fz >= 0.5 else -1
        best = md2
        bi = -1
        for a in range(2):
            for b in range(2):
                for c in range(2):
                    best, bi = _closer(tkeys, tslot, map_pts, _key(ix + a * sx, iy + b * sy, iz + c * sz),
                                       x, y, z, best, bi)
        if bi >= 0:
            idx[i] = bi
            dist2[i] = best
    return idx, dist2


@nb.njit(cache=True, inline="always")
def _smallest_eigen(a00, a01, a02, a11, a12, a22):
    """Eigenvalues (ascending) and the unit eigenvector of the smallest one of a symmetric
    3x3 matrix, in closed form (trigonometric solution + cross products of rows)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    if p < 1e-30:
        return q, q, q, 0.0, 0.0, 1.0
    inv = 1.0 / p
    c00 = b00 * inv
    c11 = b11 * inv
    c22 = b22 * inv
    c01 = a01 * inv
    c02 = a02 * inv
    c12 = a12 * inv
    r = 0.5 * (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02))
    if r <= -1.0:
        phi = np.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = np.arccos(r) / 3.0
    e2 = q + 2.0 * p * np.cos(phi)
    e0 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    e1 = 3.0 * q - e2 - e0
    r0x, r0y, r0z = a00 - e0, a01, a02
    r1x, r1y, r1z = a01, a11 - e0, a12
    r2x, r2y, r2z = a02, a12, a22 - e0
    v0x, v0y, v0z = r0y * r1z - r0z * r1y, r0z * r1x - r0x * r1z, r0x * r1y - r0y * r1x
    v1x, v1y, v1z = r0y * r2z - r0z * r2y, r0z * r2x - r0x * r2z, r0x * r2y - r0y * r2x
    v2x, v2y, v2z = r1y * r2z - r1z * r2y, r1z * r2x - r1x * r2z, r1x * r2y - r1y * r2x
    d0 = v0x * v0x + v0y * v0y + v0z * v0z
    d1 = v1x * v1x + v1y * v1y + v1z * v1z
    d2 = v2x * v2x + v2y * v2y + v2z * v2z
    if d0 >= d1 and d0 >= d2 and d0 > 0.0:
        s = 1.0 / np.sqrt(d0)
        return e0, e1, e2, v0x * s, v0y * s, v0z * s
    if d1 >= d2 and d1 > 0.0:
        s = 1.0 / np.sqrt(d1)
        return e0, e1, e2, v1x * s, v1y * s, v1z * s
    if d2 > 0.0:
        s = 1.0 / np.sqrt(d2)
        return e0, e1, e2, v2x * s, v2y * s, v2z * s
    return e0, e1, e2, 0.0, 0.0, 1.0


@nb.njit(cache=True, nogil=True, parallel=True)
def _normals(which, map_pts, tkeys, tslot, voxel, off, radius, min_neighbors, viewpoint, normals, quality,
             map_int, grads):
    """Recompute the normals of map points ``which`` from map points within ``radius``; with
    ``map_int`` (one intensity per map point; empty: none) also their intensity gradients
    (:func:`_tangent_gradient`) into ``grads``, from the same neighbours. Each point's normal
    comes from the (unchanged) map points alone, so the points run in :data:`CHUNK` tasks on
    all threads."""
    inv = 1.0 / voxel
    r = int(np.ceil(radius * inv))
    rad2 = radius * radius
    reach = rad2 * inv * inv + _SKIP_MARGIN  # the radius, in cells^2: farther cells are not looked up
    colour = map_int.shape[0] > 0
    n = which.shape[0]
    for task in nb.prange((n + CHUNK - 1) // CHUNK):
        near = np.empty((2 * r + 1) ** 3, np.int64)
        a = np.empty((3, 3))
        b = np.empty(3)
        for w in range(task * CHUNK, min(n, (task + 1) * CHUNK)):
            i = which[w]
            x, y, z = map_pts[i, 0], map_pts[i, 1], map_pts[i, 2]
            ix, iy, iz, fx, fy, fz = _cell_of(x, y, z, inv, off)
            c = 0
            sx = sy = sz = sxx = sxy = sxz = syy = syz = szz = 0.0
            for dx in range(-r, r + 1):
                ex2 = _gap(fx, dx) ** 2
                for dy in range(-r, r + 1):
                    ey2 = ex2 + _gap(fy, dy) ** 2
                    for dz in range(-r, r + 1):
                        if ey2 + _gap(fz, dz) ** 2 > reach:  # the cell lies beyond the radius
                            continue
                        s = _lookup(tkeys, tslot, _key(ix + dx, iy + dy, iz + dz))
                        if s < 0:
                            continue
                        ex = map_pts[s, 0] - x
                        ey = map_pts[s, 1] - y
                        ez = map_pts[s, 2] - z
                        if ex * ex + ey * ey + ez * ez <= rad2:
                            near[c] = s
                            c += 1
                            sx += ex
                            sy += ey
                            sz += ez
                            sxx += ex * ex
                            sxy += ex * ey
                            sxz += ex * ez
                            syy += ey * ey
                            syz += ey * ez
                            szz += ez * ez
            if c < min_neighbors:
                quality[i] = 0.0
                continue
            mx, my, mz = sx / c, sy / c, sz / c
            e0, e1, e2, nx, ny, nz = _smallest_eigen(sxx / c - mx * mx, sxy / c - mx * my, sxz / c - mx * mz,
                                                     syy / c - my * my, syz / c - my * mz, szz / c - mz * mz)
            if nx * (viewpoint[0] - x) + ny * (viewpoint[1] - y) + nz * (viewpoint[2] - z) < 0.0:
                nx, ny, nz = -nx, -ny, -nz
            normals[i, 0] = nx
            normals[i, 1] = ny
            normals[i, 2] = nz
            quality[i] = (e1 - e0) / max(e2, 1e-30)  # planarity in [0, 1]
            if colour:
                _tangent_gradient(i, near, c, map_pts, map_int, nx, ny, nz, a, b, grads)


@nb.njit(cache=True, inline="always")
def _tangent_gradient(i, near, count, map_pts, map_int, nx, ny, nz, a, b, grads):
    """Intensity gradient of map point ``i`` on its tangent plane (normal ``n``; Park et al.'s
    eq. 10 over its ``count`` neighbours ``near``): the ``g`` with ``g . n = 0`` minimizing
    ``sum (I_j - I_i - g . d_j)^2``, ``d_j`` the neighbour's offset projected on the plane
    (1/m; zero without an intensity or two neighbours with one; neighbours without an
    intensity are left out). ``a`` (3x3) and ``b`` (3,) are scratch arrays."""
    grads[i, 0] = grads[i, 1] = grads[i, 2] = 0.0
    ii = map_int[i]
    if ii != ii:
        return
    x, y, z = map_pts[i, 0], map_pts[i, 1], map_pts[i, 2]
    a[:, :] = 0.0
    b[:] = 0.0
    c = 0
    for k in range(count):
        s = near[k]
        if s == i or map_int[s] != map_int[s]:
            continue
        ex = map_pts[s, 0] - x
        ey = map_pts[s, 1] - y
        ez = map_pts[s, 2] - z
        en = ex * nx + ey * ny + ez * nz
        ex -= en * nx
        ey -= en * ny
        ez -= en * nz
        di = map_int[s] - ii
        a[0, 0] += ex * ex
        a[0, 1] += ex * ey
        a[0, 2] += ex * ez
        a[1, 1] += ey * ey
        a[1, 2] += ey * ez
        a[2, 2] += ez * ez
        b[0] += ex * di
        b[1] += ey * di
        b[2] += ez * di
        c += 1
    if c < 2:
        return
    tr = a[0, 0] + a[1, 1] + a[2, 2]
    if tr <= 0.0:
        return
    a[1, 0] = a[0, 1]
    a[2, 0] = a[0, 2]
    a[2, 1] = a[1, 2]
    # the normal's direction pinned to zero, a tiny ridge for neighbours on one line
    a[0, 0] += tr * (nx * nx + 1e-3)
    a[1, 1] += tr * (ny * ny + 1e-3)
    a[2, 2] += tr * (nz * nz + 1e-3)
    a[0, 1] += tr * nx * ny
    a[1, 0] += tr * nx * ny
    a[0, 2] += tr * nx * nz
    a[2, 0] += tr * nx * nz
    a[1, 2] += tr * ny * nz
    a[2, 1] += tr * ny * nz
    g = np.linalg.solve(a, b)
    grads[i, 0] = g[0]
    grads[i, 1] = g[1]
    grads[i, 2] = g[2]


@nb.njit(cache=True, inline="always")
def _irls_weight(kernel, res, scale):
    """IRLS weight of residual ``res`` for kernel id ``kernel`` at ``scale`` (m); -1.0 when
    the kernel drops the pair (Tukey beyond its scale)."""
    a = abs(res)
    if kernel == 1:
        return 1.0 if a <= scale else scale / a
    if kernel == 2:
        if a >= scale:
            return -1.0
        u = 1.0 - (res / scale) ** 2
        return u * u
    if kernel == 3:
        return 1.0 / (1.0 + (res / scale) ** 2)
    return 1.0


@nb.njit(cache=True, inline="always")
def _accumulate(hess, grad, jac, px, py, pz, nx, ny, nz, w, res):
    """Add ``w J^T J`` and ``w J r`` of one residual with direction ``n`` at world point
    ``p`` (left increment: ``J = [p x n, n]``) to the upper triangle of ``hess`` and ``grad``."""
    jac[0] = py * nz - pz * ny
    jac[1] = pz * nx - px * nz
    jac[2] = px * ny - py * nx
    jac[3] = nx
    jac[4] = ny
    jac[5] = nz
    for a_ in range(6):
        grad[a_] += w * jac[a_] * res
        for b_ in range(a_, 6):
            hess[a_, b_] += w * jac[a_] * jac[b_]


@nb.njit(cache=True, inline="always")
def _new_system():
    """An empty 6-dof normal-equation system ``(H (6, 6), g (6,), J scratch (6,))``."""
    return np.zeros((6, 6)), np.zeros(6), np.empty(6)


@nb.njit(cache=True, inline="always")
def _symmetrize(hess):
    for a_ in range(6):
        for b_ in range(a_):
            hess[a_, b_] = hess[b_, a_]


@nb.njit(cache=True, nogil=True)
def _point_to_plane_system(src, rot, trans, idx, map_pts, map_nrm, map_var, kernel, scale, src_var, sigma_scale,
                           anisotropic, lat_var):
    hess, grad, jac = _new_system()
    cost = 0.0
    sq = 0.0
    n_in = 0
    for i in range(src.shape[0]):
        s = idx[i]
        if s < 0:
            continue
        px = rot[0, 0] * src[i, 0] + rot[0, 1] * src[i, 1] + rot[0, 2] * src[i, 2] + trans[0]
        py = rot[1, 0] * src[i, 0] + rot[1, 1] * src[i, 1] + rot[1, 2] * src[i, 2] + trans[1]
        pz = rot[2, 0] * src[i, 0] + rot[2, 1] * src[i, 1] + rot[2, 2] * src[i, 2] + trans[2]
        nx, ny, nz = map_nrm[s, 0], map_nrm[s, 1], map_nrm[s, 2]
        res = (px - map_pts[s, 0]) * nx + (py - map_pts[s, 1]) * ny + (pz - map_pts[s, 2]) * nz
        if anisotropic:  # the depth noise along the ray, projected on the normal, plus the lateral
            rx, ry, rz = px - trans[0], py - trans[1], pz - trans[2]
            rn = np.sqrt(rx * rx + ry * ry + rz * rz)
            c = (rx * nx + ry * ny + rz * nz) / rn if rn > 0.0 else 1.0
            var = src_var[i] * c * c + lat_var[i] + map_var[s]
        else:
            var = src_var[i] + map_var[s]
        if sigma_scale > 0.0:  # the kernel scale is sigma_scale residual standard deviations
            scale = sigma_scale * np.sqrt(var)
        w = _irls_weight(kernel, res, scale)
        if w < 0.0:
            continue
        w /= var
        _accumulate(hess, grad, jac, px, py, pz, nx, ny, nz, w, res)
        cost += w * res * res
        sq += res * res
        n_in += 1
    _symmetrize(hess)
    return hess, grad, cost, sq, n_in


@nb.njit(cache=True, inline="always")
def _blend_slope(use, values, mean, fx, fy, fz, inv, wsum, gx, gy, gz):
    """``(gx, gy, gz) + sum grad(w_c) (values_c - mean) / W`` over the cells ``use`` of the 8 around a point:
    how the trilinear weights ``w_c`` (position ``fx, fy, fz`` among the cell centres, cells of
    edge ``1 / inv``) move a blend ``sum w_c values_c / W`` with the point (world frame, per m),
    added term by term to the given start."""
    for j in range(8):
        if not use[j]:
            continue
        a, b, c = j >> 2, (j >> 1) & 1, j & 1
        wx = fx if a else 1.0 - fx
        wy = fy if b else 1.0 - fy
        wz = fz if c else 1.0 - fz
        e = (values[j] - mean) * inv / wsum
        gx += (1.0 if a else -1.0) * wy * wz * e
        gy += (1.0 if b else -1.0) * wx * wz * e
        gz += (1.0 if c else -1.0) * wx * wy * e
    return gx, gy, gz


#: what :func:`_plane_field_terms` kept of a point: nothing, its plane-field residual, or both residuals
_DROPPED, _GEOMETRIC, _BOTH = 0, 1, 2


@nb.njit(cache=True, nogil=True, parallel=True)
def _plane_field_terms(src, rot, trans, tkeys, tslot, map_pts, map_nrm, map_var, voxel, off, kernel, scale, src_var,
                       sigma_scale, anisotropic, lat_var, src_int, map_int, map_grad, int_var, int_scale,
                       int_kernel, cells):
    """The per-point half of :func:`_plane_field_system`, on all threads: every point's
    residuals, directions and weights, independent of the others. Returns ``(kept, geo,
    col)``: ``kept[i]`` one of ``_DROPPED``, ``_GEOMETRIC``, ``_BOTH``; ``geo[i]`` the world
    point, the plane field's gradient, IRLS weight and residual ``(px, py, pz, jx, jy, jz, w,
    res)``; ``col[i]`` the intensity field's ``(cx, cy, cz, wc, ires)``.

    ``cells`` ((n, 9) int64, :attr:`CellCache.rows`) carries each point's 8 surrounding map
    slots from one call to the next on the same map (the Gauss-Newton iterations): row ``i``
    holds the key of the point's lowest surrounding cell and the 8 slots, looked up again
    only when that cell changes (the hash lookups are most of a point's cost; the slots are
    the same either way)."""
    n = src.shape[0]
    colour = src_int.shape[0] > 0
    kept = np.zeros(n, np.int8)
    geo = np.empty((n, 8))
    col = np.empty((n, 5))
    inv = 1.0 / voxel
    for task in nb.prange((n + CHUNK - 1) // CHUNK):
        slots = np.empty(8, np.int64)
        wts = np.empty(8)
        dist = np.empty(8)
        use = np.empty(8, np.bool_)
        for i in range(task * CHUNK, min(n, (task + 1) * CHUNK)):
            px = rot[0, 0] * src[i, 0] + rot[0, 1] * src[i, 1] + rot[0, 2] * src[i, 2] + trans[0]
            py = rot[1, 0] * src[i, 0] + rot[1, 1] * src[i, 1] + rot[1, 2] * src[i, 2] + trans[1]
            pz = rot[2, 0] * src[i, 0] + rot[2, 1] * src[i, 1] + rot[2, 2] * src[i, 2] + trans[2]
            gx, gy, gz = px * inv + off[0] - 0.5, py * inv + off[1] - 0.5, pz * inv + off[2] - 0.5  # in units of cells, from cell centres
            ix, iy, iz = np.int64(np.floor(gx)), np.int64(np.floor(gy)), np.int64(np.floor(gz))
            fx, fy, fz = gx - ix, gy - iy, gz - iz
            # the 8 cells around the point (trilinear weights); the reference normal is the
            # present cell's of highest weight
            ref = -1
            best = 0.0
            base = _key(ix, iy, iz)
            if cells[i, 0] != base:
                for j in range(8):
                    cells[i, 1 + j] = _lookup(tkeys, tslot, _key(ix + (j >> 2), iy + ((j >> 1) & 1), iz + (j & 1)))
                cells[i, 0] = base
            for j in range(8):
                a, b, c = j >> 2, (j >> 1) & 1, j & 1
                s = cells[i, 1 + j]
                slots[j] = s
                wts[j] = (fx if a else 1.0 - fx) * (fy if b else 1.0 - fy) * (fz if c else 1.0 - fz)
                if s >= 0 and wts[j] > best:
                    best, ref = wts[j], s
            if ref < 0:
                continue
            rx0, ry0, rz0 = map_nrm[ref, 0], map_nrm[ref, 1], map_nrm[ref, 2]
            wsum = res = nx = ny = nz = mvar = 0.0
            for j in range(8):
                s = slots[j]
                if s < 0:
                    continue
                w = wts[j]
                ux, uy, uz = map_nrm[s, 0], map_nrm[s, 1], map_nrm[s, 2]
                if ux * rx0 + uy * ry0 + uz * rz0 < 0.0:  # normals of one surface, one orientation
                    ux, uy, uz = -ux, -uy, -uz
                d = (px - map_pts[s, 0]) * ux + (py - map_pts[s, 1]) * uy + (pz - map_pts[s, 2]) * uz
                dist[j] = d
                wsum += w
                res += w * d
                nx += w * ux
                ny += w * uy
                nz += w * uz
                mvar += w * map_var[s]
            if wsum <= 0.0:
                continue
            res /= wsum
            nx /= wsum
            ny /= wsum
            nz /= wsum
            mvar /= wsum
            # the exact gradient of r: the blended normal plus how the weights move with p
            # (sum grad(w_c) (d_c - r) / W): without it Gauss-Newton drifts along weakly
            # constrained directions, where the blend's slope is all the cost has
            for j in range(8):
                use[j] = slots[j] >= 0
            gx_, gy_, gz_ = _blend_slope(use, dist, res, fx, fy, fz, inv, wsum, 0.0, 0.0, 0.0)
            jx, jy, jz = nx + gx_, ny + gy_, nz + gz_
            if anisotropic:
                rx, ry, rz = px - trans[0], py - trans[1], pz - trans[2]
                rn = np.sqrt(rx * rx + ry * ry + rz * rz)
                nn = np.sqrt(nx * nx + ny * ny + nz * nz)
                cc = (rx * nx + ry * ny + rz * nz) / (rn * nn) if rn > 0.0 and nn > 0.0 else 1.0
                var = src_var[i] * cc * cc + lat_var[i] + mvar
            else:
                var = src_var[i] + mvar
            point_scale = sigma_scale * np.sqrt(var) if sigma_scale > 0.0 else scale
            w = _irls_weight(kernel, res, point_scale)
            if w < 0.0:
                continue
            wk = w  # the kernel's weight alone: the photometric residual fades with it
            w *= wsum / var  # support: a point at the edge of the map fades out instead of dropping
            geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], geo[i, 5], geo[i, 6], geo[i, 7] = px, py, pz, jx, jy, jz, w, res
            kept[i] = _GEOMETRIC
            if not colour or src_int[i] != src_int[i]:  # no colour, or this point's is unknown (NaN)
                continue
            # intensity field: the trilinear blend of the cells' linear models (cells without an
            # intensity left out), its residual against the point's intensity and its exact gradient
            isum = ival = cx_ = cy_ = cz_ = 0.0
            for j in range(8):
                s = slots[j]
                use[j] = s >= 0 and map_int[s] == map_int[s]
                if use[j]:
                    # cell c's linear model about its point: I_c + g_c . (p - q_c)
                    dist[j] = (map_int[s] + map_grad[s, 0] * (px - map_pts[s, 0]) + map_grad[s, 1] * (py - map_pts[s, 1])
                               + map_grad[s, 2] * (pz - map_pts[s, 2]))
                    isum += wts[j]
                    ival += wts[j] * dist[j]
                    cx_ += wts[j] * map_grad[s, 0]
                    cy_ += wts[j] * map_grad[s, 1]
                    cz_ += wts[j] * map_grad[s, 2]
            if isum <= 0.0:
                continue
            ival /= isum
            cx_, cy_, cz_ = _blend_slope(use, dist, ival, fx, fy, fz, inv, isum, cx_ / isum, cy_ / isum, cz_ / isum)
            ires = ival - src_int[i]
            wc = _irls_weight(int_kernel, ires, int_scale)
            if wc <= 0.0:
                continue
            wc *= wk * isum / int_var  # a point far off the surface (the kernel's edge) has no say on colour either
            col[i, 0], col[i, 1], col[i, 2], col[i, 3], col[i, 4] = cx_, cy_, cz_, wc, ires
            kept[i] = _BOTH
    return kept, geo, col


@nb.njit(cache=True, nogil=True)
def _plane_field_system(src, rot, trans, tkeys, tslot, map_pts, map_nrm, map_var, voxel, off, kernel, scale, src_var,
                        sigma_scale, anisotropic, lat_var, src_int, map_int, map_grad, int_var, int_scale,
                        int_kernel, cells):
    """As :func:`_point_to_plane_system`, with the residual of each point taken from the
    plane field (see :func:`plane_field_system`) instead of a matched map point; with
    ``src_int`` (one intensity per source point; empty: none) each kept point adds the
    residual of the map's intensity field (see :func:`plane_field_system`).

    The per-point terms come from :func:`_plane_field_terms` (parallel); they are summed here
    in point order, one thread, so the sums are the same bits at any thread count."""
    kept, geo, col = _plane_field_terms(src, rot, trans, tkeys, tslot, map_pts, map_nrm, map_var, voxel, off, kernel,
                                        scale, src_var, sigma_scale, anisotropic, lat_var, src_int, map_int, map_grad,
                                        int_var, int_scale, int_kernel, cells)
    hess, grad, jac = _new_system()
    cost = 0.0
    sq = 0.0
    n_in = 0
    for i in range(src.shape[0]):
        if kept[i] == _DROPPED:
            continue
        w, res = geo[i, 6], geo[i, 7]
        _accumulate(hess, grad, jac, geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], geo[i, 5], w, res)
        cost += w * res * res
        sq += res * res
        n_in += 1
        if kept[i] == _BOTH:
            wc, ires = col[i, 3], col[i, 4]
            _accumulate(hess, grad, jac, geo[i, 0], geo[i, 1], geo[i, 2], col[i, 0], col[i, 1], col[i, 2], wc, ires)
            cost += wc * ires * ires
    _symmetrize(hess)
    return hess, grad, cost, sq, n_in


# ----------------------------------------------------------------------- public wrappers
def _offset(offset) -> np.ndarray:
    off = np.asarray(offset, dtype=np.float64).reshape(-1)
    if off.shape != (3,) or not np.isfinite(off).all():
        raise InputError(f"grid offset must be 3 finite numbers (cells), got {offset!r}")
    return off


def _points(points: np.ndarray, what: str = "points") -> np.ndarray:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {pts.shape}")
    return pts


def voxel_centroids(points: np.ndarray, voxel_size: float, min_range: float = 0.0,
                    max_range: float = 0.0, offset=(0.0, 0.0, 0.0), values: np.ndarray | None = None):
    """Voxel-grid downsampling fused with a range crop, in one pass.

    Args:
        points: (N, 3) points in the sensor frame (m); non-finite rows are dropped.
        voxel_size: cell edge (m), > 0; cells are ``floor(p / voxel_size)``, or with
            ``offset`` ``floor((p + offset x voxel_size) / voxel_size)``.
        min_range, max_range: keep points whose distance to the origin lies in
            ``[min_range, max_range]`` (m); ``max_range <= 0`` disables the upper bound.
        offset: (3,) shift of the grid, in cells (:data:`GRID_OFFSET`: away from the
            faces quantized depth lands on). The centroids are of the unshifted points.
        values: optional (N,) or (N, K) per-point values (e.g. intensity) to average per
            cell as well (NaN values are left out; NaN where a cell has none).
    Returns:
        ``(centroids, counts)``: (M, 3) mean of the points of each occupied cell, in the
        order the cells are first met, and (M,) points per cell; with ``values`` also the
        (M,) or (M, K) mean of the values of each cell's points:
        ``(centroids, counts, means)``.

    Same operation as :func:`voxslam.localization.preprocess.downsample` (Open3D) with Bonxai's cell
    anchoring; about three times faster on a 640x480 depth frame because consecutive
    pixels mostly share a cell and are summed before the hash lookup.
    """
    if not voxel_size > 0:
        raise InputError(f"voxel_size must be > 0 m, got {voxel_size}")
    pts = _points(points)
    if values is None:
        vals = np.zeros((len(pts), 0))
    else:
        vals = np.asarray(values, dtype=np.float64)
        if vals.shape[:1] != (len(pts),) or vals.ndim > 2:
            raise InputError(f"values must have shape (N,) or (N, K) with N = {len(pts)} points, got {vals.shape}")
        vals = np.ascontiguousarray(vals.reshape(len(pts), 1 if vals.ndim == 1 else vals.shape[1]))  # (0,) too
    cent, counts, means = _voxel_centroids(pts, float(voxel_size), float(min_range), float(max_range),
                                           _offset(offset), vals)
    if values is None:
        return cent, counts
    return cent, counts, means.reshape((len(cent),) + np.shape(values)[1:])


def point_to_plane_system(points: np.ndarray, pose: np.ndarray, idx: np.ndarray, local_map: "LocalMap",
                          kernel: str, scale: float, variances: np.ndarray, map_variance: bool = True,
                          sigma_scale: float = 0.0, lateral_variances: np.ndarray | None = None):
    """Gauss-Newton normal equations of robust point-to-plane ICP.

    Residual of source point ``p`` (sensor frame) matched to map point ``q`` with normal
    ``n``: ``r = n . (R p + t - q)``; the increment ``xi = (omega, v)`` acts on the left,
    ``T <- [exp(omega) | v] T``, so ``J = [(R p + t) x n, n]``. Each residual is weighted
    by the robust kernel (IRLS weight at ``scale``, metres) divided by the residual's
    variance ``variances[i] + var(q)`` (m^2): the source point's (from the depth-noise
    model) plus, with ``map_variance``, the map point's (see :meth:`LocalMap.insert`);
    only the ratios of the weights matter. With ``sigma_scale > 0`` the kernel scale of each
    residual is ``sigma_scale`` times its standard deviation instead of ``scale``.

    With ``lateral_variances`` ((N,) m^2, e.g. :func:`voxslam.core.sensor.lateral_sigma`
    squared) the source point's variance is anisotropic: ``variances[i]`` is taken as the
    variance along the viewing ray (the depth noise), so its share along the normal is
    ``variances[i] cos^2(n, ray)``, plus the lateral variance: a surface seen at a grazing
    angle, whose depth noise runs mostly along it, counts more than one at the same depth
    facing the camera, up to the limit the lateral term sets (ray from the sensor position
    ``t`` to ``R p + t``).

    Returns:
        ``(H, g, cost, sum_sq, n_inliers)``: 6x6 ``sum w J^T J``, 6-vector ``sum w J r``, the
        weighted cost ``sum w r^2``, the unweighted ``sum r^2`` over the used pairs and how
        many pairs were used (the Tukey kernel drops pairs beyond ``scale``).
    """
    map_var = local_map.variances_view if map_variance else np.zeros(len(local_map.points_view))
    anisotropic = lateral_variances is not None
    return _point_to_plane_system(points, pose[:3, :3], pose[:3, 3], idx, local_map.points_view,
                                  local_map.normals_view, map_var, KERNELS[kernel], float(scale), variances,
                                  float(sigma_scale), anisotropic,
                                  np.ascontiguousarray(lateral_variances, dtype=np.float64) if anisotropic
                                  else variances)


def plane_field_system(points: np.ndarray, pose: np.ndarray, local_map: "LocalMap", kernel: str, scale: float,
                       variances: np.ndarray, map_variance: bool = True, sigma_scale: float = 0.0,
                       lateral_variances: np.ndarray | None = None, intensities: np.ndarray | None = None,
                       intensity_sigma: float = 0.02, intensity_scale: float = 0.1,
                       intensity_kernel: str = "cauchy", cells: np.ndarray | None = None):
    """Gauss-Newton normal equations of robust ICP against the map's plane field.

    :func:`point_to_plane_system` matches each point to one map point: the nearest, a
    choice that jumps when the point crosses the bisector of two map points, so the cost
    is piecewise and a last-digit change of the input can flip matches and move the
    optimum. Here the residual of a world point ``p = R s + t`` is instead the trilinear
    blend of the plane distances ``n_c . (p - q_c)`` of the (up to) 8 map cells whose
    centres surround it (cell ``c``'s point ``q_c`` and unit normal ``n_c``, normals flipped
    to agree with the highest-weight cell's), with weights ``w_c`` from the position of
    ``p`` among the cell centres: ``r(p) = sum w_c n_c . (p - q_c) / W``, ``W = sum w_c``
    over the cells present. ``r`` is continuous in ``p`` (a cell enters the blend at weight
    0), so the cost and its minimum move smoothly with the input. Gauss-Newton direction:
    the exact gradient of ``r``, the blended normal ``n = sum w_c n_c / W`` plus
    ``sum grad(w_c) (n_c . (p - q_c) - r) / W`` (``J = [p x grad r, grad r]``; with ``n``
    alone the iteration drifts along weakly constrained directions); variance:
    ``variances[i]`` (its share along ``n`` with ``lateral_variances``, see
    :func:`point_to_plane_system`) plus the blended map variance; IRLS weight: the kernel's at ``scale`` (metres, or ``sigma_scale`` standard
    deviations) times ``W / variance``, so points at the edge of the map fade out.

    With ``intensities`` ((N,) the points' intensities, luma in [0, 1]; NaN: none) every kept
    point also has a photometric residual, in the style of Park et al.'s coloured ICP (ICCV
    2017) but as continuous as the plane field: ``r_I(p) = I(p) - I_s`` with
    ``I(p) = sum w_c (I_c + g_c . (p - q_c)) / V``, the trilinear blend (the same weights
    ``w_c``, over the cells with an intensity, ``V = sum w_c``) of the map cells' linear
    models (mean intensity ``I_c`` and tangent-plane gradient ``g_c`` about the cell's point
    ``q_c``), minus the point's own intensity ``I_s`` (the mean over its frame cell, the same
    box filter). Its direction is the exact gradient ``sum w_c g_c / V + sum grad(w_c)
    (I_c + g_c . (p - q_c) - I(p)) / V``; its weight ``V / intensity_sigma^2`` times the
    ``intensity_kernel``'s IRLS weight at ``intensity_scale`` (luma) times the point's
    geometric kernel weight (a point leaving the surface loses its colour vote smoothly). It
    constrains what the geometry leaves free (a wall and the floor: the floor's tile edges, a
    painted band) with the information the colour actually has.

    ``cells``: a :class:`CellCache` of ``len(points)`` rows, passed to every call of one
    registration (the Gauss-Newton iterations): each point's surrounding cells are looked up
    again only when it moves into another cell, or all of them when the map changed since
    the last call. The results are the same bits with and without it.

    Returns:
        ``(H, g, cost, sum_sq, n_inliers)`` as :func:`point_to_plane_system`; a point counts
        when some map cell surrounds it and the kernel keeps it (``sum_sq`` and the count are
        the geometric residuals'; ``cost`` includes the photometric ones).
    """
    pts = _points(points)
    if intensities is None:
        src_int = np.zeros(0)
    else:
        src_int = np.ascontiguousarray(intensities, dtype=np.float64).reshape(-1)
        if len(src_int) != len(pts):
            raise InputError(f"intensities ({len(src_int)}) and points ({len(pts)}) differ in length")
    map_var = local_map.variances_view if map_variance else np.zeros(len(local_map.points_view))
    anisotropic = lateral_variances is not None
    tkeys, tslot = local_map._usable_tables
    return _plane_field_system(pts, pose[:3, :3], pose[:3, 3], tkeys, tslot, local_map.points_view,
                               local_map.normals_view, map_var, local_map.voxel_size, local_map.grid_offset,
                               KERNELS[kernel],
                               float(scale), variances, float(sigma_scale), anisotropic,
                               np.ascontiguousarray(lateral_variances, dtype=np.float64) if anisotropic
                               else variances, src_int, local_map.intensities_view, local_map.intensity_gradients_view,
                               float(intensity_sigma) ** 2, float(intensity_scale), KERNELS[intensity_kernel],
                               (CellCache(len(pts)) if cells is None else cells).rows_for(local_map, len(pts)))


class CellCache:
    """Scratch of :func:`plane_field_system` (``cells``): the 8 local-map slots around each
    of ``n_points`` points, kept from one call to the next. Row ``i`` holds the key of point
    ``i``'s lowest surrounding cell and the 8 slots (indices into the map's usable cells);
    every row is emptied when the map's cells changed since the last call (insert, removal,
    clear, or another map)."""

    def __init__(self, n_points: int) -> None:
        self.rows = np.empty((int(n_points), 9), np.int64)  # the slots are written before they are read
        self.rows[:, 0] = _EMPTY
        self._tables = None  # the map's usable-cell tables the rows refer to (kept alive: compared by identity)

    def rows_for(self, local_map: "LocalMap", n_points: int) -> np.ndarray:
        """The rows, valid for ``local_map``'s current cells."""
        if len(self.rows) != n_points:
            raise InputError(f"a CellCache of {len(self.rows)} points was given for {n_points} points: "
                             "make one per registration, CellCache(len(points))")
        if self._tables is not local_map._usable_tables:
            self.rows[:, 0] = _EMPTY
            self._tables = local_map._usable_tables
        return self.rows


# ---------------------------------------------------------------------------- the map
class LocalMap:
    """Voxel-hashed point map with normals around the sensor (world frame).

    Args:
        voxel_size: cell edge (m); one point per occupied cell.
        normal_radius: normals use the map points within this radius (m).
        min_normal_neighbors: cells with fewer map points in the radius get no normal
            (planarity 0) and are not used by point-to-plane ICP.
        max_averaged: a cell's point is the running mean of at most this many
            observations (later views refine it at weight ``1/max_averaged``); 1 keeps the
            first observation only.
        grid_offset: (3,) shift of the cell grid, in cells (:data:`GRID_OFFSET`, as the
            frame downsampling: the first frame's centroids lie on quantized depth levels).
    """

    def __init__(self, voxel_size: float, normal_radius: float, min_normal_neighbors: int = 5,
                 max_averaged: int = 20, grid_offset=(0.0, 0.0, 0.0)) -> None:
        if not voxel_size > 0 or not normal_radius > 0:
            raise InputError(f"local map needs voxel_size > 0 and normal_radius > 0 m, got "
                             f"{voxel_size} / {normal_radius}")
        self.voxel_size = float(voxel_size)
        self.normal_radius = float(normal_radius)
        self.min_normal_neighbors = int(min_normal_neighbors)
        self.max_averaged = max(1, int(max_averaged))
        #: (3,) shift of the cell grid in cells: cell ``floor(p / voxel_size + grid_offset)``
        self.grid_offset = _offset(grid_offset)
        self.clear()

    # ----------------------------------------------------------------- state
    def clear(self) -> None:
        """Forget every cell."""
        self._pts = np.zeros((0, 3))
        self._nrm = np.zeros((0, 3))
        self._quality = np.zeros(0)
        self._count = np.zeros(0, np.int64)
        self._var = np.zeros(0)
        self._int = np.zeros(0)  # mean intensity of each cell (NaN: none observed)
        self._grad = np.zeros((0, 3))  # its intensity gradient on the cell's tangent plane (1/m)
        self._keys = np.zeros(0, np.int64)
        self._seen = np.zeros(0, np.int64)  # insertion counter of each cell's last observation
        self._inserts = 0
        self._usable = np.zeros((0, 3))  # points of cells with a normal (ICP targets)
        self._usable_nrm = np.zeros((0, 3))
        self._usable_var = np.zeros(0)
        self._usable_int = np.zeros(0)
        self._usable_grad = np.zeros((0, 3))
        self._tables = _build_table(self._keys)
        self._usable_tables = _build_table(self._keys)

    def __len__(self) -> int:
        return len(self._pts)

    @property
    def points(self) -> np.ndarray:
        """(M, 3) map points (m), one per occupied cell; a copy."""
        return self._pts.copy()

    @property
    def normals(self) -> np.ndarray:
        """(M, 3) unit normals (zero where a cell has too few neighbours); a copy."""
        return self._nrm.copy()

    @property
    def planarity(self) -> np.ndarray:
        """(M,) planarity ``(l1 - l0) / l2`` of each cell's neighbourhood, 0 without a normal."""
        return self._quality.copy()

    @property
    def points_view(self) -> np.ndarray:
        """The ICP targets (cells with a normal), read-only view for the kernels."""
        return self._usable

    @property
    def normals_view(self) -> np.ndarray:
        return self._usable_nrm

    @property
    def variances_view(self) -> np.ndarray:
        return self._usable_var

    @property
    def intensities_view(self) -> np.ndarray:
        return self._usable_int

    @property
    def intensities(self) -> np.ndarray:
        """(M,) mean intensity of each cell (NaN where no intensity was given); a copy."""
        return self._int.copy()

    @property
    def intensity_gradients(self) -> np.ndarray:
        """(M, 3) intensity gradient of each cell on its tangent plane (1/m; zero without an
        intensity or a normal); a copy."""
        return self._grad.copy()

    @property
    def intensity_gradients_view(self) -> np.ndarray:
        return self._usable_grad

    @property
    def variances(self) -> np.ndarray:
        """(M,) variance (m^2) of each cell's point, from the variances given to :meth:`insert`."""
        return self._var.copy()

    # ---------------------------------------------------------------- update
    def insert(self, points_world: np.ndarray, origin: np.ndarray, variances: np.ndarray | None = None,
               intensities: np.ndarray | None = None) -> int:
        """Add a downsampled cloud (world frame) seen from ``origin`` (3,), metres.

        New cells take the point; known cells move their point towards it (running mean
        of at most ``max_averaged`` views). Normals of every touched cell are recomputed
        from the map around it and oriented towards ``origin``. ``variances`` (N,) are the
        points' variances (m^2, e.g. from the depth-noise model); each cell tracks the
        variance of its running mean (zeros when not given). ``intensities`` (N,) are the
        points' intensities (luma in [0, 1]; NaN values are left out); each cell keeps their
        running mean as its points (NaN until one is given), and its intensity gradient.

        Returns:
            The number of new cells.
        """
        pts = _points(points_world, "points_world")
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        if len(pts) == 0:
            return 0
        inv = 1.0 / self.voxel_size
        var = np.zeros(len(pts)) if variances is None else np.asarray(variances, dtype=np.float64).reshape(-1)
        if len(var) != len(pts):
            raise InputError(f"variances ({len(var)}) and points ({len(pts)}) differ in length")
        keys, inverse = np.unique(_voxel_keys(pts, inv, self.grid_offset), return_inverse=True)
        counts = np.bincount(inverse, minlength=len(keys)).astype(np.float64)
        pts = np.stack([np.bincount(inverse, weights=pts[:, j], minlength=len(keys)) for j in range(3)], axis=1)
        pts /= counts[:, None]  # mean of the cloud's points per map cell
        var = np.bincount(inverse, weights=var, minlength=len(keys)) / counts**2
        if intensities is None:
            inten = np.full(len(keys), np.nan)
        else:
            inten = np.asarray(intensities, dtype=np.float64).reshape(-1)
            if len(inten) != len(inverse):
                raise InputError(f"intensities ({len(inten)}) and points ({len(inverse)}) differ in length")
            known_int = ~np.isnan(inten)  # a NaN intensity (unknown) is left out of its cell's mean
            with np.errstate(invalid="ignore", divide="ignore"):
                inten = (np.bincount(inverse, weights=np.where(known_int, inten, 0.0), minlength=len(keys))
                         / np.bincount(inverse, weights=known_int.astype(np.float64), minlength=len(keys)))
        slots = _table_lookup_many(self._tables[0], self._tables[1], keys)
        known = slots >= 0
        self._inserts += 1
        self._seen[slots[known]] = self._inserts
        if known.any() and self.max_averaged > 1:
            s = slots[known]
            c = np.minimum(self._count[s], self.max_averaged - 1)
            self._pts[s] = (self._pts[s] * c[:, None] + pts[known]) / (c[:, None] + 1)
            self._var[s] = (self._var[s] * c**2 + var[known]) / (c + 1) ** 2
            old_int, new_int = self._int[s], inten[known]
            self._int[s] = np.where(np.isnan(old_int), new_int,
                                    np.where(np.isnan(new_int), old_int, (old_int * c + new_int) / (c + 1)))
            self._count[s] += 1
        n_new = int((~known).sum())
        start = len(self._pts)
        self._pts = np.vstack([self._pts, pts[~known]])
        self._keys = np.concatenate([self._keys, keys[~known]])
        self._count = np.concatenate([self._count, np.ones(n_new, np.int64)])
        self._seen = np.concatenate([self._seen, np.full(n_new, self._inserts, np.int64)])
        self._var = np.concatenate([self._var, var[~known]])
        self._int = np.concatenate([self._int, inten[~known]])
        self._grad = np.vstack([self._grad, np.zeros((n_new, 3))])
        self._nrm = np.vstack([self._nrm, np.zeros((n_new, 3))])
        self._quality = np.concatenate([self._quality, np.zeros(n_new)])
        self._tables = _build_table(self._keys)
        touched = np.concatenate([slots[known], np.arange(start, start + n_new)])
        _normals(touched, self._pts, self._tables[0], self._tables[1], self.voxel_size, self.grid_offset,
                 self.normal_radius, self.min_normal_neighbors, origin, self._nrm, self._quality,
                 self._int if intensities is not None else np.zeros(0), self._grad)
        self._refresh_targets()
        return n_new

    def remove_far(self, center: np.ndarray, radius: float) -> int:
        """Drop cells farther than ``radius`` (m) from ``center`` (3,); returns how many."""
        if len(self._pts) == 0 or not radius > 0:
            return 0
        keep = np.sum((self._pts - np.asarray(center, dtype=np.float64).reshape(3)) ** 2, axis=1) <= radius**2
        return self._keep(keep)

    def remove_unseen(self, max_age: int) -> int:
        """Drop cells that none of the last ``max_age`` inserted clouds observed (a sliding
        window over the insertions: the map holds only what recent views agree on);
        ``max_age <= 0`` keeps everything. Returns how many cells were dropped."""
        if len(self._pts) == 0 or max_age <= 0:
            return 0
        return self._keep(self._seen > self._inserts - int(max_age))

    def _keep(self, keep: np.ndarray) -> int:
        n_drop = int((~keep).sum())
        if n_drop:
            self._pts, self._nrm = self._pts[keep], self._nrm[keep]
            self._quality, self._count, self._keys = self._quality[keep], self._count[keep], self._keys[keep]
            self._var, self._seen, self._int = self._var[keep], self._seen[keep], self._int[keep]
            self._grad = self._grad[keep]
            self._tables = _build_table(self._keys)
            self._refresh_targets()
        return n_drop

    def _refresh_targets(self) -> None:
        usable = self._quality > 0
        self._usable = np.ascontiguousarray(self._pts[usable])
        self._usable_nrm = np.ascontiguousarray(self._nrm[usable])
        self._usable_var = np.ascontiguousarray(self._var[usable])
        self._usable_int = np.ascontiguousarray(self._int[usable])
        self._usable_grad = np.ascontiguousarray(self._grad[usable])
        self._usable_tables = _build_table(self._keys[usable])

    # ---------------------------------------------------------------- queries
    def nearest(self, query_world: np.ndarray, max_distance: float,
                octant: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Nearest ICP target (a cell with a normal) of each query point.

        Searches the 27 cells around each point (``octant=True``: the 8 cells on the side of
        the nearer cell faces, which holds every target within half a cell), so matches
        farther than one cell (half a cell) may be missed; pairs farther than
        ``max_distance`` (m) are not returned.

        Returns:
            ``(idx, dist)``: (N,) index into :attr:`points_view` (-1 = none) and (N,)
            distances (m, inf = none).
        """
        q = _points(query_world, "query_world")
        search = _nearest_octant if octant else _nearest
        idx, d2 = search(q, self._usable_tables[0], self._usable_tables[1], self._usable,
                         self.voxel_size, self.grid_offset, float(max_distance))
        return idx, np.sqrt(d2)

    def novelty(self, points_world: np.ndarray, match_distance: float) -> float:
        """Fraction of ``points_world`` with no map point within ``match_distance`` (m).

        1.0 for an empty map, NaN for an empty cloud (the thesis's novelty ratio, over all
        points of the downsampled cloud instead of a random sample).
        """
        pts = _points(points_world, "points_world")
        if len(pts) == 0:
            return float("nan")
        if len(self._pts) == 0:
            return 1.0
        idx, _ = _nearest(pts, self._tables[0], self._tables[1], self._pts, self.voxel_size, self.grid_offset,
                          float(match_distance))
        return float(np.count_nonzero(idx < 0) / len(pts))
