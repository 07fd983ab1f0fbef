"""Rosbag datasets (ROS1 ``.bag``, ROS2 ``.db3`` / ``.mcap``) through ``rosbags``, no ROS needed.

Reading (thesis section 4.1.1): clouds come from one ``sensor_msgs/PointCloud2`` topic; each
cloud is paired with a ground-truth pose from a pose topic (``nav_msgs/Odometry``,
``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped``) or from a TF
chain between two named frames (``/tf`` + ``/tf_static``). All stamps are message header
stamps in seconds. Two pairing rules:

- ``"latest"`` (the thesis's rule): the latest pose at or before the cloud stamp; clouds
  before the first pose get ``gt_pose = None``.
- ``"interpolate"``: linear/slerp interpolation between the two poses bracketing the cloud
  stamp; clouds outside the pose time range get ``gt_pose = None``.

:class:`BagDataset` streams frames (one cloud decoded at a time); poses, being small, are
read once on first use. Random access decodes only the requested message.

Writing: :func:`write_sequence_bag` streams ``(stamp, points, colors, pose)`` records into a
new bag (mcap / sqlite3 / ros1) atomically, so an interrupted write never leaves a bag that
looks complete and never destroys an existing one. :func:`write_trajectory_bag` writes a
run's results (poses, map cloud, navigation grid) for RViz.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
import shutil
import struct
import uuid
import warnings
import zlib
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from rosbags import rosbag1, rosbag2
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS as _MCAP_DECOMPRESSORS
from rosbags.typesys import Stores, get_typestore

from ..core import se3
from ..core.errors import DatasetError, DatasetWarning, PointCloud2Error
from ..core.frame import Frame
from ..core.trajectory import Trajectory
from .base import Dataset
from .checks import ON_EMPTY, check_on_empty, refuse_empty, warn_empty
from .pointcloud2 import decode_pointcloud2, encode_pointcloud2, stamp_from_header, stamp_to_sec_nanosec

__all__ = [
    "BagDataset",
    "describe_bag",
    "write_sequence_bag",
    "write_trajectory_bag",
    "pair_poses",
    "pairing_cost",
    "resolve_bag_path",
    "CLOUD_TYPE",
    "POSE_TYPES",
    "TF_TYPE",
]

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
#: accepted when named explicitly as ``pose_topic`` (not auto-chosen)
EXTRA_POSE_TYPES = ("geometry_msgs/msg/TransformStamped",)
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: ``latest`` pairing warns about a cloud whose pose is older than this many pose periods ...
STALE_POSE_PERIODS = 5.0
STALE_POSE_MIN_S = 0.1   #: ... and than this (s)
GRID_TYPE = "nav_msgs/msg/OccupancyGrid"
PAIRING_MODES = ("latest", "interpolate")


# =========================================================================== opening
def resolve_bag_path(path: str | Path) -> tuple[Path, str]:
    """What to hand to rosbags for ``path`` and the bag flavour (``'ros1'`` or ``'ros2'``).

    Accepts a ROS1 ``.bag`` file, a ROS2 bag folder (``metadata.yaml``), a ``.db3``/``.mcap``
    file (its folder is used when it holds the ``metadata.yaml``), or ``metadata.yaml``.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder (expected a ROS1 .bag file or a ROS2 bag "
                           "folder / .db3 / .mcap file)")
    if path.is_file():
        if path.suffix == ".bag":
            return path, "ros1"
        if path.name == "metadata.yaml":
            return path.parent, "ros2"
        if path.suffix in (".db3", ".mcap"):
            if (path.parent / "metadata.yaml").is_file():
                return path.parent, "ros2"
            return path, "ros2"
        raise DatasetError(f"{path}: not a bag (expected a ROS1 .bag file or a ROS2 .db3/.mcap file or "
                           "bag folder)")
    if (path / "metadata.yaml").is_file():
        return path, "ros2"
    storages = sorted(path.glob("*.db3")) + sorted(path.glob("*.mcap"))
    if len(storages) == 1:
        return storages[0], "ros2"
    if storages:
        raise DatasetError(f"{path}: folder has no metadata.yaml and several storage files "
                           f"({', '.join(p.name for p in storages)}); open one of them directly")
    raise DatasetError(f"{path}: folder is not a ROS2 bag (no metadata.yaml, .db3 or .mcap inside)")


def _storage_format(reader_path: Path, kind: str) -> str:
    """Human name of the storage: ``ros1``, ``sqlite3`` or ``mcap``."""
    if kind == "ros1":
        return "ros1"
    if reader_path.is_file():
        return "mcap" if reader_path.suffix == ".mcap" else "sqlite3"
    meta = reader_path / "metadata.yaml"
    with contextlib.suppress(OSError):
        for line in meta.read_text(encoding="utf-8", errors="replace").splitlines():
            if "storage_identifier" in line:
                return line.split(":", 1)[1].strip().strip("'\"")
    return "mcap" if any(reader_path.glob("*.mcap")) else "sqlite3"


def _default_typestore():
    return get_typestore(Stores.LATEST)


@contextlib.contextmanager
def _open_reader(reader_path: Path, display: Path):
    """An open rosbags ``AnyReader``; any failure to open becomes a :class:`DatasetError`."""
    try:
        reader = AnyReader([reader_path], default_typestore=_default_typestore())
        reader.open()
    except Exception as exc:  # rosbags raises many types for broken files (ReaderError, sqlite, zstd)
        raise DatasetError(
            f"{display}: cannot read bag ({type(exc).__name__}: {exc}); the file may be truncated, "
            "corrupt or not a bag"
        ) from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _iter_messages(reader, connections, display: Path, start=None, stop=None):
    """``reader.messages`` with read errors (truncated chunk, bad checksum) as DatasetError."""
    try:
        yield from reader.messages(connections=connections, start=start, stop=stop)
    except DatasetError:
        raise
    except Exception as exc:
        bad = _bad_mcap_chunk(display) if "checksum" in str(exc).lower() else None
        if bad:
            raise DatasetError(bad) from None
        raise DatasetError(
            f"{display}: error while reading messages ({type(exc).__name__}: {exc}); the bag may "
            "be truncated or corrupt"
        ) from None


# =========================================================================== MCAP chunk CRCs
# An MCAP Chunk record (opcode 0x06) holds ``message_start_time u64, message_end_time u64,
# uncompressed_size u64, uncompressed_crc u32`` (CRC-32 of the uncompressed records, 0 = not
# set), ``compression`` (u32-length string), ``compressed_size u64`` and the records. rosbags
# (0.11) checks a non-zero CRC while it decompresses a chunk (the only pass over it, so
# reading costs nothing extra) but its writer leaves the CRC at 0; :func:`write_sequence_bag`
# fills it in, and when rosbags reports a mismatch :func:`_bad_mcap_chunk` finds the chunk to
# name it. A file whose chunks carry no CRC (0) cannot be checked.
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_MCAP_CHUNK, _MCAP_FOOTER, _MCAP_DATA_END = 0x06, 0x02, 0x0F
_MCAP_CRC_AT = 1 + 8 + 24  # offset of uncompressed_crc from the start of a Chunk record


def _mcap_chunks(handle):
    """``(number, record offset, uncompressed_size, crc, compression, data)`` of every Chunk
    record of an open MCAP file (stops quietly at the end of the data section or at garbage)."""
    handle.seek(0)
    if handle.read(8) != _MCAP_MAGIC:
        return
    number = 0
    while True:
        head = handle.read(9)
        if len(head) < 9:
            return
        opcode, length = head[0], struct.unpack("<Q", head[1:])[0]
        start = handle.tell()
        if opcode in (_MCAP_FOOTER, _MCAP_DATA_END):
            return
        if opcode == _MCAP_CHUNK:
            fixed = handle.read(32)
            if len(fixed) < 32:
                return
            _, _, size, crc, name_len = struct.unpack("<QQQII", fixed)
            compression = handle.read(name_len).decode("utf-8", errors="replace")
            (data_len,) = struct.unpack("<Q", handle.read(8) or bytes(8))
            yield number, start - 9, size, crc, compression, handle.read(data_len)
            number += 1
        handle.seek(start + length)


