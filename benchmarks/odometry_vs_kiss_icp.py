"""The default localizer against the thesis's and against KISS-ICP (issue 6).

One process, the same frames for every method, interleaved: each frame is read (and, for
the noisy run, perturbed) once, outside the timers, then handed to every method in turn,
so a load spike on the shared machine hits all methods alike. Methods:

- ``default``       ``make_localizer(Config())`` — the shipped default (``configs/default.yaml``),
                    local-map odometry plus loop closure when ``loop_closure.enabled``;
- ``odometry``      ``make_base_localizer(Config())`` — the local-map odometry alone;
- ``thesis``        ``make_localizer(load_config("thesis"))`` — the thesis's method;
- ``kiss@0.05``, ``kiss@0.1``  KISS-ICP (pip ``kiss-icp``) with ``max_range`` 5 m,
                    no deskewing, at voxel 0.05 and 0.1 m.

Sequences: ``7scenes`` (``../shared/data/7scenes``, 600 real Kinect frames, skipped if
absent), ``sim`` (the built-in sequence) and ``sim+mask`` (the thesis's noise mask, frame
``i`` seeded with ``[seed, i]`` like ``voxslam.pipeline.run``).

Per method it prints ATE RMSE (Umeyama SE(3) alignment, ``voxslam.validation.metrics``), the RPE at
1 frame (RMSE and max, m), the mean KITTI-style translational drift over 1..5 m segments
(%), frames/s from wall-clock time of the step alone, CPU ms per frame
(``time.process_time``: steadier than wall time when the cores are shared, but it adds the
time of every thread, so OpenMP/BLAS threads count double), and the speed ratio against
the best KISS-ICP row. ``--stages`` adds the per-stage breakdown of the voxslam rows.

Usage (from the project root)::

    python benchmarks/odometry_vs_kiss_icp.py                       # everything
    python benchmarks/odometry_vs_kiss_icp.py --only 7scenes --max-frames 200
    python benchmarks/odometry_vs_kiss_icp.py --methods default,kiss@0.05 --stages
    python benchmarks/odometry_vs_kiss_icp.py --set odometry.voxel_factor=0.8   # a variant (4 cm cells)
    python benchmarks/odometry_vs_kiss_icp.py --only 7scenes --ablation       # each part off
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml

import voxslam
from voxslam.validation import metrics
from voxslam.core.config import Config, load_config
from voxslam.localization import make_base_localizer
from voxslam.pipeline import Session, add_frame_noise, make_localizer

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"
SEQUENCES = ("7scenes", "sim", "sim+mask")
METHODS = ("default", "odometry", "thesis", "kiss@0.05", "kiss@0.1")
#: ``--ablation``: the odometry (no loop closure) with one part switched off.
ABLATION = {
    "no_motion_prior": {"odometry.motion_prior": False},
    "no_local_map": {"odometry.local_map": False},
    "no_coarse_to_fine": {"odometry.coarse_to_fine": False},
    "no_robust_kernel": {"odometry.robust_kernel": "none"},
    "no_depth_weights": {"odometry.depth_weighting": False},
    "no_map_variance": {"odometry.map_variance": False},
    "no_anisotropic_variance": {"odometry.anisotropic_variance": False},
    "no_failure_checks": {"odometry.failure_checks": False},
    "no_colour_field": {"odometry.weak_axes": "smooth_prior"},
    "switching_colour": {"odometry.weak_axes": "colour"},
}
DRIFT_LENGTHS = (1.0, 2.0, 3.0, 4.0, 5.0)


def indoor_settings(cfg, voxel_size: float, max_range: float):
    """A KISS-ICP-style config (KISS-ICP, GenZ-ICP, KISS-SLAM's odometry: ``data`` and
    ``mapping`` sections) set for an indoor RGB-D camera: range 0..``max_range`` m, no
    deskewing (frames are instantaneous), voxel ``voxel_size`` m. Returns ``cfg``."""
    cfg.data.max_range = max_range
    cfg.data.min_range = 0.0
    cfg.data.deskew = False
    cfg.mapping.voxel_size = voxel_size
    return cfg


class KissRunner:
    """KISS-ICP behind the same ``step(frame) -> pose`` call (poses relative to frame 0)."""

    def __init__(self, voxel_size: float, max_range: float = 5.0) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        self.kiss = KissICP(indoor_settings(KISSConfig(), voxel_size, max_range))

    def step(self, frame) -> np.ndarray:
        self.kiss.register_frame(frame.points, np.zeros(len(frame.points)))
        return np.asarray(self.kiss.last_pose, dtype=np.float64).copy()


class VoxslamRunner:
    """A voxslam localizer stepped through a pipeline :class:`~voxslam.pipeline.Session`
    (localization + voxel-map integration, as ``voxslam run`` times it)."""

    def __init__(self, localizer, config: Config) -> None:
        self.session = Session(localizer, config)
        self.stages: dict[str, float] = {}
        self.flagged = 0
        self.branches: Counter = Counter()  # steps per Branch (resets, fallbacks, ...)
        self.finished = None  # the session's finish() result, once final_poses ran

    def step(self, frame) -> np.ndarray:
        res = self.session.step(frame)
        res.map_update = None  # do not keep every inserted cloud
        for k, v in res.timings.items():
            self.stages[k] = self.stages.get(k, 0.0) + v
        self.flagged += bool(res.flagged)
        self.branches[res.branch] += 1
        return res.pose

    def final_poses(self, poses: list[np.ndarray]) -> np.ndarray:
        """The trajectory after ``finish()`` (loop closure corrects past poses), else the
        per-step poses."""
        self.finished = self.session.finish()
        out = self.finished.poses
        return np.asarray(poses) if out is None else np.asarray(out)


def make_runner(name: str, config: Config):
    if name == "default":
        return VoxslamRunner(make_localizer(config), config)
    if name == "odometry":
        return VoxslamRunner(make_base_localizer(config), config)
    if name == "thesis":
        thesis = load_config("thesis")
        return VoxslamRunner(make_localizer(thesis), thesis)
    if name.startswith("kiss@"):
        return KissRunner(float(name.split("@", 1)[1]))
    if name in ABLATION:
        variant = config.with_overrides(ABLATION[name], source=name)
        return VoxslamRunner(make_base_localizer(variant), variant)
    raise SystemExit(f"unknown method {name!r}; known: {', '.join(METHODS + tuple(ABLATION))}")


def open_sequence(name: str, max_frames: int | None):
    if name == "7scenes":
        if not SEVEN_SCENES.is_dir():
            return None
        return voxslam.open_dataset(SEVEN_SCENES, limit=max_frames)
    return voxslam.default_dataset(progress=False, limit=max_frames)


def run_sequence(seq: str, methods: list[str], config: Config, max_frames: int | None) -> list[dict]:
    dataset = open_sequence(seq, max_frames)
    if dataset is None:
        print(f"{seq}: data not found, skipped")
        return []
    runners = {m: make_runner(m, config) for m in methods}
    poses = {m: [] for m in methods}
    wall = dict.fromkeys(methods, 0.0)
    cpu = dict.fromkeys(methods, 0.0)
    gt = []
    for frame in dataset:
        if seq == "sim+mask":
            frame = add_frame_noise(frame, config, config.seed)
        gt.append(frame.gt_pose)
        for m in methods:  # interleaved: the same frame to every method back to back
            w0, c0 = time.perf_counter(), time.process_time()
            pose = runners[m].step(frame)
            wall[m] += time.perf_counter() - w0
            cpu[m] += time.process_time() - c0
            poses[m].append(pose)
    gt = np.asarray(gt)
    ref = voxslam.Trajectory.from_poses(gt)
    rows = []
    for m in methods:
        runner = runners[m]
        est = np.asarray(poses[m])
        if isinstance(runner, VoxslamRunner):
            w0, c0 = time.perf_counter(), time.process_time()
            est = runner.final_poses(poses[m])  # counted: a final optimisation is part of the run
            wall[m] += time.perf_counter() - w0
            cpu[m] += time.process_time() - c0
        est = gt[0] @ est  # both start at the first ground-truth pose
        traj = voxslam.Trajectory.from_poses(est)
        n = len(est)
        rpe = metrics.rpe(traj, ref, delta=1)
        try:
            drift = metrics.kitti_drift(traj, ref, lengths=DRIFT_LENGTHS, step=1).trans_pct
        except voxslam.VoxslamError:
            drift = float("nan")
        row = {
            "sequence": seq, "method": m, "frames": n,
            "ate": metrics.ate(traj, ref, align="se3").rmse,
            "rpe_rmse": rpe.translation.rmse, "rpe_max": rpe.translation.max, "drift_pct": drift,
            "fps": n / wall[m], "cpu_ms": 1e3 * cpu[m] / n,
            "flagged": getattr(runner, "flagged", float("nan")),
        }
        if isinstance(runner, VoxslamRunner):
            row["stages_ms"] = {k: 1e3 * v / n for k, v in runner.stages.items()}
        rows.append(row)
    kiss = [r for r in rows if r["method"].startswith("kiss@")]
    if kiss:
        best = min(kiss, key=lambda r: r["ate"])  # KISS-ICP at its most accurate setting
        for r in rows:
            r["speed_vs_kiss"] = r["fps"] / best["fps"]
            r["cpu_vs_kiss"] = best["cpu_ms"] / r["cpu_ms"]
    return rows


def format_rows(rows: list[dict], stages: bool) -> str:
    head = (f"{'sequence':<9} {'method':<17} {'frames':>6} {'ATE m':>7} {'RPE1 rmse':>9} {'RPE1 max':>8} "
            f"{'drift %':>7} {'fps':>6} {'cpu ms':>7} {'x kiss':>6} {'x kiss cpu':>10} {'flagged':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['sequence']:<9} {r['method']:<17} {r['frames']:>6d} {r['ate']:>7.4f} {r['rpe_rmse']:>9.4f} "
                     f"{r['rpe_max']:>8.4f} {r['drift_pct']:>7.2f} {r['fps']:>6.1f} {r['cpu_ms']:>7.1f} "
                     f"{r.get('speed_vs_kiss', float('nan')):>6.2f} {r.get('cpu_vs_kiss', float('nan')):>10.2f} "
                     f"{r['flagged']:>7}")
        if stages and "stages_ms" in r:
            parts = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_ms"].items() if v > 0)
            lines.append(f"{'':<28}stages ms/frame: {parts}")
    return "\n".join(lines)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = yaml.safe_load(value)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", choices=SEQUENCES, help="run only this sequence (repeatable)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {', '.join(METHODS)}")
    ap.add_argument("--max-frames", type=int, default=None, help="at most this many frames per sequence")
    ap.add_argument("--config", default=None, help="config for default/odometry (default: Config())")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of that config, e.g. odometry.voxel_factor=0.8 (repeatable)")
    ap.add_argument("--stages", action="store_true", help="print the per-stage time breakdown")
    ap.add_argument("--ablation", action="store_true",
                    help="run the odometry and one variant per part switched off: " + ", ".join(ABLATION))
    args = ap.parse_args(argv)
    config = load_config(args.config)
    if args.set:
        config = config.with_overrides(parse_overrides(args.set), source="--set")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.ablation:
        methods = ["odometry", *ABLATION]
    rows = []
    for seq in args.only or SEQUENCES:
        seq_rows = run_sequence(seq, methods, config, args.max_frames)
        if seq_rows:
            print(format_rows(seq_rows, args.stages), flush=True)
            print()
        rows += seq_rows
    print(f"timing: wall-clock of step() only; cpu = process time (all threads); 'x kiss' = fps ratio and "
          f"'x kiss cpu' = CPU-time ratio against the most accurate KISS-ICP row of the same sequence")


if __name__ == "__main__":
    main()
