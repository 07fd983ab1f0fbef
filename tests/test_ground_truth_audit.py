"""The ground-truth audit (voxslam.validation.ground_truth_audit): the depth finds a ground
truth that jumped, and leaves a right one alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import voxslam
from voxslam.core import se3
from voxslam.core.errors import InputError, MetricsError
from voxslam.data import FrameWindow
from voxslam.validation import metrics
from voxslam.validation.ground_truth_audit import (audit_baselines, audit_ground_truth, audit_revisits,
                                                   corrected_ground_truth, depth_pose_graph, jumped_ground_truth,
                                                   plane_information, relative_rotations, rotation_gain,
                                                   suspect_steps)

GLITCH_AT = 4  #: the ground truth of frames 5.. is moved: the step 4 -> 5 jumps


@pytest.fixture(scope="module")
def frames():
    return list(voxslam.default_dataset(progress=False, limit=8))


def _with_glitch(frames, jump: np.ndarray):
    """The frames with the ground truth from ``GLITCH_AT + 1`` on moved by ``jump`` (4x4, in
    the frame of camera ``GLITCH_AT + 1``): one step jumps, the later ones are unchanged."""
    return jumped_ground_truth(frames, GLITCH_AT + 1, jump)


def test_a_right_ground_truth_has_no_suspect_step(frames):
    steps = audit_ground_truth(frames)
    assert [s.index for s in steps] == list(range(len(frames) - 1))
    assert [s.frame for s in steps] == [f.index for f in frames[:-1]]
    assert [s.next_frame for s in steps] == [f.index for f in frames[1:]] and all(s.valid for s in steps)
    assert max(s.correction_m for s in steps) < 0.01
    assert suspect_steps(steps) == []


def test_a_jump_of_the_ground_truth_is_found_at_its_step_and_measured(frames):
    jump = se3.make_pose(se3.rotvec_to_matrix([0.0, np.radians(1.5), 0.0]), [0.03, -0.02, 0.01])
    steps = audit_ground_truth(_with_glitch(frames, jump))
    suspects = suspect_steps(steps)
    assert [s.index for s in suspects] == [GLITCH_AT]
    s = suspects[0]
    # the depth moves the step back by the jump (about the camera: 3.7 cm and 1.5 deg)
    assert s.correction_m > 0.02 and 1.0 < s.correction_deg < 2.0
    assert s.fitness_depth > s.fitness_gt + 0.05 and s.rmse_depth_m < s.rmse_gt_m
    right = [t for t in steps if t.index != GLITCH_AT]
    assert max(t.correction_m for t in right) < 0.01


def test_a_rotation_alone_is_found_too(frames):
    """A jump that turns the camera about its own centre moves no translation: the angle counts."""
    steps = audit_ground_truth(_with_glitch(frames, se3.make_pose(se3.rotvec_to_matrix([np.radians(3.0), 0, 0]))))
    suspects = suspect_steps(steps)
    assert [s.index for s in suspects] == [GLITCH_AT]
    assert suspects[0].correction_m < 0.02 and 2.5 < suspects[0].correction_deg < 3.5


def test_the_corrected_ground_truth_undoes_the_jump(frames):
    jump = se3.make_pose(se3.rotvec_to_matrix([0.0, np.radians(1.5), 0.0]), [0.03, -0.02, 0.01])
    glitched = _with_glitch(frames, jump)
    steps = audit_ground_truth(glitched)
    fixed = corrected_ground_truth(np.asarray([f.gt_pose for f in glitched]), suspect_steps(steps))
    truth = np.asarray([f.gt_pose for f in frames])
    # the same rigid placement of the whole path as the truth: the relative poses agree to the depth's few mm
    rel = [np.linalg.inv(a) @ b for a, b in zip(fixed, truth)]
    assert max(np.linalg.norm(r[:3, 3] - rel[0][:3, 3]) for r in rel) < 0.01
    np.testing.assert_array_equal(fixed[:GLITCH_AT + 1], truth[:GLITCH_AT + 1])


def test_a_frame_the_crop_leaves_empty_is_not_tested_rather_than_agreed(frames):
    empty = dataclasses.replace(frames[3], points=frames[3].points + np.array([0.0, 0.0, 50.0]))  # beyond the range
    steps = audit_ground_truth(frames[:3] + [empty] + frames[4:6])
    assert [s.valid for s in steps] == [True, True, False, False, True]
    assert all(np.isnan(s.correction_m) for s in steps if not s.valid) and steps[2].points[1] == 0
    assert suspect_steps(steps) == []


def test_frames_without_ground_truth_or_too_few_frames_are_refused(frames):
    with pytest.raises(InputError, match="no ground-truth pose"):
        audit_ground_truth([frames[0], dataclasses.replace(frames[1], gt_pose=None)])
    with pytest.raises(InputError, match="gt_pose is not a rigid"):   # the frame itself refuses it now
        audit_ground_truth([frames[0], dataclasses.replace(frames[1], gt_pose=np.full((4, 4), np.nan))])
    with pytest.raises(InputError, match="at least two frames"):
        audit_ground_truth(frames[:1])


def test_the_seven_scenes_ground_truth_jumps_at_frame_121(sevenscenes_dir):
    """The real sequence's KinectFusion ground truth: a 3.6 cm / 1.4 deg step at 121 -> 122,
    where the depth moves 0.7 cm (what bounds the 7-Scenes ATE of issue 13)."""
    start = 118
    steps = audit_ground_truth(FrameWindow(voxslam.open_dataset(sevenscenes_dir), start, start + 8))
    suspects = suspect_steps(steps)
    assert [s.frame for s in suspects] == [121] and suspects[0].index == 121 - start
    assert suspects[0].next_frame == 122 and suspects[0].correction_m > 0.025
    assert suspects[0].fitness_gt < 0.8 and suspects[0].fitness_depth > 0.95


def test_a_revisit_pairs_each_query_with_its_best_overlap_and_agrees_with_a_right_ground_truth(frames):
    away = dataclasses.replace(frames[0], gt_pose=se3.make_pose(None, [0.0, 0.0, 3.0]) @ frames[0].gt_pose)
    frames_away = frames + [away]                      # position 8: looks 3 m past the others
    visits = audit_revisits(frames_away, [6, 7], [8, 0, 1, 2, 3])
    assert [v.next_index for v in visits] == [6, 7] and all(v.valid for v in visits)
    assert [v.next_frame for v in visits] == [frames[6].index, frames[7].index]
    assert all(v.index in (0, 1, 2, 3) and v.frame == frames[v.index].index for v in visits)   # never the one away
    assert max(v.correction_m for v in visits) < 0.01
    assert audit_ground_truth(frames)[2].next_index == 3   # a consecutive step: the next position
    with pytest.raises(InputError, match="consecutive steps"):
        corrected_ground_truth(np.asarray([f.gt_pose for f in frames]), visits)


def test_a_revisit_measures_ground_truth_that_drifted_between_the_visits(frames):
    """Steps 4 -> 5, 5 -> 6 and 6 -> 7 of the ground truth each jump 1.5 cm, so frame 7 is 4.5 cm
    off frames 0..3: the consecutive audit sees three small jumps, the revisit audit the whole drift."""
    drifted = frames
    for position in (5, 6, 7):
        drifted = jumped_ground_truth(drifted, position, se3.make_pose(None, [0.0, 0.0, 0.015]))
    visits = audit_revisits(drifted, [7], [0, 1, 2, 3])
    assert visits[0].valid and 0.035 < visits[0].correction_m < 0.055
    assert visits[0].fitness_depth > visits[0].fitness_gt
    assert max(s.correction_m for s in audit_ground_truth(drifted)) < 0.025


def test_a_revisit_without_overlap_is_not_tested_and_bad_positions_are_refused(frames):
    away = dataclasses.replace(frames[5], gt_pose=se3.make_pose(None, [20.0, 0.0, 0.0]) @ frames[5].gt_pose)
    visits = audit_revisits(frames[:4] + [away], [4], [0, 1, 2, 3])
    assert not visits[0].valid and np.isnan(visits[0].correction_m)
    relative = np.linalg.inv(frames[visits[0].index].gt_pose) @ away.gt_pose
    np.testing.assert_allclose(visits[0].depth_relative, relative, atol=1e-9)   # the ground truth's, untested
    assert not audit_revisits(frames, [2], [2])[0].valid                         # never paired with itself
    with pytest.raises(InputError, match="min_overlap"):
        audit_revisits(frames, [5], [0], min_overlap=0.0)
    with pytest.raises(InputError, match="outside the 8 frames"):
        audit_revisits(frames, [8], [0])
    with pytest.raises(InputError, match="at least one reference"):
        audit_revisits(frames, [5], [])


def test_the_seven_scenes_ground_truth_drifts_between_its_visits(sevenscenes_dir):
    """Frame 450 sees again what frame 288 saw: the depth moves the ground truth's relative
    pose by ~6.5 cm (issue 16's fixes in a map of frames 0-299 are measured against it)."""
    real = voxslam.open_dataset(sevenscenes_dir)
    pair = [next(iter(FrameWindow(real, k, k + 1))) for k in (288, 450)]
    visit = audit_revisits(pair, [1], [0])[0]
    assert visit.valid and (visit.frame, visit.next_frame) == (288, 450)
    assert 0.05 < visit.correction_m < 0.08 and visit.fitness_depth > visit.fitness_gt + 0.02


def _ate(poses: np.ndarray, reference: np.ndarray) -> float:
    return metrics.ate(voxslam.Trajectory.from_poses(poses), voxslam.Trajectory.from_poses(reference), align="se3").rmse


def test_the_depth_pose_graph_pulls_a_drifted_ground_truth_back_to_the_truth(frames):
    """A ground truth that drifts 1 cm a frame from frame 4 on (4 cm at frame 7): every pair of
    the 8 frames is an edge, the edges disagree with it by centimetres, and the optimum agrees
    with them to millimetres, on the true path; from the true poses it reaches the same optimum."""
    drifted = frames
    for position in (4, 5, 6, 7):
        drifted = jumped_ground_truth(drifted, position, se3.make_pose(None, [0.01, 0.0, 0.0]))
    truth = np.asarray([f.gt_pose for f in frames])
    graph = depth_pose_graph(drifted)
    assert len(graph.edges) == 28 and graph.kept.all()             # 8 frames a few cm apart: every pair
    assert list(graph.frames) == [f.index for f in frames]
    np.testing.assert_allclose(graph.initial, graph.ground_truth, atol=1e-9)
    assert graph.residual_gt_m.max() > 0.03 and np.median(graph.residual_m) < 0.004
    assert _ate(graph.ground_truth, truth) > 0.01 > 0.004 > _ate(graph.poses, truth)
    from_truth = depth_pose_graph(drifted, initial=truth)
    assert _ate(from_truth.poses, graph.poses) < 0.002
    np.testing.assert_allclose(from_truth.ground_truth, graph.ground_truth)   # scored against the given one
    with pytest.raises(InputError, match="one 4x4 per frame"):
        depth_pose_graph(frames, initial=truth[:5])


def test_the_plane_information_of_a_bare_wall_leaves_its_slide_free():
    """Points on the plane z = 1 with normals +z: the edge is held along z and in the two
    tilts, not along the wall (x, y) nor about its normal."""
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 21), np.linspace(-1, 1, 21)), -1).reshape(-1, 2)
    wall = np.column_stack([grid, np.ones(len(grid))])
    info = plane_information(wall, wall, np.tile([0.0, 0.0, 1.0], (len(wall), 1)), np.eye(4), 0.01)
    assert info[5, 5] == pytest.approx(len(wall)) and info[3, 3] == info[4, 4] == 0.0
    assert info[2, 2] == 0.0 and info[0, 0] > 0 and info[1, 1] > 0   # rotation about the normal: free
    far = se3.make_pose(None, [0.0, 0.0, 0.5])
    assert not plane_information(wall, wall, np.tile([0.0, 0.0, 1.0], (len(wall), 1)), far, 0.01).any()


