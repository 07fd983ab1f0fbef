"""Does a sequence's ground truth agree with its own depth? (what bounds the 7-Scenes ATE)

Runs :func:`voxslam.validation.ground_truth_audit.audit_ground_truth` (each consecutive
pair of frames registered by depth alone from the ground truth's relative pose), prints the
distribution of the corrections and the steps the depth contradicts, then the default
method's ATE over the whole sequence and on each side of the worst step: an error of the
ground truth at one step adds to the ATE of a method that does not make it.

Usage (from the project root)::

    python benchmarks/ground_truth_audit.py                  # ../shared/data/7scenes
    python benchmarks/ground_truth_audit.py PATH --top 10    # any TUM RGB-D / 7-Scenes folder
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
from voxslam.validation.ground_truth_audit import audit_ground_truth, suspect_steps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from map_localization import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"


def ate(est: np.ndarray, gt: np.ndarray) -> float:
    """ATE RMSE (m, SE(3)-aligned) of (N, 4, 4) poses against (N, 4, 4) ground truth."""
    return metrics.ate(voxslam.Trajectory.from_poses(est), voxslam.Trajectory.from_poses(gt), align="se3").rmse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default=str(SEVEN_SCENES), help="TUM RGB-D or 7-Scenes folder")
    parser.add_argument("--top", type=int, default=5, help="print this many largest corrections")
    args = parser.parse_args()
    if not Path(args.folder).exists():
        raise SystemExit(f"{args.folder} is absent: give a TUM RGB-D or 7-Scenes folder")
    print(f"machine: {cpu_model()}, 1 run")
    frames = list(voxslam.open_dataset(args.folder))
    t0 = time.perf_counter()
    steps = audit_ground_truth(frames)
    corrections = np.array([s.correction_m for s in steps])
    print(f"{Path(args.folder).name}: {len(frames)} frames, audited in {time.perf_counter() - t0:.0f} s; the depth "
          f"corrects the ground truth's frame-to-frame motion by a median {1000 * np.median(corrections):.1f} mm "
          f"(95th percentile {1000 * np.percentile(corrections, 95):.1f} mm)")
    print("step          GT step [m]  correction [m]  [deg]  fitness GT -> depth  RMSE GT -> depth [m]")
    for k in np.argsort(corrections)[::-1][:args.top]:
        s = steps[k]
        print(f"{s.frame:5d}->{frames[s.index + 1].index:<5d}  {s.gt_step_m:11.4f}  {s.correction_m:14.4f}  "
              f"{s.correction_deg:5.2f}  {s.fitness_gt:7.3f} -> {s.fitness_depth:.3f}  "
              f"{s.rmse_gt_m:9.4f} -> {s.rmse_depth_m:.4f}")
    suspects = suspect_steps(steps)
    print(f"steps the depth contradicts (correction > 2 cm and fitness +0.02): "
          f"{', '.join(f'{s.frame}->{frames[s.index + 1].index}' for s in suspects) or 'none'}")
    gt = np.asarray([f.gt_pose for f in frames])
    est = pipeline.run(frames, Config(), progress=False, with_reference=False).trajectory.poses
    line = f"default method (loop closure on): ATE {ate(est, gt):.4f} m"
    if suspects:
        split = suspects[0].index + 1
        line += (f"; split at {suspects[0].frame}->{frames[split].index}: {ate(est[:split], gt[:split]):.4f} m before, "
                 f"{ate(est[split:], gt[split:]):.4f} m after")
    print(line)


if __name__ == "__main__":
    main()
