"""The benchmark suite of issue 13: voxslam against the peers users would pick instead.

One process, the same in-memory frames for every system, interleaved: each frame is read
(and, for a noisy variant, perturbed) once, outside the timers, then handed to every system
in turn, so a load spike on the shared machine hits all of them alike. Only ``step`` (and
the final optimisation a system runs at the end) is timed. The one exception to "one
process": each GenZ-ICP instance runs in a spawned child of its own, stepped in lock-step
with the rest (the parent sends the frame's points, the child times its ``step`` and sends
back the pose), because GenZ-ICP keeps its adaptive voxel size in a C++ function-local
``static`` that every instance in a process shares: two instances in one process (0.05 and
0.1 m, or a warm-up and a run) steer each other's voxel size and give different, wrong
numbers.

Systems (``--systems``, a comma-separated subset; a family name selects both its voxel sizes):

- ``default``      ``make_localizer(Config())``: voxslam's default, with loop closure;
- ``thesis``       ``make_localizer(load_config("thesis"))``: the thesis's method;
- ``kiss-icp@0.05``, ``kiss-icp@0.1``    KISS-ICP (pip ``kiss-icp``);
- ``genz-icp@0.05``, ``genz-icp@0.1``    GenZ-ICP (pip ``genz-icp``), from its ``indoor`` preset;
- ``kiss-slam@0.05``, ``kiss-slam@0.1``  KISS-SLAM (pip ``kiss-slam``): KISS-ICP odometry plus
  local maps, MapClosures loop detection and pose-graph optimisation; scored on its final
  poses (``fine_grained_optimization`` after the last local map is closed), per frame.

Every peer runs with the indoor settings of its docs: max range 5 m (the Kinect's), min
range 0, no deskewing (a depth camera has no rolling sweep), voxel size 0.05 or 0.1 m; the
suite reports each family at its most accurate voxel size (lowest ATE), the CSV keeps both.
KISS-SLAM also splits local maps every 1 m of travel instead of its 100 m LiDAR default,
keeps local maps at the odometry's voxel size, and builds the loop detector's bird's-eye
density images at 5 cm cells (at its 0.5 m default a room-sized local map is a few pixels,
too small for ORB features). Peers get the points in a z-up body frame (x forward, y left,
z up, the LiDAR convention; MapClosures' ground alignment and density images assume z is
up); their poses are mapped back to the camera's optical frame exactly.

Sequences (``--sequences``, a comma-separated subset; ``none`` for only the folders given):

- ``7scenes``   ``../shared/data/7scenes`` (600 real Kinect frames; skipped when absent);
- ``sim0``, ``sim1``, ``sim2``   the built-in simulated sequence for simulator seeds 0, 1, 2
  (seed 0 is ``data/sim_default/bag``; seeds 1 and 2 are simulated once into
  ``data/sim_seedN/bag``, about 1-2 minutes and 335 MB each);
- a suffix ``+mask`` (the thesis's noise, ``noise.model: mask``) or ``+sensor`` (the
  depth-dependent sensor noise, ``noise.model: sensor``), e.g. ``sim1+mask``; frame ``i``
  is perturbed with ``rng([seed, i])`` like ``voxslam run --noise``, so every run sees the
  same noisy clouds;
- plus any TUM RGB-D or 7-Scenes folder (or bag) given as a positional argument (clean).

The default is ``7scenes`` and each simulated seed clean, ``+mask`` and ``+sensor``.

Per sequence and system: ATE RMSE (SE(3) Umeyama alignment, m), RMSE and max of the
1-frame RPE (m), KITTI-style translational drift over 1..5 m segments starting every 10
frames (%, as ``voxslam run`` reports it), frames lost (voxslam: frames whose branch is
``reset`` or ``fallback``; the peers report no such thing: ``-``), frames/s (wall clock of
the timed calls), CPU ms per frame (process time, all threads; CSV only), and the ratios
against the most accurate peer row of the sequence: ATE / best peer's ATE (below 1 is more
accurate) and frames/s / best peer's frames/s (above 1 is faster). After each sequence it
prints that sequence's markdown table and the issue's targets for the ``default`` system,
each met or missed with the measured value and the margin; the full table is written as
``suite.csv`` (every row, both voxel sizes of each peer) and ``suite.md`` (the best voxel
size of each peer family, the other in the last column, and every targets block) into
``--out``, atomically, after every sequence.

Accuracy is reproducible: the noise is seeded per frame, voxslam's random steps take
``config.seed``, and every system runs on ``--threads`` threads (default 1: Open3D's and numba's caps,
KISS-ICP's ``max_num_threads``, the CPU affinity of the GenZ-ICP child). voxslam's own
rows repeat themselves at any thread count (its ICP, loop RANSAC and information matrices
sum in a fixed order). With more threads the peers' parallel reductions (KISS-ICP's and
GenZ-ICP's TBB reductions) sum in a different order from run to run, and these odometries
amplify last-bit differences into different trajectories (``--threads 0``: each library's
default, all cores, faster peers, numbers that change between runs). One source of
randomness cannot be seeded: KISS-SLAM's loop detector (MapClosures) draws its RANSAC
samples from ``std::random_device``, so its rows can change between runs once a loop
candidate with enough inliers appears (the ``notes`` column counts its accepted closures).
The full default suite takes hours on 2 cores (the peers run at 0.5-10 frames/s on the
simulated sequences); ``--max-frames`` shortens it.

Usage (from the project root, in the benchmark environment: ``bash scripts/setup.sh --bench``)::

    .venv-bench/bin/python benchmarks/suite.py                                # everything
    .venv-bench/bin/python benchmarks/suite.py --sequences sim0,sim1+mask --max-frames 150
    .venv-bench/bin/python benchmarks/suite.py --sequences 7scenes --systems default,kiss-icp
    .venv-bench/bin/python benchmarks/suite.py --sequences none path/to/tum_folder --out results/tum
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import math
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from threadpoolctl import threadpool_limits

import voxslam
from voxslam.core.config import Config, load_config
from voxslam.core.fileio import atomic_write_text
from voxslam.data.simulator import simulate_default
from voxslam.data.simulator.generate import is_current
from voxslam.localization.base import Branch
from voxslam.pipeline import add_frame_noise, make_localizer
from voxslam.sweeps.execute import limit_open3d_threads
from voxslam.validation import metrics
from voxslam.validation.evaluation import INDOOR_DRIFT_LENGTHS

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmark script
from odometry_vs_kiss_icp import ROOT, SEVEN_SCENES, KissRunner, VoxslamRunner, indoor_settings
from machine import cpu_model

PEER_VOXELS = (0.05, 0.1)
PEER_FAMILIES = ("kiss-icp", "genz-icp", "kiss-slam")
SYSTEMS = ("default", "thesis") + tuple(f"{f}@{v:g}" for f in PEER_FAMILIES for v in PEER_VOXELS)
NOISE = {"": None, "+mask": "mask", "+sensor": "sensor"}
SIM_SEEDS = (0, 1, 2)
BASES = ("7scenes",) + tuple(f"sim{s}" for s in SIM_SEEDS)
SEQUENCES = ("7scenes",) + tuple(f"sim{s}{n}" for s in SIM_SEEDS for n in NOISE)
MAX_RANGE = 5.0
KISS_SLAM_SPLIT_M = 1.0
KISS_SLAM_DENSITY_CELL_M = 0.05
DRIFT_STEP = 10
WARMUP_FRAMES = 3
#: body_T_camera: optical frame (x right, y down, z forward) -> body (x forward, y left, z up)
BODY_T_CAM = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- peers
def cap_kiss_threads(threads: int) -> None:
    """Cap KISS-ICP's (and so KISS-SLAM's) TBB threads for this process: the first KISS-ICP
    ``Registration`` / ``Preprocessor`` sets a static ``tbb::global_control`` from its
    ``max_num_threads`` (0: all cores), and every later instance shares it, so this
    throwaway instance must come first."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = 1.0
    cfg.registration.max_num_threads = threads
    KissICP(cfg)


