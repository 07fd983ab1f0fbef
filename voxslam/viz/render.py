"""Write several matplotlib figures to PNG files, on two processes where that is possible.

Drawing a figure to PNG is matplotlib's pure-Python and single-threaded text layout and
rasterisation: ~0.2 s per figure here, the largest cost of writing a run folder after its
metrics. :func:`save_figures` draws every second figure in a forked child process (POSIX
with two or more cores), so the six plots of a run take about half their sequential time
on a 2-core machine. The files are the same either way: each figure is drawn by the same
code with the same settings. The child only draws and writes its files (its standard
output and error go to ``os.devnull``, it ends with ``os._exit``); if it fails in any way,
its figures are drawn again in the calling process, so a failed child costs time, never a
plot. A child still running long after the parent has drawn its own share (a fork taken
while another thread held a lock can hang) is killed and treated as failed.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path
from typing import Callable

import matplotlib.pyplot as plt

__all__ = ["FigureJob", "save_figures"]

#: the child may take this many times the parent's own drawing time (at least CHILD_MIN_WAIT_S) before it is killed
CHILD_WAIT_FACTOR = 10.0
CHILD_MIN_WAIT_S = 30.0

#: ``(file name, function drawing the figure and returning it)``
FigureJob = tuple[str, Callable[[], "plt.Figure"]]


def _save(job: FigureJob, folder: Path, dpi: int) -> Path:
    name, draw = job
    fig = draw()
    try:
        fig.tight_layout()
        fig.savefig(folder / name, dpi=dpi)
    finally:
        plt.close(fig)
    return folder / name


def _can_fork() -> bool:
    return hasattr(os, "fork") and (os.cpu_count() or 1) >= 2


def _wait_child(pid: int, timeout: float) -> bool:
    """Reap the child ``pid``; ``True`` if it exited with 0 within ``timeout`` s (else it is
    killed and ``False``)."""
    deadline = time.perf_counter() + timeout
    delay = 0.005
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status) == 0
        if time.perf_counter() > deadline:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return False
        time.sleep(delay)
        delay = min(2 * delay, 0.05)


def save_figures(jobs: list[FigureJob], folder: str | Path, *, dpi: int = 110,
                 processes: int | None = None) -> list[Path]:
    """Draw each job's figure and write it as ``folder / name`` (PNG); returns the paths in
    job order. ``processes``: 1 draws everything here; 2 (the default where ``os.fork``
    exists and the machine has two cores or more) draws every second figure in a forked
    child."""
    folder = Path(folder)
    processes = (2 if _can_fork() else 1) if processes is None else int(processes)
    if processes < 2 or len(jobs) < 2 or not hasattr(os, "fork"):
        return [_save(job, folder, dpi) for job in jobs]
    mine, theirs = jobs[0::2], jobs[1::2]
    pid = os.fork()
    if pid == 0:  # the child: draw its share, report success by the exit code, never return
        code = 1
        try:
            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null), contextlib.redirect_stderr(null):
                for job in theirs:
                    _save(job, folder, dpi)
            code = 0
        except BaseException:  # noqa: BLE001 - reported by the exit code, redrawn by the parent
            pass
        finally:
            os._exit(code)
    started = time.perf_counter()
    try:
        for job in mine:
            _save(job, folder, dpi)
    finally:
        ok = _wait_child(pid, max(CHILD_MIN_WAIT_S, CHILD_WAIT_FACTOR * (time.perf_counter() - started)))
    if not ok or not all((folder / name).is_file() for name, _ in theirs):
        for job in theirs:  # the child failed: draw its figures here
            _save(job, folder, dpi)
    return [folder / name for name, _ in jobs]
