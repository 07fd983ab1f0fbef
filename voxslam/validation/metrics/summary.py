"""One-call summaries for results folders: plain dicts with unit-suffixed keys."""

from __future__ import annotations

import numpy as np

from ...core.errors import MetricsError
from ...core.trajectory import Trajectory
from .association import associate
from .drift import KITTI_STEP, auto_drift_lengths, kitti_drift, reference_distances
from .map_errors import DEFAULT_PERCENTILES, ChamferResult, chamfer, error_percentiles, fscore_from_distances
from .trajectory_errors import ate, rpe

__all__ = ["evaluate_trajectory", "evaluate_map", "tau_key"]


def tau_key(tau: float) -> str:
    """JSON key of a tolerance: ``0.05 -> "0.05"``, ``0.2 -> "0.2"``."""
    return f"{float(tau):g}"


def evaluate_trajectory(
    est: Trajectory,
    ref: Trajectory,
    *,
    association: str = "stamps",
    max_diff: float = 0.01,
    offset: float = 0.0,
    align: str = "se3",
    rpe_delta: float = 1,
    rpe_unit: str = "frames",
    drift_lengths="auto",
    drift_step: int = KITTI_STEP,
) -> dict:
    """ATE, RPE and KITTI drift of ``est`` against ``ref`` as a flat dict.

    Args:
        est, ref: trajectories (stamps in s, ``world_T_sensor`` poses).
        association: ``"stamps"`` (nearest stamp within ``max_diff`` s after adding
            ``offset`` s to the estimate, as evo) or ``"index"`` (pose i with pose i; the
            trajectories must have equal length).
        align: alignment of the estimate for all three metrics (``"se3"``, ``"sim3"``, ``"none"``).
        rpe_delta, rpe_unit: RPE pair spacing (consecutive pairs).
        drift_lengths: segment lengths (m), or ``"auto"`` (or None) for :func:`auto_drift_lengths` of the
            reference path (100..800 m on a KITTI drive, 0.1..0.8 m on a 3 m walk).
        drift_step: drift segments start every ``drift_step`` associated frames.

    Returns:
        dict with ``frames_associated``, ``align``, ``align_scale``, ``ate_rmse_m``,
        ``ate_mean_m``, ``ate_median_m``, ``ate_std_m``, ``ate_min_m``, ``ate_max_m``,
        ``rpe_trans_rmse_m``, ``rpe_trans_mean_m``, ``rpe_trans_median_m``,
        ``rpe_trans_max_m``, ``rpe_rot_rmse_deg``, ``rpe_rot_mean_deg``,
        ``rpe_rot_median_deg``, ``rpe_rot_max_deg``, ``rpe_delta``, ``rpe_unit``,
        ``path_length_m``, ``drift_trans_pct``, ``drift_rot_deg_per_m``,
        ``drift_rot_deg_per_100m``, ``drift_trans_median_pct``, ``drift_rot_median_deg_per_m``,
        ``drift_lengths_m``, ``drift_segments``, ``drift_step`` and ``warnings`` (a list).
        When the path is too short for any drift segment, the drift values are NaN and
        ``warnings`` says why; every other problem raises :class:`MetricsError`.
    """
    if not isinstance(est, Trajectory) or not isinstance(ref, Trajectory):
        raise MetricsError("evaluate_trajectory takes two voxslam.core.trajectory.Trajectory objects")
    if association == "stamps":
        idx_est, idx_ref = associate(est.stamps, ref.stamps, max_diff=max_diff, offset=offset)
    elif association == "index":
        if len(est) != len(ref):
            raise MetricsError(
                f"association='index' pairs pose i with pose i, but the estimate has {len(est)} "
                f"poses and the reference {len(ref)}; pair them by stamp with --association stamps "
                f"(Python: association='stamps')"
            )
        idx_est = idx_ref = np.arange(len(est))
    else:
        raise MetricsError(f"association={association!r}: use 'stamps' or 'index' "
                           "(CLI: --association stamps|index)")
    est_poses, ref_poses = est.poses[idx_est], ref.poses[idx_ref]

    ate_res = ate(est_poses, ref_poses, align=align)
    rpe_res = rpe(est_poses, ref_poses, delta=rpe_delta, unit=rpe_unit, align=align)
    out: dict = {
        "frames_associated": int(len(idx_est)),
        "align": ate_res.align,
        "align_scale": ate_res.scale,
        "ate_rmse_m": ate_res.rmse,
        "ate_mean_m": ate_res.mean,
        "ate_median_m": ate_res.median,
        "ate_std_m": ate_res.std,
        "ate_min_m": ate_res.min,
        "ate_max_m": ate_res.max,
        "rpe_trans_rmse_m": rpe_res.translation.rmse,
        "rpe_trans_mean_m": rpe_res.translation.mean,
        "rpe_trans_median_m": rpe_res.translation.median,
        "rpe_trans_max_m": rpe_res.translation.max,
        "rpe_rot_rmse_deg": rpe_res.rotation.rmse,
        "rpe_rot_mean_deg": rpe_res.rotation.mean,
        "rpe_rot_median_deg": rpe_res.rotation.median,
        "rpe_rot_max_deg": rpe_res.rotation.max,
        "rpe_delta": rpe_res.delta,
        "rpe_unit": rpe_res.unit,
    }
    warnings: list[str] = []
    path_length = float(reference_distances(ref_poses)[-1])
    out["path_length_m"] = path_length
    nan = float("nan")
    drift_keys = ("drift_trans_pct", "drift_rot_deg_per_m", "drift_rot_deg_per_100m",
                  "drift_trans_median_pct", "drift_rot_median_deg_per_m")
    lengths = "auto" if drift_lengths is None else drift_lengths
    if isinstance(lengths, str):
        if lengths != "auto":
            raise MetricsError(f"drift_lengths={drift_lengths!r}: use 'auto' or a list of metres")
        lengths = auto_drift_lengths(path_length) if path_length > 0 else ()
    lengths = [float(v) for v in np.atleast_1d(np.asarray(lengths, dtype=np.float64))]
    # A segment of length L exists iff the whole path is longer than L (it can start at 0).
    if not lengths or path_length <= min(lengths):
        warnings.append(
            f"drift not computed: the reference path is {path_length:.3f} m long, not longer "
            f"than the shortest segment length {min(lengths) if lengths else 'n/a'} m"
        )
        out.update({k: nan for k in drift_keys})
        out.update({"drift_lengths_m": lengths, "drift_segments": 0})
    else:
        drift = kitti_drift(est_poses, ref_poses, lengths=lengths, step=drift_step, align=align)
        out.update(
            {
                "drift_trans_pct": drift.trans_pct,
                "drift_rot_deg_per_m": drift.rot_deg_per_m,
                "drift_rot_deg_per_100m": drift.rot_deg_per_100m,
                "drift_trans_median_pct": drift.trans_median_pct,
                "drift_rot_median_deg_per_m": drift.rot_median_deg_per_m,
                "drift_lengths_m": list(drift.lengths),
                "drift_segments": drift.segments,
            }
        )
    out["drift_step"] = int(drift_step)
    out["warnings"] = warnings
    return out


