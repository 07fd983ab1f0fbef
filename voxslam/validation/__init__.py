"""Validation (thesis chapter 5): metrics and results.

- :mod:`.metrics` — ATE, RPE, KITTI drift, Chamfer, F-score (pure functions of arrays).
- :mod:`.evaluation` — a run's metrics.json, summary tables, evaluating trajectory files.
- :mod:`.loop_audit` — loop closures checked against ground truth.
- :mod:`.ground_truth_audit` — the ground truth checked against the depth, step by step.
- :mod:`.registration_audit` — the odometry's registration against a map built at the ground truth.
- :mod:`.results` — results folders (written atomically).
- :mod:`.reference` — the map reference, built once per dataset and cached
  (``$VOXSLAM_CACHE_DIR``, default ``~/.cache/voxslam``).
"""
