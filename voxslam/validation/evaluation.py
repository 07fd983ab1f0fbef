"""Validation of a run (thesis chapter 5): the ``metrics.json`` dictionary.

This module glues :mod:`voxslam.validation.metrics` (pure metric functions) to pipeline
results and files; text tables are in :mod:`.tables`, plots in :mod:`voxslam.viz.validation`.

Conventions of the numbers:

- Trajectory metrics compare each processed frame's estimate with its ground truth
  (association by frame), after an SE(3) Umeyama alignment (evo's ``--align``).
- Drift follows the KITTI devkit with indoor segment lengths (default 1..5 m, a segment
  starting every 10 frames); KITTI's 100..800 m only suit long outdoor drives.
- Map metrics compare the occupied voxel centres of the estimated map, put in the
  ground-truth frame through the first pose (:func:`voxslam.core.trajectory.anchor_to_ground_truth`),
  with the reference points (the simulator's ground-truth surface, or the map built from
  ground-truth poses). ``chamfer_est_to_ref_m`` is the accuracy direction (mean distance
  of estimated points to the reference), ``chamfer_ref_to_est_m`` the completeness one.
"""

from __future__ import annotations

import csv
import json
import math
import numbers
import time
import warnings
from pathlib import Path

import numpy as np

from ..core.errors import DatasetError, DatasetWarning, TrajectoryError
from ..core.trajectory import Trajectory, TrajectoryOrderWarning
from . import metrics as M
from .localization_audit import localization_metrics
from .loop_audit import loop_metrics
from .results import resolve_run_dir

__all__ = [
    "INDOOR_DRIFT_LENGTHS",
    "FSCORE_TAUS",
    "evaluate_result",
    "evaluate_files",
]

INDOOR_DRIFT_LENGTHS = (1.0, 2.0, 3.0, 4.0, 5.0)
FSCORE_TAUS = (0.2, 0.1, 0.05)

_NAN = float("nan")


def evaluate_result(result, *, drift_lengths=INDOOR_DRIFT_LENGTHS, drift_step: int = 10,
                    taus=FSCORE_TAUS, rpe_delta: float = 1, align: str = "se3") -> dict:
    """The ``metrics.json`` dictionary of a :class:`voxslam.pipeline.Result`.

    Always present (NaN when not computable, e.g. without ground truth): ``frames``,
    ``fps``, ``ate_rmse_m``, ``ate_median_m``, ``ate_max_m``, ``rpe_trans_rmse_m``,
    ``rpe_rot_rmse_deg``, ``drift_trans_pct``, ``drift_rot_deg_per_m``,
    ``chamfer_ref_to_est_m``, ``chamfer_est_to_ref_m``, ``fscore`` (keyed by τ),
    ``keyframes``, ``map_updates``; plus branch counts, per-stage times and map sizes; with
    loop closure (``result.loops``) also ``loops_accepted``, ``loops_rejected``,
    ``loop_closure_time_s`` and :func:`~voxslam.validation.loop_audit.loop_metrics`.

    ``timing`` holds the seconds per stage of producing the run: ``load_s`` (reading,
    decoding and noise, as far as the method waited for them), ``method_s``,
    ``reference_s`` (from ``result.timings``; the command line adds ``startup_s``, its
    imports and set-up before the first run), ``metrics_s`` (this function)
    and ``reference_from`` (``result.reference_source``); ``write_results`` adds
    ``writing_s`` and ``total_s``.
    """
    started = time.perf_counter()
    out: dict = {
        "dataset": result.name,
        "method": result.config.localization.method,
        "noise": bool(result.noise),
        "seed": int(result.seed),
        "frames": int(result.frames),
        "fps": float(result.fps),
        "wall_time_s": float(result.wall_time_s),
        "keyframes": len(result.keyframes),
        "map_updates": len(result.map_updates),
        "flagged_frames": len(result.flagged_frames()),
        "branches": result.branch_counts(),
        "stage_ms_per_frame": {k: 1000.0 * v / max(result.frames, 1) for k, v in result.stage_times().items()},
        "map_occupied_voxels": int(len(result.map.occupied_centers())),
        "map_memory_bytes": int(result.map.memory_bytes()),
    }
    for key in ("ate_rmse_m", "ate_median_m", "ate_max_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
                "drift_trans_pct", "drift_rot_deg_per_m", "chamfer_ref_to_est_m", "chamfer_est_to_ref_m"):
        out[key] = _NAN
    out["fscore"] = {M.tau_key(t): {"precision": _NAN, "recall": _NAN, "fscore": _NAN} for t in taus}
    notes: list[str] = []
    out["frames_without_ground_truth"] = int(result.frames_without_ground_truth)
    if result.ground_truth is not None and 0 < out["frames_without_ground_truth"]:
        text = (f"{out['frames_without_ground_truth']} of {result.frames} frames have no ground-truth pose "
                f"(unpaired); trajectory and map metrics use the other {len(result.ground_truth)}")
        notes.append(text)
        warnings.warn(f"{result.name}: {text}", DatasetWarning, stacklevel=2)  # the CLI prints it as one line
    estimate, truth = _paired(result)
    if truth is not None and len(truth) >= 3:
        traj = M.evaluate_trajectory(estimate, truth, association="index", align=align,
                                     rpe_delta=rpe_delta, drift_lengths=drift_lengths, drift_step=drift_step)
        notes += traj.pop("warnings", [])
        out.update(traj)
        for note in (_rpe_gap_note(result.fixed_positions(), rpe_delta), _scale_note(estimate, truth)):
            if note:
                notes.append(note)
                warnings.warn(f"{result.name}: {note}", DatasetWarning, stacklevel=2)
    else:
        notes.append("no ground truth (or fewer than 3 frames with a pose): trajectory metrics not computed")
    if result.localization is not None:  # a run in a saved map: its fixes and the error in the map's frame
        out.update(localization_metrics(result))
        if out["first_fix_frame"] is None:
            notes.append(f"no fix in the map ({out['relocalization_attempts']} global searches): "
                         "is it a map of this place?")
    map_errors = result.map_errors()
    if map_errors is not None:
        out.update(M.map_summary(map_errors, taus=taus))
    elif result.localization is not None:
        notes.append("a run in a saved map: no map metrics (its map is the saved one, not built from these frames)")
    else:
        notes.append("no reference map or empty estimated map: map metrics not computed")
    if result.loops is not None:  # loop closure ran: its counts and the odometry-alone numbers too
        out["loops_accepted"] = result.loops.accepted
        out["loops_rejected"] = result.loops.rejected
        out["loop_closure_time_s"] = result.loops.time_s
        out.update(loop_metrics(result, taus=taus, align=align))
    out["warnings"] = notes
    out["timing"] = {**{f"{k}_s": float(v) for k, v in result.timings.items()},
                     "metrics_s": time.perf_counter() - started,
                     "reference_from": result.reference_source}
    return out


