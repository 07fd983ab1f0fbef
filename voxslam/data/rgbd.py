"""RGB-D folder datasets: the 7-Scenes and TUM RGB-D layouts.

Both readers turn each depth image into a :class:`~voxslam.core.frame.Frame` whose ``points``
are the valid pixels back-projected through a pinhole model, in the camera's *optical*
frame (x right, y down, z forward; metres). ``Frame.pixels`` keeps each point's flat pixel
index ``row * width + col`` and ``Frame.image_shape`` the ``(height, width)``, so
image-space neighbours can be recovered.

Depth range. By default a point is kept when ``0.3 m <= z <= 5.0 m``
(:data:`DEFAULT_MIN_DEPTH`, :data:`DEFAULT_MAX_DEPTH`): the Kinect v1 of both datasets
measures roughly 0.4-4.5 m, so these limits do not cut real measurements (7-Scenes frames
span 0.80-3.49 m) and match the simulator's 0.3-5 m range. Pass ``min_depth=None`` /
``max_depth=None`` to switch a limit off.

7-Scenes (``frame-NNNNNN.depth.png`` / ``.color.jpg`` / ``.pose.txt`` and
``camera-intrinsics.txt``): depth in millimetres, 0 and 65535 mark no measurement; poses
are ``world_T_camera`` 4x4 matrices from KinectFusion tracking, whose stored rotations
are slightly scaled (det ~0.99986, entries off by up to ~1.2e-4): the rotation is
projected onto the closest rotation matrix (SVD) and the translation kept as read. Without
this, angles computed from ``trace(R)`` are biased by ~1 deg for every frame-to-frame step
(0.98 deg instead of 0.1 deg at the start of the sequence), which would trip the
localizer's 1-deg thresholds and corrupt rotation metrics. The
sequence was recorded at 30 Hz and has no timestamps, so frame file number ``i`` gets
stamp ``i / 30`` s. The colour images are *not registered* to the depth images (different
camera, no extrinsics given), so colours are off by default; ``with_color=True`` samples
the colour image at the depth pixel anyway, which is only a visual approximation.

TUM RGB-D (``rgb.txt``, ``depth.txt``, optional ``groundtruth.txt``): depth scaled by 5000
(5000 = 1 m), 0 = no measurement; depth is pre-registered to the colour camera, so colours
are pixel-aligned. Each line of ``depth.txt`` is one frame, stamped with its depth time.
Association, with ``max_time_diff`` (default 0.02 s):

- colour: the ``rgb.txt`` image with the nearest stamp; with ``with_color=True`` frames
  with no colour image within ``max_time_diff`` are dropped (as TUM's ``associate.py``).
- ground truth: *interpolated* (linear in position, slerp in rotation) between the two
  ``groundtruth.txt`` samples that bracket the depth stamp, when the nearer lies within
  ``max_time_diff`` of it and the two no farther apart than ``max_time_diff`` or
  :data:`GT_BRACKET_PERIODS` of the stream's median period (an exact stamp match is used as is;
  TUM's motion capture runs at 100 Hz, a 30 Hz ground truth pairs too);
  otherwise -- before the first or after the last sample, or in a motion-capture gap --
  ``gt_pose`` is ``None``.

Intrinsics of TUM folders: the calibrated colour-camera values of freiburg 1/2/3
(:data:`TUM_INTRINSICS`) when the folder name contains ``freiburg1``/``fr1`` (etc.), else
the ROS default ``fx = fy = 525, cx = 319.5, cy = 239.5`` (which TUM itself uses for all
sequences). ``intrinsics=`` overrides: a :class:`~voxslam.core.camera.PinholeIntrinsics`, a
3x3 matrix K, a tuple ``(fx, fy, cx, cy)`` or one of the names ``'fr1'``, ``'fr2'``,
``'fr3'``, ``'ros'``, ``'kinect'`` (585/585/320/240); on the command line
``--intrinsics NAME`` or ``--intrinsics fx,fy,cx,cy`` (also for 7-Scenes).

Empty frames (both layouts, as for bags, see :mod:`voxslam.data.checks`): a depth image
with no valid pixel in the depth range (all 0 / 65535, or all outside it) is yielded as an
empty frame by default (``on_empty="keep"``: recorded in ``dataset.empty_frames``, one
:class:`~voxslam.core.errors.EmptyFramesWarning` per pass; the localizers skip it);
``on_empty="error"`` (CLI ``--on-empty error``) raises :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import bisect
import functools
import math
import os
import re
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
from numba import njit
from PIL import Image

from ..core import se3
from ..core.camera import KINECT_V1, PinholeIntrinsics
from ..core.errors import DatasetError, DatasetWarning, EmptyFramesWarning, InputError
from ..core.frame import Frame
from ..core.trajectory import Trajectory
from .base import Dataset
from .checks import ON_EMPTY, check_on_empty, refuse_empty, warn_empty

__all__ = [
    "SevenScenesDataset",
    "TumRgbdDataset",
    "depth_image_to_frame",
    "raw_depth_to_frame",
    "depth_from_raw",
    "read_depth_png",
    "png_header",
    "nearest_stamps",
    "resolve_intrinsics",
    "parse_intrinsics_text",
    "DEFAULT_MIN_DEPTH",
    "DEFAULT_MAX_DEPTH",
    "TUM_INTRINSICS",
    "ROS_DEFAULT_INTRINSICS",
    "INTRINSICS_NAMES",
]

#: Default near limit of the depth range (m).
DEFAULT_MIN_DEPTH = 0.3
#: Default far limit of the depth range (m).
DEFAULT_MAX_DEPTH = 5.0

#: ROS / OpenNI default intrinsics of a 640x480 Kinect (what TUM recommends for all sequences).
ROS_DEFAULT_INTRINSICS = PinholeIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)

#: Calibrated colour-camera intrinsics of the TUM RGB-D Kinects (depth is registered to colour).
TUM_INTRINSICS = {
    "fr1": PinholeIntrinsics(640, 480, 517.3, 516.5, 318.6, 255.3),
    "fr2": PinholeIntrinsics(640, 480, 520.9, 521.0, 325.1, 249.7),
    "fr3": PinholeIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
}

_NAMED_INTRINSICS = {**TUM_INTRINSICS, "ros": ROS_DEFAULT_INTRINSICS, "kinect": KINECT_V1}
INTRINSICS_NAMES = tuple(sorted(_NAMED_INTRINSICS))   #: the camera names ``intrinsics=`` takes (any case)

#: TUM ground truth is interpolated between two samples at most this many of the stream's
#: periods apart (or max_time_diff): a 30 Hz stream pairs, a gap in the motion capture leaves
#: its frames without ground truth
GT_BRACKET_PERIODS = 1.5
SEVEN_SCENES_RATE_HZ = 30.0
SEVEN_SCENES_DEPTH_SCALE = 1000.0  # raw units per metre (millimetres)
TUM_DEPTH_SCALE = 5000.0
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FRAME_RE = re.compile(r"^frame-(\d+)\.depth\.png$")


# --------------------------------------------------------------------------- pure helpers
@dataclass(frozen=True)
class PngHeader:
    """The IHDR fields of a PNG file that matter for depth images."""

    width: int
    height: int
    bit_depth: int
    color_type: int  # 0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA


def png_header(path: str | Path) -> PngHeader:
    """Read a PNG's size, bit depth and colour type from its IHDR chunk (33 bytes, no decode).

    Raises :class:`DatasetError` naming the file when it is missing or not a PNG.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            head = handle.read(33)
    except FileNotFoundError:
        raise DatasetError(f"{path}: depth image not found") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read depth image ({exc.strerror})") from None
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DatasetError(f"{path}: not a PNG file (depth images must be 16-bit greyscale PNGs)")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
    return PngHeader(width, height, bit_depth, color_type)


