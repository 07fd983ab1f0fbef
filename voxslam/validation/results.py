"""Results folders: everything a run produced, written atomically.

Layout of one run folder (``OUT/<YYYYmmdd-HHMMSS>_<name>/``, with ``OUT/latest`` pointing
at the newest complete run)::

    config.yaml            the resolved configuration
    metrics.json           trajectory and map metrics (see voxslam.validation.evaluation)
    summary.txt            the human-readable summary table
    trajectory_tum.txt     estimated poses (TUM: t x y z qx qy qz qw), ground-truth frame
    trajectory_kitti.txt   the same in KITTI format (3x4 row-major per line)
    groundtruth_tum.txt    ground truth of the same frames (TUM), if known
    groundtruth_kitti.txt
    steps.csv              per-frame branch, flags (``verified``: 0 for a frame without a pose of
                           its own in a saved map), fitness, RMSE, novelty, timings
    map.ply                occupied voxel centres (ground-truth world frame)
    map.vxm                the saved voxel map (localizer frame; VoxelMap.load)
    localization_map.npz   the map package: keyframe clouds, luma and poses (localizer frame)
                           and the anchor to ground truth, for ``voxslam run DATA --map FOLDER``
                           (voxslam.relocalization; absent when no frame entered the map)
    grid.pgm, grid.yaml    2D navigation grid (map_server pair, voxslam.mapping.navgrid): cells in
                           the gravity-aligned grid frame; a YAML comment gives that frame's
                           pose in the frame of map.ply (map_T_grid)
    results_bag/           ROS2 bag (mcap), frame ``map`` = that of map.ply: /voxslam/pose
                           (PoseStamped), /voxslam/map (PointCloud2), /voxslam/grid (OccupancyGrid)
    plots/*.png            trajectory, ATE over time, RPE histogram, drift, map errors

The trajectory, map.ply, the grid's pose and the bag are in the ground-truth world frame
when the run has ground truth (the estimate anchored at its first ground-truth pose; a run in
a saved map through the map's anchor), else in the localizer's frame. A run in a saved map
keeps one line per frame: a frame without a verified pose (``verified`` 0 in steps.csv) holds
the last verified one; ``voxslam evaluate FOLDER`` leaves those frames out, as the run's own
metrics do (another tool given trajectory_tum.txt would score them too).

The folder is assembled under a hidden temporary name and renamed when complete, so an
interrupted run never leaves a folder that looks finished, and an existing run is never
overwritten.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

from ..core.errors import DatasetError, MetricsError, ResultsError, VoxslamWarning
from ..core.fileio import (
    atomic_write,
    atomic_write_text,
    current_umask,
    jsonable,
    write_ply,
)
from ..data.bag import write_trajectory_bag
from ..mapping.navgrid import navigation_grid, write_map_server
from ..relocalization.package import PACKAGE_FILE, save_package
from .tables import summary_table

__all__ = ["write_results", "run_folder_name", "check_output_root", "prepared_output_root", "resolve_run_dir",
           "update_latest_link", "report_folder"]

LATEST = "latest"
MAX_NAME_BYTES = 120   #: a run folder's dataset part is cut to this many UTF-8 bytes (a digest of the whole at its end)


def run_folder_name(name: str, now: float | None = None) -> str:
    """``YYYYmmdd-HHMMSS.mmm_<name>`` (local time, milliseconds; sorts by time) with
    characters unsafe in paths replaced."""
    now = time.time() if now is None else float(now)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f".{int(now * 1000) % 1000:03d}"
    readable = name.replace("+", "_").replace("[", "_").replace(":", "-").replace("]", "")   # sim[10:901] -> sim_10-901
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in readable)
    safe = re.sub("_+", "_", safe).strip("_") or "run"
    encoded = safe.encode("utf-8", "surrogateescape")
    if len(encoded) > MAX_NAME_BYTES:   # a folder name has 255 bytes at most, ".partial-" + 8 around it
        digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
        safe = f"{encoded[:MAX_NAME_BYTES - 9].decode('utf-8', 'ignore')}_{digest}"
    return f"{stamp}_{safe}"


def check_output_root(out_root: str | Path, option: str = "--out") -> Path:
    """Make sure run folders can be written under ``out_root`` *before* any work is done.

    Creates ``out_root`` if missing. Raises :class:`~voxslam.core.errors.ResultsError`
    naming the path when it (or a parent) is a file, is not writable, or when
    ``out_root/latest`` exists and is not a symlink (it would have to be replaced).
    ``option`` is what the user sets to choose another folder (named in the message).
    """
    if not str(out_root).strip():
        raise ResultsError(f"{option} is empty: give the folder the run folders go to (e.g. {option} results)")
    out_root = Path(out_root)
    try:
        for parent in [out_root, *out_root.parents]:
            if parent.is_symlink() and not parent.exists():
                raise ResultsError(f"{out_root}: cannot write results there: {parent} is a symbolic link to "
                                   f"{os.readlink(parent)}, which does not exist; create that folder, remove the "
                                   f"link, or set {option} to another folder")
            if parent.exists() and not parent.is_dir():
                raise ResultsError(f"{out_root}: cannot write results there: {parent} is a file, not a folder; "
                                   f"set {option} to a folder path")
        earlier_run = (out_root / "metrics.json").is_file() and (out_root / "config.yaml").is_file()
    except OSError as exc:   # a name longer than the file system takes, a loop of links
        raise ResultsError(f"{out_root}: cannot write results there: {exc.strerror or exc}; set {option} to "
                           "another folder") from None
    if earlier_run:
        raise ResultsError(f"{out_root}: is the run folder of an earlier run; set {option} to the folder that holds "
                           f"run folders (here {out_root.resolve().parent}), so that runs stay side by side")
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsError(f"{out_root}: cannot create the results folder: {exc.strerror or exc}") from None
    if not os.access(out_root, os.W_OK | os.X_OK):
        raise ResultsError(f"{out_root}: the results folder is not writable; set {option} to a writable folder")
    latest = out_root / LATEST
    if os.path.lexists(latest) and not _is_our_link(latest):
        raise ResultsError(f"{latest} exists and is not the symlink voxslam keeps there (a link to a run folder "
                           f"beside it){_target(latest)}; move it away or set {option} to another folder")
    return out_root


def _is_our_link(link: Path) -> bool:
    """Whether ``link`` is the ``latest`` symlink voxslam writes: a symlink to a bare folder name
    beside it (:func:`update_latest_link`); a link elsewhere is the user's."""
    if not link.is_symlink():
        return False
    target = os.readlink(link)
    return "/" not in target and target not in ("", ".", "..")


