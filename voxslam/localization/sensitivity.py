"""How far one localization step moves when its input moves by a last digit.

A method whose single step amplifies a 10 um change of the input into millimetres cannot
give reproducible numbers over hundreds of frames: the differences compound. This measures
the amplification directly, one step at a time, free of that compounding:
:func:`step_sensitivity` runs a localizer over the frames and, before each step, copies its
state and steps the copies with jittered versions of the same frame.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable

import numpy as np

from ..core.config import Config
from ..core.frame import Frame
from .factory import make_base_localizer

__all__ = ["step_sensitivity", "jittered"]


def jittered(frame: Frame, sigma: float, rng: np.random.Generator) -> Frame:
    """``frame`` with N(0, sigma^2) (m) added to every coordinate of its points."""
    return Frame(frame.index, frame.stamp, frame.points + rng.normal(0.0, sigma, frame.points.shape), frame.colors,
                 frame.gt_pose, frame.pixels, frame.image_shape, frame.meta)


def step_sensitivity(frames: Iterable[Frame], config: Config | None = None, sigma: float = 10e-6,
                     seeds: tuple[int, ...] = (1, 2, 3)) -> np.ndarray:
    """Position change (m) of each step under input jitter, with the state held fixed.

    The localizer of ``config`` (:func:`~voxslam.localization.make_base_localizer`: no loop
    closure) steps through ``frames``; from the second frame on, before stepping frame ``k``
    its state is copied once per seed and each copy steps frame ``k`` with every point moved
    by N(0, sigma^2) (seeded by ``[seed, k]``). The result compares each copy's position with
    the plain step's.

    Returns:
        (K, len(seeds)) array: row ``k`` holds ``|t_jittered - t_plain|`` (m) of step ``k + 1``.
    """
    localizer = make_base_localizer(config or Config())
    rows = []
    for k, frame in enumerate(frames):
        if k == 0:
            localizer.step(frame)
            continue
        copies = [(copy.deepcopy(localizer), jittered(frame, sigma, np.random.default_rng([seed, k])))
                  for seed in seeds]
        plain = localizer.step(frame).pose[:3, 3]
        rows.append([np.linalg.norm(c.step(f).pose[:3, 3] - plain) for c, f in copies])
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(seeds))
