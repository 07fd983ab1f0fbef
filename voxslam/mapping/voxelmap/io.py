"""Voxel map files: the ``.vxm`` save format (exact round trip) and PLY export.

``.vxm`` is a numpy ``.npz`` archive (zip, deflate) holding:

- ``format``: the string ``"voxslam.VoxelMap"``; ``version``: the format version (int);
- ``params``: float64 ``[voxel_size, prob_hit, prob_miss, clamp_min, clamp_max,
  occupancy_threshold, max_range (0 = unlimited), ray_casting (0/1)]``;
- ``block_keys``: (B,) int64 packed block coordinates; ``log_odds``: (B, 512) float32;
  ``known``: (B, 64) uint8, the bit-packed "observed" mask of the (B, 512) cells.

Loading validates everything before building the map, so a corrupted or wrong-version file
raises :class:`~voxslam.core.errors.MapError` and never yields a half-loaded map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...core.errors import MapError, VoxslamError
from ...core.fileio import atomic_write, read_npz
from . import _kernels as K
from .storage import BlockStorage, unpack_block_keys

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "save_map", "load_map"]

FORMAT_NAME = "voxslam.VoxelMap"
FORMAT_VERSION = 1


def save_map(vmap, path) -> Path:
    """Write ``vmap`` to ``path`` (atomically: an existing file is replaced only on success)."""
    path = Path(path)
    bkeys, values, known = vmap._store.used()
    p = vmap.params()
    params = np.array([p["voxel_size"], p["prob_hit"], p["prob_miss"], p["clamp_min"], p["clamp_max"],
                       p["occupancy_threshold"], p["max_range"] or 0.0, float(p["ray_casting"])], dtype=np.float64)
    with atomic_write(path, "wb") as handle:
        np.savez_compressed(handle, format=np.array(FORMAT_NAME), version=np.array(FORMAT_VERSION, dtype=np.int64),
                            params=params, block_keys=np.ascontiguousarray(bkeys),
                            log_odds=np.ascontiguousarray(values), known=np.packbits(known, axis=1))
    return path


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise MapError(f"{path}: no such voxel map file")
    return read_npz(path, "voxslam map file", "a .vxm archive")


def _require(arrays: dict, name: str, path: Path) -> np.ndarray:
    if name not in arrays:
        raise MapError(f"{path}: corrupted voxel map file: entry {name!r} is missing")
    return arrays[name]


def load_map(path, map_type):
    """Read a ``.vxm`` file into a new map of ``map_type`` (:class:`~voxslam.mapping.voxelmap.VoxelMap`,
    whose constructor takes the stored parameters)."""
    path = Path(path)
    arrays = _read_arrays(path)
    fmt = _require(arrays, "format", path)
    if fmt.shape != () or str(fmt) != FORMAT_NAME:
        raise MapError(f"{path}: not a voxslam map file (format {fmt!s:.40} != {FORMAT_NAME!r})")
    version = _require(arrays, "version", path)
    if version.shape != () or version.dtype.kind not in "iu":
        raise MapError(f"{path}: corrupted voxel map file: bad version entry")
    if int(version) != FORMAT_VERSION:
        raise MapError(f"{path}: voxel map file format version {int(version)}; this voxslam reads version "
                       f"{FORMAT_VERSION} (re-save the map with a matching voxslam)")
    params = _require(arrays, "params", path)
    bkeys = _require(arrays, "block_keys", path)
    values = _require(arrays, "log_odds", path)
    known_bits = _require(arrays, "known", path)
    nb = len(bkeys) if bkeys.ndim == 1 else -1
    if (params.shape != (8,) or params.dtype != np.float64 or bkeys.ndim != 1 or bkeys.dtype != np.int64
            or values.shape != (nb, K.LEAF_CELLS) or values.dtype != np.float32
            or known_bits.shape != (nb, K.LEAF_CELLS // 8) or known_bits.dtype != np.uint8):
        raise MapError(f"{path}: corrupted voxel map file: inconsistent array shapes or types")
    if not np.isfinite(params).all() or params[7] not in (0.0, 1.0):
        raise MapError(f"{path}: corrupted voxel map file: parameters must be finite and the ray-casting flag "
                       f"0 or 1, got {params.tolist()}")
    try:
        vmap = map_type(*params[:6], max_range=float(params[6]) or None, ray_casting=bool(params[7]))
    except VoxslamError as exc:
        raise MapError(f"{path}: corrupted voxel map file: bad parameters ({exc})") from None
    known = np.unpackbits(known_bits, axis=1).astype(bool)
    coords = unpack_block_keys(bkeys)
    repacked = (((coords[:, 0] + K.KEY_OFFSET) << (2 * K.KEY_BITS)) | ((coords[:, 1] + K.KEY_OFFSET) << K.KEY_BITS)
                | (coords[:, 2] + K.KEY_OFFSET))
    if not np.array_equal(repacked, bkeys) or len(np.unique(bkeys)) != nb:
        raise MapError(f"{path}: corrupted voxel map file: invalid or duplicate block keys")
    kv = values[known]
    if not np.isfinite(kv).all() or (len(kv) and (kv.min() < vmap._l_min or kv.max() > vmap._l_max)):
        raise MapError(f"{path}: corrupted voxel map file: log-odds outside the clamping range")
    if np.any(values[~known] != 0):
        raise MapError(f"{path}: corrupted voxel map file: values stored for unobserved cells")
    vmap._store = BlockStorage.from_blocks(bkeys, values, known)
    return vmap
