"""Deterministic ICP on numpy arrays: the algorithm of Open3D's ``registration_icp``, bit-reproducible.

Open3D's ICP sums its normal equations and its inlier error over OpenMP threads in the
order the threads finish, so the same call twice differs in the last digits, and a loop
closure or a thesis run built on it does not repeat itself (measured here: the first loop
registration of a 7-Scenes run gave two different matrices in two runs). This module
computes the same iteration with a fixed summation order:

1. correspondences: each source point's nearest target point within ``max_distance`` (m)
   (:class:`scipy.spatial.cKDTree`, one query per iteration);
2. ``fitness`` = correspondences / source points, ``inlier_rmse`` = RMS of their
   point distances (m);
3. an update from the correspondences: point-to-plane, the Gauss-Newton step of
   ``sum(((s - t) . n_t)^2)`` linearised at the identity (``J = [s x n_t, n_t]``, rotation
   as ``Rz(gamma) Ry(beta) Rx(alpha)``, as Open3D); point-to-point, the closed-form rigid
   fit (Kabsch / Umeyama without scale);
4. ``T <- update @ T``; stop after ``max_iterations`` updates, or earlier when both the
   fitness and the inlier RMSE changed less than ``relative_fitness`` / ``relative_rmse``
   (absolute changes, as Open3D's criteria).

Frames: ``source`` and ``target`` are in one frame; the result maps source points onto
the target (``target ~ T @ source``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["IcpOutcome", "icp", "euler_update", "rigid_fit", "rigid_fits"]


@dataclass(frozen=True)
class IcpOutcome:
    """The last iteration's state of :func:`icp`.

    Attributes:
        transformation: 4x4 float64 ``T`` (target ~ T @ source).
        fitness: correspondences / source points at ``T``.
        inlier_rmse: RMS distance of those correspondences (m); 0 when there are none.
        correspondences: number of source points with a target point within the distance.
        iterations: updates applied.
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: int
    iterations: int


def euler_update(x: np.ndarray) -> np.ndarray:
    """4x4 transform of a 6-vector ``(alpha, beta, gamma, tx, ty, tz)`` (rad, m): rotation
    ``Rz(gamma) @ Ry(beta) @ Rx(alpha)``, then the translation (Open3D's
    ``TransformVector6dToMatrix4d``)."""
    a, b, g = (float(v) for v in x[:3])
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    out = np.eye(4)
    out[:3, :3] = np.array([[cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
                            [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
                            [-sb, cb * sa, cb * ca]])
    out[:3, 3] = x[3:6]
    return out


def rigid_fits(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B, 4, 4) rigid transforms, each minimising ``sum_i |T @ s_i - t_i|^2`` over one of
    B sets of paired points, (B, n, 3) ``source`` and ``target`` (Kabsch: SVD of the
    centred cross-covariance, reflection excluded)."""
    cs, ct = source.mean(axis=1, keepdims=True), target.mean(axis=1, keepdims=True)
    h = np.einsum("bni,bnj->bij", source - cs, target - ct)
    u, _, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, 1, 2), np.swapaxes(u, 1, 2)
    d = np.sign(np.linalg.det(v @ ut))
    d[d == 0] = 1.0
    flip = np.ones((len(source), 3))
    flip[:, 2] = d
    rot = (v * flip[:, None, :]) @ ut
    out = np.tile(np.eye(4), (len(source), 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = ct[:, 0] - np.einsum("bij,bj->bi", rot, cs[:, 0])
    return out


def rigid_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 rigid transform minimising ``sum |T @ s_i - t_i|^2`` over paired (N, 3) points
    (:func:`rigid_fits` of one set). Identity for fewer than 3 pairs."""
    if len(source) < 3:
        return np.eye(4)
    return rigid_fits(source[None], target[None])[0]


def _point_to_plane_update(src: np.ndarray, tgt: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    if len(src) == 0:
        return np.eye(4)
    r = np.einsum("ij,ij->i", src - tgt, nrm)
    jac = np.hstack([np.cross(src, nrm), nrm])
    jtj = jac.T @ jac
    jtr = jac.T @ r
    try:
        x = np.linalg.solve(jtj, -jtr)
    except np.linalg.LinAlgError:    # a singular system: no update (Open3D: identity)
        return np.eye(4)
    return euler_update(x) if np.isfinite(x).all() else np.eye(4)


def icp(source: np.ndarray, target: np.ndarray, init: np.ndarray, max_distance: float, *,
        target_normals: np.ndarray | None = None, max_iterations: int = 30,
        relative_fitness: float = 1e-6, relative_rmse: float = 1e-6,
        target_tree: cKDTree | None = None) -> IcpOutcome:
    """Align (N, 3) ``source`` onto (M, 3) ``target`` from the 4x4 ``init`` (see the module).

    Args:
        source, target: float64 points (m), one frame.
        init: initial ``T``.
        max_distance: correspondence distance (m).
        target_normals: (M, 3) unit normals: point-to-plane; ``None``: point-to-point.
        max_iterations, relative_fitness, relative_rmse: the stopping rule.
        target_tree: a :class:`cKDTree` of ``target`` to reuse (built when ``None``).
    Returns:
        An :class:`IcpOutcome`. The same inputs give bit-identical outputs.
    """
    src0 = np.ascontiguousarray(source, dtype=np.float64)
    tgt = np.ascontiguousarray(target, dtype=np.float64)
    tree = target_tree if target_tree is not None else cKDTree(tgt)
    transformation = np.asarray(init, dtype=np.float64).copy()

    def evaluate(t: np.ndarray):
        moved = src0 @ t[:3, :3].T + t[:3, 3]
        d, idx = tree.query(moved, k=1, distance_upper_bound=float(max_distance))
        ok = np.isfinite(d)
        n = int(np.count_nonzero(ok))
        fitness = n / len(src0) if len(src0) else 0.0
        rmse = float(np.sqrt(np.sum(d[ok] ** 2) / n)) if n else 0.0
        return moved[ok], idx[ok], fitness, rmse, n

    moved, idx, fitness, rmse, n = evaluate(transformation)
    iterations = 0
    for _ in range(int(max_iterations)):
        if target_normals is not None:
            update = _point_to_plane_update(moved, tgt[idx], target_normals[idx])
        else:
            update = rigid_fit(moved, tgt[idx])
        transformation = update @ transformation
        iterations += 1
        previous = (fitness, rmse)
        moved, idx, fitness, rmse, n = evaluate(transformation)
        if abs(previous[0] - fitness) < relative_fitness and abs(previous[1] - rmse) < relative_rmse:
            break
    return IcpOutcome(transformation, float(fitness), float(rmse), n, iterations)
