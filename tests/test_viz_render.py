"""voxslam.viz.render: figures drawn on two processes are the files drawn on one, the child
really draws its share, and a failing or hanging child costs no plot."""

from __future__ import annotations

import os
import threading
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import voxslam.viz.render as render  # noqa: E402
from voxslam.core.errors import VoxslamWarning  # noqa: E402
from voxslam.viz.render import save_figures  # noqa: E402

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork on this platform")


def _jobs(folder, misbehave=None, count=5):
    """Figures that record which process drew them (``<name>.pid``); ``misbehave`` runs
    first in any process but this one."""
    parent = os.getpid()

    def job(k):
        name = f"figure_{k}.png"

        def draw():
            if misbehave is not None and os.getpid() != parent:
                misbehave()
            (folder / f"{name}.pid").write_text(str(os.getpid()))
            fig, ax = plt.subplots(figsize=(4, 3))
            x = np.linspace(0.0, 1.0, 50)
            ax.plot(x, np.sin((k + 1) * 3.0 * x), label=f"curve {k}")
            ax.set_xlabel("t [s]")
            ax.legend()
            return fig
        return name, draw
    return [job(k) for k in range(count)]


def _drawn_by(folder, paths):
    return [int((folder / f"{p.name}.pid").read_text()) for p in paths]


@pytest.fixture(autouse=True)
def forks(monkeypatch):
    """The pids of the children ``save_figures`` forks in the test."""
    pids = []
    fork = os.fork

    def recording_fork():
        pid = fork()
        if pid:
            pids.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", recording_fork)
    return pids


def _no_child_left(pids):
    """Every forked child has been reaped (other tests' children may still run)."""
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)


@needs_fork
def test_two_processes_write_the_same_files_as_one_and_the_child_draws_its_share(tmp_path, forks):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    open_before = set(plt.get_fignums())  # other tests may leave figures open
    paths_one = save_figures(_jobs(one), one, processes=1)
    paths_two = save_figures(_jobs(two), two, processes=2)
    assert [p.name for p in paths_one] == [p.name for p in paths_two] == [f"figure_{k}.png" for k in range(5)]
    assert [p.read_bytes() for p in paths_one] == [p.read_bytes() for p in paths_two]
    me = os.getpid()
    assert _drawn_by(one, paths_one) == [me] * 5
    by = _drawn_by(two, paths_two)
    assert by[0::2] == [me] * 3 and len(set(by[1::2])) == 1 and by[1] != me  # figures 1 and 3: the child
    assert set(plt.get_fignums()) == open_before  # every figure it drew is closed
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_work_beside_runs_once_while_the_child_draws_most_figures(tmp_path, forks):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    calls = []

    def beside():  # the parent's other work: the child has started drawing by now
        calls.append(len(forks))

    paths_one = save_figures(_jobs(one, count=6), one, processes=1, beside=beside)
    paths_two = save_figures(_jobs(two, count=6), two, processes=2, beside=beside)
    assert calls == [0, 1]
    assert [p.read_bytes() for p in paths_one] == [p.read_bytes() for p in paths_two]
    me = os.getpid()
    by = _drawn_by(two, paths_two)
    assert by[0::3] == [me, me] and me not in by[1:3] + by[4:6]  # every third here, the rest in the child
    _no_child_left(forks)


@needs_fork
def test_failing_work_beside_kills_the_child_at_once(tmp_path, forks):
    def beside():
        raise OSError("disk full")

    started = time.monotonic()
    with pytest.raises(OSError, match="disk full"):
        save_figures(_jobs(tmp_path, misbehave=lambda: time.sleep(3600), count=3), tmp_path, processes=2,
                     beside=beside)
    assert time.monotonic() - started < 10.0
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_a_failing_child_costs_no_plot(tmp_path, forks):
    def fail():
        raise RuntimeError("drawn in the child")

    with pytest.warns(VoxslamWarning, match="drawn in this one"):
        paths = save_figures(_jobs(tmp_path, misbehave=fail), tmp_path, processes=2)
    assert _drawn_by(tmp_path, paths) == [os.getpid()] * 5
    reference = tmp_path / "reference"
    reference.mkdir()
    assert [p.read_bytes() for p in paths] == [p.read_bytes() for p in save_figures(_jobs(reference), reference,
                                                                                       processes=1)]
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_a_hanging_child_is_killed_and_its_plots_drawn_here(tmp_path, monkeypatch, forks):
    monkeypatch.setattr(render, "CHILD_MIN_WAIT_S", 0.5)
    monkeypatch.setattr(render, "CHILD_WAIT_FACTOR", 0.0)
    started = time.monotonic()
    with pytest.warns(VoxslamWarning):
        paths = save_figures(_jobs(tmp_path, misbehave=lambda: time.sleep(3600), count=2), tmp_path, processes=2)
    assert time.monotonic() - started < 20.0
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert _drawn_by(tmp_path, paths) == [os.getpid()] * 2
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_a_failing_parent_kills_the_child_at_once(tmp_path, forks):
    jobs = _jobs(tmp_path, misbehave=lambda: time.sleep(3600), count=2)
    jobs[0] = ("broken.png", lambda: (_ for _ in ()).throw(ValueError("the parent's figure fails")))
    started = time.monotonic()
    with pytest.raises(ValueError, match="parent's figure"):
        save_figures(jobs, tmp_path, processes=2)
    assert time.monotonic() - started < 10.0  # not the child's 30 s allowance
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_a_progress_bar_left_behind_does_not_prevent_the_fork(tmp_path, forks):
    from tqdm import tqdm

    for _ in tqdm(range(3), disable=False, mininterval=0.0, file=open(os.devnull, "w")):
        pass  # tqdm's monitor (a daemon thread) may stay alive after the bar
    paths = save_figures(_jobs(tmp_path, count=2), tmp_path, processes=2)
    assert _drawn_by(tmp_path, paths)[1] != os.getpid()
    assert len(forks) == 1
    _no_child_left(forks)


@needs_fork
def test_no_fork_while_another_thread_is_alive(tmp_path, forks):
    release = threading.Event()
    thread = threading.Thread(target=release.wait)  # non-daemon: work in progress
    thread.start()
    try:
        paths = save_figures(_jobs(tmp_path), tmp_path, processes=2)
    finally:
        release.set()
        thread.join()
    assert _drawn_by(tmp_path, paths) == [os.getpid()] * 5
    assert not forks
