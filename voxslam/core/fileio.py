"""Small file helpers: atomic writes so a crash never leaves a half-written result."""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np
import yaml

from .errors import ConfigError, MapError

try:
    import fcntl
except ImportError:  # Windows: no advisory locks (exclusive_lock then runs the block unlocked)
    fcntl = None

__all__ = ["read_npz", "atomic_write", "exclusive_lock", "atomic_write_text", "current_umask", "dump_yaml", "jsonable", "read_yaml",
           "source_digest", "file_listing", "write_ply", "special_file_kind"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **kwargs):
    """Open a temporary file beside ``path``; rename it onto ``path`` only on success.

    An exception inside the ``with`` block removes the temporary file and leaves any
    existing ``path`` untouched. The file gets the permissions a plain ``open`` would give
    it (0666 less the umask), not the private 0600 of a temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~current_umask())
    try:
        with open(tmp, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, on_wait=None):
    """Hold an exclusive advisory lock on the file ``path`` for the ``with`` block: another
    process (or thread) entering a block with the same ``path`` waits until this one leaves,
    so a check-then-write of a cache (is the sequence there? if not, write it) runs once, not
    twice at the same time. ``on_wait()`` (optional) is called once if the lock is held
    elsewhere, before waiting for it (to say why nothing happens). Not re-entrant: a block
    nested in one on the same ``path`` waits for ever.

    The file is created empty if missing (permissions 0666 less the umask, so other users can
    lock it too) and left in place: removing it would let a third process lock a new file while
    the second holds the old one. Where the file cannot be opened (a read-only folder, another
    user's file), or ``fcntl`` is missing (Windows), the block runs unlocked: a writer that
    cannot create a file there fails on its own, with its own error. POSIX ``flock``, released
    when the process ends, however it ends."""
    path = Path(path)
    descriptor = None
    if fcntl is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            descriptor = os.open(path, os.O_RDONLY | os.O_CREAT, 0o666)
        except OSError:
            descriptor = None
    if descriptor is None:
        yield
        return
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is not None:
                on_wait()
            fcntl.flock(descriptor, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(descriptor, fcntl.LOCK_UN)
    finally:
        os.close(descriptor)


def current_umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def jsonable(obj):
    """``obj`` with numpy scalars and arrays turned into Python values, tuples into lists,
    dict keys into strings and non-finite floats into ``None`` (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_ply(path: str | os.PathLike, points: np.ndarray, comment: str = "points (m)") -> Path:
    """Write (N, 3) points as a binary little-endian PLY with double x, y, z (atomically)."""
    path = Path(path)
    pts = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment voxslam {comment}\n"
              f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n")
    with atomic_write(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(pts.tobytes())
    return path


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's numbers and no duplicate keys.

    PyYAML follows YAML 1.1: ``5e-2`` (an exponent without a dot) is text, ``010`` is octal 8
    and ``1:30`` is base 60 (90). Here numbers are YAML 1.2's (core schema, ``_`` allowed
    between digits): decimal integers (``010`` is 10), ``0o`` octal and ``0x`` hexadecimal
    ones, floats with a dot or an exponent (``5e-2``, ``-.5``), ``.inf`` and ``.nan``. A key
    given twice in one mapping is an error (YAML keeps the last one silently, so a section
    written twice would lose the first one's values)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=deep)
                try:
                    first = seen.get(key)
                    seen.setdefault(key, key_node.start_mark)
                except TypeError:   # an unhashable key: the base class says so
                    continue
                if first is not None:
                    here = key_node.start_mark
                    raise yaml.constructor.ConstructorError(
                        "while reading a mapping", node.start_mark,
                        f"found the key {key!r} twice (line {first.line + 1} column {first.column + 1} and line "
                        f"{here.line + 1} column {here.column + 1}); keep one (a section given twice loses the "
                        "first one's keys)", here)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):
        text = self.construct_scalar(node).replace("_", "")
        sign = -1 if text.startswith("-") else 1
        digits = text.lstrip("+-")
        if digits.startswith(("0o", "0x")):
            return sign * int(digits[2:], 8 if digits[1] == "o" else 16)
        return sign * int(digits, 10)


_NUMBER_TAGS = ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")
_Loader.yaml_implicit_resolvers = {first: [(tag, regexp) for tag, regexp in resolvers if tag not in _NUMBER_TAGS]
                                   for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(   # before the floats: digits alone are an integer
    "tag:yaml.org,2002:int",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*|[-+]?0o[0-7][0-7_]*|[-+]?0x[0-9a-fA-F][0-9a-fA-F_]*)$"),
    list("-+0123456789"))
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))
_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