def _chunk_crc(data: bytes, compression: str, size: int) -> int | None:
    """CRC-32 of a chunk's uncompressed records (``None`` if it cannot be decompressed)."""
    decompress = _MCAP_DECOMPRESSORS.get(compression)
    if decompress is None:
        return None
    try:
        raw = decompress(data, size)
    except Exception:  # corrupt compressed data: zstd/lz4 raise their own types
        return None
    return zlib.crc32(raw) if len(raw) == size else None


def _mcap_files(display: Path) -> list[Path]:
    with contextlib.suppress(DatasetError):
        reader_path, kind = resolve_bag_path(display)
        if kind == "ros2":
            return [reader_path] if reader_path.suffix == ".mcap" else sorted(reader_path.glob("*.mcap"))
    return []


def _bad_mcap_chunk(display: Path) -> str | None:
    """A message naming the first MCAP chunk of ``display`` whose CRC does not match, else None."""
    for path in _mcap_files(display):
        try:
            with open(path, "rb") as handle:
                for number, offset, size, crc, compression, data in _mcap_chunks(handle):
                    if not crc:
                        continue
                    got = _chunk_crc(data, compression, size)
                    if got != crc:
                        computed = "cannot be decompressed" if got is None else f"computed 0x{got:08x}"
                        return (f"{path}: MCAP chunk {number} (record at byte {offset}, "
                                f"{compression or 'uncompressed'}, {size} bytes) fails its CRC check (stored "
                                f"0x{crc:08x}, {computed}); the file is corrupt -- copy or record it again")
        except OSError:
            continue
    return None


def _fill_mcap_crcs(path: Path) -> None:
    """Write the uncompressed_crc of every chunk of a freshly written MCAP file (rosbags leaves 0)."""
    with open(path, "r+b") as handle:
        patches = [(offset, _chunk_crc(data, compression, size))
                   for _, offset, size, crc, compression, data in _mcap_chunks(handle) if not crc]
        for offset, crc in patches:
            if crc:
                handle.seek(offset + _MCAP_CRC_AT)
                handle.write(struct.pack("<I", crc))


def _topic_table(reader) -> dict[str, tuple[str, int]]:
    """``{topic: (msgtype, message count)}`` from the bag's index (no message is read)."""
    out: dict[str, tuple[str, int]] = {}
    for conn in reader.connections:
        msgtype, count = out.get(conn.topic, (conn.msgtype, 0))
        out[conn.topic] = (msgtype, count + int(max(conn.msgcount, 0)))
    return out


def _list_topics(topics: dict[str, tuple[str, int]]) -> str:
    return ", ".join(f"{name} ({typ}, {count} msgs)" for name, (typ, count) in sorted(topics.items())) or "none"


def _header_stamp_from_raw(raw: bytes, ros1: bool) -> float:
    """Header stamp (s) read from the first bytes of a serialized header-first message.

    CDR (ROS2): 4-byte encapsulation header, then ``int32 sec, uint32 nanosec``.
    ROS1: ``uint32 seq, uint32 secs, uint32 nsecs`` (little-endian).
    """
    if ros1:
        _, sec, nsec = struct.unpack_from("<III", raw, 0)
    else:
        order = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    return sec + nsec * 1e-9


# =========================================================================== pairing
def pair_poses(cloud_stamps, pose_stamps, poses, pairing: str = "latest", max_bracket: float | None = None):
    """Pair cloud stamps with poses.

    Args:
        cloud_stamps: (M,) seconds.
        pose_stamps: (K,) seconds, sorted non-decreasing.
        poses: (K, 4, 4) ``world_T_sensor``.
        pairing: ``"latest"`` (latest pose at or before the cloud) or ``"interpolate"``
            (between the bracketing poses).
        max_bracket: with ``"interpolate"``, a cloud whose two bracketing poses lie farther
            apart than this (s) stays unpaired: a gap in the pose stream is not bridged by a
            straight line (a pose stamped exactly at the cloud pairs always). ``None``: no limit.

    Returns:
        ``(paired, out_poses, offsets)``: (M,) bool, (M, 4, 4) poses (NaN where unpaired),
        (M,) seconds (NaN where unpaired). For ``"latest"`` the offset is cloud stamp minus
        pose stamp (>= 0); for ``"interpolate"`` it is the distance to the nearer of the two
        bracketing poses.
    """
    if pairing not in PAIRING_MODES:
        raise DatasetError(f"pairing must be one of {PAIRING_MODES}, got {pairing!r}")
    cs = np.asarray(cloud_stamps, dtype=np.float64).reshape(-1)
    ps = np.asarray(pose_stamps, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    m = len(cs)
    out = np.full((m, 4, 4), np.nan)
    offsets = np.full(m, np.nan)
    if len(ps) == 0 or m == 0:
        return np.zeros(m, dtype=bool), out, offsets
    if pairing == "latest":
        idx = np.searchsorted(ps, cs, side="right") - 1
        paired = idx >= 0
        out[paired] = poses[idx[paired]]
        offsets[paired] = cs[paired] - ps[idx[paired]]
        return paired, out, offsets
    paired = (cs >= ps[0]) & (cs <= ps[-1])
    if max_bracket is not None:
        if not (isinstance(max_bracket, numbers.Real) and float(max_bracket) >= 0):   # NaN fails too
            raise DatasetError(f"max_bracket must be a time >= 0 (s) or None, got {max_bracket!r}")
        after = np.clip(np.searchsorted(ps, cs, side="left"), 0, len(ps) - 1)
        before = np.clip(np.searchsorted(ps, cs, side="right") - 1, 0, len(ps) - 1)
        paired &= ps[after] - ps[before] <= float(max_bracket)   # 0 for a pose stamped at the cloud
    if paired.any():
        traj = Trajectory(ps, poses)
        out[paired] = traj.interpolate(cs[paired]).poses
        hi = np.clip(np.searchsorted(ps, cs[paired], side="left"), 0, len(ps) - 1)
        lo = np.clip(np.searchsorted(ps, cs[paired], side="right") - 1, 0, len(ps) - 1)
        offsets[paired] = np.minimum(np.abs(cs[paired] - ps[lo]), np.abs(ps[hi] - cs[paired]))
    return paired, out, offsets


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def pairing_cost(truth: Trajectory, pose_rate_hz: float, pairing: str = "latest", phase: float = 0.5) -> dict:
    """What a pairing rule would cost if ``truth``'s poses had come from a separate pose stream.

    The stream is ``truth`` interpolated at ``pose_rate_hz`` (Hz), its first sample ``phase``
    (fraction of a period) after the first cloud stamp minus one period, as a motion-capture or
    odometry topic on its own clock; every stamp of ``truth`` is then a cloud paired by
    :func:`pair_poses`. Returns the offsets (``offset_mean_s``, ``offset_max_s``, s) and how
    far each paired pose lies from the true one (``position_mean_m``, ``position_max_m`` m,
    ``angle_max_deg`` deg): what the rule adds to every later error before any method runs.
    Between its stamps the truth is itself interpolated, so for ``"interpolate"`` this is a
    lower bound (the path's true curvature between frames is unknown).
    """
    if not (_is_real(pose_rate_hz) and math.isfinite(pose_rate_hz) and pose_rate_hz > 0):
        raise DatasetError(f"pose_rate_hz must be a positive number of poses per second, got {pose_rate_hz!r}")
    if not (_is_real(phase) and math.isfinite(phase)):
        raise DatasetError(f"phase must be a finite fraction of a pose period, got {phase!r}")
    if len(truth) < 2:
        raise DatasetError(f"pairing_cost needs a ground truth of at least 2 poses, got {len(truth)}")
    period = 1.0 / float(pose_rate_hz)
    start = truth.stamps[0] - period + (float(phase) % 1.0) * period
    stream = np.arange(start, truth.stamps[-1] + period, period)
    stream = stream[(stream >= truth.stamps[0]) & (stream <= truth.stamps[-1])]
    samples = truth.interpolate(stream)
    paired, poses, offsets = pair_poses(truth.stamps, samples.stamps, samples.poses, pairing)
    if not paired.any():
        raise DatasetError(f"pairing_cost: no cloud paired at {pose_rate_hz:g} Hz ({len(stream)} pose samples over "
                           f"{truth.stamps[-1] - truth.stamps[0]:.3f} s)")
    gap = se3.inverse(truth.poses[paired]) @ poses[paired]
    position = np.linalg.norm(gap[:, :3, 3], axis=1)
    return {"pairing": pairing, "pose_rate_hz": float(pose_rate_hz), "paired": int(paired.sum()),
            "offset_mean_s": float(np.mean(offsets[paired])), "offset_max_s": float(np.max(offsets[paired])),
            "position_mean_m": float(position.mean()), "position_max_m": float(position.max()),
            "angle_max_deg": float(se3.rotation_angle_deg(gap[:, :3, :3]).max())}


# =========================================================================== pose sources
def _pose_from_msg(msg, msgtype: str) -> np.ndarray:
    """4x4 ``world_T_sensor`` from an Odometry / PoseStamped / PoseWithCovarianceStamped /
    TransformStamped message."""
    if msgtype == "geometry_msgs/msg/TransformStamped":
        t, q = msg.transform.translation, msg.transform.rotation
    else:
        pose = msg.pose.pose if msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped") else msg.pose
        t, q = pose.position, pose.orientation
    return _pose_matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))


