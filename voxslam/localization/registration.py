"""Rigid registration (thesis 4.1.3): ICP, point-to-plane by default.

:func:`register` aligns a *source* cloud onto a *target* cloud, both in the same frame
(the localizers place both in the world frame), starting from ``init``. The returned
``transformation`` maps source points onto the target: ``target ~ T @ source``. When the
source was placed at pose ``P``, the registered pose is ``T @ P``.

Convergence follows ``IcpConfig``: at most ``max_iterations`` iterations, stopping earlier
when fitness and inlier RMSE change less than ``relative_fitness`` / ``relative_rmse``.
The iteration is Open3D's ``registration_icp`` computed by :func:`voxslam.localization.icp.icp`
with a fixed summation order, so the same call gives the same bits every time (Open3D's
own sums over threads in the order they finish).

:func:`pose_distance` measures a motion: translation (m) and rotation angle (deg, from
``trace(R)`` with clipping).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import se3
from ..core.config import IcpConfig
from ..core.errors import InputError
from .icp import icp
from .preprocess import as_open3d

__all__ = ["RegistrationResult", "register", "pose_distance", "MIN_CORRESPONDENCES", "METHODS"]

#: ICP error metrics accepted by :func:`register`.
METHODS = ("point_to_plane", "point_to_point")

#: Fewest inlier correspondences for a registration to count as valid (a rigid transform
#: has 6 degrees of freedom; fewer matches cannot constrain it).
MIN_CORRESPONDENCES = 6


@dataclass
class RegistrationResult:
    """Outcome of one ICP run.

    Attributes:
        transformation: 4x4 float64 correction mapping source points onto the target.
        fitness: inlier correspondences / source points, in [0, 1].
        inlier_rmse: RMSE of the inlier correspondences (m); NaN when there are none.
        correspondences: number of inlier correspondences (within ``max_distance``).
        valid: the solver returned a finite rigid transform with at least
            :data:`MIN_CORRESPONDENCES` correspondences (whether the relative criteria
            were met before ``max_iterations`` is not part of it). When false,
            ``transformation`` is ``init``.
        message: why the result is invalid (empty otherwise).
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: int
    valid: bool
    message: str = ""

    @property
    def translation(self) -> float:
        """Translation of ``transformation`` (m)."""
        return pose_distance(self.transformation)[0]

    @property
    def angle_deg(self) -> float:
        """Rotation angle of ``transformation`` (deg)."""
        return pose_distance(self.transformation)[1]


def pose_distance(transform: np.ndarray, other: np.ndarray | None = None) -> tuple[float, float]:
    """Size of a motion: ``(translation in m, rotation angle in deg)``.

    With one argument, the size of the relative transform itself. With two poses
    ``a`` and ``b`` (4x4 ``world_T_sensor``), the size of the motion ``inv(a) @ b`` from
    ``a`` to ``b`` (expressed in ``a``'s frame, so independent of the world origin).
    The angle comes from ``arccos((trace(R) - 1) / 2)`` with the cosine clipped to [-1, 1].
    """
    t = np.asarray(transform, dtype=np.float64)
    if other is not None:
        t = se3.relative(t, other)
    if t.shape != (4, 4):
        raise InputError(f"pose_distance expects 4x4 matrices, got {t.shape}")
    return se3.pose_distance(t)


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise InputError(f"unknown ICP method {method!r}; allowed: {', '.join(METHODS)} (config key thesis.icp_method)")


def _is_rigid(t: np.ndarray) -> bool:
    if t.shape != (4, 4) or not np.isfinite(t).all():
        return False
    rot = t[:3, :3]
    return bool(np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and abs(np.linalg.det(rot) - 1.0) < 1e-6
                and np.allclose(t[3], [0, 0, 0, 1]))


def register(source, target, init: np.ndarray | None = None, max_distance: float = 0.2,
             icp_cfg: IcpConfig | None = None, method: str | None = None) -> RegistrationResult:
    """Align ``source`` onto ``target`` with ICP.

    Args:
        source: :class:`~voxslam.localization.preprocess.PreparedCloud`, Open3D cloud or (N, 3) points.
        target: same kinds; must carry normals for point-to-plane (use
            :func:`voxslam.localization.preprocess.preprocess_frame` or ``estimate_normals``).
        init: 4x4 initial guess of the correction (default identity).
        max_distance: correspondence distance (m): pairs farther apart are ignored.
        icp_cfg: the solver settings (iterations and relative criteria, not a config
            section); default ``IcpConfig()``, the thesis's (50 iterations, 1e-3).
        method: ``"point_to_plane"`` or ``"point_to_point"``; default ``icp_cfg.method``.
    Returns:
        A :class:`RegistrationResult`; empty inputs or a failed solve give ``valid=False``
        (never an exception for data-dependent failures, never a non-finite matrix).
    """
    icp_cfg = icp_cfg or IcpConfig()
    method = method or icp_cfg.method
    _check_method(method)
    init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if not _is_rigid(init):
        raise InputError("ICP initial guess must be a finite rigid 4x4 transform")
    if max_distance <= 0:
        raise InputError(f"ICP correspondence distance must be > 0 m, got {max_distance}")
    src, tgt = as_open3d(source), as_open3d(target)

    def failed(message: str) -> RegistrationResult:
        return RegistrationResult(init.copy(), 0.0, float("nan"), 0, False, message)

    if len(src.points) == 0 or len(tgt.points) == 0:
        return failed(f"empty cloud (source {len(src.points)} points, target {len(tgt.points)} points)")
    if method == "point_to_plane" and not tgt.has_normals():
        raise InputError("point-to-plane ICP needs target normals; prepare the target with "
                         "voxslam.localization.preprocess.preprocess_frame / prepare_map_cloud or estimate_normals")
    result = icp(np.asarray(src.points), np.asarray(tgt.points), init, float(max_distance),
                 target_normals=np.asarray(tgt.normals) if method == "point_to_plane" else None,
                 max_iterations=int(icp_cfg.max_iterations), relative_fitness=float(icp_cfg.relative_fitness),
                 relative_rmse=float(icp_cfg.relative_rmse))
    transformation = result.transformation
    n_corr = result.correspondences
    fitness = result.fitness
    rmse = result.inlier_rmse if n_corr else float("nan")
    if not _is_rigid(transformation):
        return failed("ICP diverged (non-finite or non-rigid transformation)")
    if n_corr < MIN_CORRESPONDENCES:
        return RegistrationResult(init.copy(), fitness, rmse, n_corr, False,
                                  f"no overlap: {n_corr} correspondences within {max_distance} m "
                                  f"(need {MIN_CORRESPONDENCES})")
    return RegistrationResult(transformation, fitness, rmse, n_corr, True, "")