def read_depth_png(path: str | Path) -> np.ndarray:
    """Decode a 16-bit single-channel depth PNG into an (H, W) uint16 array of raw values.

    Raises :class:`DatasetError` naming the file for a missing file, a non-PNG, a PNG that
    is not 16-bit greyscale (e.g. an 8-bit or RGB image), or a truncated/corrupt PNG.
    """
    path = Path(path)
    header = png_header(path)
    if header.bit_depth != 16 or header.color_type != 0:
        kinds = {0: "greyscale", 2: "RGB", 3: "palette", 4: "greyscale+alpha", 6: "RGBA"}
        raise DatasetError(
            f"{path}: depth PNG is {header.bit_depth}-bit {kinds.get(header.color_type, 'unknown')}; "
            "expected a 16-bit single-channel (greyscale) PNG with raw depth values -- "
            "an 8-bit or colour image cannot hold depth (was the image converted or is it the colour image?)"
        )
    try:
        with Image.open(path) as image:
            raw = np.array(image)
    except Exception as exc:  # PIL raises assorted types for corrupt data
        raise DatasetError(f"{path}: cannot decode depth PNG ({exc})") from None
    if raw.shape != (header.height, header.width):
        raise DatasetError(f"{path}: decoded depth image has shape {raw.shape}, expected "
                           f"{header.height} x {header.width}")
    return raw.astype(np.uint16, copy=False)


def depth_from_raw(raw: np.ndarray, depth_scale: float, invalid: Sequence[int] = (0,)) -> np.ndarray:
    """Raw integer depth image to metres: ``raw / depth_scale``, NaN where ``raw`` is invalid.

    Args:
        raw: (H, W) integer depth image.
        depth_scale: raw units per metre (1000 for millimetres, 5000 for TUM).
        invalid: raw values meaning "no measurement" (7-Scenes: 0 and 65535).
    """
    raw = np.asarray(raw)
    depth = raw.astype(np.float64) / float(depth_scale)
    if len(invalid):
        values = np.asarray(invalid, dtype=raw.dtype)
        if len(values) <= 4:  # the usual one or two sentinels: comparisons, much faster than np.isin
            bad = raw == values[0]
            for value in values[1:]:
                bad |= raw == value
        else:
            bad = np.isin(raw, values)
        depth[bad] = np.nan
    return depth


def depth_image_to_frame(
    depth: np.ndarray,
    intrinsics: PinholeIntrinsics,
    *,
    index: int,
    stamp: float,
    min_depth: float | None = DEFAULT_MIN_DEPTH,
    max_depth: float | None = DEFAULT_MAX_DEPTH,
    gt_pose: np.ndarray | None = None,
    color: np.ndarray | None = None,
    meta: dict | None = None,
) -> Frame:
    """Back-project a depth image (metres) into a :class:`Frame` in the optical camera frame.

    Args:
        depth: (H, W) depth along the optical axis in metres; NaN, inf and 0 are invalid.
        intrinsics: pinhole model of the depth image (its size must be W x H).
        index, stamp: the frame's sequence position and time (s).
        min_depth, max_depth: keep points with ``min_depth <= z <= max_depth`` (m);
            ``None`` disables a limit.
        gt_pose: optional 4x4 ``world_T_camera``.
        color: optional (H, W, 3) colour image registered to ``depth``: uint8 (0..255) or
            float in [0, 1]; becomes ``Frame.colors`` for the kept pixels.
        meta: extras stored in ``Frame.meta``.

    Returns:
        A frame with only valid points, ``pixels`` (flat index ``row * W + col``, int64)
        and ``image_shape = (H, W)``.
    """
    # The points of intrinsics.backproject(depth) at the kept pixels, computed for those
    # pixels only (the same products, bit for bit, without the full organized cloud).
    depth = np.asarray(depth, dtype=np.float64)
    _check_image_size(depth, intrinsics)
    z_all = depth.reshape(-1)
    keep = np.isfinite(z_all) & (z_all > 0)
    if min_depth is not None:
        keep &= z_all >= min_depth
    if max_depth is not None:
        keep &= z_all <= max_depth
    pixels = np.flatnonzero(keep)
    points = np.take(intrinsics.ray_directions().reshape(-1, 3), pixels, axis=0)  # a copy; faster than [pixels]
    points *= z_all[pixels][:, None]
    return _pixel_frame(points, pixels, depth.shape, index=index, stamp=stamp, gt_pose=gt_pose, color=color,
                        meta=meta)


def raw_depth_to_frame(
    raw: np.ndarray,
    depth_scale: float,
    intrinsics: PinholeIntrinsics,
    *,
    invalid: Sequence[int] = (0,),
    index: int,
    stamp: float,
    min_depth: float | None = DEFAULT_MIN_DEPTH,
    max_depth: float | None = DEFAULT_MAX_DEPTH,
    gt_pose: np.ndarray | None = None,
    color: np.ndarray | None = None,
    meta: dict | None = None,
) -> Frame:
    """``depth_image_to_frame(depth_from_raw(raw, depth_scale, invalid), ...)`` in one pass.

    The same frame bit for bit (``z = raw / depth_scale`` in float64, each point the pixel's
    ray direction times ``z``), computed by a compiled kernel that reads each raw pixel once
    and writes only the kept points, without the float depth image or the masks: about a
    fifth of the time on a 640 x 480 frame. ``raw`` is an (H, W) unsigned integer image
    (``read_depth_png``); other arguments as in :func:`depth_image_to_frame`.
    """
    raw = np.asarray(raw)
    if raw.dtype != np.uint16:
        if not np.issubdtype(raw.dtype, np.integer):
            raise InputError(f"raw depth must be an integer image, got dtype {raw.dtype}")
        return depth_image_to_frame(depth_from_raw(raw, depth_scale, invalid), intrinsics, index=index, stamp=stamp,
                                    min_depth=min_depth, max_depth=max_depth, gt_pose=gt_pose, color=color, meta=meta)
    _check_image_size(raw, intrinsics)
    z_of, kept = _raw_depth_tables(float(depth_scale), tuple(int(v) for v in invalid),
                                   None if min_depth is None else float(min_depth),
                                   None if max_depth is None else float(max_depth))
    raw = np.ascontiguousarray(raw)
    points, pixels = _backproject_raw(raw.reshape(-1), z_of, kept, intrinsics.ray_directions().reshape(-1, 3))
    return _pixel_frame(points, pixels, raw.shape, index=index, stamp=stamp, gt_pose=gt_pose, color=color,
                        meta=meta)


