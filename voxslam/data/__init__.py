"""Frame sources: rosbags (ROS1/ROS2), RGB-D folders (7-Scenes, TUM) and the simulator.

Use :func:`open_dataset` for any path and :func:`default_dataset` for the built-in
simulated sequence (generated on first use and cached under ``data/``).
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import DatasetError
from .bag import BagDataset, describe_bag
from .base import Dataset
from .rgbd import SevenScenesDataset, TumRgbdDataset
from .simulator import default_sequence_dataset
from .simulator.dataset import open_simulated

__all__ = ["Dataset", "open_dataset", "default_dataset", "detect_kind", "describe"]


def detect_kind(path: str | Path) -> str:
    """Which reader handles ``path``: ``'ros1'``, ``'ros2'``, ``'7scenes'`` or ``'tum'``.

    Raises :class:`DatasetError` naming the path and the accepted layouts otherwise.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder (expected a .bag file, a ROS2 bag "
                           "folder/.db3/.mcap, or an RGB-D folder in 7-Scenes or TUM layout)")
    if path.is_file():
        if path.suffix == ".bag":
            return "ros1"
        if path.suffix in (".db3", ".mcap") or path.name == "metadata.yaml":
            return "ros2"
        raise DatasetError(f"{path}: not a recognised recording; expected a ROS1 .bag file, a ROS2 "
                           ".db3/.mcap file or bag folder, or an RGB-D folder")
    if (path / "metadata.yaml").is_file() or any(path.glob("*.db3")) or any(path.glob("*.mcap")):
        return "ros2"
    if (path / "rgb.txt").is_file() or (path / "depth.txt").is_file():
        return "tum"
    if any(path.glob("frame-*.depth.png")):
        return "7scenes"
    raise DatasetError(f"{path}: folder is neither a ROS2 bag (metadata.yaml / .db3 / .mcap) nor an "
                       "RGB-D folder (7-Scenes 'frame-NNNNNN.depth.png' or TUM 'rgb.txt'/'depth.txt')")


def open_dataset(path: str | Path, **options) -> Dataset:
    """Open a bag or RGB-D folder as a :class:`Dataset`.

    Options are passed to the reader: for bags ``cloud_topic``, ``pose_topic``,
    ``tf_frames``, ``pairing``; for RGB-D folders ``stride``, ``limit``,
    ``min_depth``, ``max_depth``; both accept ``stride`` and ``limit``.
    """
    kind = detect_kind(path)
    if kind == "ros2" and _is_simulated(Path(path)):
        return open_simulated(Path(path) if Path(path).is_dir() else Path(path).parent, **options)
    if kind in ("ros1", "ros2"):
        return BagDataset(path, **options)
    if kind == "7scenes":
        return SevenScenesDataset(path, **options)

    return TumRgbdDataset(path, **options)


def _is_simulated(path: Path) -> bool:
    """A bag folder written by voxslam's simulator (it has ``sequence.yaml`` beside it)."""
    folder = path if path.is_dir() else path.parent
    return (folder / "sequence.yaml").is_file()


def default_dataset(**options) -> Dataset:
    """The built-in simulated sequence, simulating it first if it is not cached yet."""
    return default_sequence_dataset(**options)


def describe(path: str | Path) -> str:
    """Text for ``voxslam info PATH``: topics/types/counts/duration or RGB-D layout."""
    kind = detect_kind(path)
    if kind in ("ros1", "ros2"):
        return describe_bag(path)
    return open_dataset(path).describe()
