"""Does a sequence's ground truth agree with its own depth, and what do its jumps do to an ATE?

Runs :func:`voxslam.validation.ground_truth_audit.audit_ground_truth` (each consecutive
pair of frames registered by depth alone from the ground truth's relative pose), prints the
distribution of the corrections and the steps the depth contradicts, then three ATEs (SE(3)
aligned): the ground truth corrected at those steps
(:func:`~voxslam.validation.ground_truth_audit.corrected_ground_truth`) against the ground
truth as given (what the jumps would cost a method that does not make them, if the ground
truth stayed off after them), and the default method against each of the two.

With ``--revisits SPLIT`` it also audits the ground truth over long baselines
(:func:`~voxslam.validation.ground_truth_audit.audit_revisits`): every ``--revisit-stride``-th
frame from position SPLIT on against the frame before SPLIT (every third) it overlaps most,
what a localization of the second part in a map of the first part is compared with (issue 16's
7-Scenes cases: ``--revisits 300``).

With ``--pose-graph STEP`` it asks the depth for its own trajectory over every baseline at once
(:func:`~voxslam.validation.ground_truth_audit.depth_pose_graph`): every STEP-th frame a node,
every pair of nodes within 0.5 m and 30 deg an ICP edge, the robust pose graph optimised, from
the ground truth and again from the default method's estimate. It prints how far the edges are
from the ground truth and from the optimum, the optimum's ATE against the ground truth (SE(3),
and Sim(3) with its scale), how far the two starts' optima are apart, and the default's ATE
at the nodes against the ground truth and against the optimum (7-Scenes: ``--pose-graph 10``,
about 10 minutes on 2 cores).

With ``--rotation-gain DELTA`` it measures, per axis of the camera, how much of the ground
truth's rotation over DELTA frames the default method makes, and the depth alone
(:func:`~voxslam.validation.ground_truth_audit.rotation_gain` of
:func:`~voxslam.validation.ground_truth_audit.audit_baselines`' pairs): a gain other than 1 that
the two share is a disagreement between the depth and the ground truth, not the method's.

Usage (from the project root)::

    python benchmarks/ground_truth_audit.py                  # ../shared/data/7scenes
    python benchmarks/ground_truth_audit.py PATH --top 10    # any TUM RGB-D / 7-Scenes folder
    python benchmarks/ground_truth_audit.py --revisits 300   # also frames 300.. against 0-299
    python benchmarks/ground_truth_audit.py --pose-graph 10  # also the depth's own trajectory
    python benchmarks/ground_truth_audit.py --rotation-gain 10  # also the rotation over 10 frames, per axis
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import voxslam
from voxslam import pipeline
from voxslam.core.config import Config
from voxslam.validation import metrics
from voxslam.validation.ground_truth_audit import (audit_baselines, audit_ground_truth, audit_revisits,
                                                   corrected_ground_truth, depth_pose_graph, relative_rotations,
                                                   rotation_gain, suspect_steps)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from map_localization import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"


def ate(est: np.ndarray, gt: np.ndarray) -> float:
    """ATE RMSE (m, SE(3)-aligned) of (N, 4, 4) poses against (N, 4, 4) ground truth."""
    return metrics.ate(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), align="se3").rmse


def print_pose_graph(frames: list, step: int, est: np.ndarray) -> None:
    """The depth's own trajectory at every ``step``-th frame, from the ground truth and from ``est``."""
    nodes = frames[::step]
    t0 = time.perf_counter()
    graphs = {"ground truth": depth_pose_graph(nodes), "default's estimate": depth_pose_graph(nodes, initial=est[::step])}
    print(f"depth pose graph: every {step}th frame, {len(nodes)} nodes, in {time.perf_counter() - t0:.0f} s")
    for start, g in graphs.items():
        gt_res, opt_res = 1000 * np.percentile(g.residual_gt_m, [50, 90]), 1000 * np.percentile(g.residual_m, [50, 90])
        sim3 = metrics.ate(voxslam.Trajectory.from_poses(g.poses), voxslam.Trajectory.from_poses(g.ground_truth),
                           align="sim3")
        print(f"  from the {start}: {len(g.edges)} edges ({int(g.kept.sum())} kept); the ground truth is "
              f"{gt_res[0]:.1f} mm from them (median; 90th percentile {gt_res[1]:.1f}), the optimum "
              f"{opt_res[0]:.1f} mm ({opt_res[1]:.1f}); the optimum's ATE vs the ground truth "
              f"{ate(g.poses, g.ground_truth):.4f} m (Sim(3) {sim3.rmse:.4f} m at scale {sim3.scale:.4f})")
    first, second = graphs.values()
    gt = first.ground_truth
    print(f"  the two optima are {ate(second.poses, first.poses):.4f} m apart; the default at the nodes: "
          f"{ate(est[::step], gt):.4f} m vs the ground truth, {ate(est[::step], first.poses):.4f} m vs the optimum")


