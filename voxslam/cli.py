"""The ``voxslam`` command line.

Each sub-command is a thin wrapper around a package function; errors a user can cause
(:class:`~voxslam.errors.VoxslamError`) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys

from .errors import VoxslamError

__all__ = ["main", "build_parser"]


def _cmd_info(args: argparse.Namespace) -> int:
    from .datasets import describe

    print(describe(args.path))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .simulator import simulate_default

    out = simulate_default(out=args.out, seed=args.seed, force=True, progress=not args.quiet)
    print(f"wrote simulated sequence to {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="voxslam",
        description="Localization and probabilistic voxel mapping from RGB-D point clouds.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("info", help="describe a bag (topics, types, counts, duration) or an RGB-D folder")
    p.add_argument("path", help="ROS1 .bag, ROS2 bag folder / .db3 / .mcap, or RGB-D folder")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("simulate", help="(re)generate the built-in simulated sequence")
    p.add_argument("--out", default=None, help="output bag folder (default: data/sim_default/bag)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_simulate)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VoxslamError as exc:
        print(f"voxslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"voxslam {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