def _paired(result) -> tuple[Trajectory | None, Trajectory | None]:
    """The estimate and the ground truth at the frames that have both (a run in a saved map:
    not its frames without a fix)."""
    if result.ground_truth is None:
        return None, None
    if result.localization is None:
        return result.estimate_at_ground_truth(), result.ground_truth
    fixed = result.fixed_positions()
    keep = np.isin(result.gt_positions, fixed)
    return result.trajectory[fixed], result.ground_truth[np.flatnonzero(keep)]


def _rpe_gap_note(positions, rpe_delta: float) -> str:
    """A warning when the RPE's pairs (every ``rpe_delta``-th scored frame; ``positions``: the
    scored frames' indices into the run, ``None`` for none) span frames left out (no ground
    truth, or no verified pose): such a pair is further apart than its ``rpe_delta`` frames,
    and its error counts as one step's. Empty when none does."""
    if positions is None or len(positions) < 2 or float(rpe_delta) != int(rpe_delta):
        return ""
    d = int(rpe_delta)
    spans = np.diff(np.asarray(positions)[::d])
    long = spans > d
    if not long.any():
        return ""
    return (f"{int(long.sum())} of the RPE's {len(spans)} pairs span frames without a scored pose (up to "
            f"{int(spans.max())} frames apart instead of {d}): their errors are those of longer steps; RPE and "
            "drift include them")


#: :func:`_coverage_note`: fewer than this fraction of the estimate's poses paired by stamp is said
MIN_ASSOCIATED_FRACTION = 0.5


def _coverage_note(associated: int, poses: int, max_diff: float) -> str:
    """A warning when stamp association scores under :data:`MIN_ASSOCIATED_FRACTION` of the
    estimate's ``poses`` (a reference that covers part of the run, or is sparser than it):
    the metrics then describe those ``associated`` poses alone; empty otherwise."""
    if poses == 0 or associated >= MIN_ASSOCIATED_FRACTION * poses:
        return ""
    return (f"only {associated} of the estimate's {poses} poses have a reference pose within {max_diff:g} s: the "
            "metrics describe those alone (a reference covering part of the run, or sparser than it; --max-diff, "
            "Python: max_diff=, sets the window)")


#: :func:`_scale_note`: the ground truth's and the estimate's spread differ by more than this
#: factor (either way) ...
SCALE_WARNING_FACTOR = 2.0
#: ... and the larger one is at least this (m): a camera that hardly moves has no scale to compare
SCALE_WARNING_MIN_SPREAD = 0.1


