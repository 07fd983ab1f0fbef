"""Absolute and relative trajectory errors (ATE, RPE), as evo's ``evo_ape`` and ``evo_rpe``.

Both take *associated* trajectories: estimate pose ``i`` belongs with reference pose ``i``
(see :mod:`.association`). Poses are ``world_T_sensor`` 4x4 matrices; errors are in metres
and degrees.

- ATE (``evo_ape --pose_relation trans_part [--align [--correct_scale]]``): the estimate is
  aligned to the reference by Umeyama on the positions, and the per-frame error is the
  distance between aligned estimated and reference positions.
- RPE (``evo_rpe`` with ``trans_part`` and ``angle_deg``): for a pair ``(i, j)`` the error
  motion is ``E = inv(inv(Q_i) Q_j) @ inv(P_i) P_j`` (Q reference, P estimate, TUM RGB-D
  benchmark notation); its translation norm (m) and rotation angle (deg) are the errors.
  Pairs are selected on the (aligned) estimate, as evo does by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ...core import se3
from ...core.errors import MetricsError
from ._inputs import as_poses, as_positions, check_align, check_same_length
from .alignment import align_positions, alignment_matrix, apply_alignment, umeyama_alignment

__all__ = [
    "ErrorStats",
    "AteResult",
    "RpeResult",
    "ate",
    "rpe",
    "rpe_pairs",
    "accumulated_distances",
]


@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of a non-empty error vector (evo's set; ``std`` is population).

    Attributes:
        errors: (K,) the errors themselves, in the unit of the metric.
        rmse: ``sqrt(mean(errors**2))``.
        mean, median, std, max, min: the usual statistics (``std`` with ddof=0).
        sse: sum of squared errors.
    """

    errors: np.ndarray = field(repr=False)
    rmse: float
    mean: float
    median: float
    std: float
    max: float
    min: float
    sse: float

    @classmethod
    def from_errors(cls, errors) -> "ErrorStats":
        e = np.asarray(errors, dtype=np.float64).reshape(-1)
        if len(e) == 0:
            raise MetricsError("no errors to summarise (empty error vector)")
        sq = e**2
        return cls(
            errors=e,
            rmse=float(np.sqrt(np.mean(sq))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            max=float(np.max(e)),
            min=float(np.min(e)),
            sse=float(np.sum(sq)),
        )

    @property
    def count(self) -> int:
        return len(self.errors)

    def as_dict(self) -> dict[str, float]:
        """The statistics (not the error vector) as plain floats."""
        return {k: getattr(self, k) for k in ("rmse", "mean", "median", "std", "max", "min", "sse")}


@dataclass(frozen=True)
class AteResult(ErrorStats):
    """Absolute trajectory error (translation part), metres.

    Attributes (besides :class:`ErrorStats`, whose ``errors`` are per-frame distances, m):
        align: ``"se3"``, ``"sim3"`` or ``"none"``.
        rotation, translation, scale: the alignment ``ref ~ s R est + t`` (identity for none).
        transform: the same as a 4x4 Sim(3) matrix ``[[s R, t], [0, 1]]``.
        aligned_positions: (N, 3) estimated positions after alignment (m, reference frame).
    """

    align: str = "se3"
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3), repr=False)
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    scale: float = 1.0
    transform: np.ndarray = field(default_factory=lambda: np.eye(4), repr=False)
    aligned_positions: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over pose pairs.

    Attributes:
        translation: statistics of the translation errors ``||t(E)||`` (m).
        rotation: statistics of the rotation errors ``angle(R(E))`` (deg).
        pairs: (K, 2) index pairs ``(i, j)`` into the associated trajectories.
        delta, unit: the pair spacing (``unit`` is ``"frames"`` or ``"m"``).
        all_pairs: whether every start index was used (else consecutive, non-overlapping pairs).
        align, scale: the alignment applied to the estimate before pairing.
    """

    translation: ErrorStats
    rotation: ErrorStats
    pairs: np.ndarray = field(repr=False)
    delta: float
    unit: str
    all_pairs: bool
    align: str = "none"
    scale: float = 1.0


def _align(est_pos: np.ndarray, ref_pos: np.ndarray, mode: str, n_align: int | None):
    if mode == "none":
        return np.eye(3), np.zeros(3), 1.0
    src, dst = est_pos, ref_pos
    if n_align is not None:
        if isinstance(n_align, bool) or not isinstance(n_align, (int, np.integer)) or n_align < 1:
            raise MetricsError(f"n_align must be a positive whole number of poses, got {n_align!r}")
        src, dst = est_pos[:n_align], ref_pos[:n_align]
    return umeyama_alignment(src, dst, with_scale=(mode == "sim3"))


def ate(est_poses, ref_poses, align: str = "se3", n_align: int | None = None) -> AteResult:
    """Absolute trajectory error of the translation part (evo: ``evo_ape ... -a [-s]``).

    Args:
        est_poses: estimate, a :class:`~voxslam.core.trajectory.Trajectory`, (N, 4, 4) poses or
            (N, 3) positions (m).
        ref_poses: reference of the same length, associated pose-by-pose.
        align: ``"se3"`` (Umeyama rigid, evo ``--align``), ``"sim3"`` (with scale, evo
            ``--align --correct_scale``) or ``"none"``.
        n_align: align on the first ``n_align`` poses only (evo ``--n_to_align``); all by default.

    Returns:
        :class:`AteResult` with per-frame errors (m) and statistics.

    Raises:
        MetricsError: different lengths, NaN poses, < 3 poses or degenerate motion for alignment.
    """
    mode = check_align(align)
    est = as_positions(est_poses, "estimate")
    ref = as_positions(ref_poses, "reference")
    check_same_length(est, ref)
    rot, trans, scale = _align(est, ref, mode, n_align)
    aligned = est if mode == "none" else align_positions(est, rot, trans, scale)
    errors = np.linalg.norm(aligned - ref, axis=1)
    stats = ErrorStats.from_errors(errors)
    return AteResult(
        **{k: getattr(stats, k) for k in ("errors", "rmse", "mean", "median", "std", "max", "min", "sse")},
        align=mode,
        rotation=rot,
        translation=trans,
        scale=float(scale),
        transform=alignment_matrix(rot, trans, scale),
        aligned_positions=aligned,
    )


def accumulated_distances(positions: np.ndarray) -> np.ndarray:
    """(N,) path length from the first position to each position (m), starting at 0."""
    pos = np.asarray(positions, dtype=np.float64)
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(pos[:-1] - pos[1:], axis=1))))


def _unit(unit: str) -> str:
    u = str(unit).lower()
    if u in ("frames", "frame", "f"):
        return "frames"
    if u in ("m", "meters", "metres", "meter", "metre"):
        return "m"
    raise MetricsError(f"RPE unit={unit!r}: use 'frames' or 'm'")


def rpe_pairs(poses, delta: float = 1, unit: str = "frames", all_pairs: bool = False, rel_tol: float = 0.1) -> np.ndarray:
    """Index pairs ``(i, j)`` for the RPE, evo's ``filters.filter_pairs_by_index/_by_path``.

    - frames, consecutive: starts ``0, delta, 2 delta, ...``, each pair to the next start.
    - frames, all pairs: ``(i, i + delta)`` for every ``i``.
    - metres, consecutive: walk the path, close a pair as soon as the travelled distance since
      its start is ``>= delta``; the next pair starts there.
    - metres, all pairs: for every ``i`` the ``j > i`` whose path distance from ``i`` is
      nearest to ``delta`` (first one on ties), kept when within ``rel_tol * delta``.

    Args:
        poses: (N, 4, 4) poses (or (N, 3) positions) the pairs are selected on.

    Returns:
        (K, 2) int array; K may be 0.
    """
    unit = _unit(unit)
    pos = as_positions(poses, "poses")
    n = len(pos)
    if unit == "frames":
        if float(delta) != int(delta) or int(delta) < 1:
            raise MetricsError(f"RPE delta in frames must be a positive integer, got {delta}")
        d = int(delta)
        if all_pairs:
            starts = np.arange(max(n - d, 0))
            return np.stack([starts, starts + d], axis=1).astype(np.intp)
        ids = np.arange(0, n, d)
        return np.stack([ids[:-1], ids[1:]], axis=1).astype(np.intp)
    if not delta > 0:
        raise MetricsError(f"RPE delta in metres must be > 0, got {delta}")
    if not (np.isfinite(rel_tol) and 0 < rel_tol <= 1):
        raise MetricsError(f"rel_tol must be a fraction of delta in (0, 1], got {rel_tol!r}")
    if all_pairs:
        dist = accumulated_distances(pos)
        tol = delta * rel_tol
        pairs = []
        for i in range(n - 1):
            ahead = dist[i + 1 :] - dist[i]
            gap = np.abs(ahead - delta)
            k = int(np.argmin(gap))
            if gap[k] <= tol:
                pairs.append((i, k + i + 1))
        return np.array(pairs, dtype=np.intp).reshape(-1, 2)
    ids = [0]
    path = 0.0
    for i in range(1, n):
        path += float(np.linalg.norm(pos[i] - pos[i - 1]))
        if path >= delta:
            ids.append(i)
            path = 0.0
    ids = np.asarray(ids, dtype=np.intp)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def rotation_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """Rotation angles (deg) of (K, 3, 3) matrices via the rotation vector (accurate near 0)."""
    if len(rotations) == 0:
        return np.zeros(0)
    return np.degrees(np.abs(Rotation.from_matrix(rotations).magnitude()))


def rpe(
    est_poses,
    ref_poses,
    delta: float = 1,
    unit: str = "frames",
    all_pairs: bool = False,
    align: str = "none",
    rel_tol: float = 0.1,
    pairs_from: str = "est",
) -> RpeResult:
    """Relative pose error, translation (m) and rotation angle (deg), as ``evo_rpe``.

    Args:
        est_poses, ref_poses: associated trajectories ((N, 4, 4) poses or Trajectory).
        delta: pair spacing, in frames (integer) or metres of travelled path.
        unit: ``"frames"`` or ``"m"``.
        all_pairs: every start index instead of consecutive pairs.
        align: align the estimate first (``"se3"``, ``"sim3"`` or ``"none"``, evo ``-a [-s]``);
            SE(3) alignment leaves the RPE unchanged, Sim(3) rescales its translations.
        rel_tol: for metres with ``all_pairs``, accepted |path - delta| as a fraction of delta.
        pairs_from: select the pairs on the ``"est"`` (evo's default) or the ``"ref"`` path.

    Raises:
        MetricsError: different lengths, NaN poses, bad delta, or a delta giving no pairs.
    """
    mode = check_align(align)
    est = as_poses(est_poses, "estimate")
    ref = as_poses(ref_poses, "reference")
    check_same_length(est, ref)
    scale = 1.0
    if mode != "none":
        rot, trans, scale = _align(est[:, :3, 3], ref[:, :3, 3], mode, None)
        est = apply_alignment(est, rot, trans, scale)
    if pairs_from not in ("est", "ref"):
        raise MetricsError(f"pairs_from={pairs_from!r}: use 'est' or 'ref'")
    pairs = rpe_pairs(est if pairs_from == "est" else ref, delta, unit, all_pairs, rel_tol)
    if len(pairs) == 0:
        path = accumulated_distances((est if pairs_from == "est" else ref)[:, :3, 3])[-1]
        raise MetricsError(
            f"RPE with delta={delta} {_unit(unit)} found no pose pairs in {len(est)} poses "
            f"({path:.3f} m of the {'estimated' if pairs_from == 'est' else 'reference'} path, on which the "
            f"pairs are chosen, as evo does); use a smaller delta"
        )
    i, j = pairs[:, 0], pairs[:, 1]
    ref_rel = se3.inverse(ref[i]) @ ref[j]
    est_rel = se3.inverse(est[i]) @ est[j]
    err = se3.inverse(ref_rel) @ est_rel
    return RpeResult(
        translation=ErrorStats.from_errors(np.linalg.norm(err[:, :3, 3], axis=1)),
        rotation=ErrorStats.from_errors(rotation_angles_deg(err[:, :3, :3])),
        pairs=pairs,
        delta=float(delta),
        unit=_unit(unit),
        all_pairs=bool(all_pairs),
        align=mode,
        scale=float(scale),
    )
