"""What the default odometry's registration errs against a perfect map, frame by frame (issue 13).

Runs :func:`voxslam.validation.registration_audit.oracle_map_errors` (the default odometry with
its keyframes entering the local map at their ground truth) on the first ``--frames`` frames of
a sequence, plain, with the image residual's reference at its true pose or discounted by
its uncertainty, and with a lighter soft motion prior (``--prior-weight``, alone and with the
reference at truth), and prints each variant's RMSE over the run and per block of ``--block``
frames (mm), next to the ATE of the ordinary odometry (the map at its estimates) on the same
frames. Where the oracle's error is small and the run's large, the local map's drift is to
blame; where both are large, the registration itself.

Usage (from the project root)::

    python benchmarks/registration_audit.py                      # built-in sequence, frames 0-329
    python benchmarks/registration_audit.py --frames 901 --block 100
    python benchmarks/registration_audit.py ../shared/data/7scenes --frames 600
"""

from __future__ import annotations

import argparse

import numba
import numpy as np
import open3d

import voxslam
from voxslam.core.config import Config
from voxslam.sweeps.stability import Perturbation, perturbed_run
from voxslam.validation.registration_audit import oracle_map_errors

from machine import cpu_model   # benchmarks/machine.py (the script's folder is on sys.path)

VARIANTS = {
    "oracle map": {},
    "oracle map, reference at truth": {"reference_at_truth": True},
    "oracle map, discounted reference": {"discount_reference": True},
}


def variants(prior_weight: float) -> dict[str, dict]:
    """:data:`VARIANTS` plus the soft prior at ``prior_weight``, alone and with the reference at truth."""
    return {**VARIANTS, f"oracle map, prior weight {prior_weight:g}": {"prior_weight": prior_weight},
            f"oracle map, prior weight {prior_weight:g}, reference at truth": {"prior_weight": prior_weight,
                                                                               "reference_at_truth": True}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=None, help="a dataset with ground truth (default: the built-in "
                                                              "sequence)")
    parser.add_argument("--frames", type=int, default=330, help="frames from the start (default 330)")
    parser.add_argument("--block", type=int, default=30, help="frames per block of the table (default 30)")
    parser.add_argument("--threads", type=int, default=1, help="numba / Open3D threads (default 1)")
    parser.add_argument("--prior-weight", type=float, default=1e-3,
                        help="the lighter soft motion prior of the last two rows (default 1e-3; the method's: 0.01)")
    args = parser.parse_args()
    numba.set_num_threads(args.threads)
    open3d.utility.set_max_threads(args.threads)
    data = voxslam.default_dataset(progress=False) if args.data is None else voxslam.open_dataset(args.data)
    frames = list(data[:args.frames])
    if any(f.gt_pose is None for f in frames):
        raise SystemExit(f"{data.name}: every frame needs ground truth")
    config = Config()
    print(f"machine: {cpu_model()}; {data.name}, frames 0-{len(frames) - 1}; translation error per frame (mm), "
          f"RMSE over the run and per block of {args.block}")
    ordinary = perturbed_run(frames, config.with_overrides({"loop_closure.enabled": False}),
                             Perturbation("plain", threads=args.threads))
    print(f"the default odometry (its map at its estimates, no loop closure): ATE {1000 * ordinary.ate:.2f} "
          f"(SE(3)-aligned RMSE, mm; the oracle rows below are unaligned: the run's first frame is the truth's)")
    starts = range(0, len(frames), args.block)
    print(" | ".join(["variant", "RMSE"] + [f"{a}-{min(a + args.block, len(frames)) - 1}" for a in starts]))
    for name, switches in variants(args.prior_weight).items():
        err = 1000 * oracle_map_errors(frames, config, **switches)
        blocks = [np.sqrt(np.mean(err[a:a + args.block] ** 2)) for a in starts]
        print(" | ".join([name, f"{np.sqrt(np.mean(err ** 2)):.2f}"] + [f"{b:.1f}" for b in blocks]), flush=True)


if __name__ == "__main__":
    main()
