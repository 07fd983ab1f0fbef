"""The full workflow (thesis 4.2): frames -> noise -> localization -> voxel map -> Result.

The thesis wired these stages with ROS topics (``clean_pcl``/``noisy_pcl`` -> localizer
-> ``new_pose``/``new_pcl`` -> Bonxai -> ``bonxai_point_cloud_centers``); here they are
plain function calls::

    result = pipeline.run(voxslam.default_dataset(), load_config("thesis"), noise=True)
    result.trajectory, result.map, result.metrics()

Frames of a sequence are processed in order. Data loading and noise injection are not
part of the timed loop: ``fps`` counts only localization and map integration.

The pipeline owns the voxel map: a :class:`Session` creates it, gives the localizer a
read-only view (``Localizer.attach_map``), inserts every ``StepResult.map_update`` right
after ``step`` returns, and applies the corrections ``Localizer.finish`` reports (for loop
closure: corrected poses and a map rebuilt from the kept map updates). Use a
:class:`Session` to drive a localizer frame by frame outside :func:`run`.
"""

from __future__ import annotations

import os
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np
from threadpoolctl import threadpool_limits

from .core import se3
from .core.config import Config, load_config
from .core.errors import DatasetError, DatasetWarning, InputError
from .core.frame import Frame
from .core.progress import track
from .core.trajectory import Trajectory, anchor_to_ground_truth
from .data.prefetch import read_ahead as read_frames_ahead
from .data.synthetic import box_room_frames
from .localization import LocalMapOdometry, Localizer, make_base_localizer
from .localization.base import Branch, FinishResult, StepResult
from .loops import LoopClosingLocalizer, LoopClosureReport
from .loops.correction import rebuild_map
from .mapping.known_poses import build_map
from .mapping.voxelmap import MapView, VoxelMap
from .noise import apply_noise
from .relocalization import PACKAGE_FILE, LocalizationReport, MapLocalizer, MapPackage, open_saved_map
from .validation import metrics as M
from .validation import reference as refcache
from .validation.evaluation import evaluate_result
from .validation.localization_audit import map_anchor

__all__ = ["Result", "Session", "run", "make_localizer", "warm_up", "anchor_to_ground_truth", "add_frame_noise",
           "reference_points"]

#: frames the reader thread of :func:`run` decodes ahead of the method where it has a core of
#: its own (:func:`default_read_ahead`)
READ_AHEAD_FRAMES = 4
#: the reader thread and the reference map's workers run beside the method only when the
#: process may use at least this many cores: with two, they take them from the method's
#: two-thread kernels (AMD EPYC, 2 cores, the built-in sequence: the method 28.2 s reading
#: ahead vs 21.3-22.6 s inline, wall 28.4 vs 24.9-26.5 s; with the thesis noise, which the
#: reader also applies, wall 30.8-41.7 vs 33.8-41.4 s), so its frames/s would no longer be the method's
MIN_CORES_FOR_HELPER_THREADS = 3