def test_the_seven_scenes_depth_holds_together_a_path_5_cm_from_its_ground_truth(sevenscenes_dir):
    """Every 30th of the 600 frames a node: the depth's edges disagree with the ground truth by
    ~1.7 cm (median), the optimum satisfies them to ~3 mm and lies ~5 cm (ATE) from the ground
    truth: the 7-Scenes ATE target of 0.02 m (issue 13) is finer than this ground truth."""
    real = voxslam.open_dataset(sevenscenes_dir)
    graph = depth_pose_graph([real[i] for i in range(0, 600, 30)])
    assert len(graph.edges) > 30 and graph.kept.all()
    assert np.median(graph.residual_gt_m) > 0.01 > 0.005 > np.median(graph.residual_m)
    assert 0.04 < _ate(graph.poses, graph.ground_truth) < 0.06


def _nodding_poses(n: int = 120, tilt_gain: float = 1.0) -> np.ndarray:
    """A camera that nods, pans and rolls (each a sinusoid of its own period), its tilt (about
    the sensor's x) steps scaled by ``tilt_gain``: what an estimate that tilts less does."""
    t = np.arange(n)
    rates = np.radians(np.stack([0.6 * np.sin(t / 7.0), 0.9 * np.cos(t / 11.0), 0.3 * np.sin(t / 5.0)], axis=1))
    rates[:, 0] *= tilt_gain
    poses = [se3.make_pose(se3.rotvec_to_matrix(np.radians([0.0, 0.0, 90.0])))]   # a world yaw: sensor != world axes
    for k in range(1, n):
        step = se3.make_pose(se3.rotvec_to_matrix(rates[k]), [0.005, 0.0, 0.002])
        poses.append(poses[-1] @ step)
    return np.asarray(poses)


