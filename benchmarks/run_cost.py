"""What a whole ``voxslam run`` costs next to its tracking loop (issue 17).

Each case runs the command line in a subprocess, as a user would, and reads the stages
from the run folders' ``metrics.json`` (``timing``: start-up, load, noise, method,
reference, metrics, writing; see ``voxslam.validation.evaluation``):

- ``7scenes cold``: ``voxslam run ../shared/data/7scenes`` with an empty reference cache
  (``VOXSLAM_CACHE_DIR`` = a fresh folder): the reference map is built beside the method;
- ``7scenes warm``: the same command again: the reference comes from the cache;
- ``main job``: the README's main job, ``voxslam run --noise both`` on the built-in
  sequence (clean and noisy; the sequence already exists), with an empty cache.

Printed per case: the loop (``method_s``, summed over the runs of the command), the whole
command (``total_s``, which includes start-up, and the subprocess's wall time), their
ratios to the loop, issue 17's target, and whether the map and trajectory metrics of the
cold and warm runs differ, as the largest relative difference (the reference is bit for bit
the same either way, and so is the method, loop closure included: "equal" is expected).

Wall times on a shared 2-core machine are noisy, and the ratio is the number to read:
both sides come from the same command. Usage (from the project root)::

    python benchmarks/run_cost.py                 # all cases
    python benchmarks/run_cost.py --only warm     # one case (cold, warm, main)
    python benchmarks/run_cost.py --max-frames 200
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_model   # benchmarks/machine.py (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"
VOXSLAM = [sys.executable, "-m", "voxslam.cli"]
TARGETS = {"7scenes cold": 2.0, "7scenes warm": 1.3, "main job": 1.3}
#: metrics that must not depend on where the reference came from
COMPARED = ("ate_rmse_m", "rpe_trans_rmse_m", "drift_trans_pct", "chamfer_est_to_ref_m", "chamfer_ref_to_est_m")


def run_command(args: list[str], cache: Path, out: Path) -> tuple[list[dict], float]:
    """Run ``voxslam run ARGS``; the metrics of its run folders and its wall time (s)."""
    env = {**os.environ, "VOXSLAM_CACHE_DIR": str(cache), "MPLBACKEND": "Agg"}
    started = time.perf_counter()
    proc = subprocess.run([*VOXSLAM, "run", *args, "--quiet", "--out", str(out)], env=env, cwd=ROOT,
                          capture_output=True, text=True)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        sys.exit(f"voxslam run {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    folders = [line.split("results: ", 1)[1].strip() for line in proc.stdout.splitlines()
               if line.startswith("results: ")]
    return [json.loads((Path(f) / "metrics.json").read_text()) for f in folders], wall


def summarize(name: str, runs: list[dict], wall: float) -> dict:
    loop = sum(r["timing"]["method_s"] for r in runs)
    total = sum(r["timing"]["total_s"] for r in runs)
    stages = {}
    for r in runs:
        for k, v in r["timing"].items():
            if k.endswith("_s") and k != "total_s":
                stages[k] = stages.get(k, 0.0) + v
    return {"case": name, "loop": loop, "total": total, "wall": wall, "stages": stages,
            "reference_from": "/".join(r["timing"]["reference_from"] for r in runs), "runs": runs}


def largest_difference(a: dict, b: dict) -> float:
    """The largest relative difference between two runs' trajectory and map metrics (0 = equal)."""
    pairs = [(a[k], b[k]) for k in COMPARED] + [(a["fscore"][t]["fscore"], b["fscore"][t]["fscore"]) for t in a["fscore"]]
    return max(abs(x - y) / max(abs(x), abs(y), 1e-300) for x, y in pairs)


def _difference_text(difference: float | None) -> str:
    if difference is None:
        return ""
    return "equal" if difference == 0 else f"rel. diff. {difference:.1e}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", choices=["cold", "warm", "main"], default=["cold", "warm", "main"])
    ap.add_argument("--max-frames", type=int, default=None, help="limit every run to this many frames")
    opts = ap.parse_args()
    limit = ["--max-frames", str(opts.max_frames)] if opts.max_frames else []
    rows = []
    with tempfile.TemporaryDirectory(prefix="voxslam-run-cost-") as tmp:
        tmp = Path(tmp)
        if {"cold", "warm"} & set(opts.only):
            if not SEVEN_SCENES.is_dir():
                print(f"skipping 7-Scenes: {SEVEN_SCENES.relative_to(ROOT.parent)} not found")
            else:
                cache = tmp / "cache-7scenes"
                data = [str(SEVEN_SCENES), *limit]
                cold, wall = run_command(data, cache, tmp / "out")  # builds the cache (needed by warm too)
                if "cold" in opts.only:
                    rows.append(summarize("7scenes cold", cold, wall))
                if "warm" in opts.only:
                    warm, wall = run_command(data, cache, tmp / "out")
                    rows.append(summarize("7scenes warm", warm, wall))
                    rows[-1]["difference"] = largest_difference(cold[0], warm[0])
        if "main" in opts.only:
            subprocess.run([sys.executable, "-c", "import voxslam; voxslam.default_dataset()"], cwd=ROOT,
                           check=True, capture_output=True)  # simulates the sequence once, if missing
            runs, wall = run_command(["--noise", "both", *limit], tmp / "cache-main", tmp / "out")
            rows.append(summarize("main job", runs, wall))

    print(f"\nvoxslam run, whole command vs its loop ({cpu_model()}, "
          f"{os.cpu_count()} cores; load {os.getloadavg()[0]:.1f})\n")
    head = ("case", "loop [s]", "total [s]", "wall [s]", "total/loop", "wall/loop", "target", "met",
            "reference", "metrics vs cold")
    table = [head]
    for r in rows:
        ratio = r["total"] / r["loop"]
        target = TARGETS[r["case"]]
        table.append((r["case"], f"{r['loop']:.1f}", f"{r['total']:.1f}", f"{r['wall']:.1f}", f"{ratio:.2f}x",
                      f"{r['wall'] / r['loop']:.2f}x", f"<= {target}x", "yes" if ratio <= target else "no",
                      r["reference_from"], _difference_text(r.get("difference"))))
    widths = [max(len(str(row[i])) for row in table) for i in range(len(head))]
    for i, row in enumerate(table):
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    print("\nstages [s]:")
    for r in rows:
        print(f"  {r['case']:14s} " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in r["stages"].items()))


if __name__ == "__main__":
    main()