class GenzRunner:
    """GenZ-ICP behind ``step(frame) -> pose`` (poses relative to frame 0): its ``indoor``
    preset with the suite's range, deskew and voxel settings. Run it through
    :class:`IsolatedRunner`: GenZ-ICP keeps its adaptive voxel size in a function-local
    ``static`` of ``GenZICP::RegisterFrame``, shared by every instance in a process (the
    first instance's ``voxel_size`` seeds it, then each frame of any instance moves it)."""

    def __init__(self, voxel_size: float, max_range: float = MAX_RANGE) -> None:
        from genz_icp.config import load_config as genz_config
        from genz_icp.genz_icp import GenZICP

        # the packaged preset "for general indoor environments"
        self.genz = GenZICP(indoor_settings(genz_config(Path("indoor.yaml")), voxel_size, max_range))

    def step(self, frame) -> np.ndarray:
        self.genz.register_frame(frame.points, [])
        return np.asarray(self.genz.last_pose, dtype=np.float64).copy()


def _isolated_worker(conn, voxel: float, threads: int, slot: int) -> None:
    """The child of :class:`IsolatedRunner`: GenZ-ICP on the frames it is sent, timed here."""
    if threads:  # GenZ-ICP has no thread setting; its TBB sizes itself from the CPU affinity
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[(slot + i) % len(cpus)] for i in range(min(threads, len(cpus)))})
    runner = GenzRunner(voxel, MAX_RANGE)
    while (points := conn.recv()) is not None:  # an error ends the child (traceback on stderr)
        w0, c0 = time.perf_counter(), time.process_time()
        pose = runner.step(PeerFrame(points))
        conn.send((pose, time.perf_counter() - w0, time.process_time() - c0))


