"""The ``voxslam`` command line.

Each sub-command is a thin wrapper around a package function; errors a user can cause
(:class:`~voxslam.core.errors.VoxslamError`) print one line and exit with status 2, and
warnings about the input (:class:`~voxslam.core.errors.VoxslamWarning`: empty frames,
identical stamps, poses on another clock) print one line each, ``voxslam CMD: warning: ...``.
"""

from __future__ import annotations

import argparse
import errno
import gc
import signal
import sys
import time
import warnings

from . import IMPORT_STARTED, pipeline
from .core.config import doubtful_settings, load_config, unused_settings
from .core.errors import ConfigWarning, DatasetError, InputError, MapError, VoxslamError, VoxslamWarning
from .data import READER_OPTIONS, FrameWindow, default_dataset, describe, open_dataset
from .data.checks import ON_EMPTY
from .data.rgbd import parse_intrinsics_text
from .data.simulator import simulate_default
from .relocalization import open_saved_map
from .validation.evaluation import evaluate_files
from .validation.results import prepared_output_root, report_folder, write_results
from .validation.tables import format_trajectory_metrics, summary_table
from .viz.validation import save_run_plots

__all__ = ["main", "build_parser"]


def _cmd_info(args: argparse.Namespace) -> int:
    print(describe(args.path, **_data_options(args)))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    out = simulate_default(out=args.out, seed=args.seed, force=True, progress=not args.quiet)
    print(f"wrote simulated sequence to {out}")
    return 0


def _data_options(args: argparse.Namespace) -> dict:
    """The reader options (each has a CLI flag of the same name) given on the command line;
    ``--pose-topic none`` is understood by the bag reader itself."""
    options = {}
    for option in READER_OPTIONS:
        value = getattr(args, option, None)
        if value is not None:
            options[option] = tuple(value) if option == "tf_frames" else value
    return options


def _open_data(path: str | None, args: argparse.Namespace):
    options = _data_options(args)
    if path is None:
        if "intrinsics" in options:
            raise DatasetError("--intrinsics applies to RGB-D folders; the built-in simulated sequence is a bag")
        return default_dataset(**options)
    return open_dataset(path, **options)


def _data_selection(args: argparse.Namespace) -> dict:
    """Which frames of the data a run read (metrics.json ``data_selection``): its path, the
    reader options given and ``--stride``, ``--first-frame`` (counted after the stride) and
    ``--max-frames``, so a run's folder tells how to repeat it."""
    options = {k: list(v) if isinstance(v, tuple) else v for k, v in _data_options(args).items() if k != "stride"}
    return {"path": "default" if args.data is None else str(args.data), "stride": args.stride or 1,
            "first_frame": args.first_frame or 0, "max_frames": args.max_frames, **options}


