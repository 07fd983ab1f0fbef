"""voxslam VoxelMap vs OctoMap (pyoctomap) on the same scans, in one process.

For each scan (a 640x480 frame rendered by the built-in simulator, and frame 0 of the real
7-Scenes sequence in ../shared/data/7scenes) and each resolution (0.05 m and 0.02 m), both
maps integrate the same endpoints from the same origin with the same max range and the
same sensor model (hit 0.7, miss 0.4, clamp 0.12..0.97, threshold 0.5). Insertion times are
interleaved repetitions on fresh maps (order alternating), reported as medians; the ratio
is OctoMap time / voxslam time. ``OcTree.insertPointCloud`` is timed with its defaults
(``lazy_eval=False``, ``discretize=False``: exact per-point rays, inner nodes updated),
and also with ``lazy_eval=True`` (inner nodes left stale) for reference.

Agreement compares occupied / free / unknown over every finest-level cell that either map
knows (OctoMap's pruned leaves expanded to finest cells).

Usage::

    python benchmarks/voxelmap_vs_octomap.py [--reps 5] [--max-range 5.0]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"


def simulated_scan(seed: int = 0, stamp: float = 20.0) -> tuple[np.ndarray, np.ndarray, str]:
    """One 640x480 frame of the built-in scene along the default camera path, with the
    simulator's Kinect noise model; world points (N, 3) and the camera origin."""
    from voxslam.data.simulator import DepthNoiseModel, apply_depth_noise, intrinsics_for
    from voxslam.data.simulator.path import hand_held_path
    from voxslam.data.simulator.render import Renderer
    from voxslam.data.simulator.scene import build_default_scene

    intr = intrinsics_for((640, 480))
    pose = hand_held_path(np.array([stamp]), np.random.default_rng(seed)).poses[0]
    view = Renderer(build_default_scene()).render(pose, intr)
    depth = apply_depth_noise(view.depth, view.cos_incidence, np.random.default_rng(seed),
                              DepthNoiseModel().for_focal_length(intr.fx))
    cam = intr.backproject(depth).reshape(-1, 3)
    cam = cam[np.isfinite(cam).all(axis=1)]
    pts = cam @ pose[:3, :3].T + pose[:3, 3]
    return pts, pose[:3, 3].copy(), f"simulated 640x480 (t={stamp:g}s)"


def sevenscenes_scan(index: int = 0) -> tuple[np.ndarray, np.ndarray, str] | None:
    """Frame ``index`` of ../shared/data/7scenes (world points, origin), or None if absent."""
    if not SEVEN_SCENES.is_dir():
        return None
    import voxslam

    frame = voxslam.open_dataset(SEVEN_SCENES)[index]
    pose = frame.gt_pose
    return frame.points @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3].copy(), f"7-Scenes frame {index} (real)"


def sevenscenes_sequence(n_frames: int, stride: int = 30) -> tuple[list, str] | None:
    """``n_frames`` frames of ../shared/data/7scenes, every ``stride``-th, as world scans."""
    if not SEVEN_SCENES.is_dir() or n_frames <= 0:
        return None
    import voxslam
    from voxslam.mapping import world_scans

    data = voxslam.open_dataset(SEVEN_SCENES, stride=stride, limit=n_frames)
    return world_scans(data), f"7-Scenes {len(data)} frames (real)"


def make_octree(pyoctomap, res: float):
    tree = pyoctomap.OcTree(res)
    tree.setProbHit(0.7)
    tree.setProbMiss(0.4)
    tree.setClampingThresMin(0.12)
    tree.setClampingThresMax(0.97)
    tree.setOccupancyThres(0.5)
    return tree


