"""``python -m voxslam ...``: the same command line as the ``voxslam`` script."""

from .cli import console_main

if __name__ == "__main__":
    raise SystemExit(console_main())
