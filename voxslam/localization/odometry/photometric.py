"""Colour where geometry is blind: photometric alignment along degenerate translation axes.

In front of a bare wall and the floor, point-to-plane ICP constrains five of the six
degrees of freedom; the translation along the wall-floor line is unobservable from depth
and :func:`voxslam.localization.odometry.keep_prior_along_degenerate_axes` keeps the motion prior's
value there — which drifts by tens of centimetres over a few seconds of hand-held motion.
An RGB-D camera also sees the *colour* of those planes (floor tiles, a skirting board, a
poster). Following Park, Zhou and Koltun's coloured ICP (ICCV 2017), every target point
``p`` carries its intensity ``I_p`` and the intensity gradient ``g_p`` on its tangent
plane, so the target's intensity near ``p`` is ``I_p + g_p . (x - p)``; a frame point
``x`` of intensity ``I_x`` then has the photometric residual

    r = I_p + g_p . (x - p) - I_x,

and moving the frame by ``s`` along the weak axes ``A`` (3 x K) changes it by
``g_p^T A s``. :func:`align_weak_axes` solves for ``s`` alone (robust Gauss-Newton, Huber
weights) — the geometry keeps the other axes and the rotation — and applies only the
directions the colour actually determines: each eigen-direction of the photometric
information ``J^T W J`` whose standard deviation (residual variance times the inverse
information) is below ``max_std``. A plain floor yields no information and no shift; the
motion prior stays, as without colour.

:class:`ColorKeyframes` keeps the last few keyframes' raw coloured clouds (references to
the frames' arrays, placed in the world by their poses; no work at insertion) and builds
the target (downsampled points, normals, intensities, gradients, KD-tree) lazily, only
when a degenerate frame needs it.

Frames: clouds are sensor-frame points (m) with RGB in [0, 1]; poses ``world_T_sensor``
4x4; axes are unit column vectors in the world frame; intensity is luma in [0, 1].
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..preprocess import downsample, estimate_normals

__all__ = ["ColorKeyframes", "PhotometricTarget", "PhotometricResult", "align_weak_axes", "luma"]

#: Rec. 601 luma weights of R, G, B.
LUMA = np.array([0.299, 0.587, 0.114])


def luma(colors: np.ndarray) -> np.ndarray:
    """(N,) intensity in [0, 1] of (N, 3) RGB colours in [0, 1]."""
    return np.asarray(colors, dtype=np.float64) @ LUMA


@dataclass
class PhotometricTarget:
    """World-frame target of the photometric alignment.

    Attributes:
        points: (M, 3) points (m); normals: (M, 3) unit normals; intensity: (M,) luma;
        gradient: (M, 3) intensity gradient on each point's tangent plane (1/m);
        tree: ``scipy.spatial.cKDTree`` over ``points``.
    """

    points: np.ndarray
    normals: np.ndarray
    intensity: np.ndarray
    gradient: np.ndarray
    tree: object

    @classmethod
    def build(cls, points: np.ndarray, colors: np.ndarray, normal_radius: float,
              neighbors: int = 10) -> "PhotometricTarget":
        """Normals (:func:`voxslam.localization.preprocess.estimate_normals`, ``normal_radius``) and
        tangent-plane gradients (least squares over the ``neighbors`` nearest points, Park et
        al. eq. 10) of a coloured cloud."""
        normals = estimate_normals(points, normal_radius)
        intensity = luma(colors)
        tree = cKDTree(points)
        k = int(min(neighbors, len(points)))
        _, idx = tree.query(points, k=k)
        idx = idx.reshape(len(points), k)
        rel = points[idx] - points[:, None, :]                            # (M, k, 3)
        off_plane = np.einsum("mkj,mj->mk", rel, normals)
        # only neighbours on the point's own plane (within ~15 deg of it): across a crease
        # or an occluding edge the colour change is not a gradient of this surface
        on_plane = (np.abs(off_plane) <= 0.25 * np.linalg.norm(rel, axis=2)).astype(np.float64)
        rel -= off_plane[..., None] * normals[:, None, :]                  # onto the tangent plane
        rel *= on_plane[..., None]
        diff = (intensity[idx] - intensity[:, None]) * on_plane            # (M, k)
        ata = np.einsum("mki,mkj->mij", rel, rel) + np.einsum("mi,mj->mij", normals, normals) * k
        ata += 1e-9 * np.eye(3)
        atb = np.einsum("mki,mk->mi", rel, diff)
        gradient = np.linalg.solve(ata, atb[..., None])[..., 0]
        # a point with too few neighbours on its plane (an edge, a corner) carries no gradient
        gradient[on_plane.sum(axis=1) < min(6, k - 1)] = 0.0
        return cls(points, normals, intensity, gradient, tree)

class ColorKeyframes:
    """The last ``capacity`` keyframes' coloured clouds, as one lazily built target.

    Args:
        capacity: keyframes kept (oldest dropped first), >= 1.
        voxel_size: target downsampling cell (m), > 0.
        normal_radius: radius of the target normals' neighbourhood (m), > 0.
    """

    def __init__(self, capacity: int, voxel_size: float, normal_radius: float) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.voxel_size = float(voxel_size)
        self.normal_radius = float(normal_radius)
        self._frames: deque = deque(maxlen=int(capacity))
        self._target: PhotometricTarget | None = None

    def __len__(self) -> int:
        return len(self._frames)

    def clear(self) -> None:
        self._frames.clear()
        self._target = None

    def add(self, points: np.ndarray, colors: np.ndarray, pose: np.ndarray) -> None:
        """Remember a keyframe: (N, 3) sensor-frame points, (N, 3) RGB in [0, 1], its 4x4
        ``world_T_sensor``. The arrays are kept by reference (not copied) until the
        keyframe is first used, then replaced by their downsampled copy."""
        self._frames.append([points, colors, np.array(pose, dtype=np.float64), False])
        self._target = None

    def target(self) -> PhotometricTarget:
        """The :class:`PhotometricTarget` of the kept keyframes: their clouds placed in
        the world, merged and downsampled again (overlaps averaged), built on first use."""
        if self._target is None:
            pts, cols = [], []
            for entry in self._frames:
                if not entry[3]:
                    entry[0], entry[1] = downsample(entry[0], self.voxel_size, colors=entry[1])
                    entry[3] = True
                points, colors, pose, _ = entry
                pts.append(points @ pose[:3, :3].T + pose[:3, 3])
                cols.append(colors)
            p, c = downsample(np.vstack(pts), self.voxel_size, colors=np.vstack(cols))
            self._target = PhotometricTarget.build(p, c, self.normal_radius)
        return self._target


@dataclass
class PhotometricResult:
    """Outcome of :func:`align_weak_axes`.

    Attributes:
        pose: the refined 4x4 ``world_T_sensor`` (the input estimate if nothing applied).
        shift: (3,) world-frame change of the position (m), within the weak axes' span.
        std: (K,) standard deviation (m) of the shift along each eigen-direction of the
            photometric information (inf where the colour carries none).
        applied: number of directions applied (those with ``std < max_std``).
        matches: frame points with a target point within ``max_distance``.
        message: why nothing was applied, or "".
    """

    pose: np.ndarray
    shift: np.ndarray
    std: np.ndarray
    applied: int
    matches: int
    message: str = ""


def _gauss_newton(world, intensity, axes, target, s, *, max_distance, plane_distance, huber, max_iterations,
                  tolerance, min_matches):
    """Robust Gauss-Newton over the shift ``s`` (K,) along ``axes`` from a start ``s``.
    Returns ``(s, information (K, K), residual variance, matches)``; ``s`` is None when
    too few points matched."""
    k = axes.shape[1]
    hess, sigma2, matches = np.zeros((k, k)), np.inf, 0
    for _ in range(max_iterations):
        moved = world + axes @ s
        dist, idx = target.tree.query(moved, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        j = np.where(ok, idx, 0)
        # only frame points on the target point's plane: the residual model is its tangent plane
        off = np.abs(np.einsum("ij,ij->i", target.normals[j], moved - target.points[j]))
        ok &= off <= plane_distance
        matches = int(ok.sum())
        if matches < max(min_matches, k + 1):
            return None, hess, sigma2, matches
        j = j[ok]
        grad = target.gradient[j]
        r = target.intensity[j] + np.einsum("ij,ij->i", grad, moved[ok] - target.points[j]) - intensity[ok]
        jac = grad @ axes                                                    # (n, K)
        w = np.minimum(1.0, huber / np.maximum(np.abs(r), 1e-12))           # Huber IRLS weights
        hess = jac.T @ (w[:, None] * jac)
        sigma2 = float(np.sum(w * r * r) / max(matches - k, 1))
        step = -np.linalg.lstsq(hess + 1e-12 * np.eye(k), jac.T @ (w * r), rcond=None)[0]
        s = s + step
        if np.linalg.norm(step) < tolerance:
            break
    return s, hess, sigma2, matches


def align_weak_axes(points: np.ndarray, colors: np.ndarray, estimate: np.ndarray, weak_axes: np.ndarray,
                    target: PhotometricTarget, *, max_distance: float, plane_distance: float,
                    max_std: float, max_shift: float, basin: float | None = None, huber: float = 0.05,
                    max_iterations: int = 10, tolerance: float = 1e-4, min_matches: int = 50) -> PhotometricResult:
    """Photometric Gauss-Newton over the shift along the weak axes only (see the module).

    The solve runs from the estimate and from two starts ``basin`` m to either side of it
    along the weak axes; the colour is trusted only if all three converge to the same
    shift (within ``max_std``): a clear, attracting minimum. Depth noise on oblique
    surfaces and view-dependent occlusion edges bias the intensity model; such a biased
    or flat cost has no common minimum and the estimate is left alone. The statistical
    test (standard deviation below ``max_std``) then selects the directions applied.

    Args:
        points, colors: (N, 3) sensor-frame points (m) and RGB in [0, 1] (already
            downsampled: every point costs a KD-tree query per iteration).
        estimate: 4x4 ``world_T_sensor`` of the geometric registration (prior along the
            weak axes): the starting point; only its position can change.
        weak_axes: (3, K) orthonormal world-frame axes, K >= 1.
        target: the photometric target (world frame).
        max_distance: correspondence distance (m).
        plane_distance: a match counts only if the frame point lies within this distance
            (m) of the target point's tangent plane.
        max_std: apply a direction only if the shift's standard deviation along it is
            below this (m); also the agreement required between the three starts.
        max_shift: apply nothing if the shift is longer than this (m): an implausible jump.
        basin: offset of the two extra starts (m); default ``max_distance / 3``.
        huber: Huber threshold of the intensity residuals (intensity units).
        max_iterations, tolerance: Gauss-Newton stops after this many iterations or when
            the update is shorter than ``tolerance`` (m).
        min_matches: apply nothing with fewer correspondences.
    Returns:
        A :class:`PhotometricResult`.
    """
    estimate = np.asarray(estimate, dtype=np.float64)
    axes = np.asarray(weak_axes, dtype=np.float64).reshape(3, -1)
    k = axes.shape[1]
    world = points @ estimate[:3, :3].T + estimate[:3, 3]
    intensity = luma(colors)
    options = dict(max_distance=max_distance, plane_distance=plane_distance, huber=huber,
                   max_iterations=max_iterations, tolerance=tolerance, min_matches=min_matches)
    s, hess, sigma2, matches = _gauss_newton(world, intensity, axes, target, np.zeros(k), **options)
    if s is None:
        return PhotometricResult(estimate, np.zeros(3), np.full(k, np.inf), 0, matches,
                                 f"{matches} colour matches within {max_distance:.3f} m")
    offset = (max_distance / 3.0 if basin is None else basin) * np.ones(k) / np.sqrt(k)
    for start in (offset, -offset):
        other = _gauss_newton(world, intensity, axes, target, start, **options)[0]
        if other is None or np.linalg.norm(other - s) > max_std:
            return PhotometricResult(estimate, np.zeros(3), np.full(k, np.inf), 0, matches,
                                     "no common colour minimum from starts "
                                     f"{100 * np.linalg.norm(start):.1f} cm apart")
    eigval, eigvec = np.linalg.eigh(hess)
    std = np.sqrt(sigma2 / np.maximum(eigval, 1e-300))
    good = eigvec[:, std < max_std]
    applied = int(good.shape[1])
    if applied == 0:
        return PhotometricResult(estimate, np.zeros(3), std, 0, matches,
                                 f"colour too weak along the axis (std {std.min() * 100:.1f} cm >= "
                                 f"{max_std * 100:.1f} cm)")
    shift = axes @ (good @ (good.T @ s))
    if np.linalg.norm(shift) > max_shift:
        return PhotometricResult(estimate, np.zeros(3), std, 0, matches,
                                 f"implausible colour shift {np.linalg.norm(shift):.3f} m > {max_shift} m")
    pose = estimate.copy()
    pose[:3, 3] += shift
    return PhotometricResult(pose, shift, std, applied, matches)
