"""How stable is a method's ATE? Perturbed runs side by side, per configuration (issue 13).

``tests/test_stability.py`` asserts the issue's three perturbations (two threads, 10 um of input
noise with one seed, the sequence started one frame later) within 10 % of the plain run. This
prints the wider picture on the same frames (the built-in sequence's doorway prefix by default):
each configuration plain, on two threads, jittered with several seeds and started 1..N frames
later, as the change of the ATE against its plain run. A result that holds at the tested
perturbation but not at its neighbours is luck, not stability. Also the ATE of the frames from
``--tail-from`` on (aligned on those frames alone), which tells whether a difference was made
early in the run or late.

Usage (from the project root)::

    python benchmarks/stability.py                                   # default and smooth_prior
    python benchmarks/stability.py --window 5 15 20                  # the local map's window
    python benchmarks/stability.py --variant "fine cell:odometry.voxel_factor=0.6" --starts 3
    python benchmarks/stability.py --csv stability.csv
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

import voxslam
from voxslam.core.config import Config
from voxslam.core.trajectory import Trajectory
from voxslam.sweeps.stability import PLAIN, Perturbation, perturbed_run
from voxslam.validation import metrics

from machine import cpu_model   # benchmarks/machine.py (the script's folder is on sys.path)
from overrides import parse_assignment

DEFAULT_VARIANTS = {"default": {}, "smooth_prior": {"odometry.weak_axes": "smooth_prior"}}


def parse_variant(text: str) -> tuple[str, dict]:
    """``"NAME:key=value,key=value"`` -> (NAME, overrides); values are read as YAML scalars."""
    name, _, assignments = text.partition(":")
    overrides = {}
    for item in filter(None, assignments.split(",")):
        try:
            key, value = parse_assignment(item)
        except ValueError:
            raise SystemExit(f"--variant {text!r}: expected NAME:key=value[,key=value...], got {item!r}") from None
        overrides[key] = value
    return name.strip(), overrides


def tail_ate(run, frames, tail_from: int) -> float:
    """ATE (m) of the run's frames from sequence position ``tail_from`` on, aligned on those alone."""
    skip = max(tail_from - run.perturbation.start, 0)
    gt = np.asarray([f.gt_pose for f in frames[run.perturbation.start + skip:]])
    return metrics.ate(Trajectory.from_poses(run.poses[skip:]), Trajectory.from_poses(gt), align="se3").rmse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="a dataset with ground truth (default: the built-in "
                        "sequence, seed 0)")
    parser.add_argument("--frames", type=int, default=330, help="frames from the start (default 330: past the doorway)")
    parser.add_argument("--starts", type=int, default=6, help="later starts tried: 1..N frames (default 6)")
    parser.add_argument("--jitter-seeds", type=int, nargs="+", default=[13, 14, 15], help="10 um jitter seeds")
    parser.add_argument("--window", type=int, nargs="+", default=[],
                        help="add the default with odometry.local_map_keyframes set to each of these")
    parser.add_argument("--variant", action="append", default=[], help="NAME:key=value[,key=value...] (repeatable)")
    parser.add_argument("--tail-from", type=int, default=180, help="also score the frames from here on alone")
    parser.add_argument("--csv", type=Path, default=None, help="also write the table here")
    args = parser.parse_args()
    if not 0 <= args.tail_from < args.frames - 2:
        parser.error(f"--tail-from {args.tail_from} must leave at least 3 of the {args.frames} frames")

    variants = dict(DEFAULT_VARIANTS) if not (args.window or args.variant) else {}
    variants.update({f"window {w}": {"odometry.local_map_keyframes": w} for w in args.window})
    variants.update(parse_variant(v) for v in args.variant)
    data = voxslam.default_dataset(progress=False) if args.data is None else voxslam.open_dataset(args.data)
    frames = [data[i] for i in range(min(args.frames, len(data)))]
    perturbations = [Perturbation("two_threads", threads=2)]
    perturbations += [Perturbation.jitter(s) for s in args.jitter_seeds]
    perturbations += [Perturbation.later_start(k) for k in range(1, args.starts + 1)]
    print(f"machine: {cpu_model()}; {data.name}, frames 0-{len(frames) - 1}; change of the ATE against the plain "
          f"run (%); 'from {args.tail_from}': ATE of the frames from {args.tail_from} on (mm)")
    header = ["variant", "plain ATE mm", f"from {args.tail_from} mm"] + [p.name for p in perturbations] + ["max |change|"]
    print(" | ".join(header))
    rows = []
    for name, overrides in variants.items():
        config = Config().with_overrides(overrides)
        plain = perturbed_run(frames, config, PLAIN)
        changes, tails = [], [tail_ate(plain, frames, args.tail_from)]
        for p in perturbations:
            run = perturbed_run(frames, config, p)
            changes.append(run.ate / plain.ate - 1.0)
            tails.append(tail_ate(run, frames, args.tail_from))
        row = [name, f"{1e3 * plain.ate:.2f}", f"{1e3 * min(tails):.2f}-{1e3 * max(tails):.2f}"]
        row += [f"{100 * c:+.1f}" for c in changes] + [f"{100 * max(abs(c) for c in changes):.1f}"]
        rows.append(row)
        print(" | ".join(row), flush=True)
    if args.csv is not None:
        tmp = args.csv.with_name(args.csv.name + ".part")
        with tmp.open("w", newline="") as handle:
            csv.writer(handle).writerows([header, *rows])
        tmp.replace(args.csv)
        print(f"table: {args.csv}")


if __name__ == "__main__":
    main()