def _cmd_run(args: argparse.Namespace) -> int:
    started_s = time.perf_counter() - IMPORT_STARTED  # imports, parsing: counted in the first run
    config = load_config(args.config)
    if args.no_loops and hasattr(config, "loop_closure"):
        config = config.with_overrides({"loop_closure.enabled": False}, source="--no-loops")
    if args.seed is not None:  # the config's seed, so that the run's config.yaml repeats the run
        config = config.with_overrides({"seed": args.seed}, source="--seed")
    if args.update_map and args.map is None:
        raise VoxslamError("--update-map needs --map PATH (the saved map to keep mapping in)")
    for line in [*unused_settings(config, noise=args.noise != "off", in_map=args.map is not None),
                 *doubtful_settings(config)]:
        warnings.warn(f"{args.config or 'config'}: {line}", ConfigWarning, stacklevel=2)
    t0 = time.perf_counter()
    saved = _open_saved_map(args.map, config, args.update_map) if args.map is not None else {}
    # a bad --out fails now, not after the whole run (nor after simulating the built-in
    # sequence); after the config and the map, so that a bad one leaves no empty results folder
    # (an empty one it created is removed again if the run cannot start)
    with prepared_output_root(args.out):
        dataset = _open_data(args.data, args)
        if args.first_frame:
            if args.first_frame >= len(dataset):
                raise InputError(f"--first-frame {args.first_frame}: {dataset.name} has {len(dataset)} frames "
                                 f"(after --stride); the first frame must be 0 .. {len(dataset) - 1}")
            dataset = FrameWindow(dataset, args.first_frame)
        opened_s = time.perf_counter() - t0  # counted in the first run's load time
        variants = {"off": [False], "on": [True], "both": [False, True]}[args.noise]
        all_metrics, folders = {}, []
        reference = None  # the map reference depends on the frames only: compute it once
        for noisy in variants:
            result = pipeline.run(dataset, config, noise=noisy, max_frames=args.max_frames,
                                  progress=not args.quiet, reference=reference, update_map=args.update_map, **saved)
            result.timings = {"startup": started_s, **result.timings}
            result.timings["load"] = result.timings.get("load", 0.0) + opened_s
            started_s = opened_s = 0.0
            reference = result.reference_points
            metrics = result.metrics()
            metrics["data_selection"] = _data_selection(args)
            folder = write_results(result, args.out, metrics=metrics,
                                   plots=None if args.no_plots else save_run_plots)
            all_metrics[result.name] = metrics
            folders.append(folder)
        print(summary_table(all_metrics, thesis=args.noise == "both"))
        for folder in folders:
            print(f"results: {folder}")
    if saved:
        return _report_map_localization(all_metrics, args.map)
    return 0


def _open_saved_map(path: str, config, update_map: bool = False) -> dict:
    """``run(...)``'s ``map_package`` and ``voxel_map`` (the ``map.vxm`` beside it, if any) of
    ``--map PATH``, checked (:func:`~voxslam.relocalization.open_saved_map`)."""
    if config.localization.method != "local_map":
        raise InputError(f"--map tracks with the default odometry (localization.method: local_map), and the "
                         f"configuration selects {config.localization.method!r}: drop --config, or use a config with "
                         "localization.method: local_map (e.g. the mapping run's config.yaml)")
    saved = open_saved_map(path, config, update_map=update_map)
    return {"map_package": saved.package, "voxel_map": saved.voxel_map}


def _report_map_localization(all_metrics: dict, map_path: str) -> int:
    """One line per run in a saved map; exit status 1 when a run never found a fix."""
    status = 0
    for name, m in all_metrics.items():
        if m.get("first_fix_frame") is None:
            withdrawn = m.get("fixes_withdrawn", 0)
            hint = ("every fix found was withdrawn on probation (the next frames did not agree with it: the camera "
                    "left the map, or the place only looked alike)" if withdrawn else
                    "is it a map of this place, built with this configuration?")
            print(f"{name}: no fix in the map {map_path} ({m.get('relocalization_attempts', 0)} global searches"
                  + (f", {withdrawn} fixes withdrawn on probation" if withdrawn else "")
                  + f", every frame unlocalized): {hint}")
            status = 1
            continue
        line = (f"{name}: first fix at frame {m['first_fix_frame']}, {m['relocalizations']} relocalizations, "
                f"{m['frames_without_fix']} frames without a fix, {m.get('fixes_withdrawn', 0)} fixes withdrawn")
        if m.get("false_fixes") is not None:
            line += (f", {m['false_fixes']} false fixes, ATE in the map's frame {m['ate_rmse_unaligned_m']:.4f} m "
                     "(unaligned)")
        print(line)
    return status


