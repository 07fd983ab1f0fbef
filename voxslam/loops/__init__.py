"""Loop closure (beyond the thesis): a keyframe pose graph, loop detection and verification,
robust optimisation, and the correction of every pose and of the map.

- :mod:`.graph` — :class:`PoseGraph`, information matrices, robust optimisation (Open3D
  Levenberg–Marquardt with line-process pruning of wrong loop edges).
- :mod:`.detection` — loop candidates near the current estimate, the drift allowance.
- :mod:`.verification` — registration of a candidate (ICP from the guess, FPFH + RANSAC
  when the drift may exceed the ICP basin) and the acceptance tests.
- :mod:`.correction` — per-frame pose correction and the map rebuild.
- :mod:`.localizer` — :class:`LoopClosingLocalizer`, the wrapper around any localizer.
- :mod:`.audit` — false loops against ground truth (> 10 cm or 5 deg off), before/after metrics.
- :mod:`.standin` — :class:`DriftingGroundTruth`, ground truth with a known drift, to
  evaluate loop closure independently of an odometry's failures.

``voxslam.localization.make_localizer`` wraps the configured localizer in
:class:`LoopClosingLocalizer` when ``config.loop_closure.enabled``.
"""

from .audit import FALSE_LOOP_ANGLE_DEG, FALSE_LOOP_DISTANCE, false_loops, loop_error, loop_metrics
from .correction import propagate_corrections, rebuild_map
from .detection import drift_allowance, loop_candidates
from .graph import Edge, OptimizationResult, PoseGraph, information_matrix, optimize
from .localizer import LOOP_STAGES, LoopClosingLocalizer
from .standin import DriftingGroundTruth
from .verification import LoopCheck, NodeCloud, conditioning, make_node_cloud, overlap_fraction, verify_loop

__all__ = [
    "FALSE_LOOP_ANGLE_DEG",
    "FALSE_LOOP_DISTANCE",
    "LOOP_STAGES",
    "DriftingGroundTruth",
    "Edge",
    "LoopCheck",
    "LoopClosingLocalizer",
    "NodeCloud",
    "OptimizationResult",
    "PoseGraph",
    "conditioning",
    "drift_allowance",
    "false_loops",
    "information_matrix",
    "loop_candidates",
    "loop_error",
    "loop_metrics",
    "make_node_cloud",
    "optimize",
    "overlap_fraction",
    "propagate_corrections",
    "rebuild_map",
    "verify_loop",
]
