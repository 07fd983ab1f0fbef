"""Stability of the default method (issue 13): tiny perturbations give tiny changes.

On a prefix of the built-in sequence that contains the doorway (frames ~270-300, where the
camera looks from room A through the door into room B), the default method
(``make_localizer(Config())``, loop closure included) is run

- twice as is: the two runs must be identical (bit for bit);
- with 1 and with 2 threads for numba and Open3D;
- with every input point moved by N(0, (10 um)^2) noise (seeded);
- started one frame later;

and each perturbed run's ATE must lie within 10 % of the plain run's. A method whose
result flips with round-off would fail here even when its average accuracy is good. The
default method (``odometry.weak_axes: smooth``: a registration continuous in the input, with
the local map's intensity field) does not pass yet (xfail below); its variant without the
colour, ``smooth_prior``, does.
"""

from __future__ import annotations

import numba
import numpy as np
import open3d
import pytest

import voxslam
from voxslam.core.config import Config
from voxslam.core.frame import Frame
from voxslam.localization.sensitivity import jittered
from voxslam.pipeline import Session, make_localizer, run
from voxslam.validation import metrics

pytestmark = pytest.mark.slow

PREFIX = 330  #: frames 0..329: past the doorway (~270-300) and into room B
JITTER_M = 10e-6  #: input perturbation: N(0, JITTER_M^2) on every coordinate
TOLERANCE = 0.10  #: perturbed ATE within 10 % of the plain run's


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    return list(voxslam.default_dataset(progress=False, limit=PREFIX))


#: The default method, and its variant without the colour (odometry.weak_axes: smooth_prior).
METHODS = {"default": {}, "smooth_prior": {"odometry.weak_axes": "smooth_prior"}}


def _run(frames: list[Frame], threads: int = 1, method: str = "default") -> tuple[np.ndarray, float]:
    """Poses (N, 4, 4) of ``method`` (loop closure included) and their ATE RMSE (m, SE(3)-aligned)."""
    previous = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    open3d.utility.set_max_threads(threads)
    try:
        config = Config().with_overrides(METHODS[method])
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
    est = np.asarray(poses if final is None else final)
    gt = np.asarray([f.gt_pose for f in frames])
    est = gt[0] @ est
    ate = metrics.ate(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), align="se3").rmse
    return est, ate


def _jittered(frames: list[Frame], sigma: float, seed: int = 13) -> list[Frame]:
    rng = np.random.default_rng(seed)  # one stream over the frames, in order
    return [jittered(f, sigma, rng) for f in frames]


_PLAIN: dict[str, tuple[np.ndarray, float]] = {}


def _plain(frames, method: str) -> tuple[np.ndarray, float]:
    if method not in _PLAIN:
        _PLAIN[method] = _run(frames, method=method)
    return _PLAIN[method]


@pytest.mark.parametrize("method", list(METHODS))
def test_same_run_twice_is_identical(frames, method):
    plain = _plain(frames, method)
    again, ate = _run(frames, method=method)
    assert ate == plain[1]
    np.testing.assert_array_equal(again, plain[0])