def run_case(pyoctomap, scans, res, max_range, reps):
    """Time and compare both maps integrating ``scans`` = [(points (N, 3), origin (3,)), ...]."""
    from voxslam.mapping.voxelmap import VoxelMap
    from voxslam.mapping.voxelmap.compare import classification_agreement, map_cells, octree_cells

    def ours():
        m = VoxelMap(res)
        t0 = time.perf_counter()
        for pts, origin in scans:
            m.insert(pts, origin, max_range=max_range)
        return time.perf_counter() - t0, m

    def octo(lazy):
        t = make_octree(pyoctomap, res)
        t0 = time.perf_counter()
        for pts, origin in scans:
            t.insertPointCloud(pts, origin, max_range, lazy_eval=lazy)
        return time.perf_counter() - t0, t

    runners = {"voxslam": ours, "octomap": lambda: octo(False), "octomap_lazy": lambda: octo(True)}
    for run in runners.values():  # warm-up (JIT cache load, allocator)
        run()
    times = {k: [] for k in runners}
    names = list(runners)
    for r in range(reps):
        for name in (names if r % 2 == 0 else names[::-1]):
            dt, _ = runners[name]()
            times[name].append(dt)
    _, vmap = ours()
    _, tree = octo(False)
    ok, so = octree_cells(tree)
    agreement = classification_agreement(*map_cells(vmap), ok, so)
    counts = vmap.counts()
    med = {k: statistics.median(v) for k, v in times.items()}
    return dict(
        t_ours=med["voxslam"], t_octo=med["octomap"], t_lazy=med["octomap_lazy"],
        ratio=med["octomap"] / med["voxslam"], ratio_lazy=med["octomap_lazy"] / med["voxslam"],
        occ=counts.occupied, free=counts.free, occ_o=int(np.count_nonzero(so == 1)), free_o=int(np.count_nonzero(so == 0)),
        mem=vmap.memory_bytes(), mem_used=vmap.memory_bytes(used=True), mem_o=int(tree.memoryUsage()),
        agreement=agreement,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions per implementation (median)")
    ap.add_argument("--max-range", type=float, default=5.0, help="ray cut (m) for both maps")
    ap.add_argument("--resolutions", type=float, nargs="+", default=[0.05, 0.02])
    ap.add_argument("--sequence", type=int, default=10,
                    help="also integrate this many 7-Scenes frames (every 30th) in a row (0 = skip)")
    args = ap.parse_args(argv)
    try:
        import pyoctomap
    except ImportError:
        print("pyoctomap is not installed (pip install pyoctomap); nothing to compare against")
        return 1
    pts, origin, name = simulated_scan()
    cases = [([(pts, origin)], name, args.reps)]
    real = sevenscenes_scan()
    if real is None:
        print(f"note: {SEVEN_SCENES} not found; real-frame rows skipped", file=sys.stderr)
    else:
        cases.append(([real[:2]], real[2], args.reps))
        seq = sevenscenes_sequence(args.sequence)
        if seq is not None:
            cases.append((seq[0], seq[1], min(args.reps, 3)))

    print(f"pyoctomap {pyoctomap.__version__}; max range {args.max_range} m; median of {args.reps} interleaved runs\n")
    header = (f"{'scans':<30} {'res':>5} {'points':>8} | {'voxslam s':>9} {'octomap s':>9} {'ratio':>6} "
              f"{'(lazy)':>6} | {'occ':>7} {'occ oct':>7} {'free':>8} {'free oct':>8} | {'MB':>5} {'used':>5} "
              f"{'oct':>5} | {'agree':>7} {'occ':>7} {'free':>7}")
    print(header)
    print("-" * len(header))
    worst_ratio, worst_agree = np.inf, 1.0
    for scans, name, reps in cases:
        n_points = sum(len(p) for p, _ in scans)
        for res in args.resolutions:
            r = run_case(pyoctomap, scans, res, args.max_range, reps)
            pc = r["agreement"].per_class()
            worst_ratio = min(worst_ratio, r["ratio"])
            worst_agree = min(worst_agree, r["agreement"].agreement)
            print(f"{name:<30} {res:>5.2f} {n_points:>8} | {r['t_ours']:>9.3f} {r['t_octo']:>9.3f} "
                  f"{r['ratio']:>5.1f}x {r['ratio_lazy']:>5.1f}x | {r['occ']:>7} {r['occ_o']:>7} {r['free']:>8} "
                  f"{r['free_o']:>8} | {r['mem'] / 1e6:>5.1f} {r['mem_used'] / 1e6:>5.1f} {r['mem_o'] / 1e6:>5.1f} | "
                  f"{100 * r['agreement'].agreement:>6.2f}% {100 * pc['occupied']:>6.2f}% {100 * pc['free']:>6.2f}%",
                  flush=True)
    print(f"\nworst speed ratio {worst_ratio:.1f}x (target >= 3x); worst agreement {100 * worst_agree:.2f}% "
          "(target >= 98%)")
    print("ratio = octomap / voxslam median wall time of insertPointCloud / insert over the scans; (lazy) = vs "
          "insertPointCloud(lazy_eval=True). MB = voxslam allocated / in use (memory_bytes(used=True)) / OctoMap "
          "memoryUsage(). agree = same state over all cells either map knows; occ / free = share of voxslam's "
          "occupied / free cells that OctoMap classifies the same.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
