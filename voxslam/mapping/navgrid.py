"""A 2D occupancy grid for a ground robot, projected from the voxel map (issue 16).

Frames.

- *map*: the voxel map's frame, the localizer's (the first camera pose is the identity;
  camera optical axes: x right, y down, z forward). It is **not** gravity-aligned.
- *grid*: gravity-aligned and REP-103-like: z up (estimated, see below), x the first
  camera's viewing direction projected onto the horizontal (the robot's initial heading),
  y = z x x (left), origin on the floor straight below the first camera position. The 2D
  grid lies in its z = 0 plane; this is the frame ``map_server`` / Nav2 call ``map``.
  :attr:`OccupancyGrid2D.map_T_grid` is its pose in the map frame.

Up. A hand-held or robot-mounted camera is held roughly level, so ``-mean(camera y axis)``
over the trajectory is a first guess (:func:`camera_up`). A camera that looks down on
average tilts that guess by its mean pitch, so :func:`refine_up` then turns it, within
:data:`MAX_TILT_DEG`, to the direction along which the occupied cells pile up into the
sharpest layer (the floor, a table top or the ceiling: horizontal planes dominate indoor
scenes), and fits that layer's plane normal. A caller who knows up passes it explicitly.

Floor. The lowest layer of occupied cells holding at least :data:`FLOOR_PEAK_FRACTION` of
the fullest layer (:func:`floor_height`); heights are measured from it.

Cells (the projected map of octomap_server, plus the floor). A voxel's height is its
centre's grid z. Grid cell ``(row j, column i)`` covers grid x in ``[x0 + i r, x0 + (i+1) r)``
and y in ``[y0 + j r, y0 + (j+1) r)``, ``(x0, y0)`` = :attr:`OccupancyGrid2D.origin_xy`:

- occupied (100): an occupied voxel in its column within the band
  ``[min_height, max_height]`` above the floor;
- free (0): not occupied, and a free voxel in the band or an occupied floor voxel (height in
  ``[-voxel_size, min_height)``: observed ground, or something low enough to drive over);
- unknown (-1): nothing observed.

Every occupied voxel marks the cells under its eight octants (:func:`rasterize`), so no
obstacle voxel is lost and a thin horizontal obstacle in a tilted map has no holes; the
grid's x axis is a map axis projected, so free voxels, stacked over the band's many
layers, fill the free space without aliasing gaps.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.config import NAV_GRID_MAX_HEIGHT, NAV_GRID_MIN_HEIGHT
from ..core.errors import ConfigWarning, InputError
from ..core.fileio import atomic_write, atomic_write_text

__all__ = ["OccupancyGrid2D", "navigation_grid", "camera_up", "refine_up", "floor_height", "grid_frame",
           "rasterize", "grid_cells", "paint", "write_map_server", "pgm_bytes", "map_server_yaml", "UNKNOWN", "FREE", "OCCUPIED"]

#: ROS ``nav_msgs/OccupancyGrid`` cell values
UNKNOWN, FREE, OCCUPIED = -1, 0, 100
#: :func:`refine_up` turns the camera's up by at most this much (deg): a mean camera pitch
#: of up to 45 deg is corrected, while walls (90 deg from up) stay out of reach
MAX_TILT_DEG = 45.0
#: :func:`refine_up` searches directions on this coarse and then this fine grid (deg)
COARSE_STEP_DEG, FINE_STEP_DEG = 3.0, 0.5
#: :func:`refine_up` scores at most this many occupied cells (every k-th)
MAX_SAMPLES = 20000
#: :func:`refine_up` keeps the camera's up unless its best layer holds this fraction of the cells (a plane)
MIN_PLANE_FRACTION = 0.05
#: :func:`floor_height`: the floor layer holds at least this fraction of the fullest layer's cells
FLOOR_PEAK_FRACTION = 0.1
#: map_server trinary pixels (occupied, free, unknown) and thresholds; with ``negate: 0`` a pixel
#: reads as occupancy ``(255 - p) / 255``: 205 -> 0.196078..., just above ``free_thresh`` 0.196
#: (ROS 1 map_saver's value), so unknown reloads as unknown. Nav2's earlier default 0.25 would
#: reload it as free (ros-navigation/navigation2#5278).
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196


@dataclass(frozen=True)
class OccupancyGrid2D:
    """A 2D occupancy grid in a gravity-aligned grid frame (see the module docstring).

    Attributes:
        data: (height, width) int8, ROS values: -1 unknown, 0 free, 100 occupied.
            ``data[j, i]``: row j along grid y, column i along grid x; row 0 holds the
            origin cell (``nav_msgs/OccupancyGrid`` order, row-major from cell (0, 0)).
        resolution: cell edge (m).
        origin_xy: (2,) grid-frame x, y (m) of cell (0, 0)'s outer corner (map_server's origin).
        map_T_grid: (4, 4) pose of the grid frame in the map frame: the voxel map's
            (localizer) frame as built, or any frame after :meth:`transformed`.
        min_height, max_height: the obstacle band (m above the floor).
    """

    data: np.ndarray
    resolution: float
    origin_xy: np.ndarray
    map_T_grid: np.ndarray
    min_height: float
    max_height: float

    @property
    def width(self) -> int:
        """Cells along grid x."""
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        """Cells along grid y."""
        return int(self.data.shape[0])

    @property
    def origin(self) -> np.ndarray:
        """(4, 4) pose of cell (0, 0)'s outer corner in the map frame (``OccupancyGrid.info.origin``)."""
        corner = np.eye(4)
        corner[:2, 3] = self.origin_xy
        return self.map_T_grid @ corner

    @property
    def up(self) -> np.ndarray:
        """(3,) unit up direction in the map frame."""
        return self.map_T_grid[:3, 2].copy()

    @property
    def floor_height(self) -> float:
        """Height (m) of the floor along :attr:`up`, measured from the map frame's origin."""
        return float(self.map_T_grid[:3, 2] @ self.map_T_grid[:3, 3])

    def transformed(self, new_T_map: np.ndarray) -> "OccupancyGrid2D":
        """The same grid placed in another 3D frame, e.g. the ground-truth world:
        ``grid.transformed(world_T_map)``. Cells and the map_server files are unchanged."""
        return replace(self, map_T_grid=np.asarray(new_T_map, dtype=np.float64) @ self.map_T_grid)


