"""sensor_msgs/PointCloud2 codec, vectorized with numpy structured dtypes.

A PointCloud2 message is a flat byte buffer of ``height`` rows of ``row_step`` bytes; each
row holds ``width`` points of ``point_step`` bytes, and each named field (``x``, ``y``,
``z``, ``rgb``, ``intensity``, ...) sits at a byte ``offset`` inside a point with a numeric
``datatype`` (PointField constants 1..8). Rows may be padded (``row_step > width *
point_step``), points may be padded (``point_step`` larger than the fields), and the
buffer may be big- or little-endian.

:func:`decode_pointcloud2` maps the buffer onto a strided numpy view with one structured
dtype (no per-point Python loop, no copy until the float64 conversion), drops non-finite
points and keeps, for organized clouds (``height > 1``), the flat pixel index of each
surviving point. :func:`encode_pointcloud2` builds a rosbags PointCloud2 message (x, y, z
FLOAT32 and an optional packed ``rgb`` FLOAT32 field) from numpy arrays.

Units: points in metres in the message's ``frame_id``; stamps in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_typestore

from ..core.errors import PointCloud2Error

__all__ = [
    "DecodedCloud",
    "decode_pointcloud2",
    "encode_pointcloud2",
    "stamp_from_header",
    "stamp_to_sec_nanosec",
    "pack_rgb",
    "unpack_rgb",
    "POINTFIELD_DTYPES",
]

#: sensor_msgs/PointField datatype constant -> numpy base type (byte order added later).
POINTFIELD_DTYPES: dict[int, str] = {
    1: "i1",  # INT8
    2: "u1",  # UINT8
    3: "i2",  # INT16
    4: "u2",  # UINT16
    5: "i4",  # INT32
    6: "u4",  # UINT32
    7: "f4",  # FLOAT32
    8: "f8",  # FLOAT64
}
_DATATYPE_NAMES = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32",
                   7: "FLOAT32", 8: "FLOAT64"}
FLOAT32, FLOAT64, UINT32 = 7, 8, 6


@dataclass
class DecodedCloud:
    """The content of one PointCloud2 message, finite points only.

    Attributes:
        points: (N, 3) float64 x, y, z in metres in ``frame_id`` (all finite).
        colors: (N, 3) float64 RGB in [0, 1] from a packed ``rgb``/``rgba`` field (or
            separate ``r``/``g``/``b`` UINT8 fields), or ``None``.
        intensity: (N,) float64 from an ``intensity`` field, or ``None``.
        pixels: (N,) int64 flat index ``row * width + col`` of each point in an organized
            cloud (``height > 1``), or ``None`` for unorganized clouds.
        image_shape: ``(height, width)`` of an organized cloud, or ``None``.
        stamp: header stamp in seconds.
        frame_id: header frame id.
    """

    points: np.ndarray
    colors: np.ndarray | None
    intensity: np.ndarray | None
    pixels: np.ndarray | None
    image_shape: tuple[int, int] | None
    stamp: float
    frame_id: str

    def __len__(self) -> int:
        return len(self.points)


# --------------------------------------------------------------------------- helpers
def stamp_from_header(header) -> float:
    """Seconds from a std_msgs/Header (``stamp.sec``/``nanosec``, or ROS1 ``secs``/``nsecs``)."""
    stamp = header.stamp
    sec = getattr(stamp, "sec", None)
    if sec is None:
        sec = getattr(stamp, "secs", 0)
    nsec = getattr(stamp, "nanosec", None)
    if nsec is None:
        nsec = getattr(stamp, "nsecs", 0)
    return float(sec) + float(nsec) * 1e-9


def stamp_to_sec_nanosec(stamp: float) -> tuple[int, int]:
    """Split a time in seconds into integer ``(sec, nanosec)`` with ``0 <= nanosec < 1e9``."""
    if not np.isfinite(stamp):
        raise PointCloud2Error(f"stamp must be a finite number of seconds, got {stamp!r}")
    total_ns = int(round(float(stamp) * 1e9))
    sec, nanosec = divmod(total_ns, 1_000_000_000)
    return int(sec), int(nanosec)


def pack_rgb(colors: np.ndarray) -> np.ndarray:
    """Pack RGB in [0, 1] (..., 3) into PCL's uint32 ``0x00RRGGBB`` layout (same leading shape)."""
    col = np.asarray(colors, dtype=np.float64)
    rgb8 = np.clip(np.round(np.nan_to_num(col, nan=0.0) * 255.0), 0, 255).astype(np.uint32)
    return (rgb8[..., 0] << 16) | (rgb8[..., 1] << 8) | rgb8[..., 2]


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """Unpack uint32 ``0x(AA)RRGGBB`` values (N,) into (N, 3) float64 RGB in [0, 1]."""
    packed = np.asarray(packed).astype(np.uint32, copy=False)
    out = np.empty(packed.shape + (3,), dtype=np.float64)
    out[..., 0] = (packed >> 16) & 0xFF
    out[..., 1] = (packed >> 8) & 0xFF
    out[..., 2] = packed & 0xFF
    out /= 255.0
    return out


