"""Baseline numbers of the thesis's localizer (issue 4): speed, keyframes, accuracy.

Runs :class:`voxslam.localization.ThesisLocalizer` with ``configs/thesis.yaml`` exactly
(no tuning) on

- ``sim``        the built-in simulated sequence, clean;
- ``sim+mask``   the same with the thesis's noise mask (u < 0.3 -> N(0, 0.01^2) per axis),
                 frame ``i`` seeded with ``[seed, i]`` like ``voxslam.pipeline.run``;
- ``7scenes``    ``../shared/data/7scenes`` (600 real Kinect frames), skipped if absent;

and prints, per sequence: frames/s of ``step()`` alone (data loading and noise excluded)
with the per-stage breakdown (ms per frame, averaged over all frames), the branch counts,
keyframes and map updates, the final position error after putting the first estimated
pose on the first ground-truth pose, and ATE RMSE (first-pose anchored and Umeyama SE(3)).

Usage (from the project root)::

    python benchmarks/thesis_localization.py                  # all three
    python benchmarks/thesis_localization.py --only 7scenes --max-frames 200
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np

import voxslam
from voxslam.validation import metrics
from voxslam.core.frame import Frame
from voxslam.localization import STAGES, ThesisLocalizer
from voxslam.noise import apply_noise
from voxslam.pipeline import Session

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"


def run_sequence(name: str, dataset, config, *, noise: bool, max_frames: int | None) -> dict:
    """Run the localizer over ``dataset``; returns the numbers of one table row."""
    loc = ThesisLocalizer(config)
    session = Session(loc, config)  # the pipeline's map owner: inserts each map update after step()
    stage_totals = dict.fromkeys(STAGES, 0.0)
    branches: Counter = Counter()
    est, gt, flagged = [], [], 0
    step_time = 0.0
    for i, frame in enumerate(dataset):
        if max_frames is not None and i >= max_frames:
            break
        if noise:
            rng = np.random.default_rng([config.seed, frame.index])
            frame = Frame(frame.index, frame.stamp, apply_noise(frame.points, config.noise, rng),
                          frame.colors, frame.gt_pose)
        t0 = time.perf_counter()
        res = session.step(frame)
        step_time += time.perf_counter() - t0
        for k, v in res.timings.items():
            stage_totals[k] = stage_totals.get(k, 0.0) + v
        branches[res.branch] += 1
        flagged += res.flagged
        est.append(res.pose)
        gt.append(frame.gt_pose)
    n = len(est)
    est, gt = np.array(est), np.array(gt)
    anchored = gt[0] @ est                       # first estimate (identity) onto gt[0]
    pos_err = np.linalg.norm(anchored[:, :3, 3] - gt[:, :3, 3], axis=1)
    row = {
        "sequence": name,
        "frames": n,
        "fps": n / step_time,
        "ms_per_frame": 1000 * step_time / n,
        "stages_ms": {k: 1000 * v / n for k, v in stage_totals.items()},
        "branches": dict(branches),
        "keyframes": len(loc.keyframes),
        "map_updates": len(loc.map_updates),
        "flagged": flagged,
        "final_error_m": float(pos_err[-1]),
        "max_error_m": float(pos_err.max()),
        "ate_anchored_m": float(np.sqrt(np.mean(pos_err**2))),
        "ate_se3_m": float(metrics.ate(est, gt, align="se3").rmse),
        "path_m": float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()),
        "map_occupied": len(session.map.occupied_centers()),
    }
    return row


def print_rows(rows: list[dict]) -> None:
    print("\nThesis localizer (configs/thesis.yaml), step() time only")
    head = f"{'sequence':<10} {'frames':>6} {'fps':>6} {'ms/fr':>7}  " + " ".join(f"{s:>12}" for s in STAGES)
    print(head)
    for r in rows:
        print(f"{r['sequence']:<10} {r['frames']:>6} {r['fps']:>6.1f} {r['ms_per_frame']:>7.1f}  "
              + " ".join(f"{r['stages_ms'][s]:>12.1f}" for s in STAGES))
    print("\n(stage columns: ms per frame averaged over all frames)\n")
    print(f"{'sequence':<10} {'path m':>7} {'kf':>4} {'upd':>4} {'flag':>4} {'final m':>8} {'max m':>7} "
          f"{'ATE1 m':>7} {'ATEse3':>7} {'occ':>7}  branches")
    for r in rows:
        b = ", ".join(f"{k} {v}" for k, v in sorted(r["branches"].items()))
        print(f"{r['sequence']:<10} {r['path_m']:>7.2f} {r['keyframes']:>4} {r['map_updates']:>4} {r['flagged']:>4} "
              f"{r['final_error_m']:>8.3f} {r['max_error_m']:>7.3f} {r['ate_anchored_m']:>7.3f} "
              f"{r['ate_se3_m']:>7.3f} {r['map_occupied']:>7}  {b}")
    print("\nfinal/max: position error after putting the first pose on ground truth; ATE1: its RMSE;"
          "\nATEse3: RMSE after Umeyama SE(3) alignment; kf: keyframes (incl. the first); upd: map"
          "\ninsertions (incl. the first frame); occ: occupied voxels at the end.")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("sim", "sim+mask", "7scenes"), action="append",
                        help="run only these sequences (repeatable)")
    parser.add_argument("--max-frames", type=int, default=None, help="stop each sequence after N frames")
    args = parser.parse_args(argv)
    config = voxslam.load_config("thesis")
    wanted = args.only or ["sim", "sim+mask", "7scenes"]
    rows = []
    for name in wanted:
        if name.startswith("sim"):
            dataset = voxslam.default_dataset()
        elif SEVEN_SCENES.is_dir():
            dataset = voxslam.open_dataset(SEVEN_SCENES)
        else:
            print(f"skipping 7scenes: ../shared/data/7scenes not found")
            continue
        rows.append(run_sequence(name, dataset, config, noise=name.endswith("+mask"), max_frames=args.max_frames))
        print_rows(rows[-1:])
    if len(rows) > 1:
        print_rows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
