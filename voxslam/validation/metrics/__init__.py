"""Trajectory and map metrics (thesis chapter 5), pure functions on arrays.

Trajectory metrics agree with evo (``evo_ape``/``evo_rpe``, the tool researchers trust) and
the KITTI odometry devkit on the same input; tests/test_metrics_evo.py checks this on real
trajectories. Units: metres, seconds, degrees (percent for translational drift).

Modules, one job each:

- :mod:`.association` — nearest-timestamp pairing of two trajectories (evo's semantics).
- :mod:`.alignment` — Umeyama SE(3)/Sim(3) alignment.
- :mod:`.trajectory_errors` — ATE and RPE with evo's statistics.
- :mod:`.drift` — KITTI-devkit segment drift (% and deg/m).
- :mod:`.map_errors` — Chamfer (accuracy est->ref, completeness ref->est), F-score, percentiles.
- :mod:`.summary` — ``evaluate_trajectory`` / ``evaluate_map`` dicts for ``metrics.json``.

Example::

    from voxslam import metrics
    est_a, ref_a = metrics.associate_trajectories(est, ref, max_diff=0.01)
    metrics.ate(est_a, ref_a, align="se3").rmse          # metres
    metrics.rpe(est_a, ref_a, delta=1, unit="m").rotation.rmse   # degrees
    metrics.kitti_drift(est_a, ref_a, lengths=(1, 2, 3, 4, 5)).trans_pct
"""

from .alignment import align_positions, alignment_matrix, apply_alignment, umeyama_alignment
from .association import associate, associate_trajectories
from .drift import KITTI_LENGTHS, KITTI_STEP, DriftResult, LengthDrift, auto_drift_lengths, kitti_drift
from .map_errors import (
    DEFAULT_PERCENTILES,
    ChamferResult,
    FScore,
    PointIndex,
    chamfer,
    error_percentiles,
    fscore,
    fscore_from_distances,
    nearest_distances,
)
from .summary import evaluate_map, evaluate_trajectory, map_summary, tau_key
from .trajectory_errors import AteResult, ErrorStats, RpeResult, accumulated_distances, ate, rpe, rpe_pairs

__all__ = [
    "associate",
    "associate_trajectories",
    "umeyama_alignment",
    "alignment_matrix",
    "apply_alignment",
    "align_positions",
    "ErrorStats",
    "AteResult",
    "RpeResult",
    "ate",
    "rpe",
    "rpe_pairs",
    "accumulated_distances",
    "KITTI_LENGTHS",
    "KITTI_STEP",
    "DriftResult",
    "LengthDrift",
    "kitti_drift",
    "auto_drift_lengths",
    "ChamferResult",
    "FScore",
    "PointIndex",
    "chamfer",
    "fscore",
    "fscore_from_distances",
    "nearest_distances",
    "error_percentiles",
    "DEFAULT_PERCENTILES",
    "evaluate_trajectory",
    "evaluate_map",
    "map_summary",
    "tau_key",
]
