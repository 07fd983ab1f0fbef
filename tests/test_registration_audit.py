"""The oracle-map audit of the default odometry (voxslam.validation.registration_audit)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import voxslam
from voxslam.core.config import Config
from voxslam.core.errors import InputError
from voxslam.localization.odometry.localizer import SMOOTH_PRIOR_WEIGHT, LocalMapOdometry
from voxslam.validation.registration_audit import OracleMapOdometry, oracle_map_errors


@pytest.fixture(scope="module")
def frames():
    return list(voxslam.default_dataset(progress=False, limit=40))


def _truth(frames, k):
    return np.linalg.solve(frames[0].gt_pose, frames[k].gt_pose)


def test_the_oracle_builds_its_map_at_the_truth_and_reports_the_registration(frames):
    """Keyframes enter the local map at their true poses; the reported pose is still the
    registration's (it differs from the truth), and the image reference sits at the estimate."""
    oracle, ordinary = OracleMapOdometry(Config()), LocalMapOdometry(Config())
    keyframes = []
    for k, frame in enumerate(frames):
        step = oracle.step(frame)
        ordinary.step(frame)
        np.testing.assert_allclose(oracle.truth, _truth(frames, k), atol=1e-12)
        if k and step.keyframe:
            keyframes.append(k)
    assert keyframes, "40 frames of the built-in sequence hold keyframes"
    error = np.linalg.norm(step.pose[:3, 3] - oracle.truth[:3, 3])
    assert 1e-5 < error < 0.02, error        # the registration's own pose: near the truth, not it
    np.testing.assert_array_equal(oracle.reference.pose, step.pose)
    assert oracle.reference.covariance is None
    # the last keyframe's cells, put at its true pose, lie on the oracle's map and less so on the ordinary one
    cells, _ = oracle.preprocess(frames[keyframes[-1]])
    world = cells @ _truth(frames, keyframes[-1])[:3, :3].T + _truth(frames, keyframes[-1])[:3, 3]
    near_oracle = np.median(oracle.local_map.nearest(world, 0.05)[1])
    near_ordinary = np.median(ordinary.local_map.nearest(world, 0.05)[1])
    assert near_oracle < near_ordinary


def test_the_switches_move_the_image_reference(frames):
    at_truth = OracleMapOdometry(Config(), reference_at_truth=True)
    discounted = OracleMapOdometry(Config(), discount_reference=True)
    for frame in frames[:12]:
        at_truth.step(frame)
        discounted.step(frame)
    np.testing.assert_allclose(at_truth.reference.pose, at_truth.truth, atol=1e-12)
    cov = discounted.reference.covariance
    assert cov is not None and np.isfinite(cov).all() and np.linalg.eigvalsh(cov).min() > 0


def test_oracle_map_errors_are_millimetres_on_an_easy_start(frames):
    errors = oracle_map_errors(frames, Config())
    assert errors.shape == (len(frames),) and errors[0] == 0.0
    assert np.isfinite(errors).all() and np.sqrt(np.mean(errors ** 2)) < 0.005


def test_frames_without_ground_truth_and_both_switches_are_refused(frames):
    bare = dataclasses.replace(frames[0], gt_pose=None)
    with pytest.raises(InputError, match="ground truth"):
        OracleMapOdometry().step(bare)
    with pytest.raises(InputError, match="one of"):
        OracleMapOdometry(reference_at_truth=True, discount_reference=True)


def test_prior_weight_replaces_the_soft_priors_weight(frames):
    default = oracle_map_errors(frames[:15], Config())
    np.testing.assert_array_equal(oracle_map_errors(frames[:15], Config(), prior_weight=SMOOTH_PRIOR_WEIGHT), default)
    without = oracle_map_errors(frames[:15], Config(), prior_weight=0.0)
    assert np.isfinite(without).all() and not np.array_equal(without, default)
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(InputError, match="prior_weight"):
            OracleMapOdometry(prior_weight=bad)
    with pytest.raises(InputError, match="has none"):
        OracleMapOdometry(Config().with_overrides({"odometry.weak_axes": "colour"}), prior_weight=1e-3)