def print_revisits(frames: list, split: int, stride: int, top: int) -> None:
    """The revisit audit of frames ``split, split + stride, ..`` against every third frame before ``split``."""
    t0 = time.perf_counter()
    visits = audit_revisits(frames, range(split, len(frames), max(1, stride)), range(0, split, 3))
    tested = [v for v in visits if v.valid]
    print(f"revisits: {len(visits)} frames from {split} on against every third frame before {split}, {len(tested)} "
          f"tested (the others: too little overlap, too few points or no ICP fit), in {time.perf_counter() - t0:.0f} s")
    if tested:
        c = np.array([v.correction_m for v in tested])
        print(f"  the depth moves the ground truth between the visits by a median {100 * np.median(c):.1f} cm, "
              f"at most {100 * c.max():.1f} cm ({sum(c > 0.03)} of {len(c)} above 3 cm)")
    print("  frame <- earlier  correction [m]  [deg]  fitness GT -> depth")
    for v in sorted(tested, key=lambda v: v.correction_m, reverse=True)[:top]:
        print(f"  {v.next_frame:5d} <- {v.frame:<7d}  {v.correction_m:14.4f}  "
              f"{v.correction_deg:5.2f}  {v.fitness_gt:7.3f} -> {v.fitness_depth:.3f}")