# ----------------------------------------------------------------- up and the floor
def camera_up(poses) -> np.ndarray:
    """First guess of up (unit (3,), map frame): ``-mean`` of the cameras' y axes (image
    down) over ``poses`` ((N, 4, 4) ``map_T_camera``). No poses, or axes that cancel out:
    the map frame's ``-y`` (the first camera's image up)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    up = -poses[:, :3, 1].sum(axis=0) if len(poses) else np.zeros(3)
    norm = np.linalg.norm(up)
    return up / norm if norm > 1e-6 * max(len(poses), 1) else np.array([0.0, -1.0, 0.0])


def _perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _cap(center: np.ndarray, radius_deg: float, step_deg: float) -> np.ndarray:
    """(K, 3) unit directions within ``radius_deg`` of ``center`` on a ``step_deg`` grid
    (a square grid on the tangent plane), ``center`` first."""
    e1, e2 = _perpendicular_basis(center)
    step, radius = math.tan(math.radians(step_deg)), math.tan(math.radians(radius_deg))
    n = int(math.ceil(radius / step))
    a, b = np.meshgrid(np.arange(-n, n + 1) * step, np.arange(-n, n + 1) * step)
    keep = (a**2 + b**2 <= radius**2 + 1e-12) & ((a != 0) | (b != 0))
    dirs = center + a[keep, None] * e1 + b[keep, None] * e2
    dirs = np.vstack([center, dirs])
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _layer_counts(heights: np.ndarray, voxel_size: float) -> tuple[np.ndarray, float]:
    """Cells per one-voxel-thick layer, sliding by half a voxel: ``counts[k]`` holds the
    heights in ``[lo + k h, lo + (k + 2) h)`` with ``h = voxel_size / 2``; returns
    ``(counts, lo)``."""
    half = voxel_size / 2
    bins = np.floor(heights / half).astype(np.int64)
    first = int(bins.min())
    counts = np.bincount(bins - first, minlength=2)
    return counts[:-1] + counts[1:], first * half


def _plane_scores(points: np.ndarray, dirs: np.ndarray, voxel_size: float) -> np.ndarray:
    """For each direction, the most cells in one voxel-thick layer across it ((K,) int)."""
    half = voxel_size / 2
    scores = np.empty(len(dirs), dtype=np.int64)
    for start in range(0, len(dirs), 128):
        chunk = dirs[start:start + 128]
        bins = np.floor(points @ chunk.T / half).astype(np.int64)
        bins -= bins.min(axis=0)
        span = int(bins.max()) + 2
        flat = bins + np.arange(len(chunk)) * span
        counts = np.bincount(flat.ravel(), minlength=span * len(chunk)).reshape(len(chunk), span)
        scores[start:start + len(chunk)] = (counts[:, :-1] + counts[:, 1:]).max(axis=1)
    return scores


def refine_up(points, up, voxel_size: float) -> np.ndarray:
    """Up (unit (3,), map frame) turned onto the normal of the dominant horizontal plane.

    Args:
        points: (M, 3) occupied voxel centres, map frame (m).
        up: (3,) first guess (e.g. :func:`camera_up`).
        voxel_size: the map's cell edge (m): the thickness of a layer.

    Searches directions within :data:`MAX_TILT_DEG` of ``up`` (coarse, then fine) for the one
    whose voxel-thick layer holds the most cells, then fits a plane to that layer (least
    squares). Returns ``up`` unchanged when no layer holds :data:`MIN_PLANE_FRACTION` of the
    cells (no plane to trust).
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[:: max(1, math.ceil(len(pts) / MAX_SAMPLES))]
    if len(pts) < 3:
        return up
    best = up
    for radius, step in ((MAX_TILT_DEG, COARSE_STEP_DEG), (COARSE_STEP_DEG, FINE_STEP_DEG)):
        dirs = _cap(best, radius, step)
        scores = _plane_scores(pts, dirs, voxel_size)
        best = dirs[int(np.argmax(scores))]  # ties keep the earliest: the centre of the cap
    counts, lo = _layer_counts(pts @ best, voxel_size)
    if counts.max() < MIN_PLANE_FRACTION * len(pts):
        return up
    centre = lo + (int(np.argmax(counts)) + 1) * voxel_size / 2
    layer = pts[np.abs(pts @ best - centre) <= voxel_size]
    normal = np.linalg.eigh(np.cov(layer.T))[1][:, 0]  # smallest spread
    normal = normal if normal @ best > 0 else -normal
    return normal if normal @ best > math.cos(math.radians(COARSE_STEP_DEG)) else best