def evaluate_map(est_points, ref_points, taus=(0.2, 0.1, 0.05), percentiles=DEFAULT_PERCENTILES) -> dict:
    """Chamfer distances, F-scores and percentiles of an estimated map against a reference.

    Args:
        est_points: (M, 3) estimated map points (e.g. occupied voxel centres), metres.
        ref_points: (K, 3) reference points (ground-truth surface or the ground-truth-pose map),
            or their :class:`~voxslam.validation.metrics.map_errors.PointIndex`.
        taus: F-score tolerances (m).
        percentiles: percentiles of the nearest-neighbour distances.

    Returns:
        :func:`map_summary` of their :func:`~voxslam.validation.metrics.map_errors.chamfer`.
    """
    return map_summary(chamfer(est_points, ref_points), taus=taus, percentiles=percentiles)


def map_summary(ch: ChamferResult, taus=(0.2, 0.1, 0.05), percentiles=DEFAULT_PERCENTILES) -> dict:
    """The ``metrics.json`` map keys of computed Chamfer distances ``ch``.

    Returns:
        dict with ``est_points``, ``ref_points`` (counts), ``chamfer_est_to_ref_m`` (mean
        distance estimate -> reference, accuracy), ``chamfer_ref_to_est_m`` (mean distance
        reference -> estimate, completeness), ``chamfer_symmetric_sq_m2`` (the thesis's sum of
        squared-distance means), ``fscore`` (``{"0.2": {"precision", "recall", "fscore"}}``),
        ``percentiles_est_to_ref_m`` and ``percentiles_ref_to_est_m`` (``{"p50": ...}``).
    """
    scores = fscore_from_distances(ch.est_to_ref, ch.ref_to_est, list(taus))

    def pct(d):
        return {f"p{p:g}": v for p, v in error_percentiles(d, percentiles).items()}

    return {
        "est_points": int(len(ch.est_to_ref)),
        "ref_points": int(len(ch.ref_to_est)),
        "chamfer_est_to_ref_m": ch.accuracy_m,
        "chamfer_ref_to_est_m": ch.completeness_m,
        "chamfer_symmetric_sq_m2": ch.symmetric_sq_m2,
        "fscore": {tau_key(t): s.as_dict() for t, s in scores.items()},
        "percentiles_est_to_ref_m": pct(ch.est_to_ref),
        "percentiles_ref_to_est_m": pct(ch.ref_to_est),
    }