def _target(link: Path) -> str:
    return f" (it links to {os.readlink(link)})" if link.is_symlink() else ""


@contextlib.contextmanager
def prepared_output_root(out_root: str | Path, option: str = "--out"):
    """:func:`check_output_root` for the work of a ``with`` block; when the block fails, the
    folders that the check created are removed again while they are still empty, so a run that
    could not start (bad data, a wrong frame index) leaves no empty results folder behind. A
    folder that existed before, or holds anything, stays. Yields the root (a :class:`Path`)."""
    path = Path(out_root)
    created = []
    for folder in [path, *path.parents]:
        if os.path.lexists(folder):
            break
        created.append(folder)
    root = check_output_root(out_root, option)   # the given value: Path("") would be the current folder
    try:
        yield root
    except BaseException:
        for folder in created:   # deepest first
            try:
                folder.rmdir()
            except OSError:
                break
        raise


def _claim_name(out_root: Path, name: str, tmp: Path) -> Path:
    """Rename the finished ``tmp`` folder to ``out_root/name`` (or ``name-2``, ``name-3``, ...
    when taken): a name is claimed by creating it (atomic), so concurrent runs never
    overwrite or lose each other's folders."""
    k = 1
    while True:
        final = out_root / (name if k == 1 else f"{name}-{k}")
        try:
            final.mkdir()
        except FileExistsError:
            k += 1
            continue
        os.rename(tmp, final)  # onto our own empty placeholder: atomic replace
        return final


