"""Depth-noise model of a Kinect-v1-like structured-light RGB-D camera (pure numpy).

Importable without Open3D or any rendering: the noise chapter (:mod:`voxslam.noise`)
reuses :func:`axial_sigma` and :func:`apply_depth_noise` on real depth images.

The model, applied to a noise-free depth image ``z`` (metres, along the optical axis):

1. **Range**: returns outside ``[min_range, max_range]`` (default 0.3 .. 5 m) are lost.
2. **Depth discontinuities**: a pixel whose depth differs from one of its 4-neighbours by
   more than ``max(edge_min_jump, edge_rel_jump * z)`` is dropped (the structured-light
   pattern is occluded/smeared at object boundaries; both sides of the jump are lost).
   The relative threshold is per pixel, so it should scale with the pixel's angular size:
   :func:`edge_rel_jump_for` gives the value for a given focal length.
3. **Grazing incidence**: with ``theta`` the angle between the viewing ray and the surface
   normal, a return is dropped with probability rising linearly from 0 at
   ``grazing_start_deg`` (70 deg) to 1 at ``grazing_full_deg`` (85 deg).
4. **Axial noise** (Nguyen, Izadi & Lovell 2012, Kinect v1):
   ``sigma(z) = 0.0012 + 0.0019 * (z - 0.4)**2`` metres, Gaussian along the viewing ray
   (perturbing ``z`` of a pixel moves its point along the ray through that pixel).
5. **Quantization** in disparity, like the Kinect: disparity ``d = f_b / z`` with
   ``f_b = 580 px * 0.075 m`` (IR focal length x projector baseline) is rounded to
   1/8 pixel, so the depth step is ``z**2 / (8 f_b)``: 0.7 mm at 0.5 m, 2.9 mm at 1 m,
   11 mm at 2 m, 72 mm at 5 m. Sigma(z) of step 4 is the *total* axial standard
   deviation measured on real sensors, which already contains quantization; so when
   quantizing, the Gaussian part uses ``sqrt(sigma**2 - step**2 / 12)`` and the output's
   standard deviation matches ``sigma(z)`` (Sheppard's correction).

Dropped pixels become NaN. Lateral noise is not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "DepthNoiseModel",
    "axial_sigma",
    "lateral_sigma",
    "disparity_step",
    "quantize_depth",
    "grazing_dropout_probability",
    "depth_edge_mask",
    "edge_rel_jump_for",
    "apply_depth_noise",
    "incidence_cosine",
]

#: Kinect v1 IR focal length (px) times projector-camera baseline (m).
KINECT_FOCAL_BASELINE = 580.0 * 0.075
#: Kinect v1 IR focal length (px).
KINECT_FOCAL_PX = 580.0
#: Kinect v1 disparity resolution: 1/8 pixel.
KINECT_SUBPIXEL = 8.0
#: :func:`axial_sigma`'s coefficients ``(a, b, z0)``: ``sigma(z) = a + b (z - z0)^2`` (m), for
#: numba kernels that cannot call it (voxslam.localization.odometry.image_alignment)
AXIAL_SIGMA_COEFFS = (0.0012, 0.0019, 0.4)


def axial_sigma(z: np.ndarray | float) -> np.ndarray | float:
    """Standard deviation (m) of the depth along the viewing ray at depth ``z`` (m).

    ``sigma(z) = 0.0012 + 0.0019 * (z - 0.4)**2`` (Nguyen et al. 2012, Kinect v1,
    surface facing the camera).
    """
    z = np.asarray(z, dtype=np.float64)
    a, b, z0 = AXIAL_SIGMA_COEFFS
    sigma = a + b * (z - z0) ** 2
    return float(sigma) if sigma.ndim == 0 else sigma


def lateral_sigma(z: np.ndarray | float, focal_px: float = KINECT_FOCAL_PX) -> np.ndarray | float:
    """Lateral extent (m) of one pixel at depth ``z`` (m): ``z / focal_px``, the scale of a
    point's position error across the viewing ray (where in its pixel the surface was hit).
    Used by the odometry's registration weights; the noise model does not add it."""
    out = np.asarray(z, dtype=np.float64) * (1.0 / float(focal_px))
    return float(out) if out.ndim == 0 else out


def disparity_step(z: np.ndarray | float, focal_baseline: float = KINECT_FOCAL_BASELINE,
                   subpixel: float = KINECT_SUBPIXEL) -> np.ndarray | float:
    """Depth quantization step (m) at depth ``z`` (m): ``z**2 / (subpixel * focal_baseline)``."""
    z = np.asarray(z, dtype=np.float64)
    step = z**2 / (subpixel * focal_baseline)
    return float(step) if step.ndim == 0 else step


