"""The reference for map metrics, built once per dataset and cached on disk.

The reference (see :func:`voxslam.pipeline.reference_points`) depends only on the frames
and on the parameters of the map built from their ground-truth poses, never on the
method under test, so it is computed once and reused by later runs and sweep cells:

- :class:`ReferenceBuilder` builds it incrementally from the frames a run reads anyway
  (each frame is decoded once per run), with exactly the insertions, in the same order,
  as :func:`voxslam.mapping.build_map` over the ground-truth poses;
- :func:`reference_key` says what it depends on (a SHA-256 of the JSON below);
- :func:`load_reference` / :func:`save_reference` keep it in the cache folder
  (:func:`cache_dir`: ``$VOXSLAM_CACHE_DIR``, else ``$XDG_CACHE_HOME/voxslam``, else
  ``~/.cache/voxslam``; ``VOXSLAM_CACHE_DIR=off`` disables the cache).

The key covers:

- the data: the dataset's class, its reader options (stride, limit, depth range,
  intrinsics, topics, pairing, ...) and every file under its folder / bag path
  (relative name, size and modification time in ns, see :func:`dataset_fingerprint`);
- the number of frames used (the ``max_frames`` prefix, capped at the dataset's length);
- ``config.map`` (voxel size, probabilities, clamps, threshold, ray casting) and
  ``config.sensor.max_range``;
- the source of the code that builds the reference (the voxel map, ``known_poses``, this
  module), so a change of the insertion kernel never reuses an old reference.

Files are identified by name, size and mtime rather than by their bytes: stat-ing the
1800 files of a 600-frame 7-Scenes sequence takes milliseconds, hashing its contents
(or a multi-GB bag) would cost a good part of what the cache saves. Rewriting a file
changes its mtime, so the reference is rebuilt; a copy that does not keep mtimes
rebuilds it once (a miss, never a wrong hit). Only an edit that restores size and mtime
(``touch -r``) would go unnoticed.

A cache file (``reference-<name>-<key>.npz``) stores the points with their key and a
SHA-256 of their bytes; it is written atomically and checked on load: a file that cannot
be read, is for another key or fails the checksum is a miss and is rebuilt and replaced.
The cache keeps the :data:`KEEP_FILES` most recently used reference files (a hit counts as a
use; the file just written always stays): each fresh copy of the data, frame count, map
setting or code change makes a new key, and the old files would pile up (16 files, 670 MB seen
after a few sessions). A sweep over more map settings than that rebuilds the oldest.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import queue
import threading
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..core.fileio import atomic_write, file_listing, source_digest
from ..core.frame import Frame
from ..data.window import FrameSelection
from ..mapping import known_poses
from ..mapping import voxelmap as _voxelmap_pkg
from ..mapping.known_poses import frame_pose, integrate_frame, world_scan
from ..mapping.voxelmap import VoxelMap
from ..mapping.voxelmap.map import ScanScratch

try:  # advisory file locks (POSIX), so concurrent sweep workers build a reference once
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None

__all__ = ["CACHE_ENV", "FORMAT_VERSION", "KEEP_FILES", "ReferenceBuilder", "cache_dir", "cache_path",
           "dataset_fingerprint", "load_reference", "locate", "reference_from_map", "reference_key", "reference_lock",
           "save_reference"]

#: environment variable naming the cache folder ("off", "0" or "" = no cache)
CACHE_ENV = "VOXSLAM_CACHE_DIR"
#: bump when the cache file layout or the meaning of a reference changes
FORMAT_VERSION = 1
#: reference files the cache keeps, the most recently used (written or hit) first
KEEP_FILES = 24
#: reader attributes that change which frames / points a dataset yields
_READER_OPTIONS = ("layout", "stride", "limit", "min_depth", "max_depth", "max_time_diff", "intrinsics", "pairing",
                   "cloud_topic", "pose_topic", "tf_frames", "on_empty")
_MISSING = object()


# ------------------------------------------------------------------------ building
def reference_from_map(ref_map: VoxelMap, dataset, voxel_size: float) -> np.ndarray | None:
    """The reference from the map built at the ground-truth poses: its occupied voxel
    centres, or (with a ground-truth surface, ``dataset.reference_surface()``) the surface
    samples within half a voxel diagonal plus one voxel of them; ``None`` when empty."""
    centers = ref_map.occupied_centers()
    if len(centers) == 0:
        return None
    surface = getattr(dataset, "reference_surface", lambda: None)()
    if surface is None:
        return centers
    surface = np.asarray(surface, dtype=np.float64)
    radius = voxel_size * (np.sqrt(3.0) / 2.0 + 1.0)
    dist, _ = cKDTree(centers).query(surface, k=1, distance_upper_bound=radius, workers=-1)
    observed = surface[np.isfinite(dist)]
    return observed if len(observed) else None


class ReferenceBuilder:
    """The map from ground-truth poses, fed frame by frame (frames without a pose are
    skipped): the same map as ``build_map(frames, map_config=config.map,
    max_range=config.sensor.max_range)`` over the frames that have a pose. Give it the
    clean frames (before noise).

    With ``background=True`` the frames are inserted by ``threads`` worker threads while
    the caller goes on. Each frame is split in two steps
    (:meth:`~voxslam.mapping.voxelmap.VoxelMap.scan_cells` then
    :meth:`~voxslam.mapping.voxelmap.VoxelMap.apply_cells`): the ray casting of a frame
    (the costly part; the kernel releases the GIL) reads nothing of the map, so the
    workers compute several frames at once, and the cheap second step applies them to the
    map strictly in the order they were added, so the map is bit for bit the one of
    sequential insertion. At most ``queue_frames`` added frames are not yet applied (then
    :meth:`add` blocks), which bounds the memory held. :meth:`finish` waits for the
    workers. An error of a worker (the one of the earliest failing frame) is raised by
    every later :meth:`add` and by :meth:`finish` (the map lacks a frame, so it is never
    returned). The workers read each frame after :meth:`add` returns: do not modify a
    frame's arrays in place after adding it.
    """

    def __init__(self, config, *, background: bool = False, queue_frames: int = 8, threads: int = 2):
        self.config = config
        self.map = VoxelMap.from_config(config.map, config.sensor.max_range)
        self.frames = 0
        self.threads = max(1, int(threads)) if background else 0
        self._queue: queue.Queue | None = None
        self._error: BaseException | None = None
        self._stop = False
        self._worker: list[threading.Thread] | None = None
        if background:
            self._queue = queue.Queue()
            self._slots = threading.Semaphore(max(1, int(queue_frames)))
            self._turn = threading.Condition()
            self._added = 0  # sequence number of the next added frame
            self._applied = 0  # sequence number of the next frame to apply
            self._worker = [threading.Thread(target=self._drain, args=(ScanScratch(),), name="voxslam-reference",
                                             daemon=True) for _ in range(self.threads)]
            for worker in self._worker:
                worker.start()

    def _drain(self, scratch: ScanScratch) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            seq, frame, pose = item
            try:
                cells, failure = None, None
                if self._error is None and not self._stop:  # after an error or a stop, only empty the queue
                    try:
                        cells = self.map.scan_cells(*world_scan(frame, pose), scratch=scratch)
                    except BaseException as exc:
                        failure = exc
                with self._turn:  # the second step, in the order the frames were added
                    while self._applied != seq:
                        self._turn.wait()
                    try:
                        if failure is not None:
                            if self._error is None:
                                self._error = failure
                        elif cells is not None and self._error is None and not self._stop:
                            self.map.apply_cells(cells)
                    except BaseException as exc:  # raised in the caller's thread by add / finish, every time
                        if self._error is None:
                            self._error = exc
                    finally:
                        self._applied += 1
                        self._turn.notify_all()
            finally:
                self._slots.release()

    def _raise_worker_error(self) -> None:
        if self._error is not None:  # permanent: a map with a missing frame is never finished
            raise self._error

    def add(self, frame: Frame) -> None:
        if frame.gt_pose is None:
            return
        if self._queue is not None:
            self._raise_worker_error()
            if self._worker is None:
                raise RuntimeError("ReferenceBuilder: add() after finish() / close(); make a new builder")
        pose = frame_pose(frame)  # checked here, so a bad pose is reported at its own frame
        self.frames += 1
        if self._queue is None:
            integrate_frame(self.map, frame, pose)
            return
        self._slots.acquire()  # at most queue_frames frames in flight
        self._queue.put((self._added, frame, pose))
        self._added += 1

    def close(self, discard: bool = False) -> None:
        """Stop the workers, after inserting the queued frames (``discard=True``: dropping
        them, e.g. when the run failed); idempotent."""
        if self._worker is not None:
            self._stop = self._stop or discard
            for _ in self._worker:
                self._queue.put(None)
            for worker in self._worker:
                worker.join()
            self._worker = None

    def finish(self, dataset) -> np.ndarray | None:
        """The reference points (see :func:`reference_from_map`), once every added frame is in."""
        self.close()
        self._raise_worker_error()
        return reference_from_map(self.map, dataset, self.config.map.voxel_size)


# ----------------------------------------------------------------------------- key
def dataset_fingerprint(dataset) -> dict | None:
    """What identifies ``dataset``'s frames, or ``None`` when it is not file-backed (a
    list of frames, a generator): a dataset's own ``fingerprint()`` if it has one, else
    its class, reader options and the (relative name, size, mtime_ns) of every
    non-hidden file under its ``folder`` / ``path``."""
    own = getattr(dataset, "fingerprint", None)
    if callable(own):
        return own()
    if isinstance(dataset, FrameSelection):  # some frames of a file-backed dataset: that one and which
        root, positions = dataset, np.arange(len(dataset))
        while isinstance(root, FrameSelection):   # a selection of a selection (data[:24:2][::3]): compose
            positions, root = root.indices[positions], root.inner
        inner = dataset_fingerprint(root)
        if inner is None:
            return None
        contiguous = len(positions) and np.array_equal(positions, np.arange(positions[0], positions[0] + len(positions)))
        if contiguous:
            return {**inner, "frames": len(positions), "window": [int(positions[0]), int(positions[-1]) + 1]}
        return {**inner, "frames": len(positions), "selection": positions.tolist()}
    root = getattr(dataset, "folder", None) or getattr(dataset, "path", None)
    if root is None:
        return None
    files = file_listing(root)
    if files is None:
        return None
    options = {}
    for attr in _READER_OPTIONS:
        value = getattr(dataset, attr, _MISSING)
        if value is not _MISSING:
            options[attr] = repr(value)
    # the folder's location is left out: a copy that keeps names, sizes and mtimes is the same data
    return {"class": f"{type(dataset).__module__}.{type(dataset).__qualname__}", "frames": len(dataset),
            "options": options, "files": files}


@functools.lru_cache(maxsize=1)
def _code_digest() -> str:
    """SHA-256 of the source files that define how the reference is built (read once per
    process: the code does not change under a running program)."""
    paths = sorted(Path(_voxelmap_pkg.__file__).parent.glob("*.py"))
    paths += [Path(known_poses.__file__), Path(__file__)]
    return source_digest(paths)


def reference_key(dataset, config, max_frames: int | None = None) -> str | None:
    """The cache key of ``dataset``'s reference under ``config`` (see the module
    docstring), or ``None`` when the dataset cannot be fingerprinted."""
    fingerprint = dataset_fingerprint(dataset)
    if fingerprint is None:
        return None
    n = fingerprint["frames"] if max_frames is None else min(int(max_frames), fingerprint["frames"])
    payload = {"version": FORMAT_VERSION, "code": _code_digest(), "dataset": fingerprint, "frames_used": n,
               "map": dataclasses.asdict(config.map), "max_range": config.sensor.max_range}
    text = json.dumps(payload, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def locate(dataset, config, max_frames: int | None = None) -> tuple[str | None, Path | None]:
    """``(key, cache file)`` of ``dataset``'s reference; the file is ``None`` when the cache
    is off, both are ``None`` when the dataset cannot be fingerprinted."""
    key = reference_key(dataset, config, max_frames)
    return key, (None if key is None else cache_path(dataset, key))


# ---------------------------------------------------------------------- cache files
def cache_dir() -> Path | None:
    """The cache folder, or ``None`` when ``$VOXSLAM_CACHE_DIR`` turns the cache off."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        if value.strip().lower() in ("", "0", "off", "none", "false"):
            return None
        return Path(value).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "voxslam"