def update_latest_link(out_root: Path, run_dir: Path) -> None:
    """Point ``out_root/latest`` at ``run_dir`` (atomic replace of the symlink). Refuses to
    replace a ``latest`` that is a file, a folder or a link of the user's (:func:`_is_our_link`)."""
    link = out_root / LATEST
    if os.path.lexists(link) and not _is_our_link(link):
        raise ResultsError(f"{link} exists and is not the symlink voxslam keeps there{_target(link)}; the run is "
                           f"complete in {run_dir}, but {link} was left as it is")
    tmp = out_root / f".{LATEST}.{os.getpid()}.{time.monotonic_ns()}"
    os.symlink(run_dir.name, tmp)
    try:
        os.replace(tmp, link)
    except OSError:
        os.unlink(tmp)
        raise


def resolve_run_dir(path: str | Path) -> Path:
    """A run folder from ``path``: the folder itself, or ``path/latest``."""
    path = Path(path)
    if (path / "metrics.json").is_file():
        return path
    if (path / "latest" / "metrics.json").is_file():
        return (path / "latest").resolve()
    raise DatasetError(f"{path}: not a results folder (no metrics.json here or in {path}/latest)")


def _write_steps_csv(path: Path, result) -> None:
    stage_keys = sorted({k for s in result.steps for k in s.timings})
    own = set(result.verified_positions().tolist())  # frames with a pose of their own
    verified = [i in own for i in range(len(result.steps))]
    with atomic_write(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "stamp", "branch", "keyframe", "flagged", "verified", "fitness", "rmse_m",
                         "novelty", *[f"t_{k}_s" for k in stage_keys], "message"])
        for s, ok in zip(result.steps, verified):
            writer.writerow([s.index, f"{s.stamp:.6f}", s.branch, int(s.keyframe), int(s.flagged), int(ok),
                             f"{s.fitness:.6f}", f"{s.rmse:.6f}", f"{s.novelty:.6f}",
                             *[f"{s.timings.get(k, 0.0):.6f}" for k in stage_keys], s.message])


def _navigation_grid_world(result):
    """The run's navigation grid (built in the localizer frame, from the voxel map and the
    poses of the frames with a verified pose) placed in the frame of the rest of the folder:
    the ground-truth world when the run has ground truth, else the localizer frame."""
    cfg = result.config.nav_grid
    poses = result.trajectory.poses[result.verified_positions()]
    grid = navigation_grid(result.map, poses if len(poses) else None, min_height=cfg.min_height,
                           max_height=cfg.max_height)
    return grid.transformed(result.world_T_estimate())


