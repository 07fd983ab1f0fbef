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

import numpy as np

__all__ = ["RangeImage", "BIN_DEG", "MAX_OFF_AXIS_DEG", "MARGIN_CELLS", "MARGIN_FRACTION"]

BIN_DEG = 1.0              #: angular size of a direction bin (deg)
MAX_OFF_AXIS_DEG = 75.0    #: rays farther than this from the mean viewing direction are ignored
MARGIN_CELLS = 2.0         #: a map cell is "in front" beyond this many cells ...
MARGIN_FRACTION = 0.02     #: ... plus this fraction of the measured range (depth noise grows with range)
MAX_RAYS = 60000           #: the frame's points are thinned (evenly) to at most this many rays
_SPAN = 1 << 20            #: bin keys: (a + SPAN/2) * SPAN + (b + SPAN/2)


def _frame_axes(directions: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose third row is the mean of the unit ``directions``."""
    z = directions.mean(axis=0)
    norm = np.linalg.norm(z)
    z = np.array([0.0, 0.0, 1.0]) if norm < 1e-9 else z / norm
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


class RangeImage:
    """The nearest measured range per direction bin of one frame.

    Args:
        points: (N, 3) sensor-frame points of the frame (m), e.g. ``Frame.points``.
        cell: the map's cell size (m), for the margin.
    """

    def __init__(self, points: np.ndarray, cell: float) -> None:
        points = np.asarray(points, dtype=np.float64)
        if len(points) > MAX_RAYS:
            points = points[np.linspace(0, len(points) - 1, MAX_RAYS).astype(np.int64)]
        ranges = np.linalg.norm(points, axis=1)
        keep = np.isfinite(ranges) & (ranges > 1e-6)
        points, ranges = points[keep], ranges[keep]
        self.cell = float(cell)
        self.axes = _frame_axes(points / ranges[:, None]) if len(points) else np.eye(3)
        keys, ok = self._keys(points @ self.axes.T, ranges)
        keys, ranges = keys[ok], ranges[ok]
        order = np.lexsort((ranges, keys))
        keys, ranges = keys[order], ranges[order]
        first = np.r_[True, keys[1:] != keys[:-1]] if len(keys) else np.zeros(0, bool)
        self.keys, self.nearest = keys[first], ranges[first]

    def __len__(self) -> int:
        return len(self.keys)

    @staticmethod
    def _keys(local: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ok = local[:, 2] > np.cos(np.deg2rad(MAX_OFF_AXIS_DEG)) * ranges
        step = np.deg2rad(BIN_DEG)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.floor(np.arctan2(local[:, 0], local[:, 2]) / step)
            b = np.floor(np.arctan2(local[:, 1], local[:, 2]) / step)
        half = _SPAN // 2
        keys = np.where(ok, (a + half) * _SPAN + (b + half), -1).astype(np.int64)
        return keys, ok

    def violation(self, map_points: np.ndarray, pose: np.ndarray, max_range: float) -> tuple[float, int]:
        """``(fraction, compared)``: of the map cells (``map_points`` (M, 3), map frame) within
        ``max_range`` (m; 0 or less: no limit, as ``sensor.max_range``) of the sensor at ``pose``
        that fall in a measured bin and are not behind
        its surface, the fraction lying in front of it by more than the margin; ``compared``
        is how many were compared (0: no evidence, fraction 0)."""
        if len(self.keys) == 0 or len(map_points) == 0:
            return 0.0, 0
        inverse = np.linalg.inv(np.asarray(pose, dtype=np.float64))
        local = map_points @ inverse[:3, :3].T + inverse[:3, 3]
        ranges = np.linalg.norm(local, axis=1)
        if max_range > 0:
            near = ranges < max_range
            local, ranges = local[near], ranges[near]
        keys, ok = self._keys(local @ self.axes.T, ranges)
        slot = np.clip(np.searchsorted(self.keys, keys), 0, len(self.keys) - 1)
        hit = ok & (self.keys[slot] == keys)
        measured, mapped = self.nearest[slot[hit]], ranges[hit]
        margin = MARGIN_CELLS * self.cell + MARGIN_FRACTION * measured
        front = np.count_nonzero(mapped < measured - margin)
        compared = front + np.count_nonzero(np.abs(mapped - measured) <= margin)
        return (front / compared if compared else 0.0), int(compared)
