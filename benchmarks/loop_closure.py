"""Loop closure before/after (issue 7): accuracy, map quality, loops, false loops and cost.

For each sequence, two runs of ``voxslam.pipeline.run`` in this process, interleaved
(the order alternates between sequences so neither side always runs on a warmer cache):

- **odometry alone**: the config with ``loop_closure.enabled = false``;
- **with loops**: the config as given (loop closure on).

Sequences: ``sim`` (the built-in simulated sequence, clean), ``sim+noise`` (the same with
the configured noise, ``pipeline.run(..., noise=True)``) and ``7scenes``
(``../shared/data/7scenes``, skipped when absent).

Printed per sequence: ATE RMSE (Umeyama SE(3)) and F-score@0.05 m of the map of the
odometry-alone run, of the loop run before its loops (``poses_before_loops`` /
``map_before_loops``: the same odometry, which the wrapper does not change; the check
"before-loops == odometry run" shows whether the odometry itself is deterministic, Open3D's
parallel reductions can make long drifting runs diverge) and after them,
Chamfer accuracy, loops accepted / rejected, false loops (accepted loops more than 10 cm
or 5 deg off the ground-truth relative pose), frames/s of both runs (wall time of the
localization + mapping loop, loading excluded) and their ratio, the process CPU time of
both timed loops and its ratio (less sensitive than wall time to other jobs on a shared
machine), and the loop-closure share of the loop run's wall and CPU time (the wrapper's own
accounting, within one run).

Usage (from the project root)::

    python benchmarks/loop_closure.py                       # default config, all sequences
    python benchmarks/loop_closure.py --config thesis      # the thesis odometry, with/without loops
    python benchmarks/loop_closure.py --only 7scenes --max-frames 300
    python benchmarks/loop_closure.py --odometry standin --only sim sim+noise   # loop closure alone
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import voxslam
from voxslam import pipeline
from voxslam.core.config import load_config
from voxslam.loops import DriftingGroundTruth, LoopClosingLocalizer
from voxslam.pipeline import make_localizer
from voxslam.validation.loop_audit import false_loops, loop_error

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"


class CpuMeter:
    """Wraps a localizer and adds up the process CPU time of its ``step`` and ``finish``
    calls: the timed loop of the pipeline, without data loading or the reference map."""

    def __init__(self, localizer):
        self.inner, self.cpu = localizer, 0.0

    @property
    def corrects_poses(self) -> bool:
        return self.inner.corrects_poses

    def attach_map(self, voxel_map) -> None:
        self.inner.attach_map(voxel_map)

    def step(self, frame):
        c0 = time.process_time()
        out = self.inner.step(frame)
        self.cpu += time.process_time() - c0
        return out

    def finish(self):
        c0 = time.process_time()
        out = self.inner.finish()
        self.cpu += time.process_time() - c0
        return out


#: The stand-in odometry of ``--odometry standin`` (ground truth with a smooth, known drift:
#: 0.5 deg/m heading bias about the scene 2 m ahead, 0.5 % scale error, seeded per-step noise).
STANDIN = dict(yaw_deg_per_m=0.5, scale_error=0.005, noise_deg=0.02, noise_m=0.001, up=(0.0, 0.0, 1.0),
               pivot_depth=2.0, map_every=5, voxel_size=0.05, seed=0)


def _localizer(config, odometry: str):
    if odometry == "config":
        return make_localizer(config)
    base = DriftingGroundTruth(**STANDIN)
    return LoopClosingLocalizer(base, config) if config.loop_closure.enabled else base


def _timed_run(dataset, config, noise: bool, max_frames: int | None, odometry: str = "config"):
    meter = CpuMeter(_localizer(config, odometry))
    result = pipeline.run(dataset, config, noise=noise, max_frames=max_frames, progress=False, localizer=meter)
    return result, meter.cpu


def compare(name: str, dataset, config, *, noise: bool, max_frames: int | None, loops_first: bool,
            odometry: str = "config") -> dict:
    """Odometry alone vs with loop closure on one sequence; returns one table column."""
    off_cfg = config.with_overrides({"loop_closure.enabled": False})
    on_cfg = config.with_overrides({"loop_closure.enabled": True})
    runs = {}
    for which in (("on", "off") if loops_first else ("off", "on")):
        runs[which] = _timed_run(dataset, on_cfg if which == "on" else off_cfg, noise, max_frames, odometry)
    (off, cpu_off), (on, cpu_on) = runs["off"], runs["on"]
    m_off, m_on = off.metrics(), on.metrics()
    report = on.loops
    same = np.allclose(np.array(report.poses_before_loops), off.trajectory.poses, atol=1e-6)
    gt = on.ground_truth.poses
    bad = false_loops(report.loops, gt)
    errors = [loop_error(r.transformation, gt[r.pos_i], gt[r.pos_j]) for r in report.accepted_loops()]
    return {
        "sequence": name,
        "frames": on.frames,
        "ate_off": m_off["ate_rmse_m"], "ate_before": m_on["ate_rmse_before_loops_m"], "ate_on": m_on["ate_rmse_m"],
        "f05_before": m_on.get("fscore_before_loops", {}).get("0.05", {}).get("fscore", float("nan")),
        "f05_off": m_off["fscore"]["0.05"]["fscore"], "f05_on": m_on["fscore"]["0.05"]["fscore"],
        "acc_off": m_off["chamfer_est_to_ref_m"], "acc_on": m_on["chamfer_est_to_ref_m"],
        "accepted": report.accepted, "rejected": report.rejected,
        "gated": report.candidates_gated, "false": len(bad),
        "max_loop_err_m": max((e[0] for e in errors), default=float("nan")),
        "max_loop_err_deg": max((e[1] for e in errors), default=float("nan")),
        "fps_off": off.fps, "fps_on": on.fps, "fps_ratio": on.fps / off.fps,
        "cpu_off_s": cpu_off, "cpu_on_s": cpu_on, "cpu_ratio": cpu_off / cpu_on,
        "cpu_fps_off": off.frames / cpu_off, "cpu_fps_on": on.frames / cpu_on,
        "loop_share": report.time_s / on.wall_time_s,
        "loop_cpu_share": report.cpu_s / cpu_on,
        "nodes": len(report.nodes),
        "before_equals_odometry": bool(same),
        "stage_ms": {k: 1000 * v / on.frames for k, v in on.stage_times().items() if k.startswith("loop")},
        "loops": [{"frame_i": r.frame_i, "frame_j": r.frame_j, "status": str(r.status), "method": r.method,
                   "fitness": r.fitness, "overlap": r.overlap, "rmse_m": r.rmse_m, "reason": r.reason,
                   "gt_error": (loop_error(r.transformation, gt[r.pos_i], gt[r.pos_j])
                                if r.transformation is not None else None)} for r in report.loops],
    }


ROWS = [
    ("frames", "frames", "{:.0f}"),
    ("ATE RMSE, odometry-alone run [m]", "ate_off", "{:.4f}"),
    ("ATE RMSE, before loops (same run) [m]", "ate_before", "{:.4f}"),
    ("ATE RMSE, with loops [m]", "ate_on", "{:.4f}"),
    ("ATE change vs before [%]", None, None),
    ("F-score@0.05, odometry-alone run", "f05_off", "{:.3f}"),
    ("F-score@0.05, before loops (same run)", "f05_before", "{:.3f}"),
    ("F-score@0.05, with loops", "f05_on", "{:.3f}"),
    ("Chamfer accuracy odometry [m]", "acc_off", "{:.4f}"),
    ("Chamfer accuracy + loops [m]", "acc_on", "{:.4f}"),
    ("graph keyframes", "nodes", "{:.0f}"),
    ("loops accepted", "accepted", "{:.0f}"),
    ("loops rejected", "rejected", "{:.0f}"),
    ("candidates gated", "gated", "{:.0f}"),
    ("false loops (>10 cm / 5 deg)", "false", "{:.0f}"),
    ("worst accepted loop [m]", "max_loop_err_m", "{:.3f}"),
    ("worst accepted loop [deg]", "max_loop_err_deg", "{:.2f}"),
    ("frames/s odometry", "fps_off", "{:.1f}"),
    ("frames/s + loops", "fps_on", "{:.1f}"),
    ("fps ratio (+loops / odometry)", "fps_ratio", "{:.3f}"),
    ("CPU s odometry (timed loop)", "cpu_off_s", "{:.1f}"),
    ("CPU s + loops (timed loop)", "cpu_on_s", "{:.1f}"),
    ("frames per CPU-second odometry", "cpu_fps_off", "{:.1f}"),
    ("frames per CPU-second + loops", "cpu_fps_on", "{:.1f}"),
    ("CPU speed ratio (odometry / +loops)", "cpu_ratio", "{:.3f}"),
    ("loop-closure share of wall time", "loop_share", "{:.3f}"),
    ("loop-closure share of CPU time", "loop_cpu_share", "{:.3f}"),
    ("before-loops == odometry run", "before_equals_odometry", "{}"),
]


def table(columns: list[dict]) -> str:
    head = ["", *[c["sequence"] for c in columns]]
    lines = []
    for label, key, fmt in ROWS:
        if key is None:
            cells = [f"{100 * (c['ate_on'] / c['ate_before'] - 1):+.1f}" for c in columns]
        else:
            cells = [fmt.format(c[key]) for c in columns]
        lines.append([label, *cells])
    widths = [max(len(str(r[i])) for r in [head, *lines]) for i in range(len(head))]

    def fmt_row(r):
        return "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w) for i, (x, w) in enumerate(zip(r, widths)))

    return "\n".join([fmt_row(head), *map(fmt_row, lines)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="config name or YAML (default: Config())")
    ap.add_argument("--only", nargs="*", choices=("sim", "sim+noise", "7scenes"), default=None)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="also write the columns as JSON")
    ap.add_argument("--odometry", choices=("config", "standin"), default="config",
                    help="'config': the configured localizer; 'standin': ground truth with a known smooth drift "
                         "(voxslam.loops.DriftingGroundTruth, see STANDIN), to measure loop closure alone")
    args = ap.parse_args(argv)
    config = load_config(args.config)
    wanted = args.only or ["sim", "sim+noise", "7scenes"]
    columns = []
    for k, name in enumerate(wanted):
        if name == "7scenes":
            if not SEVEN_SCENES.exists():
                print("7scenes: ../shared/data/7scenes not available, skipped")
                continue
            dataset, noise = voxslam.open_dataset(SEVEN_SCENES), False
        else:
            dataset, noise = voxslam.default_dataset(), name == "sim+noise"
        col = compare(name, dataset, config, noise=noise, max_frames=args.max_frames, loops_first=bool(k % 2),
                      odometry=args.odometry)
        columns.append(col)
        print(f"{name}: done ({col['frames']} frames)", flush=True)
    print(table(columns))
    for c in columns:
        print(c["sequence"], "loop stages ms/frame:", {k: round(v, 2) for k, v in c["stage_ms"].items()})
    if args.json:
        args.json.write_text(json.dumps(columns, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