class IsolatedRunner:
    """GenZ-ICP in a child process of its own (spawned, so nothing is inherited), stepped
    in lock-step with the other systems: the parent sends each frame's points and waits for
    the pose; the child times its ``step`` and reports wall and CPU seconds with the pose."""

    def __init__(self, voxel_size: float, threads: int, slot: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_isolated_worker, args=(child, voxel_size, threads, slot), daemon=True)
        self.proc.start()
        child.close()
        self.last = (0.0, 0.0)  # wall, CPU seconds of the last step

    def step(self, frame) -> np.ndarray:
        self.conn.send(frame.points)
        try:
            pose, *self.last = self.conn.recv()
        except EOFError:
            raise RuntimeError("the GenZ-ICP process ended (its traceback is above)") from None
        return pose

    def close(self) -> None:
        if self.proc.is_alive():
            self.conn.send(None)
            self.proc.join(timeout=10)
        self.conn.close()


@contextlib.contextmanager
def quiet_fds():
    """Silence fds 1 and 2 (KISS-SLAM prints every closure and g2o every iteration)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class KissSlamRunner:
    """KISS-SLAM behind ``step(frame) -> pose`` and ``final_poses()`` (the poses after its
    last local map is closed and the fine-grained pose graph optimised, one per frame)."""

    def __init__(self, voxel_size: float, max_range: float = MAX_RANGE, threads: int = 0) -> None:
        from kiss_slam.config import KissSLAMConfig
        from kiss_slam.slam import KissSLAM

        cfg = KissSLAMConfig()
        cfg.odometry.registration.max_num_threads = threads  # see cap_kiss_threads
        cfg.odometry.preprocessing.max_range = max_range
        cfg.odometry.preprocessing.min_range = 0.0
        cfg.odometry.preprocessing.deskew = False
        cfg.odometry.mapping.voxel_size = voxel_size
        cfg.local_mapper.voxel_size = voxel_size
        cfg.local_mapper.splitting_distance = KISS_SLAM_SPLIT_M
        cfg.loop_closer.detector.density_map_resolution = KISS_SLAM_DENSITY_CELL_M
        cfg.occupancy_mapper.max_range = max_range
        with quiet_fds():
            self.slam = KissSLAM(cfg)

    def step(self, frame) -> np.ndarray:
        with quiet_fds():
            self.slam.process_scan(frame.points, np.zeros(len(frame.points)))
        graph = self.slam.local_map_graph
        return graph.last_keypose @ graph.last_local_map.local_trajectory[-1]

    def final_poses(self, poses) -> np.ndarray:
        """What ``kiss_slam_pipeline`` writes: close the open local map, drop the empty one
        it opens, optimise the per-frame graph."""
        with quiet_fds():
            self.slam.generate_new_node()
            self.slam.local_map_graph.erase_last_local_map()
            out, _ = self.slam.fine_grained_optimization()
        out = np.asarray(out, dtype=np.float64)
        if len(out) != len(poses):
            raise RuntimeError(f"KISS-SLAM returned {len(out)} poses for {len(poses)} frames")
        return out

    @property
    def notes(self) -> str:
        return f"{len(self.slam.closures)} closures"


@dataclass
class PeerFrame:
    """What a peer reads of a frame: the points in the z-up body frame."""

    points: np.ndarray


def to_body(frame) -> PeerFrame:
    pts = np.asarray(frame.points, dtype=np.float64)
    return PeerFrame(np.ascontiguousarray(pts @ BODY_T_CAM[:3, :3].T))


def poses_to_camera(body_poses: np.ndarray) -> np.ndarray:
    """body_0_T_body_k -> camera_0_T_camera_k (conjugation by the fixed body_T_camera)."""
    return np.linalg.inv(BODY_T_CAM) @ body_poses @ BODY_T_CAM


# ----------------------------------------------------------------------------- voxslam
def voxslam_runner(config: Config) -> VoxslamRunner:
    return VoxslamRunner(make_localizer(config), config)


# ----------------------------------------------------------------------------- systems
@dataclass
class System:
    """One system on one sequence: its runner, its per-frame poses and its timers."""

    name: str
    family: str
    voxel: float | None
    runner: object
    poses: list = field(default_factory=list)
    wall: float = 0.0
    cpu: float = 0.0

    @property
    def peer(self) -> bool:
        return self.family in PEER_FAMILIES

    def timed(self, call, *args):
        w0, c0 = time.perf_counter(), time.process_time()
        out = call(*args)
        self.wall += time.perf_counter() - w0
        self.cpu += time.process_time() - c0
        return out

    def step(self, frame, peer_frame) -> None:
        if isinstance(self.runner, IsolatedRunner):  # timed in the child, without the transfer
            self.poses.append(self.runner.step(peer_frame))
            self.wall += self.runner.last[0]
            self.cpu += self.runner.last[1]
            return
        self.poses.append(self.timed(self.runner.step, peer_frame if self.peer else frame))

    def close(self) -> None:
        if isinstance(self.runner, IsolatedRunner):
            self.runner.close()

    def final_poses(self) -> np.ndarray:
        """The trajectory the system reports at the end (timed: part of the run), in the
        camera frame relative to the first frame."""
        if isinstance(self.runner, (VoxslamRunner, KissSlamRunner)):
            poses = self.timed(self.runner.final_poses, self.poses)
        else:
            poses = np.asarray(self.poses)
        return poses_to_camera(poses) if self.peer else np.asarray(poses)

    def lost(self) -> tuple[float, float]:
        """(resets, fallbacks); NaN for the peers."""
        if not isinstance(self.runner, VoxslamRunner):
            return math.nan, math.nan
        branches = self.runner.branches
        return float(branches[Branch.RESET]), float(branches[Branch.FALLBACK])

    def notes(self) -> str:
        if isinstance(self.runner, KissSlamRunner):
            return self.runner.notes
        if isinstance(self.runner, VoxslamRunner):
            finished = self.runner.finished
            if finished is not None and finished.loops is not None:
                return f"{finished.loops.accepted} loops"
        return ""


def make_system(name: str, threads: int, slot: int = 0) -> System:
    """The system ``name``; ``threads`` caps the peers' threads (0: their default, all
    cores), ``slot`` spreads the GenZ-ICP children over the CPUs."""
    if name == "default":
        return System(name, "voxslam", None, voxslam_runner(Config()))
    if name == "thesis":
        return System(name, "voxslam", None, voxslam_runner(load_config("thesis")))
    family, _, text = name.partition("@")
    voxel = float(text)
    if family == "genz-icp":
        runner = IsolatedRunner(voxel, threads, slot)
    elif family == "kiss-slam":
        runner = KissSlamRunner(voxel, MAX_RANGE, threads)
    else:
        runner = KissRunner(voxel, MAX_RANGE)  # threads: cap_kiss_threads
    return System(name, family, voxel, runner)


def parse_systems(text: str) -> list[str]:
    out: list[str] = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        names = [s for s in SYSTEMS if s == item or s.partition("@")[0] == item]
        if not names:
            raise ValueError(f"--systems: unknown system {item!r}; known: {', '.join(SYSTEMS)} "
                             f"(a family name, e.g. kiss-icp, selects both its voxel sizes)")
        out += [n for n in names if n not in out]
    if not out:
        raise ValueError("--systems selects no system")
    return out


# ----------------------------------------------------------------------------- sequences
@dataclass
class Sequence:
    name: str
    base: str                # "7scenes", "simN" or "folder"
    noise: str | None        # noise.model, or None for clean frames
    path: Path | None = None

    @property
    def is_sim(self) -> bool:
        return self.base.startswith("sim")


def parse_sequences(text: str, folders: list[str]) -> list[Sequence]:
    out: list[Sequence] = []
    if text.strip() != "none":
        for item in (s.strip() for s in text.split(",")):
            if not item:
                continue
            base, plus, suffix = item.partition("+")
            if base not in BASES or plus + suffix not in NOISE:
                raise ValueError(f"--sequences: unknown sequence {item!r}; known: {', '.join(BASES)}, each "
                                 f"optionally with +mask or +sensor (e.g. sim1+mask), or none (only the folders "
                                 f"given as positional arguments)")
            out.append(Sequence(item, base, NOISE[plus + suffix]))
    for folder in folders:
        try:
            voxslam.open_dataset(folder, limit=1)  # a bad folder fails now, not after the other sequences
        except voxslam.VoxslamError as exc:
            raise ValueError(str(exc)) from None
        out.append(Sequence(folder.rstrip("/"), "folder", None, Path(folder)))
    if not out:
        raise ValueError("no sequence selected (--sequences none and no folder given)")
    return out


def sim_bag(seed: int) -> Path:
    return ROOT / "data" / ("sim_default" if seed == 0 else f"sim_seed{seed}") / "bag"


def open_sequence(seq: Sequence, max_frames: int | None):
    """The dataset of ``seq``, or None (with a message) when its data is absent."""
    if seq.base == "7scenes":
        if not SEVEN_SCENES.is_dir():
            print(f"{seq.name}: {SEVEN_SCENES} not found, skipped", flush=True)
            return None
        return voxslam.open_dataset(SEVEN_SCENES, limit=max_frames)
    if seq.base == "folder":
        return voxslam.open_dataset(seq.path, limit=max_frames)
    seed = int(seq.base[3:])
    if seed == 0:
        return voxslam.default_dataset(limit=max_frames)
    bag = sim_bag(seed)
    if not is_current(bag, seed):
        print(f"{seq.name}: simulating seed {seed} into {bag} (once; 1-2 minutes, 335 MB)", flush=True)
        simulate_default(out=bag, seed=seed, progress=True)
    return voxslam.open_dataset(bag, limit=max_frames)


def noise_config(model: str) -> Config:
    return Config().with_overrides({"noise.model": model}, source="suite")


# ----------------------------------------------------------------------------- running
def warm_up(dataset, names: list[str], threads: int) -> None:
    """A few untimed frames through throwaway instances of the in-process systems (JIT
    caches, thread pools, first allocations), so the first sequence's timings are not
    penalised (GenZ-ICP starts a fresh process per run anyway)."""
    systems = [make_system(n, threads) for n in names if not n.startswith("genz-icp")]
    for i, frame in enumerate(dataset):
        if i >= WARMUP_FRAMES:
            break
        body = to_body(frame)
        for s in systems:
            s.step(frame, body)
    for s in systems:
        s.final_poses()


def run_sequence(seq: Sequence, names: list[str], max_frames: int | None, warm: bool, threads: int) -> list[dict]:
    dataset = open_sequence(seq, max_frames)
    if dataset is None:
        return []
    if warm:
        warm_up(dataset, names, threads)
    cfg = noise_config(seq.noise) if seq.noise else None
    systems = [make_system(n, threads, slot) for slot, n in enumerate(names)]
    try:
        return step_all(seq, systems, dataset, cfg)
    finally:
        for s in systems:
            s.close()


def step_all(seq: Sequence, systems: list[System], dataset, cfg: Config | None) -> list[dict]:
    """Every frame (noisy when ``cfg``) to every system in turn, then the table rows."""
    stamps, gt = [], []
    t0 = time.perf_counter()
    for frame in dataset:
        if cfg is not None:
            frame = add_frame_noise(frame, cfg, cfg.seed)
        body = to_body(frame)
        stamps.append(frame.stamp)
        gt.append(frame.gt_pose)
        for s in systems:  # interleaved: the same frame to every system back to back
            s.step(frame, body)
        if len(stamps) % 50 == 0:
            print(f"  {seq.name}: {len(stamps)} frames, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    if not stamps:
        print(f"{seq.name}: no frames, skipped", flush=True)
        return []
    rows = [evaluate(seq, s, np.asarray(stamps), gt) for s in systems]
    add_ratios(rows)
    return rows


def evaluate(seq: Sequence, system: System, stamps: np.ndarray, gt: list) -> dict:
    est = system.final_poses()
    n = len(est)
    has_gt = np.array([g is not None for g in gt])
    row = {"sequence": seq.name, "system": system.name, "family": system.family,
           "voxel_m": system.voxel if system.voxel is not None else math.nan, "frames": n,
           "ate_m": math.nan, "rpe1_rmse_m": math.nan, "rpe1_max_m": math.nan, "drift_pct": math.nan}
    if has_gt.sum() >= 3:
        ref = voxslam.Trajectory(stamps[has_gt], np.array([g for g in gt if g is not None]))
        traj = voxslam.Trajectory(stamps[has_gt], est[has_gt])
        m = metrics.evaluate_trajectory(traj, ref, association="index", align="se3", rpe_delta=1,
                                        drift_lengths=INDOOR_DRIFT_LENGTHS, drift_step=DRIFT_STEP)
        row.update(ate_m=m["ate_rmse_m"], rpe1_rmse_m=m["rpe_trans_rmse_m"], rpe1_max_m=m["rpe_trans_max_m"],
                   drift_pct=m["drift_trans_pct"])
    resets, fallbacks = system.lost()
    row.update(resets=resets, fallbacks=fallbacks, lost=resets + fallbacks,
               fps=n / system.wall if system.wall > 0 else math.nan, cpu_ms=1e3 * system.cpu / n,
               notes=system.notes())
    return row


def add_ratios(rows: list[dict]) -> None:
    """ATE and speed ratios against the most accurate peer row; marks each family's best."""
    peers = [r for r in rows if r["family"] in PEER_FAMILIES and math.isfinite(r["ate_m"])]
    best = min(peers, key=lambda r: r["ate_m"]) if peers else None
    for r in rows:
        r["best_peer"] = best["system"] if best else ""
        r["ate_vs_best_peer"] = r["ate_m"] / best["ate_m"] if best else math.nan
        r["speed_vs_best_peer"] = r["fps"] / best["fps"] if best else math.nan
        same = [p for p in peers if p["family"] == r["family"]]
        r["best_of_family"] = r["family"] == "voxslam" or (bool(same) and min(same, key=lambda p: p["ate_m"]) is r)
    for r in rows:  # a family with no finite ATE: keep its first row in the markdown
        if r["family"] in PEER_FAMILIES and not any(p["best_of_family"] for p in rows if p["family"] == r["family"]):
            r["best_of_family"] = True