def _spread(trajectory: Trajectory) -> float:
    """RMS distance (m) of the positions from their mean: the trajectory's extent, independent
    of its frame and, unlike the path length, hardly moved by frame-to-frame jitter."""
    positions = trajectory.positions
    return float(np.sqrt(np.mean(np.sum((positions - positions.mean(axis=0)) ** 2, axis=1)))) if len(positions) else 0.0


def _scale_note(estimate: Trajectory, truth: Trajectory) -> str:
    """A warning when the ground truth's positions spread more than :data:`SCALE_WARNING_FACTOR`
    times more or less than the estimate's (the frames both have): poses in millimetres, a
    depth scale off (TUM depth PNGs are 1/5000 m), or a run that lost its way; empty otherwise."""
    est_m, gt_m = _spread(estimate), _spread(truth)
    if max(est_m, gt_m) < SCALE_WARNING_MIN_SPREAD or (est_m > 0 and 1 / SCALE_WARNING_FACTOR <= gt_m / est_m
                                                        <= SCALE_WARNING_FACTOR):
        return ""
    ratio = f"{gt_m / est_m:,.4g} times" if est_m > 0 else "infinitely larger than"
    return (f"the ground truth spreads over {gt_m:.3g} m (RMS about its mean), {ratio} the estimate's {est_m:.3g} m "
            "over the same frames: are both in metres? (poses in mm, a depth scale off, e.g. TUM depth is 1/5000 m, "
            "or a run that lost its way); the trajectory metrics compare them as given")


# ----------------------------------------------------------------------- files
def _read_any(path: Path) -> Trajectory:
    return Trajectory.read(path)