@functools.lru_cache(maxsize=8)
def _raw_depth_tables(scale: float, invalid: tuple, min_depth, max_depth) -> tuple[np.ndarray, np.ndarray]:
    """For every uint16 raw value: its depth ``raw / scale`` (m, float64, the same division
    as :func:`depth_from_raw`) and whether a pixel with it is kept (not a sentinel, finite,
    > 0, within the depth limits)."""
    z_of = np.arange(65536, dtype=np.float64) / scale
    kept = np.isfinite(z_of) & (z_of > 0)
    if min_depth is not None:
        kept &= z_of >= min_depth
    if max_depth is not None:
        kept &= z_of <= max_depth
    kept[np.asarray([v for v in invalid if 0 <= v <= 65535], dtype=np.int64)] = False
    z_of.flags.writeable = False
    kept.flags.writeable = False
    return z_of, kept


@njit(cache=True, nogil=True)
def _backproject_raw(raw, z_of, kept, rays):
    """Kept pixels (flat indices) and their points ``rays[p] * z_of[raw[p]]``."""
    n = 0
    for p in range(raw.shape[0]):
        n += kept[raw[p]]
    points = np.empty((n, 3), dtype=np.float64)
    pixels = np.empty(n, dtype=np.int64)
    k = 0
    for p in range(raw.shape[0]):
        r = raw[p]
        if kept[r]:
            z = z_of[r]
            points[k, 0] = rays[p, 0] * z
            points[k, 1] = rays[p, 1] * z
            points[k, 2] = rays[p, 2] * z
            pixels[k] = p
            k += 1
    return points, pixels


def _check_image_size(image: np.ndarray, intrinsics: PinholeIntrinsics) -> None:
    if image.shape != (intrinsics.height, intrinsics.width):
        raise InputError(f"depth image is {image.shape[::-1]} (w x h) but intrinsics expect "
                         f"{intrinsics.width} x {intrinsics.height}")


def _pixel_frame(points, pixels, shape, *, index, stamp, gt_pose, color, meta) -> Frame:
    """The :class:`Frame` of the kept ``pixels`` of an (H, W) depth image, with their colours."""
    colors = None
    if color is not None:
        color = np.asarray(color)
        if color.shape[:2] != tuple(shape) or color.ndim != 3 or color.shape[2] < 3:
            raise InputError(f"frame {index}: colour image shape {color.shape} does not match depth "
                             f"image {tuple(shape)} (expected (H, W, 3))")
        flat = color[..., :3].reshape(-1, 3)[pixels]
        colors = flat / 255.0 if np.issubdtype(flat.dtype, np.integer) else np.clip(flat, 0.0, 1.0)
    return Frame(
        index=int(index),
        stamp=float(stamp),
        points=points,
        colors=colors,
        gt_pose=gt_pose,
        pixels=pixels.astype(np.int64, copy=False),
        image_shape=(int(shape[0]), int(shape[1])),
        meta=dict(meta or {}),
    )


def parse_intrinsics_text(text: str) -> str | tuple[float, float, float, float]:
    """The written form of ``intrinsics`` (``--intrinsics``, a sweep spec): a camera name as
    given (stripped), or ``"fx,fy,cx,cy"`` as four floats. ValueError for a comma-separated
    text that is not four numbers (:func:`resolve_intrinsics` checks the name and the values)."""
    if "," not in text:
        return text.strip()
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise ValueError(f"expected a name (kinect, ros, fr1, fr2, fr3) or four numbers fx,fy,cx,cy, got {text!r}")
    return values


def resolve_intrinsics(value, width: int, height: int, source: str,
                       origin: str = "the intrinsics (CLI: --intrinsics; Python: intrinsics=)") -> PinholeIntrinsics:
    """Turn an ``intrinsics=`` argument into :class:`PinholeIntrinsics` of a W x H image.

    Accepts a ``PinholeIntrinsics`` (its size must match), a 3x3 matrix K, a tuple
    ``(fx, fy, cx, cy)``, or a name from ``'fr1' 'fr2' 'fr3' 'ros' 'kinect'``. ``source``
    names the dataset in error messages, ``origin`` where the values came from. Refused (a
    camera no depth image could come from, whose every point would be misplaced): focal lengths
    that are not positive, a principal point outside the image, and a K whose last row is not
    ``0 0 1`` or that has skew (a transposed K is the usual cause).
    """
    if isinstance(value, str):
        key = value.lower()
        if key not in _NAMED_INTRINSICS:
            raise DatasetError(f"{source}: unknown intrinsics name {value!r}; use one of "
                               f"{', '.join(INTRINSICS_NAMES)} or fx,fy,cx,cy (CLI: --intrinsics kinect or "
                               "--intrinsics 585,585,320,240; Python: intrinsics='kinect', (fx, fy, cx, cy) or a "
                               "3x3 matrix)")
        value = _NAMED_INTRINSICS[key]
    if isinstance(value, PinholeIntrinsics):
        if (value.width, value.height) != (width, height):
            raise DatasetError(f"{source}: intrinsics are for {value.width} x {value.height} images but the "
                               f"depth images are {width} x {height}")
        return value
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape in ((3, 3), (4,)) and not np.all(np.isfinite(arr)):
        raise DatasetError(f"{source}: intrinsics contain non-finite values: {value!r}")
    if arr.shape == (3, 3):
        _check_camera_matrix(arr, source, origin)
        return _checked(PinholeIntrinsics.from_matrix(arr, width, height), source, origin)
    if arr.shape == (4,):
        return _checked(PinholeIntrinsics(width, height, *map(float, arr)), source, origin)
    raise DatasetError(f"{source}: intrinsics must be a name ({', '.join(INTRINSICS_NAMES)}), four "
                       "numbers fx, fy, cx, cy, a 3x3 matrix or PinholeIntrinsics (CLI: --intrinsics NAME or "
                       f"--intrinsics fx,fy,cx,cy), got {value!r}")


