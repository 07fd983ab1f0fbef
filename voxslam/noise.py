"""Synthetic noise on point clouds (thesis 4.1.2).

Two models, selected by ``NoiseConfig.model``:

- ``"mask"`` — the thesis's model. Each point draws ``u ~ U(0, 1)``; the points with
  ``u < p`` (``probability``) get independent ``N(mean, std^2)`` offsets on x, y and z
  (metres); the others are left exactly as they were.
- ``"sensor"`` — a depth-dependent sensor model along the viewing ray, the one the
  simulator uses (:func:`voxslam.core.sensor.axial_sigma`): every point with positive
  depth ``z`` moves along its ray so that its depth changes by ``N(0, axial_sigma(z)^2)``
  (its pixel stays the same). Works on real sensor-frame clouds too.
- ``"both"`` — the sensor model first, then the thesis mask.

Points are in the sensor frame (x right, y down, z forward; metres). Every function takes
``rng``: a seed (int), ``None`` (fresh entropy) or a ``numpy.random.Generator``; the same
seed gives the same output.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .core.config import NoiseConfig
from .core.errors import InputError
from .core.frame import Frame
from .core.sensor import axial_sigma

__all__ = ["NoiseResult", "mask_noise", "sensor_noise", "apply_noise", "noisy_frame", "as_generator"]


@dataclasses.dataclass
class NoiseResult:
    """Noisy points and which of them were perturbed.

    Attributes:
        points: (N, 3) float64 noisy points (same frame as the input).
        touched: (N,) bool, True where a point was moved.
    """

    points: np.ndarray
    touched: np.ndarray

    @property
    def fraction_touched(self) -> float:
        """Fraction of the points that were moved (0 for an empty cloud)."""
        return float(self.touched.mean()) if len(self.touched) else 0.0


def as_generator(rng: int | np.random.Generator | None) -> np.random.Generator:
    """A numpy Generator from a seed, ``None`` or an existing Generator (returned as is)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise InputError(f"rng must be an int seed, None or numpy.random.Generator, got {type(rng).__name__}")


def _check(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"noise: points must have shape (N, 3), got {pts.shape}")
    return pts


def mask_noise(points: np.ndarray, mean: float = 0.0, std: float = 0.01, probability: float = 0.3,
               rng: int | np.random.Generator | None = None) -> NoiseResult:
    """The thesis's mask: ``u ~ U(0,1)`` per point, points with ``u < probability`` get
    independent ``N(mean, std^2)`` offsets (m) on x, y and z.

    Draw order (fixed, for reproducibility): N uniforms, then N x 3 normals (drawn for every
    point; only the masked rows are applied).
    """
    pts = _check(points)
    if std < 0 or not 0.0 <= probability <= 1.0:
        raise InputError(f"noise: need std >= 0 and 0 <= probability <= 1, got std={std}, probability={probability}")
    gen = as_generator(rng)
    touched = gen.random(len(pts)) < probability
    offsets = gen.normal(mean, std, size=pts.shape)
    out = pts.copy()
    out[touched] += offsets[touched]
    return NoiseResult(out, touched)


def sensor_noise(points: np.ndarray, rng: int | np.random.Generator | None = None,
                 sigma=None) -> NoiseResult:
    """Depth-dependent noise along each point's viewing ray.

    A point ``p`` with depth ``z = p_z > 0`` becomes ``p * (z + e) / z`` with
    ``e ~ N(0, sigma(z)^2)``: it stays on its ray (same pixel) and its depth changes by ``e``.
    Points with non-positive or non-finite depth are returned unchanged (not touched).

    Args:
        points: (N, 3) sensor-frame points (m).
        rng: seed or Generator.
        sigma: callable depth (m) -> axial std-dev (m); default the Kinect v1 model
            :func:`voxslam.core.sensor.axial_sigma`.
    """
    pts = _check(points)
    if sigma is None:
        sigma = axial_sigma
    gen = as_generator(rng)
    z = pts[:, 2]
    touched = np.isfinite(pts).all(axis=1) & (z > 0)
    eps = gen.standard_normal(len(pts))
    out = pts.copy()
    zt = z[touched]
    out[touched] *= ((zt + eps[touched] * np.asarray(sigma(zt), dtype=np.float64)) / zt)[:, None]
    return NoiseResult(out, touched)


def apply_noise(points: np.ndarray, cfg: NoiseConfig, rng: int | np.random.Generator | None = None,
                *, return_touched: bool = False):
    """Noise by ``cfg.model`` (``"mask"``, ``"sensor"`` or ``"both"``) with ``cfg``'s values.

    Returns the noisy (N, 3) points, or a :class:`NoiseResult` (points and the ``touched``
    mask, the union for ``"both"``) when ``return_touched`` is true.
    """
    gen = as_generator(rng)
    pts = _check(points)
    if cfg.model == "mask":
        result = mask_noise(pts, cfg.mean, cfg.std, cfg.probability, gen)
    elif cfg.model == "sensor":
        result = sensor_noise(pts, gen)
    elif cfg.model == "both":
        first = sensor_noise(pts, gen)
        second = mask_noise(first.points, cfg.mean, cfg.std, cfg.probability, gen)
        result = NoiseResult(second.points, first.touched | second.touched)
    else:
        raise InputError(f"unknown noise model {cfg.model!r} (config key noise.model); "
                         "allowed: 'mask', 'sensor', 'both'")
    return result if return_touched else result.points


def noisy_frame(frame: Frame, cfg: NoiseConfig, rng: int | np.random.Generator | None = None) -> Frame:
    """A copy of ``frame`` with noisy points (colours, pose and pixels kept row-aligned)."""
    return dataclasses.replace(frame, points=apply_noise(frame.points, cfg, rng), meta=dict(frame.meta))
