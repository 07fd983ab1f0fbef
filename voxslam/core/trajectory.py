"""The :class:`Trajectory`: timestamps and ``world_T_sensor`` poses, with TUM/KITTI I/O.

File formats (so evo and the KITTI devkit read our output):

- TUM: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, xyzw).
  Lines starting with ``#`` and blank lines are skipped.
- KITTI: one pose per line, 12 numbers, the row-major 3x4 upper part of ``world_T_sensor``.
  KITTI files carry no time; stamps default to ``0, 1, 2, ...`` or come from a times file.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import se3
from .errors import TrajectoryError, VoxslamWarning
from .fileio import atomic_write_text, special_file_kind


class TrajectoryOrderWarning(VoxslamWarning):
    """A trajectory file's poses were not in time order (and were sorted), or a timestamp
    appears on several lines (a voxslam warning: the command line prints it as one line)."""

__all__ = ["Trajectory", "TrajectoryOrderWarning", "anchor_to_ground_truth"]


@dataclass
class Trajectory:
    """A sequence of timed poses.

    Attributes:
        stamps: (N,) float64 seconds, finite; non-decreasing for :meth:`interpolate`.
        poses: (N, 4, 4) float64 ``world_T_sensor``.
    """

    stamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.stamps = _numbers(self.stamps, "stamps").reshape(-1)
        self.poses = _pose_stack(self.poses)
        if len(self.stamps) != len(self.poses):
            raise TrajectoryError(
                f"trajectory has {len(self.stamps)} stamps but {len(self.poses)} poses"
            )
        if not np.isfinite(self.stamps).all():
            bad = int(np.flatnonzero(~np.isfinite(self.stamps))[0])
            raise TrajectoryError(f"trajectory stamp {bad} is {self.stamps[bad]}: stamps are finite seconds")

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return len(self.stamps)

    def __getitem__(self, item) -> "Trajectory":
        if isinstance(item, (int, np.integer)):
            index = int(item) + len(self) if item < 0 else int(item)
            if not 0 <= index < len(self):
                raise IndexError(f"pose {int(item)} of a trajectory of {len(self)}")
            item = slice(index, index + 1)
        return Trajectory(self.stamps[item], self.poses[item])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) positions in metres."""
        return self.poses[:, :3, 3]

    @property
    def quaternions(self) -> np.ndarray:
        """(N, 4) orientations as xyzw quaternions."""
        return se3.matrix_to_quat(self.poses[:, :3, :3])

    def path_length(self) -> float:
        """Total travelled distance in metres."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def median_period(self) -> float:
        """The median time between successive poses (s), repeated stamps left out; 0 for
        fewer than two distinct stamps."""
        steps = np.diff(self.stamps)
        steps = steps[steps > 0]
        return float(np.median(steps)) if len(steps) else 0.0

    def duration(self) -> float:
        """Time between the first and last stamp in seconds."""
        return float(self.stamps[-1] - self.stamps[0]) if len(self) else 0.0

    @classmethod
    def from_poses(cls, poses, stamps=None) -> "Trajectory":
        """Build from a list/array of 4x4 poses; stamps default to 0, 1, 2, ..."""
        poses = _pose_stack(poses)
        if stamps is None:
            stamps = np.arange(len(poses), dtype=np.float64)
        return cls(np.asarray(stamps, dtype=np.float64), poses)

    def transformed(self, transform: np.ndarray) -> "Trajectory":
        """Left-multiply every pose by ``transform`` (a 4x4 ``new_world_T_world``: change of world frame)."""
        transform = _numbers(transform, "transform")
        if transform.shape != (4, 4):
            raise TrajectoryError(f"transformed() takes a 4x4 new_world_T_world matrix, got shape {transform.shape}")
        return Trajectory(self.stamps.copy(), transform @ self.poses)

    # ----------------------------------------------------------- interpolation
    def interpolate(self, stamps: np.ndarray, *, extrapolate: bool = False) -> "Trajectory":
        """Poses at the given stamps: linear in position, geodesic (slerp) in rotation.

        Stamps outside ``[stamps[0], stamps[-1]]`` raise :class:`TrajectoryError` unless
        ``extrapolate`` is true, in which case they take the nearest end pose.
        """
        query = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if len(self) == 0:
            raise TrajectoryError("cannot interpolate an empty trajectory")
        if len(self) > 1 and np.any(np.diff(self.stamps) < 0):
            bad = int(np.flatnonzero(np.diff(self.stamps) < 0)[0])
            raise TrajectoryError(f"cannot interpolate: the trajectory's stamps go backwards at pose {bad + 1} "
                                  f"({self.stamps[bad]:.6f} -> {self.stamps[bad + 1]:.6f} s); sort the poses by "
                                  "time first (Trajectory.read_tum sorts a file's lines)")
        if not np.isfinite(query).all():
            raise TrajectoryError("cannot interpolate at a non-finite stamp")
        lo, hi = self.stamps[0], self.stamps[-1]
        outside = (query < lo - 1e-9) | (query > hi + 1e-9)
        if np.any(outside) and not extrapolate:
            bad = query[outside][0]
            raise TrajectoryError(
                f"stamp {bad:.6f} s is outside the trajectory's range [{lo:.6f}, {hi:.6f}] s; "
                "pass extrapolate=True to clamp to the end poses"
            )
        if len(self) == 1:
            return Trajectory(query, np.repeat(self.poses, len(query), axis=0))
        q = np.clip(query, lo, hi)
        idx = np.clip(np.searchsorted(self.stamps, q, side="right") - 1, 0, len(self) - 2)
        t0, t1 = self.stamps[idx], self.stamps[idx + 1]
        span = np.where(t1 > t0, t1 - t0, 1.0)
        alpha = np.clip((q - t0) / span, 0.0, 1.0)
        p0, p1 = self.poses[idx], self.poses[idx + 1]
        out = np.tile(np.eye(4), (len(q), 1, 1))
        out[:, :3, 3] = p0[:, :3, 3] + alpha[:, None] * (p1[:, :3, 3] - p0[:, :3, 3])
        out[:, :3, :3] = se3.slerp_rotation(p0[:, :3, :3], p1[:, :3, :3], alpha)
        return Trajectory(query, out)

    # ------------------------------------------------------------------ TUM I/O
    @classmethod
    def read_tum(cls, path: str | Path) -> "Trajectory":
        """Read a TUM file; a malformed line raises :class:`TrajectoryError` naming it.

        Lines out of time order are sorted by timestamp (stable; a :class:`TrajectoryOrderWarning`
        says so: path length, RPE and drift follow the time order). A timestamp on more than
        one line (real ground truth has them) is kept, with the same warning.
        """
        rows = _read_numeric_rows(path, expected=(8,), fmt="TUM (timestamp tx ty tz qx qy qz qw)")
        if not rows:
            raise TrajectoryError(f"{path}: no poses found (expected TUM lines 'timestamp tx ty tz qx qy qz qw')")
        data = np.array(rows)
        stamps, counts = np.unique(data[:, 0], return_counts=True)
        if np.any(counts > 1):
            dup = stamps[counts > 1]
            warnings.warn(f"{path}: {len(dup)} timestamp(s) appear on more than one line (first: {dup[0]:.9f} s); "
                          "kept every line, as evo does (association by time picks one of them)",
                          TrajectoryOrderWarning, stacklevel=2)
        if np.any(np.diff(data[:, 0]) < 0):
            warnings.warn(f"{path}: lines are not in time order; sorted them by timestamp", TrajectoryOrderWarning,
                          stacklevel=2)
            data = data[np.argsort(data[:, 0], kind="stable")]
        poses = np.tile(np.eye(4), (len(data), 1, 1))
        poses[:, :3, 3] = data[:, 1:4]
        try:
            poses[:, :3, :3] = se3.quat_to_matrix(data[:, 4:8])
        except Exception as exc:
            raise TrajectoryError(f"{path}: {exc}") from None
        return cls(data[:, 0], poses)

    def to_tum_string(self) -> str:
        quats = self.quaternions
        lines = [
            f"{t:.9f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
            for t, p, q in zip(self.stamps, self.positions, quats)
        ]
        return "\n".join(lines) + ("\n" if lines else "")

    def write_tum(self, path: str | Path) -> None:
        """Write in TUM format (atomically); refuses, before touching ``path``, poses that
        :meth:`read_tum` would refuse (non-finite) or could not give back (not rigid)."""
        self._check_writable(path)
        atomic_write_text(path, self.to_tum_string())

    def _check_writable(self, path) -> None:
        if not np.isfinite(self.poses).all():
            bad = int(np.flatnonzero(~np.isfinite(self.poses.reshape(len(self), -1)).all(axis=1))[0])
            raise TrajectoryError(f"{path}: not written: pose {bad} holds NaN or infinite values")
        bad = se3.first_non_rigid(self.poses, rotation_tol=se3.USER_ROTATION_TOL)
        if bad is not None:
            raise TrajectoryError(f"{path}: not written: pose {bad} is not a rigid transform (orthonormal rotation, "
                                  f"det +1, last row 0 0 0 1): {np.round(self.poses[bad], 6).tolist()}")

    # ---------------------------------------------------------------- KITTI I/O
    @classmethod
    def read_kitti(cls, path: str | Path, times: str | Path | None = None) -> "Trajectory":
        """Read a KITTI pose file (12 numbers per line); stamps from ``times`` or 0..N-1."""
        rows = _read_numeric_rows(path, expected=(12,), fmt="KITTI (12 numbers, row-major 3x4)")
        if not rows:
            raise TrajectoryError(f"{path}: no poses found (expected KITTI lines of 12 numbers)")
        data = np.array(rows).reshape(-1, 3, 4)
        poses = np.tile(np.eye(4), (len(data), 1, 1))
        poses[:, :3, :] = data
        if times is not None:
            stamps = np.array([r[0] for r in _read_numeric_rows(times, expected=(1,), fmt="one time per line")])
            if len(stamps) != len(poses):
                raise TrajectoryError(f"{times}: {len(stamps)} times for {len(poses)} poses in {path}")
        else:
            stamps = np.arange(len(poses), dtype=np.float64)
        return cls(stamps, poses)

    def to_kitti_string(self) -> str:
        lines = [" ".join(f"{v:.9e}" for v in pose[:3, :].reshape(-1)) for pose in self.poses]
        return "\n".join(lines) + ("\n" if lines else "")

    def write_kitti(self, path: str | Path) -> None:
        """Write in KITTI format (atomically); stamps are not stored. Refuses what
        :meth:`write_tum` refuses."""
        self._check_writable(path)
        atomic_write_text(path, self.to_kitti_string())

    @classmethod
    def read(cls, path: str | Path) -> "Trajectory":
        """Read TUM or KITTI, decided by the number of columns of the first data line."""
        path = Path(path)
        if kind := special_file_kind(path):
            raise TrajectoryError(f"{path}: is {kind}, not a trajectory file; save the poses as a TUM or KITTI "
                                  "text file")
        try:
            is_file = path.is_file()
        except OSError as exc:   # a name longer than the file system takes
            raise TrajectoryError(f"{path}: cannot read this path: {exc.strerror or exc}") from None
        if not is_file:
            raise TrajectoryError(f"{path}: no such trajectory file")
        with open(path, encoding="utf-8-sig", errors="replace") as handle:   # -sig: a byte-order mark is no number
            for line in handle:
                parts = line.split("#", 1)[0].replace(",", " ").split()   # "# ..." to the line's end is a comment
                if parts:
                    if len(parts) == 12:
                        return cls.read_kitti(path)
                    if len(parts) == 8:
                        return cls.read_tum(path)
                    raise TrajectoryError(f"{path}: its first pose line has {len(parts)} numbers; a trajectory file is "
                                          "TUM (8 a line: timestamp tx ty tz qx qy qz qw) or KITTI (12 a line: a "
                                          f"row-major 3x4 world_T_sensor): {line.strip()[:80]!r}")
        raise TrajectoryError(f"{path}: file holds no poses")


def _read_numeric_rows(path, expected: tuple[int, ...], fmt: str) -> list[list[float]]:
    path = Path(path)
    if not path.is_file():
        raise TrajectoryError(f"{path}: no such file")
    rows: list[list[float]] = []
    with open(path, encoding="utf-8-sig", errors="replace") as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.split("#", 1)[0].strip()   # a comment line, or a comment after the numbers (as evo reads)
            if not text:
                continue
            parts = text.replace(",", " ").split()
            if len(parts) not in expected:
                raise TrajectoryError(
                    f"{path}, line {lineno}: expected {' or '.join(map(str, expected))} numbers "
                    f"for {fmt}, got {len(parts)}: {text[:80]!r}"
                )
            try:
                values = [float(v) for v in parts]
            except ValueError:
                raise TrajectoryError(f"{path}, line {lineno}: not a number in {text[:80]!r} ({fmt})") from None
            if not all(np.isfinite(values)):
                raise TrajectoryError(f"{path}, line {lineno}: non-finite value in {text[:80]!r}")
            rows.append(values)
    return rows


def anchor_to_ground_truth(estimate: Trajectory, ground_truth: Trajectory) -> np.ndarray:
    """``world_T_est``: the transform that puts the estimate's first pose on the ground truth's.

    The localizer starts at the identity; this is the only ground-truth information used to
    express its map in the world frame (map metrics). Trajectory metrics use their own
    alignment (Umeyama, see :mod:`voxslam.validation.metrics`).
    """
    return ground_truth.poses[0] @ se3.inverse(estimate.poses[0])


def _numbers(values, what: str) -> np.ndarray:
    """``values`` as a float64 array; text or ``None`` (an object array: numpy turns ``None``
    into NaN without a word) is a :class:`TrajectoryError` naming ``what``."""
    raw = np.asarray(values)
    if raw.dtype.kind in "USV":
        raise TrajectoryError(f"{what} must be numbers, got text ({raw.ravel()[0]!r} among them)")
    if raw.dtype == object:   # numbers held as objects are fine; None (numpy: NaN), text or a bool is not
        for v in raw.ravel():
            if v is None or isinstance(v, (str, bytes, bool, np.bool_)):
                raise TrajectoryError(f"{what} must be numbers, got {type(v).__name__} {v!r} among them")
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what} must be numbers ({exc})") from None


def _pose_stack(poses) -> np.ndarray:
    """(N, 4, 4) float64 from (N, 4, 4), one (4, 4) pose or an empty sequence; any other shape is
    refused (reshaping it would scramble the numbers into other poses)."""
    arr = _numbers(poses, "poses")
    if arr.size == 0:
        return arr.reshape(0, 4, 4)
    if arr.shape == (4, 4):
        return arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        hint = (": 3x4 (KITTI) poses need their last row 0 0 0 1 appended (Trajectory.read_kitti reads such a file)"
                if arr.shape[-2:] == (3, 4) or (arr.ndim == 2 and arr.shape[1] == 12) else "")
        raise TrajectoryError(f"poses must be (N, 4, 4) world_T_sensor matrices, got shape {arr.shape}{hint}")
    return arr
