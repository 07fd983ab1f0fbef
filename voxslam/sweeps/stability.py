"""Does a tiny perturbation give a tiny change? A method's ATE under perturbations (issue 13).

A method whose result moves by tens of percent when its input moves by a last digit, when it
runs on another number of threads or when it starts one frame later cannot be reported with one
number. :func:`perturbed_run` runs a configuration (loop closure included, as
:func:`voxslam.pipeline.make_localizer` builds it) over in-memory frames under one
:class:`Perturbation`; :func:`stability_table` compares a set of them with the plain run.
``tests/test_stability.py`` asserts the issue's three (two threads, 10 um of input jitter, one
frame later) on the doorway prefix of the built-in sequence; ``benchmarks/stability.py`` prints
the wider table (more starts and jitter seeds, other configurations) beside it.

Each run is anchored at its first frame's ground truth and scored by its SE(3)-aligned ATE over
the frames it ran (a later start runs, and is scored on, fewer frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import open3d

from ..core.config import Config
from ..core.errors import InputError
from ..core.frame import Frame
from ..core.trajectory import Trajectory
from ..localization.sensitivity import jittered
from ..pipeline import Session, make_localizer
from ..validation import metrics

__all__ = ["Perturbation", "PerturbedRun", "perturbed_run", "jittered_frames", "stability_table", "ISSUE_PERTURBATIONS"]

JITTER_M = 10e-6  #: the issue's input perturbation: N(0, JITTER_M^2) (m) on every coordinate


@dataclass(frozen=True)
class Perturbation:
    """One way to perturb a run.

    Attributes:
        name: label for tables (``"plain"``, ``"two_threads"``, ``"start_1_later"``, ``"jitter_seed13"``).
        threads: numba and Open3D threads of the run.
        start: frames skipped at the start (the run starts at ``frames[start]``).
        jitter_m: sigma (m) of the N(0, sigma^2) noise added to every point's coordinates (0: none).
        jitter_seed: seed of that noise (one stream over the frames, in order).
    """

    name: str
    threads: int = 1
    start: int = 0
    jitter_m: float = 0.0
    jitter_seed: int = 13

    @classmethod
    def later_start(cls, frames: int) -> "Perturbation":
        return cls(f"start_{frames}_later", start=frames)

    @classmethod
    def jitter(cls, seed: int, sigma: float = JITTER_M) -> "Perturbation":
        return cls(f"jitter_seed{seed}", jitter_m=sigma, jitter_seed=seed)


PLAIN = Perturbation("plain")
#: The issue's three, by name: 2 threads instead of 1, 10 um of input noise (seed 13), the sequence
#: started one frame later.
ISSUE_PERTURBATIONS = {p.name: p for p in (Perturbation("two_threads", threads=2),
                                           Perturbation("input_jitter_10um", jitter_m=JITTER_M, jitter_seed=13),
                                           Perturbation("start_one_frame_later", start=1))}


@dataclass
class PerturbedRun:
    """A run under a perturbation: ``poses`` (N, 4, 4) ``world_T_sensor`` anchored at the first
    frame's ground truth (the loop-closed poses when loops were closed), ``ate`` their
    SE(3)-aligned ATE RMSE (m) against the ground truth of the same frames."""

    perturbation: Perturbation
    poses: np.ndarray
    ate: float


def jittered_frames(frames: Sequence[Frame], sigma: float, seed: int) -> list[Frame]:
    """``frames`` with N(0, sigma^2) (m) on every point coordinate, one seeded stream in order."""
    rng = np.random.default_rng(seed)
    return [jittered(f, sigma, rng) for f in frames]


def perturbed_run(frames: Sequence[Frame], config: Config | None = None,
                  perturbation: Perturbation = PLAIN) -> PerturbedRun:
    """Run ``config``'s method (loop closure included) over ``frames`` under ``perturbation``.

    The frames need ground truth. The thread counts of numba and Open3D are set for the run and
    restored after it (numba to its previous count, Open3D to numba's configured maximum)."""
    config = config or Config()
    frames = list(frames[perturbation.start:])
    if not frames:
        raise InputError(f"perturbation {perturbation.name!r} skips all {perturbation.start} frames")
    if any(f.gt_pose is None for f in frames):
        raise InputError("perturbed_run() scores against ground truth: every frame needs gt_pose")
    if perturbation.jitter_m > 0:
        frames = jittered_frames(frames, perturbation.jitter_m, perturbation.jitter_seed)
    if perturbation.threads > numba.config.NUMBA_NUM_THREADS:
        raise InputError(f"perturbation {perturbation.name!r} needs {perturbation.threads} threads, numba has "
                         f"{numba.config.NUMBA_NUM_THREADS} (NUMBA_NUM_THREADS): the run would not be perturbed")
    previous = numba.get_num_threads()
    numba.set_num_threads(perturbation.threads)
    open3d.utility.set_max_threads(perturbation.threads)
    try:
        session = Session(make_localizer(config), config)
        poses = []
        for frame in frames:
            result = session.step(frame)
            result.map_update = None
            poses.append(result.pose)
        final = session.finish().poses
    finally:
        numba.set_num_threads(previous)
        open3d.utility.set_max_threads(max(1, numba.config.NUMBA_NUM_THREADS))
    gt = np.asarray([f.gt_pose for f in frames])
    est = gt[0] @ np.asarray(poses if final is None else final)
    ate = metrics.ate(Trajectory.from_poses(est), Trajectory.from_poses(gt), align="se3").rmse
    return PerturbedRun(perturbation, est, float(ate))


def stability_table(frames: Sequence[Frame], config: Config | None = None,
                    perturbations: Sequence[Perturbation] = tuple(ISSUE_PERTURBATIONS.values())) -> list[dict]:
    """The plain run and each perturbed one: ``{"perturbation", "ate_m", "change"}`` rows,
    ``change`` = perturbed ATE / plain ATE - 1 (0.0 for the plain row)."""
    plain = perturbed_run(frames, config)
    rows = [{"perturbation": PLAIN.name, "ate_m": plain.ate, "change": 0.0}]
    for p in perturbations:
        ate = perturbed_run(frames, config, p).ate
        rows.append({"perturbation": p.name, "ate_m": ate, "change": ate / plain.ate - 1.0})
    return rows
