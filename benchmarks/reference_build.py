"""Reference-map build (issue 17): old sequential insertion vs the two-step path.

On the same in-memory frames (7-Scenes from ../shared/data/7scenes when present, else the
built-in sequence), builds the map from ground-truth poses with

- ``old sequential``: ``VoxelMap.insert`` per frame (``insert_scan``, as ``build_map``),
- ``two-step sequential``: ``VoxelMap.scan_cells`` + ``apply_cells`` on the caller's thread,
- ``builder, T threads``: ``ReferenceBuilder(background=True, threads=T)``,

and prints ms/frame (wall and process CPU, median over ``--repeat``), ratios to the old
path, and whether each map is bit-identical to the old one (block keys and order, log-odds
bits, flags). The machine may be shared: compare ratios, not absolute times.

    python benchmarks/reference_build.py --frames 20 --repeat 3
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import voxslam
from voxslam.core.config import Config
from voxslam.core.se3 import transform_points
from voxslam.mapping.known_poses import integrate_frame
from voxslam.mapping.voxelmap import VoxelMap
from voxslam.mapping.voxelmap.map import ScanScratch
from voxslam.validation.reference import ReferenceBuilder

SEVEN_SCENES = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes"


def _frames(n: int):
    if SEVEN_SCENES.exists():
        data = voxslam.open_dataset(SEVEN_SCENES)
        name = "7-Scenes"
    else:
        data = voxslam.default_dataset()
        name = "built-in sequence"
    step = max(1, len(data) // n)
    frames = [data[i] for i in range(0, len(data), step)][:n]
    return name, [f for f in frames if f.gt_pose is not None]


def _old(frames, cfg):
    vmap = VoxelMap.from_config(cfg.map, cfg.sensor.max_range)
    for f in frames:
        integrate_frame(vmap, f, f.gt_pose)
    return vmap


def _two_step(frames, cfg):
    vmap = VoxelMap.from_config(cfg.map, cfg.sensor.max_range)
    scratch = ScanScratch()
    for f in frames:
        cells = vmap.scan_cells(transform_points(f.gt_pose, f.points), f.gt_pose[:3, 3], scratch=scratch)
        vmap.apply_cells(cells)
    return vmap


def _builder(threads):
    def run(frames, cfg):
        builder = ReferenceBuilder(cfg, background=True, threads=threads)
        for f in frames:
            builder.add(f)
        builder.close()
        return builder.map
    return run


def _identical(a: VoxelMap, b: VoxelMap) -> bool:
    s, t = a._store, b._store
    nb = s.n_blocks
    return (nb == t.n_blocks and np.array_equal(s.bkeys[:nb], t.bkeys[:nb])
            and np.array_equal(s.values[: nb * 512].view(np.uint32), t.values[: nb * 512].view(np.uint32))
            and np.array_equal(s.flags[: nb * 512], t.flags[: nb * 512]))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames (spread over the sequence)")
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (median reported)")
    args = parser.parse_args(argv)
    cfg = Config()
    name, frames = _frames(args.frames)
    n = len(frames)
    print(f"{name}: {n} frames, {np.mean([len(f.points) for f in frames]):.0f} points/frame, "
          f"voxel {cfg.map.voxel_size} m, max_range {cfg.sensor.max_range} m, repeat {args.repeat}")
    methods = [("old sequential (insert)", _old), ("two-step sequential", _two_step),
               ("builder, 1 thread", _builder(1)), ("builder, 2 threads", _builder(2))]
    _two_step(frames[:1], cfg)  # compile
    _old(frames[:1], cfg)
    rows, reference = [], None
    for label, fn in methods:
        walls, cpus, same = [], [], True
        for _ in range(args.repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            vmap = fn(frames, cfg)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
            if reference is None:
                reference = vmap
            same = same and _identical(reference, vmap)
        rows.append((label, 1000 * statistics.median(walls) / n, 1000 * statistics.median(cpus) / n, same))
    w_old, c_old = rows[0][1], rows[0][2]
    print(f"{'path':<26}{'wall ms/fr':>11}{'CPU ms/fr':>11}{'wall x':>8}{'CPU x':>8}  identical")
    for label, w, c, same in rows:
        print(f"{label:<26}{w:>11.1f}{c:>11.1f}{w_old / w:>8.2f}{c_old / c:>8.2f}  {'yes' if same else 'NO'}")
    print("x = old / this (> 1 is faster). CPU = process time of all threads (BLAS threads included).")


if __name__ == "__main__":
    main()