def _cmd_evaluate(args: argparse.Namespace) -> int:
    metrics = evaluate_files(args.estimate, args.reference, align=args.align, max_diff=args.max_diff,
                             drift_lengths=args.drift_lengths, rpe_delta=args.delta, rpe_unit=args.delta_unit,
                             offset=args.t_offset, association=args.association)
    print(format_trajectory_metrics(metrics))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    print(report_folder(args.dir, thesis=args.thesis))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweeps import plan, resolve_cell_function, sweep  # here: scipy.stats and pandas (1.4 s) serve sweeps only

    cell_fn = resolve_cell_function(args.cell)
    if args.dry_run:
        spec, cells, todo = plan(args.spec, retry_failed=not args.no_retry, progress=not args.quiet, cell_fn=cell_fn,
                                 simulate=False)
        print(f"sweep {spec.name}: {len(cells)} cells, {len(cells) - len(todo)} done, {len(todo)} to run; "
              f"table {spec.table_path}")
        return 0
    result = sweep(args.spec, workers=args.workers, scheduler=args.scheduler, cell_fn=cell_fn,
                   threads=args.threads, retry_failed=not args.no_retry, progress=not args.quiet)
    failed = result.spec_table[result.spec_table["status"] != "ok"]   # this spec's cells: now or before
    earlier = len(failed) - result.failed
    print(f"sweep: {result.cells} cells: {result.ran} ran, {result.skipped} skipped, {result.failed} failed "
          f"in {result.elapsed_s:.1f} s" + (f"; {earlier} failed before and were not retried (--no-retry)"
                                            if earlier > 0 else ""))
    print(f"table: {result.path}")
    for _, row in failed.head(5).iterrows():
        print(f"failed {row['cell_id']}: {str(row['error']).splitlines()[0] if row['error'] else ''}")
    return 1 if len(failed) else 0


