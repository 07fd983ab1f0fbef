"""Pinhole camera model shared by the RGB-D readers and the simulator.

Camera frame convention (optical, as in ROS ``*_optical_frame`` and OpenCV): x right,
y down, z forward along the viewing direction. Depth ``z`` is in metres.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["PinholeIntrinsics", "KINECT_V1"]


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Intrinsics of a pinhole camera: image size in pixels, focal lengths and principal
    point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, k: np.ndarray, width: int, height: int) -> "PinholeIntrinsics":
        k = np.asarray(k, dtype=np.float64)
        if k.shape != (3, 3):
            raise InputError(f"intrinsics matrix must be 3x3, got {k.shape}")
        return cls(int(width), int(height), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))

    def scaled(self, factor: float) -> "PinholeIntrinsics":
        """Intrinsics of the image resized by ``factor`` (e.g. 0.5 for 320x240 from 640x480)."""
        return PinholeIntrinsics(
            int(round(self.width * factor)), int(round(self.height * factor)),
            self.fx * factor, self.fy * factor,
            (self.cx + 0.5) * factor - 0.5, (self.cy + 0.5) * factor - 0.5,
        )

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) camera-frame directions with z = 1 for every pixel centre (read-only,
        cached per intrinsics)."""
        return _ray_directions(self)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) depth in metres (NaN or 0 = invalid) to (H, W, 3) camera-frame points.

        Invalid pixels give NaN points, so the result is an *organized* cloud.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (self.height, self.width):
            raise InputError(f"depth image is {depth.shape[::-1]} (w x h) but intrinsics expect "
                             f"{self.width} x {self.height}")
        z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
        return self.ray_directions() * z[..., None]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) camera-frame points; returns pixel coords (N, 2) and depth (N,)."""
        pts = np.asarray(points, dtype=np.float64)
        z = pts[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * pts[:, 0] / z + self.cx, self.fy * pts[:, 1] / z + self.cy], axis=1)
        return uv, z


@functools.lru_cache(maxsize=8)
def _ray_directions(intr: PinholeIntrinsics) -> np.ndarray:
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
    rays.flags.writeable = False
    return rays


#: Kinect v1 / 7-Scenes intrinsics (640x480, f = 585 px).
KINECT_V1 = PinholeIntrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