def _pose_matrix(translation, quat_xyzw) -> np.ndarray:
    pose = np.eye(4)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-12:
        pose[:3, :3] = np.nan
    else:
        pose[:3, :3] = se3.quat_to_matrix(q)
    pose[:3, 3] = translation
    return pose


def _strip(frame: str) -> str:
    return str(frame).lstrip("/")


def _counted_topics(names, topics) -> str:
    """``/a (120 messages), /b (0 messages)``: topics with their message counts."""
    return ", ".join(f"{t} ({topics[t][1]} message{'s' if topics[t][1] != 1 else ''})" for t in names)


def _deserialize(reader, raw, conn, display, message_index: int):
    """``reader.deserialize`` of one pose or TF message, a :class:`DatasetError` naming the bag,
    the topic and the message when its bytes do not decode (as a cloud's do)."""
    try:
        return reader.deserialize(raw, conn.msgtype)
    except Exception as exc:   # rosbags raises its own types, struct and index errors alike
        raise DatasetError(f"{display}: topic {conn.topic} message {message_index} ({conn.msgtype}) cannot be "
                           f"deserialized ({type(exc).__name__}: {exc}); the bag may be corrupt or hold another "
                           "message definition. Skip its poses with --pose-topic none (Python: pose_topic=False), "
                           "or repair the bag") from None


