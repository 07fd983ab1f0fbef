"""Photometric alignment in image space: the current frame's edge pixels against the last keyframe's image.

The local map's intensity field (:func:`~voxslam.localization.odometry.local_map.plane_field_system`)
compares a point's luma with the map's colour *on the surface the point lies on*. Where the
only thing that fixes an axis is a silhouette (a white radiator standing out from a grey wall
while the camera slides along it: the radiator's front and the wall behind it are uniform, and
a point pushed past the radiator's edge leaves the radiator's cells instead of reaching a
grey one), that field has nothing to say: on the built-in sequence's frames 126-134 its cost
is flat to within noise over +-3 cm along the wall. In image space the same shift is plain to
see: warped into the keyframe's image, a radiator pixel pushed past the edge lands on the
grey wall. This module adds that residual (direct RGB-D alignment in the style of Steinbruecker
et al. 2011 / Kerl et al. 2013, with the keyframe as reference and no occlusion test, so a
silhouette votes):

- :func:`reference_image`: a keyframe's luma image, blurred by :data:`BLUR_RADIANS` (a
  Gaussian of that angular width, normalized over the pixels that have a point) with its
  gradients and its coverage, and the keyframe's pinhole model (fitted to its organized cloud);
- :func:`edge_points`: the current frame's pixels where its own blurred image has a gradient
  of at least :data:`MIN_GRADIENT` (per radian), their sensor-frame points and blurred luma.
  The selection depends on the colours alone, so moving the points (round-off, 10 um of
  jitter) moves every residual continuously and never swaps a pixel in or out;
- :func:`image_system`: the Gauss-Newton normal equations of ``r = I_kf(pi(kf_T_world p)) -
  I_s`` over those points, ``p = world_T_sensor s`` (Cauchy kernel, weights faded to zero
  where the keyframe's image has no coverage), in the same left-increment form as the local
  map's systems, so the two add.

All images are ``(height, width)`` arrays indexed ``[row, col]``; pixel coordinates ``u``
(column) and ``v`` (row) are pixel centres; points are in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import ndimage

from ...core.frame import Frame
from .local_map import CHUNK, KERNELS, _accumulate, _irls_weight, _symmetrize

__all__ = ["FrameImage", "ReferenceImage", "frame_image", "edge_points", "image_system", "pinhole_from_cloud"]

#: blur of both images: a Gaussian of this angular width (rad; 2 px at the built-in camera's
#: 292 px focal length, 4 px at a Kinect's 585): the width of the cost's basin around an edge
BLUR_RADIANS = 2.0 / 292.5
#: edge pixels: the blurred luma changes by at least this per radian (0.1 luma over ~6 px at 292 px)
MIN_GRADIENT = 5.0
#: at most this many edge pixels per frame (an even stride over the selected ones)
MAX_EDGE_POINTS = 4000
#: a pinhole model fitted to an organized cloud is used when every point reprojects within this (px)
MAX_REPROJECTION_PX = 0.5


@dataclass(frozen=True)
class FrameImage:
    """A frame's blurred luma image: pinhole ``(fx, fy, cx, cy)`` (px, fitted to its
    organized cloud), the blurred luma ``image``, its gradients ``grad_u``, ``grad_v`` (luma
    per pixel along columns / rows) and ``coverage`` (the blurred share of pixels that have
    a point, in [0, 1]); images (height, width)."""

    pinhole: tuple[float, float, float, float]
    image: np.ndarray
    grad_u: np.ndarray
    grad_v: np.ndarray
    coverage: np.ndarray


@dataclass(frozen=True)
class ReferenceImage:
    """A keyframe as the photometric reference: its :class:`FrameImage` and ``pose`` (4x4
    ``world_T_sensor``)."""

    pose: np.ndarray
    frame: FrameImage


def pinhole_from_cloud(points: np.ndarray, pixels: np.ndarray, width: int,
                       samples: int = 2000) -> tuple[float, float, float, float] | None:
    """``(fx, fy, cx, cy)`` (px) of the pinhole camera that produced an organized cloud
    (``points`` (N, 3) sensor frame, ``pixels`` (N,) flat ``row * width + col``): least
    squares of ``col = fx x / z + cx`` and ``row = fy y / z + cy`` over an even stride of
    about ``samples`` points. ``None`` when the cloud is not a pinhole image (one of them
    reprojects more than :data:`MAX_REPROJECTION_PX` off)."""
    sel = np.arange(0, len(points), max(1, len(points) // samples))
    pts, pix = points[sel], pixels[sel]
    z = pts[:, 2]
    ok = z > 1e-6
    if ok.sum() < 100:
        return None
    out = []
    for x, t in ((pts[ok, 0] / z[ok], pix[ok] % width), (pts[ok, 1] / z[ok], pix[ok] // width)):
        design = np.column_stack([x, np.ones_like(x)])
        t = t.astype(np.float64)
        (f, c), *_ = np.linalg.lstsq(design, t, rcond=None)
        if not (np.isfinite(f) and f > 0) or np.abs(design @ (f, c) - t).max() > MAX_REPROJECTION_PX:
            return None
        out.append((float(f), float(c)))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def frame_image(frame: Frame, intensities: np.ndarray | None) -> FrameImage | None:
    """The :class:`FrameImage` of ``frame`` with ``intensities`` (N,) the luma of its
    points: blurred by a Gaussian of :data:`BLUR_RADIANS` over the pixels that have a point
    (normalized convolution). ``None`` without colours or pixel indices, or when the cloud
    is not a pinhole image."""
    if (intensities is None or frame.pixels is None or frame.image_shape is None
            or len(frame.pixels) != len(frame.points)):
        return None
    h, w = frame.image_shape
    pinhole = pinhole_from_cloud(frame.points, frame.pixels, w)
    if pinhole is None:
        return None
    lum = np.zeros(h * w)
    have = np.zeros(h * w)
    lum[frame.pixels] = intensities
    have[frame.pixels] = 1.0
    sigma = BLUR_RADIANS * pinhole[0]
    num = ndimage.gaussian_filter(lum.reshape(h, w), sigma, mode="constant")
    coverage = ndimage.gaussian_filter(have.reshape(h, w), sigma, mode="constant")
    image = np.where(coverage > 1e-6, num / np.maximum(coverage, 1e-6), 0.0)
    grad_v, grad_u = np.gradient(image)
    return FrameImage(pinhole, image, grad_u, grad_v, coverage)


def edge_points(frame: Frame, image: FrameImage, min_range: float,
                max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame's edge pixels: ``(points (K, 3) sensor frame m, luma (K,))``, the luma from
    its blurred ``image`` (:func:`frame_image`): pixels whose blurred luma changes by at
    least :data:`MIN_GRADIENT` per radian, fully covered, within ``[min_range, max_range]``
    (m), at most :data:`MAX_EDGE_POINTS` (an even stride)."""
    pix = frame.pixels
    strength = np.hypot(image.grad_u, image.grad_v).reshape(-1)[pix] * image.pinhole[0]  # luma per radian
    rng = np.linalg.norm(frame.points, axis=1)
    keep = np.flatnonzero((strength >= MIN_GRADIENT) & (image.coverage.reshape(-1)[pix] > 0.99)
                          & (rng >= min_range) & (rng <= max_range))
    if len(keep) > MAX_EDGE_POINTS:
        keep = keep[np.linspace(0, len(keep) - 1, MAX_EDGE_POINTS).round().astype(np.int64)]
    return np.ascontiguousarray(frame.points[keep]), image.image.reshape(-1)[pix[keep]]