# ----------------------------------------------------------------------------- targets
@dataclass
class Target:
    text: str
    value: float
    limit: float
    unit: str
    at_most: bool = True  # met when value <= limit (else value >= limit)
    strict: bool = False
    digits: int = 4
    why_not: str = ""

    def met(self) -> bool:
        if not math.isfinite(self.value):
            return False
        if self.at_most:
            return self.value < self.limit if self.strict else self.value <= self.limit
        return self.value > self.limit if self.strict else self.value >= self.limit

    def measured(self) -> bool:
        return math.isfinite(self.value) and math.isfinite(self.limit)

    def line(self) -> str:
        if not self.measured():
            return f"- {self.text}: not measured ({self.why_not or 'no value'})"
        status = "met" if self.met() else "MISSED"
        how = "margin" if self.met() else "off by"
        ratio = f", x{self.value / self.limit:.2f} the target" if self.limit else ""
        return (f"- {self.text}: {status}, measured {fmt(self.value, self.digits)} {self.unit} "
                f"({how} {fmt(abs(self.value - self.limit), self.digits)} {self.unit}{ratio})")


def targets(seq: Sequence, rows: list[dict]) -> list[Target]:
    """The issue's targets for the ``default`` row of one sequence."""
    row = next((r for r in rows if r["system"] == "default"), None)
    if row is None:
        return []
    out: list[Target] = []
    if seq.is_sim:
        limit, what = (0.03, "clean") if seq.noise is None else (0.05, f"noise {seq.noise}")
        out += [Target(f"ATE <= {limit} m ({what})", row["ate_m"], limit, "m"),
                Target("no reset", row["resets"], 0, "resets", digits=0),
                Target("max 1-frame RPE <= 0.02 m", row["rpe1_max_m"], 0.02, "m"),
                Target("drift <= 1.5 %", row["drift_pct"], 1.5, "%", digits=2,
                       why_not="path shorter than the 1 m segments")]
    if seq.base == "7scenes" and seq.noise is None:
        out.append(Target("ATE <= 0.02 m", row["ate_m"], 0.02, "m"))
    best = next((r for r in rows if r["system"] == row["best_peer"]), None)
    if best is not None:
        out += [Target(f"lower ATE than the best peer ({best['system']})", row["ate_m"], best["ate_m"], "m",
                       strict=True),
                Target(f"faster than it ({best['system']})", row["fps"], best["fps"], "frames/s",
                       at_most=False, strict=True, digits=1)]
    out.append(Target(">= 30 frames/s", row["fps"], 30.0, "frames/s", at_most=False, digits=1))
    return out


