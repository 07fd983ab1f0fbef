"""KITTI-style drift: relative errors over path segments of fixed length.

The KITTI odometry devkit definition (``evaluate_odometry.cpp``):

1. ``dist[i]``: path length of the *reference* from frame 0 to frame i (sum of the distances
   between consecutive reference positions).
2. For every ``first`` frame in ``0, step, 2 step, ...`` (devkit: ``step_size = 10``) and
   every length ``L`` (devkit: 100, 200, ..., 800 m), ``last`` is the first frame with
   ``dist[last] > dist[first] + L``; no such frame means the segment is skipped.
3. ``pose_error = inv(inv(P_first) P_last) @ inv(Q_first) Q_last`` (P estimate,
   Q reference); the segment's errors are ``t_err = ||t(pose_error)|| / L`` (fraction) and
   ``r_err = acos(clip((trace(R(pose_error)) - 1) / 2, -1, 1)) / L`` (rad/m).
4. The reported averages are plain means over all segments of all lengths
   (``saveStats``); the per-length curves average the segments of each length and show a
   length only with at least 3 segments (``saveErrorPlots``).

Here translational drift is reported in percent (``100 t_err``) and rotational drift in
deg/m (``r_err * 180 / pi``; the devkit's plots use 57.3) and deg/100 m, as means (the
devkit's numbers) and medians. Like the devkit, the rotation angle comes from
``acos`` of the trace, which resolves only ~1e-8 rad near zero (an error-free estimate can
show ~1e-6 deg/m on metre-long segments). The computation is in float64 (the devkit stores distances and
errors in float32, which can move a segment end by one frame in rare ties).

Lengths longer than the path produce no segments (as in the devkit); their per-length
entries hold ``count = 0`` and NaN. If *no* length fits, :class:`MetricsError` is raised
with the path length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...core.errors import MetricsError
from ._inputs import as_poses, check_align, check_same_length
from .alignment import apply_alignment, umeyama_alignment

__all__ = ["KITTI_LENGTHS", "KITTI_STEP", "DriftResult", "LengthDrift", "kitti_drift", "auto_drift_lengths", "reference_distances"]

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP = 10
RAD2DEG = 180.0 / np.pi


@dataclass(frozen=True)
class LengthDrift:
    """Drift averaged over the segments of one length (devkit ``*_tl`` / ``*_rl`` curves).

    ``trans_pct`` and ``rot_deg_per_m`` are NaN when fewer than ``min_segments`` segments of
    this length exist (the devkit leaves such lengths out of its plots).
    """

    length: float
    count: int
    trans_pct: float
    rot_deg_per_m: float
    trans_median_pct: float
    rot_median_deg_per_m: float

    @property
    def rot_deg_per_100m(self) -> float:
        return 100.0 * self.rot_deg_per_m


@dataclass(frozen=True)
class DriftResult:
    """KITTI-style drift over all segments.

    Attributes:
        trans_pct: mean translational drift over all segments (%), the devkit's ``t_err``.
        rot_deg_per_m: mean rotational drift (deg/m), the devkit's ``r_err`` in degrees.
        trans_median_pct, rot_median_deg_per_m: medians over all segments.
        per_length: one :class:`LengthDrift` per requested length, in the given order.
        first_frame, last_frame: (S,) segment start and end indices.
        segment_length: (S,) the nominal length L of each segment (m).
        t_err: (S,) translation error / L (fraction); ``r_err``: (S,) rotation error / L (rad/m).
        lengths, step: the parameters used; path_length: the reference's path length (m).
    """

    trans_pct: float
    rot_deg_per_m: float
    trans_median_pct: float
    rot_median_deg_per_m: float
    per_length: tuple[LengthDrift, ...] = field(repr=False)
    first_frame: np.ndarray = field(repr=False)
    last_frame: np.ndarray = field(repr=False)
    segment_length: np.ndarray = field(repr=False)
    t_err: np.ndarray = field(repr=False)
    r_err: np.ndarray = field(repr=False)
    lengths: tuple[float, ...] = ()
    step: int = KITTI_STEP
    path_length: float = 0.0

    @property
    def rot_deg_per_100m(self) -> float:
        return 100.0 * self.rot_deg_per_m

    @property
    def segments(self) -> int:
        return len(self.t_err)


def reference_distances(poses: np.ndarray) -> np.ndarray:
    """(N,) devkit ``trajectoryDistances``: cumulative path length of the poses (m)."""
    pos = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    d = pos[:-1] - pos[1:]
    steps = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return np.concatenate(([0.0], np.cumsum(steps)))


def auto_drift_lengths(path_length: float) -> tuple[float, ...]:
    """KITTI's eight lengths scaled by a power of ten to fit the path.

    ``(1..8) * 10**k`` m with the largest integer ``k <= 2`` such that ``8 * 10**k`` does not
    exceed the path length: 100..800 m for a KITTI drive, 1..8 m for a 10 m indoor walk,
    0.1..0.8 m for a 3 m one.
    """
    if not path_length > 0:
        raise MetricsError(f"cannot choose drift segment lengths for a path of {path_length} m")
    k = min(2, int(np.floor(np.log10(path_length / 8.0))))
    return tuple(float(np.round(m * 10.0**k, 12)) for m in range(1, 9))


def kitti_drift(
    est_poses,
    ref_poses,
    lengths=KITTI_LENGTHS,
    step: int = KITTI_STEP,
    align: str = "none",
    min_segments: int = 3,
) -> DriftResult:
    """KITTI odometry devkit drift of an estimate against its reference (see module doc).

    Args:
        est_poses, ref_poses: associated (N, 4, 4) ``world_T_sensor`` poses or Trajectories.
        lengths: segment lengths in metres (KITTI: 100..800; e.g. ``(1, 2, 3, 4, 5)`` indoors).
        step: a segment starts every ``step`` frames (KITTI: 10, one second at 10 Hz).
        align: ``"none"`` (the devkit), or ``"se3"``/``"sim3"`` to Umeyama-align the
            estimate first (only Sim(3) changes the result: it corrects the scale).
        min_segments: per-length averages need this many segments (devkit: 3), else NaN.

    Raises:
        MetricsError: different lengths, NaN poses, bad lengths/step, or no segment fits in
        the reference path (the message gives its length).
    """
    mode = check_align(align)
    est = as_poses(est_poses, "estimate")
    ref = as_poses(ref_poses, "reference")
    check_same_length(est, ref)
    lens = tuple(float(v) for v in np.atleast_1d(np.asarray(lengths, dtype=np.float64)))
    if not lens or not all(np.isfinite(v) and v > 0 for v in lens):
        raise MetricsError(f"drift lengths must be positive metres, got {lengths}")
    if len(set(lens)) != len(lens):
        raise MetricsError(f"drift lengths must be distinct, got {lengths}")
    if int(step) != step or step < 1:
        raise MetricsError(f"drift step must be a positive integer number of frames, got {step}")
    step = int(step)
    if mode != "none":
        rot, trans, scale = umeyama_alignment(est[:, :3, 3], ref[:, :3, 3], with_scale=(mode == "sim3"))
        est = apply_alignment(est, rot, trans, scale)

    dist = reference_distances(ref)
    n = len(ref)
    starts = np.arange(0, n, step)
    firsts, lasts, seg_len = [], [], []
    for length in lens:  # devkit loops start-major; segment order is irrelevant to the means
        last = np.searchsorted(dist, dist[starts] + length, side="right")  # first dist > d0 + L
        ok = last < n
        firsts.append(starts[ok])
        lasts.append(last[ok])
        seg_len.append(np.full(int(ok.sum()), length))
    first = np.concatenate(firsts).astype(np.intp)
    last = np.concatenate(lasts).astype(np.intp)
    seg = np.concatenate(seg_len)
    order = np.lexsort((np.concatenate([np.full(len(f), k) for k, f in enumerate(firsts)]), first))
    first, last, seg = first[order], last[order], seg[order]
    if len(first) == 0:
        raise MetricsError(
            f"no drift segment fits: the reference path is {dist[-1]:.3f} m long "
            f"({n} poses) but the shortest segment length is {min(lens)} m; pass shorter "
            "lengths (e.g. metrics.auto_drift_lengths(path_length))"
        )

    delta_ref = np.linalg.inv(ref[first]) @ ref[last]
    delta_est = np.linalg.inv(est[first]) @ est[last]
    pose_error = np.linalg.inv(delta_est) @ delta_ref
    cos = 0.5 * (pose_error[:, 0, 0] + pose_error[:, 1, 1] + pose_error[:, 2, 2] - 1.0)
    r_err = np.arccos(np.clip(cos, -1.0, 1.0)) / seg
    t_err = np.linalg.norm(pose_error[:, :3, 3], axis=1) / seg

    per_length = []
    for length in lens:
        sel = seg == length
        count = int(sel.sum())
        enough = count >= max(1, min_segments)
        per_length.append(
            LengthDrift(
                length=length,
                count=count,
                trans_pct=float(100.0 * t_err[sel].mean()) if enough else float("nan"),
                rot_deg_per_m=float(RAD2DEG * r_err[sel].mean()) if enough else float("nan"),
                trans_median_pct=float(100.0 * np.median(t_err[sel])) if enough else float("nan"),
                rot_median_deg_per_m=float(RAD2DEG * np.median(r_err[sel])) if enough else float("nan"),
            )
        )
    return DriftResult(
        trans_pct=float(100.0 * t_err.mean()),
        rot_deg_per_m=float(RAD2DEG * r_err.mean()),
        trans_median_pct=float(100.0 * np.median(t_err)),
        rot_median_deg_per_m=float(RAD2DEG * np.median(r_err)),
        per_length=tuple(per_length),
        first_frame=first,
        last_frame=last,
        segment_length=seg,
        t_err=t_err,
        r_err=r_err,
        lengths=lens,
        step=step,
        path_length=float(dist[-1]),
    )