def test_the_rotation_gain_finds_an_estimate_that_tilts_less():
    truth, estimate = _nodding_poses(), _nodding_poses(tilt_gain=0.9)
    gain = rotation_gain(relative_rotations(estimate, 10)[0], relative_rotations(truth, 10)[0])
    assert np.allclose(gain, (0.9, 1.0, 1.0), atol=0.01)
    same = rotation_gain(relative_rotations(truth, 10)[0], relative_rotations(truth, 10)[0])
    assert np.allclose(same, 1.0, atol=1e-12)
    rotations, first = relative_rotations(truth, 10, skip=[50])   # the pairs 41..50 span the step 50 -> 51
    assert len(first) == 110 - 10 and not set(first) & set(range(41, 51)) and {40, 51} <= set(first)
    for delta in (0, 120, np.nan, None, 2.5, "10", True):
        with pytest.raises(InputError, match="delta"):
            relative_rotations(truth, delta)
    for skip in (None, "12", [np.nan], [-1]):
        with pytest.raises(InputError, match="skip"):
            relative_rotations(truth, 10, skip=skip)
    with pytest.raises(InputError, match="from 1 to 0"):
        relative_rotations(np.eye(4), 1)                # one pose: no pair
    with pytest.raises(MetricsError, match="poses"):
        relative_rotations(np.zeros((5, 3, 3)), 1)
    with pytest.raises(InputError, match="same pairs"):
        rotation_gain(rotations, rotations[:-1])
    with pytest.raises(InputError, match="reference does not rotate about axis y"):
        rotation_gain(rotations, np.repeat(se3.rotvec_to_matrix(np.array([0.01, 0.0, 0.0]))[None], len(rotations), 0))
    nan = rotations.copy()
    nan[3, 0, 0] = np.nan
    for bad, name in ((nan, "estimated: entry 3"), (2 * rotations, "estimated: entry 0"), (rotations[:0], "estimated")):
        with pytest.raises(InputError, match=name):
            rotation_gain(bad, rotations)