def print_rotation_gain(frames: list, gt: np.ndarray, delta: int, est: np.ndarray, jumps: list[int]) -> None:
    """Per-axis rotation gain over ``delta`` frames of the default's estimate and of the depth
    alone (every third pair registered from the ground truth's relative pose) against the
    ground truth ``gt``, leaving out the pairs that span a jumped step (``jumps``)."""
    est_rot, first = relative_rotations(est, delta, skip=jumps)
    gt_rot, _ = relative_rotations(gt, delta, skip=jumps)
    kept = set(first.tolist())   # the pairs relative_rotations kept: none spans a jump
    t0 = time.perf_counter()
    pairs = [s for s in audit_baselines(frames, delta, stride=3)
             if s.valid and s.fitness_depth >= 0.5 and s.index in kept]
    fmt = lambda g: " / ".join(f"{v:.3f}" for v in g)  # noqa: E731
    print(f"rotation gain over {delta} frames against the ground truth (about the sensor's x / y / z: tilt / pan / "
          f"roll; 1 = the same rotation), pairs spanning {len(jumps)} jumped steps left out:")
    print(f"  default method   {fmt(rotation_gain(est_rot, gt_rot))}  (every pair: {len(first)})")
    if not pairs:
        print(f"  depth alone      no pair registered with a fitness of 0.5 or more over {delta} frames")
        return
    at = np.searchsorted(first, [s.index for s in pairs])
    depth_rot = np.asarray([s.depth_relative[:3, :3] for s in pairs])
    print(f"  depth alone      {fmt(rotation_gain(depth_rot, gt_rot[at]))}  ({len(pairs)} pairs, every third, ICP from "
          f"the ground truth's relative pose, in {time.perf_counter() - t0:.0f} s)")
    print(f"  default method   {fmt(rotation_gain(est_rot[at], gt_rot[at]))}  (the depth's {len(pairs)} pairs)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default=str(SEVEN_SCENES), help="TUM RGB-D or 7-Scenes folder")
    parser.add_argument("--top", type=int, default=5, help="print this many largest corrections")
    parser.add_argument("--revisits", type=int, default=None, metavar="SPLIT",
                        help="also audit frames from position SPLIT on against the earlier frames they see again")
    parser.add_argument("--revisit-stride", type=int, default=10, help="every this-many-th frame after SPLIT")
    parser.add_argument("--rotation-gain", type=int, default=None, metavar="DELTA",
                        help="also measure how much of the ground truth's rotation over DELTA frames the default "
                             "method and the depth alone make, per axis")
    parser.add_argument("--pose-graph", type=int, default=None, metavar="STEP",
                        help="also optimise the depth's own trajectory over every STEP-th frame (a pose graph)")
    args = parser.parse_args()
    if not Path(args.folder).exists():
        raise SystemExit(f"{args.folder} is absent: give a TUM RGB-D or 7-Scenes folder")
    print(f"machine: {cpu_model()}, 1 run")
    frames = list(voxslam.open_dataset(args.folder))
    if args.pose_graph is not None and not 1 <= args.pose_graph <= len(frames) // 2:
        raise SystemExit(f"--pose-graph {args.pose_graph}: give a step between 1 and {len(frames) // 2}")
    if args.rotation_gain is not None and not 1 <= args.rotation_gain < len(frames) // 2:
        raise SystemExit(f"--rotation-gain {args.rotation_gain}: give a baseline between 1 and {len(frames) // 2 - 1}")
    if args.revisits is not None and not 0 < args.revisits < len(frames):
        raise SystemExit(f"--revisits {args.revisits}: give a position between 1 and {len(frames) - 1}")
    t0 = time.perf_counter()
    steps = audit_ground_truth(frames)
    corrections = np.array([s.correction_m for s in steps])
    print(f"{Path(args.folder).name}: {len(frames)} frames, audited in {time.perf_counter() - t0:.0f} s; the depth "
          f"corrects the ground truth's frame-to-frame motion by a median {1000 * np.nanmedian(corrections):.1f} mm "
          f"(95th percentile {1000 * np.nanpercentile(corrections, 95):.1f} mm)")
    print("step          GT step [m]  correction [m]  [deg]  fitness GT -> depth  RMSE GT -> depth [m]")
    for k in np.argsort(np.nan_to_num(corrections, nan=-1.0))[::-1][:args.top]:
        s = steps[k]
        print(f"{s.frame:5d}->{s.next_frame:<5d}  {s.gt_step_m:11.4f}  {s.correction_m:14.4f}  "
              f"{s.correction_deg:5.2f}  {s.fitness_gt:7.3f} -> {s.fitness_depth:.3f}  "
              f"{s.rmse_gt_m:9.4f} -> {s.rmse_depth_m:.4f}")
    invalid = [s for s in steps if not s.valid]
    if invalid:
        print(f"{len(invalid)} steps not tested (a cloud empty or too small after the crop, or no overlap): "
              f"{', '.join(f'{s.frame}->{s.next_frame}' for s in invalid[:10])}")
    suspects = suspect_steps(steps)
    print(f"steps the depth contradicts (> 2 cm or 1 deg, fitness +0.02): "
          f"{', '.join(f'{s.frame}->{s.next_frame}' for s in suspects) or 'none'}")
    gt = np.asarray([f.gt_pose for f in frames])
    corrected = corrected_ground_truth(gt, suspects)
    est = pipeline.run(frames, Config(), progress=False, with_reference=False).trajectory.poses
    if args.revisits is not None:
        print_revisits(frames, args.revisits, args.revisit_stride, args.top)
    print(f"ATE [m]: corrected ground truth vs as given {ate(corrected, gt):.4f}; default method (loop closure on) "
          f"vs as given {ate(est, gt):.4f}, vs corrected {ate(est, corrected):.4f}")
    if args.rotation_gain is not None:
        print_rotation_gain(frames, gt, args.rotation_gain, est, [s.index for s in suspects])
    if args.pose_graph is not None:
        print_pose_graph(frames, args.pose_graph, est)


if __name__ == "__main__":
    main()