@nb.njit(cache=True, inline="always")
def _bilinear(img, r0, c0, a, b):
    return ((1.0 - a) * (1.0 - b) * img[r0, c0] + a * (1.0 - b) * img[r0, c0 + 1]
            + (1.0 - a) * b * img[r0 + 1, c0] + a * b * img[r0 + 1, c0 + 1])


@nb.njit(cache=True, nogil=True, parallel=True)
def _image_terms(src, src_int, rot, trans, kf_rot, kf_trans, fx, fy, cx, cy, img, gu, gv, cov, kernel, scale):
    """Per point (parallel, independent): world point, gradient of the residual in the world
    frame, weight and residual ``(px, py, pz, jx, jy, jz, w, r)``; ``kept[i]`` false when
    the point falls outside the reference image, behind its camera or off its coverage."""
    n = src.shape[0]
    h, w = img.shape
    kept = np.zeros(n, np.bool_)
    out = np.empty((n, 8))
    for task in nb.prange((n + CHUNK - 1) // CHUNK):
        for i in range(task * CHUNK, min(n, (task + 1) * CHUNK)):
            px = rot[0, 0] * src[i, 0] + rot[0, 1] * src[i, 1] + rot[0, 2] * src[i, 2] + trans[0]
            py = rot[1, 0] * src[i, 0] + rot[1, 1] * src[i, 1] + rot[1, 2] * src[i, 2] + trans[1]
            pz = rot[2, 0] * src[i, 0] + rot[2, 1] * src[i, 1] + rot[2, 2] * src[i, 2] + trans[2]
            dx, dy, dz = px - kf_trans[0], py - kf_trans[1], pz - kf_trans[2]
            # q = kf_R^T (p - kf_t): the point in the reference camera
            qx = kf_rot[0, 0] * dx + kf_rot[1, 0] * dy + kf_rot[2, 0] * dz
            qy = kf_rot[0, 1] * dx + kf_rot[1, 1] * dy + kf_rot[2, 1] * dz
            qz = kf_rot[0, 2] * dx + kf_rot[1, 2] * dy + kf_rot[2, 2] * dz
            if qz <= 1e-3:
                continue
            u = fx * qx / qz + cx
            v = fy * qy / qz + cy
            if not (u >= 0.0 and v >= 0.0 and u < w - 1.0 and v < h - 1.0):
                continue
            c0, r0 = np.int64(np.floor(u)), np.int64(np.floor(v))
            a, b = u - c0, v - r0
            fade = 2.0 * _bilinear(cov, r0, c0, a, b) - 1.0  # full weight on covered pixels, none at half cover
            if fade <= 0.0:
                continue
            if fade > 1.0:
                fade = 1.0
            res = _bilinear(img, r0, c0, a, b) - src_int[i]
            wt = _irls_weight(kernel, res, scale)
            if wt <= 0.0:
                continue
            du, dv = _bilinear(gu, r0, c0, a, b), _bilinear(gv, r0, c0, a, b)
            # d r / d q, then to the world frame: d r / d p = kf_R (d r / d q)
            ex, ey = du * fx / qz, dv * fy / qz
            ez = -(ex * qx + ey * qy) / qz
            out[i, 0], out[i, 1], out[i, 2] = px, py, pz
            out[i, 3] = kf_rot[0, 0] * ex + kf_rot[0, 1] * ey + kf_rot[0, 2] * ez
            out[i, 4] = kf_rot[1, 0] * ex + kf_rot[1, 1] * ey + kf_rot[1, 2] * ez
            out[i, 5] = kf_rot[2, 0] * ex + kf_rot[2, 1] * ey + kf_rot[2, 2] * ez
            out[i, 6], out[i, 7] = wt * fade, res
            kept[i] = True
    return kept, out


@nb.njit(cache=True, nogil=True)
def _image_system(src, src_int, rot, trans, kf_rot, kf_trans, fx, fy, cx, cy, img, gu, gv, cov, kernel, scale,
                  inv_var):
    kept, out = _image_terms(src, src_int, rot, trans, kf_rot, kf_trans, fx, fy, cx, cy, img, gu, gv, cov,
                             kernel, scale)
    hess = np.zeros((6, 6))
    grad = np.zeros(6)
    jac = np.empty(6)
    cost = 0.0
    n_in = 0
    for i in range(src.shape[0]):  # in point order, one thread: the same sums at any thread count
        if not kept[i]:
            continue
        w = out[i, 6] * inv_var
        _accumulate(hess, grad, jac, out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5], w, out[i, 7])
        cost += w * out[i, 7] * out[i, 7]
        n_in += 1
    _symmetrize(hess)
    return hess, grad, cost, n_in


