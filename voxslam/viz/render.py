"""Write several matplotlib figures to PNG files, on two processes where that is safe.

Drawing a figure to PNG is matplotlib's pure-Python, single-threaded text layout and
rasterisation: ~0.2 s per figure here, the largest cost of writing a run folder after its
metrics. :func:`save_figures` draws every second figure in a forked child process, so the
six plots of a run take about half their sequential time on a 2-core machine. The files are
the same either way: each figure is drawn by the same code with the same settings.

The child only draws and writes its files: its standard output and error (Python's and file
descriptors 1 and 2) go to ``os.devnull``, it reports success through a pipe once every
file is written, and it ends with ``os._exit``. If it does not report success, its figures
are drawn again in the calling process (with a warning), so a failed child costs time, never
a plot. It may take :data:`CHILD_WAIT_FACTOR` times the parent's own drawing time after the
parent is done (at least :data:`CHILD_MIN_WAIT_S`) before it is killed. The parent kills it
at once if its own drawing fails or is interrupted.

Two processes are used only where a fork is safe and useful: POSIX ``os.fork``, no other
non-daemon Python thread alive (work in progress there could hold a lock the child needs),
not inside a worker of a process pool (its siblings already use the cores), and at least
two cores allowed to this process. Daemon threads (tqdm's monitor, which any progress bar
leaves running) do not prevent the fork; a child that hangs on a lock one of them held is
killed at its deadline, as above.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import select
import signal
import threading
import time
import warnings
from pathlib import Path
from typing import Callable

import matplotlib.pyplot as plt

from ..core.errors import VoxslamWarning

__all__ = ["FigureJob", "save_figures"]

#: after the parent has drawn its share, the child may run this many times the parent's drawing time ...
CHILD_WAIT_FACTOR = 10.0
#: ... and at least this long (s), before it is killed
CHILD_MIN_WAIT_S = 30.0
_SUCCESS = b"ok"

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


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _busy_threads() -> bool:
    """Is a non-daemon thread other than this one alive?"""
    me = threading.current_thread()
    return any(t is not me and not t.daemon and t.is_alive() for t in threading.enumerate())


def _fork_is_safe() -> bool:
    return hasattr(os, "fork") and not _busy_threads() and multiprocessing.parent_process() is None and _cores() >= 2


def _draw_in_child(jobs: list[FigureJob], folder: Path, dpi: int, report: int) -> None:
    """The child's whole life: draw, report success on ``report``, exit (never returns)."""
    code = 1
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, set())
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            for job in jobs:
                _save(job, folder, dpi)
        os.write(report, _SUCCESS)
        code = 0
    except BaseException:  # noqa: BLE001 - reported by the missing success message, redrawn by the parent
        pass
    finally:
        os._exit(code)


def _child_result(pid: int, report: int, timeout: float | None) -> bool:
    """Wait for the child's report on ``report`` (at most ``timeout`` s; ``None``: kill it
    now), then reap the child. ``True`` if it reported success."""
    message = b""
    try:
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([report], [], [], left)[0]:
                break
            chunk = os.read(report, 16)
            if not chunk:  # the child closed its end: it has finished, one way or another
                return message == _SUCCESS
            message += chunk
        with contextlib.suppress(OSError):  # still running: hung or not wanted any more
            os.kill(pid, signal.SIGKILL)
        return False
    finally:
        os.close(report)
        with contextlib.suppress(ChildProcessError):  # another handler may have reaped it
            os.waitpid(pid, 0)


def save_figures(jobs: list[FigureJob], folder: str | Path, *, dpi: int = 110,
                 processes: int | None = None, beside: Callable[[], None] | None = None) -> list[Path]:
    """Draw each job's figure and write it as ``folder / name`` (PNG); returns the paths in
    job order. ``processes``: 1 draws everything here; 2 or more (the default where a fork
    is safe and useful, see the module) draws every second figure in a forked child.

    ``beside``: other work of the caller (e.g. writing the rest of a results folder), run
    here while the child draws; the child then draws all but every third figure. In one
    process it runs first. If it raises, the child is killed and nothing more is drawn."""
    folder = Path(folder)
    two = _fork_is_safe() if processes is None else int(processes) >= 2 and hasattr(os, "fork") and not _busy_threads()
    if not two or len(jobs) < 2:
        if beside is not None:
            beside()
        return [_save(job, folder, dpi) for job in jobs]
    if beside is None:
        mine, theirs = jobs[0::2], jobs[1::2]
    else:
        mine = jobs[0::3]
        theirs = [job for i, job in enumerate(jobs) if i % 3]
    report, child_end = os.pipe()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns on any fork of a process with native threads (numpy's BLAS
            # pool); the child only draws, and a hung child is killed (see the module)
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        os.close(report)
        os.close(child_end)
        raise
    if pid == 0:
        os.close(report)
        _draw_in_child(theirs, folder, dpi, child_end)
    os.close(child_end)
    signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    started = time.perf_counter()
    timeout = None  # if the parent's own drawing fails or is interrupted: kill the child at once
    try:
        if beside is not None:
            beside()
        for job in mine:
            _save(job, folder, dpi)
        timeout = max(CHILD_MIN_WAIT_S, CHILD_WAIT_FACTOR * (time.perf_counter() - started))
    finally:
        ok = _child_result(pid, report, timeout)
    if not ok:
        warnings.warn(f"plots: the second drawing process did not finish; its {len(theirs)} figure(s) were drawn "
                      "in this one", VoxslamWarning, stacklevel=2)
        for job in theirs:
            _save(job, folder, dpi)
    return [folder / name for name, _ in jobs]