def quantize_depth(z: np.ndarray, focal_baseline: float = KINECT_FOCAL_BASELINE,
                   subpixel: float = KINECT_SUBPIXEL) -> np.ndarray:
    """Round depth (m) to the nearest representable value of a disparity camera.

    Disparity ``f_b / z`` is rounded to ``1 / subpixel`` pixels. NaN stays NaN; depths
    <= 0 become NaN.
    """
    z = np.asarray(z, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.round(subpixel * focal_baseline / z)
        out = subpixel * focal_baseline / d
    return np.where((z > 0) & (d > 0), out, np.nan)


def incidence_cosine(ray_dirs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``|cos theta|`` between viewing rays (..., 3) and surface normals (..., 3), any
    lengths (both are normalised here)."""
    r = np.asarray(ray_dirs, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    dot = np.abs(np.sum(r * n, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return dot / (np.linalg.norm(r, axis=-1) * np.linalg.norm(n, axis=-1))


def grazing_dropout_probability(cos_incidence: np.ndarray, start_deg: float = 70.0,
                                full_deg: float = 85.0) -> np.ndarray:
    """Probability (0..1) that a return at incidence ``arccos(cos_incidence)`` is lost:
    0 below ``start_deg``, 1 above ``full_deg``, linear in the angle in between."""
    theta = np.degrees(np.arccos(np.clip(np.abs(np.asarray(cos_incidence, dtype=np.float64)), 0.0, 1.0)))
    return np.clip((theta - start_deg) / max(full_deg - start_deg, 1e-9), 0.0, 1.0)


def depth_edge_mask(depth: np.ndarray, rel_jump: float, min_jump: float = 0.02) -> np.ndarray:
    """(H, W) bool: pixels on a depth discontinuity.

    A pixel is marked when the depth of a 4-neighbour differs by more than
    ``max(min_jump, rel_jump * z)`` (``z`` the nearer of the two, metres). Pixels
    without a depth (NaN) are never marked and never make a neighbour an edge.
    """
    z = np.asarray(depth, dtype=np.float64)
    edge = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        a = np.moveaxis(z, axis, 0)
        da, db = a[:-1], a[1:]
        near = np.fmin(da, db)
        with np.errstate(invalid="ignore"):
            jump = np.abs(da - db) > np.maximum(min_jump, rel_jump * near)
        e = np.moveaxis(edge, axis, 0)
        e[:-1] |= jump
        e[1:] |= jump
    return edge & np.isfinite(z)


def edge_rel_jump_for(fx: float, rel_jump_at_585: float = 0.03) -> float:
    """Relative depth-jump threshold for focal length ``fx`` (px): a smooth slanted
    surface changes depth per pixel in proportion to the pixel's angular size ``1/fx``,
    so the threshold that means "discontinuity" at the Kinect's 585 px scales by
    ``585 / fx``."""
    return rel_jump_at_585 * 585.0 / float(fx)


@dataclass(frozen=True)
class DepthNoiseModel:
    """Parameters of :func:`apply_depth_noise` (defaults: Kinect v1 at 640x480).

    Attributes:
        min_range, max_range: valid depth interval (m).
        axial: add Gaussian axial noise with sigma(z) (:func:`axial_sigma`).
        quantize: apply disparity quantization (:func:`quantize_depth`).
        focal_baseline: IR focal length (px) x baseline (m) of the quantization model.
        subpixel: disparity resolution is ``1 / subpixel`` px.
        grazing_start_deg, grazing_full_deg: incidence ramp of the grazing dropout.
        edge_rel_jump, edge_min_jump: depth-discontinuity threshold
            ``max(edge_min_jump, edge_rel_jump * z)``; ``edge_rel_jump <= 0`` disables it.
    """

    min_range: float = 0.3
    max_range: float = 5.0
    axial: bool = True
    quantize: bool = True
    focal_baseline: float = KINECT_FOCAL_BASELINE
    subpixel: float = KINECT_SUBPIXEL
    grazing_start_deg: float = 70.0
    grazing_full_deg: float = 85.0
    edge_rel_jump: float = 0.03
    edge_min_jump: float = 0.02

    def for_focal_length(self, fx: float) -> "DepthNoiseModel":
        """The same model with the edge threshold scaled to a camera of focal ``fx`` px."""
        return replace(self, edge_rel_jump=edge_rel_jump_for(fx, self.edge_rel_jump))

    @classmethod
    def noise_free(cls) -> "DepthNoiseModel":
        """Only the range limits: no noise, quantization or dropouts."""
        return cls(axial=False, quantize=False, grazing_start_deg=90.0, grazing_full_deg=91.0,
                   edge_rel_jump=0.0)


def apply_depth_noise(depth: np.ndarray, cos_incidence: np.ndarray | None, rng: np.random.Generator,
                      model: DepthNoiseModel = DepthNoiseModel()) -> np.ndarray:
    """Noisy depth image (m, NaN = no return) from a noise-free one.

    Args:
        depth: (H, W) true depth along the optical axis (m); NaN/inf/<=0 = no surface.
            Any shape works when edges are disabled (``model.edge_rel_jump <= 0``).
        cos_incidence: same shape, ``|cos|`` of the angle between viewing ray and surface
            normal (:func:`incidence_cosine`); ``None`` skips the grazing dropout.
        rng: the random generator (the only source of randomness).
        model: the parameters (see :class:`DepthNoiseModel` and the module docstring).

    Random numbers are drawn for every pixel, whatever its validity, so the draws of a
    pixel do not depend on the rest of the image.
    """
    z = np.asarray(depth, dtype=np.float64)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    valid = np.isfinite(z) & (z >= model.min_range) & (z <= model.max_range)
    if model.edge_rel_jump > 0 and z.ndim == 2:
        valid &= ~depth_edge_mask(z, model.edge_rel_jump, model.edge_min_jump)
    u_drop = rng.random(z.shape)
    gauss = rng.standard_normal(z.shape)
    if cos_incidence is not None:
        p = grazing_dropout_probability(cos_incidence, model.grazing_start_deg, model.grazing_full_deg)
        valid &= ~(u_drop < p)
    zc = np.where(valid, z, 1.0)
    if model.axial:
        sigma = axial_sigma(zc)
        if model.quantize:
            step = disparity_step(zc, model.focal_baseline, model.subpixel)
            sigma = np.sqrt(np.maximum(sigma**2 - step**2 / 12.0, 0.0))
        zc = zc + sigma * gauss
    if model.quantize:
        zc = quantize_depth(zc, model.focal_baseline, model.subpixel)
    valid &= np.isfinite(zc) & (zc >= model.min_range) & (zc <= model.max_range)
    return np.where(valid, zc, np.nan)