def _tf_trajectory(reader, world: str, sensor: str, display: Path) -> tuple[Trajectory | None, np.ndarray | None]:
    """``world_T_sensor`` from the TF tree: ``(trajectory, None)`` if the chain has moving
    edges, ``(None, constant_pose)`` if every edge is static.

    Each frame has one parent (first one seen). The chain goes from both frames up to their
    lowest common ancestor ``root``: ``world_T_sensor = inv(root_T_world) @ root_T_sensor``.
    Moving edges are sampled at the union of their stamps, each edge taking its latest
    transform at or before that stamp (exact when a single edge moves, the usual case).
    """
    world, sensor = _strip(world), _strip(sensor)
    tf_conns = [c for c in reader.connections if c.msgtype == TF_TYPE]
    if not tf_conns:
        raise DatasetError(f"{display}: TF frames {world!r} -> {sensor!r} asked for (--tf-frames / tf_frames=) "
                           f"but the bag has no {TF_TYPE} topic (/tf, /tf_static); topics: "
                           f"{_list_topics(_topic_table(reader))}; use a pose topic instead (--pose-topic TOPIC; "
                           "Python: pose_topic=...)")
    parent: dict[str, str] = {}
    static: dict[str, np.ndarray] = {}
    dynamic: dict[str, tuple[list[float], list[np.ndarray]]] = {}
    seen: dict[str, int] = {}
    for conn, _, raw in _iter_messages(reader, tf_conns, display):
        is_static = "static" in conn.topic
        seen[conn.topic] = seen.get(conn.topic, -1) + 1
        msg = _deserialize(reader, raw, conn, display, seen[conn.topic])
        for tr in msg.transforms:
            child, par = _strip(tr.child_frame_id), _strip(tr.header.frame_id)
            if parent.setdefault(child, par) != par:
                continue
            t, q = tr.transform.translation, tr.transform.rotation
            mat = _pose_matrix((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
            if is_static:
                static[child] = mat
            else:
                stamps, mats = dynamic.setdefault(child, ([], []))
                stamps.append(stamp_from_header(tr.header))
                mats.append(mat)

    def ancestors(frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in parent and parent[chain[-1]] not in seen:
            chain.append(parent[chain[-1]])
            seen.add(chain[-1])
        return chain

    known = sorted(set(parent) | set(parent.values()))
    for frame in (world, sensor):
        if frame not in known:
            raise DatasetError(f"{display}: TF frame {frame!r} not found; frames in /tf and /tf_static: "
                               f"{', '.join(known) or 'none'}")
    up_sensor, up_world = ancestors(sensor), ancestors(world)
    common = next((f for f in up_sensor if f in set(up_world)), None)
    if common is None:
        raise DatasetError(f"{display}: TF frames {world!r} and {sensor!r} are not connected in the TF tree "
                           f"(frames: {', '.join(known)})")
    if common == sensor and sensor != world:   # the "sensor" is an ancestor of the "world": swapped, usually
        warnings.warn(f"{display}: --tf-frames {world} {sensor}, but in the TF tree {sensor!r} is a parent of "
                      f"{world!r} ({' -> '.join(reversed(up_world))}): WORLD comes first (the fixed parent frame, e.g. "
                      f"map), then SENSOR (the camera's); did you mean --tf-frames {sensor} {world}? (Python: "
                      f"tf_frames=({sensor!r}, {world!r}))", DatasetWarning, stacklevel=4)
    edges_sensor = up_sensor[: up_sensor.index(common)]  # children whose edge lies on the path
    edges_world = up_world[: up_world.index(common)]
    moving = [c for c in edges_sensor + edges_world if c in dynamic and c not in static]
    samples = {}
    for child in moving:
        stamps, mats = dynamic[child]
        order = np.argsort(stamps, kind="stable")
        samples[child] = (np.asarray(stamps)[order], np.asarray(mats)[order])
    if moving:
        times = np.unique(np.concatenate([samples[c][0] for c in moving]))
        times = times[times >= max(samples[c][0][0] for c in moving)]
    else:
        times = np.zeros(1)

    def edge_at(child: str) -> np.ndarray:
        if child in samples:
            st, mats = samples[child]
            return mats[np.searchsorted(st, times, side="right") - 1]
        if child in static:
            return np.broadcast_to(static[child], (len(times), 4, 4))
        st, mats = dynamic[child]  # pragma: no cover - moving covers it
        return np.broadcast_to(mats[-1], (len(times), 4, 4))

    def root_T(edges: list[str]) -> np.ndarray:
        out = np.broadcast_to(np.eye(4), (len(times), 4, 4)).copy()
        for child in reversed(edges):  # root_T_a @ a_T_b @ ... @ y_T_frame
            out = out @ edge_at(child)
        return out

    world_T_sensor = se3.inverse(root_T(edges_world)) @ root_T(edges_sensor)
    if not moving:
        return None, world_T_sensor[0]
    return Trajectory(times, world_T_sensor), None


# =========================================================================== dataset
def _dataset_name(reader_path: Path) -> str:
    """A bag's name in tables and run folders: its folder's (ROS2) or file's stem (ROS1), or
    the parent folder's when the bag folder has the generic name ``bag`` (as ``voxslam
    simulate --out data/sim_seed1/bag`` writes it: ``sim_seed1``)."""
    if not reader_path.is_dir():
        return reader_path.stem
    if reader_path.name.lower() == "bag" and reader_path.resolve().parent.name:
        return reader_path.resolve().parent.name
    return reader_path.name


class BagDataset(Dataset):
    """Frames from a rosbag: one PointCloud2 topic paired with ground-truth poses.

    Args:
        path: ROS1 ``.bag`` file, ROS2 bag folder (``metadata.yaml`` with ``.db3`` or
            ``.mcap`` storage), or a ``.db3``/``.mcap`` file.
        cloud_topic: PointCloud2 topic; automatic when the bag has exactly one.
        pose_topic: pose topic (Odometry, PoseStamped, PoseWithCovarianceStamped, or
            TransformStamped); automatic when exactly one of the first three exists.
            ``False`` (or ``"none"``; CLI ``--pose-topic none``) disables poses.
        tf_frames: ``(world_frame, sensor_frame)`` to take ``world_T_sensor`` from the TF
            tree (/tf and /tf_static) instead of a pose topic (CLI ``--tf-frames WORLD SENSOR``).
        pairing: ``"latest"`` (thesis rule) or ``"interpolate"`` (CLI ``--pairing``).
        stride: keep every ``stride``-th cloud.
        limit: at most this many frames (after the stride).
        on_empty: ``"keep"`` (default) yields a cloud without finite points as a frame with
            zero points (recorded in :attr:`empty_frames`, one
            :class:`~voxslam.core.errors.EmptyFramesWarning` per pass); ``"error"`` raises
            :class:`DatasetError` on it (CLI ``--on-empty``; see :mod:`voxslam.data.checks`).

    Input checks (a :class:`~voxslam.core.errors.DatasetWarning` each, once, when the poses
    and cloud headers are first read): all cloud header stamps equal (e.g. never set), all
    pose stamps equal, and a pose source that pairs with no cloud (another clock). MCAP
    chunks carrying a CRC are verified while they are read (see :func:`_bad_mcap_chunk`).

    Frames carry ``meta = {"offset_s": pose offset in s (NaN if unpaired), "message_index":
    position in the cloud topic, "frame_id": header frame}`` (plus ``"intensity"`` when
    the cloud has that field).
    """

    def __init__(self, path, cloud_topic: str | None = None, pose_topic: str | bool | None = None,
                 tf_frames: tuple[str, str] | None = None, pairing: str = "latest", stride: int = 1,
                 limit: int | None = None, on_empty: str = ON_EMPTY[0]) -> None:
        self.path = Path(path)
        self._reader_path, self.kind = resolve_bag_path(self.path)
        if pairing not in PAIRING_MODES:
            raise DatasetError(f"pairing must be one of {PAIRING_MODES}, got {pairing!r} "
                               "(CLI: --pairing latest|interpolate)")
        if int(stride) < 1:
            raise DatasetError(f"stride must be >= 1, got {stride}")
        if limit is not None and int(limit) < 0:
            raise DatasetError(f"limit must be >= 0 or None, got {limit}")
        check_on_empty(on_empty, self.path)
        if tf_frames is not None and (isinstance(tf_frames, str) or len(tf_frames) != 2
                                      or not all(isinstance(f, str) for f in tf_frames)):
            raise DatasetError(f"tf_frames must be two frame names, world then sensor (CLI: --tf-frames WORLD "
                               f"SENSOR; Python: tf_frames=('map', 'camera')), got {tf_frames!r}")
        if isinstance(pose_topic, str) and pose_topic.lower() == "none":
            pose_topic = False
        self.pairing, self.stride = pairing, int(stride)
        self.limit = None if limit is None else int(limit)
        self.on_empty = on_empty
        #: frame index -> what it was, for every empty frame read so far (``on_empty="keep"``)
        self.empty_frames: dict[int, str] = {}
        self._checked = False
        self.tf_frames = tuple(tf_frames) if tf_frames else None
        self.storage = _storage_format(self._reader_path, self.kind)
        self.name = _dataset_name(self._reader_path)

        with _open_reader(self._reader_path, self.path) as reader:
            topics = _topic_table(reader)
        self.topics = topics
        self.cloud_topic = self._choose_cloud_topic(topics, cloud_topic)
        self.pose_topic = self._choose_pose_topic(topics, pose_topic)
        self._cloud_total = topics[self.cloud_topic][1]
        if self.pose_topic is not None and topics[self.pose_topic][1] == 0:
            warnings.warn(f"{self.path}: the pose topic {self.pose_topic} has no messages: the frames have no ground "
                          "truth (take poses from TF with --tf-frames WORLD SENSOR, or say --pose-topic none)",
                          DatasetWarning, stacklevel=2)
        self._poses_loaded = False
        self._pose_traj: Trajectory | None = None
        self._constant_pose: np.ndarray | None = None
        self._index: tuple[np.ndarray, np.ndarray] | None = None  # (log_time_ns, header stamp)
        self._reader_stack: contextlib.ExitStack | None = None
        self._reader = None

    # ------------------------------------------------------------ topic choice
    def _choose_cloud_topic(self, topics, requested) -> str:
        clouds = sorted(t for t, (typ, _) in topics.items() if typ == CLOUD_TYPE)
        if requested is not None:
            if requested not in topics:
                raise DatasetError(f"{self.path}: no topic {requested!r}; available topics: {_list_topics(topics)}")
            if topics[requested][0] != CLOUD_TYPE:
                raise DatasetError(f"{self.path}: topic {requested!r} has type {topics[requested][0]}, expected "
                                   f"{CLOUD_TYPE}; PointCloud2 topics: {', '.join(clouds) or 'none'}")
            return requested
        if not clouds:
            raise DatasetError(f"{self.path}: no {CLOUD_TYPE} topic in the bag; topics: {_list_topics(topics)}")
        if len(clouds) == 1:
            return clouds[0]
        full = [t for t in clouds if topics[t][1] > 0]   # a topic without messages holds no frames
        if len(full) == 1:
            return full[0]
        best = max(clouds, key=lambda t: topics[t][1])
        raise DatasetError(f"{self.path}: several PointCloud2 topics ({_counted_topics(clouds, topics)}); choose one "
                           f"with --cloud-topic TOPIC (Python: cloud_topic={best!r})")

    def _choose_pose_topic(self, topics, requested) -> str | None:
        if self.tf_frames is not None:
            if requested:
                raise DatasetError("give either a pose topic (--pose-topic; Python: pose_topic=) or TF frames "
                                   "(--tf-frames; Python: tf_frames=), not both")
            return None
        if requested is False or requested == "":
            return None
        allowed = POSE_TYPES + EXTRA_POSE_TYPES
        if requested is not None:
            if requested not in topics:
                raise DatasetError(f"{self.path}: no topic {requested!r}; available topics: {_list_topics(topics)}")
            if topics[requested][0] not in allowed:
                raise DatasetError(f"{self.path}: topic {requested!r} has type {topics[requested][0]}; a pose topic "
                                   f"must be one of {', '.join(allowed)}; or take poses from TF with --tf-frames "
                                   "WORLD SENSOR (Python: tf_frames=('map', 'camera')), or none with --pose-topic "
                                   "none (Python: pose_topic=False)")
            return requested
        candidates = sorted(t for t, (typ, _) in topics.items() if typ in POSE_TYPES)
        if len(candidates) <= 1:
            return candidates[0] if candidates else None
        full = [t for t in candidates if topics[t][1] > 0]   # a topic without messages holds no poses
        if len(full) == 1:
            return full[0]
        best = max(candidates, key=lambda t: topics[t][1])
        raise DatasetError(f"{self.path}: several pose topics ({_counted_topics(candidates, topics)}); choose one "
                           f"with --pose-topic TOPIC, or --pose-topic none for no ground truth (Python: "
                           f"pose_topic={best!r} or pose_topic=False)")

    # ------------------------------------------------------------ poses
    def _load_poses(self) -> None:
        if not self._poses_loaded:
            self._scan(index=self._index is None)

    def _scan(self, index: bool) -> None:
        """One pass over the bag reading the poses (if not yet loaded) and, with ``index``,
        the log time and header stamp of every cloud (headers only, no cloud decoding).

        Clouds and poses share storage chunks, so reading both in one pass halves the
        decompression work of reading them separately.
        """
        ros1 = self.kind == "ros1"
        want_poses = not self._poses_loaded
        with _open_reader(self._reader_path, self.path) as reader:
            if want_poses and self.tf_frames is not None:
                self._pose_traj, self._constant_pose = _tf_trajectory(reader, *self.tf_frames, self.path)
            topics = set()
            if want_poses and self.pose_topic is not None:
                topics.add(self.pose_topic)
            if index:
                topics.add(self.cloud_topic)
            conns = [c for c in reader.connections if c.topic in topics]
            stamps, poses, log_times, cloud_stamps = [], [], [], []
            if conns:
                for conn, log_time, raw in _iter_messages(reader, conns, self.path):
                    if conn.topic == self.cloud_topic:
                        log_times.append(log_time)
                        cloud_stamps.append(_header_stamp_from_raw(raw, ros1))
                    else:
                        msg = _deserialize(reader, raw, conn, self.path, len(stamps))
                        stamps.append(stamp_from_header(msg.header))
                        poses.append(_pose_from_msg(msg, conn.msgtype))
        if stamps:
            stamps_arr, poses_arr = np.asarray(stamps), np.asarray(poses)
            good = np.isfinite(poses_arr).all(axis=(1, 2))
            order = np.argsort(stamps_arr[good], kind="stable")
            self._pose_traj = Trajectory(stamps_arr[good][order], poses_arr[good][order])
        self._poses_loaded = True
        if index:
            self._index = (np.asarray(log_times, dtype=np.int64), np.asarray(cloud_stamps, dtype=np.float64))
        if self._index is not None and not self._checked:
            self._checked = True
            self._check_stamps()

    def _check_stamps(self) -> None:
        """Warn (:class:`DatasetWarning`, once) about input that gives meaningless results:
        identical cloud or pose stamps, and a pose source on another clock than the clouds."""
        cloud_stamps = self._index[1]
        n = len(cloud_stamps)
        if n > 1 and np.all(cloud_stamps == cloud_stamps[0]):
            unset = " -- header stamps never set" if cloud_stamps[0] == 0 else ""
            warnings.warn(
                f"{self.path}: all {n} clouds on {self.cloud_topic} have the same header stamp "
                f"({cloud_stamps[0]:.6f} s{unset}). voxslam keeps these stamps, so pairing clouds with poses by time "
                "is meaningless (every cloud gets the same pose, or none), and the run's trajectory has identical "
                "stamps, so evaluating it by timestamp (voxslam evaluate, evo) is meaningless; the metrics of "
                "voxslam run pair frames by index. Fix the stamps in the recording",
                DatasetWarning, stacklevel=4)
        traj = self._pose_traj
        if traj is None or self._constant_pose is not None or not len(traj) or not n:
            return
        if len(traj) > 1 and np.all(traj.stamps == traj.stamps[0]):
            warnings.warn(
                f"{self.path}: all {len(traj)} poses ({self.pose_source}) have the same header stamp "
                f"({traj.stamps[0]:.6f} s): pairing them with clouds by time is meaningless (every cloud gets the "
                "last pose, or none); fix the stamps in the recording or choose another pose source "
                "(--pose-topic TOPIC / --tf-frames WORLD SENSOR; Python: pose_topic=, tf_frames=)",
                DatasetWarning, stacklevel=4)
        first, last = cloud_stamps.min(), cloud_stamps.max()
        if last < traj.stamps[0] or first > traj.stamps[-1]:  # no overlap in time: another clock
            paired, _, _ = self._pair(cloud_stamps)
            if paired.any():  # "latest" pairing after the last pose
                what = (f"with {self.pairing} pairing every cloud gets the last pose, so the ground truth is one "
                        "stale pose and every metric is meaningless")
            else:
                what = "so no cloud pairs with a pose, no frame has ground truth and every metric will be blank"
            warnings.warn(
                f"{self.path}: the clouds and the poses do not overlap in time: clouds on {self.cloud_topic} span "
                f"{first:.3f} .. {last:.3f} s but the poses ({self.pose_source}) span {traj.stamps[0]:.3f} .. "
                f"{traj.stamps[-1]:.3f} s -- the poses are on another clock, {what}. Choose the right pose source "
                "(--pose-topic TOPIC or --tf-frames WORLD SENSOR; Python: pose_topic=, tf_frames=) or run without "
                "ground truth (--pose-topic none; Python: pose_topic=False)",
                DatasetWarning, stacklevel=4)
        elif self.pairing == "latest":
            self._check_stale_poses(cloud_stamps, traj)
        else:
            self._check_bridged_gaps(cloud_stamps, traj)

    def _check_bridged_gaps(self, cloud_stamps: np.ndarray, traj: Trajectory) -> None:
        """Warn when ``interpolate`` pairing leaves clouds inside the pose stream's time span
        unpaired because they fall in a gap wider than :meth:`_gap_limit`."""
        paired, _, _ = self._pair(cloud_stamps)
        inside = (cloud_stamps >= traj.stamps[0]) & (cloud_stamps <= traj.stamps[-1])
        gapped = inside & ~paired
        if gapped.any():
            warnings.warn(
                f"{self.path}: {int(gapped.sum())} of {len(cloud_stamps)} clouds on {self.cloud_topic} fall in gaps of "
                f"the pose stream ({self.pose_source}) wider than {self._gap_limit(traj):.2g} s: interpolation does not "
                "bridge them, so these frames have no ground truth and the metrics leave them out",
                DatasetWarning, stacklevel=5)

    def _check_stale_poses(self, cloud_stamps: np.ndarray, traj: Trajectory) -> None:
        """Warn when ``latest`` pairing holds a pose for clouds long after it (a pose stream that
        stops early or has gaps: their ground truth is one held pose, not a measurement). Stale:
        older than :data:`STALE_POSE_PERIODS` pose periods and :data:`STALE_POSE_MIN_S`."""
        paired, _, offsets = self._pair(cloud_stamps)
        period, limit = traj.median_period(), self._gap_limit(traj)
        stale = paired & (offsets > limit)
        if not stale.any():
            return
        stream = (f"the poses come every {1e3 * period:.0f} ms and end at {traj.stamps[-1]:.3f} s or leave gaps"
                  if period > 0 else f"the only pose is at {traj.stamps[-1]:.3f} s")
        warnings.warn(
            f"{self.path}: {int(stale.sum())} of {len(cloud_stamps)} clouds on {self.cloud_topic} are paired with a "
            f"pose more than {limit:.2g} s older (up to {offsets[stale].max():.2f} s): {stream} "
            f"({self.pose_source}). Their ground truth is a held pose, not a "
            "measurement, and the metrics count them: use --pairing interpolate (Python: pairing='interpolate'; "
            f"it bridges no gap wider than {limit:.2g} s, so the clouds in one, and after the last pose, have no "
            "ground truth) or check the recording",
            DatasetWarning, stacklevel=5)

    @property
    def has_poses(self) -> bool:
        """Whether a pose source (topic or TF chain) exists."""
        return self.pose_topic is not None or self.tf_frames is not None

    def pose_trajectory(self) -> Trajectory | None:
        """All poses of the pose source, sorted by header stamp (``None`` without a source)."""
        self._load_poses()
        if self._constant_pose is not None:
            return Trajectory(np.zeros(1), self._constant_pose[None])
        return self._pose_traj

    def _pair(self, stamps: np.ndarray):
        self._load_poses()
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if self._constant_pose is not None:
            return (np.ones(len(stamps), bool), np.broadcast_to(self._constant_pose, (len(stamps), 4, 4)),
                    np.zeros(len(stamps)))
        if self._pose_traj is None:
            return np.zeros(len(stamps), bool), np.full((len(stamps), 4, 4), np.nan), np.full(len(stamps), np.nan)
        return pair_poses(stamps, self._pose_traj.stamps, self._pose_traj.poses, self.pairing,
                          max_bracket=self._gap_limit(self._pose_traj))

    @staticmethod
    def _gap_limit(traj: Trajectory) -> float:
        """A pose older than this (s) is stale under ``latest`` pairing, and ``interpolate``
        bridges no gap between two poses wider than this: :data:`STALE_POSE_PERIODS` of the
        stream's median period, at least :data:`STALE_POSE_MIN_S`."""
        return max(STALE_POSE_PERIODS * traj.median_period(), STALE_POSE_MIN_S)

    # ------------------------------------------------------------ selection
    def _selected(self) -> range:
        sel = range(0, self._cloud_total, self.stride)
        return sel if self.limit is None else sel[: self.limit]

    def __len__(self) -> int:
        return len(self._selected())

    def _cloud_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(log time ns, header stamp s) of every cloud message, read once (headers only)."""
        if self._index is None:
            self._scan(index=True)
        return self._index

    def frame_stamps(self) -> np.ndarray:
        """(len,) header stamps in seconds of the selected clouds (no cloud decoding)."""
        return self._cloud_index()[1][np.asarray(self._selected(), dtype=np.int64)]

    # ------------------------------------------------------------ frames
    def _make_frame(self, reader, conn, raw, index: int, message_index: int) -> Frame:
        try:
            msg = reader.deserialize(raw, conn.msgtype)
            cloud = decode_pointcloud2(msg)
        except PointCloud2Error as exc:
            raise PointCloud2Error(f"{self.path}: topic {self.cloud_topic} message {message_index}: {exc}") from None
        except Exception as exc:
            raise DatasetError(f"{self.path}: topic {self.cloud_topic} message {message_index} cannot be "
                               f"deserialized ({type(exc).__name__}: {exc}); the bag may be corrupt") from None
        if len(cloud) == 0:
            label = f"topic {self.cloud_topic} message {message_index}, stamp {cloud.stamp:.6f} s"
            if self.on_empty == "error":
                shape = cloud.image_shape or (1, len(cloud.points))
                raise refuse_empty(self.path, index, label, f"{shape[0]} x {shape[1]} cloud, all NaN/inf or empty")
            self.empty_frames[index] = label
        paired, poses, offsets = self._pair(np.array([cloud.stamp]))
        meta = {"offset_s": float(offsets[0]), "message_index": message_index, "frame_id": cloud.frame_id}
        if cloud.intensity is not None:
            meta["intensity"] = cloud.intensity
        return Frame(index=index, stamp=cloud.stamp, points=cloud.points, colors=cloud.colors,
                     gt_pose=np.array(poses[0]) if paired[0] else None, pixels=cloud.pixels,
                     image_shape=cloud.image_shape, meta=meta)

    def __iter__(self) -> Iterator[Frame]:
        selected = self._selected()
        if not selected:
            return
        wanted = set(selected)
        last = selected[-1]
        self._load_poses()
        empties: dict[int, str] = {}
        read = 0
        try:
            with _open_reader(self._reader_path, self.path) as reader:
                conns = [c for c in reader.connections if c.topic == self.cloud_topic]
                for message_index, (conn, _, raw) in enumerate(_iter_messages(reader, conns, self.path)):
                    if message_index in wanted:
                        frame = self._make_frame(reader, conn, raw, read, message_index)
                        if not len(frame):
                            empties[read] = self.empty_frames[read]
                        read += 1
                        yield frame
                    if message_index >= last:
                        break
        finally:  # also when the consumer stops early: of the frames read so far
            warn_empty(self.path, empties, read, "cloud all NaN/inf or empty")

    def frame_at(self, index: int) -> Frame:
        """Frame at position ``index`` (``dataset[index]``), decoding only that message."""
        message_index = self._selected()[index]
        log_times, _ = self._cloud_index()
        t = int(log_times[message_index])
        ordinal = int(message_index - np.searchsorted(log_times, t, side="left"))
        reader = self._random_access_reader()
        conns = [c for c in reader.connections if c.topic == self.cloud_topic]
        for k, (conn, _, raw) in enumerate(_iter_messages(reader, conns, self.path, start=t, stop=t + 1)):
            if k == ordinal:
                frame = self._make_frame(reader, conn, raw, index, message_index)
                if not len(frame):
                    warn_empty(self.path, {index: self.empty_frames[index]}, len(self), "cloud all NaN/inf or empty")
                return frame
        raise DatasetError(f"{self.path}: cloud message {message_index} vanished while reading; the bag changed?")

    def _random_access_reader(self):
        """A reader kept open between random accesses (``dataset[i]``; opening costs ~50 ms)."""
        if self._reader_stack is None:
            stack = contextlib.ExitStack()
            self._reader = stack.enter_context(_open_reader(self._reader_path, self.path))
            self._reader_stack = stack
        return self._reader

    def close(self) -> None:
        """Close the reader kept open for random access (reopened on demand)."""
        stack, self._reader_stack, self._reader = self._reader_stack, None, None
        if stack is not None:
            stack.close()

    def __enter__(self) -> "BagDataset":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    def __getstate__(self) -> dict:  # picklable (e.g. for worker processes): drop the open reader
        state = self.__dict__.copy()
        state["_reader_stack"] = state["_reader"] = None
        return state

    # ------------------------------------------------------------ summaries
    def gt_trajectory(self, require_all: bool = True) -> Trajectory | None:
        """Ground-truth poses of the selected frames, from headers and poses only.

        ``None`` without a pose source, or (with ``require_all``) when any frame is
        unpaired; with ``require_all=False`` the paired frames only.
        """
        if not self.has_poses or len(self) == 0:
            return None
        stamps = self.frame_stamps()
        paired, poses, _ = self._pair(stamps)
        if require_all and not paired.all():
            return None
        if not paired.any():
            return None
        return Trajectory(stamps[paired], np.array(poses[paired]))

    def pairing_stats(self) -> dict:
        """How well clouds pair with poses over the selected frames.

        Keys: ``frames``, ``paired``, ``unpaired``, ``offset_mean_s``, ``offset_median_s``,
        ``offset_max_s`` (NaN when nothing is paired), ``pairing``, ``pose_source``,
        ``poses`` (number of pose samples).
        """
        stamps = self.frame_stamps() if len(self) else np.empty(0)
        paired, _, offsets = self._pair(stamps)
        good = offsets[paired]
        traj = self.pose_trajectory()
        return {
            "frames": int(len(stamps)),
            "paired": int(paired.sum()),
            "unpaired": int((~paired).sum()),
            "offset_mean_s": float(good.mean()) if len(good) else math.nan,
            "offset_median_s": float(np.median(good)) if len(good) else math.nan,
            "offset_max_s": float(good.max()) if len(good) else math.nan,
            "pairing": self.pairing,
            "pose_source": self.pose_source,
            "poses": 0 if traj is None else len(traj),
        }

    @property
    def pose_source(self) -> str:
        """Where poses come from, e.g. ``"topic /gt_odom"``, ``"tf map->camera"`` or ``"none"``."""
        if self.tf_frames is not None:
            return f"tf {self.tf_frames[0]}->{self.tf_frames[1]}"
        return f"topic {self.pose_topic}" if self.pose_topic else "none"

    def describe(self) -> str:
        """:func:`describe_bag`, and what this reader takes from it: the cloud topic, the pose
        source and how its clouds pair with poses (decodes the poses, no cloud)."""
        stats = self.pairing_stats()
        pairing = (f"{stats['paired']} of {stats['frames']} clouds paired ({self.pairing})"
                   + (f", pose offsets mean {1e3 * stats['offset_mean_s']:.1f} ms, max "
                      f"{1e3 * stats['offset_max_s']:.1f} ms" if stats["paired"] else ""))
        return (f"{describe_bag(self.path)}\nread as: {len(self)} frames from {self.cloud_topic}, poses: "
                f"{self.pose_source} ({stats['poses']} samples); {pairing}")

    def __repr__(self) -> str:
        return (f"<BagDataset {self.name!r} ({self.storage}): {len(self)} frames from {self.cloud_topic}, "
                f"poses: {self.pose_source}, pairing {self.pairing}>")


# =========================================================================== describe
def _fmt_time(ns: int) -> str:
    sec = ns * 1e-9
    try:
        iso = datetime.fromtimestamp(sec, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
    except (OverflowError, OSError, ValueError):
        iso = "?"
    return f"{sec:.3f} s ({iso} UTC)"


def _mcap_chunk_compression(reader2) -> str:
    """Chunk compression names of an open rosbags MCAP reader ('' if none or unknown)."""
    with contextlib.suppress(Exception):
        storage = reader2.storage
        subs = getattr(storage, "storages", None) or [storage]
        names = {c.compression for sub in subs for c in getattr(sub, "chunks", [])}
        names.discard("")
        return "/".join(sorted(names))
    return ""


def describe_bag(path: str | Path) -> str:
    """Text summary of a bag: storage format, duration, start/end, topics with types and counts."""
    display = Path(path)
    reader_path, kind = resolve_bag_path(display)
    storage = _storage_format(reader_path, kind)
    with _open_reader(reader_path, display) as reader:
        topics = _topic_table(reader)
        count = sum(c for _, c in topics.values())
        if count:
            start, end = reader.start_time, reader.end_time
            duration = max(0, end - start) * 1e-9
        compression = ""
        if kind == "ros2":
            sub = reader.readers[0]
            mode = getattr(sub, "compression_mode", None)
            fmt = getattr(sub, "compression_format", None)
            if mode:
                compression = f", {fmt} {mode} compression"
            elif storage == "mcap":
                comp = _mcap_chunk_compression(sub)
                if comp:
                    compression = f", {comp} chunk compression"
    lines = [f"bag: {display}", f"format: {'ROS1 bag' if kind == 'ros1' else 'ROS2 bag'} ({storage} storage{compression})"]
    if count:
        lines += [f"messages: {count}", f"duration: {duration:.3f} s",
                  f"start: {_fmt_time(start)}", f"end: {_fmt_time(end)}"]
    else:
        lines += ["messages: 0 (empty bag)"]
    width = max([len("topic")] + [len(t) for t in topics])
    twidth = max([len("type")] + [len(v[0]) for v in topics.values()])
    lines.append("")
    lines.append(f"{'topic':<{width}}  {'type':<{twidth}}  {'count':>7}  {'rate Hz':>8}")
    for name, (typ, n) in sorted(topics.items()):
        rate = f"{(n - 1) / duration:8.2f}" if count and duration > 0 and n > 1 else f"{'-':>8}"   # 0/1 message
        lines.append(f"{name:<{width}}  {typ:<{twidth}}  {n:>7d}  {rate}")
    return "\n".join(lines)


# =========================================================================== writing
_STORAGES = ("mcap", "sqlite3", "ros1")
_DEFAULT_COMPRESSION = {"mcap": "zstd", "sqlite3": "zstd", "ros1": "lz4"}
_ALLOWED_COMPRESSION = {"mcap": ("zstd", "none"), "sqlite3": ("zstd", "none"), "ros1": ("lz4", "bz2", "none")}


def _unpack_record(record, number: int):
    """``(stamp, points, colors, pose)`` from a tuple or an object with those attributes."""
    if hasattr(record, "points") and hasattr(record, "stamp"):
        return (record.stamp, record.points, getattr(record, "colors", None),
                getattr(record, "pose", getattr(record, "gt_pose", None)))
    try:
        items = tuple(record)
    except TypeError:
        raise DatasetError(f"record {number}: expected (stamp, points, colors, pose) or an object with "
                           f"stamp/points/colors/pose attributes, got {type(record).__name__}") from None
    if not 2 <= len(items) <= 4:
        raise DatasetError(f"record {number}: expected (stamp, points, colors, pose), got {len(items)} items")
    items = items + (None,) * (4 - len(items))
    return items


def _pose_message(types, pose: np.ndarray, stamp: float, world_frame: str, number: int, *, ros1: bool = False,
                  covariance: bool = True):
    """geometry_msgs/PoseWithCovarianceStamped (or PoseStamped with ``covariance=False``)
    for a 4x4 ``world_T_sensor``; ``number`` names the record in errors (and is the ROS1 seq)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise DatasetError(f"record {number}: pose must be a finite 4x4 world_T_sensor matrix, got shape "
                           f"{pose.shape}{'' if pose.shape != (4, 4) else ' with non-finite values'}")
    sec, nanosec = stamp_to_sec_nanosec(stamp)
    header_kwargs = {"stamp": types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), "frame_id": world_frame}
    if ros1:
        header_kwargs["seq"] = number
    header = types["std_msgs/msg/Header"](**header_kwargs)
    body = _pose_body(types, pose)
    if not covariance:
        return types["geometry_msgs/msg/PoseStamped"](header=header, pose=body)
    return types["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=header,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=body, covariance=np.zeros(36, dtype=np.float64)),
    )


def _pose_body(types, pose: np.ndarray):
    """geometry_msgs/Pose of a finite 4x4 pose."""
    q = se3.matrix_to_quat(se3.orthonormalize(pose[:3, :3]))
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _grid_message(types, grid, stamp: float, world_frame: str):
    """nav_msgs/OccupancyGrid of ``grid`` (see :func:`write_trajectory_bag`)."""
    sec, nanosec = stamp_to_sec_nanosec(stamp)
    time = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    data = np.ascontiguousarray(grid.data, dtype=np.int8)
    info = types["nav_msgs/msg/MapMetaData"](map_load_time=time, resolution=float(grid.resolution),
                                            width=int(data.shape[1]), height=int(data.shape[0]),
                                            origin=_pose_body(types, np.asarray(grid.origin, dtype=np.float64)))
    header = types["std_msgs/msg/Header"](stamp=time, frame_id=world_frame)
    return types[GRID_TYPE](header=header, info=info, data=data.reshape(-1))


def _install(tmp_item: Path, target: Path) -> None:
    """Move the finished ``tmp_item`` onto ``target``; an existing target is replaced only now."""
    if not target.exists() and not target.is_symlink():
        os.rename(tmp_item, target)
        return
    backup = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
    os.rename(target, backup)
    try:
        os.rename(tmp_item, target)
    except BaseException:
        os.rename(backup, target)
        raise
    if backup.is_dir() and not backup.is_symlink():
        shutil.rmtree(backup, ignore_errors=True)
    else:
        backup.unlink(missing_ok=True)


def write_sequence_bag(path, records: Iterable, *, storage: str = "mcap", cloud_topic: str = "/cloud_in",
                       pose_topic: str = "/gt_odom", frame_id: str = "camera_optical_frame",
                       world_frame: str = "map", compression: str | None = None) -> Path:
    """Stream a sequence of clouds (and poses) into a new bag, atomically.

    Args:
        path: output bag: a folder for ROS2 storages (``"mcap"``, ``"sqlite3"``), a file for
            ``"ros1"`` (``.bag`` is appended when missing). An existing bag at ``path`` is
            replaced only once the new one is complete.
        records: iterable (may be a generator) of ``(stamp, points, colors, pose)`` tuples
            or objects with those attributes: stamp in s; points (H, W, 3) organized or
            (N, 3), metres in the sensor frame, NaN = invalid pixel; colors same shape in
            [0, 1] or None; pose 4x4 ``world_T_sensor`` or None.
        storage: ``"mcap"`` (default), ``"sqlite3"`` or ``"ros1"``.
        cloud_topic: topic of the sensor_msgs/PointCloud2 clouds (header frame ``frame_id``).
        pose_topic: topic of the geometry_msgs/PoseWithCovarianceStamped poses (header
            frame ``world_frame``, same stamp as the cloud).
        compression: ``None`` = the storage's recommended compression (mcap: zstd chunk
            compression; sqlite3: zstd per-message compression; ros1: lz4 chunks),
            ``"none"`` = uncompressed, or an explicit ``"zstd"`` / ``"lz4"`` / ``"bz2"``.

    Returns:
        The path of the written bag. Message log times equal the header stamps.
    """
    if storage not in _STORAGES:
        raise DatasetError(f"storage must be one of {_STORAGES}, got {storage!r}")
    comp = _DEFAULT_COMPRESSION[storage] if compression is None else str(compression).lower()
    if comp not in _ALLOWED_COMPRESSION[storage]:
        raise DatasetError(f"compression {compression!r} is not available for {storage} storage; choose one of "
                           f"{_ALLOWED_COMPRESSION[storage]} or None")
    target = Path(path)
    if storage == "ros1" and target.suffix != ".bag":
        target = target.with_name(target.name + ".bag")
    if storage != "ros1" and target.suffix in (".db3", ".mcap", ".bag"):
        raise DatasetError(f"{target}: a ROS2 bag is a folder; give a folder path without the {target.suffix} suffix")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = target.parent / f".{target.name}.writing-{uuid.uuid4().hex[:8]}"
    tmp_dir.mkdir()
    tmp_item = tmp_dir / target.name
    try:
        if storage == "ros1":
            _write_ros1(tmp_item, records, cloud_topic, pose_topic, frame_id, world_frame, comp)
        else:
            _write_ros2(tmp_item, records, storage, cloud_topic, pose_topic, frame_id, world_frame, comp)
        _install(tmp_item, target)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return target


def _write_ros2(out: Path, records, storage, cloud_topic, pose_topic, frame_id, world_frame, comp) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = rosbag2.Writer(out, version=rosbag2.Writer.VERSION_LATEST, storage_plugin=plugin)
    if comp == "zstd":
        mode = CompressionMode.STORAGE if storage == "mcap" else CompressionMode.MESSAGE
        writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        _write_records(writer, store, store.serialize_cdr, records, cloud_topic, pose_topic, frame_id, world_frame,
                       ros1=False)
    if storage == "mcap":
        for mcap in sorted(out.glob("*.mcap")):
            _fill_mcap_crcs(mcap)


def _write_ros1(out: Path, records, cloud_topic, pose_topic, frame_id, world_frame, comp) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    writer = rosbag1.Writer(out)
    if comp != "none":
        fmt = rosbag1.Writer.CompressionFormat
        writer.set_compression(fmt.LZ4 if comp == "lz4" else fmt.BZ2)
    with writer:
        _write_records(writer, store, store.serialize_ros1, records, cloud_topic, pose_topic, frame_id, world_frame,
                       ros1=True)


def _write_records(writer, store, serialize, records, cloud_topic, pose_topic, frame_id, world_frame, *,
                   ros1: bool) -> None:
    """The message loop shared by the ROS1 and ROS2 writers: one PointCloud2 per record and,
    when it has one, its pose (PoseWithCovarianceStamped) at the same log time."""
    cloud_conn = writer.add_connection(cloud_topic, CLOUD_TYPE, typestore=store)
    pose_conn = None
    for number, record in enumerate(records):
        stamp, points, colors, pose = _unpack_record(record, number)
        log_time = _log_time_ns(stamp, number)
        if ros1 and log_time < 0:
            raise DatasetError(f"record {number}: ROS1 bags cannot store negative stamps ({stamp} s)")
        msg = encode_pointcloud2(points, colors, stamp=stamp, frame_id=frame_id, typestore=store)
        if ros1:
            msg.header.seq = number
        writer.write(cloud_conn, log_time, serialize(msg, CLOUD_TYPE))
        if pose is not None:
            if pose_conn is None:
                pose_conn = writer.add_connection(pose_topic, POSE_TYPES[2], typestore=store)
            pmsg = _pose_message(store.types, pose, stamp, world_frame, number, ros1=ros1)
            writer.write(pose_conn, log_time, serialize(pmsg, POSE_TYPES[2]))


def write_trajectory_bag(path: str | Path, stamps, poses, map_points: np.ndarray, *, world_frame: str = "map",
                         pose_topic: str = "/voxslam/pose", map_topic: str = "/voxslam/map", grid=None,
                         grid_topic: str = "/voxslam/grid") -> Path:
    """A ROS2 (mcap) bag of an estimated trajectory and its map, for RViz / ``ros2 bag play``.

    Args:
        path: the bag folder to create (must not exist).
        stamps: (N,) pose times (s).
        poses: (N, 4, 4) ``world_T_sensor`` in ``world_frame``, written as
            ``geometry_msgs/msg/PoseStamped`` on ``pose_topic``.
        map_points: (M, 3) map points in ``world_frame`` (m), one ``sensor_msgs/msg/PointCloud2``
            on ``map_topic`` at the last pose's time.
        grid: optional 2D occupancy grid, one ``nav_msgs/msg/OccupancyGrid`` on ``grid_topic``
            at the last pose's time: any object with ``data`` ((H, W) int8, -1 / 0 / 100,
            row 0 = the origin row), ``resolution`` (m) and ``origin`` ((4, 4) pose of cell
            (0, 0)'s outer corner in ``world_frame``), e.g. a
            :class:`voxslam.mapping.navgrid.OccupancyGrid2D` placed in that frame.
    """
    store = get_typestore(Stores.ROS2_HUMBLE)
    stamps = np.asarray(stamps, dtype=np.float64)
    with rosbag2.Writer(Path(path), version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        pose_conn = writer.add_connection(pose_topic, POSE_TYPES[1], typestore=store)
        map_conn = writer.add_connection(map_topic, CLOUD_TYPE, typestore=store)
        for number, (stamp, pose) in enumerate(zip(stamps, poses)):
            msg = _pose_message(store.types, pose, float(stamp), world_frame, number, covariance=False)
            writer.write(pose_conn, _log_time_ns(stamp, number), store.serialize_cdr(msg, POSE_TYPES[1]))
        end = float(stamps[-1])
        cloud = encode_pointcloud2(map_points, stamp=end, frame_id=world_frame, typestore=store)
        writer.write(map_conn, _log_time_ns(end, len(stamps)), store.serialize_cdr(cloud, CLOUD_TYPE))
        if grid is not None:
            grid_conn = writer.add_connection(grid_topic, GRID_TYPE, typestore=store)
            msg = _grid_message(store.types, grid, end, world_frame)
            writer.write(grid_conn, _log_time_ns(end, len(stamps)), store.serialize_cdr(msg, GRID_TYPE))
    for mcap in sorted(Path(path).glob("*.mcap")):
        _fill_mcap_crcs(mcap)
    return Path(path)


def _log_time_ns(stamp, number: int) -> int:
    try:
        sec, nanosec = stamp_to_sec_nanosec(float(stamp))
    except (TypeError, ValueError, PointCloud2Error):
        raise DatasetError(f"record {number}: stamp must be a finite number of seconds, got {stamp!r}") from None
    return sec * 1_000_000_000 + nanosec