def write_results(result, out_root: str | Path, *, metrics: dict | None = None, summary: str | None = None,
                  plots: Callable[[object, Path], None] | None = None) -> Path:
    """Write a complete run folder under ``out_root`` and return its path.

    Args:
        result: a :class:`voxslam.pipeline.Result`.
        out_root: parent folder; created if missing. ``out_root/latest`` is updated.
        metrics: the metrics dictionary (default ``result.metrics()``).
        summary: text for ``summary.txt`` (default: the single-run summary table).
        plots: writes the run's figures into a folder, ``plots(result, folder, beside=work)``
            (e.g. :func:`voxslam.viz.validation.save_run_plots`), called with ``<run>/plots``;
            it should call ``work()`` (the map package, the navigation grid and the results
            bag: written while a second process draws; if it does not, they are written after
            it, and never twice); ``None`` writes no plots.
            Passed in so that results stay free of plotting code.

    When ``metrics`` has a ``timing`` block (see
    :func:`~voxslam.validation.evaluation.evaluate_result`), this fills in its
    ``writing_s`` (everything but the two small text files written last) and ``total_s``
    (the sum of the stages), in the dictionary passed in, before writing ``metrics.json``
    and ``summary.txt``.
    """
    started = time.perf_counter()
    out_root = check_output_root(out_root)
    name = run_folder_name(result.name)
    tmp = Path(tempfile.mkdtemp(prefix=f".partial-{name}-", dir=out_root))
    os.chmod(tmp, 0o777 & ~current_umask())
    try:
        metrics = result.metrics() if metrics is None else metrics
        result.config.save(tmp / "config.yaml")
        anchored = result.anchored_trajectory()
        anchored.write_tum(tmp / "trajectory_tum.txt")
        anchored.write_kitti(tmp / "trajectory_kitti.txt")
        if result.ground_truth is not None:
            result.ground_truth.write_tum(tmp / "groundtruth_tum.txt")  # stamped: pairs with the estimate by time
            if result.frames_without_ground_truth == 0:  # KITTI files pair by line: only when every frame has one
                result.ground_truth.write_kitti(tmp / "groundtruth_kitti.txt")
        _write_steps_csv(tmp / "steps.csv", result)
        map_world = result.map_points_world()
        write_ply(tmp / "map.ply", map_world, "voxel map occupied cell centres, world frame (m)")
        result.map.save(tmp / "map.vxm")

        maps_written = []

        def write_maps() -> None:  # the rest of the folder (while the plots are drawn, with plots); once
            if maps_written:
                return
            maps_written.append(True)
            package = result.map_package() if result.map_keyframes is not None else None
            if package is not None and len(package):  # what a later run localizes in (voxslam run DATA --map this-folder)
                save_package(package, tmp / PACKAGE_FILE)
            grid = _navigation_grid_world(result)
            write_map_server(grid, tmp / "grid")
            write_trajectory_bag(tmp / "results_bag", anchored.stamps, anchored.poses, map_world, grid=grid)

        if plots is not None:
            plots(result, tmp / "plots", beside=write_maps)
        write_maps()  # a plots function that did not run it (or no plots): the folder is complete either way
        timing = metrics.get("timing")
        if isinstance(timing, dict):
            timing["writing_s"] = time.perf_counter() - started
            timing["total_s"] = sum(v for k, v in timing.items() if k.endswith("_s") and k != "total_s"
                                    and isinstance(v, (int, float)))
        atomic_write_text(tmp / "metrics.json", json.dumps(jsonable(metrics), indent=2) + "\n")
        atomic_write_text(tmp / "summary.txt", summary or summary_table({result.name: metrics}))
        final = _claim_name(out_root, name, tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    update_latest_link(out_root, final)
    return final


def report_folder(path: str | Path, *, thesis: bool = False) -> str:
    """Summary table of every run folder in ``path`` (or of ``path`` itself)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such folder (give a results folder, or the folder holding them, e.g. results/)")
    single = (path / "metrics.json").is_file()
    if single:
        runs = [path]
    else:
        runs = sorted(p for p in path.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")
                      and (p / "metrics.json").is_file()) if path.is_dir() else []
    if not runs:
        hint = ""
        if path.is_dir() and (path / "runs").is_dir():   # a sweep's out: runs/<cell id>/<run folder>
            cells = sorted(p.name for p in (path / "runs").iterdir() if (p / LATEST / "metrics.json").is_file())
            tables = sorted(p.name for p in path.iterdir() if p.suffix in (".parquet", ".csv"))
            if cells:
                hint = (f"; it is a sweep's folder: its table ({', '.join(tables) or 'sweep.parquet'}) holds every "
                        f"cell's metrics, and each cell's run folders are under runs/<cell id>/ (e.g. voxslam report "
                        f"{path / 'runs' / cells[0]})")
        raise DatasetError(f"{path}: no results folders (folders with metrics.json) found{hint}")
    table = {}
    for run in runs:
        try:
            table[run.name] = _read_metrics(run / "metrics.json")
        except MetricsError as exc:
            if single:
                raise
            # one damaged run among many: the others are still reported
            warnings.warn(f"{exc}; that run is left out of the table", VoxslamWarning, stacklevel=2)
    if not table:
        raise MetricsError(f"{path}: none of its {len(runs)} results folders has readable metrics.json")
    return summary_table(table, thesis=thesis)


def _read_metrics(path: Path) -> dict:
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MetricsError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(metrics, dict):
        raise MetricsError(f"{path}: expected a JSON object of metrics, got a JSON "
                           f"{type(metrics).__name__}; is this a voxslam results folder?")
    return metrics
