"""Frame sources: rosbags (ROS1/ROS2), RGB-D folders (7-Scenes, TUM) and the simulator.

Use :func:`open_dataset` for any path and :func:`default_dataset` for the built-in
simulated sequence (generated on first use and cached under ``data/``).
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path

from ..core.errors import DatasetError
from ..core.fileio import special_file_kind
from .bag import BagDataset, describe_bag
from .base import Dataset
from .rgbd import SevenScenesDataset, TumRgbdDataset
from .simulator import default_sequence_dataset
from .simulator.dataset import open_simulated
from .window import FrameSelection, FrameWindow, drop_frames

__all__ = ["Dataset", "FrameSelection", "FrameWindow", "drop_frames", "open_dataset", "default_dataset", "detect_kind",
           "describe", "READER_OPTIONS"]


def detect_kind(path: str | Path) -> str:
    """Which reader handles ``path``: ``'ros1'``, ``'ros2'``, ``'7scenes'`` or ``'tum'``.

    Raises :class:`DatasetError` naming the path and the accepted layouts otherwise.
    """
    path = Path(path)
    try:
        exists = path.exists()
    except OSError as exc:   # a name longer than the file system takes, a loop of links
        raise DatasetError(f"{path}: cannot read this path: {exc.strerror or exc}") from None
    if not exists:
        raise DatasetError(f"{path}: no such file or folder (expected a .bag file, a ROS2 bag "
                           "folder/.db3/.mcap, or an RGB-D folder in 7-Scenes or TUM layout)")
    if kind := special_file_kind(path):
        raise DatasetError(f"{path}: is {kind}, not a recording; give a .bag file, a ROS2 bag "
                           "folder/.db3/.mcap, or an RGB-D folder (a bag read from a pipe: save it to a file first)")
    kind = _recording_kind(path)
    if kind is not None:
        return kind
    if path.is_file():
        raise DatasetError(f"{path}: not a recognised recording; expected a ROS1 .bag file, a ROS2 "
                           ".db3/.mcap file or bag folder, or an RGB-D folder")
    raise DatasetError(f"{path}: folder is neither a ROS2 bag (metadata.yaml / .db3 / .mcap) nor an "
                       "RGB-D folder (7-Scenes 'frame-NNNNNN.depth.png' or TUM 'rgb.txt'/'depth.txt')"
                       f"{_folder_hint(path)}")


def _recording_kind(path: Path) -> str | None:
    """The reader of an existing file or folder (as :func:`detect_kind`), ``None`` if none."""
    if path.is_file():
        if path.suffix == ".bag":
            return "ros1"
        if path.suffix in (".db3", ".mcap") or path.name == "metadata.yaml":
            return "ros2"
        return None
    if (path / "metadata.yaml").is_file() or any(path.glob("*.db3")) or any(path.glob("*.mcap")):
        return "ros2"
    if (path / "rgb.txt").is_file() or (path / "depth.txt").is_file():
        return "tum"
    if any(path.glob("frame-*.depth.png")):
        return "7scenes"
    return None


def _folder_hint(path: Path) -> str:
    """What the folder a user gave as data may be instead: a results folder (its map is for
    ``--map``) or the parent of one recording (named)."""
    if (path / "metrics.json").is_file() or (path / "latest" / "metrics.json").is_file():
        return ("; it is a results folder of `voxslam run`: to localize in its map, give it as --map and the "
                "recording as data")
    try:
        inner = [child for child in sorted(path.iterdir())[:200] if _recording_kind(child) is not None]
    except OSError:
        return ""
    if len(inner) == 1:
        return f"; the recording in it is {inner[0]}: give that"
    if inner:
        names = ", ".join(c.name for c in inner[:5]) + (", ..." if len(inner) > 5 else "")
        return f"; it holds {len(inner)} recordings ({names}): give one of them"
    return ""


#: reader options a user picks per recording (CLI flags of the same names; a sweep spec's
#: dataset entries): which topics, the camera of an RGB-D folder, a stride, empty frames
READER_OPTIONS = ("stride", "cloud_topic", "pose_topic", "tf_frames", "pairing", "intrinsics", "on_empty")


def open_dataset(path: str | Path, **options) -> Dataset:
    """Open a bag or RGB-D folder as a :class:`Dataset`.

    Options are passed to the reader: for bags ``cloud_topic``, ``pose_topic``,
    ``tf_frames``, ``pairing``; for RGB-D folders ``intrinsics``, ``min_depth``,
    ``max_depth``; all accept ``stride``, ``limit`` and ``on_empty`` (``"keep"``, the
    default, or ``"error"``; see :mod:`voxslam.data.checks`). An option the reader does not
    take raises :class:`DatasetError` naming the ones it does.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise DatasetError(f"open_dataset() takes the path of a bag or RGB-D folder (str or Path), got "
                           f"{type(path).__name__} {path!r}")
    kind = detect_kind(path)
    _check_options(kind, path, options)
    if kind == "ros2" and _is_simulated(Path(path)):
        return open_simulated(Path(path) if Path(path).is_dir() else Path(path).parent, **options)
    if kind in ("ros1", "ros2"):
        return BagDataset(path, **options)
    if kind == "7scenes":
        return SevenScenesDataset(path, **options)

    return TumRgbdDataset(path, **options)


_READERS = {"ros1": BagDataset, "ros2": BagDataset, "7scenes": SevenScenesDataset, "tum": TumRgbdDataset}
#: the command-line flag of each option, for messages
_FLAGS = {name: "--" + name.replace("_", "-") for name in READER_OPTIONS}


def _check_options(kind: str, path, options: dict) -> None:
    accepted = [name for name in inspect.signature(_READERS[kind]).parameters if name != "path"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        what = {"ros1": "a ROS1 bag", "ros2": "a ROS2 bag", "7scenes": "a 7-Scenes folder", "tum": "a TUM RGB-D folder"}
        given = ", ".join(f"{_FLAGS[n]} ({n}=)" if n in _FLAGS else f"{n}=" for n in unknown)
        raise DatasetError(f"{path}: {given} does not apply to {what[kind]}; it takes {', '.join(accepted)}")


def _is_simulated(path: Path) -> bool:
    """A bag folder written by voxslam's simulator (it has ``sequence.yaml`` beside it)."""
    folder = path if path.is_dir() else path.parent
    return (folder / "sequence.yaml").is_file()


def default_dataset(seed: int = 0, **options) -> Dataset:
    """The built-in simulated sequence, simulating it first if it is not cached yet
    (``seed`` > 0: the same scene along another hand-held path, cached beside it). ``options``
    as for a bag (:class:`BagDataset`; e.g. ``limit=``, ``stride=``)."""
    _check_options("ros2", "the built-in simulated sequence", {k: v for k, v in options.items() if k not in ("progress", "name")})
    return default_sequence_dataset(seed, **options)


def describe(path: str | Path, **options) -> str:
    """Text for ``voxslam info PATH``: topics/types/counts/duration or RGB-D layout.

    ``options`` as for :func:`open_dataset`. A bag's description comes from its index (no cloud
    is decoded); with options it adds what the reader takes with them (topics, pose source,
    pairing: a topic that does not exist is then the reader's error, as for a run).
    """
    kind = detect_kind(path)
    if kind in ("ros1", "ros2"):
        _check_options(kind, path, options)
        if not options:
            return describe_bag(path)
    return open_dataset(path, **options).describe()
