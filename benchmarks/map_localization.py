"""Localization in a saved map (issue 16): its targets, and tracking speed next to mapping.

No peer offers localization in a saved map (KISS-ICP, GenZ-ICP and KISS-SLAM map while they
track and keep nothing to come back to), so the speed reference is voxslam's own mapping run
on the same frames: tracking in a fixed map registers against a complete map and decides no
keyframes, so it should be faster. Cases (each prints one row):

- ``sim cold``: a map from the built-in sequence (simulator seed 0), the same scene along
  another hand-held path (seed 1) localized from a cold start;
- ``sim kidnap``: the same with 60 frames dropped mid-sequence (the camera reappears elsewhere);
- ``7scenes cold``: ``../shared/data/7scenes`` frames 300-599 in a map of frames 0-299
  (skipped when the data is absent);
- ``7scenes starts``: cold starts at 20 seeded random frames of 300-584 (20 frames each), one
  line per start with the pose the map itself gives its frames (below the fix threshold no
  right fix is possible; a fix near it is the map's right place);
- ``other scene``: 7-Scenes frames in the simulator's map, and the reverse (the first
  ``--other-frames`` frames, 30 by default; 0 runs all, ~20 min on 2 cores, where a wrong
  place held one frame for a while was found and probation added): there is no right fix,
  so any fix that stands is false.

Columns: first fix (frame), relocalizations, frames without a verified pose, false fixes
(> 10 cm / 5 deg), the error in the map's frame (``ate_rmse_unaligned_m``), its RMSE over the
first and last 100 frames, the tracking rate (frames tracked in the map / the time of their
steps) and the mapping run's rate on the same frames, and their ratio; for the cold cases, on
every 10th frame, the pose the map itself gives the frame (registered from its ground truth)
against the ground truth (``map vs truth``: where the map and the ground truth disagree) and
against the run's estimate (``est vs map``). Rates are per process
on a shared machine: read the ratio.

Usage (from the project root)::

    python benchmarks/map_localization.py                # every case
    python benchmarks/map_localization.py --only sim     # cases whose name contains "sim"
    python benchmarks/map_localization.py --only other --other-frames 0   # whole sequences
    python benchmarks/map_localization.py --only 7scenes --set odometry.local_map_keyframes=15
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import voxslam
from voxslam import pipeline
from voxslam.core.config import Config
from voxslam.core.errors import ConfigError
from voxslam.data import FrameWindow, drop_frames
from voxslam.localization.registration import pose_distance
from voxslam.relocalization import MapLocalizer
from voxslam.validation.localization_audit import against_map as audit_against_map
from voxslam.validation.localization_audit import is_false_fix, map_pose_of_truth, steps_rate, tracking_rate

from machine import cpu_model   # benchmarks/machine.py (the script's folder is on sys.path)
from overrides import parse_assignment

ROOT = Path(__file__).resolve().parent.parent
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes"
KIDNAP_AT, KIDNAP_FRAMES = 450, 60


#: frames read ahead by a reader thread in every run (--read-ahead); 0: inline, between steps,
#: so the rates are the method's alone (on 2 cores a reader takes time from its kernels)
READ_AHEAD = 0


def run(data, config: Config, **kwargs):
    """``pipeline.run`` as every case here runs it: no progress bar, :data:`READ_AHEAD`."""
    return pipeline.run(data, config, progress=False, read_ahead=READ_AHEAD, **kwargs)


def mapping_rate(result) -> float:
    """Frames per second of a mapping run's steps (the same sum as :func:`tracking_rate`)."""
    return steps_rate(result.steps)


def _right(fix_errors: list) -> int:
    """How many of ``[position, m, deg]`` fix errors are right (not false fixes)."""
    return sum(not is_false_fix(d, a) for _, d, a in fix_errors)


def starts_row(real, package, config: Config, count: int = 20, frames: int = 20, within: int = 15) -> dict:
    """Cold starts at ``count`` seeded random frames of 7-Scenes 300-584 (``frames`` frames each):
    the row, and one line per start printed with the pose the map itself gives its frames
    (:func:`~voxslam.validation.localization_audit.map_pose_of_truth`): the most of a frame
    that pose explains within the first ``within`` frames (below the fix threshold no right
    fix is possible), and how far the first fix lies from it (a fix scored false against the
    ground truth may be the map's right place)."""
    starts = np.sort(np.random.default_rng(0).choice(np.arange(300, 585), count, replace=False))
    audit = MapLocalizer(package, config)
    truth = real.gt_trajectory()
    right = false = unreachable = 0
    print(f"7-Scenes cold starts in the map of 0-299 ({frames} frames each; the map's own pose: "
          f"registered from the ground truth; a fix needs fitness >= {audit.min_fitness:.2f}):")
    for start in starts:
        result = run(FrameWindow(real, int(start), int(start) + frames), config, map_package=package)
        m = result.metrics()
        first = m["fix_errors"][0] if m["fix_errors"] else None
        right += first is not None and first[0] <= within and not is_false_fix(first[1], first[2])
        false += m["false_fixes"]
        best = [map_pose_of_truth(audit, real[int(start) + k], truth.poses[int(start) + k]) for k in range(within + 1)]
        reachable = max(b.fitness for b in best)
        unreachable += reachable < audit.min_fitness
        line = f"  start {start}: the map's pose explains at most {reachable:.2f}, {best[0].offset_m:.3f} m off the truth; "
        if first is None:
            line += "no fix"
        else:
            position = int(first[0])
            fix = result.trajectory.poses[position]
            own = best[position] if position < len(best) else map_pose_of_truth(
                audit, real[int(start) + position], truth.poses[int(start) + position])
            d, a = pose_distance(own.pose, fix)
            line += (f"first fix at {position}, {first[1]:.3f} m / {first[2]:.1f} deg off the truth, "
                     f"{d:.3f} m / {a:.1f} deg off the map's pose")
        print(line, flush=True)
    return {"case": f"7scenes starts: right first fix in {right} of {len(starts)} "
                    f"({unreachable} with no right fix possible)", "false": false}


