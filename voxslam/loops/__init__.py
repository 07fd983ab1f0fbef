"""Loop closure (beyond the thesis): a keyframe pose graph, loop detection and verification,
robust optimisation, and the correction of every pose and of the map.

- :mod:`.graph` — :class:`PoseGraph`, information matrices, robust optimisation (Open3D
  Levenberg–Marquardt with line-process pruning of wrong loop edges).
- :mod:`.detection` — loop candidates near the current estimate, the drift allowance.
- :mod:`.verification` — registration of a candidate (ICP from the guess, FPFH + RANSAC
  when the drift may exceed the ICP basin) and the acceptance tests.
- :mod:`.correction` — per-frame pose correction and the map rebuild.
- :mod:`.localizer` — :class:`LoopClosingLocalizer`, the wrapper around any localizer.
- :mod:`.report` — :class:`LoopRecord` (one verified candidate, :class:`LoopStatus`) and
  :class:`LoopClosureReport` (``Result.loops``).
- :mod:`.standin` — :class:`DriftingGroundTruth`, ground truth with a known drift, to
  evaluate loop closure independently of an odometry's failures.

Checking loops against ground truth (false loops, before/after metrics) is validation:
:mod:`voxslam.validation.loop_audit`.

``voxslam.pipeline.make_localizer`` wraps the configured localizer in
:class:`LoopClosingLocalizer` when ``config.loop_closure.enabled``.
"""

from .correction import propagate_corrections, rebuild_map
from .detection import drift_allowance, loop_candidates
from .graph import Edge, OptimizationResult, PoseGraph, information_matrix, optimize
from .localizer import LOOP_STAGES, LoopClosingLocalizer
from .report import LoopClosureReport, LoopGraphSummary, LoopRecord, LoopStatus
from .standin import DriftingGroundTruth
from .verification import LoopCheck, NodeCloud, conditioning, make_node_cloud, overlap_fraction, verify_loop

__all__ = [
    "LOOP_STAGES",
    "DriftingGroundTruth",
    "Edge",
    "LoopCheck",
    "LoopClosingLocalizer",
    "LoopClosureReport",
    "LoopGraphSummary",
    "LoopRecord",
    "LoopStatus",
    "NodeCloud",
    "OptimizationResult",
    "PoseGraph",
    "conditioning",
    "drift_allowance",
    "information_matrix",
    "loop_candidates",
    "make_node_cloud",
    "optimize",
    "overlap_fraction",
    "propagate_corrections",
    "rebuild_map",
    "verify_loop",
]
