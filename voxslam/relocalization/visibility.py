"""Free-space check of a pose hypothesis: does the map put surfaces where the frame saw through?

A wrong global fix can still explain most of a frame's cells (a wall slid along itself, a
corner of another room), but from the wrong place the camera would have had to see *through*
map surfaces: map cells lying in front of what the frame measured along the same ray. At the
right pose such cells are rare (what moved, the map's own error). :class:`RangeImage` bins
a frame's rays by direction and keeps the nearest range per bin;
:meth:`RangeImage.violation` puts the map's cells in the sensor frame at the hypothesis and
counts, among the cells that fall in a bin with a measurement and are not hidden behind it
(occluded cells say nothing), those in front of the measured surface by more than a margin.

Directions are binned on a tangent plane around the frame's mean viewing direction (any
sensor-frame convention: optical z-forward or x-forward), :data:`BIN_DEG` per bin, within
:data:`MAX_OFF_AXIS_DEG` of it. Units: m; frames: ``points`` sensor frame, map cells map
frame, ``pose`` is ``map_T_sensor``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..core.errors import InputError

__all__ = ["RangeImage", "BIN_DEG", "MAX_OFF_AXIS_DEG", "MARGIN_CELLS", "MARGIN_FRACTION"]

BIN_DEG = 1.0              #: angular size of a direction bin (deg)
MAX_OFF_AXIS_DEG = 75.0    #: rays farther than this from the mean viewing direction are ignored
MARGIN_CELLS = 2.0         #: a map cell is "in front" beyond this many cells ...
MARGIN_FRACTION = 0.02     #: ... plus this fraction of the measured range (depth noise grows with range)
MAX_RAYS = 60000           #: the frame's points are thinned (evenly) to at most this many rays


def _frame_axes(direction_sum: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose third row is along ``direction_sum`` (the sum of the rays' unit
    directions; the optical axis when it vanishes)."""
    norm = np.linalg.norm(direction_sum)
    z = np.array([0.0, 0.0, 1.0]) if not norm > 1e-9 else direction_sum / norm
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


