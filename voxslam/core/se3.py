"""SE(3) helpers on 4x4 float64 homogeneous matrices.

Conventions (see DESIGN.md): a pose is ``world_T_sensor``, a 4x4 matrix that maps points
from the sensor frame into the world frame; quaternions are in ROS order ``(x, y, z, w)``;
distances are in metres and angles in degrees unless a name says ``_rad``.
All functions accept a single pose ``(4, 4)`` or a stack ``(N, 4, 4)`` where noted.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = [
    "identity",
    "make_pose",
    "inverse",
    "relative",
    "transform_points",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotation_angle_deg",
    "translation_distance",
    "pose_distance",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "slerp_rotation",
    "orthonormalize",
]


def identity() -> np.ndarray:
    """The 4x4 identity pose."""
    return np.eye(4)


def make_pose(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """Assemble a 4x4 pose from a 3x3 rotation and a 3-vector translation (metres)."""
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = np.asarray(rotation, dtype=np.float64)
    if translation is not None:
        pose[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return pose


def inverse(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a stack of them), exact for SE(3)."""
    pose = np.asarray(pose, dtype=np.float64)
    rot_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    out = np.zeros_like(pose)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, pose[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
    """Motion from pose ``a`` to pose ``b``: ``a_T_b = inv(world_T_a) @ world_T_b``."""
    return inverse(pose_a) @ np.asarray(pose_b, dtype=np.float64)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points; returns a new (N, 3) float64 array."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ pose[:3, :3].T + pose[:3, 3]


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix (3x3, or (N,3,3)) from unit quaternion(s) in xyzw order.

    The quaternion is normalised first; a zero-norm quaternion raises :class:`InputError`.
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
        raise InputError("quaternion has zero or non-finite norm; expected (x, y, z, w) with |q| = 1")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rot = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )
    return rot.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) xyzw with w >= 0 from rotation matrix/matrices (..., 3, 3)."""
    rot = np.asarray(rotation, dtype=np.float64)[..., :3, :3]
    flat = rot.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):  # robust branch choice (Shepperd); few calls per frame
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            out[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            out[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            out[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1
    return out.reshape(rot.shape[:-2] + (4,))


def rotation_angle_deg(rotation: np.ndarray) -> np.ndarray | float:
    """Rotation angle in degrees of (..., 3, 3) matrices, from trace(R) with clipping."""
    rot = np.asarray(rotation, dtype=np.float64)[..., :3, :3]
    cos = (np.trace(rot, axis1=-2, axis2=-1) - 1.0) / 2.0
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return float(angle) if np.ndim(angle) == 0 else angle


def translation_distance(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray | float:
    """Euclidean distance (m) between the positions of two poses (or stacks)."""
    d = np.linalg.norm(np.asarray(pose_a)[..., :3, 3] - np.asarray(pose_b)[..., :3, 3], axis=-1)
    return float(d) if np.ndim(d) == 0 else d


def pose_distance(transform: np.ndarray) -> tuple[float, float]:
    """Size of a relative transform: (translation in m, rotation angle in deg)."""
    t = np.asarray(transform, dtype=np.float64)
    return float(np.linalg.norm(t[:3, 3])), float(rotation_angle_deg(t[:3, :3]))


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: axis-angle vector(s) (..., 3) in radians to rotation matrix/matrices."""
    v = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of a 3x3 rotation matrix, via its quaternion."""
    q = matrix_to_quat(rotation)
    xyz, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return xyz * scale[..., None]


def slerp_rotation(rot_a: np.ndarray, rot_b: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """Geodesic interpolation ``R_a exp(alpha log(R_a^T R_b))``; alpha in [0, 1]."""
    alpha = np.asarray(alpha, dtype=np.float64)
    delta = np.swapaxes(rot_a, -1, -2) @ rot_b
    return rot_a @ rotvec_to_matrix(matrix_to_rotvec(delta) * alpha[..., None])


#: Largest |R^T R - I| accepted for a pose a user or a file gives (rotations written with 2-3
#: decimals deviate by about 1e-3; a transposed, scaled or mirrored pose fails by far more).
USER_ROTATION_TOL = 1e-2


def first_non_rigid(poses: np.ndarray, rotation_tol: float = 1e-6, row_tol: float = 1e-9) -> int | None:
    """Index of the first of (K, 4, 4) ``poses`` that is not a finite rigid transform, else
    ``None``: every entry finite (a NaN translation is not a pose either), its rotation block
    orthonormal (``|R^T R - I|`` at most ``rotation_tol``) with determinant +1, and its last
    row ``(0, 0, 0, 1)`` to ``row_tol``. A transposed pose (the translation in the last row)
    fails the last test."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return None
    finite = np.isfinite(poses).reshape(len(poses), -1).all(axis=1)
    rot = np.where(finite[:, None, None], poses[:, :3, :3], 0.0)   # no NaN into det (its RuntimeWarning)
    bad = (~finite
           | (np.abs(np.einsum("kij,kil->kjl", rot, rot) - np.eye(3)).reshape(len(poses), -1).max(axis=1) > rotation_tol)
           | ~(np.linalg.det(rot) > 0) | (np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > row_tol))
    hits = np.flatnonzero(bad)
    return int(hits[0]) if len(hits) else None


def looks_transposed(pose: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether a 4x4 ``pose`` that is not rigid looks like a transposed one: its translation
    column is zero while its last row holds what should be there (a row/column-major mix-up)."""
    pose = np.asarray(pose, dtype=np.float64)
    return bool(np.abs(pose[:3, 3]).max() <= tol and np.abs(pose[3, :3]).max() > tol)


def orthonormalize(rotation: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (SVD projection), det = +1."""
    u, _, vt = np.linalg.svd(np.asarray(rotation, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None] if np.ndim(d) else d
    return u @ vt