def _counted(minimum: int):
    """argparse type: an integer >= ``minimum`` (the message names the flag)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    parse.__name__ = f"integer >= {minimum}"
    return parse


def _intrinsics(text: str):
    """argparse type of --intrinsics: a name (kinect, ros, fr1..fr3) or fx,fy,cx,cy."""
    try:
        return parse_intrinsics_text(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_data_options(p: argparse.ArgumentParser) -> None:
    """The reader options shared by ``run`` and ``info`` (each names its Python keyword)."""
    g = p.add_argument_group("input options (bags / RGB-D folders)")
    g.add_argument("--cloud-topic", default=None, metavar="TOPIC",
                   help="PointCloud2 topic, for bags with several (Python: cloud_topic=)")
    g.add_argument("--pose-topic", default=None, metavar="TOPIC",
                   help="ground-truth pose topic, for bags with several; 'none' = no ground truth "
                        "(Python: pose_topic=, pose_topic=False)")
    g.add_argument("--tf-frames", nargs=2, default=None, metavar=("WORLD", "SENSOR"),
                   help="take ground truth world_T_sensor from /tf + /tf_static: WORLD is the fixed parent frame "
                        "(e.g. map), SENSOR the camera's (Python: tf_frames=(WORLD, SENSOR))")
    g.add_argument("--pairing", default=None, choices=("latest", "interpolate"),
                   help="how clouds get a bag pose: latest at or before the cloud (default) or interpolated "
                        "(Python: pairing=)")
    g.add_argument("--intrinsics", type=_intrinsics, default=None, metavar="NAME|fx,fy,cx,cy",
                   help="camera of an RGB-D folder: kinect, ros, fr1, fr2, fr3 or fx,fy,cx,cy in pixels "
                        "(Python: intrinsics=)")
    g.add_argument("--on-empty", default=None, choices=ON_EMPTY,
                   help="frames without valid points: keep them as empty frames that the localizer skips, with "
                        "one warning (default), or stop with an error (Python: on_empty=)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="voxslam",
        description="Localization and probabilistic voxel mapping from RGB-D point clouds.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("info", help="describe a bag (topics, types, counts, duration) or an RGB-D folder")
    p.add_argument("path", help="ROS1 .bag, ROS2 bag folder / .db3 / .mcap, or RGB-D folder")
    _add_data_options(p)
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("simulate", help="(re)generate the built-in simulated sequence")
    p.add_argument("--out", default=None, help="output bag folder (default: data/sim_default/bag)")
    p.add_argument("--seed", type=_counted(0), default=0, help="random seed, >= 0 (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("run", help="localization + mapping + metrics; writes a results folder")
    p.add_argument("data", nargs="?", default=None,
                   help="bag file/folder or RGB-D folder (default: the built-in simulated sequence)")
    p.add_argument("--config", default=None, help="YAML config file or shipped name (thesis, default)")
    p.add_argument("--noise", nargs="?", const="on", default="off", choices=("off", "on", "both"),
                   help="apply the configured synthetic noise: --noise (noisy run) or --noise both (clean and noisy)")
    p.add_argument("--seed", type=_counted(0), default=None, help="seed of every random step (the config's seed: noise, sampling), >= 0 (default: the config's)")
    p.add_argument("--out", default="results", help="parent folder of the run folders (default: results/)")
    p.add_argument("--max-frames", type=_counted(1), default=None, help="stop after this many frames")
    p.add_argument("--stride", type=_counted(1), default=None, help="use every n-th frame")
    _add_data_options(p)
    p.add_argument("--first-frame", type=_counted(0), default=0, metavar="N",
                   help="start at frame N of the data (counted after --stride; frames are counted from 0 in "
                        "the results)")
    p.add_argument("--map", default=None, metavar="PATH",
                   help="localize in a saved map instead of building one: a results folder (or its "
                        "localization_map.npz); cold start, no initial pose")
    p.add_argument("--update-map", action="store_true", help="with --map: keep mapping in the saved map")
    p.add_argument("--no-loops", action="store_true", help="turn loop closure off")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("evaluate", help="trajectory metrics of an estimate against a reference")
    p.add_argument("estimate", help="TUM or KITTI trajectory file, or a results folder")
    p.add_argument("reference", nargs="?", default=None,
                   help="reference TUM/KITTI file (default: groundtruth_tum.txt of the results folder)")
    p.add_argument("--align", default="se3", choices=("se3", "sim3", "none"), help="ATE alignment")
    p.add_argument("--max-diff", type=float, default=0.01, help="timestamp association tolerance (s)")
    p.add_argument("--t-offset", type=float, default=0.0, metavar="S",
                   help="seconds added to the estimate's stamps before association, as evo's --t_offset "
                        "(Python: offset=)")
    p.add_argument("--association", default="auto", choices=("auto", "stamps", "index"),
                   help="pair poses by nearest stamp or by line number; auto (default) = by line for KITTI "
                        "files, by stamp otherwise (Python: association=)")
    p.add_argument("--delta", type=float, default=1, help="RPE delta (frames or metres)")
    p.add_argument("--delta-unit", default="frames", choices=("frames", "m"), help="RPE delta unit")
    p.add_argument("--drift-lengths", type=float, nargs="+", default=None,
                   help="drift segment lengths in m (default 1..5 m, or KITTI's 100..800 m for long paths)")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("report", help="print the summary table of the runs in a results folder")
    p.add_argument("dir", help="a run folder, or a parent folder of runs")
    p.add_argument("--thesis", action="store_true", help="add the thesis's published numbers")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("sweep", help="parameter sweep (config keys x datasets x seeds) into one table; resumable")
    p.add_argument("spec", help="sweep spec YAML (see configs/sweeps/); relative paths are relative to the working dir")
    p.add_argument("--workers", type=_counted(0), default=None,
                   help="local worker processes (default: the spec's workers, else the number of cores; 0 = in this process)")
    p.add_argument("--scheduler", default=None, help="run on this Dask scheduler (e.g. tcp://host:8786) instead")
    p.add_argument("--threads", type=_counted(0), default=None, help="OpenMP threads per local worker (default 1; 0 = uncapped)")
    p.add_argument("--cell", default="pipeline",
                   help="what each cell runs: pipeline (default), noise (noise stage only, fast) or package.module:function")
    p.add_argument("--no-retry", action="store_true", help="do not re-run cells that failed before")
    p.add_argument("--dry-run", action="store_true", help="only count the cells (done / to run)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    return parser


def _warning_printer(command: str):
    """``warnings.showwarning`` that prints voxslam's warnings as one line on stderr, each
    distinct text once (the pipeline reads a dataset more than once)."""
    default = warnings.showwarning
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, VoxslamWarning):
            text = " ".join(str(message).split())
            if text not in seen:
                seen.add(text)
                print(f"voxslam {command}: warning: {text}", file=sys.stderr if file is None else file)
        else:
            default(message, category, filename, lineno, file, line)
    return show


#: errors of the file system, not of the input or the method: one line, status 1 (a full disk while
#: writing a results folder ended in a PIL / numpy traceback); the advice follows the errno
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.EIO}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default", VoxslamWarning)  # each distinct message once
            warnings.showwarning = _warning_printer(args.command)
            return int(args.func(args) or 0)
    except VoxslamError as exc:
        print(f"voxslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as exc:
        return _stopped(args.command, exc)
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:   # a path given (data, config, --out, --map) the file system cannot take
            print(f"voxslam {args.command}: error: {exc.filename}: {exc.strerror}: give a shorter path",
                  file=sys.stderr)
            return 2
        if exc.errno not in WRITE_ERRNOS:
            raise
        files = [f for f in (exc.filename, exc.filename2) if f]
        where = f" ({' -> '.join(map(str, files))})" if files else ""
        elsewhere = " or write elsewhere (--out)" if hasattr(args, "out") else ""
        what = (f"free some space{elsewhere}" if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else
                "check the disk (an input/output error)" if exc.errno == errno.EIO else
                f"check the permissions of that file or folder{elsewhere}")
        print(f"voxslam {args.command}: error: {exc.strerror or exc}{where}; the command stopped there: {what}, and "
              "run it again", file=sys.stderr)
        return 1
    except SystemError as exc:
        # Ctrl-C inside a compiled (numba) kernel, or while numba loads one from its cache,
        # surfaces as "returned a result with an exception set", the KeyboardInterrupt chained
        # to it one or more levels down
        signal_exc = _signal_in_chain(exc)
        if signal_exc is not None:
            return _stopped(args.command, signal_exc)
        raise


class Terminated(BaseException):
    """SIGTERM, raised in the main thread by :func:`console_main`'s handler, so that the
    ``finally`` blocks remove what a command was writing (a simulated bag's temporary folder, a
    partial results folder) before the process ends with status 143."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def _stopped(command: str, exc: BaseException) -> int:
    """One line and the shell's status for a signal: 130 (Ctrl-C) or 143 (SIGTERM)."""
    terminated = isinstance(exc, Terminated)
    print(f"voxslam {command}: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
    return 143 if terminated else 130


def _signal_in_chain(exc: BaseException) -> BaseException | None:
    """The KeyboardInterrupt or :class:`Terminated` anywhere in ``exc``'s chain of causes /
    contexts, else ``None``."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, (KeyboardInterrupt, Terminated)):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def console_main() -> int:
    """The ``voxslam`` command (and ``python -m voxslam.cli``): :func:`main`, then
    :func:`gc.freeze` so that the interpreter's exit skips its final garbage collections over
    the run's millions of objects (0.4 s after a 7-Scenes run, 3 % of a cached run's wall
    time; measured 0.45 -> 0.07 s). Every file is closed by then; the memory goes back with
    the process. Not in :func:`main`, which tests and notebooks call in a living process; nor
    the SIGTERM handler (:class:`Terminated`), which is the process's to set."""
    signal.signal(signal.SIGINT, signal.default_int_handler)   # the package's import-time handler goes
    signal.signal(signal.SIGTERM, _raise_terminated)
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(console_main())
