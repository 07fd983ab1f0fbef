"""The :class:`Frame`: one point cloud of the stream, the unit every stage works on."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import se3
from .errors import InputError

__all__ = ["Frame"]


@dataclass
class Frame:
    """One RGB-D point cloud in the sensor frame.

    Attributes:
        index: position of the frame in its sequence (0-based).
        stamp: acquisition time in seconds.
        points: (N, 3) float64 points in the sensor (camera) frame, metres, all finite.
        colors: optional (N, 3) float64 RGB in [0, 1], row-aligned with ``points``.
        gt_pose: optional 4x4 float64 ground-truth ``world_T_sensor``.
        pixels: optional (N,) int64 flat pixel index ``row * width + col`` for points that
            came from an organized cloud / depth image (so image-space neighbours can be
            recovered); ``None`` for unorganized clouds.
        image_shape: ``(height, width)`` of the organized source, or ``None``.
        meta: free-form per-frame extras (e.g. pairing time offset in seconds).
    """

    index: int
    stamp: float
    points: np.ndarray
    colors: np.ndarray | None = None
    gt_pose: np.ndarray | None = None
    pixels: np.ndarray | None = None
    image_shape: tuple[int, int] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"frame {self.index}: points must have shape (N, 3), got {pts.shape}")
        self.points = pts
        if self.colors is not None:
            col = np.asarray(self.colors, dtype=np.float64)
            if col.shape != pts.shape:
                raise InputError(
                    f"frame {self.index}: colors shape {col.shape} does not match points {pts.shape}"
                )
            given = np.asarray(self.colors).dtype
            if given.kind in "iub" or _outside_unit_range(col):
                raise InputError(f"frame {self.index}: colors must be RGB in [0, 1] (float), got {given} values up "
                                 f"to {np.nanmax(col) if col.size else 0:g}; divide 8-bit colours by 255")
            self.colors = col
        try:
            finite = bool(np.isfinite(float(self.stamp)))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            raise InputError(f"frame {self.index}: stamp must be a finite number of seconds, got {self.stamp!r}")
        if self.gt_pose is not None:
            pose = np.asarray(self.gt_pose, dtype=np.float64)
            if pose.shape != (4, 4):
                raise InputError(f"frame {self.index}: gt_pose must be 4x4, got {pose.shape}")
            if se3.first_non_rigid(pose, rotation_tol=se3.USER_ROTATION_TOL) is not None:   # NaN included
                raise InputError(f"frame {self.index}: gt_pose is not a rigid world_T_sensor transform "
                                 f"[[R, t], [0, 0, 0, 1]] (R orthonormal, det +1): {np.round(pose, 6).tolist()}"
                                 + ("; it looks transposed" if se3.looks_transposed(pose) else ""))
            self.gt_pose = pose

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:  # keep notebook output short
        extras = ", colors" if self.colors is not None else ""
        extras += ", gt_pose" if self.gt_pose is not None else ""
        return f"Frame(index={self.index}, stamp={self.stamp:.3f}, points={len(self.points)}{extras})"


def _outside_unit_range(colors: np.ndarray) -> bool:
    """Whether a sample of ``colors`` (every 97th value: 8-bit colours fail on almost every
    one) lies clearly outside [0, 1] (above 1.5 or below -0.5: a texture or noise that overshoots
    a little is not refused; NaN ignored)."""
    values = colors.reshape(-1)
    sample = values if len(values) < 10000 else values[::97]
    sample = sample[np.isfinite(sample)]
    return bool(len(sample) and (sample.max() > 1.5 or sample.min() < -0.5))
