"""How much does the default method's ATE depend on its settings? One setting changed at a time.

On one sequence (``../shared/data/7scenes`` by default, or any dataset path given), the
default configuration and a list of one-key variations of it (:data:`VARIATIONS`: the map
and odometry cells, the local map's window, the sensor range, keyframe selection, the
registration's weighting and kernel, loop closure), each run once on the same in-memory
frames, in one process: ATE RMSE, loops accepted, keyframes, and the method's frames/s (loading excluded; a shared machine's
rates vary by 10-20 %, read them side by side). A target that no single setting comes near
is not a matter of tuning.

Usage (from the project root)::

    python benchmarks/sensitivity.py                     # 7-Scenes
    python benchmarks/sensitivity.py data/sim_default    # another sequence
    python benchmarks/sensitivity.py --only loop         # variations whose name contains "loop"
"""

from __future__ import annotations

import argparse
from pathlib import Path

import voxslam
from voxslam import pipeline
from voxslam.core.config import Config
from voxslam.validation import metrics

from machine import cpu_model   # benchmarks/machine.py (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"

#: (name, dotted-key overrides of the default configuration)
VARIATIONS = [
    ("default", {}),
    ("loop closure off", {"loop_closure.enabled": False}),
    ("map voxel 0.04 m", {"map.voxel_size": 0.04}),
    ("map voxel 0.06 m", {"map.voxel_size": 0.06}),
    ("odometry cell x0.6", {"odometry.voxel_factor": 0.6}),
    ("odometry cell x0.8", {"odometry.voxel_factor": 0.8}),
    ("local map 15 keyframes", {"odometry.local_map_keyframes": 15}),
    ("local map 20 keyframes", {"odometry.local_map_keyframes": 20}),
    ("max range 4 m", {"sensor.max_range": 4.0}),
    ("max range 3 m", {"sensor.max_range": 3.0}),
    ("keyframe distance 0.05 m", {"keyframe.min_distance": 0.05}),
    ("keyframe distance 0.2 m", {"keyframe.min_distance": 0.2}),
    ("novelty 0.02", {"keyframe.novelty_threshold": 0.02}),
    ("novelty 0.1", {"keyframe.novelty_threshold": 0.1}),
    ("kernel cauchy", {"odometry.robust_kernel": "cauchy"}),
    ("isotropic variance", {"odometry.anisotropic_variance": False}),
    ("no depth weighting", {"odometry.depth_weighting": False}),
    ("no map variance", {"odometry.map_variance": False}),
    ("loop nodes every 0.1 m", {"loop_closure.node_distance": 0.1}),
    ("loop nodes every 0.3 m", {"loop_closure.node_distance": 0.3}),
    ("loop search 1.5 m", {"loop_closure.search_radius": 1.5}),
    ("loop min overlap 0.3", {"loop_closure.min_overlap": 0.3}),
    ("loop min fitness 0.5", {"loop_closure.min_fitness": 0.5}),
    ("loop min node gap 5", {"loop_closure.min_node_gap": 5}),
    ("loop drift 0.02 / m", {"loop_closure.drift_per_m": 0.02}),
    ("optimize at the end", {"loop_closure.optimize": "end"}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=str(SEVEN_SCENES), help="a dataset (default: 7-Scenes)")
    parser.add_argument("--only", default="", help="run the variations whose name contains this (and the default)")
    args = parser.parse_args()
    if not Path(args.data).exists():
        raise SystemExit(f"{args.data}: no such dataset (7-Scenes lives in ../shared/data/7scenes)")
    data = voxslam.open_dataset(args.data)
    frames = [data[i] for i in range(len(data))]
    print(f"machine: {cpu_model()}; {data.name}, {len(frames)} frames")
    print(f"{'variation':28s} {'ATE [m]':>8s} {'vs default':>10s} {'loops':>6s} {'keyframes':>9s} {'frames/s':>9s}")
    base = None
    for name, overrides in VARIATIONS:
        if args.only and name != "default" and args.only not in name:
            continue
        config = Config().with_overrides(overrides) if overrides else Config()
        result = pipeline.run(frames, config, progress=False, with_reference=False, read_ahead=0)
        ate = metrics.ate(result.estimate_at_ground_truth().poses, result.ground_truth.poses).rmse
        base = ate if base is None else base
        loops = result.loops.accepted if result.loops is not None else 0
        rate = result.frames / result.timings["method"]
        print(f"{name:28s} {ate:8.4f} {100 * (ate / base - 1):+9.1f}% {loops:6d} {len(result.keyframes):9d} "
              f"{rate:9.1f}", flush=True)


if __name__ == "__main__":
    main()