# ----------------------------------------------------------------------------- tables
CSV_FIELDS = ("sequence", "system", "family", "voxel_m", "frames", "ate_m", "rpe1_rmse_m", "rpe1_max_m",
              "drift_pct", "resets", "fallbacks", "lost", "fps", "cpu_ms", "best_peer", "ate_vs_best_peer",
              "speed_vs_best_peer", "best_of_family", "notes")
MD_HEAD = ("sequence", "system", "frames", "ATE m", "RPE1 rmse m", "RPE1 max m", "drift %",
           "lost (reset/fallback)", "frames/s", "ATE / best peer", "speed x best peer", "notes")


def fmt(value, digits: int = 4) -> str:
    if isinstance(value, str):
        return value
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}f}" if abs(value) < 10 else f"{value:.1f}"


def md_row(r: dict, rows: list[dict]) -> str:
    lost = "-" if not math.isfinite(r["lost"]) else f"{int(r['lost'])} ({int(r['resets'])}/{int(r['fallbacks'])})"
    notes = [r["notes"]] if r["notes"] else []
    if r["family"] in PEER_FAMILIES:
        notes += [f"@{o['voxel_m']:g}: ATE {fmt(o['ate_m'])} m, {o['fps']:.1f} frames/s"
                  for o in rows if o["sequence"] == r["sequence"] and o["family"] == r["family"] and o is not r]
    cells = (r["sequence"], r["system"], str(r["frames"]), fmt(r["ate_m"]), fmt(r["rpe1_rmse_m"]),
             fmt(r["rpe1_max_m"]), fmt(r["drift_pct"], 2), lost, fmt(r["fps"], 1), fmt(r["ate_vs_best_peer"], 2),
             fmt(r["speed_vs_best_peer"], 2), "; ".join(notes))
    return "| " + " | ".join(cells) + " |"