def floor_height(heights, voxel_size: float) -> float:
    """The floor's height (m) from occupied voxel centres' heights along up ((M,) m).

    The lowest voxel-thick layer that is a local maximum and holds at least
    :data:`FLOOR_PEAK_FRACTION` of the fullest layer's cells (sparse noise below the floor
    is skipped; a table top or the ceiling above it is not taken), refined to the median
    height of the cells within one voxel of it. ``nan`` for no heights.
    """
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    if len(h) == 0:
        return float("nan")
    counts, lo = _layer_counts(h, voxel_size)
    padded = np.concatenate([[-1], counts, [-1]])
    peaks = (counts >= FLOOR_PEAK_FRACTION * counts.max()) & (counts >= padded[:-2]) & (counts >= padded[2:])
    centre = lo + (int(np.argmax(peaks)) + 1) * voxel_size / 2
    return float(np.median(h[np.abs(h - centre) <= voxel_size]))


def grid_frame(up, floor: float, first_pose=None) -> np.ndarray:
    """``map_T_grid`` (4, 4): z = ``up`` (unit (3,), map frame), x = the first camera's
    viewing direction (its z axis; its image up, -y, when it looks straight down or up)
    projected onto the horizontal, y = z x x, origin at height ``floor`` (m, along up) below
    the first camera position. ``first_pose``: (4, 4) ``map_T_camera``, default identity."""
    z = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    pose = np.eye(4) if first_pose is None else np.asarray(first_pose, dtype=np.float64)
    x = None
    for axis in (pose[:3, 2], -pose[:3, 1], pose[:3, 0]):
        flat = axis - (axis @ z) * z
        if np.linalg.norm(flat) > 0.3:
            x = flat / np.linalg.norm(flat)
            break
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    position = pose[:3, 3]
    out[:3, 3] = position - (position @ z - floor) * z
    return out


