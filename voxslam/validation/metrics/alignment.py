"""Umeyama/Horn least-squares alignment of two corresponding point sequences.

``umeyama_alignment(src, dst)`` finds rotation ``R``, translation ``t`` and (optionally)
scale ``s`` minimising ``sum_i ||dst_i - (s R src_i + t)||^2`` (Umeyama, IEEE PAMI 1991,
eqs. 34-43), the same estimator and degeneracy test as evo's ``geometry.umeyama_alignment``.
"""

from __future__ import annotations

import numpy as np

from ...core.errors import MetricsError

__all__ = ["umeyama_alignment", "alignment_matrix", "apply_alignment", "align_positions", "MIN_ALIGN_POSES"]

MIN_ALIGN_POSES = 3


def umeyama_alignment(src, dst, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Similarity (or rigid) transform taking ``src`` points onto ``dst`` points.

    Args:
        src: (N, 3) points, e.g. estimated positions (m).
        dst: (N, 3) corresponding points, e.g. reference positions (m).
        with_scale: estimate the scale too (Sim(3)); otherwise ``s = 1`` (SE(3)).

    Returns:
        ``(R, t, s)``: (3, 3) rotation, (3,) translation in ``dst`` units, scalar scale, so
        that ``dst ~ s * src @ R.T + t``.

    Raises:
        MetricsError: fewer than 3 points, shape mismatch, or (with scale) identical source or
            identical target points, or no positive scale.

    Unlike evo, which refuses a covariance of rank < 2, collinear or motionless positions
    are accepted: Umeyama's formula still returns *a* least-squares minimiser (the rotation
    about the line is then arbitrary, but the residuals, hence the ATE, are the same for
    every minimiser). On every input evo accepts, the results are the same.
    """
    x = np.asarray(src, dtype=np.float64)
    y = np.asarray(dst, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise MetricsError(f"alignment needs two (N, 3) arrays of equal shape, got {x.shape} and {y.shape}")
    n = len(x)
    if n < MIN_ALIGN_POSES:
        raise MetricsError(
            f"alignment needs at least {MIN_ALIGN_POSES} associated poses, got {n}; "
            "use align='none' or a longer trajectory"
        )
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mean_x, y - mean_y
    sigma_x = np.linalg.norm(xc) ** 2 / n  # eq. 36
    cov = yc.T @ xc / n  # eq. 38
    u, d, vt = np.linalg.svd(cov)
    # "identical" to round-off: a mean is not exact, so a motionless cloud keeps ~1e-16 of spread
    spread_tol = 1e-9 * max(1.0, float(np.abs(x).max(initial=0.0)), float(np.abs(y).max(initial=0.0)))
    if with_scale and not np.sqrt(sigma_x) > spread_tol:
        raise MetricsError(
            f"Sim(3) alignment is degenerate: all {n} source positions are identical, so the "
            "scale is not determined; use align='se3' or 'none'"
        )
    if with_scale and not np.linalg.norm(yc) / np.sqrt(n) > spread_tol:
        raise MetricsError(
            f"Sim(3) alignment is degenerate: all {n} target (reference) positions are identical, so the "
            "best scale is 0 and every error would vanish; a reference that never moves cannot score a "
            "trajectory's shape: use align='se3' or 'none'"
        )
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        sign[2, 2] = -1.0  # keep a right-handed rotation (eq. 43)
    rot = u @ sign @ vt  # eq. 40
    scale = float(np.trace(np.diag(d) @ sign) / sigma_x) if with_scale else 1.0  # eq. 42
    if not scale > 0.0:
        raise MetricsError(
            f"Sim(3) alignment found no positive scale (s = {scale:.3g}): the two trajectories' positions do not "
            "correspond (another sequence, or poses paired wrongly); use align='se3' to see the error"
        )
    trans = mean_y - scale * rot @ mean_x  # eq. 41
    return rot, trans, scale


def alignment_matrix(rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """4x4 Sim(3) matrix ``[[s R, t], [0, 1]]``."""
    out = np.eye(4)
    out[:3, :3] = scale * np.asarray(rotation)
    out[:3, 3] = np.asarray(translation).reshape(3)
    return out


def align_positions(positions: np.ndarray, rotation, translation, scale: float = 1.0) -> np.ndarray:
    """``s R p + t`` for (N, 3) positions (scale first, then the rigid motion, like evo)."""
    return (scale * np.asarray(positions)) @ np.asarray(rotation).T + np.asarray(translation)


def apply_alignment(poses: np.ndarray, rotation, translation, scale: float = 1.0) -> np.ndarray:
    """Align (N, 4, 4) poses: scale the translations by ``s``, then left-multiply ``[R, t]``.

    The result keeps orthonormal rotations (``R @ R_i``), as evo's ``align(correct_scale=True)``.
    """
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, 3] *= scale
    rigid = alignment_matrix(rotation, translation, 1.0)
    return rigid @ out
