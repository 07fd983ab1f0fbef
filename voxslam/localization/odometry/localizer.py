"""The default localizer: robust point-to-plane ICP against a local voxel map.

:class:`LocalMapOdometry` (``localization.method: local_map``, section ``odometry``) keeps
the thesis's structure — keyframes decided by motion from the last keyframe, a novelty
ratio deciding what enters the map — and replaces its registration by what real-time
RGB-D odometry needs (KISS-ICP, KinectFusion):

1. **Preprocess once** (``preprocess`` timing): range crop (``sensor.min_range`` /
   ``sensor.max_range``) + voxel centroids (cell ``odometry.voxel_factor x map.voxel_size``) in one pass
   over the raw frame (:func:`voxslam.localization.odometry.local_map.voxel_centroids`); the coarse cloud is
   downsampled from those centroids, not from the raw frame.
2. **Motion prior** (``odometry.motion_prior``): the constant-velocity prediction
   (:class:`voxslam.localization.odometry.motion.ConstantVelocity`) is the ICP initial guess.
   Its velocity changes by at most :data:`MAX_ACCELERATION` / :data:`MAX_ANGULAR_ACCELERATION_DEG`
   per second between frames, so one bad registration does not become the velocity every
   later frame starts from (a runaway along an axis the geometry does not constrain).
3. **Registration against the local map** (``odometry.local_map``): one averaged point and
   a normal per map cell, built from the keyframes. The map is a sliding window: it keeps
   only the cells the last ``odometry.local_map_keyframes`` keyframes observed (every keyframe
   refreshes it; only the novel ones also go to the voxel map). An older map holds the
   same walls as seen from poses that have drifted since: registering to both copies at
   once pulls the pose between them and into wrong minima (measured with the odometry
   alone on the clean built-in sequence, a window of 5 against keeping every cell: ATE 0.196 -> 0.061 m;
   simulator seed 1: 1.65 -> 0.026 m, at the time). Too short a window forgets what the
   camera saw a few seconds ago, and a camera that keeps looking around one room (7-Scenes:
   600 frames, 63 keyframes along a path 1.8 m across) then tracks frame-to-recent-frames and random-walks.
   Measured with ``benchmarks/suite.py --systems default`` (loop closure on, AMD EPYC, stop 36),
   ATE for 5 / 15 / 20 / every keyframe: 7-Scenes 0.0290 / 0.0234 / 0.0225 / 0.0225 m (the
   odometry alone at 5 / 15 / 20 / all: 0.0453 / 0.0325 / 0.0286 / 0.0233); the nine simulator runs (seeds
   0-2, clean, thesis noise, sensor noise) 0.0071-0.0150 / 0.0077-0.0145 / 0.0081-0.0177 m,
   and with every keyframe up to 0.0455 m (seed 0, thesis noise: there drift does make old
   copies disagree). The default stays 5: over the doorway prefix of ``tests/test_stability.py``
   a run started one frame later moves the ATE by +2.8 % at 5, but by -10.8 % at 15 and -13.6 %
   at 20 (10 um jitters: within 5.1 % at 15; the test allows 10 %), so a longer window is not yet
   as stable; a camera that stays in one room can set ``odometry.local_map_keyframes: 15``. With
   ``local_map: false`` the map holds only the previous frame (frame-to-frame, for the
   ablation).
4. **Robust, coarse-to-fine ICP**: Gauss-Newton on point-to-plane residuals with an IRLS
   kernel (``robust_kernel``, scale :data:`KERNEL_SCALE_FACTOR` x the map cell), first on the
   coarse cloud with a wider basin (``coarse_to_fine``), then on the full cloud. Residuals
   are weighted by their inverse variance (``depth_weighting``): the source point's from
   the depth-noise model (far points of a structured-light camera are much noisier, sigma
   grows with depth squared) plus, with ``map_variance``, the map point's (the variance of
   its running mean over the views that saw it). With ``anisotropic_variance`` the source
   point's variance is its depth noise along the viewing ray projected on the map normal,
   ``sigma(z)^2 cos^2(n, ray)``, plus one pixel's lateral extent ``(z / 580 px)^2``
   (:func:`~voxslam.core.sensor.lateral_sigma`). Odometry alone, 1 thread, each sequence
   run plain and with two 10 um input jitters (ATE RMSE, m, mean of the three; Intel Xeon
   @ 2.00GHz): simulator seed 0 clean 0.049 -> 0.043, with the thesis noise 0.121 -> 0.073
   (3 -> 0 fallbacks), seed 1 clean 0.078 -> 0.047 (9 fallbacks and a reset -> none),
   7-Scenes 0.0414 -> 0.0401; only the thesis-noise gain is larger than the jitter spread.
   Without the coarse stage the fine stage's basin is narrower with it (the synthetic room
   of the tests: ATE 0.005 -> 0.110 m with ``coarse_to_fine: false``).
5. **Failure handling** (``failure_checks``; the degenerate-axis part for ``weak_axes:
   colour`` and ``prior``, the switching variants; the default ``smooth`` is described
   below): too few matches (``min_fitness``), a high inlier RMSE, an implausible jump away
   from the prior (``max_correction``, ``max_correction_deg``) or a failed solve flag the
   frame (branch ``"fallback"``): the pose is the motion prior's, the map is not touched,
   the velocity is kept, and the next frame starts its coarse stage with a doubled basin to
   recover. After ``reset_after_s``
   seconds without an accepted registration the local map restarts from the current frame
   at the predicted pose (branch ``"reset"``), so a lost tracker tracks again (with the
   drift of the gap). An ill-conditioned translation (an eigenvalue of the mean ``n n^T``
   of the matched normals below :data:`MIN_CONDITIONING`: a wall, a corridor) falls back to
   the prior only along the unconstrained axes (solution remapping): the position along
   them is the prior's, everything else the registration's (``StepResult.degenerate_axes``
   counts them; the frame is not flagged). The jump test above ignores those axes (the
   registration slides freely along them). With ``weak_axes: colour`` and a coloured frame, the
   weak axes then get the shift that aligns the frame's colours with the last keyframes'
   (:mod:`voxslam.localization.odometry.photometric`: floor tiles, a skirting board), when the colour has a
   clear minimum there (``StepResult.color_moved``); otherwise the prior stays. Along the
   weak axes the motion prior's velocity is left as it was (``ConstantVelocity.update(...,
   unobserved=)``): the position there is the prior's or a colour correction, not a measured
   motion, so a wrong colour shift costs one position error instead of becoming a velocity
   that the following degenerate frames extrapolate (odometry alone, 1 thread, 901 frames:
   simulator seed 1 ATE 0.198 m with a reset -> 0.022 m; seed 0 with the thesis noise 0.153
   -> 0.071 m; seed 0 clean 0.050 -> 0.044 m; but seed 0 with 10 um input jitter 0.074 ->
   0.123 m with a reset: the method is still chaotic).
6. **Keyframes and map** (the thesis's test): when the pose moved more than
   ``keyframe.min_distance`` or rotated more than ``keyframe.min_angle_deg`` from the
   last keyframe, the frame becomes a keyframe; if its novelty ratio against the local map
   (points with no map point within :data:`NOVELTY_MATCH_FACTOR` x the map cell) exceeds
   ``keyframe.novelty_threshold``, it is inserted into the local map and returned as a
   :class:`~voxslam.localization.base.MapUpdate` for the voxel map (which the pipeline owns
   and fills; this localizer never reads it).

**The default: a registration continuous in its input** (``odometry.weak_axes: smooth``).
Steps 4-5 above (``weak_axes: colour`` or ``prior``) contain switches, and each turns a
last-digit change of the input into a different pose: a point on a cell face changes cell, a
point on the bisector of two map points changes match, an axis near :data:`MIN_CONDITIONING`
is remapped or not, the colour is trusted or not; and the errors compound over the sequence
(AMD EPYC, odometry alone on the built-in sequence's first 330 frames, 1 thread, ``colour``:
ATE 0.0154 m plain, 0.0201 / 0.0126 m with 10 um jitter, 0.0367 m started one frame later).
``smooth`` removes them:

- frames and the local map use a grid shifted by
  :data:`~voxslam.localization.odometry.local_map.GRID_OFFSET` (quantized depth put 5.8 % of
  the points within 1 um of a face of the unshifted 5 cm grid);
- the fine stage's residuals come from the map's plane field
  (:func:`~voxslam.localization.odometry.local_map.plane_field_system`), continuous in the
  pose, with its exact gradient (with the blended normal alone, Gauss-Newton drifts along
  weakly constrained directions: 0.4 mm steps, hardly shrinking, for 30 iterations);
- a soft motion prior (information :data:`SMOOTH_PRIOR_WEIGHT` x the mean eigenvalue of each
  block of the sensor-centred data information) decides what the data leaves free, instead
  of solution remapping and the colour's yes/no tests;
- with coloured frames, every point of the fine stage also has a **photometric residual
  against the local map's intensity field** (Park et al.'s coloured ICP made as continuous
  as the plane field): each map cell keeps the running mean luma of the frame cells that
  fell into it and its gradient on the cell's tangent plane (least squares over the map
  points within the normal radius), the field at a point is the trilinear blend of the
  surrounding cells' linear models, and the frame cell's own mean luma is compared with it
  (weight :data:`INTENSITY_SIGMA`, a Cauchy kernel at :data:`INTENSITY_SCALE`, faded with
  the geometric kernel so a point leaving the surface loses its colour vote smoothly). It
  holds what the geometry leaves free (the wall-and-floor stretches: floor tiles, a painted
  band, a white radiator on a grey wall), with the information the colour actually has.
  A Tukey kernel at 0.1 lost the tile edges of a 4.5 cm/frame slide along a wall (a
  misaligned checker differs by 0.4 in luma; ``tests/test_photometric.py``: ATE 0.52 m,
  Cauchy 0.012 m). The kinks of the blended field make plain Gauss-Newton cycle, so its
  steps are halved from the first reversal on (``damped``). ``smooth_prior`` is the same
  without the colour;
- with coloured organized frames (a pinhole image: pixel indices and colours;
  :data:`IMAGE_ALIGNMENT`) the fine stage also has a **photometric residual in image
  space** (:mod:`voxslam.localization.odometry.image_alignment`): the frame's edge pixels
  (where its blurred luma changes) warped into the last registered frame's blurred image. The
  intensity field compares colours on one surface, so a silhouette (a white radiator in
  front of a grey wall, the camera sliding along it: frames ~120-150 of the built-in
  sequence) tells it nothing: its cost there is flat to within noise over +-3 cm along the
  wall. In image space a radiator pixel pushed past the edge lands on the wall (a point in
  front of what the reference saw keeps its say, one hidden behind it fades out; the Cauchy
  kernel bounds the rest).

Measured on an AMD EPYC (working checkout, loop closure on, ``benchmarks/suite.py``):
simulator seeds 0-2, clean / thesis noise / sensor noise, ATE 0.0071-0.0150 m, max 1-frame RPE
0.0076-0.0189 m, drift 0.44-0.66 %, no fallback or reset, 33-54 frames/s on 2 threads (without
the image-space residual: ATE 0.0091-0.0178 m; ``colour``: 0.017-0.071 m); 7-Scenes 0.0290 m
(no colour registered to its depth there). Without the colour (``smooth_prior``) the prior alone cannot follow the
bare-wall stretch at frames ~590-607 (ATE 0.12-0.74 m on the same nine runs). Stability: one
step of the built-in sequence (frames 1-60) moves by a median 12 um (max 0.15 mm) under 10 um
of input jitter (``colour``: 0.40 mm, max 5.3 mm); over the doorway prefix of
``tests/test_stability.py`` (loop closure on, 1 thread) the ATE is 0.0088 m plain, -5.9 /
+3.5 / +4.8 % with three 10 um jitters and +2.8 / +2.2 / +3.5 % started one to three frames
later (without the image-space residual 0.0120 m, up to +48 %: along the radiator the runs
parted by 1-3 cm; ``colour``: +31 / -18 / +9 %, +139 %).

Branches (``StepResult.branch``): ``"init"``, ``"tracking"`` (registered, no keyframe),
``"new_keyframe"``, ``"fallback"`` (registration rejected, prior pose; ``StepResult.rejection``
says why), ``"reset"`` (tracking lost: local map restarted), ``"skipped"`` (too few points,
prior pose); see :class:`~voxslam.localization.base.Branch`. Timings: see :data:`STAGES`. Poses start at the identity (the
first frame defines the world), as for :class:`~voxslam.localization.ThesisLocalizer`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...core import se3
from ...core.config import Config
from ...core.frame import Frame
from ...core.errors import InputError
from ...core.numbers import beside
from ...core.sensor import axial_sigma, lateral_sigma
from ..base import Branch, FinishResult, MapUpdate, StepResult
from ..preprocess import downsample
from ..registration import RegistrationResult, pose_distance
from .gauss_newton import gauss_newton_step, left_update
from .image_alignment import ReferenceImage, edge_points, frame_image, image_system
from .local_map import (CellCache, GRID_OFFSET, LocalMap, plane_field_system, point_to_plane_system,
                        voxel_centroids)
from .motion import ConstantVelocity
from .photometric import ColorKeyframes, align_weak_axes, luma

__all__ = ["LocalMapOdometry", "BRANCHES", "STAGES", "register_to_map", "MapRegistration"]

#: Fixed settings of :class:`LocalMapOdometry` (formerly ``odometry.*`` config keys, with the
#: values of the shipped configs). The frame cell and the map cell are both
#: ``odometry.voxel_factor x map.voxel_size``.
MIN_POINTS = 50  #: a frame with fewer downsampled points is flagged (pose = motion prior)
FRAME_RATE = 30.0  #: nominal frame rate (Hz) of the motion prior when stamps are missing or repeat
MAX_ACCELERATION = 3.0  #: motion prior: the velocity changes by at most this between frames (m/s^2; 0 = unbounded; hand-held cameras stay below ~1)
MAX_ANGULAR_ACCELERATION_DEG = 300.0  #: ... and the angular velocity by at most this (deg/s^2)
MAP_RADIUS = 10.0  #: local-map cells farther than this from the sensor are dropped (m)
MAP_MAX_AVERAGED = 20  #: a local-map cell's point averages at most this many views
NORMAL_RADIUS_FACTOR = 2.0  #: local-map normals from the map points within factor x map cell
NOVELTY_MATCH_FACTOR = 1.0  #: novelty: a frame point is known within factor x map cell of the local map
KERNEL_SCALE_FACTOR = 0.3  #: robust kernel scale = factor x map cell (fine stage; coarse x COARSE_VOXEL_FACTOR); 0.3 x 5 cm = 4.7 sigma of Kinect depth noise at 1.5 m
KERNEL_SIGMAS = 0.0  #: with depth weighting: kernel scale in standard deviations of each residual; 0 = use KERNEL_SCALE_FACTOR
CORRESPONDENCE_FACTOR = 1.5  #: max correspondence distance = factor x map cell (fine stage; coarse x COARSE_VOXEL_FACTOR)
COARSE_VOXEL_FACTOR = 2.0  #: coarse cloud cell = factor x the frame cell
MAX_ITERATIONS = 30  #: Gauss-Newton iterations per stage at most
CONVERGENCE_TRANSLATION = 0.0001  #: a stage stops when the update moves less than this (m) ...
CONVERGENCE_ROTATION_DEG = 0.005  #: ... and rotates less than this (deg)
COARSE_CONVERGENCE_FACTOR = 5.0  #: with the colour field (weak_axes 'smooth', the default) the coarse stage stops at this many times the fine stage's thresholds
#: (it only seeds the fine stage: 10.4 -> 5.3 iterations a frame on seed 0 + sensor noise); without colour
#: ('smooth_prior', held by the soft prior alone) at 1x: at 5x its 10 um jitter moved the stability prefix's ATE by +11.3 %, at 1x +3.1 %
MAX_RMSE_FACTOR = 1.0  #: failure: inlier RMSE above factor x map cell
INTENSITY_SIGMA = 0.02  #: weak_axes 'smooth': standard deviation of the photometric residual (luma in [0, 1])
INTENSITY_SCALE = 0.1  #: weak_axes 'smooth': the photometric robust kernel's scale (luma)
INTENSITY_KERNEL = "cauchy"  #: weak_axes 'smooth': the photometric robust kernel
IMAGE_ALIGNMENT = True  #: weak_axes 'smooth', coloured organized frames: the fine stage adds the edge pixels' photometric residual against the previous frame's image (image_alignment.py)
IMAGE_SIGMA = 0.02  #: its residuals' weights: 1 / IMAGE_SIGMA^2 (luma)
IMAGE_SCALE = 0.1  #: its Cauchy kernel's scale (luma)
SMOOTH_PRIOR_WEIGHT = 0.01  #: weak_axes 'smooth': the soft prior's information = this x the mean eigenvalue of each block of the data's (sensor-centred) ICP information
MIN_CONDITIONING = 0.01  #: degeneracy: translation axes whose eigenvalue of the mean n n^T of the matched normals (with the image-space residual: of the fine stage's whole translation information) is below this keep the motion prior (1/3 = isotropic, 0 = unconstrained)
PHOTOMETRIC_KEYFRAMES = 3  #: photometric target: the last this many keyframes' coloured clouds
PHOTOMETRIC_VOXEL_FACTOR = 0.5  #: photometric clouds are downsampled to factor x the frame cell (colour edges are thin)
PHOTOMETRIC_MAX_STD_FACTOR = 0.1  #: photometric: a weak axis takes the colour's shift only if its standard deviation is below factor x the frame cell

#: Branch names of :class:`LocalMapOdometry`.
BRANCHES = (Branch.INIT, Branch.TRACKING, Branch.NEW_KEYFRAME, Branch.FALLBACK, Branch.RESET, Branch.SKIPPED)

#: Timed stages (keys of ``StepResult.timings``, seconds; 0.0 when a stage did not run).
STAGES = ("preprocess", "icp_coarse", "icp_fine", "checks", "photometric", "novelty", "map_insert")


@dataclass
class MapRegistration(RegistrationResult):
    """A :class:`~voxslam.localization.registration.RegistrationResult` of :func:`register_to_map`, with
    the solver's diagnostics. ``transformation`` is the estimated ``world_T_sensor``.

    Extra attributes:
        iterations: Gauss-Newton iterations over all stages.
        conditioning: smallest eigenvalue of the weighted mean ``n n^T`` of the matched map
            normals in the last stage (1/3 isotropic, 0 = all normals parallel).
        translation_eigenvalues, translation_axes: all three eigenvalues (ascending) and
            the eigenvectors (columns, world frame) of that matrix.
        information: the last stage's 6x6 information of the data (the map's and, with an
            image, the image term's as used, without the soft prior) at its last iteration's
            linearization, the result to within the convergence thresholds; in the left
            increments ``(omega, v)`` of :mod:`.gauss_newton`; ``None`` when not valid.
    """

    iterations: int = 0
    conditioning: float = float("nan")
    translation_axes: np.ndarray | None = None
    translation_eigenvalues: np.ndarray | None = None
    information: np.ndarray | None = None


def register_to_map(stages, local_map: LocalMap, init: np.ndarray, *, kernel: str = "tukey",
                    max_iterations: int = 30, tol_translation: float = 1e-4,
                    tol_rotation_deg: float = 0.005, map_variance: bool = True,
                    sigma_scale: float = 0.0, anisotropic_variance: bool = False,
                    plane_field: bool = False, prior: np.ndarray | None = None,
                    prior_weight: float = 0.0, intensities: np.ndarray | None = None,
                    damped: bool = False, image: tuple | None = None) -> MapRegistration:
    """Robust point-to-plane ICP of a sensor-frame cloud onto a :class:`LocalMap`.

    Args:
        stages: sequence of ``(points, variances, max_distance, kernel_scale)``: (N, 3)
            sensor-frame points, (N,) their variances (m^2; residual weights are
            ``1 / (variance + map variance)``), the correspondence distance (m) and the
            kernel scale (m) of each stage, coarse first.
        local_map: the target (world frame).
        init: 4x4 initial ``world_T_sensor``.
        kernel: robust kernel name (:data:`voxslam.localization.odometry.local_map.KERNELS`).
        map_variance: add the map points' variances to the residual variances.
        sigma_scale: > 0 sets each residual's kernel scale to this many of its standard
            deviations (the stage's kernel scale is then unused).
        anisotropic_variance: take ``variances`` as the variance along each point's viewing
            ray and add the pixel's lateral variance
            (:func:`~voxslam.localization.odometry.local_map.point_to_plane_system`).
        plane_field: residuals from the map's continuous plane field
            (:func:`~voxslam.localization.odometry.local_map.plane_field_system`) instead of
            the nearest map point; ``max_distance`` is then unused (the kernel bounds them).
        prior, prior_weight: the soft motion prior (``world_T_sensor``) and its weight
            (:data:`SMOOTH_PRIOR_WEIGHT`; 0 = none).
        intensities: with ``plane_field``, (N,) luma of the points: adds the photometric
            residual of the map's intensity field (weights :data:`INTENSITY_SIGMA`,
            :data:`INTENSITY_SCALE`).
        damped: halve the steps from the first that reverses the previous one on (the
            intensity field's kinks make plain Gauss-Newton cycle: 6 of 330 fine stages of
            the built-in sequence's first frames stopped at the iteration cap, none damped).
        image: with ``plane_field``, ``(points (K, 3), luma (K,), reference)``: adds the
            photometric residuals of those sensor-frame edge pixels against the reference
            frame's image (:func:`~voxslam.localization.odometry.image_alignment.image_system`,
            weights :data:`IMAGE_SIGMA`, :data:`IMAGE_SCALE`), discounted by the reference
            pose's uncertainty (:func:`discounted_by_reference`, the reference's
            ``covariance``).
    Returns:
        A :class:`MapRegistration` whose ``transformation`` is the estimated
        ``world_T_sensor`` (not a correction); fitness and RMSE refer to the last stage.
        ``valid`` is false when a stage had fewer than 6 matches or the solve was not
        finite; ``transformation`` is then ``init``.
    """
    pose = np.array(init, dtype=np.float64)
    prior = None if prior is None else np.ascontiguousarray(prior, dtype=np.float64)
    iterations = 0
    fitness = rmse = float("nan")
    n_in = 0
    cond = float("nan")
    eig_w = eig_v = None
    tol_rot = np.radians(tol_rotation_deg)
    for points, variances, max_distance, scale in stages:
        if len(points) == 0:
            return MapRegistration(np.array(init, dtype=np.float64), 0.0, float("nan"), 0, False,
                                   "empty cloud")
        lateral = lateral_sigma(points[:, 2]) ** 2 if anisotropic_variance else None
        cells = CellCache(len(points)) if plane_field else None  # the points' map cells, across iterations
        alpha, last = 1.0, None
        for _ in range(max_iterations):
            if plane_field:
                hess, grad, _, sq, n_in = plane_field_system(points, pose, local_map, kernel, scale, variances,
                                                             map_variance, sigma_scale, lateral, intensities,
                                                             INTENSITY_SIGMA, INTENSITY_SCALE, INTENSITY_KERNEL,
                                                             cells)
                if image is not None:
                    h_img, g_img = image_system(image[0], image[1], pose, image[2], IMAGE_SIGMA, IMAGE_SCALE)[:2]
                    h_img, g_img = discounted_by_reference(h_img, g_img, image[2].covariance)
                    hess, grad = hess + h_img, grad + g_img
            else:
                query = points @ pose[:3, :3].T + pose[:3, 3]
                idx, _ = local_map.nearest(query, max_distance, octant=True)
                hess, grad, _, sq, n_in = point_to_plane_system(points, pose, idx, local_map, kernel, scale,
                                                                variances, map_variance, sigma_scale, lateral)
            if n_in < 6:
                return MapRegistration(np.array(init, dtype=np.float64), n_in / len(points), float("nan"), n_in,
                                       False, f"no overlap: {n_in} points among map cells" if plane_field else
                                       f"no overlap: {n_in} correspondences within {max_distance:.3f} m")
            # the soft prior (prior_weight x the mean eigenvalue of each block of H, about the
            # sensor) pulls towards ``prior`` along directions the data leaves (nearly) free
            prior_pose, weight = (pose, 0.0) if prior is None else (prior, prior_weight)
            xi = gauss_newton_step(hess, grad, pose, prior_pose, float(weight))
            if not np.isfinite(xi).all():
                return MapRegistration(np.array(init, dtype=np.float64), 0.0, float("nan"), n_in, False,
                                       "singular ICP system")
            if damped:
                # a step back along the last one: Gauss-Newton is cycling across a kink of the
                # piecewise-smooth cost; halving the steps settles it at the kink instead of
                # stopping wherever the iteration cap finds the cycle
                if last is not None and float(xi @ last) < 0.0:
                    alpha *= 0.5
                xi = alpha * xi
                last = xi
            pose = left_update(xi, pose)
            iterations += 1
            if np.linalg.norm(xi[3:]) < tol_translation and np.linalg.norm(xi[:3]) < tol_rot:
                break
        fitness = n_in / len(points)
        rmse = float(np.sqrt(sq / n_in))
        trans_block = hess[3:, 3:] / max(np.trace(hess[3:, 3:]), 1e-300)
        eig_w, eig_v = np.linalg.eigh(trans_block)
        cond = float(eig_w[0])
    pose[:3, :3] = se3.orthonormalize(pose[:3, :3])
    return MapRegistration(pose, fitness, rmse, n_in, True, "", iterations, cond, eig_v, eig_w, hess)


def discounted_by_reference(hess: np.ndarray, grad: np.ndarray,
                            covariance: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The image term's normal equations ``(H, g)`` (6x6, 6) with the reference pose's
    uncertainty ``covariance`` ``P`` (6x6, the same left increments; ``None``: exact) added
    to the measurement's: the image residuals compare this frame with a frame whose pose is
    itself an estimate, so they measure this pose no better than that one is known. With the
    term's minimum ``xi* = -H^-1 g`` kept, its information becomes ``(H^-1 + P)^-1 = (I + H
    P)^-1 H`` and ``g`` becomes ``(I + H P)^-1 g`` (no inverse of a possibly singular ``H``).

    Taken as exact, the previous frame's error is handed on whole wherever the image is the
    strongest term (along a wall the geometry leaves free, past the pillar of the built-in
    sequence), and frame after frame the errors add up: on its first 330 frames, with the
    local map built at the true poses (a perfect map), every frame tracked from its
    predecessor's estimate errs 5.5 mm RMSE (9.3 mm over frames 120-149 at the radiator,
    9.1 mm over 180-209); with the reference's uncertainty 3.9 mm (6.0, 4.6), against 3.8 mm
    with the reference put at its true pose (AMD EPYC, stop 39).

    :class:`LocalMapOdometry` applies it when tracking in a saved map (:meth:`~LocalMapOdometry.freeze`
    without ``extend_above``), where a complete map anchors every frame: simulator seed 1 in the
    map of seed 0 errs 0.0106 m (0.0107 without: no measurable change), its last 100 frames
    0.0128 m (0.0136, -6 %; one run each). Not while mapping: there the
    sliding window's own error is what the image chain holds still, and the nine simulator runs
    of ``benchmarks/suite.py`` moved both ways (seed 0 clean 0.0095 -> 0.0115 m, seed 1 clean
    0.0098 -> 0.0068 m; mean 0.0110 -> 0.0103 m), while on the doorway prefix of
    ``tests/test_stability.py`` the ATE of 13 perturbed runs spread over 6.6-12.9 mm, against
    7.6-12.4 mm without (a jitter and the one-frame-later start both off by more than the
    test's 10 %)."""
    if covariance is None:
        return hess, grad
    m = np.linalg.inv(np.eye(6) + hess @ covariance)
    h = m @ hess
    return 0.5 * (h + h.T), m @ grad