@pytest.mark.filterwarnings("ignore:.*appear on more than one line")   # fr2/desk's ground truth repeats one stamp
@pytest.mark.parametrize("estimate, truth", [("freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt"),
                                             ("fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt")])
def test_slam_on_a_kinect_turns_the_camera_as_far_as_motion_capture_does(trajectories_dir, estimate, truth):
    """What the 7-Scenes tilt gain (0.886 against its KinectFusion ground truth) is compared
    with: two SLAM estimates from other Kinects against motion capture (TUM RGB-D: RGBD-SLAM
    on fr1/xyz, ORB-SLAM on fr2/desk) make 1.036 / 0.982 / 1.023 and 0.973 / 0.989 / 1.022 of
    its rotation over 10 frames, tilt / pan / roll, within 4 % where 7-Scenes is 11 % off."""
    est, ref = voxslam.Trajectory.read(trajectories_dir / estimate), voxslam.Trajectory.read(trajectories_dir / truth)
    i, j = metrics.associate(est.stamps, ref.stamps, max_diff=0.01)
    gain = rotation_gain(relative_rotations(est.poses[i], 10)[0], relative_rotations(ref.poses[j], 10)[0])
    assert len(i) > 700 and np.all(np.abs(gain - 1.0) < 0.05), gain


def test_the_baseline_audit_agrees_with_an_exact_ground_truth(frames):
    steps = audit_baselines(frames, 3, stride=2)
    assert [(s.index, s.next_index) for s in steps] == [(0, 3), (2, 5), (4, 7)]
    assert all(s.valid and s.correction_m < 0.005 and s.correction_deg < 0.3 for s in steps)
    with pytest.raises(InputError, match="more than 8 frames"):
        audit_baselines(frames, 8)
    for stride in (0, np.inf, None):
        with pytest.raises(InputError, match="stride"):
            audit_baselines(frames, 2, stride=stride)


def test_the_audit_plot_marks_the_suspect_steps(frames):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    from voxslam.viz.validation import plot_ground_truth_audit

    jump = se3.make_pose(None, [0.04, 0.0, 0.0])
    steps = audit_ground_truth(_with_glitch(frames, jump))
    ax = plot_ground_truth_audit(steps, suspects=suspect_steps(steps))
    red = [p for p in ax.patches if p.get_facecolor() == to_rgba("tab:red")]
    assert len(ax.patches) == len(steps) + 1 and len(red) == 1
    assert red[0].get_x() < GLITCH_AT < red[0].get_x() + red[0].get_width()
    plt.close(ax.figure)
