"""Text tables of metrics: the thesis-style summary (one column per run) and the block
``voxslam evaluate`` prints. Formatting only: no metric is computed here."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["THESIS_PUBLISHED", "summary_table", "format_trajectory_metrics"]

#: The thesis's published results (its own simulated sequence; clean / noisy input).
#: Its notebooks labelled the two Chamfer directions the wrong way round, so only the
#: pair of values is quoted, in the order it printed them.
THESIS_PUBLISHED = {
    "clean": {"ate_rmse_m": 0.319, "drift_trans_pct": 3.15, "fscore@0.2": 0.579, "chamfer_pair_m": (0.273, 0.216)},
    "noisy": {"ate_rmse_m": 0.314, "drift_trans_pct": 4.13, "fscore@0.2": 0.586, "chamfer_pair_m": None},
}


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def _fscore_at(m: dict, tau: str) -> float | None:
    entry = (m.get("fscore") or {}).get(tau)
    return None if entry is None else entry.get("fscore")


_ROWS = [
    ("frames", "frames", 0),
    ("frames/s (loc+map)", "fps", 1),
    ("ATE RMSE [m]", "ate_rmse_m", 3),
    ("ATE median [m]", "ate_median_m", 3),
    ("ATE max [m]", "ate_max_m", 3),
    ("RPE trans RMSE [m/frame]", "rpe_trans_rmse_m", 4),
    ("RPE rot RMSE [deg/frame]", "rpe_rot_rmse_deg", 3),
    ("drift trans [%]", "drift_trans_pct", 2),
    ("drift rot [deg/m]", "drift_rot_deg_per_m", 3),
    ("Chamfer est->ref (accuracy) [m]", "chamfer_est_to_ref_m", 3),
    ("Chamfer ref->est (completeness) [m]", "chamfer_ref_to_est_m", 3),
    ("F-score@0.2", "fscore@0.2", 3),
    ("F-score@0.1", "fscore@0.1", 3),
    ("F-score@0.05", "fscore@0.05", 3),
    ("keyframes", "keyframes", 0),
    ("map updates", "map_updates", 0),
    ("loops accepted", "loops_accepted", 0),
]

#: a run in a saved map (``--map``): shown when a column has them
_MAP_ROWS = [
    ("in the map: first fix (frame)", "first_fix_frame", 0),
    ("in the map: relocalizations", "relocalizations", 0),
    ("in the map: frames without a fix", "frames_without_fix", 0),
    ("in the map: fixes withdrawn", "fixes_withdrawn", 0),
    ("in the map: false fixes", "false_fixes", 0),
    ("in the map: ATE in its frame (unaligned) [m]", "ate_rmse_unaligned_m", 3),
]

#: seconds per stage of the whole run (metrics["timing"]); shown when a run has them
_TIME_ROWS = [
    ("time: start-up (imports) [s]", "startup_s"),
    ("time: compile (first run) [s]", "compile_s"),
    ("time: opening the saved map [s]", "map_open_s"),
    ("time: load + decode [s]", "load_s"),
    ("time: method (loc+map) [s]", "method_s"),
    ("time: reference map [s]", "reference_s"),
    ("time: metrics [s]", "metrics_s"),
    ("time: writing results [s]", "writing_s"),
    ("time: total [s]", "total_s"),
]


def summary_table(metrics_by_run: dict[str, dict], *, thesis: bool = False) -> str:
    """A text table, one column per run (e.g. clean / noisy), rows in the thesis's order.

    With ``thesis=True`` two columns with the thesis's published numbers are added
    (measured on the thesis's own simulated sequence, not on the same data).
    """
    columns = dict(metrics_by_run)
    headers = list(columns)
    rows = []
    for label, key, digits in _ROWS:
        if key == "loops_accepted" and not any(key in m for m in columns.values()):
            continue
        cells = []
        for m in columns.values():
            value = _fscore_at(m, key.split("@")[1]) if key.startswith("fscore@") else m.get(key)
            cells.append(_fmt(value, digits))
        if thesis:
            for variant in ("clean", "noisy"):
                pub = THESIS_PUBLISHED[variant]
                if key == "chamfer_est_to_ref_m" and pub["chamfer_pair_m"]:
                    cells.append(f"{pub['chamfer_pair_m'][0]:.3f}*")
                elif key == "chamfer_ref_to_est_m" and pub["chamfer_pair_m"]:
                    cells.append(f"{pub['chamfer_pair_m'][1]:.3f}*")
                else:
                    cells.append(_fmt(pub.get(key), digits) if key in pub else "")
        rows.append([label, *cells])
    if any("first_fix_frame" in m for m in columns.values()):
        for label, key, digits in _MAP_ROWS:
            if any(key in m for m in columns.values()):
                rows.append([label, *[_fmt(m.get(key), digits) for m in columns.values()],
                             *([""] * (2 if thesis else 0))])
    if any(isinstance(m.get("timing"), dict) for m in columns.values()):
        for label, key in _TIME_ROWS:
            if not any(key in (m.get("timing") or {}) for m in columns.values()):
                continue  # e.g. start-up, which only the command line measures
            cells = [_fmt((m.get("timing") or {}).get(key), 1) for m in columns.values()]
            rows.append([label, *cells, *([""] * (2 if thesis else 0))])
        rows.append(["reference map from", *[str((m.get("timing") or {}).get("reference_from", "—"))
                                               for m in columns.values()], *([""] * (2 if thesis else 0))])
    if thesis:
        headers += ["thesis paper clean", "thesis paper noisy"]
    widths = [max(len(r[i]) for r in rows + [["", *headers]]) for i in range(len(headers) + 1)]
    line = lambda r: "  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r))
    text = [line(["", *headers]), "  ".join("-" * w for w in widths)] + [line(r) for r in rows]
    if thesis:
        text.append("* the thesis printed these two Chamfer means with the directions' labels swapped; "
                    "its numbers come from its own simulated sequence, not this data.")
    return "\n".join(text) + "\n"


def format_trajectory_metrics(m: dict) -> str:
    """Text block for ``voxslam evaluate``."""
    lines = [
        f"estimate:  {m.get('estimate', '')}",
        f"reference: {m.get('reference', '')}",
        f"associated poses: {m['frames_associated']}   alignment: {m['align']} (scale {m['align_scale']:.4f})",
        f"path length: {m['path_length_m']:.3f} m",
        "ATE [m]:   rmse {0}  mean {1}  median {2}  std {3}  max {4}".format(
            *(_fmt(m[k], 4) for k in ("ate_rmse_m", "ate_mean_m", "ate_median_m", "ate_std_m", "ate_max_m"))),
        f"RPE (delta {m['rpe_delta']:g} {m['rpe_unit']}):  trans rmse {_fmt(m['rpe_trans_rmse_m'], 4)} m  "
        f"rot rmse {_fmt(m['rpe_rot_rmse_deg'], 4)} deg",
        f"drift ({', '.join(f'{v:g}' for v in m['drift_lengths_m'])} m, {m['drift_segments']} segments):  "
        f"trans {_fmt(m['drift_trans_pct'], 3)} %  rot {_fmt(m['drift_rot_deg_per_m'], 4)} deg/m",
    ]
    lines += [f"note: {w}" for w in m.get("warnings", [])]
    return "\n".join(lines)
