"""Timestamp association of an estimated and a reference trajectory.

Same semantics as evo's ``evo.core.sync.associate_trajectories`` (nearest-time method),
called by ``evo_ape``/``evo_rpe`` as ``associate(traj_ref, traj_est, max_diff, offset)``:

- The trajectory with fewer poses is the "short" one (the estimate when both have the same
  number); each of its stamps is matched to the nearest stamp of the long one, so none of the
  short trajectory's poses is lost. A long pose may be matched more than once.
- ``offset`` (s) is added to the estimate's stamps before matching (evo's ``--t_offset``).
- A match is kept when ``|t_short - t_long| <= max_diff``. When the long stamps are sorted,
  the later neighbour wins only if strictly closer (the earlier one wins ties); when they are
  not sorted, the first stamp of minimal distance is used.
- Pairs come out in the order of the short trajectory.
"""

from __future__ import annotations

import numpy as np

from ...core.errors import MetricsError
from ...core.trajectory import Trajectory

__all__ = ["associate", "associate_trajectories"]


def _stamps(value, name: str) -> np.ndarray:
    stamps = np.asarray(value.stamps if isinstance(value, Trajectory) else value, dtype=np.float64)
    if stamps.ndim != 1:
        raise MetricsError(f"{name}: expected a 1-D array of timestamps in seconds, got shape {stamps.shape}")
    if len(stamps) == 0:
        raise MetricsError(f"{name}: no timestamps (empty trajectory)")
    if not np.isfinite(stamps).all():
        bad = int(np.flatnonzero(~np.isfinite(stamps))[0])
        raise MetricsError(f"{name}: timestamp {bad} is NaN or infinite")
    return stamps


def _match(short: np.ndarray, long: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's ``matching_time_indices(short, long, max_diff)`` (offset already applied)."""
    if not np.all(np.diff(long) >= 0):
        # Unsorted: linear search, first index of minimal |difference|.
        best = np.empty(len(short), dtype=np.intp)
        gap = np.empty(len(short))
        for start in range(0, len(short), 256):  # chunks bound the memory of the diff matrix
            diffs = np.abs(long[None, :] - short[start : start + 256, None])
            best[start : start + 256] = np.argmin(diffs, axis=1)
            gap[start : start + 256] = diffs[np.arange(len(diffs)), best[start : start + 256]]
        keep = gap <= max_diff
        return np.flatnonzero(keep), best[keep]
    inside = (short >= long[0] - max_diff) & (short <= long[-1] + max_diff)
    idx = np.minimum(np.searchsorted(long, short, side="right"), len(long) - 1)
    diff_ub = long[idx] - short
    diff_lb = np.where(idx > 0, short - long[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    keep = inside & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.flatnonzero(keep), best[keep]


def associate(stamps_est, stamps_ref, max_diff: float = 0.01, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pair estimated and reference poses by nearest timestamp.

    Args:
        stamps_est: (N,) estimate stamps in seconds (or a :class:`Trajectory`).
        stamps_ref: (M,) reference stamps in seconds (or a :class:`Trajectory`).
        max_diff: largest accepted time difference in seconds (evo's ``--t_max_diff``).
        offset: seconds added to the estimate's stamps before matching (evo's ``--t_offset``).

    Returns:
        ``(idx_est, idx_ref)``: integer arrays of equal length; ``est[idx_est[k]]`` belongs
        with ``ref[idx_ref[k]]``.

    Raises:
        MetricsError: when no pair is within ``max_diff``.
    """
    est = _stamps(stamps_est, "estimate stamps")
    ref = _stamps(stamps_ref, "reference stamps")
    if not max_diff >= 0:
        raise MetricsError(f"max_diff must be >= 0 seconds, got {max_diff}")
    est_longer = len(est) > len(ref)
    if est_longer:  # ref is the short one; the estimate's stamps get the offset
        idx_ref, idx_est = _match(ref, est + offset, max_diff)
    else:  # the estimate is the short one; shift the reference the other way
        idx_est, idx_ref = _match(est, ref + (-offset), max_diff)
    if len(idx_est) == 0:
        raise MetricsError(
            f"no matching timestamps between the estimate ({len(est)} stamps, "
            f"{est[0]:.6f}..{est[-1]:.6f} s) and the reference ({len(ref)} stamps, "
            f"{ref[0]:.6f}..{ref[-1]:.6f} s) with max_diff={max_diff} s and offset={offset} s; "
            "check that both use the same clock, or shift the estimate's stamps with --t-offset S "
            "(Python: offset=S) or widen the tolerance with --max-diff S (Python: max_diff=S), or pair "
            "poses by line with --association index (Python: association='index')"
        )
    return idx_est.astype(np.intp), idx_ref.astype(np.intp)


def associate_trajectories(
    est: Trajectory, ref: Trajectory, max_diff: float = 0.01, offset: float = 0.0
) -> tuple[Trajectory, Trajectory]:
    """The associated sub-trajectories ``(est[idx_est], ref[idx_ref])`` (see :func:`associate`)."""
    idx_est, idx_ref = associate(est, ref, max_diff=max_diff, offset=offset)
    return (
        Trajectory(est.stamps[idx_est], est.poses[idx_est]),
        Trajectory(ref.stamps[idx_ref], ref.poses[idx_ref]),
    )
