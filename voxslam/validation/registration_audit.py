"""How well does the default odometry register a frame when its map is perfect? An oracle-map audit.

A run's ATE mixes two errors: each frame's registration against the local map, and the
local map's own error (its keyframes entered it at estimated poses, so it drifts with the
run). This separates them. :class:`OracleMapOdometry` is the default odometry
(:class:`~voxslam.localization.odometry.localizer.LocalMapOdometry`) with one change: its
keyframes enter the local map at their ground-truth poses (put in the first frame's frame, as
the run's poses are), not at the estimate. Every frame is still registered from its motion
prior, as in a run, and the pose it reports is the registration's, so :func:`oracle_map_errors`
measures what the registration errs against a map without drift: where that error is small
and a run's is large, the map's drift is to blame; where it is large too, the registration is.

Two switches name the suspects of the image-space residual
(:mod:`~voxslam.localization.odometry.image_alignment`), which compares a frame with the
previous one at its estimated pose:

- ``reference_at_truth``: the previous frame's image is put at its true pose (an oracle
  reference): how much of the error is the previous frame's, handed on;
- ``discount_reference``: the image term is discounted by the previous pose's uncertainty
  (:func:`~voxslam.localization.odometry.localizer.discounted_by_reference`), as tracking in a
  saved map does.

A third names the other term with a memory of the previous frames: ``prior_weight`` replaces the
soft motion prior's weight (:data:`~voxslam.localization.odometry.localizer.SMOOTH_PRIOR_WEIGHT`,
0.01 of the data's information). The prior is the last estimate moved by the velocity, so
along the directions the data constrains weakly it hands the previous frames' error on.

Measured on the built-in sequence's first 330 frames (``benchmarks/registration_audit.py``, AMD
EPYC, stop 39): 5.5 mm RMSE, 3.8 mm with the reference at its true pose, 3.9 mm with the
discounted reference. Stop 40, frames 0-229: 5.3 mm RMSE, 8.0 mm over frames 170-219 (the
fast turn past the pillar); the prior at weight 1e-3 4.2 mm (the turn 4.5), the reference at
truth 2.4 (4.2), both 1.7 (1.9); the prior at 1e-3 with the discounted reference 3.1 (3.3)
(``oracle_map_errors(frames, prior_weight=1e-3, discount_reference=True)``; the benchmark's
``--frames 230 --block 10`` gives the rest). There the prior's own error (the
constant-velocity prediction against the truth) is 9-13 mm and the registration lands 7-12 mm
off: the data leaves a direction to the prior. In whole runs a lighter prior is less stable
(README, "The soft prior's weight").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..core.config import Config
from ..core.errors import InputError
from ..core.frame import Frame
from ..localization.odometry.localizer import LocalMapOdometry

__all__ = ["OracleMapOdometry", "oracle_map_errors"]


class OracleMapOdometry(LocalMapOdometry):
    """The default odometry whose local map is built at the ground truth (see the module).

    Args:
        config: the configuration (default ``Config()``; its ``odometry`` section).
        reference_at_truth: put the image residual's reference frame at its true pose.
        discount_reference: discount the image term by the reference pose's uncertainty.
        prior_weight: the soft motion prior's weight instead of the configured method's
            (``None``: unchanged; a finite number >= 0; 0 = no prior).

    Frames must carry ``gt_pose``; poses are reported in the first frame's frame, as
    :class:`LocalMapOdometry` reports them."""

    def __init__(self, config: Config | None = None, *, reference_at_truth: bool = False,
                 discount_reference: bool = False, prior_weight: float | None = None) -> None:
        if prior_weight is not None and not (np.isfinite(prior_weight) and prior_weight >= 0):
            raise InputError(f"OracleMapOdometry: prior_weight must be a finite number >= 0, got {prior_weight}")
        if reference_at_truth and discount_reference:
            raise InputError("OracleMapOdometry: reference_at_truth puts the reference at its true pose, which has "
                             "no uncertainty to discount; pass one of reference_at_truth / discount_reference")
        super().__init__(config)
        self.reference_at_truth = bool(reference_at_truth)
        self.discount_reference = bool(discount_reference)
        if prior_weight is not None:
            if not self._smooth:
                raise InputError(f"OracleMapOdometry: prior_weight sets the soft prior of odometry.weak_axes smooth / "
                                 f"smooth_prior; {self.cfg.weak_axes!r} has none")
            self._prior_weight = self._registration_prior_weight = float(prior_weight)
        self._world_T_first: np.ndarray | None = None
        self._truth: np.ndarray | None = None

    def step(self, frame: Frame):
        if frame.gt_pose is None:
            raise InputError(f"frame {frame.index}: OracleMapOdometry builds its map at the ground truth; "
                             "this frame has none")
        gt = np.asarray(frame.gt_pose, dtype=np.float64)
        if self._world_T_first is None:
            self._world_T_first = gt
        self._truth = np.linalg.solve(self._world_T_first, gt)
        return super().step(frame)

    def _at_truth(self, method, *args):
        """Call ``method`` with the pose set to the frame's true pose, then restore the estimate."""
        estimate = self.pose
        self.pose = self._truth
        try:
            return method(*args)
        finally:
            self.pose = estimate

    def _refresh(self, points, timings, intensities=None):
        return self._at_truth(super()._refresh, points, timings, intensities)

    @property
    def truth(self) -> np.ndarray | None:
        """The last stepped frame's true pose, 4x4, in the first frame's frame."""
        return self._truth

    def _remember_image(self, image, information=None):
        registration = self.details.get("registration")
        accepted = registration is not None and not self.details.get("rejection")
        if self.discount_reference and information is None and accepted:
            information = registration.information
        if self.reference_at_truth:
            return self._at_truth(super()._remember_image, image, None)
        return super()._remember_image(image, information)


def oracle_map_errors(frames: Sequence[Frame], config: Config | None = None, **switches) -> np.ndarray:
    """(N,) translation error (m) of each frame's pose from :class:`OracleMapOdometry` against
    its ground truth (both in the first frame's frame; 0 for the first). ``switches``:
    ``reference_at_truth``, ``discount_reference``, ``prior_weight``."""
    odometry = OracleMapOdometry(config, **switches)
    errors = []
    for frame in frames:
        pose = odometry.step(frame).pose
        errors.append(float(np.linalg.norm(pose[:3, 3] - odometry.truth[:3, 3])))
    return np.asarray(errors)