def reference_covariance(information: np.ndarray) -> np.ndarray:
    """The 6x6 covariance of a registered pose from its data ``information``
    (:attr:`MapRegistration.information`): its inverse, with a ``1e-9 trace`` ridge so that a
    direction the data left free comes out very uncertain instead of singular."""
    info = np.asarray(information, dtype=np.float64)
    return np.linalg.inv(info + 1e-9 * np.trace(info) * np.eye(6))


def weak_translation_axes(reg: MapRegistration, min_conditioning: float) -> np.ndarray:
    """(3, K) world-frame translation axes the matched normals do not constrain: the
    eigenvectors of their weighted mean ``n n^T`` (with the image-space residual, of the
    fine stage's whole translation information) with an eigenvalue below
    ``min_conditioning`` (K = 0..3; (3, 0) when the registration has no diagnostics)."""
    if reg.translation_axes is None:
        return np.zeros((3, 0))
    return reg.translation_axes[:, reg.translation_eigenvalues < min_conditioning]


def keep_prior_along_degenerate_axes(estimate: np.ndarray, prior: np.ndarray, reg: MapRegistration,
                                     min_conditioning: float) -> tuple[np.ndarray, np.ndarray]:
    """Solution remapping for translation: along every translation axis the matched normals
    do not constrain (:func:`weak_translation_axes`), the estimate keeps the motion prior's
    position; the constrained axes and the rotation keep the registration's. Returns the
    pose and the (3, K) degenerate axes (K = 0..3)."""
    weak = weak_translation_axes(reg, min_conditioning)
    if weak.shape[1] == 0:
        return estimate, weak
    out = estimate.copy()
    delta = estimate[:3, 3] - prior[:3, 3]
    out[:3, 3] = estimate[:3, 3] - weak @ (weak.T @ delta)
    return out, weak