def _as_bytes_array(data) -> np.ndarray:
    """The message's ``data`` as a 1-D uint8 array without copying when possible."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def _fields_by_name(msg) -> dict[str, tuple[int, int, int]]:
    """``{name: (offset, datatype, count)}``, validating every field against ``point_step``."""
    point_step = int(msg.point_step)
    out: dict[str, tuple[int, int, int]] = {}
    for field in msg.fields:
        name = str(field.name)
        offset, datatype, count = int(field.offset), int(field.datatype), int(field.count)
        if datatype not in POINTFIELD_DTYPES:
            raise PointCloud2Error(
                f"PointCloud2 field {name!r} has unsupported datatype {datatype}; expected one of "
                f"{', '.join(f'{k} ({v})' for k, v in _DATATYPE_NAMES.items())}"
            )
        size = np.dtype(POINTFIELD_DTYPES[datatype]).itemsize * max(count, 1)
        if offset < 0 or offset + size > point_step:
            raise PointCloud2Error(
                f"PointCloud2 field {name!r} (offset {offset}, {size} bytes) does not fit in "
                f"point_step {point_step}; the message is malformed"
            )
        out.setdefault(name, (offset, datatype, count))
    return out


# --------------------------------------------------------------------------- decode
def decode_pointcloud2(msg) -> DecodedCloud:
    """Decode a PointCloud2 message into numpy arrays, dropping NaN/inf points.

    Args:
        msg: a rosbags-deserialized ``sensor_msgs/msg/PointCloud2`` or any object with the
            same attributes (``header``, ``height``, ``width``, ``fields`` with ``name``,
            ``offset``, ``datatype``, ``count``, ``is_bigendian``, ``point_step``,
            ``row_step``, ``data``, ``is_dense``).

    Returns:
        A :class:`DecodedCloud` (float64 points in metres in ``frame_id``).

    Raises:
        PointCloud2Error: the data length does not match ``height * row_step``, a row is
            shorter than ``width * point_step``, ``x``/``y``/``z`` is missing or not
            FLOAT32/FLOAT64, or a field has an unknown datatype or does not fit in a point.
    """
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    data = _as_bytes_array(msg.data)
    if height < 0 or width < 0 or point_step < 0 or row_step < 0:
        raise PointCloud2Error(f"PointCloud2 has negative sizes (height {height}, width {width}, "
                               f"point_step {point_step}, row_step {row_step})")
    fields = _fields_by_name(msg)
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise PointCloud2Error(
            f"PointCloud2 has no {'/'.join(missing)} field(s); fields present: "
            f"{sorted(fields) or 'none'} (x, y, z are required)"
        )
    for axis in "xyz":
        datatype = fields[axis][1]
        if datatype not in (FLOAT32, FLOAT64):
            raise PointCloud2Error(
                f"PointCloud2 field {axis!r} has datatype {_DATATYPE_NAMES[datatype]}; only "
                "FLOAT32 and FLOAT64 coordinates are supported"
            )
    if height * width > 0:
        if point_step <= 0:
            raise PointCloud2Error(f"PointCloud2 point_step is {point_step}; must be positive")
        if row_step < width * point_step:
            raise PointCloud2Error(
                f"PointCloud2 row_step {row_step} is smaller than width * point_step = "
                f"{width} * {point_step}; the message is malformed"
            )
    if len(data) != height * row_step:
        raise PointCloud2Error(
            f"PointCloud2 data has {len(data)} bytes but height * row_step = {height} * {row_step}"
            f" = {height * row_step} (width {width}, point_step {point_step}); the message is "
            "truncated or malformed"
        )

    order = ">" if bool(msg.is_bigendian) else "<"
    names, formats, offsets = [], [], []

    def want(name: str, fmt: str, offset: int) -> None:
        names.append(name)
        formats.append(order + fmt)
        offsets.append(offset)

    for axis in "xyz":
        want(axis, POINTFIELD_DTYPES[fields[axis][1]], fields[axis][0])
    color_key = next((k for k in ("rgb", "rgba") if k in fields and _is_packed_color(fields[k])), None)
    color_names: tuple[str, str, str] | None = None
    if color_key:
        # PCL packs colour as the 32-bit word 0x(AA)RRGGBB (stored as FLOAT32 or UINT32):
        # read its R, G, B bytes directly, wherever the byte order puts them.
        base = fields[color_key][0]
        byte_of = {"r": 2, "g": 1, "b": 0} if order == "<" else {"r": 1, "g": 2, "b": 3}
        color_names = ("\0r", "\0g", "\0b")
        for channel, name in zip("rgb", color_names):
            want(name, "u1", base + byte_of[channel])
    elif all(k in fields and fields[k][1] == 2 for k in "rgb"):  # separate UINT8 r, g, b fields
        color_names = ("r", "g", "b")
        for k in color_names:
            want(k, "u1", fields[k][0])
    if "intensity" in fields:
        want("intensity", POINTFIELD_DTYPES[fields["intensity"][1]], fields["intensity"][0])

    n = height * width
    organized = height > 1
    if n == 0:
        return DecodedCloud(np.empty((0, 3)), np.empty((0, 3)) if color_names else None,
                            np.empty(0) if "intensity" in fields else None,
                            np.empty(0, dtype=np.int64) if organized else None,
                            (height, width) if organized else None,
                            stamp_from_header(msg.header), str(msg.header.frame_id))

    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    if data.ctypes.data % 8:
        # rosbags hands out ``data`` as a view into the serialized message, usually 4 bytes
        # off an 8-byte boundary; numpy's unaligned paths are ~3x slower than one copy.
        data = data.copy()
    # Zero-copy strided view: rows are row_step bytes apart, points point_step bytes apart.
    cloud = np.ndarray(shape=(height, width), dtype=dtype, buffer=data, strides=(row_step, point_step))
    finite = (np.isfinite(cloud["x"]) & np.isfinite(cloud["y"]) & np.isfinite(cloud["z"])).reshape(-1)
    if finite.all():
        keep = np.arange(n, dtype=np.int64)
        records = cloud.reshape(-1)  # a view when rows are unpadded, else one copy
    else:
        keep = np.flatnonzero(finite).astype(np.int64, copy=False)
        # Gathering whole records by integer index is much faster than boolean masking
        # each strided field; the gathered records are contiguous.
        records = cloud.reshape(-1)[keep] if row_step == width * point_step else cloud[keep // width, keep % width]

    points = np.empty((len(keep), 3), dtype=np.float64)
    points[:, 0], points[:, 1], points[:, 2] = records["x"], records["y"], records["z"]
    colors = None
    if color_names:
        colors = np.empty((len(keep), 3), dtype=np.float64)
        colors[:, 0], colors[:, 1], colors[:, 2] = (records[k] for k in color_names)
        colors /= 255.0
    intensity = records["intensity"].astype(np.float64) if "intensity" in fields else None
    return DecodedCloud(
        points=points,
        colors=colors,
        intensity=intensity,
        pixels=keep if organized else None,
        image_shape=(height, width) if organized else None,
        stamp=stamp_from_header(msg.header),
        frame_id=str(msg.header.frame_id),
    )


def _is_packed_color(field: tuple[int, int, int]) -> bool:
    """A 4-byte packed colour: FLOAT32 (PCL convention) or UINT32/INT32."""
    return field[1] in (FLOAT32, UINT32, 5)


# --------------------------------------------------------------------------- encode
def _default_typestore():
    return get_typestore(Stores.ROS2_HUMBLE)


def encode_pointcloud2(points, colors=None, *, stamp: float, frame_id: str, typestore=None):
    """Build a ``sensor_msgs/msg/PointCloud2`` message (rosbags object) from numpy arrays.

    Args:
        points: (N, 3) points (unorganized cloud, ``height = 1``) or (H, W, 3) (organized;
            NaN marks invalid pixels and is stored as NaN), metres in ``frame_id``.
        colors: optional RGB in [0, 1] with the same leading shape as ``points``; stored
            as PCL's packed float32 ``rgb`` field.
        stamp: header stamp in seconds.
        frame_id: header frame id (the sensor frame).
        typestore: rosbags typestore whose message classes to use (default ROS2 Humble;
            pass a ROS1 typestore to write ROS1 bags).

    Returns:
        The message: little-endian, x/y/z FLOAT32 at offsets 0/4/8, ``rgb`` at 12 when
        colours are given, ``is_dense`` true iff every point is finite.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 2 and pts.shape[1] == 3:
        height, width = 1, pts.shape[0]
    elif pts.ndim == 3 and pts.shape[2] == 3:
        height, width = pts.shape[0], pts.shape[1]
    else:
        raise PointCloud2Error(f"points must have shape (N, 3) or (H, W, 3), got {pts.shape}")
    has_color = colors is not None
    if has_color:
        col = np.asarray(colors, dtype=np.float64)
        if col.shape != pts.shape:
            raise PointCloud2Error(f"colors shape {col.shape} does not match points shape {pts.shape}")
    names = ["x", "y", "z"] + (["rgb"] if has_color else [])
    point_step = 4 * len(names)
    record = np.empty(height * width, dtype=np.dtype({"names": names,
                                                      "formats": ["<f4"] * 3 + (["<u4"] if has_color else []),
                                                      "offsets": [0, 4, 8] + ([12] if has_color else []),
                                                      "itemsize": point_step}))
    flat = pts.reshape(-1, 3)
    record["x"], record["y"], record["z"] = flat[:, 0], flat[:, 1], flat[:, 2]
    if has_color:
        record["rgb"] = pack_rgb(col.reshape(-1, 3))
    data = record.view(np.uint8).reshape(-1).copy()

    store = typestore if typestore is not None else _default_typestore()
    types = store.types
    PointCloud2 = types["sensor_msgs/msg/PointCloud2"]
    PointField = types["sensor_msgs/msg/PointField"]
    Header = types["std_msgs/msg/Header"]
    Time = types["builtin_interfaces/msg/Time"]
    sec, nanosec = stamp_to_sec_nanosec(stamp)
    header_kwargs = {"stamp": Time(sec=sec, nanosec=nanosec), "frame_id": str(frame_id)}
    if "seq" in getattr(Header, "__dataclass_fields__", {}):
        header_kwargs["seq"] = 0
    fields = [PointField(name=name, offset=4 * i, datatype=FLOAT32, count=1) for i, name in enumerate(names)]
    return PointCloud2(
        header=Header(**header_kwargs),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=False,
        point_step=point_step,
        row_step=point_step * width,
        data=data,
        is_dense=bool(np.isfinite(flat).all()),
    )
