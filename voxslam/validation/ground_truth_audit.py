"""Does a sequence's ground truth agree with its own depth? A frame-to-frame audit.

Ground truth that comes from another tracker (7-Scenes: KinectFusion) carries that tracker's
errors, and a method compared with it is also compared with them. This asks the depth alone: for each pair of
consecutive frames ``k -> k+1`` frame ``k+1``'s cloud is registered onto frame ``k``'s by a
fine point-to-plane ICP started at the ground truth's relative pose ``k_T_k+1``. Where the
ground truth is right, the depth moves it by about its noise (millimetres) and the fit does
not improve; where the ground truth jumped, the depth moves it back by the jump and the
fit improves clearly (more of the frame within the inlier distance, a lower RMSE).

What the audit does not say is how much a jump costs a method's ATE: the tracker that made
the ground truth may also have come back towards its earlier map after the jump, so the
ground truth with the jumped steps replaced by the depth's (:func:`corrected_ground_truth`)
is one model of the truth, not the truth. On 7-Scenes the default method is no closer to it
than to the ground truth as given (``benchmarks/ground_truth_audit.py``).

The same question over a long baseline, :func:`audit_revisits`: a frame that sees again what
an earlier frame saw (a map's keyframe, the start of a loop) is registered onto it from the
ground truth's relative pose. A tracker's ground truth drifts between the visits even where
no single step jumped, and a method compared with it over that baseline (the error of a fix
in a saved map, a closed loop) is also compared with that drift. On 7-Scenes
(``benchmarks/ground_truth_audit.py --revisits 300``: every 10th frame of 300-599 against every
third of 0-299) the depth moves the ground truth between the visits by centimetres where
consecutive steps move by millimetres (frame 450 against 288: 6.5 cm, 1.2 deg).

And over every baseline at once, :func:`depth_pose_graph`: nodes every few frames, an ICP edge
between every pair that overlaps, the robust pose graph optimised. Its optimum is the trajectory
the depth holds together; on 7-Scenes (``benchmarks/ground_truth_audit.py --pose-graph 10``) the
ground truth disagrees with the edges by a median 1.8 cm, the optimum by 3 mm, and the optimum
lies 4.8 cm (ATE) from the ground truth, reached alike from the ground truth and from an estimate.

And axis by axis, :func:`rotation_gain`: how much of the ground truth's rotation over a baseline
an estimate, or the depth alone (:func:`audit_baselines`), makes about each axis of the camera. On
7-Scenes over 10 frames (``benchmarks/ground_truth_audit.py --rotation-gain 10``) both tilt the
camera 11 % less than the ground truth does (gain 0.886 and 0.887 about x), where on the
simulator's exact ground truth the default makes 1.008.

Example (``../shared/data/7scenes``: the step 121 -> 122 is corrected by 3.4 cm / 1.6 deg,
fitness 0.67 -> 0.98, where the median step is corrected by a few millimetres)::

    steps = audit_ground_truth(voxslam.open_dataset(folder))
    for s in suspect_steps(steps):
        print(s.frame, s.correction_m, s.fitness_gt, s.fitness_depth)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from ..core import se3
from ..core.config import IcpConfig
from ..core.errors import InputError
from ..core.frame import Frame
from ..localization.preprocess import downsample, estimate_normals, range_filter, to_open3d
from ..localization.registration import pose_distance, register
from ..loops.graph import PoseGraph, optimize
from .metrics._inputs import as_poses

__all__ = ["GroundTruthStep", "audit_ground_truth", "audit_revisits", "audit_baselines", "relative_rotations",
           "rotation_gain", "suspect_steps", "corrected_ground_truth", "jumped_ground_truth",
           "DepthPoseGraph", "depth_pose_graph", "plane_information", "POSE_GRAPH_MAX_BASELINE", "POSE_GRAPH_MAX_ANGLE_DEG", "POSE_GRAPH_MIN_FITNESS",
           "AUDIT_VOXEL", "REVISIT_COARSE_DISTANCE", "REVISIT_MIN_OVERLAP",
           "AUDIT_MAX_DISTANCE", "AUDIT_MAX_RANGE", "SUSPECT_CORRECTION", "SUSPECT_CORRECTION_DEG"]

AUDIT_VOXEL = 0.02          #: clouds are downsampled to this cell (m) before ICP (0.01 finds the same
                            #: 7-Scenes glitch, 3.50 vs 3.44 cm, at 4x the time: ~1.3 s per pair)
AUDIT_MAX_DISTANCE = 0.05   #: ICP correspondence distance (m): wider than a glitch of a few cm
AUDIT_MAX_RANGE = 4.0       #: range crop (m): farther Kinect depth is too noisy for a mm-level audit
REVISIT_COARSE_DISTANCE = 0.15  #: revisits: overlap is measured, and a first ICP run, at this distance (m): a long baseline's drift
REVISIT_MIN_OVERLAP = 0.2   #: revisits: a query is paired only with a reference of at least this overlap at the ground truth
SUSPECT_CORRECTION = 0.02   #: a step the depth corrects by more than this (m) ...
SUSPECT_CORRECTION_DEG = 1.0  #: ... or this (deg) is suspect ...
SUSPECT_FITNESS_GAIN = 0.02  #: ... when the correction also explains this much more of the frame


@dataclass(frozen=True)
class GroundTruthStep:
    """The audit of one ground-truth step: a pair of consecutive frames of the sequence
    (:func:`audit_ground_truth`), or a frame and the earlier frame it sees again
    (:func:`audit_revisits`).

    Attributes:
        index: position of the pair's first frame in the audited sequence (the earlier visit).
        frame, next_frame: the two frames' indices in their recording
            (``Frame.meta["source_index"]`` for the frames of a
            :class:`~voxslam.data.FrameWindow` / ``FrameSelection``, else ``Frame.index``).
        valid: the depth registration succeeded (both clouds had points, ICP found overlap);
            when false the correction and the depth's fit are NaN: nothing was tested.
        gt_step_m: length of the ground truth's relative translation (m).
        correction_m, correction_deg: how far the depth moves the ground truth's relative pose.
        fitness_gt, fitness_depth: share of the second frame's cells within half the ICP
            distance of the first frame's at the ground truth's relative pose, and after ICP.
        rmse_gt_m, rmse_depth_m: the inlier RMSE (m) at the same two poses.
        depth_relative: 4x4 ``first_T_second`` the depth found (the ground truth's when invalid).
        points: the two frames' cell counts after the range crop and downsampling.
        next_index: position of the second frame (``index + 1`` for a consecutive step).
    """

    index: int
    frame: int
    next_frame: int
    valid: bool
    gt_step_m: float
    correction_m: float
    correction_deg: float
    fitness_gt: float
    fitness_depth: float
    rmse_gt_m: float
    rmse_depth_m: float
    depth_relative: np.ndarray
    points: tuple[int, int]
    next_index: int = -1

    def __post_init__(self) -> None:
        if self.next_index < 0:
            object.__setattr__(self, "next_index", self.index + 1)


def _cloud(points: np.ndarray, voxel: float, max_range: float) -> np.ndarray:
    return downsample(range_filter(points, 0.0, max_range), voxel)


def _fit(source: np.ndarray, tree: cKDTree | None, transform: np.ndarray, inlier: float) -> tuple[float, float]:
    """(fitness, inlier RMSE m) of ``source`` moved by ``transform`` against the tree's
    points; NaN, NaN when either cloud is empty."""
    if tree is None or len(source) == 0:
        return float("nan"), float("nan")
    moved = source @ transform[:3, :3].T + transform[:3, 3]
    d, _ = tree.query(moved, distance_upper_bound=inlier)
    ok = np.isfinite(d)
    return float(ok.mean()), float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("nan")


def _ground_truth(frame: Frame, position: int) -> np.ndarray:
    pose = frame.gt_pose
    if pose is None:
        raise InputError(f"frame {frame.index} (position {position}) has no ground-truth pose: the audit compares "
                         "the ground truth with the depth, give a sequence with ground truth")
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InputError(f"frame {frame.index} (position {position}): the ground-truth pose must be a finite 4x4 "
                         f"world_T_sensor matrix, got {pose.shape if pose.shape != (4, 4) else 'non-finite values'}")
    return pose


def _rigid(transform: np.ndarray) -> np.ndarray:
    """``transform`` with its rotation re-orthonormalized (ground truth rounded in a text file
    is rigid only to its last printed digit)."""
    out = transform.copy()
    out[:3, :3] = se3.orthonormalize(out[:3, :3])
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def audit_ground_truth(frames: Iterable[Frame], voxel: float = AUDIT_VOXEL, max_distance: float = AUDIT_MAX_DISTANCE,
                       max_range: float = AUDIT_MAX_RANGE) -> list[GroundTruthStep]:
    """Audit every consecutive pair of ``frames`` (each with ``gt_pose``; sensor-frame points,
    m): see the module docstring. Returns one :class:`GroundTruthStep` per pair; a pair whose
    clouds are empty after the ``max_range`` crop, or too small to register, is returned with
    ``valid=False`` (nothing tested), not as agreement.

    Raises:
        InputError: a frame without a finite 4x4 ground-truth pose, or fewer than two frames.
    """
    clouds, poses, indices = _prepare(frames, voxel, max_range)
    return [_audit_pair(clouds, poses, indices, k, k + 1, voxel, (max_distance,), max_distance / 2)
            for k in range(len(clouds) - 1)]


def audit_baselines(frames: Iterable[Frame], delta: int, stride: int = 1, voxel: float = AUDIT_VOXEL,
                    max_distance: float = AUDIT_MAX_DISTANCE, max_range: float = AUDIT_MAX_RANGE) -> list[GroundTruthStep]:
    """:func:`audit_ground_truth` over a longer baseline: frame ``k + delta`` registered onto
    frame ``k`` (every ``stride``-th ``k``) from the ground truth's relative pose, an ICP at
    ``max_distance`` then at half of it, the fits measured within a quarter of it. What the
    depth alone says the camera did over ``delta`` frames, for :func:`rotation_gain` (one
    step's few tenths of a degree are within the depth's noise; ten steps' few degrees are not).

    Raises:
        InputError: ``delta`` or ``stride`` not a whole number >= 1, or no pair (``delta`` >= the
            frame count); a frame without a finite 4x4 ground-truth pose.
    """
    delta, stride = _whole(delta, "delta"), _whole(stride, "stride")
    clouds, poses, indices = _prepare(frames, voxel, max_range)
    if delta >= len(clouds):
        raise InputError(f"a baseline of delta={delta} frames needs more than {delta} frames, got {len(clouds)}")
    targets: dict = {}
    return [_audit_pair(clouds, poses, indices, k, k + delta, voxel, (max_distance, max_distance / 2),
                        max_distance / 4, targets) for k in range(0, len(clouds) - delta, stride)]


def relative_rotations(poses: np.ndarray, delta: int, skip: Iterable[int] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The rotations ``k_R_k+delta`` (M, 3, 3; the sensor frame of ``k``) of (N, 4, 4)
    ``world_T_sensor`` poses and their first positions ``k`` (M,), leaving out every pair that
    spans a step of ``skip`` (positions ``j`` of steps ``j -> j+1``: a ground-truth jump that is
    not the camera's motion).

    Raises:
        InputError: ``delta`` not a whole number from 1 to N - 1, or an entry of ``skip`` not a
            whole number >= 0. MetricsError: ``poses`` not finite rigid (N, 4, 4) poses.
    """
    poses = as_poses(poses, "poses")
    delta = _whole(delta, "delta")
    if delta >= len(poses):
        raise InputError(f"delta must be a whole number of frames from 1 to {len(poses) - 1} (N - 1), got {delta}")
    if skip is None or isinstance(skip, (str, bytes)):
        raise InputError(f"skip must be a list of step positions (whole numbers), got {skip!r}")
    skipped = np.zeros(len(poses) - delta, dtype=bool)
    for j in skip:
        j = _whole(j, "each position of skip", minimum=0)
        skipped[max(0, j - delta + 1):j + 1] = True
    first = np.flatnonzero(~skipped)
    rotations = np.swapaxes(poses[first, :3, :3], 1, 2) @ poses[first + delta, :3, :3]
    return rotations, first


def rotation_gain(estimated: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """How much of the reference's rotation the estimate makes, per axis of the sensor frame:
    for (M, 3, 3) relative rotations of the same pairs (e.g. :func:`relative_rotations` of an
    estimate and of its ground truth), the least-squares slope through the origin of the
    estimate's rotation-vector component on the reference's, axis by axis (3,). 1 on every
    axis: the same motion; 0.9 on x (the camera's tilt, for an optical frame): the estimate
    tilts the camera 10 % less than the reference does. Over one-frame pairs the reference's
    own noise is a large part of each rotation and pulls the slope below 1; over ten frames the
    rotations are about ten times larger and the noise's share small (7-Scenes,
    ``benchmarks/ground_truth_audit.py --rotation-gain 10``).

    Raises:
        InputError: either is not a non-empty (M, 3, 3) stack of finite rotations, the two differ
            in length, or the reference does not rotate about an axis.
    """
    estimated, reference = _rotations(estimated, "estimated"), _rotations(reference, "reference")
    if len(estimated) != len(reference):
        raise InputError(f"rotation_gain takes the same pairs twice: estimated has {len(estimated)} rotations, "
                         f"reference {len(reference)}")
    est, ref = se3.matrix_to_rotvec(estimated), se3.matrix_to_rotvec(reference)
    power = np.sum(ref ** 2, axis=0)
    if not (power > 0).all():
        raise InputError(f"reference does not rotate about axis {'xyz'[int(np.argmin(power))]} over these "
                         f"{len(reference)} pairs: no gain to measure")
    return np.sum(est * ref, axis=0) / power


def _whole(value, name: str, minimum: int = 1) -> int:
    """``value`` as an int of at least ``minimum``, else an InputError naming ``name``."""
    try:
        ok = (not isinstance(value, (bool, np.bool_, str, bytes)) and float(value) == int(value)
              and int(value) >= minimum)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise InputError(f"{name} must be a whole number >= {minimum} (frames), got {value!r}")
    return int(value)


def _rotations(value, name: str) -> np.ndarray:
    """(M, 3, 3) float64 rotations, M >= 1, each finite and orthonormal with determinant +1."""
    try:
        rotations = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an (M, 3, 3) stack of rotation matrices, got {type(value).__name__}") from None
    if rotations.ndim != 3 or rotations.shape[1:] != (3, 3) or len(rotations) == 0:
        raise InputError(f"{name}: expected a non-empty (M, 3, 3) stack of rotation matrices, got shape "
                         f"{rotations.shape}")
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    bad = se3.first_non_rigid(poses, rotation_tol=se3.USER_ROTATION_TOL)
    if bad is not None:
        raise InputError(f"{name}: entry {bad} is not a rotation (finite, orthonormal, determinant +1): "
                         f"{np.round(rotations[bad], 6).tolist()}")
    return rotations


def _prepare(frames: Iterable[Frame], voxel: float, max_range: float) -> tuple[list, list, list]:
    """The audit's clouds, checked ground-truth poses and recording indices of ``frames``."""
    clouds, poses, indices = [], [], []
    for position, frame in enumerate(frames):
        poses.append(_ground_truth(frame, position))
        clouds.append(_cloud(frame.points, voxel, max_range))
        indices.append(int((frame.meta or {}).get("source_index", frame.index)))
    if len(clouds) < 2:
        raise InputError(f"the ground-truth audit needs at least two frames, got {len(clouds)}")
    return clouds, poses, indices


def _audit_pair(clouds: list, poses: list, indices: list, first: int, second: int, voxel: float,
                distances: tuple[float, ...], inlier: float, targets: dict | None = None,
                criteria: IcpConfig | None = None) -> GroundTruthStep:
    """Register cloud ``second`` onto cloud ``first`` from the ground truth's relative pose, one
    point-to-plane ICP per correspondence distance of ``distances`` (m, widest first; none: the
    pair is not tested), and compare; the fits are measured within ``inlier`` (m). ``targets``
    keeps each target's tree and normals for the next pair that uses it."""
    source, target = clouds[second], clouds[first]
    relative = _rigid(np.linalg.inv(poses[first]) @ poses[second])
    cache = {} if targets is None else targets
    if first not in cache:
        normals = estimate_normals(target, radius=3 * voxel) if len(target) >= 3 else None
        cache[first] = (cKDTree(target) if len(target) else None,
                        None if normals is None else to_open3d(target, normals), normals)
    tree, prepared, _ = cache[first]
    valid = bool(distances) and len(source) >= 3 and len(target) >= 3
    depth = relative
    if valid:
        for distance in distances:
            result = register(source, prepared, depth, distance, criteria or _CRITERIA, "point_to_plane")
            valid = valid and result.valid
            depth = result.transformation if result.valid else depth
    depth = depth if valid else relative
    nan = float("nan")
    dist, angle = pose_distance(relative, depth) if valid else (nan, nan)
    fit_gt, rmse_gt = _fit(source, tree, relative, inlier)
    fit_depth, rmse_depth = _fit(source, tree, depth, inlier) if valid else (nan, nan)
    return GroundTruthStep(first, indices[first], indices[second], valid, float(np.linalg.norm(relative[:3, 3])),
                           dist, angle, fit_gt, fit_depth, rmse_gt, rmse_depth, depth, (len(target), len(source)),
                           second)


_CRITERIA = IcpConfig(max_iterations=60, relative_fitness=1e-9, relative_rmse=1e-9)
#: the pose graph's edges stop once converged (hundreds of pairs; the audits above run all 60 iterations)
_GRAPH_CRITERIA = IcpConfig(max_iterations=60, relative_fitness=1e-6, relative_rmse=1e-6)


def audit_revisits(frames: Iterable[Frame], queries, references, voxel: float = AUDIT_VOXEL,
                   max_distance: float = AUDIT_MAX_DISTANCE, max_range: float = AUDIT_MAX_RANGE,
                   min_overlap: float = REVISIT_MIN_OVERLAP) -> list[GroundTruthStep]:
    """The ground truth over long baselines: each of ``queries`` (positions in ``frames``) is
    paired with the one of ``references`` (positions; typically the earlier visits, a query
    itself is skipped) that overlaps it most at the ground truth's relative pose (its share of
    cells within :data:`REVISIT_COARSE_DISTANCE`, so a drifted pair still counts; a tie goes to
    the later reference), and registered onto it by depth alone: an ICP at
    :data:`REVISIT_COARSE_DISTANCE`, then one at ``max_distance`` (m). Returns one
    :class:`GroundTruthStep` per query (``index`` the reference's position, ``next_index`` the
    query's; its correction is how far the depth moves the ground truth over that baseline);
    a query no reference overlaps by ``min_overlap`` is returned with ``valid=False`` (nothing
    tested, the ground truth's relative pose as ``depth_relative``).

    Raises:
        InputError: a frame without a finite 4x4 ground-truth pose, fewer than two frames, a
            position outside ``frames``, no reference, or ``min_overlap`` not in (0, 1].
    """
    if not 0.0 < min_overlap <= 1.0:
        raise InputError(f"revisit audit: min_overlap must be in (0, 1], got {min_overlap}")
    clouds, poses, indices = _prepare(frames, voxel, max_range)
    queries, references = [int(q) for q in queries], sorted({int(r) for r in references})
    bad = [p for p in queries + references if not 0 <= p < len(clouds)]
    if bad:
        raise InputError(f"revisit audit: positions {bad[:5]} are outside the {len(clouds)} frames given")
    if not references:
        raise InputError("revisit audit: give at least one reference position (the earlier visits)")
    trees = {r: cKDTree(clouds[r]) for r in references if len(clouds[r])}
    out, targets = [], {}
    for q in queries:
        scored = [(_fit(clouds[q], trees.get(r), _rigid(np.linalg.inv(poses[r]) @ poses[q]),
                        REVISIT_COARSE_DISTANCE)[0], r) for r in references if r != q]
        overlap, best = max((s for s in scored if np.isfinite(s[0])), default=(0.0, scored[0][1] if scored else q))
        distances = (REVISIT_COARSE_DISTANCE, max_distance) if overlap >= min_overlap else ()   # () = untested
        out.append(_audit_pair(clouds, poses, indices, best, q, voxel, distances, max_distance / 2, targets))
    return out


POSE_GRAPH_MAX_BASELINE = 0.5   #: depth pose graph: node pairs at most this far apart (m) ...
POSE_GRAPH_MAX_ANGLE_DEG = 30.0  #: ... and turned at most this much (deg) at the start poses are registered ...
POSE_GRAPH_MIN_FITNESS = 0.5     #: ... and kept as a loop edge when the depth then explains this share of the frame


@dataclass(frozen=True)
class DepthPoseGraph:
    """The trajectory the depth alone holds together: :func:`depth_pose_graph`.

    Attributes:
        frames: the nodes' indices in their recording (as :class:`GroundTruthStep` names them).
        initial: (N, 4, 4) ``world_T_sensor`` the graph started from (the ground truth by default).
        poses: (N, 4, 4) the optimised ``world_T_sensor``; node 0 keeps its initial pose.
        ground_truth: (N, 4, 4) the nodes' ground truth.
        edges: the measured node pairs, one :class:`GroundTruthStep` each (positions are node
            numbers; its correction is against ``initial``); consecutive nodes are odometry edges.
        kept: per edge, whether the optimisation kept it (a loop edge the rest contradicts is pruned).
        residual_gt_m: per edge, how far (m, translation) the ground truth's relative pose of
            the pair is from the depth's.
        residual_m: the same for the optimised poses.
    """

    frames: np.ndarray
    initial: np.ndarray
    poses: np.ndarray
    ground_truth: np.ndarray
    edges: list
    kept: np.ndarray
    residual_gt_m: np.ndarray
    residual_m: np.ndarray


def _edge_residuals(edges: list, poses: np.ndarray) -> np.ndarray:
    """Per edge, the translation (m) of ``inv(depth first_T_second) @ inv(P_first) @ P_second``."""
    return np.array([np.linalg.norm((se3.inverse(e.depth_relative) @ se3.inverse(poses[e.index])
                                     @ poses[e.next_index])[:3, 3]) for e in edges])


def plane_information(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray,
                      target_T_source: np.ndarray, max_distance: float, tree: cKDTree | None = None) -> np.ndarray:
    """6x6 point-to-plane information of a relative pose (Open3D order: rotation, translation):
    ``sum J^T J`` with ``J = [(p x n)^T, n^T]`` over the source points that land within
    ``max_distance`` (m) of a target point ``p`` with normal ``n``. Unlike the point-to-point
    information (:func:`voxslam.loops.graph.information_matrix`), a direction the matched planes
    leave free (along a bare wall) gets no information, so the pose graph does not hold an
    edge that slid there. ``tree``: a ``cKDTree`` of ``target`` already built."""
    moved = source @ target_T_source[:3, :3].T + target_T_source[:3, 3]
    d, idx = (cKDTree(target) if tree is None else tree).query(moved, distance_upper_bound=float(max_distance))
    hit = np.isfinite(d)
    p, n = target[idx[hit]], target_normals[idx[hit]]
    jac = np.hstack([np.cross(p, n), n])
    return jac.T @ jac


def depth_pose_graph(frames: Iterable[Frame], initial: np.ndarray | None = None,
                     max_baseline: float = POSE_GRAPH_MAX_BASELINE, max_angle_deg: float = POSE_GRAPH_MAX_ANGLE_DEG,
                     min_fitness: float = POSE_GRAPH_MIN_FITNESS, voxel: float = AUDIT_VOXEL,
                     max_distance: float = AUDIT_MAX_DISTANCE, max_range: float = AUDIT_MAX_RANGE) -> DepthPoseGraph:
    """The trajectory of ``frames`` (the nodes, e.g. every 10th frame of a sequence, each with
    ``gt_pose``) that agrees best with their depth: every pair of nodes within
    ``max_baseline`` (m) and ``max_angle_deg`` at the ``initial`` poses (default: the ground
    truth) is registered by depth alone from its initial relative pose (point-to-plane ICP at
    ``max_distance``, then at half of it), consecutive nodes always (odometry edges), other
    pairs kept as loop edges when the depth then explains ``min_fitness`` of the frame; each
    edge weighted by its point-to-plane information (:func:`plane_information`); the pose graph
    (:func:`voxslam.loops.graph.optimize`, robust: a loop edge the rest contradicts is pruned) is
    optimised with node 0 held.

    What it answers: how far a ground truth that came from another tracker is from what the
    depth holds together over every baseline it overlaps. The same optimum reached from the
    ground truth and from an estimate is a property of the depth (given the camera model), not
    of either start. Not the truth: where geometry is degenerate (a bare wall) an ICP edge can
    slide, and the sensor's own distortion is in every edge.

    Raises:
        InputError: a frame without a finite 4x4 ground-truth pose, fewer than two frames,
            ``initial`` of another shape than (N, 4, 4) or non-finite.
    """
    clouds, truth, indices = _prepare(frames, voxel, max_range)
    truth = np.asarray(truth)
    start = truth.copy() if initial is None else np.asarray(initial, dtype=np.float64)
    if start.shape != truth.shape or not np.isfinite(start).all():
        raise InputError(f"depth pose graph: initial poses must be finite, one 4x4 per frame {truth.shape}, "
                         f"got {start.shape}")
    start = np.array([_rigid(p) for p in start])
    graph = PoseGraph()
    for pose in start:
        graph.add_node(pose)
    edges, targets = [], {}
    for first in range(len(clouds)):
        for second in range(first + 1, len(clouds)):
            distance, angle = pose_distance(start[first], start[second])
            odometry = second == first + 1
            if not odometry and (distance > max_baseline or angle > max_angle_deg):
                continue
            step = _audit_pair(clouds, start, indices, first, second, voxel, (max_distance, max_distance / 2),
                               max_distance / 2, targets, _GRAPH_CRITERIA)
            if not step.valid or (not odometry and not step.fitness_depth >= min_fitness):
                continue
            tree, _, normals = targets[first]   # _audit_pair's tree and normals of this target
            info = plane_information(clouds[second], clouds[first], normals, step.depth_relative, max_distance / 2, tree)
            graph.add_edge(second, first, step.depth_relative, info, loop=not odometry)
            edges.append(step)
    result = optimize(graph, max_correspondence_distance=max_distance / 2, reference_node=0)
    return DepthPoseGraph(np.asarray(indices), start, result.poses, truth, edges, result.kept,
                          _edge_residuals(edges, truth), _edge_residuals(edges, result.poses))


def suspect_steps(steps: list[GroundTruthStep], min_correction: float = SUSPECT_CORRECTION,
                  min_correction_deg: float = SUSPECT_CORRECTION_DEG,
                  min_fitness_gain: float = SUSPECT_FITNESS_GAIN) -> list[GroundTruthStep]:
    """The steps whose ground truth the depth contradicts: a valid registration corrected the
    step by more than ``min_correction`` (m) or ``min_correction_deg`` (deg), with a fitness
    gain of at least ``min_fitness_gain``; largest translation correction first."""
    bad = [s for s in steps if s.valid and (s.correction_m > min_correction or s.correction_deg > min_correction_deg)
           and s.fitness_depth - s.fitness_gt >= min_fitness_gain]
    return sorted(bad, key=lambda s: (s.correction_m, s.correction_deg), reverse=True)


def corrected_ground_truth(poses: np.ndarray, steps: list[GroundTruthStep]) -> np.ndarray:
    """(N, 4, 4) ``poses`` (the audited ground truth, in sequence order) with each of
    ``steps`` (e.g. :func:`suspect_steps`) replaced by the depth's relative pose, every later
    pose moved with it: one model of what the tracker that made the ground truth should have
    reported (see the module docstring for why it is not the truth)."""
    skipping = [s for s in steps if s.next_index != s.index + 1]
    if skipping:
        raise InputError(f"corrected_ground_truth takes consecutive steps (audit_ground_truth); the step "
                         f"{skipping[0].index} -> {skipping[0].next_index} is a revisit (audit_revisits)")
    out = np.array(poses, dtype=np.float64)
    for s in sorted(steps, key=lambda s: s.index):
        k = s.index
        move = out[k] @ s.depth_relative @ np.linalg.inv(out[k + 1])
        out[k + 1:] = move @ out[k + 1:]
    return out


def jumped_ground_truth(frames: list[Frame], position: int, jump: np.ndarray) -> list[Frame]:
    """``frames`` with the ground truth from ``position`` on moved by ``jump`` (4x4, in the frame
    of camera ``position``): the step ``position - 1 -> position`` jumps, the later steps keep
    their relative poses (what a tracker's momentary glitch does to its ground truth; for
    teaching and testing the audit). The frames' points are shared, not copied."""
    at = np.asarray(frames[position].gt_pose, dtype=np.float64)
    world_jump = at @ np.asarray(jump, dtype=np.float64) @ se3.inverse(at)
    return [f if k < position else dataclasses.replace(f, gt_pose=world_jump @ f.gt_pose)
            for k, f in enumerate(frames)]
