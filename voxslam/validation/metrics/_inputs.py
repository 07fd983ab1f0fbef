"""Argument checks shared by the metric functions (raise :class:`MetricsError`)."""

from __future__ import annotations

import numpy as np

from ...core import se3
from ...core.errors import MetricsError
from ...core.trajectory import Trajectory

__all__ = ["as_poses", "as_positions", "as_points", "check_same_length", "check_align"]

ALIGN_MODES = ("se3", "sim3", "none")
#: Largest |R^T R - I| of a pose's rotation (a file written with 3 decimals deviates by about 1e-3).
RIGID_ROTATION_TOL = se3.USER_ROTATION_TOL
#: Largest deviation of a pose's last row from (0, 0, 0, 1).
RIGID_ROW_TOL = 1e-9


def _first_bad(values: np.ndarray) -> int:
    """Index along axis 0 of the first entry holding a NaN or infinity."""
    bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    return int(np.flatnonzero(bad)[0])


def as_poses(value, name: str) -> np.ndarray:
    """(N, 4, 4) float64 poses from a :class:`Trajectory` or an array; finite, N >= 1."""
    poses = value.poses if isinstance(value, Trajectory) else value
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 2 and poses.shape == (4, 4):
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise MetricsError(
            f"{name}: expected (N, 4, 4) world_T_sensor poses or a Trajectory, got shape {poses.shape}"
        )
    if len(poses) == 0:
        raise MetricsError(f"{name}: no poses (empty trajectory)")
    if not np.isfinite(poses).all():
        raise MetricsError(
            f"{name}: pose {_first_bad(poses)} holds NaN or infinite values; "
            "drop or repair non-finite poses before computing metrics"
        )
    bad = se3.first_non_rigid(poses, rotation_tol=RIGID_ROTATION_TOL, row_tol=RIGID_ROW_TOL)
    if bad is not None:
        hint = ("; it looks transposed (the translation in its last row): give world_T_sensor as "
                "[[R, t], [0, 0, 0, 1]]" if se3.looks_transposed(poses[bad], RIGID_ROW_TOL) else "")
        raise MetricsError(f"{name}: pose {bad} is not a rigid transform (orthonormal rotation with determinant "
                           f"+1, last row 0 0 0 1): {np.round(poses[bad], 6).tolist()}{hint}")
    return poses


def as_positions(value, name: str) -> np.ndarray:
    """(N, 3) float64 positions from a Trajectory, (N, 4, 4) poses or (N, 3) positions."""
    if isinstance(value, Trajectory):
        return as_poses(value, name)[:, :3, 3].copy()
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 2 and arr.shape[1] == 3:
        if len(arr) == 0:
            raise MetricsError(f"{name}: no positions (empty trajectory)")
        if not np.isfinite(arr).all():
            raise MetricsError(
                f"{name}: position {_first_bad(arr)} holds NaN or infinite values; "
                "drop or repair non-finite poses before computing metrics"
            )
        return arr
    return as_poses(arr, name)[:, :3, 3].copy()


def as_points(value, name: str) -> np.ndarray:
    """(M, 3) float64 point set; non-empty and finite."""
    pts = np.asarray(value, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MetricsError(f"{name}: expected an (M, 3) array of points in metres, got shape {pts.shape}")
    if len(pts) == 0:
        raise MetricsError(f"{name}: the point set is empty; map metrics need at least one point on each side")
    if not np.isfinite(pts).all():
        raise MetricsError(f"{name}: point {_first_bad(pts)} holds NaN or infinite coordinates; remove them first")
    return pts


def check_same_length(est: np.ndarray, ref: np.ndarray) -> None:
    """Associated trajectories must pair pose i with pose i."""
    if len(est) != len(ref):
        raise MetricsError(
            f"estimate has {len(est)} poses but reference has {len(ref)}: the metric pairs pose i "
            "with pose i; associate them by timestamps first (metrics.associate_trajectories, "
            "or metrics.evaluate_trajectory which does it for you)"
        )


def check_align(align: str) -> str:
    mode = str(align).lower()
    if mode not in ALIGN_MODES:
        raise MetricsError(f"align={align!r} is not one of {ALIGN_MODES}")
    return mode
