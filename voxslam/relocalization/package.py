"""The map package: what localization in a saved map needs, next to ``map.vxm``.

Every results folder holds ``localization_map.npz`` (:data:`PACKAGE_FILE`). It keeps the
keyframes whose clouds built the map (the run's map updates), each as the odometry saw it:

- its sensor-frame cloud (the odometry's frame cells, ``odometry.voxel_factor x
  map.voxel_size``; float32, m) and, for coloured data, each point's luma in [0, 1];
- its pose ``map_T_sensor`` (float64), after loop closure: the map's frame is the mapping
  run's localizer frame (its first frame at the identity), the frame of ``map.vxm``;
- ``world_T_map`` (4x4): the map's placement in its mapping run's ground-truth world (the
  SE(3) fit of that run's trajectory; NaN without ground truth), so a later run's poses in the map can be compared with its own ground
  truth without any alignment (``ate_rmse_unaligned_m``);
- the sizes it was built with (``map.voxel_size`` and the odometry cell), checked against
  the configuration that loads it.

The tracking map and the place-recognition index are rebuilt from the keyframes on load
(:mod:`.place`, :mod:`.localizer`): the package holds data, not derived structures, so a
change of the method does not invalidate saved maps.

Format: a numpy ``.npz`` archive (zip) with ``format`` = ``"voxslam.MapPackage"`` and
``version`` = :data:`FORMAT_VERSION`; written atomically, validated whole before anything
is built, so a corrupt, truncated or foreign file raises
:class:`~voxslam.core.errors.MapError` and never yields a half-loaded map.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import se3
from ..core.errors import ConfigError, InputError, MapError, VoxslamWarning
from ..core.fileio import atomic_write, read_npz, read_yaml
from ..localization.odometry.local_map import GRID_EXTENT_CELLS
from ..mapping.voxelmap import VoxelMap

__all__ = ["MapPackage", "SavedMap", "PACKAGE_FILE", "VOXEL_MAP_FILE", "FORMAT_NAME", "FORMAT_VERSION", "save_package",
           "load_package", "open_saved_map", "package_sizes", "resolve_package_path"]

FORMAT_NAME = "voxslam.MapPackage"
#: a voxel map beside a package must hold this fraction of its keyframe points in its occupied
#: cells: a run's own pair shares 0.97-0.999 (the built-in sequence, 7-Scenes), a map of another
#: place under 0.03, and one of another run along nearly the same path (simulator seeds 0 and 2,
#: 40 frames each, first frames 2.1 cm / 1.4 deg apart) 0.64
MIN_SHARED_SURFACE = 0.85
SHARED_SURFACE_SAMPLE = 20000  #: ... checked on about this many of them
FORMAT_VERSION = 1
PACKAGE_FILE = "localization_map.npz"   #: the package's name in a results folder
VOXEL_MAP_FILE = "map.vxm"              #: the voxel map's name beside it


@dataclass
class MapPackage:
    """The keyframes of a built map (see the module docstring).

    Attributes:
        voxel_size: ``map.voxel_size`` of the run that built it (m).
        cell: the odometry cell its clouds were downsampled to (m).
        frames: (K,) frame indices of the keyframes in the mapping run.
        poses: (K, 4, 4) float64 ``map_T_sensor`` of the keyframes.
        clouds: K arrays (N_k, 3) float32, the keyframes' sensor-frame points (m).
        luma: K arrays (N_k,) float32 (NaN = unknown), or ``None`` for data without colour.
        world_T_map: 4x4 anchor of the map in the mapping run's ground-truth world, or
            ``None`` when that run had no ground truth.
        source: name of the mapping run's dataset.
    """

    voxel_size: float
    cell: float
    frames: np.ndarray
    poses: np.ndarray
    clouds: list[np.ndarray]
    luma: list[np.ndarray] | None
    world_T_map: np.ndarray | None
    source: str = ""

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def points(self) -> int:
        """Points over all keyframes."""
        return int(sum(len(c) for c in self.clouds))

    @classmethod
    def from_updates(cls, updates, poses: np.ndarray, frames, config, *, world_T_map: np.ndarray | None,
                     source: str = "") -> "MapPackage":
        """The package of a run: ``updates`` are ``(position, points_sensor, luma or None)`` of
        its map updates, ``poses`` (F, 4, 4) its final (loop-corrected) poses by position,
        ``frames`` (F,) its frame indices by position; its sizes are ``config``'s
        (:func:`package_sizes`)."""
        voxel_size, cell = package_sizes(config)
        positions = [int(u[0]) for u in updates]
        clouds = [np.ascontiguousarray(u[1], dtype=np.float32) for u in updates]
        coloured = any(u[2] is not None for u in updates)   # an update without colour: NaN (unknown)
        luma = ([np.full(len(c), np.nan, np.float32) if u[2] is None else np.ascontiguousarray(u[2], dtype=np.float32)
                 for u, c in zip(updates, clouds)] if coloured else None)
        poses = np.asarray(poses, dtype=np.float64)
        return cls(float(voxel_size), float(cell), np.asarray(frames, dtype=np.int64)[positions].reshape(-1),
                   poses[positions].reshape(-1, 4, 4), clouds, luma,
                   None if world_T_map is None else np.asarray(world_T_map, dtype=np.float64), str(source))

    def extended(self, other: "MapPackage") -> "MapPackage":
        """This package followed by ``other``'s keyframes (the same map frame and sizes: a run
        that kept mapping in this map, ``update_map``)."""
        if not (np.isclose(self.voxel_size, other.voxel_size) and np.isclose(self.cell, other.cell)):
            raise MapError("cannot extend a map package with keyframes of other sizes")
        luma = None
        if self.luma is not None or other.luma is not None:   # the side without colour: NaN (unknown)
            def filled(package):
                return (list(package.luma) if package.luma is not None
                        else [np.full(len(c), np.nan, np.float32) for c in package.clouds])
            luma = filled(self) + filled(other)
        return MapPackage(self.voxel_size, self.cell, np.concatenate([self.frames, other.frames]),
                          np.concatenate([self.poses, other.poses.reshape(-1, 4, 4)]),
                          list(self.clouds) + list(other.clouds), luma, self.world_T_map, self.source)

    def check_config(self, config, where: str = "") -> None:
        """Raise :class:`MapError` when ``config``'s map voxel or odometry cell differs from the
        package's (a map is tracked at the resolution it was built with)."""
        voxel_size, cell = package_sizes(config)
        if not (np.isclose(self.voxel_size, voxel_size) and np.isclose(self.cell, cell)):
            raise MapError(f"{where or 'map package'}: built with map.voxel_size {self.voxel_size:g} m and an "
                           f"odometry cell of {self.cell:g} m, but the configuration has {config.map.voxel_size:g} m "
                           f"and {cell:g} m; localize with the configuration that built the map (its config.yaml, "
                           "--config) or build a new map")

    def check_voxel_map(self, voxel_map, where: str = "") -> None:
        """Raise :class:`MapError` when ``voxel_map`` (a :class:`~voxslam.mapping.voxelmap.VoxelMap`)
        is not this package's map: another voxel size, or fewer than
        :data:`MIN_SHARED_SURFACE` of an even sample of the keyframes' points (put at their poses)
        in its occupied cells. The map and the package of one run share their surfaces (0.97 and
        more on the built-in sequence and 7-Scenes); a map of another run or place holds almost
        none of them (below 0.03 both ways)."""
        label = where or "voxel map"
        if not isinstance(voxel_map, VoxelMap):
            raise InputError(f"{label}: a voxel map is a VoxelMap (VoxelMap.load(path)), "
                             f"got {type(voxel_map).__name__}")
        if not np.isclose(voxel_map.voxel_size, self.voxel_size):
            raise MapError(f"{label}: a {voxel_map.voxel_size:g} m voxel map beside a map package of "
                           f"{self.voxel_size:g} m: they are not from the same run")
        if voxel_map.counts().occupied == 0:
            raise MapError(f"{label}: the voxel map is empty (no occupied cell): it cannot be the map package's own")
        step = max(1, self.points // SHARED_SURFACE_SAMPLE)
        world = np.concatenate([np.asarray(c[::step], dtype=np.float64) @ p[:3, :3].T + p[:3, 3]
                                for c, p in zip(self.clouds, self.poses)])
        shared = float(np.mean(voxel_map.state(world) == 1)) if len(world) else 0.0
        if shared < MIN_SHARED_SURFACE:
            raise MapError(f"{label}: only {100 * shared:.0f} % of the map package's keyframe points lie in this voxel "
                           f"map's occupied cells (a map and package of one run share {100 * MIN_SHARED_SURFACE:.0f} % "
                           "or more): they are not from the same run; pass the results folder the mapping run wrote")


def package_sizes(config) -> tuple[float, float]:
    """``(map voxel, odometry cell)`` (m) of the packages ``config`` builds and tracks in: the
    package's clouds are the odometry's frame cells, ``odometry.voxel_factor x map.voxel_size``."""
    return float(config.map.voxel_size), float(config.odometry.voxel_factor * config.map.voxel_size)


def save_package(package: MapPackage, path) -> Path:
    """Write ``package`` to ``path`` atomically (an existing file is replaced only on success)."""
    path = Path(path)
    check_package_poses(package, f"{path}: not written")
    sizes = np.array([len(c) for c in package.clouds], dtype=np.int64)
    points = (np.concatenate(package.clouds) if len(package.clouds) else np.zeros((0, 3))).astype(np.float32)
    luma = (np.concatenate(package.luma).astype(np.float32) if package.luma is not None and len(package.luma)
            else np.zeros(0, np.float32))
    anchor = np.full((4, 4), np.nan) if package.world_T_map is None else package.world_T_map
    with atomic_write(path, "wb") as handle:
        np.savez(handle, format=np.array(FORMAT_NAME), version=np.array(FORMAT_VERSION, dtype=np.int64),
                 sizes_m=np.array([package.voxel_size, package.cell], dtype=np.float64),
                 frames=np.asarray(package.frames, dtype=np.int64), poses=np.asarray(package.poses, np.float64),
                 cloud_sizes=sizes, points=points, coloured=np.array(package.luma is not None), luma=luma,
                 world_T_map=np.asarray(anchor, dtype=np.float64), source=np.array(package.source))
    return path


def resolve_package_path(path) -> Path:
    """The package file of ``path``: a results folder (its :data:`PACKAGE_FILE`, also through
    its ``latest`` link) or the file itself. Raises :class:`MapError` naming what is missing
    or unreadable (:class:`InputError` for a ``path`` that is not a path)."""
    if not isinstance(path, (str, Path)):
        raise InputError(f"a saved map is the path of a results folder or of its {PACKAGE_FILE}, "
                         f"got {type(path).__name__}")
    path = Path(path)
    try:
        if path.is_dir():
            for candidate in (path / PACKAGE_FILE, path / "latest" / PACKAGE_FILE):
                if candidate.is_file():
                    return candidate
                if candidate.is_dir():
                    raise MapError(f"{candidate}: is a folder, not the map package file; pass the results folder "
                                   "that `voxslam run` wrote")
            why = _why_no_package(path)
            raise MapError(f"{path}: no map package ({PACKAGE_FILE}) in this folder"
                           + (why or "; pass a results folder of `voxslam run` (written since map packages exist) or "
                                     "the package file itself"))
        if path.is_symlink() and not path.exists():
            raise MapError(f"{path}: a link to {path.readlink()}, which does not exist")
        if not path.exists():
            raise MapError(f"{path}: no such map package or results folder")
    except OSError as exc:
        raise MapError(f"{path}: cannot read this map folder: {exc.strerror or exc}") from None
    if path.name == VOXEL_MAP_FILE or path.suffix == ".vxm":
        raise MapError(f"{path}: this is a voxel map; pass its results folder, or the {PACKAGE_FILE} beside it")
    return path


def _why_no_package(folder: Path) -> str:
    """Why a results folder has no map package, when its config says (the thesis method keeps
    no keyframe clouds to localize in: only the local_map method writes one)."""
    for run in (folder, folder / "latest"):
        config = run / "config.yaml"
        if config.is_file():
            try:
                method = (read_yaml(config) or {}).get("localization", {}).get("method")
            except (ConfigError, AttributeError):
                return ""
            if method == "thesis":
                return (": it is a run of the thesis method, which writes none (only localization.method: local_map, "
                        "the default, does); build the map with the default method")
            return ""
    return ""


def _read(path: Path) -> dict[str, np.ndarray]:
    return read_npz(path, "map package", "a .npz archive written by voxslam run")


def _entry(arrays: dict, name: str, path: Path, dtype_kind: str, ndim: int) -> np.ndarray:
    if name not in arrays:
        raise MapError(f"{path}: corrupted map package: entry {name!r} is missing")
    value = arrays[name]
    if value.dtype.kind not in dtype_kind or value.ndim != ndim:
        raise MapError(f"{path}: corrupted map package: entry {name!r} has the wrong type or shape "
                       f"({value.dtype}, {value.shape})")
    return value


def check_package_poses(package: MapPackage, where: str) -> None:
    """Refuse a package (built in memory: a loaded one is checked by :func:`load_package`) whose
    keyframe poses are not finite rigid (K, 4, 4) ``map_T_sensor`` transforms."""
    poses = np.asarray(package.poses, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not _rigid(poses):   # a NaN anywhere fails _rigid
        raise MapError(f"{where}: the package's keyframe poses must be finite rigid (K, 4, 4) map_T_sensor "
                       "transforms (load_package refuses any other)")


def _rigid(poses: np.ndarray) -> bool:
    """(K, 4, 4) all finite, rotations orthonormal with determinant +1, last rows (0, 0, 0, 1)."""
    return se3.first_non_rigid(poses) is None


def _reach(poses: np.ndarray, clouds: list[np.ndarray]) -> float:
    """The largest distance (m) of a keyframe point from the map's origin, bounded above by
    each keyframe's position plus its cloud's largest range (rotations keep ranges)."""
    ranges = np.array([float(np.sqrt((np.asarray(c, np.float64) ** 2).sum(axis=1).max())) if len(c) else 0.0
                       for c in clouds])
    return float(np.max(np.linalg.norm(poses[:, :3, 3], axis=1) + ranges))


def load_package(path) -> MapPackage:
    """Read and validate a package written by :func:`save_package` (``path``: the file, or a
    results folder holding it). Raises :class:`~voxslam.core.errors.MapError` for a missing,
    corrupt, truncated, foreign or wrong-version file."""
    path = resolve_package_path(path)
    arrays = _read(path)
    fmt = arrays.get("format")
    if fmt is None:
        raise MapError(f"{path}: not a voxslam map package (an .npz archive without a 'format' entry); pass the "
                       f"{PACKAGE_FILE} of a results folder")
    if fmt.shape != () or str(fmt) != FORMAT_NAME:
        raise MapError(f"{path}: not a voxslam map package (format {fmt!s:.40} != {FORMAT_NAME!r})")
    version = _entry(arrays, "version", path, "iu", 0)
    if int(version) != FORMAT_VERSION:
        newer = int(version) > FORMAT_VERSION
        raise MapError(f"{path}: map package format version {int(version)}; this voxslam reads version "
                       f"{FORMAT_VERSION} ({'written by a newer voxslam: upgrade voxslam, or ' if newer else ''}"
                       "rebuild the map with this voxslam: voxslam run DATA)")
    sizes_m = _entry(arrays, "sizes_m", path, "f", 1)
    frames = _entry(arrays, "frames", path, "iu", 1)
    poses = _entry(arrays, "poses", path, "f", 3)
    cloud_sizes = _entry(arrays, "cloud_sizes", path, "iu", 1)
    points = _entry(arrays, "points", path, "f", 2)
    coloured = _entry(arrays, "coloured", path, "b", 0)
    luma = _entry(arrays, "luma", path, "f", 1)
    anchor = _entry(arrays, "world_T_map", path, "f", 2)
    source = arrays.get("source", np.array(""))
    k = len(frames)
    if (sizes_m.shape != (2,) or not np.all(np.isfinite(sizes_m)) or not np.all(sizes_m > 0)
            or poses.shape != (k, 4, 4) or cloud_sizes.shape != (k,) or np.any(cloud_sizes < 0)
            or points.shape != (int(cloud_sizes.sum()), 3) or anchor.shape != (4, 4)
            or (bool(coloured) and luma.shape != (len(points),))):
        raise MapError(f"{path}: corrupted map package: inconsistent sizes (keyframes, clouds, points)")
    if k == 0:
        raise MapError(f"{path}: the map package holds no keyframe (the mapping run inserted nothing); "
                       "rebuild the map from a run that tracked")
    if len(points) == 0:
        raise MapError(f"{path}: the map package's {k} keyframes hold no points (nothing to localize against); "
                       "rebuild the map from a run whose frames had depth")
    if not np.all(np.isfinite(poses)) or not np.all(np.isfinite(points)):
        raise MapError(f"{path}: corrupted map package: non-finite poses or points")
    if not _rigid(poses):
        raise MapError(f"{path}: corrupted map package: a keyframe pose is not a rigid transform")
    if np.any(frames < 0):
        raise MapError(f"{path}: corrupted map package: negative keyframe frame indices")
    split = np.cumsum(cloud_sizes)[:-1]
    clouds = np.split(points, split)
    reach = _reach(poses, clouds)
    limit = (GRID_EXTENT_CELLS - 2) * float(sizes_m[1])
    if not reach < limit:
        raise MapError(f"{path}: corrupted map package: a keyframe point lies {reach:.3g} m from the map's origin, "
                       f"beyond the {limit:.3g} m a map of {float(sizes_m[1]):g} m cells can hold")
    if np.all(np.isfinite(anchor)) and not _rigid(anchor[None]):
        raise MapError(f"{path}: corrupted map package: its anchor world_T_map is not a rigid transform "
                       "(errors in the map's frame would be scaled or sheared)")
    if bool(coloured) and np.any((luma < 0) | (luma > 1)):  # NaN (unknown) passes
        raise MapError(f"{path}: corrupted map package: luma outside [0, 1]")
    lumas = np.split(luma, split) if bool(coloured) else None
    world_T_map = anchor if np.all(np.isfinite(anchor)) else None
    return MapPackage(float(sizes_m[0]), float(sizes_m[1]), frames.astype(np.int64), poses.astype(np.float64),
                      clouds, lumas, world_T_map, str(source))


@dataclass
class SavedMap:
    """A saved map as localization opens it (:func:`open_saved_map`).

    Attributes:
        package: the :class:`MapPackage`; path: its file.
        voxel_map: the :data:`VOXEL_MAP_FILE` beside it (checked to be the package's own), or
            ``None`` when there is none.
    """

    package: MapPackage
    path: Path
    voxel_map: VoxelMap | None = None


def open_saved_map(path, config=None, *, update_map: bool = False, with_voxel_map: bool = True) -> SavedMap:
    """The map package at ``path`` (a results folder, its ``latest`` link, or the package file)
    and the voxel map beside it, each checked: the package against ``config``'s sizes (when
    given), the voxel map against the package (:meth:`MapPackage.check_voxel_map`). What
    ``voxslam run --map PATH`` and ``pipeline.run(map_package=PATH)`` open. Raises
    :class:`~voxslam.core.errors.MapError` naming the file for a missing, corrupt or
    mismatched one, and when ``update_map`` (keep mapping in the saved voxel map) finds no
    voxel map beside the package; without one (or with an empty one) it warns
    (:class:`~voxslam.core.errors.VoxslamWarning`) that the run's map starts empty.
    ``with_voxel_map=False``: the package only (the caller has the voxel map)."""
    package_path = resolve_package_path(path)
    package = load_package(package_path)
    if config is not None:
        package.check_config(config, where=str(package_path))
    vxm = package_path.parent / VOXEL_MAP_FILE
    if not with_voxel_map:
        return SavedMap(package, package_path)
    if vxm.exists() and not vxm.is_file():
        raise MapError(f"{vxm}: is not a file; the voxel map beside the map package must be the map.vxm "
                       "`voxslam run` wrote")
    voxel_map = VoxelMap.load(vxm) if vxm.is_file() else None
    if voxel_map is not None and voxel_map.counts().occupied == 0:
        voxel_map = None   # an empty map says nothing (a run in a map without one wrote it so)
        missing = f"{vxm} holds no occupied cell"
    else:
        missing = f"no {VOXEL_MAP_FILE} beside {package_path}"
    if voxel_map is None:
        if update_map:
            raise MapError(f"{missing}: --update-map (update_map=True) keeps mapping in the saved voxel map; pass "
                           "the whole results folder of the mapping run, or the voxel map itself (voxel_map=)")
        warnings.warn(f"{missing}: localizing in the map package alone; this run's map.vxm, map.ply and "
                      "navigation grid start empty", VoxslamWarning, stacklevel=2)
        return SavedMap(package, package_path)
    package.check_voxel_map(voxel_map, where=f"{vxm} (beside {package_path})")
    return SavedMap(package, package_path, voxel_map)