#: Not met yet (issue 13 stays open): measured on this prefix (1 thread, AMD EPYC), the plain
#: run's ATE was 0.0120 m, with 10 um of input jitter (seeds 13, 14, 15) 0.0126 (+5 %), 0.0125
#: (+4 %) and 0.0132 m (+10 %), started one frame later 0.0138 m (+15 %); with a Tukey kernel
#: on the colour instead of the Cauchy: 0.0094 m; 0.0155, 0.0142, 0.0124 m; 0.0188 m. One step
#: moves by a median 12 um under such jitter, but where a single colour edge (a white radiator on
#: a grey wall, frames ~120-150) is all that fixes the along-wall axis, runs part by up to 1-2 cm. The earlier switching
#: default (weak_axes: colour): 0.0154 m plain; 0.0201, 0.0126, 0.0168 m; 0.0367 m.
#: Started two or three frames later instead of one: +45 % and +48 % (smooth_prior: +11.5 %, +13.8 %).
#: Why (stop 28, lock-step runs plain vs jitter): the runs part at a few frames (126, 127, 131,
#: 193, 197: +1-2 mm in one step), where the fine stage's cost has two minima 2-6 mm apart along
#: the wall (frames 122, 127, 128, 138: tightly converged from the prior, the coarse result and
#: the ground truth, they land on different ones; with the geometry alone the minimum is unique),
#: so the coarse stage's start picks the minimum. Tried, none within 10 % on all six perturbations
#: (3 jitters, 1-3 frames later): the intensity kernel at 0.2 / 0.3 (0.3: one minimum at each of those four frames;
#: max deviation 53 / 25 %), 0.3 then 0.1 (graduated; worse), INTENSITY_SIGMA 0.01 / 0.03 / 0.04 / 0.06,
#: a local map of 8 / 10 / 12 keyframes (8: 0 / -4 / -12 % jittered, +3 / +52 / +57 % later) or of every
#: frame (10 / 20), the soft prior x5 (one frame later +23 %), smoothstep
#: blend weights (a C1 field: the minima are unique, but the along-wall slope at the cell centres
#: goes and the camera ran 15 cm along the wall by frame 138).
#: Stop 29: at frames 126 / 130 / 134 / 138 the cost's curvature along the wall (the secant of its
#: gradient over +-5 mm) is 0.30 / 0.12 / -0.08 / 0.00 of Gauss-Newton's information (0.5-0.7 on
#: other axes and frames): the along-wall information has little or no restoring force behind it
#: (most likely the fields' slopes between noisy cells); each of the three runs measured (plain,
#: 1 and 2 frames later) swings by centimetres along the wall at frames 120-140.
#: Tried: the prior's position along the weakest axis where that secant is flat (jitters -4.0 /
#: -1.2 / +2.3 %, later +18 / +31 / +45 %); photometric samples at half the cell (plain 0.0069 m,
#: later +92 / +108 / +13 %, the fine stage 3x slower); the coarse stage's tolerance x10 (later +30 /
#: +114 / +18 %); no coarse stage (one frame later +209 %).
#: strict=False: chaos may land inside 10 % by chance on another machine.
_CHAOTIC = pytest.mark.xfail(strict=False, reason="the default method is not yet stable under 10 um "
                             "input jitter or a one-frame later start (issue 13)")


#: smooth_prior, measured the same way (on an AMD EPYC): plain 0.0095 m; 10 um jitter
#: (seeds 13, 14, 15) 0.0098, 0.0102, 0.0100 m; one frame later 0.0090 m (all within 7.4 %).
@pytest.mark.parametrize("method, perturbation", [
    ("default", "two_threads"),
    pytest.param("default", "input_jitter_10um", marks=_CHAOTIC),
    pytest.param("default", "start_one_frame_later", marks=_CHAOTIC),
    ("smooth_prior", "two_threads"),
    ("smooth_prior", "input_jitter_10um"),
    ("smooth_prior", "start_one_frame_later"),
])
def test_tiny_perturbation_gives_tiny_change(frames, method, perturbation):
    if perturbation == "two_threads":
        _, ate = _run(frames, threads=2, method=method)
    elif perturbation == "input_jitter_10um":
        _, ate = _run(_jittered(frames, JITTER_M), method=method)
    else:
        _, ate = _run(frames[1:], method=method)
    base = _plain(frames, method)[1]
    assert base < 0.2, f"plain run ATE {base:.4f} m: the method lost the doorway prefix"
    assert abs(ate - base) <= TOLERANCE * base, (
        f"{perturbation}: ATE {ate:.4f} m vs {base:.4f} m plain ({100 * (ate / base - 1):+.1f} %, "
        f"allowed {100 * TOLERANCE:.0f} %)")


def test_loop_closure_on_real_frames_repeats_itself(sevenscenes_dir):
    """Every second 7-Scenes frame with loop closure, twice: the same loops, poses and map,
    bit for bit. (With Open3D's threaded ICP, information matrix and feature RANSAC, the
    first loop registration already differed between two runs; the map then differed by a
    few cells.)"""
    frames = list(voxslam.open_dataset(sevenscenes_dir, stride=2))
    runs = [run(frames, Config(), with_reference=False, progress=False) for _ in range(2)]
    assert runs[0].loops is not None and runs[0].loops.accepted >= 1
    np.testing.assert_array_equal(runs[0].trajectory.poses, runs[1].trajectory.poses)
    assert [(r.status, r.fitness) for r in runs[0].loops.loops] == [(r.status, r.fitness) for r in runs[1].loops.loops]
    np.testing.assert_array_equal(runs[0].map.occupied_centers(), runs[1].map.occupied_centers())