def image_system(points: np.ndarray, intensities: np.ndarray, pose: np.ndarray, reference: ReferenceImage,
                 sigma: float, scale: float, kernel: str = "cauchy"):
    """Gauss-Newton normal equations ``(H (6, 6), g (6,), cost, n_used)`` of the photometric
    residuals of :func:`edge_points` ``points`` / ``intensities`` at ``pose`` (4x4
    ``world_T_sensor``) against ``reference``: ``r = I_ref(pi(ref_T_world p)) - I_s``, weight
    ``kernel(r; scale) / sigma^2`` (luma) times the reference's coverage fade, direction
    ``J = [p x grad r, grad r]`` (left increment, world frame) as
    :func:`~voxslam.localization.odometry.local_map.plane_field_system`."""
    im = reference.frame
    fx, fy, cx, cy = im.pinhole
    return _image_system(np.ascontiguousarray(points, dtype=np.float64),
                         np.ascontiguousarray(intensities, dtype=np.float64),
                         np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3]),
                         np.ascontiguousarray(reference.pose[:3, :3]), np.ascontiguousarray(reference.pose[:3, 3]),
                         fx, fy, cx, cy, im.image, im.grad_u, im.grad_v, im.coverage,
                         KERNELS[kernel], float(scale), 1.0 / float(sigma) ** 2)