def _empty_timings() -> dict[str, float]:
    return {stage: 0.0 for stage in STAGES}


class LocalMapOdometry:
    """The default localizer (see the module docstring for the scheme and branches).

    Args:
        config: the configuration (default ``Config()``); reads sections ``odometry``,
            ``keyframe``, ``sensor`` and ``map.voxel_size``.

    Attributes:
        corrects_poses: ``False`` (:meth:`finish` changes nothing).
        local_map: the :class:`~voxslam.localization.odometry.local_map.LocalMap` registration target.
        pose: current 4x4 ``world_T_sensor`` estimate.
        keyframe_pose: pose of the last keyframe (``None`` before the first frame).
        keyframes: indices of the keyframes; map_updates: indices inserted into the map.
        details: diagnostics of the last step (registration result, prior, correction; its
            ``"cells"``: the frame's cells, (N, 3) sensor frame m, as :meth:`preprocess` gave them).
    """

    corrects_poses = False

    def __init__(self, config: Config | None = None) -> None:
        self.config = config or Config()
        self.cfg = self.config.odometry
        c = self.cfg
        #: frame downsampling cell and local-map cell (m): odometry.voxel_factor x map.voxel_size
        self.voxel_size = c.voxel_factor * self.config.map.voxel_size
        self.map_voxel_size = c.voxel_factor * self.config.map.voxel_size
        #: range crop of every frame (m): the sensor section
        self.min_range, self.max_range = self.config.sensor.min_range, self.config.sensor.max_range
        #: registration weights: depth noise along the ray + lateral (odometry.anisotropic_variance)
        self._anisotropic = bool(c.anisotropic_variance and c.depth_weighting)
        #: odometry.weak_axes 'smooth': no switch on weak axes, a registration continuous in the
        #: input (shifted grid for frames and local map, plane field in the fine stage, soft prior)
        self._smooth = c.weak_axes in ("smooth", "smooth_prior")
        self._grid_offset = GRID_OFFSET if self._smooth else (0.0, 0.0, 0.0)
        #: 'smooth' (not 'smooth_prior'): the fine stage's photometric residual on coloured frames
        self._colour_field = c.weak_axes == "smooth"
        self._prior_weight = SMOOTH_PRIOR_WEIGHT if self._smooth else 0.0
        self._coarse_factor = COARSE_CONVERGENCE_FACTOR if self._colour_field else 1.0
        #: the colour field's companion in image space: edge pixels against the last registered frame's image
        self._image_alignment = self._colour_field and IMAGE_ALIGNMENT
        self.reference: ReferenceImage | None = None  # the last registered frame's image (None: no colour / not organized)
        self._pinhole = None  # the camera of the last frame with an image (fx, fy, cx, cy), px
        self.local_map = LocalMap(self.map_voxel_size, NORMAL_RADIUS_FACTOR * self.map_voxel_size,
                                  max_averaged=MAP_MAX_AVERAGED, grid_offset=self._grid_offset)
        self.motion = ConstantVelocity(c.motion_prior, 1.0 / FRAME_RATE, max_acceleration=MAX_ACCELERATION,
                                       max_angular_acceleration=np.radians(MAX_ANGULAR_ACCELERATION_DEG))
        self.pose = np.eye(4)
        self.keyframe_pose: np.ndarray | None = None
        self.keyframes: list[int] = []
        self.map_updates: list[int] = []
        self.details: dict = {}
        self._failed_last = False
        self._failing_since: float | None = None
        self._fixed = False          # freeze(): the local map is a saved map, not a sliding window
        self._extend_above: float | None = None  # freeze(extend_above=): novel keyframes still extend it
        self._fixed_stride = 1       # freeze(point_stride=): every this-many-th frame cell is registered
        self._registration_prior_weight = self._prior_weight   # freeze(prior_weight=): the soft prior's weight
        self.color_keyframes = ColorKeyframes(PHOTOMETRIC_KEYFRAMES, PHOTOMETRIC_VOXEL_FACTOR * self.voxel_size,
                                              NORMAL_RADIUS_FACTOR * self.map_voxel_size)

    @property
    def initialized(self) -> bool:
        return self.keyframe_pose is not None

    def attach_map(self, voxel_map) -> None:
        """The voxel map is not a registration target here (the local map is): ignored."""

    # ------------------------------------------------- tracking in a saved map
    def add_to_map(self, points: np.ndarray, pose: np.ndarray, intensities: np.ndarray | None = None) -> None:
        """Insert a saved keyframe's sensor-frame cloud (``points`` (N, 3), m; the odometry's
        frame cells) at ``pose`` (4x4 ``world_T_sensor``) into the local map, as a keyframe
        would be, without sliding the window (building a saved map for :meth:`freeze`)."""
        pose = np.asarray(pose, dtype=np.float64)
        world = points @ pose[:3, :3].T + pose[:3, 3]
        self.local_map.insert(world, pose[:3, 3], self._variances(points) if self.cfg.depth_weighting else None,
                              intensities)

    def freeze(self, extend_above: float | None = None, point_stride: int = 1,
               prior_weight: float | None = None) -> None:
        """Track against the local map as it is (a saved map, :meth:`add_to_map`): no sliding
        window, no reset of the map when tracking is lost (the caller relocalizes,
        :meth:`relocalize`). With ``extend_above`` a keyframe whose novelty (fraction of its
        cells the map lacks) exceeds it still enters the map and is returned as a map update
        (mapping goes on in the saved map's frame; a high value only extends the map where
        the camera looks past its edge); a keyframe below it changes nothing. With ``None``
        no step proposes a map update and no keyframe is decided.

        A saved map is complete where a sliding window holds a few views, so tracking in it
        registers every ``point_stride``-th frame cell only, and runs the coarse stage only
        after a rejected frame (the previous pose is then a good start). ``prior_weight``
        replaces :data:`SMOOTH_PRIOR_WEIGHT` (the soft prior's share of the data's information)
        while frozen, in every registration (tracking and a global search's refinement);
        ``None`` means :data:`SMOOTH_PRIOR_WEIGHT`; variants without the soft prior have none."""
        if prior_weight is not None and not (np.isfinite(prior_weight) and prior_weight >= 0):
            raise InputError(f"freeze: prior_weight must be a finite number >= 0, got {prior_weight}")
        self._fixed, self._extend_above = True, None if extend_above is None else float(extend_above)
        self._fixed_stride = max(1, int(point_stride))
        self._registration_prior_weight = (self._prior_weight if prior_weight is None or not self._smooth
                                           else float(prior_weight))

    def relocalize(self, pose: np.ndarray, stamp: float) -> None:
        """Restart tracking at ``pose`` (4x4 ``world_T_sensor``, e.g. a global fix) at
        ``stamp`` (s): the motion prior forgets its velocity, the next frame registers from
        this pose, and it is the new reference of the keyframe test."""
        self.pose = np.asarray(pose, dtype=np.float64).copy()
        self.motion.reset()
        self.motion.update(self.pose, stamp)
        self.keyframe_pose = self.pose.copy()
        self.color_keyframes.clear()   # the photometric keyframes were of the old place
        self.reference = None
        self.forget_failures()

    def forget_failures(self) -> None:
        """Start registering as after a good frame (the coarse stage's normal width, the
        kernel's normal scale): a global search from a lost state then registers as a cold
        start does."""
        self._failed_last = False
        self._failing_since = None

    def finish(self) -> FinishResult:
        """Nothing to correct at the end of a run."""
        return FinishResult()

    # ------------------------------------------------------------------ helpers
    def _variances(self, points: np.ndarray) -> np.ndarray:
        """(N,) depth-noise variance (m^2) of sensor-frame points; ones without weighting."""
        if not self.cfg.depth_weighting:
            return np.ones(len(points))
        return axial_sigma(np.maximum(points[:, 2], 1e-3)) ** 2

    def _sigma_scale(self, stage_factor: float) -> float:
        """Kernel scale in residual standard deviations (0 = a fixed scale in metres)."""
        c = self.cfg
        if KERNEL_SIGMAS <= 0 or not c.depth_weighting:
            return 0.0
        return KERNEL_SIGMAS * stage_factor * (2.0 if self._failed_last else 1.0)

    def _result(self, frame: Frame, branch: Branch, timings: dict, **kw) -> StepResult:
        return StepResult(index=frame.index, stamp=frame.stamp, pose=self.pose.copy(), branch=branch,
                          timings=timings, **kw)

    def _refresh(self, points: np.ndarray, timings: dict, intensities: np.ndarray | None = None) -> np.ndarray:
        """Insert a keyframe's sensor-frame cloud into the local map at the current pose and
        slide the window (cells farther than :data:`MAP_RADIUS` or unseen by the last
        ``local_map_keyframes`` keyframes go). Returns the world-frame points."""
        t0 = time.perf_counter()
        world = points @ self.pose[:3, :3].T + self.pose[:3, 3]
        origin = self.pose[:3, 3].copy()
        if self._fixed and self._extend_above is None:  # a saved map: read only
            return world
        if not self.cfg.local_map and not self._fixed:  # frame-to-frame: the map is the last keyframe
            self.local_map.clear()
        variances = self._variances(points) if self.cfg.depth_weighting else None
        self.local_map.insert(world, origin, variances, intensities)
        if not self._fixed:
            self.local_map.remove_far(origin, MAP_RADIUS)
            self.local_map.remove_unseen(self.cfg.local_map_keyframes)
        timings["map_insert"] = time.perf_counter() - t0
        return world

    def _insert(self, points: np.ndarray, index: int, timings: dict,
                intensities: np.ndarray | None = None) -> MapUpdate | None:
        """:meth:`_refresh` plus a :class:`MapUpdate` for the voxel map (a novel keyframe);
        ``None`` when frozen without ``update_map``."""
        world = self._refresh(points, timings, intensities)
        if self._fixed and self._extend_above is None:
            return None
        self.map_updates.append(index)
        return MapUpdate(points_world=world, origin=self.pose[:3, 3].copy(), pose=self.pose.copy(),
                         intensities=None if intensities is None else np.asarray(intensities).copy())

    def _remember_colors(self, frame: Frame) -> None:
        """Keep the keyframe's coloured cloud for the photometric refinement (if any)."""
        if self.cfg.weak_axes == "colour" and self.cfg.failure_checks and frame.colors is not None:
            self.color_keyframes.add(frame.points, frame.colors, self.pose)

    def _remember_image(self, image, information: np.ndarray | None = None) -> None:
        """A registered frame's (or the first's, or a reset's at its predicted pose)
        :class:`~voxslam.localization.odometry.image_alignment.FrameImage` (or ``None``)
        becomes the photometric reference, at the frame's pose, with the covariance of that
        pose: the inverse of its registration's ``information`` (``None``: taken as exact,
        the first frame, which defines the frame of the run)."""
        covariance = None if information is None else reference_covariance(information)
        self.reference = None if image is None else ReferenceImage(self.pose.copy(), image, covariance)

    def _photometric(self, frame: Frame, estimate: np.ndarray, weak: np.ndarray, timings: dict):
        """Align ``estimate`` along the weak axes by colour; returns (pose, moved, message)."""
        c = self.cfg
        t0 = time.perf_counter()
        if len(self.color_keyframes) == 0:
            return estimate, False, "no coloured keyframe yet"
        points, colors = downsample(frame.points, self.color_keyframes.voxel_size, colors=frame.colors)
        out = align_weak_axes(points, colors, estimate, weak, self.color_keyframes.target(),
                              max_distance=CORRESPONDENCE_FACTOR * self.map_voxel_size,
                              plane_distance=KERNEL_SCALE_FACTOR * self.map_voxel_size,
                              max_std=PHOTOMETRIC_MAX_STD_FACTOR * self.voxel_size, max_shift=c.max_correction)
        timings["photometric"] = time.perf_counter() - t0
        self.details["photometric"] = out
        if out.applied:
            return out.pose, True, (f"colour moved {out.applied} of them by {100 * np.linalg.norm(out.shift):.1f} cm "
                              f"(std {100 * out.std.min():.2f} cm)")
        return estimate, False, f"colour not used: {out.message}"

    def _stages(self, points: np.ndarray, coarse: bool = True):
        c = self.cfg
        v = self.map_voxel_size
        fine = (points, self._variances(points), CORRESPONDENCE_FACTOR * v, KERNEL_SCALE_FACTOR * v)
        if not (c.coarse_to_fine and coarse):
            return [fine]
        coarse_pts, _ = voxel_centroids(points, COARSE_VOXEL_FACTOR * self.voxel_size, offset=self._grid_offset)
        widen = 2.0 if self._failed_last else 1.0
        coarse = (coarse_pts, self._variances(coarse_pts), widen * COARSE_VOXEL_FACTOR * fine[2],
                  widen * COARSE_VOXEL_FACTOR * fine[3])
        return [coarse, fine]

    def _rejection(self, reg: MapRegistration, prior: np.ndarray) -> str:
        c = self.cfg
        if not reg.valid:
            return reg.message
        if not np.isfinite(reg.transformation).all():
            return "non-finite pose"
        if not c.failure_checks:
            return ""
        if reg.fitness < c.min_fitness:
            return f"low fitness {beside(reg.fitness, c.min_fitness)} < odometry.min_fitness {c.min_fitness}"
        if reg.inlier_rmse > MAX_RMSE_FACTOR * self.map_voxel_size:
            return (f"high RMSE {reg.inlier_rmse:.3f} m > {MAX_RMSE_FACTOR * self.map_voxel_size:.3f} m "
                    f"({MAX_RMSE_FACTOR:g} x map.voxel_size)")
        # the jump test ignores the unconstrained axes: there the registration slides freely
        # and the estimate keeps the motion prior anyway
        remapped, _ = keep_prior_along_degenerate_axes(reg.transformation, prior, reg, MIN_CONDITIONING)
        dist, angle = pose_distance(prior, remapped)
        if dist > c.max_correction or angle > c.max_correction_deg:
            return (f"implausible jump from the motion prior: {dist:.3f} m / {angle:.2f} deg "
                    f"(odometry.max_correction {c.max_correction} m / max_correction_deg {c.max_correction_deg} deg)")
        return ""

    # ------------------------------------------------------------ registration
    def preprocess(self, frame: Frame, frame_luma: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The frame's cells: ``(points (N, 3) sensor frame m, luma (N,) or None)``: the range
        crop and the voxel centroids at the odometry cell (with their mean luma when the
        colour field is on and the frame has colours). ``frame_luma``: ``luma(frame.colors)``
        when the caller has it already (per point, (N,))."""
        if self._colour_field and frame.colors is not None:
            values = luma(frame.colors) if frame_luma is None else frame_luma
            points, _, intensities = voxel_centroids(frame.points, self.voxel_size, self.min_range, self.max_range,
                                                     offset=self._grid_offset, values=values)
            return points, intensities
        points, _ = voxel_centroids(frame.points, self.voxel_size, self.min_range, self.max_range,
                                    offset=self._grid_offset)
        return points, None

    def register(self, points: np.ndarray, prior: np.ndarray, intensities: np.ndarray | None = None,
                 timings: dict | None = None, coarse: bool = True, edges: tuple | None = None) -> MapRegistration:
        """Register the frame cells ``points`` (sensor frame, :meth:`preprocess`) to the local
        map from ``prior`` (4x4 ``world_T_sensor``, also the soft prior's centre): the coarse
        (unless ``coarse`` is false or ``odometry.coarse_to_fine`` is off) and fine stages of
        the module docstring; ``edges`` (``(points, luma)`` of the frame's edge pixels, sensor
        frame) add their residuals against :attr:`reference` to the fine stage. Fills
        ``timings["icp_coarse" / "icp_fine"]``."""
        c = self.cfg
        timings = {} if timings is None else timings
        stages = self._stages(points, coarse)
        t0 = time.perf_counter()
        if len(stages) == 2:
            first = register_to_map(stages[:1], self.local_map, prior, kernel=c.robust_kernel,
                                     max_iterations=MAX_ITERATIONS,
                                     tol_translation=self._coarse_factor * CONVERGENCE_TRANSLATION,
                                     tol_rotation_deg=self._coarse_factor * CONVERGENCE_ROTATION_DEG,
                                     map_variance=c.map_variance and c.depth_weighting,
                                     sigma_scale=self._sigma_scale(COARSE_VOXEL_FACTOR),
                                     anisotropic_variance=self._anisotropic, prior=prior,
                                     prior_weight=self._registration_prior_weight, damped=self._colour_field)
            timings["icp_coarse"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            start = first.transformation if first.valid else prior
        else:
            first, start = None, prior
        reg = register_to_map(stages[-1:], self.local_map, start, kernel=c.robust_kernel,
                              max_iterations=MAX_ITERATIONS, tol_translation=CONVERGENCE_TRANSLATION,
                              tol_rotation_deg=CONVERGENCE_ROTATION_DEG,
                              map_variance=c.map_variance and c.depth_weighting,
                              sigma_scale=self._sigma_scale(1.0),
                              anisotropic_variance=self._anisotropic, plane_field=self._smooth,
                              prior=prior, prior_weight=self._registration_prior_weight, intensities=intensities,
                              damped=self._colour_field,
                              image=None if edges is None or self.reference is None else (*edges, self.reference))
        if first is not None:
            reg.iterations += first.iterations
        timings["icp_fine"] = time.perf_counter() - t0
        return reg

    # --------------------------------------------------------------------- step
    def step(self, frame: Frame) -> StepResult:
        """Localize one frame (see the module docstring). Never returns a non-finite pose."""
        timings = _empty_timings()
        c = self.cfg
        t0 = time.perf_counter()
        frame_luma = luma(frame.colors) if frame.colors is not None and self._colour_field else None
        points, intensities = self.preprocess(frame, frame_luma)
        # also in a saved map (freeze): without it, tracking seed 4 of tests/test_relocalization.py
        # in the map of seed 3 drifted 0.19 m off where the path leaves the map (ATE 0.043 m, 0.005 m with it)
        image = (frame_image(frame, frame_luma, self._pinhole)
                 if self._image_alignment and frame_luma is not None else None)
        if image is not None:
            self._pinhole = image.pinhole
        edges = (edge_points(frame, image, self.min_range, self.max_range)
                 if image is not None and self.reference is not None else None)
        timings["preprocess"] = time.perf_counter() - t0
        self.details = {"points": len(points), "cells": points}

        if len(points) < MIN_POINTS:
            self.pose = self.motion.predict(frame.stamp) if self.initialized else self.pose
            self.motion.update(self.pose, frame.stamp, measured=False)
            return self._result(frame, Branch.SKIPPED, timings, flagged=True,
                                message=f"{len(points)} points after preprocessing (need {MIN_POINTS})")

        if not self.initialized:
            self.pose = np.eye(4)
            self.motion.update(self.pose, frame.stamp)
            self.keyframe_pose = self.pose.copy()
            self.keyframes.append(frame.index)
            self._remember_colors(frame)
            self._remember_image(image)
            update = self._insert(points, frame.index, timings, intensities)
            return self._result(frame, Branch.INIT, timings, keyframe=True, map_update=update, novelty=1.0)

        prior = self.motion.predict(frame.stamp)
        if self._fixed:  # tracking in a saved map: a subset of the cells, the fine stage alone while it holds
            k = self._fixed_stride
            reg = self.register(points[::k], prior, None if intensities is None else intensities[::k], timings,
                                coarse=self._failed_last, edges=edges)
        else:
            reg = self.register(points, prior, intensities, timings, edges=edges)

        t0 = time.perf_counter()
        rejection = self._rejection(reg, prior)
        self.details.update(registration=reg, prior=prior, rejection=rejection)
        timings["checks"] = time.perf_counter() - t0
        if rejection:
            self._failed_last = True
            self.pose = prior
            self.motion.update(self.pose, frame.stamp, measured=False)
            if self._failing_since is None:
                self._failing_since = frame.stamp
            if c.reset_after_s > 0 and not self._fixed and frame.stamp - self._failing_since >= c.reset_after_s:
                # lost: restart the local map from this frame at the predicted pose
                self.local_map.clear()
                self.color_keyframes.clear()
                self.keyframe_pose = self.pose.copy()
                self.keyframes.append(frame.index)
                self._remember_colors(frame)
                self._remember_image(image)
                update = self._insert(points, frame.index, timings, intensities)
                self._failing_since = None
                return self._result(frame, Branch.RESET, timings, keyframe=True, map_update=update, flagged=True,
                                    rejection=rejection, message=f"{rejection}; tracking lost for {c.reset_after_s} s: local map "
                                            "restarted at the predicted pose", fitness=reg.fitness,
                                    rmse=reg.inlier_rmse)
            return self._result(frame, Branch.FALLBACK, timings, flagged=True, rejection=rejection, message=rejection,
                                fitness=reg.fitness, rmse=reg.inlier_rmse)
        self._failed_last = False
        self._failing_since = None
        message = ""
        estimate = reg.transformation
        n_weak, moved, weak = 0, False, None
        if c.failure_checks and self._smooth:  # the soft prior held them: diagnostics only
            n_weak = int(weak_translation_axes(reg, MIN_CONDITIONING).shape[1])
            if n_weak:
                message = (f"degenerate geometry: {n_weak} translation axis/axes weakly constrained "
                           f"(conditioning {reg.conditioning:.4f} < {MIN_CONDITIONING}), held by the soft prior")
        elif c.failure_checks:
            estimate, weak = keep_prior_along_degenerate_axes(estimate, prior, reg, MIN_CONDITIONING)
            n_weak = int(weak.shape[1])
            if n_weak:
                message = (f"degenerate geometry: {n_weak} translation axis/axes unconstrained "
                           f"(conditioning {reg.conditioning:.4f} < {MIN_CONDITIONING}), kept from the motion prior")
                if c.weak_axes == "colour" and frame.colors is not None:
                    estimate, moved, note = self._photometric(frame, estimate, weak, timings)
                    message += f"; {note}"
        self.details["degenerate_axes"] = message
        diagnostics = dict(degenerate_axes=n_weak, color_moved=moved, message=message)
        self.pose = estimate
        self.motion.update(self.pose, frame.stamp, unobserved=None if self._smooth or not n_weak else weak)
        # the next frame's photometric reference; when tracking in a saved map with its pose's
        # uncertainty (discounted_by_reference: not while mapping, --update-map included,
        # where it made runs less stable)
        tracking_only = self._fixed and self._extend_above is None
        self._remember_image(image, reg.information if tracking_only else None)

        if tracking_only:  # tracking in a saved map: no keyframe to decide
            return self._result(frame, Branch.TRACKING, timings, fitness=reg.fitness, rmse=reg.inlier_rmse,
                                **diagnostics)
        kcfg = self.config.keyframe
        dist, angle = pose_distance(self.keyframe_pose, self.pose)
        if c.local_map and dist <= kcfg.min_distance and angle <= kcfg.min_angle_deg:
            return self._result(frame, Branch.TRACKING, timings, fitness=reg.fitness, rmse=reg.inlier_rmse,
                                **diagnostics)

        self.keyframe_pose = self.pose.copy()
        self.keyframes.append(frame.index)
        self._remember_colors(frame)
        t0 = time.perf_counter()
        world = points @ self.pose[:3, :3].T + self.pose[:3, 3]
        novelty = self.local_map.novelty(world, NOVELTY_MATCH_FACTOR * self.map_voxel_size)
        timings["novelty"] = time.perf_counter() - t0
        update = None
        threshold = kcfg.novelty_threshold if not self._fixed else self._extend_above
        if novelty > threshold or not c.local_map:
            update = self._insert(points, frame.index, timings, intensities)
        elif not self._fixed:  # not new to the voxel map, but the local map's window moves on
            self._refresh(points, timings, intensities)
        return self._result(frame, Branch.NEW_KEYFRAME, timings, keyframe=True, map_update=update,
                            fitness=reg.fitness, rmse=reg.inlier_rmse, novelty=novelty, **diagnostics)