def _spare_cores() -> bool:
    """Whether this process may use at least :data:`MIN_CORES_FOR_HELPER_THREADS` cores."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= MIN_CORES_FOR_HELPER_THREADS


def default_read_ahead() -> int:
    """:data:`READ_AHEAD_FRAMES` when this process may use at least
    :data:`MIN_CORES_FOR_HELPER_THREADS` cores, else 0 (read inline)."""
    return READ_AHEAD_FRAMES if _spare_cores() else 0


@dataclass
class Result:
    """Everything one run produced.

    Attributes:
        name: dataset name (plus ``"+noise"`` for noisy runs).
        config: the resolved configuration used.
        noise: whether synthetic noise was applied to the input clouds.
        seed: the seed of the noise.
        trajectory: estimated ``world_T_sensor`` per processed frame, in the localizer's
            frame (the first frame at the identity).
        ground_truth: ground-truth poses of the frames that have one (``None`` if none has);
            usually every frame, see ``gt_positions``.
        gt_positions: (K,) positions in the run (indices into ``trajectory``) of the
            ``ground_truth`` poses; ``None`` without ground truth.
        keyframes: frame indices that became keyframes.
        map_updates: frame indices whose clouds were inserted into the map.
        map: the :class:`~voxslam.mapping.voxelmap.VoxelMap` built from the map updates
            (localizer frame; rebuilt at the corrected poses when loop closure accepted loops).
        steps: per-frame :class:`~voxslam.localization.base.StepResult` (map-update points dropped).
        wall_time_s: seconds spent in the timed loop (localization + map integration).
        reference_points: ground-truth surface / reference map points (world frame) or ``None``.
        loops: the :class:`~voxslam.loops.report.LoopClosureReport` of a run with loop
            closure (odometry poses and map before the loops, loop records, counts), else ``None``.
        timings: seconds per stage of producing the result: ``load`` (the time the loop
            waited for the next frame: a reader thread decodes frames, and applies the
            noise, ahead of the method, see :func:`~voxslam.data.prefetch.read_ahead`),
            ``method`` (= ``wall_time_s``) and ``reference`` (cache look-up, or building
            the reference map from the same frames).
        reference_source: where ``reference_points`` came from: ``"cache"``, ``"built"``
            (and saved to the cache), ``"given"`` (the ``reference=`` argument) or ``"none"``.
        map_keyframes: ``(frame position, sensor-frame points, luma or None)`` of every map
            update (:meth:`Session.keyframes`), for :meth:`map_package`.
        localization: for a run in a saved map (``run(..., map_package=)``), the
            :class:`~voxslam.relocalization.LocalizationReport` (fixes, frames without a
            fix, the map's ``world_T_map``); ``None`` otherwise. The trajectory is then in the
            saved map's frame, and the ground-truth frame is reached through the map's
            anchor instead of this run's first pose.
        base_package: the saved map such a run localized in (its keyframes lead this run's
            :meth:`map_package`).
    """

    name: str
    config: Config
    noise: bool
    seed: int
    trajectory: Trajectory
    ground_truth: Trajectory | None
    keyframes: list[int]
    map_updates: list[int]
    map: VoxelMap
    steps: list[StepResult]
    wall_time_s: float
    reference_points: np.ndarray | None = None
    loops: LoopClosureReport | None = None
    gt_positions: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    reference_source: str = "none"
    map_keyframes: list | None = field(default_factory=list, repr=False)
    localization: LocalizationReport | None = None
    base_package: MapPackage | None = field(default=None, repr=False)
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.ground_truth is not None and self.gt_positions is None:  # every frame has ground truth
            self.gt_positions = np.arange(len(self.trajectory))

    @property
    def frames_without_ground_truth(self) -> int:
        """Frames of the run without a ground-truth pose (all of them without ground truth)."""
        return self.frames - (0 if self.gt_positions is None else len(self.gt_positions))

    def estimate_at_ground_truth(self) -> Trajectory | None:
        """The estimate at the frames that have ground truth (same length and order as
        ``ground_truth``), or ``None`` without ground truth."""
        return None if self.ground_truth is None else self.trajectory[self.gt_positions]

    def ground_truth_by_position(self) -> np.ndarray | None:
        """(F, 4, 4) ground truth indexed by position in the run, NaN where a frame has none."""
        if self.ground_truth is None:
            return None
        out = np.full((self.frames, 4, 4), np.nan)
        out[self.gt_positions] = self.ground_truth.poses
        return out

    def fixed_positions(self) -> np.ndarray | None:
        """Positions (into ``trajectory``) of the frames that have ground truth and a pose of
        their own: all of ``gt_positions``, except a run in a saved map's frames without a
        verified pose (``LocalizationReport.lost``). ``None`` without ground truth."""
        if self.gt_positions is None or self.localization is None:
            return self.gt_positions
        return self.gt_positions[~self.localization.lost[self.gt_positions]]

    def world_T_estimate(self) -> np.ndarray:
        """4x4 transform from the estimate's frame to the ground-truth world (see
        :meth:`_anchor`); the identity without ground truth."""
        return np.eye(4) if self.ground_truth is None else self._anchor()

    def verified_positions(self) -> np.ndarray:
        """Positions (into ``trajectory``) of the frames with a pose of their own: all of them,
        except a run in a saved map's frames without a verified pose (``localization.lost``)."""
        if self.localization is None:
            return np.arange(self.frames)
        return np.flatnonzero(~self.localization.lost)

    def _anchor(self) -> np.ndarray:
        """``world_T_est``: the estimate's frame in the ground-truth world. A run in a saved
        map uses the map's anchor (its mapping run's ground truth) when it has one, else its
        own first fixed frame; other runs their first pose."""
        if self.localization is not None:
            if self.localization.world_T_map is not None:
                return self.localization.world_T_map
            fixed = self.fixed_positions()
            if fixed is not None and len(fixed):
                k = int(np.searchsorted(self.gt_positions, fixed[0]))
                return self.ground_truth.poses[k] @ se3.inverse(self.trajectory.poses[fixed[0]])
        return anchor_to_ground_truth(self.estimate_at_ground_truth(), self.ground_truth)

    @property
    def frames(self) -> int:
        return len(self.trajectory)

    @property
    def fps(self) -> float:
        """Frames per second of the localization + mapping loop."""
        return self.frames / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def branch_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for s in self.steps:
            counts[str(s.branch)] = counts.get(str(s.branch), 0) + 1
        return counts

    def stage_times(self) -> dict[str, float]:
        """Total seconds per stage over the run (from the localizers' StepResult timings)."""
        totals: dict[str, float] = {}
        for s in self.steps:
            for key, value in s.timings.items():
                totals[key] = totals.get(key, 0.0) + value
        return totals

    def flagged_frames(self) -> list[int]:
        return [s.index for s in self.steps if s.flagged]

    def anchored_trajectory(self) -> Trajectory:
        """The estimate expressed in the ground-truth world frame via :meth:`_anchor` (the
        first pose; in a saved map the map's anchor)."""
        if self.ground_truth is None:
            return self.trajectory
        return self.trajectory.transformed(self._anchor())

    def map_points_world(self) -> np.ndarray:
        """Occupied voxel centres of the estimated map in the ground-truth world frame."""
        pts = self.map.occupied_centers()
        if self.ground_truth is None or len(pts) == 0:
            return pts
        return se3.transform_points(self._anchor(), pts)

    def reference_index(self) -> M.PointIndex | None:
        """The nearest-neighbour index of :attr:`reference_points` (``None`` without any),
        built once and shared by every map comparison of this run (the final map, the
        odometry-alone map of loop closure, the plots)."""
        return self._memoized("reference_index", (self.reference_points,), lambda: (
            None if self.reference_points is None or not len(self.reference_points)
            else M.PointIndex(self.reference_points, "reference points")))

    def map_errors(self) -> M.ChamferResult | None:
        """Chamfer distances of :meth:`map_points_world` to the reference, computed once
        (``None`` without a reference or with an empty map)."""
        def compute():
            pts, index = self.map_points_world(), self.reference_index()
            return None if index is None or not len(pts) else M.chamfer(pts, index)
        return self._memoized("map_errors", (self.reference_points, self.map, self.trajectory, self.ground_truth,
                                             self.localization), compute)

    def _memoized(self, key: str, inputs: tuple, compute):
        """``compute()``, kept while the objects in ``inputs`` are the same ones (a field
        re-assigned, e.g. another reference, computes it again)."""
        held = self._memo.get(key)
        if held is None or any(a is not b for a, b in zip(held[0], inputs)):
            held = (inputs, compute())
            self._memo[key] = held
        return held[1]

    def map_package(self) -> MapPackage:
        """The run's :class:`~voxslam.relocalization.MapPackage`: its map updates at their
        final poses, in the frame of :attr:`map`, with the anchor to the ground-truth world
        (``world_T_map``, :func:`~voxslam.validation.localization_audit.map_anchor`) when the
        run has ground truth. Raises :class:`InputError` for a run whose localizer is not the
        default odometry (its map updates are not the odometry's frame cells the package
        holds)."""
        if self.map_keyframes is None:
            raise InputError(f"{self.name}: a map package holds the default odometry's keyframes "
                             "(localization.method: local_map); this run used another localizer")
        anchor = None
        if self.localization is not None:
            anchor = self.localization.world_T_map
        elif self.ground_truth is not None:
            anchor = map_anchor(self.estimate_at_ground_truth().poses, self.ground_truth.poses)
        package = MapPackage.from_updates(self.map_keyframes, self.trajectory.poses, [s.index for s in self.steps],
                                          self.config, world_T_map=anchor, source=self.name)
        return package if self.base_package is None else self.base_package.extended(package)

    def metrics(self, **kwargs) -> dict:
        """The metrics.json dictionary (see :func:`voxslam.validation.evaluation.evaluate_result`)."""
        return evaluate_result(self, **kwargs)