def cache_path(dataset, key: str, folder: Path | None = None) -> Path | None:
    """The cache file of ``key`` (``None`` without a cache folder)."""
    folder = cache_dir() if folder is None else Path(folder)
    if folder is None:
        return None
    name = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(getattr(dataset, "name", "dataset")))
    return folder / f"reference-{name[:40]}-{key[:24]}.npz"


def _digest(points: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()


def save_reference(path: Path, key: str, points: np.ndarray | None) -> bool:
    """Write ``points`` (or "no reference") under ``key`` to ``path`` atomically; ``False``
    (and nothing written) when the folder is not writable."""
    present = points is not None
    pts = np.ascontiguousarray(points if present else np.empty((0, 3)), dtype="<f8").reshape(-1, 3)
    meta = {"version": FORMAT_VERSION, "key": key, "present": present, "shape": list(pts.shape),
            "sha256": _digest(pts)}
    try:
        with atomic_write(path, "wb") as handle:
            np.savez(handle, points=pts, meta=np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8))
    except OSError:
        return False
    _prune(path)
    return True


def _prune(path: Path, keep: int = KEEP_FILES) -> None:
    """Remove the reference files in ``path``'s folder beyond the ``keep`` most recently used
    (modification time: written, or touched on a hit), never ``path`` itself (just written);
    best effort (a file another process removed or holds is left alone)."""
    try:
        others = [(f.stat().st_mtime_ns, f.name, f) for f in path.parent.glob("reference-*.npz") if f.name != path.name]
    except OSError:
        return
    for _, _, old in sorted(others, reverse=True)[max(keep - 1, 0):]:
        with contextlib.suppress(OSError):
            old.unlink()
            old.with_name(old.name + ".lock").unlink(missing_ok=True)