# ------------------------------------------------------------------------ the cells
def rasterize(centers, states, map_T_grid, *, voxel_size: float, resolution: float, min_height: float,
              max_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Project voxels into grid cells: ``(data (H, W) int8, origin_xy (2,) m)``.

    Args:
        centers: (M, 3) voxel centres, map frame (m); states: (M,) int8, 1 occupied, 0 free
            (others ignored), as :class:`~voxslam.mapping.voxelmap.MapCells`.
        map_T_grid: (4, 4) the grid frame (z = up, floor at z = 0).
        voxel_size, resolution: the map's and the grid's cell edges (m).
        min_height, max_height: the obstacle band (m above the floor).

    A free voxel counts at its centre. An occupied voxel counts at the centres of its eight
    half-size octants: in a map frame tilted against the floor, a thin horizontal surface
    (a table top, the floor) is a staircase of voxels whose centres alone would leave every
    few grid cells empty. The grid spans the cells that got a state; with none, one unknown
    cell at the origin.
    """
    free_cells, occupied_cells = grid_cells(centers, states, map_T_grid, voxel_size=voxel_size,
                                            resolution=resolution, min_height=min_height, max_height=max_height)
    return paint(free_cells, occupied_cells, resolution)


def grid_cells(centers, states, map_T_grid, *, voxel_size: float, resolution: float, min_height: float,
               max_height: float) -> tuple[np.ndarray, np.ndarray]:
    """The grid cells ``(free, occupied)`` ((K, 2) int64 each, unique) that voxels give, as
    :func:`rasterize` counts them (arguments as there); :func:`paint` makes the grid. Chunks of
    a map's voxels may be taken one at a time and their cells concatenated."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    states = np.asarray(states).reshape(-1)
    rotation = map_T_grid[:3, :3]
    local = (centers - map_T_grid[:3, 3]) @ rotation
    occupied_local = local[states == 1]
    octants = (np.array(list(itertools.product((-0.25, 0.25), repeat=3))) * voxel_size) @ rotation
    free_parts, occupied_parts = [local[(states == 0) & _in_band(local, min_height, max_height)]], []
    for offset in octants:
        sample = occupied_local + offset
        occupied_parts.append(sample[_in_band(sample, min_height, max_height)])
        free_parts.append(sample[(sample[:, 2] >= -voxel_size) & (sample[:, 2] < min_height)])  # the floor
    free_cells = np.floor(np.concatenate(free_parts)[:, :2] / resolution).astype(np.int64)
    occupied_cells = np.floor(np.concatenate(occupied_parts)[:, :2] / resolution).astype(np.int64)
    return np.unique(free_cells, axis=0), np.unique(occupied_cells, axis=0)


def paint(free_cells: np.ndarray, occupied_cells: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """``(data (H, W) int8, origin_xy (2,) m)`` of the grid spanning ``free_cells`` and
    ``occupied_cells`` ((K, 2) int64 grid cell indices; occupied wins); with none, one unknown
    cell at the origin."""
    free_cells = np.asarray(free_cells, dtype=np.int64).reshape(-1, 2)
    occupied_cells = np.asarray(occupied_cells, dtype=np.int64).reshape(-1, 2)
    known = np.concatenate([free_cells, occupied_cells])
    if len(known) == 0:
        return np.full((1, 1), UNKNOWN, dtype=np.int8), np.zeros(2)
    lo, hi = known.min(axis=0), known.max(axis=0)
    data = np.full((int(hi[1] - lo[1]) + 1, int(hi[0] - lo[0]) + 1), UNKNOWN, dtype=np.int8)
    for cells, value in ((free_cells, FREE), (occupied_cells, OCCUPIED)):  # occupied wins
        data[cells[:, 1] - lo[1], cells[:, 0] - lo[0]] = value
    return data, lo * float(resolution)


def _in_band(local: np.ndarray, min_height: float, max_height: float) -> np.ndarray:
    return (local[:, 2] >= min_height) & (local[:, 2] <= max_height)


def navigation_grid(vmap, poses=None, *, min_height: float = NAV_GRID_MIN_HEIGHT,
                    max_height: float = NAV_GRID_MAX_HEIGHT, up=None, resolution: float | None = None
                    ) -> OccupancyGrid2D:
    """The 2D navigation grid of a voxel map.

    Args:
        vmap: a :class:`~voxslam.mapping.voxelmap.VoxelMap` (map frame).
        poses: (N, 4, 4) camera poses ``map_T_camera`` of the run (the map's frame); they
            give the first guess of up and the grid frame's origin and heading. ``None``:
            the identity (the localizer's first pose).
        min_height, max_height: the obstacle band (m above the floor), ``0 <= min < max``.
        up: (3,) up in the map frame, to skip the estimate (:func:`camera_up`,
            :func:`refine_up`).
        resolution: grid cell edge (m), at least the voxel size (finer would leave holes
            between projected voxel centres); default the voxel size.
    Returns:
        An :class:`OccupancyGrid2D` in the map frame. An empty map gives one unknown cell.
    """
    if not (0.0 <= min_height < max_height):
        raise InputError(f"navigation_grid: need 0 <= min_height < max_height (m), got {min_height} / {max_height}")
    resolution = vmap.voxel_size if resolution is None else float(resolution)
    if not resolution >= vmap.voxel_size * (1 - 1e-9):
        raise InputError(f"navigation_grid: resolution must be at least the voxel size {vmap.voxel_size} m "
                         f"(finer cells would leave holes between voxel centres), got {resolution}")
    poses = np.eye(4)[None] if poses is None or len(poses) == 0 else np.asarray(poses, dtype=np.float64)
    occupied = vmap.occupied_centers()
    if up is None:
        up = refine_up(occupied, camera_up(poses), vmap.voxel_size)
    up = np.asarray(up, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(up)) and np.linalg.norm(up) > 0):
        raise InputError(f"navigation_grid: up must be a finite non-zero 3-vector, got {up}")
    up = up / np.linalg.norm(up)
    floor = floor_height(occupied @ up, vmap.voxel_size)
    if not math.isfinite(floor):  # nothing occupied: the floor through the first camera
        floor = float(poses[0, :3, 3] @ up)
    map_T_grid = grid_frame(up, floor, poses[0])
    free, occupied_cells = [np.zeros((0, 2), np.int64)], [np.zeros((0, 2), np.int64)]
    for chunk in vmap.iter_cells():   # chunk by chunk: a fine map's free cells need not fit in memory twice
        f, o = grid_cells(chunk.centers, chunk.states, map_T_grid, voxel_size=vmap.voxel_size,
                          resolution=resolution, min_height=min_height, max_height=max_height)
        free.append(f)
        occupied_cells.append(o)
        if len(free) > 8:   # keep the lists short: cells repeat across chunks
            free = [np.unique(np.concatenate(free), axis=0)]
            occupied_cells = [np.unique(np.concatenate(occupied_cells), axis=0)]
    occupied_cells = np.concatenate(occupied_cells)
    if len(occupied) and not len(occupied_cells):   # before: a grid without one obstacle, said nowhere
        _warn_no_obstacle(float((occupied @ up).max()) - floor, min_height, max_height, vmap.voxel_size)
    data, origin_xy = paint(np.concatenate(free), occupied_cells, resolution)
    return OccupancyGrid2D(data, resolution, origin_xy, map_T_grid, float(min_height), float(max_height))


def _warn_no_obstacle(top: float, min_height: float, max_height: float, voxel: float) -> None:
    """The warning of a map with occupied voxels whose grid has no obstacle: the band misses
    them all (``top``: the highest occupied voxel centre above the floor, m)."""
    if top < 2.0 * voxel:
        why = "the map holds nothing above the floor, so a ground robot sees no obstacle in it"
    elif top < min_height:
        why = f"its highest occupied voxel is {top:.2f} m above the floor: lower nav_grid.min_height below that"
    else:
        why = f"no occupied voxel lies between {min_height:g} and {max_height:g} m: check the band"
    warnings.warn(f"navigation grid: no obstacle in the band nav_grid.min_height {min_height:g} .. max_height "
                  f"{max_height:g} m above the floor; {why}", ConfigWarning, stacklevel=3)


# ------------------------------------------------------------------------- writers
def pgm_bytes(grid: OccupancyGrid2D) -> bytes:
    """The grid as a binary (P5) 8-bit PGM in map_server's trinary colours (occupied 0,
    free 254, unknown 205), first row = the top of the map (largest grid y)."""
    pixels = np.full(grid.data.shape, PGM_UNKNOWN, dtype=np.uint8)
    pixels[grid.data == FREE] = PGM_FREE
    pixels[grid.data == OCCUPIED] = PGM_OCCUPIED
    header = f"P5\n# voxslam navigation grid, {grid.resolution} m/cell\n{grid.width} {grid.height}\n255\n"
    return header.encode("ascii") + pixels[::-1].tobytes()


def map_server_yaml(grid: OccupancyGrid2D, image: str) -> str:
    """The map_server / nav2_map_server YAML of ``grid`` (``image``: the PGM's file name,
    relative to the YAML's folder). ``origin`` is ``[x, y, yaw]`` in the grid frame; comment
    lines give the grid frame's pose (``map_T_grid``) and the height band."""
    pose = " ".join(f"{v:.9g}" for v in grid.map_T_grid.reshape(-1))
    x, y = (float(v) for v in grid.origin_xy)
    return (f"# voxslam navigation grid: gravity-aligned grid frame (z up, floor at z = 0, x = the first\n"
            f"# camera's heading); obstacles from {grid.min_height:g} to {grid.max_height:g} m above the floor.\n"
            f"# map_T_grid (the grid frame in the 3D map's frame, row-major 4x4): {pose}\n"
            f"image: {image}\n"
            f"mode: trinary\n"
            f"resolution: {grid.resolution:.9g}\n"
            f"origin: [{x:.9g}, {y:.9g}, 0.0]\n"
            f"negate: 0\n"
            f"occupied_thresh: {OCCUPIED_THRESH}\n"
            f"free_thresh: {FREE_THRESH}\n")


def write_map_server(grid: OccupancyGrid2D, stem) -> tuple[Path, Path]:
    """Write ``<stem>.pgm`` and ``<stem>.yaml`` (the ``map_server`` pair) and return their
    paths. Each file is written to a temporary name and renamed, so a failed write never
    leaves a partial file."""
    stem = Path(stem)
    pgm, yaml_path = stem.with_name(stem.name + ".pgm"), stem.with_name(stem.name + ".yaml")
    with atomic_write(pgm, "wb") as handle:
        handle.write(pgm_bytes(grid))
    atomic_write_text(yaml_path, map_server_yaml(grid, pgm.name))
    return pgm, yaml_path