_WARMED: set[tuple] = set()   # (localization method, odometry.weak_axes[, "in map"]) this process has run (warm_up)


def warm_up(config: Config | None = None, *, in_map: bool = False) -> float:
    """Run ``config``'s method once over a few synthetic frames
    (:func:`voxslam.data.synthetic.box_room_frames`, no file read, results discarded) so that
    its compiled kernels are compiled, or loaded from numba's on-disk cache, before a run is
    timed: the first run on a fresh clone spends about 60-70 s compiling (AMD EPYC, 2 cores),
    which is not the method's time per frame. With ``in_map`` also localization in a saved map
    (the synthetic run's own map package: building the tracking map and place index, a global
    search, tracking), whose own kernels took about 13 s more to compile in the first
    ``--map`` run of a fresh clone. Once per localization method (and odometry variant,
    ``odometry.weak_axes``, and ``in_map``) and process; returns the seconds it took (0.0 when
    already warm)."""
    config = config or Config()
    method = (config.localization.method, config.odometry.weak_axes)
    in_map_key = method + ("in map",)
    if method in _WARMED and (not in_map or in_map_key in _WARMED):
        return 0.0
    started = time.perf_counter()
    session = Session(make_localizer(config), config)
    frames = box_room_frames()
    poses = [session.step(frame).pose for frame in frames]
    finished = session.finish()
    _WARMED.add(method)
    if in_map and in_map_key not in _WARMED:
        package = MapPackage.from_updates(session.keyframes(), np.array(poses) if finished.poses is None
                                          else finished.poses, [f.index for f in frames], config, world_T_map=None)
        in_saved = MapLocalizer(package, config)
        for frame in frames[:3]:
            in_saved.step(frame)
        _WARMED.add(in_map_key)
    return time.perf_counter() - started