def markdown_table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(MD_HEAD) + " |", "|" + "---|" * len(MD_HEAD)]
    lines += [md_row(r, rows) for r in rows if r["best_of_family"]]
    return "\n".join(lines)


def targets_block(seq: Sequence, rows: list[dict]) -> str:
    found = targets(seq, rows)
    if not found:
        return f"targets ({seq.name}): the default system did not run"
    met = sum(t.met() for t in found)
    measured = sum(t.measured() for t in found)
    return "\n".join([f"targets, {seq.name}, default ({met} of {measured} measured met):", *(t.line() for t in found)])


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) and math.isfinite(r[k])
                             else "" if isinstance(r[k], float) else r[k]) for k in CSV_FIELDS})
    return buf.getvalue()


def write_tables(out: Path, rows: list[dict], blocks: list[str], header: str) -> None:
    md = "\n\n".join([header, markdown_table(rows), *blocks]) + "\n"
    atomic_write_text(out / "suite.csv", csv_text(rows))
    atomic_write_text(out / "suite.md", md)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="See the module docstring (benchmarks/suite.py) for the details.")
    ap.add_argument("folders", nargs="*", help="TUM RGB-D or 7-Scenes folders (or bags) to add, clean")
    ap.add_argument("--sequences", default=",".join(SEQUENCES),
                    help=f"comma-separated subset of {', '.join(BASES)}, each optionally +mask / +sensor, "
                         f"or 'none' (default: {','.join(SEQUENCES)})")
    ap.add_argument("--systems", default=",".join(SYSTEMS),
                    help=f"comma-separated subset of {', '.join(SYSTEMS)} (a family name selects both voxel sizes)")
    ap.add_argument("--max-frames", type=int, default=None, help="at most this many frames per sequence")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "suite", help="folder for suite.csv and suite.md")
    ap.add_argument("--no-warmup", action="store_true", help="skip the untimed warm-up frames")
    ap.add_argument("--threads", type=int, default=1,
                    help="threads per system: Open3D, KISS-ICP / KISS-SLAM, GenZ-ICP (default 1: with more, their "
                         "parallel reductions sum in a different order from run to run and the accuracy numbers "
                         "are not reproducible); 0 = each library's default (all cores)")
    args = ap.parse_args(argv)
    if args.max_frames is not None and args.max_frames < 3:
        ap.error("--max-frames must be at least 3 (the trajectory metrics need 3 poses)")
    try:
        sequences = parse_sequences(args.sequences, args.folders)
        names = parse_systems(args.systems)
    except ValueError as exc:
        ap.error(str(exc))
    if args.out.exists() and not args.out.is_dir():
        ap.error(f"--out {args.out}: exists and is not a folder")
    if args.threads < 0:
        ap.error("--threads must be >= 0 (0: each library's default)")
    if args.threads:
        limit_open3d_threads(args.threads)
        numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))  # voxslam's parallel kernels
    # numpy's BLAS on one thread, as pipeline.run runs voxslam: its 6x6 solves on a BLAS pool
    # leave the pool's threads spinning against numba's (7-Scenes, --threads 2: 33.7 frames/s
    # with OpenBLAS on 2 threads, 64.5 on 1); the peers do not use numpy's BLAS
    threadpool_limits(limits=1, user_api="blas")
    if any(n.partition("@")[0] in ("kiss-icp", "kiss-slam") for n in names):
        cap_kiss_threads(args.threads)
    header = (f"voxslam benchmark suite: systems {', '.join(names)}; "
              f"{'all frames' if args.max_frames is None else f'at most {args.max_frames} frames'} per sequence; "
              f"{'threads: library defaults' if args.threads == 0 else f'{args.threads} thread(s) per system'}; "
              f"peers shown at their best voxel size (suite.csv has every row); {cpu_model()}, "
              f"{len(os.sched_getaffinity(0))} cores")
    print(header, flush=True)
    rows: list[dict] = []
    blocks: list[str] = []
    all_targets: list[Target] = []
    for seq in sequences:
        seq_rows = run_sequence(seq, names, args.max_frames, not args.no_warmup and not rows, args.threads)
        if not seq_rows:
            continue
        rows += seq_rows
        block = targets_block(seq, seq_rows)
        blocks.append(block)
        all_targets += targets(seq, seq_rows)
        print(f"\n{markdown_table(seq_rows)}\n\n{block}\n", flush=True)
        write_tables(args.out, rows, blocks, header)
    if not rows:
        print("no sequence ran")
        return
    measured = [t for t in all_targets if t.measured()]
    print(f"targets met: {sum(t.met() for t in measured)} of {len(measured)} measured "
          f"({len(all_targets) - len(measured)} not measured) over {len(blocks)} sequences")
    print(f"wrote {args.out / 'suite.csv'} and {args.out / 'suite.md'}")


if __name__ == "__main__":
    main()
