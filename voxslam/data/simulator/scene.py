"""The simulated indoor scene: two furnished rooms joined by a doorway.

World frame: x east, y north, z up, metres; the floor is the plane ``z = 0`` and the
ceiling is at ``z = 2.6``. The scene is a list of *solids* (boxes, optionally turned about
the vertical axis, and vertical cylinders), each a closed Open3D triangle mesh with one
colour and a surface pattern. Keeping the analytic description lets us answer
"is this point inside furniture?" exactly (for path checks and for the ground-truth
surface), while the renderer uses the triangle meshes.

Layout (interior dimensions)::

    room A "office"  x 0 .. 6.00,     y 0 .. 5      (table + chair, wall shelf, column,
                                                     cabinet, whiteboard, radiator, boxes)
    doorway          x 6.00 .. 6.15,  y 2.0 .. 3.0, z 0 .. 2.1  (in the 15 cm shared wall)
    room B "store"   x 6.15 .. 10.65, y 0 .. 6      (two shelving units, square pillar,
                                                     desk + monitor, crates, barrel)

The south wall of room B between x = 6.15 and 8.8 is left bare on purpose: looking at
it the camera sees only two planes (wall and floor), a degenerate case for ICP.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np
import open3d as o3d

__all__ = [
    "Box",
    "Cylinder",
    "Solid",
    "Scene",
    "build_default_scene",
    "sample_surface",
    "ROOM_HEIGHT",
]

#: Floor-to-ceiling height of both rooms (m).
ROOM_HEIGHT = 2.6
WALL_THICKNESS = 0.15


@dataclass(frozen=True)
class Box:
    """An axis-aligned box turned by ``yaw_deg`` about the vertical axis through its centre.

    ``center`` and ``size`` (full extents along the box's own x, y, z) are in metres,
    world frame. ``color`` is RGB in [0, 1]; ``pattern`` is ``'plain'``, ``'tiles'``
    (floor checker) or ``'band'`` (wall with a darker lower band).
    """

    name: str
    kind: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float]
    yaw_deg: float = 0.0
    pattern: str = "plain"

    def _rotation(self) -> np.ndarray:
        a = np.radians(self.yaw_deg)
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) float64 vertices and (T, 3) int32 triangles of the closed box mesh."""
        sx, sy, sz = self.size
        mesh = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
        verts = np.asarray(mesh.vertices) - 0.5 * np.asarray(self.size)
        verts = verts @ self._rotation().T + np.asarray(self.center)
        return verts, np.asarray(mesh.triangles, dtype=np.int32)

    def footprint(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the box's vertical projection (m)."""
        half = 0.5 * np.asarray(self.size[:2])
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
        xy = corners @ self._rotation()[:2, :2].T + np.asarray(self.center[:2])
        return (*xy.min(axis=0), *xy.max(axis=0))

    def _local_offsets(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64)
        dx, dy, dz = (pts[:, i] - self.center[i] for i in range(3))
        if self.yaw_deg != 0.0:
            a = np.radians(self.yaw_deg)
            c, s = np.cos(a), np.sin(a)
            dx, dy = c * dx + s * dy, c * dy - s * dx
        return dx, dy, dz

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance (m) to the box surface, negative inside."""
        q = np.stack([np.abs(d) - 0.5 * self.size[i] for i, d in enumerate(self._local_offsets(points))], axis=1)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: points strictly inside the box grown by ``margin`` metres."""
        dx, dy, dz = self._local_offsets(points)
        hx, hy, hz = (0.5 * self.size[i] + margin for i in range(3))
        return (np.abs(dx) < hx) & (np.abs(dy) < hy) & (np.abs(dz) < hz)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder (column, barrel): axis through ``center_xy``, from ``z_min`` to
    ``z_max`` (m)."""

    name: str
    kind: str
    center_xy: tuple[float, float]
    radius: float
    z_min: float
    z_max: float
    color: tuple[float, float, float]
    pattern: str = "plain"
    resolution: int = 32

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) float64 vertices and (T, 3) int32 triangles of the closed cylinder mesh."""
        height = self.z_max - self.z_min
        # side split into <= 0.3 m rings: very slender triangles make Open3D's float32
        # point-to-mesh distance inaccurate (0.4 mm for one 2.6 m strip)
        split = max(1, int(np.ceil(height / 0.3)))
        mesh = o3d.geometry.TriangleMesh.create_cylinder(self.radius, height, self.resolution, split)
        verts = np.asarray(mesh.vertices) + np.array([*self.center_xy, self.z_min + 0.5 * height])
        return verts, np.asarray(mesh.triangles, dtype=np.int32)

    def footprint(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the cylinder's vertical projection (m)."""
        x, y = self.center_xy
        return (x - self.radius, y - self.radius, x + self.radius, y + self.radius)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance (m) to the surface of the meshed cylinder (a regular
        ``resolution``-gon prism, vertices at angles ``2 pi k / resolution`` as Open3D
        builds it), negative inside: the largest signed distance to its face planes —
        exact inside and on the surface, a lower bound outside (zero only on it)."""
        pts = np.asarray(points, dtype=np.float64)
        ang = 2.0 * np.pi * (np.arange(self.resolution) + 0.5) / self.resolution  # edge normals
        apothem = self.radius * np.cos(np.pi / self.resolution)
        dx, dy = pts[:, 0] - self.center_xy[0], pts[:, 1] - self.center_xy[1]
        side = (dx[:, None] * np.cos(ang) + dy[:, None] * np.sin(ang)).max(axis=1) - apothem
        cap = np.maximum(self.z_min - pts[:, 2], pts[:, 2] - self.z_max)
        return np.maximum(side, cap)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: points strictly inside the cylinder grown by ``margin`` metres.

        Uses the inscribed polygon's apothem as the radius, so a point reported outside
        is also outside the triangle mesh.
        """
        pts = np.asarray(points, dtype=np.float64)
        r = self.radius * np.cos(np.pi / self.resolution) + margin
        d2 = (pts[:, 0] - self.center_xy[0]) ** 2 + (pts[:, 1] - self.center_xy[1]) ** 2
        return (d2 < r * r) & (pts[:, 2] > self.z_min - margin) & (pts[:, 2] < self.z_max + margin)


Solid = Union[Box, Cylinder]


@dataclass(frozen=True)
class Scene:
    """Solids plus the free space they enclose.

    Attributes:
        solids: the closed meshes (walls, floor, ceiling, furniture).
        free_regions: axis-aligned boxes ``(xmin, ymin, zmin, xmax, ymax, zmax)`` whose
            union, minus the solids, is the walkable interior (rooms and doorway).
        rooms: interior rectangle ``(xmin, ymin, xmax, ymax)`` of each room, by name.
    """

    solids: tuple[Solid, ...]
    free_regions: tuple[tuple[float, ...], ...]
    rooms: dict = field(default_factory=dict)

    def names(self) -> list[str]:
        return [s.name for s in self.solids]

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: points inside any solid grown by ``margin`` (m)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        inside = np.zeros(len(pts), dtype=bool)
        if len(pts) < 4096:
            for solid in self.solids:
                inside |= solid.contains(pts, margin)
            return inside
        # bucket the points in a 2D grid (sorted by cell) so each solid only tests the
        # contiguous runs of points over its footprint
        cell = 0.25
        ij = np.floor(pts[:, :2] / cell).astype(np.int64)
        lo = ij.min(axis=0)
        ij -= lo
        ny = int(ij[:, 1].max()) + 1
        keys = ij[:, 0] * ny + ij[:, 1]
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        sorted_pts = pts[order]
        sorted_inside = np.zeros(len(pts), dtype=bool)
        for solid in self.solids:
            x0, y0, x1, y1 = solid.footprint()
            i0, j0 = np.floor((np.array([x0, y0]) - margin) / cell).astype(np.int64) - lo
            i1, j1 = np.floor((np.array([x1, y1]) + margin) / cell).astype(np.int64) - lo
            j0, j1 = max(j0, 0), min(j1, ny - 1)
            columns = np.arange(max(i0, 0), i1 + 1)
            if j1 < j0 or len(columns) == 0:
                continue
            starts = np.searchsorted(keys, columns * ny + j0)
            stops = np.searchsorted(keys, columns * ny + j1 + 1)
            for a, b in zip(starts.tolist(), stops.tolist()):
                if b > a:
                    sorted_inside[a:b] |= solid.contains(sorted_pts[a:b], margin)
        inside[order] = sorted_inside
        return inside

    def in_free_space(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: inside the rooms/doorway and at least ``margin`` m outside every solid."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        inside_region = np.zeros(len(pts), dtype=bool)
        for xmin, ymin, zmin, xmax, ymax, zmax in self.free_regions:
            inside_region |= np.all((pts >= [xmin, ymin, zmin]) & (pts <= [xmax, ymax, zmax]), axis=1)
        inside_region[inside_region] = ~self.contains(pts[inside_region], margin)
        return inside_region

    def distance_to_surface(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance (m) from points to the nearest solid surface (exact for boxes;
        see :meth:`Cylinder.signed_distance`). Brute force over all solids."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.full(len(pts), np.inf)
        for solid in self.solids:
            np.minimum(best, np.abs(solid.signed_distance(pts)), out=best)
        return best

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All solids as one mesh: vertices (V,3), triangles (T,3) int32, and the solid index
        of every triangle (T,) int32."""
        verts, tris, owner = [], [], []
        offset = 0
        for i, solid in enumerate(self.solids):
            v, t = solid.mesh_arrays()
            verts.append(v)
            tris.append(t + offset)
            owner.append(np.full(len(t), i, dtype=np.int32))
            offset += len(v)
        return np.concatenate(verts), np.concatenate(tris).astype(np.int32), np.concatenate(owner)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners (m) of the whole scene's meshes."""
        verts, _, _ = self.mesh_arrays()
        return verts.min(axis=0), verts.max(axis=0)


# ----------------------------------------------------------------- default layout
_WALL_A = (0.86, 0.84, 0.78)
_WALL_B = (0.74, 0.80, 0.86)
_WOOD = (0.55, 0.38, 0.22)
_DARK_WOOD = (0.36, 0.24, 0.15)
_METAL = (0.55, 0.57, 0.60)
_CONCRETE = (0.62, 0.62, 0.60)
_CARDBOARD = ((0.72, 0.56, 0.36), (0.66, 0.50, 0.31), (0.78, 0.63, 0.42), (0.60, 0.46, 0.30))
_BOOKS = ((0.70, 0.15, 0.15), (0.15, 0.35, 0.65), (0.20, 0.55, 0.25), (0.85, 0.70, 0.20),
          (0.45, 0.20, 0.50))


def _aabb(name, kind, lo, hi, color, pattern="plain") -> Box:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Box(name, kind, tuple(0.5 * (lo + hi)), tuple(hi - lo), color, 0.0, pattern)


def _table(name, center_xy, size_xy, height, color, top=0.04, leg=0.05) -> list[Box]:
    cx, cy = center_xy
    sx, sy = size_xy
    parts = [_aabb(f"{name}_top", "table", (cx - sx / 2, cy - sy / 2, height - top),
                   (cx + sx / 2, cy + sy / 2, height), color)]
    for i, (dx, dy) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
        lx = cx + dx * (sx / 2 - 0.06)
        ly = cy + dy * (sy / 2 - 0.06)
        parts.append(_aabb(f"{name}_leg{i}", "table", (lx - leg / 2, ly - leg / 2, 0.0),
                           (lx + leg / 2, ly + leg / 2, height - top), _DARK_WOOD))
    return parts


def _shelf(name, x_range, y_range, height, boards, color, back_side: str) -> list[Box]:
    """Open shelving unit: two side panels, a back panel on ``back_side`` ('-x' or '+x'),
    horizontal boards at the heights ``boards`` (m, board tops)."""
    (x0, x1), (y0, y1) = x_range, y_range
    t = 0.025
    parts = [
        _aabb(f"{name}_side0", "shelf", (x0, y0, 0.0), (x1, y0 + t, height), color),
        _aabb(f"{name}_side1", "shelf", (x0, y1 - t, 0.0), (x1, y1, height), color),
    ]
    if back_side == "-x":
        parts.append(_aabb(f"{name}_back", "shelf", (x0, y0 + t, 0.0), (x0 + t, y1 - t, height), color))
    else:
        parts.append(_aabb(f"{name}_back", "shelf", (x1 - t, y0 + t, 0.0), (x1, y1 - t, height), color))
    for i, z in enumerate(boards):
        parts.append(_aabb(f"{name}_board{i}", "shelf", (x0, y0 + t, z - t), (x1, y1 - t, z), color))
    return parts


def _shelf_items(name, x_range, y_start, z, items) -> list[Box]:
    """Books/boxes standing on a board at height ``z``: ``items`` = (width_y, depth_x,
    height, color) placed side by side from ``y_start``."""
    x0, x1 = x_range
    parts, y = [], y_start
    for i, (w, d, h, color) in enumerate(items):
        xc = x0 + 0.5 * (x1 - x0)
        parts.append(_aabb(f"{name}_{i}", "box", (xc - d / 2, y, z), (xc + d / 2, y + w, z + h), color))
        y += w + 0.01
    return parts


def build_default_scene() -> Scene:
    """The fixed two-room scene used by the default sequence (no randomness)."""
    h, t = ROOM_HEIGHT, WALL_THICKNESS
    ax1, ay1 = 6.0, 5.0            # room A interior: x 0..6, y 0..5
    bx0, bx1, by1 = ax1 + t, 10.65, 6.0  # room B interior: x 6.15..10.65, y 0..6
    door_y0, door_y1, door_h = 2.0, 3.0, 2.1
    solids: list[Solid] = []

    # --- shell: floor, ceiling, walls
    solids.append(_aabb("floor", "floor", (-t, -t, -0.1), (bx1 + t, by1 + t, 0.0), (0.55, 0.52, 0.48), "tiles"))
    solids.append(_aabb("ceiling", "ceiling", (-t, -t, h), (bx1 + t, by1 + t, h + 0.1), (0.93, 0.93, 0.92)))
    solids += [
        _aabb("wall_a_south", "wall", (-t, -t, 0), (ax1, 0.0, h), _WALL_A, "band"),
        _aabb("wall_a_north", "wall", (-t, ay1, 0), (ax1, ay1 + t, h), _WALL_A, "band"),
        _aabb("wall_a_west", "wall", (-t, 0.0, 0), (0.0, ay1, h), _WALL_A, "band"),
        # shared wall with the doorway (two jambs and a lintel)
        _aabb("wall_shared_south", "wall", (ax1, -t, 0), (bx0, door_y0, h), _WALL_B, "band"),
        _aabb("wall_shared_north", "wall", (ax1, door_y1, 0), (bx0, by1 + t, h), _WALL_B, "band"),
        _aabb("door_lintel", "wall", (ax1, door_y0, door_h), (bx0, door_y1, h), _WALL_B),
        _aabb("wall_b_south", "wall", (bx0, -t, 0), (bx1 + t, 0.0, h), _WALL_B, "band"),
        _aabb("wall_b_north", "wall", (bx0, by1, 0), (bx1 + t, by1 + t, h), _WALL_B, "band"),
        _aabb("wall_b_east", "wall", (bx1, 0.0, 0), (bx1 + t, by1, h), _WALL_B, "band"),
        # door frame trim (a few cm of relief around the opening, both sides)
        _aabb("door_trim_a_s", "door", (ax1 - 0.03, door_y0 - 0.08, 0), (ax1, door_y0, door_h + 0.08), _DARK_WOOD),
        _aabb("door_trim_a_n", "door", (ax1 - 0.03, door_y1, 0), (ax1, door_y1 + 0.08, door_h + 0.08), _DARK_WOOD),
        _aabb("door_trim_a_top", "door", (ax1 - 0.03, door_y0, door_h), (ax1, door_y1, door_h + 0.08), _DARK_WOOD),
    ]

    # --- room A: office
    solids += _table("table_a", (2.2, 3.3), (1.6, 0.9), 0.77, _WOOD)
    solids += [  # chair: seat, backrest, legs
        _aabb("chair_a_seat", "chair", (1.98, 2.33, 0.43), (2.42, 2.77, 0.47), (0.20, 0.22, 0.28)),
        _aabb("chair_a_back", "chair", (1.98, 2.30, 0.47), (2.42, 2.34, 0.95), (0.20, 0.22, 0.28)),
    ] + [
        _aabb(f"chair_a_leg{i}", "chair", (x, y, 0.0), (x + 0.03, y + 0.03, 0.43), _METAL)
        for i, (x, y) in enumerate([(2.0, 2.35), (2.37, 2.35), (2.0, 2.72), (2.37, 2.72)])
    ]
    shelf_x = (0.0, 0.40)
    solids += _shelf("shelf_a", shelf_x, (0.9, 2.5), 1.9, (0.10, 0.55, 1.00, 1.45, 1.90), _WOOD, "-x")
    solids += _shelf_items("books_a0", (0.05, 0.33), 0.95, 0.10,
                           [(0.06, 0.24, 0.30, c) for c in _BOOKS] + [(0.35, 0.28, 0.25, _CARDBOARD[0])])
    solids += _shelf_items("books_a1", (0.05, 0.33), 1.30, 0.55,
                           [(0.05, 0.22, 0.26, c) for c in _BOOKS[::-1] * 2])
    solids += _shelf_items("boxes_a2", (0.05, 0.35), 0.98, 1.00,
                           [(0.30, 0.30, 0.22, _CARDBOARD[1]), (0.25, 0.28, 0.30, _CARDBOARD[2]),
                            (0.40, 0.30, 0.18, (0.85, 0.85, 0.82))])
    solids += _shelf_items("books_a3", (0.05, 0.33), 1.60, 1.45,
                           [(0.07, 0.25, 0.32, c) for c in _BOOKS])
    solids.append(Cylinder("column_a", "column", (3.9, 1.5), 0.18, 0.0, h, _CONCRETE))
    solids.append(_aabb("cabinet_a", "cabinet", (3.4, ay1 - 0.45, 0.0), (5.4, ay1, 0.9), (0.80, 0.80, 0.78)))
    solids.append(_aabb("cabinet_a_top", "cabinet", (3.38, ay1 - 0.48, 0.9), (5.42, ay1, 0.93), _DARK_WOOD))
    solids.append(_aabb("printer_a", "box", (4.6, ay1 - 0.42, 0.93), (5.05, ay1 - 0.05, 1.20), (0.25, 0.25, 0.27)))
    solids.append(_aabb("whiteboard_a", "board", (0.8, ay1 - 0.03, 1.0), (2.6, ay1, 2.0), (0.97, 0.97, 0.97)))
    solids.append(_aabb("radiator_a", "radiator", (1.5, 0.0, 0.2), (2.7, 0.09, 0.8), (0.90, 0.90, 0.90)))
    solids += [
        Box("crate_a0", "box", (5.35, 0.55, 0.225), (0.6, 0.5, 0.45), _CARDBOARD[0], 10.0),
        Box("crate_a1", "box", (5.33, 0.57, 0.625), (0.42, 0.40, 0.35), _CARDBOARD[2], -6.0),
        Box("crate_a2", "box", (4.55, 0.45, 0.15), (0.5, 0.4, 0.3), _CARDBOARD[3], 25.0),
    ]
    solids.append(Cylinder("bin_a", "bin", (0.55, 4.45), 0.16, 0.0, 0.45, (0.15, 0.45, 0.30)))

    # --- room B: store
    boards_b = (0.12, 0.60, 1.05, 1.50, 2.00)
    solids += _shelf("shelf_b1", (bx1 - 0.45, bx1), (0.6, 2.6), 2.0, boards_b, _METAL, "+x")
    solids += _shelf("shelf_b2", (bx1 - 0.45, bx1), (3.2, 5.2), 2.0, boards_b, _METAL, "+x")
    sx = (bx1 - 0.42, bx1 - 0.06)
    solids += _shelf_items("stock_b1_0", sx, 0.65, 0.12,
                           [(0.40, 0.34, 0.36, _CARDBOARD[i % 4]) for i in range(4)])
    solids += _shelf_items("stock_b1_1", sx, 0.70, 0.60,
                           [(0.30, 0.30, 0.25, _CARDBOARD[(i + 1) % 4]) for i in range(3)]
                           + [(0.5, 0.32, 0.40, (0.20, 0.30, 0.60))])
    solids += _shelf_items("stock_b1_2", sx, 0.66, 1.50,
                           [(0.25, 0.30, 0.30, c) for c in _BOOKS[:3]])
    solids += _shelf_items("stock_b2_0", sx, 3.25, 0.12,
                           [(0.55, 0.34, 0.40, _CARDBOARD[(i + 2) % 4]) for i in range(3)])
    solids += _shelf_items("stock_b2_1", sx, 3.40, 1.05,
                           [(0.35, 0.30, 0.30, _CARDBOARD[i % 4]) for i in range(2)]
                           + [(0.20, 0.30, 0.35, (0.75, 0.20, 0.15))] * 2)
    solids.append(_aabb("pillar_b", "column", (8.1, 3.7, 0.0), (8.5, 4.1, h), _CONCRETE))
    solids += _table("desk_b", (7.3, by1 - 0.38), (1.4, 0.7), 0.75, (0.85, 0.85, 0.83))
    solids.append(_aabb("monitor_b", "box", (7.05, by1 - 0.30, 0.75), (7.55, by1 - 0.25, 1.07), (0.08, 0.08, 0.09)))
    solids.append(_aabb("monitor_b_stand", "box", (7.25, by1 - 0.32, 0.75), (7.35, by1 - 0.22, 0.80), (0.08, 0.08, 0.09)))
    solids += [
        Box("crate_b0", "box", (9.55, 0.45, 0.25), (0.7, 0.6, 0.5), _CARDBOARD[1], 0.0),
        Box("crate_b1", "box", (9.5, 0.45, 0.70), (0.5, 0.45, 0.4), _CARDBOARD[3], 8.0),
        Box("crate_b2", "box", (9.15, 1.25, 0.20), (0.55, 0.45, 0.4), _CARDBOARD[0], 30.0),
        Box("pallet_b", "box", (9.0, 5.2, 0.07), (1.0, 0.8, 0.14), _WOOD, 0.0),
        Box("crate_b3", "box", (9.0, 5.2, 0.39), (0.8, 0.6, 0.5), _CARDBOARD[2], -12.0),
    ]
    solids.append(Cylinder("barrel_b", "barrel", (9.3, 4.1), 0.28, 0.0, 0.9, (0.20, 0.35, 0.70)))

    free = (
        (0.0, 0.0, 0.0, ax1, ay1, h),
        (ax1, door_y0, 0.0, bx0, door_y1, door_h),
        (bx0, 0.0, 0.0, bx1, by1, h),
    )
    rooms = {"office": (0.0, 0.0, ax1, ay1), "store": (bx0, 0.0, bx1, by1)}
    return Scene(tuple(solids), free, rooms)


def sample_surface(scene: Scene, spacing: float, rng: np.random.Generator, *,
                   offset: float = 0.005) -> np.ndarray:
    """Ground-truth surface points: uniform area sampling of the scene's *visible* faces.

    Draws ``round(A / spacing**2)`` points uniformly over the area ``A`` of the
    triangles that can border free space (triangles chosen with probability proportional
    to area, uniform barycentric point), then keeps only points whose face borders free
    space (the point moved ``offset`` m along the outward face normal lies in the rooms
    and outside every solid). That drops the outer sides of walls, the underside of the
    floor slab, faces pressed against a wall or the floor, and the inside of overlaps —
    surfaces no camera can see. (Triangles whose offset bounding box misses every free
    region are skipped before drawing; that changes which points are drawn, not the
    density.)

    Returns (N, 3) float64 world-frame points (metres); ``N ≈ visible_area / spacing**2``.
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0 m, got {spacing}")
    verts, tris, _ = scene.mesh_arrays()
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    cross = np.cross(b - a, c - a)
    double_area = np.linalg.norm(cross, axis=1)
    keep = double_area > 1e-12
    a, b, c, cross, double_area = a[keep], b[keep], c[keep], cross[keep], double_area[keep]
    normals = cross / double_area[:, None]
    lo = np.minimum(np.minimum(a, b), c) + offset * normals
    hi = np.maximum(np.maximum(a, b), c) + offset * normals
    near_free = np.zeros(len(a), dtype=bool)
    for region in scene.free_regions:
        rlo, rhi = np.asarray(region[:3]), np.asarray(region[3:])
        near_free |= np.all((hi >= rlo) & (lo <= rhi), axis=1)
    a, b, c, normals, double_area = a[near_free], b[near_free], c[near_free], normals[near_free], double_area[near_free]
    area = 0.5 * double_area
    n = int(round(area.sum() / spacing**2))
    chunks = []
    cdf = np.cumsum(area) / area.sum()
    for start in range(0, n, 1_000_000):  # bounded memory
        m = min(1_000_000, n - start)
        tri = np.minimum(np.searchsorted(cdf, rng.random(m), side="right"), len(area) - 1)
        r1, r2 = rng.random(m), rng.random(m)
        s = np.sqrt(r1)
        w0, w1, w2 = 1.0 - s, s * (1.0 - r2), s * r2
        pts = w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]
        visible = scene.in_free_space(pts + offset * normals[tri])
        chunks.append(pts[visible])
    return np.concatenate(chunks) if chunks else np.empty((0, 3))
