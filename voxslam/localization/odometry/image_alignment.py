"""Photometric alignment in image space: the current frame's edge pixels against the previous frame's image.

The local map's intensity field (:func:`~voxslam.localization.odometry.local_map.plane_field_system`)
compares a point's luma with the map's colour *on the surface the point lies on*. Where the
only thing that fixes an axis is a silhouette (a white radiator standing out from a grey wall
while the camera slides along it: the radiator's front and the wall behind it are uniform, and
a point pushed past the radiator's edge leaves the radiator's cells instead of reaching a
grey one), that field has nothing to say: on the built-in sequence's frames 126-134 its cost
is flat to within noise over +-3 cm along the wall. In image space the same shift is plain to
see: warped into an earlier frame's image, a radiator pixel pushed past the edge lands on the
grey wall. This module adds that residual (direct RGB-D alignment in the style of Steinbruecker
et al. 2011 / Kerl et al. 2013; a point in front of what the reference saw keeps its say, so a
silhouette votes, one behind it is hidden there and fades out). The reference is the last
registered frame, not the last keyframe: both images are blurred by the same number of
pixels, so a near surface, whose image grows as the camera approaches, is blurred over less
of itself in the later view, and the cost prefers the pose that undoes the growth (seed 1's
frame 272, through a door past a jamb 0.8 m away, keyframe one frame back: the edge pixels
within 1.5 m put the minimum along the viewing direction 6 mm or more short of the true
pose, those beyond 3 m at it). A frame's baseline is a few centimetres at most.

- :func:`frame_image`: a frame's luma image, blurred by :data:`BLUR_RADIANS` (a Gaussian of
  that angular width, normalized over the pixels that have a point) with its gradients and
  its coverage and its depth, and the camera's pinhole model (fitted to the organized cloud);
  a registered frame's, with its pose, is the :class:`ReferenceImage`;
- :func:`edge_points`: the current frame's pixels where its own blurred image has a gradient
  of at least :data:`MIN_GRADIENT` (per radian), their sensor-frame points and blurred luma.
  The selection depends on the colours (and the range crop) alone, so moving the points
  (round-off, 10 um of jitter) moves every residual continuously instead of swapping pixels
  in or out;
- :func:`image_system`: the Gauss-Newton normal equations of ``r = I_ref(pi(ref_T_world p)) -
  I_s`` over those points, ``p = world_T_sensor s`` (Cauchy kernel, weights faded to zero
  where the reference image has no coverage or the point is hidden behind what it saw), in
  the same left-increment form as the local map's systems, so the two add.

All images are ``(height, width)`` arrays indexed ``[row, col]``; pixel coordinates ``u``
(column) and ``v`` (row) are pixel centres; points are in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from ...core.frame import Frame
from ...core.sensor import AXIAL_SIGMA_COEFFS
from .local_map import CHUNK, KERNELS, _accumulate, _irls_weight, _new_system, _symmetrize

__all__ = ["FrameImage", "ReferenceImage", "frame_image", "edge_points", "image_system", "pinhole_from_cloud"]

#: blur of both images: a Gaussian of this angular width (rad; 2 px at the built-in camera's
#: 292 px focal length, 4 px at a Kinect's 585): the width of the cost's basin around an edge
BLUR_RADIANS = 2.0 / 292.5
#: edge pixels: the blurred luma changes by at least this per radian (0.1 luma over ~6 px at 292 px)
MIN_GRADIENT = 5.0
#: the blur's Gaussian is cut at this many standard deviations
BLUR_TRUNCATE = 3.0
#: about this many edge pixels per frame at most (more are thinned, see :func:`edge_points`)
MAX_EDGE_POINTS = 4000
#: a point more than this (m) plus 3 sigma of the depth noise behind the reference's depth at its
#: pixel is hidden in the reference (the background a near edge uncovered as the camera moved):
#: its weight fades to zero over as much again. A point in front of the reference's surface
#: keeps its say: the reference saw through where it is (a silhouette's evidence)
OCCLUSION_M = 0.02
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
_SIGMA_A, _SIGMA_B, _SIGMA_Z0 = AXIAL_SIGMA_COEFFS  # the depth noise, as numba constants
#: a pinhole model fits an organized cloud when at least MIN_PINHOLE_SHARE of its points
#: reproject within MAX_REPROJECTION_PX (px) of their pixels
MAX_REPROJECTION_PX = 0.5
MIN_PINHOLE_SHARE = 0.5


@dataclass(frozen=True)
class FrameImage:
    """A frame's blurred luma image: ``pinhole`` ``(fx, fy, cx, cy)`` (px, fitted to its
    organized cloud), the blurred luma ``image``, its gradients ``grad_u``, ``grad_v`` (luma
    per pixel along columns / rows), ``coverage`` (the blurred share of pixels that have a
    point, in [0, 1]) and ``depth`` (each pixel's point's z, m; NaN where none); images
    (height, width)."""

    pinhole: tuple[float, float, float, float]
    image: np.ndarray
    grad_u: np.ndarray
    grad_v: np.ndarray
    coverage: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class ReferenceImage:
    """A registered frame as the photometric reference: its :class:`FrameImage`, ``pose``
    (4x4 ``world_T_sensor``) and the ``covariance`` of that pose (6x6, the left increments
    ``(omega, v)`` of the odometry's Gauss-Newton; ``None``: taken as exact)."""

    pose: np.ndarray
    frame: FrameImage
    covariance: np.ndarray | None = None


def _even_sample(points: np.ndarray, pixels: np.ndarray, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """An even stride of about ``samples`` of an organized cloud's points and their pixels."""
    sel = np.arange(0, len(points), max(1, len(points) // samples))
    return points[sel], pixels[sel]


def _reprojection_px(points: np.ndarray, pixels: np.ndarray, width: int, pinhole) -> np.ndarray:
    """(N,) the larger of the column and row offsets (px) of each point (sensor frame, in
    front of the camera) from its pixel (flat ``row * width + col``) under ``pinhole``
    ``(fx, fy, cx, cy)``."""
    fx, fy, cx, cy = pinhole
    du = fx * (points[:, 0] / points[:, 2]) + cx - pixels % width
    dv = fy * (points[:, 1] / points[:, 2]) + cy - pixels // width
    return np.maximum(np.abs(du), np.abs(dv))


def pinhole_from_cloud(points: np.ndarray, pixels: np.ndarray, width: int,
                       samples: int = 2000) -> tuple[float, float, float, float] | None:
    """``(fx, fy, cx, cy)`` (px) of the pinhole camera that produced an organized cloud
    (``points`` (N, 3) sensor frame, ``pixels`` (N,) flat ``row * width + col``): least
    squares of ``col = fx x / z + cx`` and ``row = fy y / z + cy`` over an even stride of
    about ``samples`` points, refitted twice on the points within
    :data:`MAX_REPROJECTION_PX` (a point moved off its ray, e.g. by the thesis's noise, is
    left out). ``None`` when the cloud is not a pinhole image (fewer than
    :data:`MIN_PINHOLE_SHARE` of the points reproject that close)."""
    pts, pix = _even_sample(points, pixels, samples)
    ok = pts[:, 2] > 1e-6
    if ok.sum() < 100:
        return None
    pts, pix = pts[ok], pix[ok]
    ray = np.column_stack([pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2]])
    target = np.column_stack([pix % width, pix // width]).astype(np.float64)
    use = np.ones(len(pts), dtype=bool)
    for _ in range(3):
        if use.sum() < 3:
            return None
        model = []
        for axis in (0, 1):
            design = np.column_stack([ray[use, axis], np.ones(int(use.sum()))])
            (f, c), *_ = np.linalg.lstsq(design, target[use, axis], rcond=None)
            model.append((float(f), float(c)))
        if not all(np.isfinite(f) and f > 0 for f, _ in model):
            return None
        pinhole = (model[0][0], model[1][0], model[0][1], model[1][1])
        use = _reprojection_px(pts, pix, width, pinhole) <= MAX_REPROJECTION_PX
    if use.mean() < MIN_PINHOLE_SHARE:
        return None
    return pinhole


def _reprojects(points: np.ndarray, pixels: np.ndarray, width: int, pinhole, samples: int = 64) -> bool:
    """Whether at least :data:`MIN_PINHOLE_SHARE` of an even stride of about ``samples``
    points of an organized cloud lie within :data:`MAX_REPROJECTION_PX` of their pixels under
    ``pinhole`` (a cheap check that the last frame's camera is still this one's)."""
    pts, pix = _even_sample(points, pixels, samples)
    if len(pts) == 0 or (pts[:, 2] <= 1e-6).any():
        return False
    return bool(np.mean(_reprojection_px(pts, pix, width, pinhole) <= MAX_REPROJECTION_PX) >= MIN_PINHOLE_SHARE)


@nb.njit(cache=True)
def _scatter(pixels, values, depths, height, width):
    """The values of an organized cloud's points (``pixels`` flat ``row * width + col``) as
    an image (0 where no point), its coverage (1 where a point is) and the points' depths
    (NaN where none); (height, width) each."""
    img = np.zeros(height * width)
    have = np.zeros(height * width)
    depth = np.full(height * width, np.nan)
    for i in range(pixels.shape[0]):
        img[pixels[i]] = values[i]
        have[pixels[i]] = 1.0
        depth[pixels[i]] = depths[i]
    return img.reshape(height, width), have.reshape(height, width), depth.reshape(height, width)


@nb.njit(cache=True, parallel=True)
def _blur_pair(a, b, taps):
    """Two images convolved with the separable kernel ``taps`` (odd length, centred) along
    rows then columns, zero outside (scipy's ``mode="constant"``); each output pixel sums
    in tap order, so the result is the same at any thread count."""
    h, w = a.shape
    r = (len(taps) - 1) // 2
    ta = np.zeros((h, w))
    tb = np.zeros((h, w))
    for y in nb.prange(h):
        for k in range(-r, r + 1):
            t = taps[k + r]
            for x in range(max(0, -k), min(w, w - k)):
                ta[y, x] += t * a[y, x + k]
                tb[y, x] += t * b[y, x + k]
    oa = np.zeros((h, w))
    ob = np.zeros((h, w))
    for y in nb.prange(h):
        yi = np.int64(y)  # prange's index may be unsigned: -y would wrap
        for k in range(max(-r, -yi), min(r, h - 1 - yi) + 1):
            t = taps[k + r]
            for x in range(w):
                oa[y, x] += t * ta[y + k, x]
                ob[y, x] += t * tb[y + k, x]
    return oa, ob


def _gaussian_taps(sigma: float) -> np.ndarray:
    """A normalized Gaussian of ``sigma`` (px) cut at :data:`BLUR_TRUNCATE` sigmas."""
    r = max(1, int(np.ceil(BLUR_TRUNCATE * sigma)))
    taps = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return taps / taps.sum()


@nb.njit(cache=True, parallel=True)
def _normalized(num, den):
    """``num / den`` (0 where ``den`` vanishes) and its gradients along rows and columns
    (central differences, one-sided on the border rows and columns: ``np.gradient``)."""
    h, w = num.shape
    img = np.zeros((h, w))
    for y in nb.prange(h):
        for x in range(w):
            if den[y, x] > 1e-6:
                img[y, x] = num[y, x] / den[y, x]
    gu = np.empty((h, w))
    gv = np.empty((h, w))
    for y in nb.prange(h):
        for x in range(w):
            if x == 0:
                gu[y, x] = img[y, 1] - img[y, 0]
            elif x == w - 1:
                gu[y, x] = img[y, w - 1] - img[y, w - 2]
            else:
                gu[y, x] = 0.5 * (img[y, x + 1] - img[y, x - 1])
            if y == 0:
                gv[y, x] = img[1, x] - img[0, x]
            elif y == h - 1:
                gv[y, x] = img[h - 1, x] - img[h - 2, x]
            else:
                gv[y, x] = 0.5 * (img[y + 1, x] - img[y - 1, x])
    return img, gu, gv


def frame_image(frame: Frame, intensities: np.ndarray | None, pinhole=None) -> FrameImage | None:
    """The :class:`FrameImage` of ``frame`` with ``intensities`` (N,) the luma of its
    points, blurred by a Gaussian of :data:`BLUR_RADIANS` over the pixels that have a point
    (normalized convolution). ``pinhole``: the camera's ``(fx, fy, cx, cy)`` (px), e.g. the
    last frame's, reused when this frame's points reproject onto their pixels under
    it (else fitted again). ``None`` without colours or pixel indices, or when the cloud is
    not a pinhole image."""
    if (intensities is None or frame.pixels is None or frame.image_shape is None
            or len(frame.pixels) != len(frame.points) or len(frame.points) == 0):
        return None
    h, w = frame.image_shape
    if frame.pixels.min() < 0 or frame.pixels.max() >= h * w:  # pixel indices beyond the image: not this image's
        return None
    if pinhole is None or not _reprojects(frame.points, frame.pixels, w, pinhole):
        pinhole = pinhole_from_cloud(frame.points, frame.pixels, w)
        if pinhole is None:
            return None
    lum, have, depth = _scatter(frame.pixels, np.ascontiguousarray(intensities, dtype=np.float64),
                                np.ascontiguousarray(frame.points[:, 2]), h, w)
    num, coverage = _blur_pair(lum, have, _gaussian_taps(BLUR_RADIANS * pinhole[0]))
    image, grad_u, grad_v = _normalized(num, coverage)
    return FrameImage(pinhole, image, grad_u, grad_v, coverage, depth)


@nb.njit(cache=True)
def _edges(points, pixels, gu, gv, cov, min_grad2, min_r2, max_r2):
    """Indices of the points whose pixel (flat index into the images) has a squared gradient
    of at least ``min_grad2`` (luma per pixel, squared), full coverage, and a squared range
    in ``[min_r2, max_r2]``."""
    keep = np.empty(points.shape[0], np.int64)
    n = 0
    for i in range(points.shape[0]):
        p = pixels[i]
        g2 = gu[p] * gu[p] + gv[p] * gv[p]
        r2 = points[i, 0] * points[i, 0] + points[i, 1] * points[i, 1] + points[i, 2] * points[i, 2]
        if g2 >= min_grad2 and cov[p] > 0.99 and r2 >= min_r2 and r2 <= max_r2:
            keep[n] = i
            n += 1
    return keep[:n]


def edge_points(frame: Frame, image: FrameImage, min_range: float,
                max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame's edge pixels: ``(points (K, 3) sensor frame m, luma (K,))``, the luma from
    its blurred ``image`` (:func:`frame_image`): pixels whose blurred luma changes by at
    least :data:`MIN_GRADIENT` per radian, fully covered, within ``[min_range, max_range]``
    (m), about :data:`MAX_EDGE_POINTS` at most (thinned by a fixed number per pixel)."""
    min_grad = MIN_GRADIENT / image.pinhole[0]  # luma per pixel
    keep = _edges(frame.points, frame.pixels, image.grad_u.reshape(-1), image.grad_v.reshape(-1),
                  image.coverage.reshape(-1), min_grad * min_grad, float(min_range) ** 2, float(max_range) ** 2)
    if len(keep) > MAX_EDGE_POINTS:
        # thinned by a fixed per-pixel number in [0, 1) (the golden-ratio sequence) against the
        # share to keep: one pixel more or less moves the cut by 1/MAX_EDGE_POINTS, swapping
        # about one pixel, where an even stride over the list would shift all of them
        rank = (frame.pixels[keep] * _GOLDEN) % 1.0
        keep = keep[rank < MAX_EDGE_POINTS / len(keep)]
    return np.ascontiguousarray(frame.points[keep]), image.image.reshape(-1)[frame.pixels[keep]]


@nb.njit(cache=True, inline="always")
def _bilinear(img, r0, c0, a, b):
    """``img`` at row ``r0 + b``, column ``c0 + a`` (``a, b`` in [0, 1)), bilinearly."""
    return ((1.0 - a) * (1.0 - b) * img[r0, c0] + a * (1.0 - b) * img[r0, c0 + 1]
            + (1.0 - a) * b * img[r0 + 1, c0] + a * b * img[r0 + 1, c0 + 1])


@nb.njit(cache=True, nogil=True, parallel=True)
def _image_terms(src, src_int, rot, trans, ref_rot, ref_trans, fx, fy, cx, cy, img, gu, gv, cov, depth, kernel, scale,
                 occlusion):
    """Per point (parallel, independent): world point, gradient of the residual in the world
    frame, weight and residual ``(px, py, pz, jx, jy, jz, w, r)``; ``kept[i]`` false when
    the point falls outside the reference image, behind its camera, off its coverage or
    behind what the reference saw there (hidden: full weight up to ``occlusion`` m plus
    three standard deviations of the reference's depth noise behind its depth, fading to
    zero at twice that)."""
    n = src.shape[0]
    h, w = img.shape
    kept = np.zeros(n, np.bool_)
    out = np.empty((n, 8))
    for task in nb.prange((n + CHUNK - 1) // CHUNK):
        for i in range(task * CHUNK, min(n, (task + 1) * CHUNK)):
            px = rot[0, 0] * src[i, 0] + rot[0, 1] * src[i, 1] + rot[0, 2] * src[i, 2] + trans[0]
            py = rot[1, 0] * src[i, 0] + rot[1, 1] * src[i, 1] + rot[1, 2] * src[i, 2] + trans[1]
            pz = rot[2, 0] * src[i, 0] + rot[2, 1] * src[i, 1] + rot[2, 2] * src[i, 2] + trans[2]
            dx, dy, dz = px - ref_trans[0], py - ref_trans[1], pz - ref_trans[2]
            # q = ref_R^T (p - ref_t): the point in the reference camera
            qx = ref_rot[0, 0] * dx + ref_rot[1, 0] * dy + ref_rot[2, 0] * dz
            qy = ref_rot[0, 1] * dx + ref_rot[1, 1] * dy + ref_rot[2, 1] * dz
            qz = ref_rot[0, 2] * dx + ref_rot[1, 2] * dy + ref_rot[2, 2] * dz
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
            # the reference's depth there (bilinear over the pixels that have one)
            zs = ws = 0.0
            for j in range(4):
                rr, cc = r0 + (j >> 1), c0 + (j & 1)
                zz = depth[rr, cc]
                if zz == zz:
                    wj = (a if j & 1 else 1.0 - a) * (b if j >> 1 else 1.0 - b)
                    zs += wj * zz
                    ws += wj
            if ws > 0.0:
                zref = zs / ws
                sd = _SIGMA_A + _SIGMA_B * (zref - _SIGMA_Z0) ** 2  # voxslam.core.sensor.axial_sigma
                margin = occlusion + 3.0 * sd
                hidden = 2.0 - (qz - zref) / margin  # 1 up to margin behind, 0 from twice that
                if hidden <= 0.0:
                    continue
                if hidden < 1.0:
                    fade *= hidden
            res = _bilinear(img, r0, c0, a, b) - src_int[i]
            if res != res:  # a NaN colour in either frame
                continue
            wt = _irls_weight(kernel, res, scale)
            if wt <= 0.0:
                continue
            du, dv = _bilinear(gu, r0, c0, a, b), _bilinear(gv, r0, c0, a, b)
            # d r / d q, then to the world frame: d r / d p = ref_R (d r / d q)
            ex, ey = du * fx / qz, dv * fy / qz
            ez = -(ex * qx + ey * qy) / qz
            out[i, 0], out[i, 1], out[i, 2] = px, py, pz
            out[i, 3] = ref_rot[0, 0] * ex + ref_rot[0, 1] * ey + ref_rot[0, 2] * ez
            out[i, 4] = ref_rot[1, 0] * ex + ref_rot[1, 1] * ey + ref_rot[1, 2] * ez
            out[i, 5] = ref_rot[2, 0] * ex + ref_rot[2, 1] * ey + ref_rot[2, 2] * ez
            out[i, 6], out[i, 7] = wt * fade, res
            kept[i] = True
    return kept, out


@nb.njit(cache=True, nogil=True)
def _image_system(src, src_int, rot, trans, ref_rot, ref_trans, fx, fy, cx, cy, img, gu, gv, cov, depth, kernel,
                  scale, occlusion, inv_var):
    kept, out = _image_terms(src, src_int, rot, trans, ref_rot, ref_trans, fx, fy, cx, cy, img, gu, gv, cov, depth,
                             kernel, scale, occlusion)
    hess, grad, jac = _new_system()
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
    ``kernel(r; scale) / sigma^2`` (luma) times the reference's coverage fade and the fade of
    points hidden behind its depth (:data:`OCCLUSION_M`), direction
    ``J = [p x grad r, grad r]`` (left increment, world frame) as
    :func:`~voxslam.localization.odometry.local_map.plane_field_system`."""
    im = reference.frame
    fx, fy, cx, cy = im.pinhole
    return _image_system(np.ascontiguousarray(points, dtype=np.float64),
                         np.ascontiguousarray(intensities, dtype=np.float64),
                         np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3]),
                         np.ascontiguousarray(reference.pose[:3, :3]), np.ascontiguousarray(reference.pose[:3, 3]),
                         fx, fy, cx, cy, im.image, im.grad_u, im.grad_v, im.coverage, im.depth,
                         KERNELS[kernel], float(scale), OCCLUSION_M, 1.0 / float(sigma) ** 2)