#: Widest field of view (deg) accepted for a depth camera's intrinsics (focal lengths that give a
#: wider one are a wrong number, e.g. in millimetres instead of pixels).
MAX_FIELD_OF_VIEW_DEG = 170.0


def _check_camera_matrix(k: np.ndarray, source: str, origin: str) -> None:
    if not np.allclose(k[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(k[1, 0]) > 1e-9:
        transposed = np.allclose(k[:, 2], [0.0, 0.0, 1.0], atol=1e-9) and k[2, 0] > 0 and k[2, 1] > 0
        raise DatasetError(f"{source}: {origin} is not a camera matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]: "
                           f"rows {k.tolist()}" + ("; it looks transposed (cx, cy in the last row): write it row by "
                                                   "row" if transposed else ""))
    if abs(k[0, 1]) > 1e-9:
        raise DatasetError(f"{source}: {origin} has skew K[0][1] = {k[0, 1]:g}; voxslam models a pinhole camera "
                           "without skew (a non-zero value there is usually a misplaced number)")


def _checked(intrinsics: PinholeIntrinsics, source: str, origin: str) -> PinholeIntrinsics:
    i = intrinsics
    if not (i.fx > 0 and i.fy > 0):
        raise DatasetError(f"{source}: {origin} gives fx={i.fx:g} fy={i.fy:g}; focal lengths are positive numbers of "
                           "pixels (the 7-Scenes / TUM Kinect: about 525-585)")
    fov = np.degrees(2.0 * np.arctan2(np.array([i.width, i.height]) / 2.0, [i.fx, i.fy]))
    if fov.max() >= MAX_FIELD_OF_VIEW_DEG:
        raise DatasetError(f"{source}: {origin} gives fx={i.fx:g} fy={i.fy:g}, a field of view of {fov[0]:.0f} x "
                           f"{fov[1]:.0f} deg on the {i.width} x {i.height} depth image, wider than any depth camera "
                           "(the 7-Scenes / TUM Kinect: fx about 525-585 at 640 x 480, 57 x 45 deg)")
    if not (0.0 < i.cx < i.width and 0.0 < i.cy < i.height):
        raise DatasetError(f"{source}: {origin} puts the principal point at cx={i.cx:g} cy={i.cy:g}, on or outside "
                           f"the edge of the {i.width} x {i.height} depth image (it lies near the image centre, e.g. "
                           f"{i.width / 2:g}, {i.height / 2:g}){_rescaled(i)}")
    off = np.abs(np.array([i.cx / i.width, i.cy / i.height]) - 0.5)
    if off.max() > MAX_PRINCIPAL_OFFSET:
        raise DatasetError(f"{source}: {origin} puts the principal point at cx={i.cx:g} cy={i.cy:g}, "
                           f"{100 * off.max():.0f} % of the image away from the centre of the {i.width} x {i.height} "
                           "depth image (a depth camera's principal point lies within a few % of it): the intrinsics "
                           f"look like those of another image size{_rescaled(i)}")
    return i


#: A principal point farther than this fraction of the image size from its centre (along x or y)
#: is refused: intrinsics of another resolution (a 640 x 480 camera matrix on 320 x 240 images puts
#: it in the corner; real depth cameras are within a few per cent)
MAX_PRINCIPAL_OFFSET = 0.2


def _rescaled(i: PinholeIntrinsics) -> str:
    """A hint: the intrinsics scaled to the depth image's size, when cx and cy agree on one scale."""
    sx, sy = i.width / (2.0 * i.cx), i.height / (2.0 * i.cy)
    if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and abs(sx / sy - 1.0) < 0.05):
        return ""
    scale = (sx + sy) / 2.0
    values = ",".join(f"{v * scale:g}" for v in (i.fx, i.fy, i.cx, i.cy))
    return (f"; scaled by {scale:.3g} to these images they would be --intrinsics {values} "
            f"(Python: intrinsics=({values.replace(',', ', ')}))")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_pose_matrix(path: Path) -> np.ndarray:
    """A 7-Scenes ``pose.txt``: 16 numbers, a 4x4 ``world_T_camera``; rotation re-orthonormalised."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DatasetError(f"{path}: pose file missing (7-Scenes has one frame-NNNNNN.pose.txt per "
                           "depth image); restore it or delete the frame's depth image") from None
    try:
        values = np.array([float(v) for v in text.replace(",", " ").split()])
    except ValueError:
        raise DatasetError(f"{path}: pose file is garbled (not all numbers); expected a 4x4 "
                           "world_T_camera matrix, 4 rows of 4 numbers") from None
    if values.size != 16:
        raise DatasetError(f"{path}: pose file holds {values.size} numbers, expected 16 (a 4x4 "
                           "world_T_camera matrix, 4 rows of 4 numbers)")
    pose = values.reshape(4, 4)
    if not np.all(np.isfinite(pose)):
        raise DatasetError(f"{path}: pose matrix has non-finite values")
    rot = pose[:3, :3]
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        why = "its last row is not 0 0 0 1" + (" (transposed? the translation is in the last row)"
                                               if se3.looks_transposed(pose) else "")
    elif np.abs(rot.T @ rot - np.eye(3)).max() > 1e-2:
        why = "its rotation block is not orthonormal"
    elif np.linalg.det(rot) <= 0:
        why = "its rotation block is a mirror image (determinant -1: a left-handed frame)"
    else:
        why = ""
    if why:
        raise DatasetError(f"{path}: pose is not a rigid world_T_camera transform: {why}")
    pose[:3, :3] = se3.orthonormalize(rot)
    return pose


def _frame_slice(n_files: int, stride: int, limit: int | None, source: str) -> range:
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise DatasetError(f"{source}: stride must be an integer >= 1, got {stride!r}")
    if limit is not None and (not isinstance(limit, (int, np.integer)) or limit < 0):
        raise DatasetError(f"{source}: limit must be None or an integer >= 0, got {limit!r}")
    selected = range(0, n_files, int(stride))
    return selected if limit is None else selected[: int(limit)]


def _check_depth_limits(min_depth, max_depth, source: str) -> None:
    for name, value in (("min_depth", min_depth), ("max_depth", max_depth)):
        if value is not None and not (isinstance(value, (int, float, np.number)) and np.isfinite(value)
                                      and value >= 0):
            raise DatasetError(f"{source}: {name} must be None or a finite number >= 0 (m), got {value!r}")
    if min_depth is not None and max_depth is not None and min_depth >= max_depth:
        raise DatasetError(f"{source}: min_depth {min_depth} m must be below max_depth {max_depth} m")


def _range_text(min_depth, max_depth) -> str:
    lo = "0" if min_depth is None else f"{min_depth:g}"
    hi = "inf" if max_depth is None else f"{max_depth:g}"
    return f"{lo} .. {hi} m"


def _intrinsics_text(k: PinholeIntrinsics) -> str:
    return f"{k.width} x {k.height}, fx={k.fx:g} fy={k.fy:g} cx={k.cx:g} cy={k.cy:g}"


def _read_color(path: Path, source: str) -> np.ndarray:
    try:
        with Image.open(path) as image:
            return np.array(image.convert("RGB"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: colour image not found ({source})") from None
    except Exception as exc:
        raise DatasetError(f"{path}: cannot decode colour image ({exc})") from None


class _RgbdFolder(Dataset):
    """Shared behaviour of the folder readers: indexing, iteration, description."""

    folder: Path
    intrinsics: PinholeIntrinsics
    min_depth: float | None
    max_depth: float | None

    on_empty: str = ON_EMPTY[0]
    empty_frames: dict[int, str]

    def _open_folder(self, path, expected: str, min_depth, max_depth, with_color: bool, on_empty: str) -> None:
        """The checks and settings both layouts share; ``expected`` describes the folder."""
        self.folder = Path(path)
        self.name = self.folder.name or str(self.folder)
        if not self.folder.is_dir():
            raise DatasetError(f"{self.folder}: no such folder (expected {expected})")
        _check_depth_limits(min_depth, max_depth, str(self.folder))
        self.on_empty = check_on_empty(on_empty, self.folder)
        self.empty_frames = {}
        self.min_depth, self.max_depth = min_depth, max_depth
        self.with_color = bool(with_color)

    def __len__(self) -> int:
        return len(self._selected)

    def __iter__(self) -> Iterator[Frame]:
        empties: dict[int, str] = {}
        read = 0
        try:
            for i in range(len(self)):
                frame = self._checked_load(i)
                read += 1
                if not len(frame):
                    empties[i] = self.empty_frames[i]
                yield frame
        finally:  # also when the consumer stops early: of the frames read so far
            warn_empty(self.folder, empties, read, self._empty_reason())

    def frame_at(self, i: int) -> Frame:
        """Frame at position ``i`` (``dataset[i]``), loading only its images."""
        frame = self._checked_load(i)
        if not len(frame):
            warn_empty(self.folder, {i: self.empty_frames[i]}, len(self), self._empty_reason())
        return frame

    def _empty_reason(self) -> str:
        return f"no depth in {_range_text(self.min_depth, self.max_depth)}"

    def _checked_load(self, i: int) -> Frame:
        """Frame ``i``; an empty one is recorded (``on_empty="keep"``) or refused (``"error"``)."""
        frame = self._load(i)
        if not len(frame):
            label = frame.meta.get("file", f"frame {i}")
            if self.on_empty == "error":
                raise refuse_empty(self.folder, i, label, self._empty_reason() + ", e.g. an all-zero depth image")
            self.empty_frames[i] = label
        return frame

    def _load(self, i: int) -> Frame:  # pragma: no cover - abstract
        raise NotImplementedError

    def _first_frame_text(self) -> str:
        if not len(self):
            return "no frames selected"
        with warnings.catch_warnings():  # the text says it; no warning from a description
            warnings.simplefilter("ignore", EmptyFramesWarning)
            frame = self[0]
        if not len(frame):
            return f"frame 0: 0 valid points in {_range_text(self.min_depth, self.max_depth)}"
        z = frame.points[:, 2]
        return f"frame 0: {len(frame)} valid points, depth {z.min():.2f} .. {z.max():.2f} m"


# --------------------------------------------------------------------------- 7-Scenes
class SevenScenesDataset(_RgbdFolder):
    """A Microsoft 7-Scenes sequence folder (see the module docstring for the layout).

    Args:
        path: the sequence folder (``seq-01`` or similar) holding ``frame-NNNNNN.*`` files.
        stride: take every ``stride``-th depth image.
        limit: at most this many frames (after the stride).
        min_depth, max_depth: depth range kept, metres (``None`` = no limit).
        intrinsics: overrides ``camera-intrinsics.txt`` (see :func:`resolve_intrinsics`);
            required when that file is missing.
        with_color: sample ``frame-NNNNNN.color.jpg`` at the depth pixels. 7-Scenes colour
            is *not registered* to depth, so these colours are misaligned; off by default.
        on_empty: ``"keep"`` (default) or ``"error"`` for frames without valid depth (see
            the module docstring).

    Frame ``i`` has ``stamp = file_number / 30`` s, ``gt_pose`` from its ``pose.txt``
    (``None`` for all frames if the folder has no pose files) and
    ``meta = {'file': 'frame-NNNNNN.depth.png', 'file_number': NNNNNN, 'offset_s': 0.0}``
    (``offset_s`` is the pose pairing offset, as for bags; NaN without poses).
    """

    layout = "7-Scenes"

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        limit: int | None = None,
        min_depth: float | None = DEFAULT_MIN_DEPTH,
        max_depth: float | None = DEFAULT_MAX_DEPTH,
        intrinsics=None,
        with_color: bool = False,
        on_empty: str = ON_EMPTY[0],
    ) -> None:
        self._open_folder(path, "a 7-Scenes sequence folder with frame-NNNNNN.depth.png files", min_depth,
                          max_depth, with_color, on_empty)

        names = set(os.listdir(self.folder))
        numbers = sorted({int(m.group(1)) for m in map(_FRAME_RE.match, names) if m})
        if not numbers:
            raise DatasetError(f"{self.folder}: no frame-NNNNNN.depth.png files found; is this a 7-Scenes "
                               "sequence folder (e.g. chess/seq-01)?")
        matches = [m for m in map(_FRAME_RE.match, sorted(names)) if m]
        if len(matches) > len(numbers):   # frame-3 beside frame-000003: one would be dropped silently
            seen: dict[int, str] = {}
            for m in matches:
                if int(m.group(1)) in seen:
                    raise DatasetError(f"{self.folder}: {seen[int(m.group(1))]} and {m.string} are the same frame number "
                                       f"{int(m.group(1))}; keep one of them (7-Scenes names frames frame-NNNNNN)")
                seen[int(m.group(1))] = m.string
        self._stems = {int(m.group(1)): m.string[: -len(".depth.png")] for m in matches}
        self._numbers = numbers
        self._selected = _frame_slice(len(numbers), stride, limit, str(self.folder))
        self.stride, self.limit = int(stride), limit

        poses = [self._stem(n) + ".pose.txt" in names for n in numbers]
        self.has_gt = any(poses)
        if self.has_gt and not all(poses):
            missing = self._stem(numbers[poses.index(False)]) + ".pose.txt"
            raise DatasetError(f"{self.folder / missing}: pose file missing while other frames have one; "
                               "restore it or delete the frame's depth image")
        orphans = sorted(n for n in names if n.endswith(".pose.txt")
                         and n[: -len(".pose.txt")] + ".depth.png" not in names)
        if orphans:
            warnings.warn(f"{self.folder}: {len(orphans)} pose file(s) without a depth image ({', '.join(orphans[:3])}"
                          f"{', ...' if len(orphans) > 3 else ''}): those frames are not in the sequence (restore "
                          "their depth.png, or delete the pose files to silence this)", DatasetWarning,
                          stacklevel=2)

        header = png_header(self.folder / (self._stem(numbers[0]) + ".depth.png"))
        self.image_size = (header.width, header.height)
        self.intrinsics_source = "intrinsics= argument"
        if intrinsics is None:
            intrinsics = self._read_intrinsics_file()
            self.intrinsics_source = "camera-intrinsics.txt"
            self.intrinsics = resolve_intrinsics(intrinsics, header.width, header.height, str(self.folder),
                                                 origin="camera-intrinsics.txt")
        else:
            self.intrinsics = resolve_intrinsics(intrinsics, header.width, header.height, str(self.folder))

    # -- file naming ----------------------------------------------------------------------
    def _stem(self, number: int) -> str:
        """``frame-NNNNNN`` of file number ``number`` (as spelled in the folder)."""
        return self._stems[number]

    def _read_intrinsics_file(self) -> np.ndarray:
        path = self.folder / "camera-intrinsics.txt"
        if not path.is_file():
            raise DatasetError(
                f"{path}: camera intrinsics file missing. Restore it or give the intrinsics: the 7-Scenes "
                "Kinect uses fx=fy=585, cx=320, cy=240, i.e. --intrinsics kinect (or --intrinsics "
                "fx,fy,cx,cy; Python: intrinsics='kinect' or (fx, fy, cx, cy))"
            )
        text = path.read_text(encoding="utf-8-sig", errors="replace")
        tokens = [t for line in text.splitlines() for t in line.split("#", 1)[0].replace(",", " ").split()]
        try:
            values = np.array([float(v) for v in tokens])
        except ValueError:
            bad = next(t for t in tokens if not _is_number(t))
            raise DatasetError(f"{path}: expected a 3x3 camera matrix K (9 numbers, fx and fy > 0), found "
                               f"{bad!r}, which is not a number") from None
        if values.size != 9 or not np.all(np.isfinite(values)) or values[0] <= 0 or values[4] <= 0:
            found = f"{values.size} numbers" if values.size != 9 else f"fx = {values[0]:g}, fy = {values[4]:g}"
            raise DatasetError(f"{path}: expected a 3x3 camera matrix K (9 numbers, fx and fy > 0), found {found}")
        return values.reshape(3, 3)

    # -- frames ---------------------------------------------------------------------------
    def file_number(self, index: int) -> int:
        """The NNNNNN of frame ``index`` (after stride/limit)."""
        return self._numbers[self._selected[index]]

    def _stamp(self, i: int) -> float:
        return self.file_number(i) / SEVEN_SCENES_RATE_HZ

    def _pose(self, i: int) -> np.ndarray | None:
        if not self.has_gt:
            return None
        return _read_pose_matrix(self.folder / (self._stem(self.file_number(i)) + ".pose.txt"))

    def _load(self, i: int) -> Frame:
        number = self.file_number(i)
        stem = self._stem(number)
        raw = read_depth_png(self.folder / (stem + ".depth.png"))
        color = _read_color(self.folder / (stem + ".color.jpg"), self.name) if self.with_color else None
        if color is not None and color.shape[:2] != raw.shape:
            raise DatasetError(f"{self.folder / (stem + '.color.jpg')}: colour image is {color.shape[1]} x "
                               f"{color.shape[0]} but the depth image is {raw.shape[1]} x {raw.shape[0]}")
        self._check_size(raw, stem + ".depth.png")
        return raw_depth_to_frame(
            raw, SEVEN_SCENES_DEPTH_SCALE, self.intrinsics, invalid=(0, 65535),
            index=i,
            stamp=number / SEVEN_SCENES_RATE_HZ,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            gt_pose=self._pose(i),
            color=color,
            meta={"file": stem + ".depth.png", "file_number": number, "offset_s": 0.0 if self.has_gt else math.nan},
        )

    def _check_size(self, raw: np.ndarray, name: str) -> None:
        if raw.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DatasetError(f"{self.folder / name}: image is {raw.shape[1]} x {raw.shape[0]} but the "
                               f"sequence's images are {self.intrinsics.width} x {self.intrinsics.height}")

    def stamps(self) -> np.ndarray:
        """(N,) frame stamps in seconds, without reading any image."""
        return np.array([self._stamp(i) for i in range(len(self))])

    def gt_trajectory(self) -> Trajectory | None:
        """Ground truth from the ``pose.txt`` files (no depth image is read); ``None`` without them."""
        if not self.has_gt or not len(self):
            return None
        return Trajectory(self.stamps(), np.array([self._pose(i) for i in range(len(self))]))

    def pairing_stats(self) -> dict:
        """Pose pairing summary with the keys of ``BagDataset.pairing_stats``.

        7-Scenes stores one pose per depth image, so every frame is paired exactly
        (offsets 0 s) when the pose files exist.
        """
        n = len(self)
        paired = n if self.has_gt else 0
        zero = 0.0 if paired else math.nan
        return {"frames": n, "paired": paired, "unpaired": n - paired, "offset_mean_s": zero,
                "offset_median_s": zero, "offset_max_s": zero, "pairing": "per-file",
                "pose_source": "frame-NNNNNN.pose.txt" if self.has_gt else "none", "poses": paired}

    def describe(self) -> str:
        k = self.intrinsics
        stamps = self.stamps()
        span = stamps[-1] - stamps[0] if len(stamps) else 0.0
        lines = [
            f"{self.folder}: RGB-D folder, {self.layout} layout",
            f"  frames:       {len(self)} (of {len(self._numbers)} depth images; stride {self.stride}, "
            f"limit {self.limit}), {span:.2f} s; 30 Hz, stamp = file number / 30 s",
            f"  intrinsics:   {_intrinsics_text(k)} (from {self.intrinsics_source})",
            "  depth:        16-bit PNG, millimetres, 0 and 65535 = invalid; "
            f"kept range {_range_text(self.min_depth, self.max_depth)}",
            f"  ground truth: {'yes (frame-NNNNNN.pose.txt, world_T_camera)' if self.has_gt else 'no'}",
            f"  colour:       {'on' if self.with_color else 'off'} (7-Scenes colour is NOT registered to depth)",
            f"  {self._first_frame_text()}",
        ]
        return "\n".join(lines)


# --------------------------------------------------------------------------- TUM RGB-D
def _read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """A TUM ``rgb.txt``/``depth.txt``: lines ``timestamp filename``, ``#`` comments."""
    stamps, files = [], []
    try:
        handle = open(path, encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise DatasetError(f"{path}: file missing (a TUM RGB-D folder has rgb.txt and depth.txt)") from None
    with handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            parts = text.split()
            try:
                stamp = float(parts[0])
            except ValueError:
                stamp = float("nan")
            if len(parts) < 2 or not np.isfinite(stamp):
                raise DatasetError(f"{path}, line {lineno}: expected 'timestamp filename', got {text[:80]!r}")
            stamps.append(stamp)
            files.append(parts[1])
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps, dtype=np.float64)[order], [files[i] for i in order]


def nearest_stamps(reference: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each ``query`` stamp, the index of the nearest sorted ``reference`` stamp and |dt| (s)."""
    reference = np.asarray(reference, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    if not len(reference):
        return np.full(len(query), -1), np.full(len(query), np.inf)
    right = np.clip(np.searchsorted(reference, query), 0, len(reference) - 1)
    left = np.clip(right - 1, 0, len(reference) - 1)
    take_left = np.abs(query - reference[left]) <= np.abs(reference[right] - query)
    idx = np.where(take_left, left, right)
    return idx, np.abs(reference[idx] - query)


def _detect_tum_camera(folder: Path) -> str | None:
    name = folder.resolve().name.lower() if folder.exists() else folder.name.lower()
    for key, pattern in (("fr1", r"(freiburg|fr)_?1"), ("fr2", r"(freiburg|fr)_?2"), ("fr3", r"(freiburg|fr)_?3")):
        if re.search(pattern, name):
            return key
    return None


class TumRgbdDataset(_RgbdFolder):
    """A TUM RGB-D benchmark sequence folder (see the module docstring for the layout).

    Args:
        path: the sequence folder (e.g. ``rgbd_dataset_freiburg1_xyz``).
        stride, limit: take every ``stride``-th depth image, at most ``limit`` frames.
        min_depth, max_depth: depth range kept, metres (``None`` = no limit).
        intrinsics: overrides the camera picked from the folder name.
        max_time_diff: association tolerance in seconds for colour and ground truth.
        with_color: attach the associated (registered) colour image's colours.
        on_empty: ``"keep"`` (default) or ``"error"`` for frames without valid depth (see
            the module docstring).

    Each frame's ``meta`` holds ``file`` (depth file), ``rgb_file`` / ``rgb_dt`` when
    colour is on, and ``offset_s`` (s from the depth stamp to the nearer bracketing
    ground-truth sample; NaN without ground truth).
    """

    layout = "TUM RGB-D"

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        limit: int | None = None,
        min_depth: float | None = DEFAULT_MIN_DEPTH,
        max_depth: float | None = DEFAULT_MAX_DEPTH,
        intrinsics=None,
        max_time_diff: float = 0.02,
        with_color: bool = False,
        on_empty: str = ON_EMPTY[0],
    ) -> None:
        self._open_folder(path, "a TUM RGB-D folder with rgb.txt, depth.txt and optionally groundtruth.txt",
                          min_depth, max_depth, with_color, on_empty)
        if not (np.isfinite(max_time_diff) and max_time_diff >= 0):
            raise DatasetError(f"{self.folder}: max_time_diff must be a finite number >= 0 (s), "
                               f"got {max_time_diff!r}")
        self.max_time_diff = float(max_time_diff)

        depth_stamps, depth_files = _read_file_list(self.folder / "depth.txt")
        if not depth_files:
            raise DatasetError(f"{self.folder / 'depth.txt'}: lists no depth images")
        repeated = np.flatnonzero(np.diff(depth_stamps) <= 0) if len(depth_stamps) > 1 else []
        if len(repeated):
            j = int(repeated[0])
            raise DatasetError(f"{self.folder / 'depth.txt'}: stamp {depth_stamps[j + 1]:.6f} of {depth_files[j + 1]} "
                               f"does not follow {depth_stamps[j]:.6f} of {depth_files[j]} ({len(repeated)} such "
                               "line(s)): each depth image needs its own, later stamp (its ground-truth pose and "
                               "the trajectory files are looked up by it); remove the repeated lines")
        self.n_depth_images = len(depth_files)

        rgb_path = self.folder / "rgb.txt"
        rgb_stamps, rgb_files = _read_file_list(rgb_path) if (rgb_path.is_file() or with_color) else (
            np.empty(0), [])
        rgb_idx, rgb_dt = nearest_stamps(rgb_stamps, depth_stamps)
        usable = np.ones(len(depth_files), bool)
        if self.with_color:
            usable = rgb_dt <= self.max_time_diff
            if not usable.any():
                raise DatasetError(f"{self.folder}: no depth image has a colour image within "
                                   f"{self.max_time_diff} s; raise it (Python: max_time_diff=...) or leave "
                                   "colour off (with_color=False, the default and what the CLI uses)")
        self.n_rgb_images = len(rgb_files)
        self.rgb_dt = rgb_dt  # per depth image, for reports
        kept = np.flatnonzero(usable)
        sel = _frame_slice(len(kept), stride, limit, str(self.folder))
        chosen = kept[np.asarray(sel, dtype=np.int64)] if len(sel) else np.empty(0, np.int64)
        self._stamps = depth_stamps[chosen]
        self._depth_files = [depth_files[j] for j in chosen]
        self._rgb_files = [rgb_files[rgb_idx[j]] for j in chosen] if self.with_color else None
        self._rgb_dt = rgb_dt[chosen]
        self._selected = range(len(chosen))
        self.stride, self.limit = int(stride), limit

        gt_path = self.folder / "groundtruth.txt"
        self.groundtruth = Trajectory.read_tum(gt_path) if gt_path.is_file() else None
        if self.groundtruth is not None:
            order = np.argsort(self.groundtruth.stamps, kind="stable")
            self.groundtruth = Trajectory(self.groundtruth.stamps[order], self.groundtruth.poses[order])
        self._gt_poses, self._gt_dt = self._associate_gt()
        if self.groundtruth is not None and len(self.groundtruth) and len(self) and not any(
                p is not None for p in self._gt_poses):
            gt_t = self.groundtruth.stamps
            warnings.warn(f"{gt_path}: none of its {len(gt_t)} poses pairs with a depth image (the nearer of the two "
                          f"around a depth stamp within {self.max_time_diff:g} s, the two at most "
                          f"{self._gt_bracket():.3g} s apart): it spans {gt_t[0]:.3f} .. {gt_t[-1]:.3f} s, the depth "
                          f"images {self._stamps[0]:.3f} .. {self._stamps[-1]:.3f} s (the frames selected by stride / "
                          "limit). The run has no trajectory metrics; is it another recording's ground truth, on "
                          "another clock, or do the selected frames lie before or after it?",
                          DatasetWarning, stacklevel=2)

        header = png_header(self.folder / depth_files[0])
        self.image_size = (header.width, header.height)
        self.camera = _detect_tum_camera(self.folder)
        if intrinsics is None:
            intrinsics = TUM_INTRINSICS[self.camera] if self.camera else ROS_DEFAULT_INTRINSICS
            self.intrinsics_source = (f"TUM {self.camera} calibration (folder name)" if self.camera
                                      else "ROS default (folder name names no freiburg camera)")
        else:
            self.intrinsics_source = "intrinsics= argument"
        self.intrinsics = resolve_intrinsics(intrinsics, header.width, header.height, str(self.folder))

    def _associate_gt(self) -> tuple[list, np.ndarray]:
        """Interpolated ground truth per selected frame (None where not bracketed closely)."""
        n = len(self._stamps)
        if self.groundtruth is None or not len(self.groundtruth):
            return [None] * n, np.full(n, np.inf)
        gt_t = self.groundtruth.stamps
        poses: list = [None] * n
        dts = np.full(n, np.inf)
        good = []
        bracket = self._gt_bracket()
        for i, t in enumerate(self._stamps):
            j = bisect.bisect_right(gt_t, t) - 1  # gt_t[j] <= t < gt_t[j + 1]
            if j >= 0 and abs(gt_t[j] - t) <= 1e-9:
                poses[i], dts[i] = self.groundtruth.poses[j], 0.0
            elif 0 <= j < len(gt_t) - 1:
                before, after = t - gt_t[j], gt_t[j + 1] - t
                if min(before, after) <= self.max_time_diff and before + after <= bracket:
                    good.append(i)
                    dts[i] = min(before, after)
        if good:
            interp = self.groundtruth.interpolate(self._stamps[good]).poses
            for i, pose in zip(good, interp):
                poses[i] = pose
        return poses, dts

    def _gt_bracket(self) -> float:
        """The widest pair of ground-truth samples (s) a depth stamp is interpolated between."""
        return max(self.max_time_diff, GT_BRACKET_PERIODS * self.groundtruth.median_period())

    @property
    def has_gt(self) -> bool:
        """True when every frame has a ground-truth pose."""
        return len(self) > 0 and all(p is not None for p in self._gt_poses)

    def stamps(self) -> np.ndarray:
        """(N,) depth stamps in seconds, without reading any image."""
        return self._stamps.copy()

    def _load(self, i: int) -> Frame:
        name = self._depth_files[i]
        raw = read_depth_png(self.folder / name)
        if raw.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DatasetError(f"{self.folder / name}: image is {raw.shape[1]} x {raw.shape[0]} but the "
                               f"intrinsics are for {self.intrinsics.width} x {self.intrinsics.height}")
        gt_dt = float(self._gt_dt[i]) if self._gt_poses[i] is not None else math.nan
        meta = {"file": name, "offset_s": gt_dt}
        color = None
        if self._rgb_files is not None:
            rgb_name = self._rgb_files[i]
            color = _read_color(self.folder / rgb_name, self.name)
            if color.shape[:2] != raw.shape:
                raise DatasetError(f"{self.folder / rgb_name}: colour image is {color.shape[1]} x "
                                   f"{color.shape[0]} but the depth image is {raw.shape[1]} x {raw.shape[0]}")
            meta.update(rgb_file=rgb_name, rgb_dt=float(self._rgb_dt[i]))
        pose = self._gt_poses[i]
        return raw_depth_to_frame(
            raw, TUM_DEPTH_SCALE, self.intrinsics, invalid=(0,),
            index=i,
            stamp=float(self._stamps[i]),
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            gt_pose=None if pose is None else pose.copy(),
            color=color,
            meta=meta,
        )

    def gt_trajectory(self) -> Trajectory | None:
        """Associated ground truth of all frames (no image is read); ``None`` if any frame lacks one."""
        if not self.has_gt:
            return None
        return Trajectory(self._stamps.copy(), np.array(self._gt_poses))

    def pairing_stats(self) -> dict:
        """Ground-truth association summary with the keys of ``BagDataset.pairing_stats``.

        ``offset_*_s`` are the time from each frame's depth stamp to the nearer of the two
        ground-truth samples it was interpolated between.
        """
        paired = np.array([p is not None for p in self._gt_poses], dtype=bool)
        good = self._gt_dt[paired]
        have = len(good) > 0
        return {
            "frames": len(self), "paired": int(paired.sum()), "unpaired": int((~paired).sum()),
            "offset_mean_s": float(good.mean()) if have else math.nan,
            "offset_median_s": float(np.median(good)) if have else math.nan,
            "offset_max_s": float(good.max()) if have else math.nan,
            "pairing": (f"interpolate (the nearer neighbour within {self.max_time_diff:g} s, the two within "
                        f"{self._gt_bracket():.3g} s)"),
            "pose_source": "groundtruth.txt" if self.groundtruth is not None else "none",
            "poses": 0 if self.groundtruth is None else len(self.groundtruth),
        }

    def describe(self) -> str:
        n_gt = sum(p is not None for p in self._gt_poses)
        if self.groundtruth is None:
            gt_text = "no (groundtruth.txt absent)"
        else:
            gt_text = (f"groundtruth.txt, {len(self.groundtruth)} poses; {n_gt} of {len(self)} frames "
                       f"interpolated (the nearer sample within {self.max_time_diff} s, the two within "
                       f"{self._gt_bracket():.3g} s)")
        if self.n_rgb_images:
            good = np.isfinite(self.rgb_dt)
            rgb_text = (f"{self.n_rgb_images} images, nearest to depth: median {np.median(self.rgb_dt[good]):.4f} s, "
                        f"max {self.rgb_dt[good].max():.4f} s; {'on' if self.with_color else 'off'} (registered)")
        else:
            rgb_text = "no rgb.txt"
        duration = self._stamps[-1] - self._stamps[0] if len(self) else 0.0
        lines = [
            f"{self.folder}: RGB-D folder, {self.layout} layout",
            f"  frames:       {len(self)} (of {self.n_depth_images} depth images; stride {self.stride}, "
            f"limit {self.limit}), {duration:.2f} s",
            f"  intrinsics:   {_intrinsics_text(self.intrinsics)} (from {self.intrinsics_source})",
            "  depth:        16-bit PNG, 5000 = 1 m, 0 = invalid; "
            f"kept range {_range_text(self.min_depth, self.max_depth)}",
            f"  ground truth: {gt_text}",
            f"  colour:       {rgb_text}",
            f"  {self._first_frame_text()}",
        ]
        return "\n".join(lines)