class _Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper deciding quotes by :class:`_Loader`'s number rules: a string that
    reads as a number there (``"08"``, ``"1e3"``, ``"+.5"``) is written quoted, so what
    :func:`dump_yaml` writes :func:`read_yaml` reads back the same."""


_Dumper.yaml_implicit_resolvers = _Loader.yaml_implicit_resolvers


_SPECIAL_FILES = ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISSOCK, "a socket"),
                  (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def special_file_kind(path: str | os.PathLike) -> str | None:
    """What ``path`` is when it exists but is neither a regular file nor a folder (``"a named
    pipe (FIFO)"``, ``"a socket"``, a device), else ``None``: such a path reads as "no such
    file" to ``is_file()`` / ``is_dir()``, and the error should say what it is instead."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    return next((name for test, name in _SPECIAL_FILES if test(mode)), None)


def dump_yaml(data) -> str:
    """``data`` as YAML text (keys in their order) that :func:`read_yaml` reads back unchanged."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False)


def read_yaml(path: str | os.PathLike, what: str = "config file"):
    """The parsed contents of a YAML file (``None`` when empty); a :class:`ConfigError` that
    names the file when it is missing, unreadable, not UTF-8 text or not valid YAML."""
    path = Path(path)
    try:
        is_dir, is_file = path.is_dir(), path.is_file()
    except OSError as exc:   # a name longer than the file system takes
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if is_dir:
        raise ConfigError(f"{path}: is a folder, not a {what}")
    if kind := special_file_kind(path):
        raise ConfigError(f"{path}: is {kind}, not a {what}; write the {what} to a regular file")
    if not is_file:
        raise ConfigError(f"{path}: {what} not found")
    try:
        return yaml.load(path.read_text(encoding="utf-8"), Loader=_Loader)   # noqa: S506 (a safe loader)
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start}); "
                          f"save the {what} as UTF-8 YAML") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    except ValueError as exc:   # a scalar its tag cannot hold (e.g. !!int 0b1)
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None


def file_listing(root: str | os.PathLike) -> list[list] | None:
    """``[relative name, size, mtime_ns]`` of a file, or of every non-hidden file under a
    folder (sorted, hidden folders skipped): what identifies a recording's bytes without
    reading them. ``None`` when ``root`` is neither, or cannot be listed."""
    root = Path(root)
    try:
        if root.is_file():
            st = root.stat()
            return [[root.name, st.st_size, st.st_mtime_ns]]
        if not root.is_dir():
            return None
        files = []
        for folder, dirs, names in os.walk(root):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for name in sorted(names):
                if name.startswith("."):
                    continue
                path = Path(folder) / name
                st = path.stat()
                files.append([path.relative_to(root).as_posix(), st.st_size, st.st_mtime_ns])
        return files
    except OSError:
        return None


def source_digest(paths, root: str | os.PathLike | None = None) -> str:
    """SHA-256 (hex) of source files: for each path in the given order, its name (relative to
    ``root``, or the file name when ``root`` is None) and its bytes. Reads the files at every
    call; callers that may cache it for a process (code that cannot change under it) do so."""
    digest = hashlib.sha256()
    for path in paths:
        path = Path(path)
        name = path.name if root is None else path.relative_to(root).as_posix()
        digest.update(name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def read_npz(path: Path, what: str, expected: str) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` archive ``path``, read whole (nothing half-loaded), without
    pickles. Raises :class:`~voxslam.core.errors.MapError` naming the file as ``what`` (e.g.
    "voxslam map file") for an unreadable, truncated or non-``.npz`` file (``expected`` says
    what it should have been)."""
    if kind := special_file_kind(path):   # opening a pipe would wait for a writer
        raise MapError(f"{path}: is {kind}, not a {what}; expected {expected} saved as a file")
    try:
        with open(path, "rb") as head:
            magic = head.read(4)
    except OSError as exc:
        raise MapError(f"{path}: cannot read this {what}: {exc.strerror or exc}") from None
    if magic != b"PK\x03\x04":  # every .npz is a zip archive: anything else is another kind of file
        raise MapError(f"{path}: not a {what} ({'an empty file' if not magic else 'not a .npz archive'}; "
                       f"expected {expected})")
    try:
        archive = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, NotImplementedError, zlib.error) as exc:
        raise MapError(f"{path}: not a readable {what} (corrupted or truncated?): {exc}") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise MapError(f"{path}: not a {what} (expected {expected})")
    try:
        with archive:
            return {name: archive[name] for name in archive.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, zipfile.LargeZipFile, NotImplementedError,
            zlib.error) as exc:
        raise MapError(f"{path}: not a readable {what} (corrupted or truncated?): {exc}") from None