def against_map(result, data, package, config: Config, every: int = 10) -> dict:
    """:func:`~voxslam.validation.localization_audit.against_map` of every ``every``-th frame,
    as the table's two RMSE columns (m)."""
    return audit_against_map(result, data, MapLocalizer(package, config), every).rmse()


def row(name: str, result, reference_rate: float | None = None) -> dict:
    m = result.metrics()
    out = {"case": name, "first fix": m["first_fix_frame"], "relocs": m["relocalizations"],
           "no pose": m["frames_without_fix"], "false": m["false_fixes"], "err map [m]": m["ate_rmse_unaligned_m"],
           "first 100": m["error_first_100_m"], "last 100": m["error_last_100_m"],
           "withdrawn (right)": f"{m['fixes_withdrawn']} ({_right(m['withdrawn_fix_errors'])})",
           "track [f/s]": tracking_rate(result)}
    if reference_rate is not None:
        out["map [f/s]"] = reference_rate
        out["ratio"] = out["track [f/s]"] / reference_rate
    return out


def print_table(rows: list[dict]) -> None:
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]

    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4f}" if abs(v) < 1 else f"{v:.1f}"
        return str(v)

    widths = {k: max(len(k), *(len(cell(r.get(k))) for r in rows)) for k in keys}
    print("  ".join(k.ljust(widths[k]) for k in keys))
    for r in rows:
        print("  ".join(cell(r.get(k)).ljust(widths[k]) for k in keys))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default="", help="run the cases whose name contains this")
    parser.add_argument("--other-frames", type=int, default=30,
                        help="frames of each other-scene case (0: the whole sequence)")
    parser.add_argument("--read-ahead", type=int, default=0,
                        help="frames a reader thread decodes ahead of the method (default 0: inline, so the rates "
                             "are the method's own; pipeline.run's default is 4)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for the mapping and localization runs, e.g. "
                             "odometry.local_map_keyframes=15 (repeatable; values read as YAML scalars)")
    args = parser.parse_args()
    global READ_AHEAD
    READ_AHEAD = args.read_ahead
    overrides = {}
    for item in args.set:
        try:
            key, value = parse_assignment(item)
        except ValueError:
            parser.error(f"--set {item!r}: expected KEY=VALUE, e.g. odometry.local_map_keyframes=15")
        if key in overrides:
            parser.error(f"--set {key} is given twice")
        overrides[key] = value
    try:
        config = Config().with_overrides(overrides, source="--set")
    except ConfigError as error:
        parser.error(str(error))
    rows = []
    want = lambda name: args.only in name  # noqa: E731
    print(f"machine: {cpu_model()}, numpy {np.__version__}, frames read ahead: {READ_AHEAD}"
          + (f", config overrides {overrides}" if overrides else ""))

    sim_map = run(voxslam.default_dataset(progress=False), config, with_reference=False)
    sim_package = sim_map.map_package()
    other_path = voxslam.default_dataset(seed=1, progress=False)
    if want("sim cold"):
        mapping = run(other_path, config, with_reference=False)
        result = run(other_path, config, map_package=sim_package)
        rows.append(row("sim cold", result, mapping_rate(mapping)) | against_map(result, other_path, sim_package, config))
    if want("sim kidnap"):
        result = run(drop_frames(other_path, KIDNAP_AT, KIDNAP_FRAMES), config, map_package=sim_package)
        rows.append(row(f"sim kidnap ({KIDNAP_FRAMES} at {KIDNAP_AT})", result))
        after = [f.position for f in result.localization.fixes if f.relocalization and f.position >= KIDNAP_AT]
        rows[-1]["relocalized after"] = after[0] - KIDNAP_AT if after else None

    if SEVEN_SCENES.exists():
        real = voxslam.open_dataset(SEVEN_SCENES)
        real_map = run(FrameWindow(real, 0, 300), config, with_reference=False)
        real_package = real_map.map_package()
        if want("7scenes cold"):
            second = FrameWindow(real, 300)
            mapping = run(second, config, with_reference=False)
            result = run(second, config, map_package=real_package)
            rows.append(row("7scenes cold (300-599)", result, mapping_rate(mapping))
                        | against_map(result, second, real_package, config))
        if want("7scenes starts"):
            rows.append(starts_row(real, real_package, config))
        if want("other scene"):
            end = args.other_frames or None
            for name, data, package in (("other scene (7scenes in sim map)", FrameWindow(real, 0, end), sim_package),
                                        ("other scene (sim in 7scenes map)", FrameWindow(other_path, 0, end),
                                         real_package)):
                result = run(data, config, map_package=package)
                rows.append({"case": f"{name}, {len(result.steps)} frames",
                             "first fix": result.localization.first_fix_frame,
                             "no pose": result.localization.frames_without_fix,
                             "fixes": len(result.localization.fixes),
                             "withdrawn": len(result.localization.withdrawn)})
    else:
        print(f"(7-Scenes cases skipped: {SEVEN_SCENES} is absent)")
    print_table(rows)
    print("targets: first fix <= 15, err map <= 0.03 m, last 100 <= first 100, no false fix; kidnap relocalized "
          "<= 15 frames after; 19 of 20 starts; tracking >= 60 frames/s; other scene: no fix that stands")


if __name__ == "__main__":
    main()
