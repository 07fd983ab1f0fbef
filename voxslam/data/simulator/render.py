"""Noise-free RGB-D rendering of a :class:`~voxslam.data.simulator.scene.Scene` by ray casting.

One ray per pixel centre is cast with Open3D's ``o3d.t.geometry.RaycastingScene``. The
ray direction is the pixel's camera-frame direction with ``z = 1`` rotated into the
world, so the hit distance along it *is* the depth along the optical axis. Camera frame:
optical (x right, y down, z forward); the pose is ``world_T_camera``.

Colours are view-independent (so colour-assisted registration sees the same colour from
every viewpoint): the solid's colour, times its surface pattern (floor tiles, darker
lower band on walls), times a fixed Lambertian light ``0.65 + 0.35 max(0, n . L)``.
Open3D objects stay inside this module; everything returned is numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ...core.camera import PinholeIntrinsics
from .scene import Scene

__all__ = ["RenderedView", "Renderer"]

_LIGHT = np.array([0.35, 0.25, 0.90]) / np.linalg.norm([0.35, 0.25, 0.90])


@dataclass
class RenderedView:
    """A noise-free rendering.

    Attributes:
        depth: (H, W) float64 depth along the optical axis (m); NaN where no surface.
        cos_incidence: (H, W) ``|cos|`` of the angle between viewing ray and surface normal.
        colors: (H, W, 3) float64 RGB in [0, 1] (0 where no surface).
        solid_index: (H, W) int32 index into ``scene.solids`` of the surface hit, -1 if none.
    """

    depth: np.ndarray
    cos_incidence: np.ndarray
    colors: np.ndarray
    solid_index: np.ndarray


_PATTERN_CODES = {"plain": 0, "tiles": 1, "band": 2}


class Renderer:
    """Ray-casting renderer of a fixed scene (builds the acceleration structure once)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self._rs = o3d.t.geometry.RaycastingScene()
        geometry_ids = []
        for solid in scene.solids:
            verts, tris = solid.mesh_arrays()
            gid = self._rs.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                                         o3d.core.Tensor(tris.astype(np.uint32)))
            geometry_ids.append(int(gid))
        # solid index of each geometry id; the last entry (-1) catches "no hit"
        lookup = np.full(max(geometry_ids) + 2, -1, dtype=np.int32)
        lookup[np.array(geometry_ids)] = np.arange(len(geometry_ids), dtype=np.int32)
        self._solid_of_geometry = lookup
        # per solid (last row: no hit): base colour and pattern code
        self._base_colors = np.vstack([np.array([s.color for s in scene.solids], dtype=np.float32),
                                       np.zeros((1, 3), np.float32)])
        codes = []
        for s in scene.solids:
            if s.pattern not in _PATTERN_CODES:
                raise ValueError(f"solid {s.name!r}: unknown pattern {s.pattern!r}; use one of {sorted(_PATTERN_CODES)}")
            codes.append(_PATTERN_CODES[s.pattern])
        self._pattern_codes = np.array(codes + [0], dtype=np.int8)
        self._ray_cache: dict[PinholeIntrinsics, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ queries
    def distance_to_surface(self, points: np.ndarray) -> np.ndarray:
        """(N,) unsigned distance (m) from world points (N, 3) to the nearest triangle."""
        pts = o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self._rs.compute_distance(pts).numpy().astype(np.float64)

    def _camera_rays(self, intrinsics: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 camera-frame ray directions (z = 1) and their lengths (N,)."""
        cached = self._ray_cache.get(intrinsics)
        if cached is None:
            rays = intrinsics.ray_directions().reshape(-1, 3)
            cached = (rays.astype(np.float32), np.linalg.norm(rays, axis=1).astype(np.float32))
            self._ray_cache[intrinsics] = cached
        return cached

    def render(self, world_T_camera: np.ndarray, intrinsics: PinholeIntrinsics) -> RenderedView:
        """Render the scene seen from ``world_T_camera`` (4x4) with ``intrinsics``."""
        pose = np.asarray(world_T_camera, dtype=np.float64)
        h, w = intrinsics.height, intrinsics.width
        cam_rays, ray_len = self._camera_rays(intrinsics)
        rays = np.empty((len(cam_rays), 6), dtype=np.float32)
        rays[:, :3] = pose[:3, 3]
        # world direction = R @ (u, v, 1), written out elementwise: a BLAS matmul of this
        # shape is slower (thread start-up) on a busy machine
        u, v = cam_rays[:, 0], cam_rays[:, 1]
        rot = pose[:3, :3].astype(np.float32)
        for i in range(3):
            rays[:, 3 + i] = u * rot[i, 0] + v * rot[i, 1] + rot[i, 2]
        hit = self._rs.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = hit["t_hit"].numpy()
        normals = hit["primitive_normals"].numpy()
        gids = hit["geometry_ids"].numpy()
        found = np.isfinite(t_hit)
        solid = self._solid_of_geometry[np.where(found, gids, len(self._solid_of_geometry) - 1)]
        dirs = rays[:, 3:]
        cos_inc = np.abs(dirs[:, 0] * normals[:, 0] + dirs[:, 1] * normals[:, 1] + dirs[:, 2] * normals[:, 2])
        cos_inc /= ray_len
        cos_inc[~found] = 0.0
        depth = np.where(found, t_hit, np.nan).astype(np.float64)
        colors = self._shade(solid, rays, t_hit, normals)
        return RenderedView(depth.reshape(h, w), cos_inc.astype(np.float64).reshape(h, w),
                            colors.astype(np.float64).reshape(h, w, 3), solid.reshape(h, w))

    # ------------------------------------------------------------------ colour
    def _shade(self, solid: np.ndarray, rays: np.ndarray, t_hit: np.ndarray, normals: np.ndarray) -> np.ndarray:
        color = self._base_colors[solid]
        code = self._pattern_codes[solid]
        lx, ly, lz = (float(c) for c in _LIGHT)
        lambert = normals[:, 0] * lx + normals[:, 1] * ly + normals[:, 2] * lz
        factor = 0.65 + 0.35 * np.clip(lambert, 0.0, 1.0)
        tiles = np.flatnonzero(code == 1)
        if len(tiles):
            p = rays[tiles, :3] + rays[tiles, 3:] * t_hit[tiles, None]
            checker = (np.floor(p[:, 0] / 0.5) + np.floor(p[:, 1] / 0.5)) % 2
            factor[tiles] *= np.where(checker > 0, 0.82, 1.0).astype(np.float32)
        band = np.flatnonzero(code == 2)
        if len(band):
            z = rays[band, 2] + rays[band, 5] * t_hit[band]
            factor[band] *= np.where(z < 0.1, 0.45, np.where(z < 0.9, 0.78, 1.0)).astype(np.float32)
        color *= factor[:, None]
        color[solid < 0] = 0.0
        return np.clip(color, 0.0, 1.0)