def evaluate_files(estimate: str | Path, reference: str | Path | None = None, *, align: str = "se3",
                   max_diff: float = 0.01, drift_lengths=None, rpe_delta: float = 1,
                   rpe_unit: str = "frames", offset: float = 0.0, association: str = "auto") -> dict:
    """Trajectory metrics of two TUM/KITTI files, or of a results folder's estimate vs its
    ground truth. ``association="auto"``: KITTI files (no stamps) are associated by line, TUM
    files by stamp (after adding ``offset`` s to the estimate's stamps); ``"stamps"`` or
    ``"index"`` force one (CLI ``voxslam evaluate --association``, ``--t-offset``)."""
    if association not in ("auto", "stamps", "index"):
        raise TrajectoryError(f"association={association!r}: use 'auto', 'stamps' or 'index' "
                              "(CLI: --association auto|stamps|index)")
    if isinstance(offset, bool) or not isinstance(offset, numbers.Real) or not math.isfinite(offset):
        raise TrajectoryError(f"the time offset must be a finite number of seconds (CLI: --t-offset S; Python: "
                              f"offset=), got {offset!r}")
    est_path = Path(estimate)
    run_dir = None
    if est_path.is_dir():
        run_dir = resolve_run_dir(est_path)
        est_path = run_dir / "trajectory_tum.txt"
        if reference is None:
            reference = run_dir / "groundtruth_tum.txt"
            if not Path(reference).is_file():
                raise DatasetError(f"{run_dir}: the run has no ground truth (groundtruth_tum.txt); "
                                   "pass a reference file")
    if reference is None:
        if not est_path.exists():
            raise TrajectoryError(f"{est_path}: no such trajectory file or results folder")
        raise TrajectoryError(f"{est_path}: a trajectory file is evaluated against a reference one: voxslam "
                              "evaluate EST REF (or give a results folder, which holds both)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TrajectoryOrderWarning)
        est, ref = _read_any(est_path), _read_any(Path(reference))
    kept = None   # a results folder's frames with a pose of their own (indices into its trajectory)
    if run_dir is not None:
        frames = len(est)
        est, kept = _verified_only(est, run_dir)
        if kept is not None and association == "index" and len(ref) == frames:
            ref = ref[kept]   # paired by line, the ground truth's line i is the run's frame i: keep the same frames
    formats = ["KITTI" if _is_kitti(p) else "TUM" for p in (est_path, Path(reference))]
    kitti = "KITTI" in formats
    if association == "auto":
        association = "index" if kitti else "stamps"
    if (kitti and association == "stamps") or (formats[0] != formats[1] and len(est) != len(ref)):
        # KITTI has no stamps: its "times" would be line numbers, and by line the counts must agree
        raise TrajectoryError(
            f"the estimate {est_path} is {formats[0]} and the reference {reference} is {formats[1]} "
            f"({len(est)} and {len(ref)} poses): a KITTI file has no timestamps (its 'stamps' are line numbers), so "
            "they can be paired by line only, when both hold the same frames in order (--association index). "
            "Otherwise write the KITTI poses as TUM with their times (KITTI's times.txt) and evaluate TUM files")
    if association == "index" and len(est) != len(ref):
        hint = ("a KITTI file has no timestamps, so it pairs only by line: give both files the same frames in "
                "order, or write the poses as TUM with their times (KITTI's times.txt) and pair by stamp"
                if kitti else "pair them by stamp with --association stamps (Python: association='stamps')")
        raise TrajectoryError(f"pairing by line pairs pose i with pose i, but the estimate {est_path} has "
                              f"{len(est)} poses and the reference {reference} {len(ref)}: {hint}")
    if association == "index" and offset != 0.0:
        raise TrajectoryError(f"--t-offset {offset:g} s shifts timestamps, but these poses are paired by line "
                              f"({'a KITTI file' if kitti else '--association index'}): it would change nothing; "
                              "drop it, or pair TUM files by stamp (--association stamps)")
    lengths = drift_lengths
    if lengths is None:
        path_length = ref.path_length()
        lengths = M.KITTI_LENGTHS if path_length > 1000 else INDOOR_DRIFT_LENGTHS
    frames_read, association_used = len(est), association
    if association == "stamps":   # paired here once: the notes below need the pairs too
        idx_est, idx_ref = M.associate(est.stamps, ref.stamps, max_diff=max_diff, offset=offset)
        est, ref, association = est[idx_est], ref[idx_ref], "index"
    else:
        idx_est = np.arange(len(est))
    out = M.evaluate_trajectory(est, ref, association=association, max_diff=max_diff, offset=offset,
                                align=align, rpe_delta=rpe_delta, rpe_unit=rpe_unit, drift_lengths=lengths)
    out["estimate"], out["reference"] = str(est_path), str(reference)
    positions = idx_est if kept is None else kept[idx_est]
    notes = [_coverage_note(len(idx_est), frames_read, max_diff) if association_used == "stamps" else "",
             _rpe_gap_note(positions, rpe_delta) if rpe_unit == "frames" else "",
             _scale_note(est, ref)]
    out["warnings"] = [str(w.message) for w in caught if issubclass(w.category, TrajectoryOrderWarning)] + \
        list(out.get("warnings", [])) + [n for n in notes if n]
    return out


def _verified_only(est: Trajectory, run_dir: Path) -> tuple[Trajectory, np.ndarray | None]:
    """A results folder's estimate without the frames that had no pose of their own (a run in a
    saved map: ``verified`` 0 in its ``steps.csv``, one row per line of ``trajectory_tum.txt``),
    as the run's own metrics leave them out, and the indices kept. Folders written before that
    column: unchanged (indices ``None``)."""
    steps = run_dir / "steps.csv"
    if not steps.is_file():
        unverified = _frames_without_fix(run_dir)
        if unverified:
            raise TrajectoryError(f"{run_dir}: its metrics.json counts {unverified} frames without a verified pose, "
                                  f"but {steps.name}, which says which, is missing: scoring every line of "
                                  "trajectory_tum.txt would score poses the run never verified. Restore steps.csv, or "
                                  "evaluate the trajectory file against a reference file yourself")
        return est, None
    with open(steps, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    if not rows or "verified" not in rows[0]:
        return est, None
    if len(rows) != len(est):
        raise TrajectoryError(f"{steps}: {len(rows)} frames, but {run_dir / 'trajectory_tum.txt'} holds {len(est)} "
                           "poses: the folder is not one run's; evaluate its trajectory file against a reference file")
    keep = np.flatnonzero([row["verified"] == "1" for row in rows])
    if len(keep) == 0:
        raise TrajectoryError(f"{run_dir}: no frame of this run has a verified pose (steps.csv: verified 0 on every "
                           f"one of {len(rows)} frames; a run in a saved map that found no fix): there is nothing "
                           "to score")
    return est[keep], keep


def _frames_without_fix(run_dir: Path) -> int:
    """``frames_without_fix`` of a results folder's ``metrics.json`` (a run in a saved map), 0
    when it has none or cannot be read (the folder's other checks name such files)."""
    try:
        with open(run_dir / "metrics.json", encoding="utf-8") as handle:
            value = json.load(handle).get("frames_without_fix", 0)
    except (OSError, ValueError, AttributeError):
        return 0
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 else 0


def _is_kitti(path: Path) -> bool:
    with open(path, encoding="utf-8-sig", errors="replace") as handle:
        for line in handle:
            parts = line.split("#", 1)[0].replace(",", " ").split()   # as Trajectory.read splits
            if parts:
                return len(parts) == 12
    return False