def make_localizer(config: Config | None = None) -> Localizer:
    """The localizer selected by ``config.localization.method``, wrapped in loop closure
    (:class:`voxslam.loops.LoopClosingLocalizer`) when ``config.loop_closure.enabled``."""
    config = config or Config()
    base = make_base_localizer(config)
    if config.loop_closure.enabled:
        return LoopClosingLocalizer(base, config)
    return base


def _limited(frames: Iterable[Frame], max_frames: int | None):
    """The first ``max_frames`` frames (all with ``None``), without reading one more; each a
    :class:`Frame` (a warning, once, when their stamps go backwards)."""
    if max_frames is not None and max_frames <= 0:
        return
    previous, warned = None, False
    for i, frame in enumerate(frames):
        if not isinstance(frame, Frame):
            raise InputError(f"run(): item {i} of the dataset is a {type(frame).__name__}, not a voxslam Frame "
                             "(voxslam.Frame(index, stamp, points, ...), or open a recording with voxslam.open_dataset)")
        if previous is not None and frame.stamp < previous.stamp and not warned:
            warnings.warn(f"frame {frame.index} (stamp {frame.stamp:.6f} s) comes after frame {previous.index} "
                          f"(stamp {previous.stamp:.6f} s): the stamps go backwards. The run keeps the frames' "
                          "order and its metrics pair frames by index, but a trajectory file evaluated by time "
                          "(voxslam evaluate, evo) will be mis-associated; fix the stamps or sort the frames",
                          DatasetWarning, stacklevel=3)
            warned = True
        previous = frame
        yield frame
        if max_frames is not None and i + 1 >= max_frames:
            return


def _progress(iterable, total: int | None, enabled: bool, desc: str):
    """``iterable`` with a progress bar (:func:`voxslam.core.progress.track`: erased when done
    in a terminal, its last line kept as text in a notebook)."""
    return track(iterable, total, desc) if enabled else iterable


class Session:
    """A localizer and the voxel map it feeds; the only writer of that map.

    Creates the map (``VoxelMap.from_config(config.map, config.sensor.max_range)``),
    attaches a read-only :class:`~voxslam.mapping.voxelmap.MapView` of it to the localizer, inserts each step's
    map update right after ``step`` (rays cut at the map's ``max_range``; the insertion time
    is added to ``StepResult.timings["map_insert"]``) and, when the localizer
    keeps every update in its sensor frame (with its luma), so :meth:`finish` can rebuild the
    map at corrected poses (a localizer that ``corrects_poses``) and :meth:`keyframes` can
    give the map package its clouds.

    Args:
        localizer: a :class:`~voxslam.localization.base.Localizer`.
        config: the configuration (its ``map`` section sets the map).
        voxel_map: start from a copy of this map instead of an empty one (a saved map the
            localizer tracks in).

    Attributes:
        map: the current map (after :meth:`finish`: the corrected one).
        frames: frames stepped so far.
    """

    def __init__(self, localizer: Localizer, config: Config | None = None, voxel_map: VoxelMap | None = None):
        self.localizer = localizer
        self.config = config or Config()
        self.map = (VoxelMap.from_config(self.config.map, self.config.sensor.max_range) if voxel_map is None
                    else voxel_map.copy())
        self.frames = 0
        self._updates: list[tuple[int, np.ndarray]] = []   # (frame position, sensor-frame points)
        self._update_luma: list[np.ndarray | None] = []    # ... and their luma (None without colour)
        localizer.attach_map(MapView(self.map))

    def step(self, frame: Frame) -> StepResult:
        """Localize ``frame`` and integrate its map update (the next step sees it)."""
        step = self.localizer.step(frame)
        update = step.map_update
        if update is not None:
            t0 = time.perf_counter()
            self.map.insert(update.points_world, update.origin)
            step.timings["map_insert"] = step.timings.get("map_insert", 0.0) + time.perf_counter() - t0
            self._updates.append((self.frames, update.points_sensor()))
            self._update_luma.append(update.intensities)
        self.frames += 1
        return step

    def keyframes(self) -> list[tuple[int, np.ndarray, np.ndarray | None]]:
        """``(frame position, sensor-frame points, luma or None)`` of every map update so far."""
        return [(pos, pts, luma) for (pos, pts), luma in zip(self._updates, self._update_luma)]

    def finish(self) -> FinishResult:
        """``localizer.finish()``, with its corrections applied to the map: when it asks for
        ``rebuild_map``, :attr:`map` becomes the map rebuilt from the kept updates at the
        corrected poses. A loop report gets the map before correction
        (``map_before_loops``) and the rebuild's time."""
        out = self.localizer.finish()
        if out.poses is not None and len(out.poses) != self.frames:
            raise RuntimeError(f"localizer finish() returned {len(out.poses)} poses for {self.frames} frames")
        before = self.map
        if out.rebuild_map:
            if not self.localizer.corrects_poses or out.poses is None:
                raise RuntimeError("localizer finish() asked for a map rebuild without corrects_poses / poses")
            t0, c0 = time.perf_counter(), time.process_time()
            if self._updates:
                self.map = rebuild_map(self._updates, np.asarray(out.poses), self.config.map,
                                       self.config.sensor.max_range)
            if out.loops is not None:
                out.loops.time_s += time.perf_counter() - t0
                out.loops.cpu_s += time.process_time() - c0
        if out.loops is not None:
            out.loops.map_before_loops = before
        return out