@nb.njit(cache=True)
def _rays(points: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rays (R, 3), ranges (R,), direction sum (3,))`` of the finite ``points[rows]`` at
    least 1 um from the sensor (float64)."""
    rays = np.empty((len(rows), 3))
    ranges = np.empty(len(rows))
    total = np.zeros(3)
    n = 0
    for row in rows:
        x, y, z = float(points[row, 0]), float(points[row, 1]), float(points[row, 2])
        r = np.sqrt(x * x + y * y + z * z)
        if not (np.isfinite(r) and r > 1e-6):
            continue
        rays[n, 0], rays[n, 1], rays[n, 2], ranges[n] = x, y, z, r
        total[0] += x / r
        total[1] += y / r
        total[2] += z / r
        n += 1
    return rays[:n], ranges[:n], total


@nb.njit(cache=True, inline="always")
def _bin(x: float, y: float, z: float, r: float, cos_max: float, step: float, half: int) -> tuple[int, int]:
    """The direction bin ``(row, column)`` of the ray ``(x, y, z)`` (axes frame, range ``r``)
    in a grid of ``2 half`` x ``2 half`` bins, ``(-1, -1)`` past :data:`MAX_OFF_AXIS_DEG` (or
    outside the grid: never for an angle below 90 deg)."""
    if not z > cos_max * r:
        return -1, -1
    a = int(np.floor(np.arctan2(x, z) / step)) + half
    b = int(np.floor(np.arctan2(y, z) / step)) + half
    if a < 0 or b < 0 or a >= 2 * half or b >= 2 * half:
        return -1, -1
    return a, b


@nb.njit(cache=True)
def _nearest_per_bin(local: np.ndarray, ranges: np.ndarray, cos_max: float, step: float, half: int) -> np.ndarray:
    """(2 half, 2 half) nearest range per direction bin (inf: no ray)."""
    grid = np.full((2 * half, 2 * half), np.inf)
    for i in range(len(ranges)):
        a, b = _bin(local[i, 0], local[i, 1], local[i, 2], ranges[i], cos_max, step, half)
        if a >= 0 and ranges[i] < grid[a, b]:
            grid[a, b] = ranges[i]
    return grid


@nb.njit(cache=True)
def _count_in_front(grid: np.ndarray, local: np.ndarray, max_range: float, cos_max: float, step: float,
                    half: int, margin_fixed: float, margin_fraction: float) -> tuple[int, int]:
    """``(in front, compared)`` of the map cells ``local`` (axes frame) against ``grid``."""
    front = compared = 0
    for i in range(len(local)):
        x, y, z = local[i, 0], local[i, 1], local[i, 2]
        r = np.sqrt(x * x + y * y + z * z)
        if max_range > 0 and not r < max_range:
            continue
        a, b = _bin(x, y, z, r, cos_max, step, half)
        if a < 0 or not np.isfinite(grid[a, b]):
            continue
        measured = grid[a, b]
        margin = margin_fixed + margin_fraction * measured
        if r < measured - margin:
            front += 1
            compared += 1
        elif abs(r - measured) <= margin:
            compared += 1
    return front, compared


class RangeImage:
    """The nearest measured range per direction bin of one frame.

    Args:
        points: (N, 3) sensor-frame points of the frame (m), e.g. ``Frame.points``.
        cell: the map's cell size (m), for the margin.

    Attributes:
        axes: (3, 3) rotation sensor -> bin frame (third row: the rays' mean direction).
        nearest: (2 H, 2 H) nearest range per direction bin (m; inf where no ray falls), the
            bins :data:`BIN_DEG` apart in each of the two angles about ``axes``' third row,
            H = ceil(90 deg / BIN_DEG).
    """

    def __init__(self, points: np.ndarray, cell: float) -> None:
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"a range image needs (N, 3) sensor-frame points, got shape {points.shape}")
        if points.dtype not in (np.float32, np.float64):
            points = points.astype(np.float64)
        rows = (np.linspace(0, len(points) - 1, MAX_RAYS).astype(np.int64) if len(points) > MAX_RAYS
                else np.arange(len(points)))
        rays, ranges, direction_sum = _rays(points, rows)
        self.cell = float(cell)
        self.axes = _frame_axes(direction_sum)
        self._bins = _bin_args()   # the binning it was built with, for violation()
        self.nearest = _nearest_per_bin(np.ascontiguousarray(rays @ self.axes.T), ranges, *self._bins)
        self._measured = int(np.count_nonzero(np.isfinite(self.nearest)))

    def __len__(self) -> int:
        """Direction bins holding a measurement."""
        return self._measured

    def violation(self, map_points: np.ndarray, pose: np.ndarray, max_range: float) -> tuple[float, int]:
        """``(fraction, compared)``: of the map cells (``map_points`` (M, 3), map frame) within
        ``max_range`` (m; 0 or less: no limit, as ``sensor.max_range``) of the sensor at ``pose``
        that fall in a measured bin and are not behind
        its surface, the fraction lying in front of it by more than the margin; ``compared``
        is how many were compared (0: no evidence, fraction 0)."""
        if len(self) == 0 or len(map_points) == 0:
            return 0.0, 0
        inverse = np.linalg.inv(np.asarray(pose, dtype=np.float64))
        # map -> sensor -> the bins' axes in one rotation (ranges do not change under it)
        rotation = self.axes @ inverse[:3, :3]
        local = np.ascontiguousarray(map_points @ rotation.T + self.axes @ inverse[:3, 3])
        front, compared = _count_in_front(self.nearest, local, float(max_range), *self._bins,
                                          MARGIN_CELLS * self.cell, MARGIN_FRACTION)
        return (front / compared if compared else 0.0), int(compared)


def _bin_args() -> tuple[float, float, int]:
    """``(cos of MAX_OFF_AXIS_DEG, BIN_DEG in rad, H)`` for the kernels, H = ceil(90 deg / BIN_DEG)."""
    if not (0.0 < MAX_OFF_AXIS_DEG < 90.0 and 0.0 < BIN_DEG <= 90.0):
        raise InputError(f"visibility: MAX_OFF_AXIS_DEG must lie in (0, 90) and BIN_DEG in (0, 90], got "
                         f"{MAX_OFF_AXIS_DEG} and {BIN_DEG}")
    half = int(np.ceil(90.0 / BIN_DEG))
    return float(np.cos(np.deg2rad(MAX_OFF_AXIS_DEG))), float(np.deg2rad(BIN_DEG)), half
