"""One Gauss-Newton update of the odometry's registration, compiled.

:func:`~voxslam.localization.odometry.localizer.register_to_map` iterates: the normal
equations ``(H, g)`` of the residuals at the current pose (from the local map's and the image
kernels), the soft motion prior added, a 6x6 solve, the pose moved by the increment. The
systems come from numba kernels in microseconds per point; done with numpy, the rest of an
iteration (a dozen small array operations, two 6x6 solves, a rotation's logarithm and
exponential) cost about 0.2 ms, a tenth of a frame's registration. Here it is one call.

Conventions (as :func:`~voxslam.localization.odometry.local_map.point_to_plane_system`):
poses are 4x4 ``world_T_sensor``; the increment ``xi = (omega, v)`` (rad, m) acts on the
left, ``T <- [exp(omega) | v] T``; ``H`` is 6x6 and ``g`` the 6-vector ``sum w J r`` (the
step solves ``H xi = -g``).
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["gauss_newton_step", "left_update", "left_error"]


@nb.njit(cache=True, nogil=True)
def _rotvec(r):
    """Axis-angle vector (rad) of the 3x3 rotation ``r``, via its unit quaternion (Shepperd's
    branch choice, ``w >= 0``), as :func:`voxslam.core.se3.matrix_to_rotvec`."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        qx, qy, qz, qw = (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        qx, qy, qz, qw = 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        qx, qy, qz, qw = (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        qx, qy, qz, qw = (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s
    norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    if qw < 0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    sn = np.sqrt(qx * qx + qy * qy + qz * qz)
    scale = 2.0 if sn < 1e-12 else 2.0 * np.arctan2(sn, qw) / sn
    return np.array([qx * scale, qy * scale, qz * scale])


@nb.njit(cache=True, nogil=True)
def left_error(pose, reference):
    """``xi = (omega, v)`` with ``[exp(omega) | v] reference ~ pose`` (the left increment from
    ``reference`` to ``pose``, 4x4 each; first order in the translation)."""
    rot = np.ascontiguousarray(pose[:3, :3]) @ np.ascontiguousarray(reference[:3, :3].T)
    out = np.empty(6)
    out[:3] = _rotvec(rot)
    out[3:] = pose[:3, 3] - rot @ np.ascontiguousarray(reference[:3, 3])
    return out


@nb.njit(cache=True, nogil=True)
def left_update(xi, pose):
    """``[exp(omega) | v] pose`` for ``xi = (omega, v)`` (Rodrigues)."""
    wx, wy, wz = xi[0], xi[1], xi[2]
    theta = np.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < 1e-12:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / (theta * theta)
    k = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
    step = np.eye(4)
    step[:3, :3] += a * k + b * (k @ k)
    step[0, 3], step[1, 3], step[2, 3] = xi[3], xi[4], xi[5]
    return step @ np.ascontiguousarray(pose)


@nb.njit(cache=True, nogil=True)
def gauss_newton_step(hess, grad, pose, prior, prior_weight):
    """The increment ``xi`` (6,) of one Gauss-Newton iteration at ``pose`` for the normal
    equations ``(hess, grad)`` (float64), NaN when the system is exactly singular or not
    finite.

    With ``prior_weight > 0`` a soft prior pulls towards ``prior`` (4x4 ``world_T_sensor``)
    along the directions the data leaves (nearly) free: ``prior_weight`` times the mean
    eigenvalue of each 3x3 block of ``H``, taken in increments about the sensor, ``(omega,
    v + omega x c)`` with ``c`` the sensor position (about the world origin the lever arm would
    make the rotation block, and its prior, grow with the distance travelled). With ``M`` that
    change of variables (``[[I, 0], [-[c]x, I]]``) and ``L = diag(la I, lb I)`` the prior adds
    ``M^T L M`` to ``H`` and ``M^T L M e`` to ``g``, ``e`` the left error of the pose from the
    prior; ``la`` and ``lb`` are ``prior_weight / 3`` times the traces of the blocks of
    ``M^-T H M^-1`` (with ``S = [c]x``, ``M^-1 = [[I, 0], [S, I]]``: rotation block
    ``A + B S + S^T B^T + S^T D S``, translation block ``D``). A ``1e-12 trace`` ridge keeps
    an exactly singular system finite."""
    system = hess.copy()
    rhs = grad.copy()
    if prior_weight > 0:
        cx, cy, cz = pose[0, 3], pose[1, 3], pose[2, 3]
        s = np.array([[0.0, -cz, cy], [cz, 0.0, -cx], [-cy, cx, 0.0]])
        a, b, d = hess[:3, :3].copy(), hess[:3, 3:].copy(), hess[3:, 3:].copy()
        st = -s  # [c]x^T
        top = a + b @ s + st @ np.ascontiguousarray(b.T) + st @ d @ s
        la = (top[0, 0] + top[1, 1] + top[2, 2]) * (prior_weight / 3.0)
        lb = (d[0, 0] + d[1, 1] + d[2, 2]) * (prior_weight / 3.0)
        m = np.eye(6)
        m[3:, :3] = -s
        lm = m.copy()
        lm[:3, :] *= la
        lm[3:, :] *= lb
        reg = np.ascontiguousarray(m.T) @ lm
        system += reg
        rhs += reg @ left_error(pose, prior)
    ridge = 1e-12 * (system[0, 0] + system[1, 1] + system[2, 2] + system[3, 3] + system[4, 4] + system[5, 5])
    for i in range(6):
        system[i, i] += ridge
    xi = np.full(6, np.nan)
    if not (np.isfinite(system).all() and np.isfinite(rhs).all()):
        return xi
    try:  # LU, as numpy's solve; an exactly singular matrix gives NaN instead of raising
        xi = np.linalg.solve(system, -rhs)
    except Exception:  # noqa: BLE001 - numba raises a generic LinAlgError on a singular matrix
        xi = np.full(6, np.nan)
    return xi