def run(dataset, config: Config | None = None, *, noise: bool = False, seed: int | None = None,
        max_frames: int | None = None, progress: bool = True, with_reference: bool = True,
        localizer=None, reference: np.ndarray | None = None, map_package: MapPackage | str | Path | None = None,
        voxel_map: VoxelMap | None = None, update_map: bool = False, read_ahead: int | None = None) -> Result:
    """Run localization and mapping over ``dataset`` and return a :class:`Result`.

    Args:
        dataset: any sized iterable of :class:`~voxslam.core.frame.Frame` (see ``open_dataset``).
        config: the configuration (default ``Config()``), or a shipped name / YAML path.
        noise: apply the configured synthetic noise (``config.noise``) to every cloud.
        seed: noise seed (default ``config.seed``); frame ``i`` uses ``rng([seed, i])`` so a
            frame's noise does not depend on which frames ran before it. Only the noise: the
            method's own random steps (loop-closure RANSAC, the global search) use
            ``config.seed``, so a sweep over noise seeds varies the noise alone. ``voxslam run
            --seed N`` sets ``config.seed`` instead (both, and the run's config.yaml repeats it).
        max_frames: stop after this many frames.
        progress: show a tqdm progress bar (notebook-aware).
        with_reference: also compute the reference map points for map metrics: taken from
            the cache (:mod:`voxslam.validation.reference`) when it holds this dataset's
            reference for these map parameters and frames, else built from the same frames
            the method reads (clean, before noise), and cached: by worker threads while the
            method runs where the process has cores to spare (3 or more;
            ``timings["reference"]`` is then the time the run waited for them), else between
            the steps (``timings["reference"]`` is then the time it took), so that on 2 cores
            the method's own timings are not slowed by it.
        localizer: an already constructed localizer (default ``make_localizer(config)``).
        reference: precomputed reference points for map metrics (e.g. from an earlier run
            on the same frames); skips :func:`reference_points`.
        map_package: localize in this saved map (a
            :class:`~voxslam.relocalization.MapPackage`, or the path of a results folder or its
            package file, opened as ``voxslam run --map`` opens it, with the ``map.vxm`` beside it
            as ``voxel_map`` unless one is given: :func:`~voxslam.relocalization.open_saved_map`)
            with a :class:`~voxslam.relocalization.MapLocalizer` (a global fix from a cold start,
            tracking against the fixed map, relocalization when lost) instead of building a new
            one; ``Result.localization`` reports it. Needs the default ``localization.method``
            (the tracker is the default odometry).
        voxel_map: the saved voxel map (``map.vxm``) that goes with ``map_package``: the
            run's map starts from a copy of it. A run in a saved map computes no map metrics
            (its map is the saved one; ``with_reference`` is ignored).
        update_map: with ``map_package``: keep mapping (novel keyframes extend the tracking
            map and the voxel map).
        read_ahead: frames a reader thread decodes ahead of the method (default
            :func:`default_read_ahead`: :data:`READ_AHEAD_FRAMES` with 3 cores or more, else
            0, which reads each frame inline, between steps). Reading ahead hides the
            decoding, but where the method's parallel kernels have no core to spare (2 cores)
            the reader takes time from them: ``timings["method"]`` and the steps' timings then
            include it (AMD EPYC, 2 cores: tracking 7-Scenes in a saved map 58.8 frames/s with
            reading ahead, 120.1 read inline; the simulator's mapping 44.0 and 46.6; about the
            same wall time). Benchmarks of the method's rate read inline.

    numpy's BLAS runs one thread during the run (restored afterwards): its products here are
    small ((N, 3) @ (3, 3) per frame), where extra BLAS threads only spin and take the core
    the reader and reference threads use. The limit is held for the whole run, from the
    caller's thread, so every run computes with the same thread count.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _run(dataset, config, noise=noise, seed=seed, max_frames=max_frames, progress=progress,
                    with_reference=with_reference, localizer=localizer, reference=reference,
                    map_package=map_package, voxel_map=voxel_map, update_map=update_map,
                    read_ahead=default_read_ahead() if read_ahead is None else int(read_ahead))


def _run(dataset, config, *, noise, seed, max_frames, progress, with_reference, localizer, reference,
         map_package, voxel_map, update_map, read_ahead) -> Result:
    config = _checked_run_arguments(config, seed, max_frames, noise)
    compile_s = map_open_s = 0.0
    if isinstance(map_package, (str, Path)):   # a results folder or a package file, as `voxslam run --map` takes
        saved = open_saved_map(map_package, config, update_map=update_map, with_voxel_map=voxel_map is None)
        map_package, voxel_map = saved.package, saved.voxel_map if voxel_map is None else voxel_map
    if map_package is not None:
        if not isinstance(map_package, MapPackage):
            raise InputError(f"run(): map_package must be a MapPackage (voxslam.relocalization.load_package(path)) "
                             f"or the path of a results folder / {PACKAGE_FILE}, got {type(map_package).__name__}")
        if config.localization.method != "local_map":
            raise InputError(f"run(): localization in a saved map tracks with the default odometry (localization.method "
                             f"'local_map'); the configuration selects {config.localization.method!r}. Use the "
                             "default method with --map / map_package=")
        if localizer is not None:
            raise InputError("run(): map_package= localizes with its own MapLocalizer; pass localizer= or "
                             "map_package=, not both")
        if voxel_map is not None:
            map_package.check_voxel_map(voxel_map, where="run(): voxel_map")
        compile_s = warm_up(config, in_map=True)   # before the tracking map and place index are built
        opened = time.perf_counter()
        localizer = MapLocalizer(map_package, config, update_map=update_map)
        localizer.index  # noqa: B018 (the place index built now, not in the first frame's search)
        map_open_s = time.perf_counter() - opened
        with_reference = False  # the run's map is the saved one: the map metrics of this run say nothing
    elif voxel_map is not None:
        raise InputError("run(): voxel_map= is the saved map that goes with map_package=; without the package "
                         "the localizer's frame would be unrelated to the map's")
    elif update_map:
        raise InputError("run(): update_map=True needs map_package= (the saved map to keep mapping in)")
    seed = config.seed if seed is None else int(seed)
    timings = {"compile": compile_s + warm_up(config), "load": 0.0, "method": 0.0, "reference": 0.0}
    if map_package is not None:
        timings["map_open"] = map_open_s   # the tracking map and place index rebuilt from the package
    key, cache_file, source, build_reference = None, None, "none", False
    if reference is not None:
        source = "given"
    elif with_reference:
        t0 = time.perf_counter()
        key, cache_file = refcache.locate(dataset, config, max_frames)
        hit, cached = refcache.load_reference(cache_file, key)
        if hit:
            source, reference = "cache", cached
        build_reference = not hit
        timings["reference"] += time.perf_counter() - t0
    session = Session(localizer or make_localizer(config), config, voxel_map=voxel_map)
    name = getattr(dataset, "name", "dataset") + ("+noise" if noise else "")
    try:
        total = len(dataset)
    except TypeError:
        total = None
    if max_frames is not None and total is not None:
        total = min(total, max_frames)

    steps: list[StepResult] = []
    stamps, poses, gt_poses = [], [], []
    keyframes, updates = [], []
    wall = 0.0
    # the reference from the clean frames, read once for both, ray-cast beside the method (cores to spare) or between steps
    builder = refcache.ReferenceBuilder(config, background=_spare_cores()) if build_reference else None
    # frames decoded (and noised) by a reader thread a few frames ahead; "load" is the time the
    # loop waited for the next one
    pairs = read_frames_ahead(_clean_and_input(_limited(dataset, max_frames), config, seed, noise),
                              depth=read_ahead)
    try:
        mark = time.perf_counter()
        for clean, frame in _progress(pairs, total, progress, f"voxslam {name}"):
            t0 = time.perf_counter()
            timings["load"] += t0 - mark
            if builder is not None:
                builder.add(clean)
                t1 = time.perf_counter()
                timings["reference"] += t1 - t0
                t0 = t1
            step = session.step(frame)
            wall += time.perf_counter() - t0
            if not np.all(np.isfinite(step.pose)):  # the localizer contract; never let NaN out
                raise RuntimeError(f"localizer returned a non-finite pose at frame {frame.index}")
            if step.keyframe:
                keyframes.append(frame.index)
            if step.map_update is not None:
                updates.append(frame.index)
            step.map_update = None  # the session keeps its sensor-frame cloud (map package), not this copy
            steps.append(step)
            stamps.append(frame.stamp)
            poses.append(step.pose)
            gt_poses.append(frame.gt_pose)
            mark = time.perf_counter()
        if not steps:
            topic = getattr(dataset, "cloud_topic", None)
            where = f" (no message on its cloud topic {topic} among the frames asked for)" if topic else ""
            raise DatasetError(f"{name}: the dataset yielded no frames{where}")
        _check_localized(name, steps, config)
        t0 = time.perf_counter()
        finished = session.finish()  # e.g. a final pose-graph optimisation; may correct poses and the map
        wall += time.perf_counter() - t0
    except BaseException:
        if builder is not None:
            builder.close(discard=True)  # stop its worker thread before the error leaves run()
        raise
    finally:
        pairs.close()  # stops and joins the reader thread (also when the loop failed)
    if finished.poses is not None:
        poses = list(finished.poses)
    timings["method"] = wall
    if builder is not None:
        t0 = time.perf_counter()
        reference = builder.finish(dataset)
        source = "built"
        if cache_file is not None:
            refcache.save_reference(cache_file, key, reference)
        timings["reference"] += time.perf_counter() - t0

    trajectory = Trajectory(np.array(stamps), np.array(poses))
    ground_truth, gt_positions = None, None
    paired = np.array([p is not None for p in gt_poses])
    if paired.any():  # evaluate on the frames that have ground truth, even if some have none
        gt_positions = np.flatnonzero(paired)
        ground_truth = Trajectory(np.array(stamps)[gt_positions], np.array([gt_poses[i] for i in gt_positions]))
    result = Result(name=name, config=config, noise=noise, seed=seed, trajectory=trajectory,
                    ground_truth=ground_truth, keyframes=keyframes, map_updates=updates, map=session.map,
                    steps=steps, wall_time_s=wall, loops=finished.loops, gt_positions=gt_positions,
                    timings=timings, reference_source=source,
                    map_keyframes=session.keyframes() if _keeps_odometry_cells(session.localizer) else None,
                    localization=finished.localization, base_package=map_package)
    if reference is not None:
        result.reference_points = np.asarray(reference, dtype=np.float64)
    return result


def _checked_run_arguments(config, seed, max_frames, noise=False) -> Config:
    """``run()``'s configuration (a :class:`Config`, a shipped name or a YAML path, as ``--config``
    takes; ``None``: the default), with ``seed``, ``max_frames`` and ``noise`` checked by name."""
    if not isinstance(noise, (bool, np.bool_)):   # "off" or "false" would be true
        raise InputError(f"run(): noise must be True or False (apply config.noise or not), got {noise!r}")
    if config is not None and not isinstance(config, (Config, str, Path)):
        raise InputError(f"run(): config must be a Config, a shipped name ('default', 'thesis') or a YAML path, "
                         f"got {type(config).__name__}")
    config = load_config(config)
    for name, value, lowest in (("seed", config.seed if seed is None else seed, 0), ("max_frames", max_frames, 1)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer))
                                  or value < lowest):
            raise InputError(f"run(): {name} must be a whole number >= {lowest} (or None), got {value!r}")
    return config


#: A run warns when more than this fraction of its frames was skipped (too few points to localize).
MAX_SKIPPED_FRACTION = 0.5


def _check_localized(name: str, steps: list[StepResult], config: Config) -> None:
    """Refuse a run none of whose frames was localized (its trajectory never moved: an ATE of it
    would be a number about nothing), and warn when most were skipped. Skipped frames are those
    with too few points after the range crop and downsampling (branch ``"skipped"``)."""
    _check_registered(name, steps)
    skipped = [s for s in steps if s.branch == Branch.SKIPPED]
    if not skipped or len(skipped) <= MAX_SKIPPED_FRACTION * len(steps):
        return
    crop = (f"sensor.min_range .. sensor.max_range = {config.sensor.min_range:g} .. {config.sensor.max_range:g} m")
    first = skipped[0]
    why = f"frame {first.index}: {first.message}" if first.message else f"frame {first.index}"
    if len(skipped) == len(steps):
        raise DatasetError(f"{name}: none of its {len(steps)} frames was localized, each had too few points after the "
                           f"range crop ({crop}) and downsampling ({why}); check the configuration's sensor range, "
                           "the depth's units and the camera intrinsics"
                           + (", and the settings the frame's message names" if "thesis." in why else ""))
    warnings.warn(f"{name}: {len(skipped)} of {len(steps)} frames were skipped, too few points after the range crop "
                  f"({crop}) and downsampling ({why}); their poses are predicted, not measured",
                  DatasetWarning, stacklevel=3)


def _check_registered(name: str, steps: list[StepResult]) -> None:
    """Refuse a run whose every registration after the first frame was rejected (branches
    ``fallback`` / ``reset``: each pose is the motion prior's, so its trajectory and map describe
    a prediction), and warn when more than :data:`MAX_SKIPPED_FRACTION` of them were, naming the
    test that rejected them most often (a threshold set too tight, data the method cannot follow)."""
    later = steps[1:]
    rejected = [s for s in later if s.branch in (Branch.FALLBACK, Branch.RESET)]
    if len(later) < 2 or len(rejected) <= MAX_SKIPPED_FRACTION * len(later):
        return
    tests = [" ".join(s.rejection.split()[:2]) for s in rejected]   # "low fitness", "implausible jump"
    test, count = Counter(tests).most_common(1)[0]
    example = rejected[tests.index(test)]
    what = (f"{len(rejected)} of the {len(later)} frames after the first had their registration rejected "
            f"({count} by '{test}', e.g. frame {example.index}: {example.rejection})")
    if len(rejected) == len(later):
        raise DatasetError(f"{name}: {what}; every pose after the first is the motion prior's, so no metric of the "
                           "run would measure anything. Check the thresholds the message names, or the data")
    warnings.warn(f"{name}: {what}; their poses are the motion prior's, not measured, and the metrics describe "
                  "mostly a prediction", DatasetWarning, stacklevel=4)


def _keeps_odometry_cells(localizer) -> bool:
    """Whether ``localizer``'s map updates are the default odometry's frame cells (what a map
    package holds): :class:`LocalMapOdometry`, with or without loop closure, or a run in a
    saved map."""
    if isinstance(localizer, LoopClosingLocalizer):
        localizer = localizer.base
    return isinstance(localizer, (LocalMapOdometry, MapLocalizer))


def _clean_and_input(frames: Iterable[Frame], config: Config, seed: int, noise: bool):
    """``(clean frame, frame the method gets)`` pairs: the frame with ``config.noise`` applied
    (:func:`add_frame_noise`) when ``noise``, else the clean frame itself."""
    for frame in frames:
        yield frame, add_frame_noise(frame, config, seed) if noise else frame


def add_frame_noise(frame: Frame, config: Config, seed: int) -> Frame:
    """The frame with ``config.noise`` applied, drawn from ``rng([seed, frame.index])``.

    Seeding by frame index makes a frame's noise independent of which frames ran before
    it (a run on a prefix sees the same noisy clouds as the full run).
    """
    rng = np.random.default_rng([int(seed), int(frame.index)])
    return Frame(frame.index, frame.stamp, apply_noise(frame.points, config.noise, rng), frame.colors,
                 frame.gt_pose, frame.pixels, frame.image_shape, frame.meta)


def reference_points(dataset, config: Config, *, max_frames: int | None = None,
                     cache: bool = True) -> np.ndarray | None:
    """The reference for map metrics, in the ground-truth world frame.

    - With a ground-truth surface (the simulator): the surface samples the camera actually
      observed in the processed frames, i.e. those within half a voxel diagonal (plus one
      voxel for sensor noise) of the map built from ground-truth poses. Comparing against
      the whole scene would count never-seen surfaces (backs of shelves, other rooms on a
      short run) as missed.
    - Otherwise: the voxel map built from the ground-truth poses (the thesis's "original
      map"), as occupied voxel centres.
    - ``None`` without ground truth.

    Frames without a ground-truth pose are left out (the map is built from the others).

    With ``cache`` (default) the reference is taken from the cache of
    :mod:`voxslam.validation.reference` or built, under a lock (concurrent processes build
    it once), and saved there; :func:`run` builds it from the frames it reads instead.
    """
    if not cache:
        return _build_reference(dataset, config, max_frames)
    key, path = refcache.locate(dataset, config, max_frames)
    if path is None:
        return _build_reference(dataset, config, max_frames)
    with refcache.reference_lock(path):
        hit, points = refcache.load_reference(path, key)
        if hit:
            return points
        points = _build_reference(dataset, config, max_frames)
        refcache.save_reference(path, key, points)
    return points


def _build_reference(dataset, config: Config, max_frames: int | None) -> np.ndarray | None:
    """The reference from a pass over the dataset (no cache)."""
    frames = (f for f in _limited(dataset, max_frames) if f.gt_pose is not None)
    try:
        ref_map = build_map(frames, map_config=config.map, max_range=config.sensor.max_range)
    except DatasetError:
        return None
    return refcache.reference_from_map(ref_map, dataset, config.map.voxel_size)