def load_reference(path: Path | None, key: str):
    """``(True, points or None)`` from a valid cache file for ``key``, else ``(False, None)``
    (missing, unreadable, another key, wrong shape or checksum: never trusted)."""
    if path is None or not path.is_file():
        return False, None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(bytes(data["meta"]).decode("utf-8"))
            pts = data["points"]
        if not isinstance(meta, dict) or meta.get("version") != FORMAT_VERSION or meta.get("key") != key:
            return False, None
        if pts.dtype != np.float64 or pts.ndim != 2 or pts.shape[1] != 3 or list(pts.shape) != meta.get("shape"):
            return False, None
        if _digest(pts) != meta.get("sha256"):
            return False, None
        with contextlib.suppress(OSError):
            os.utime(path)   # used: kept by the pruning
        if not meta.get("present"):
            return True, None
        return True, np.asarray(pts, dtype=np.float64)
    except Exception:  # a damaged file in any way (zip, JSON, array): rebuild it
        return False, None


@contextlib.contextmanager
def reference_lock(path: Path | None):
    """Hold an exclusive advisory lock beside ``path`` (``path.lock``) so concurrent
    processes build one reference once; a no-op without a path, locks or a writable folder."""
    if path is None or fcntl is None:
        yield
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path.with_name(path.name + ".lock"), "a+b")
    except OSError:
        yield
        return
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
        handle.close()
