"""voxslam.viz.render: figures drawn on two processes are the files drawn on one, and a
failing child process costs no plot."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from voxslam.viz.render import save_figures  # noqa: E402

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork on this platform")


def _jobs(fail_outside: int | None = None):
    def job(k):
        def draw():
            if fail_outside is not None and os.getpid() != fail_outside:
                raise RuntimeError("drawn in the child")
            fig, ax = plt.subplots(figsize=(4, 3))
            x = np.linspace(0.0, 1.0, 50)
            ax.plot(x, np.sin((k + 1) * 3.0 * x), label=f"curve {k}")
            ax.set_xlabel("t [s]")
            ax.legend()
            return fig
        return f"figure_{k}.png", draw
    return [job(k) for k in range(5)]


def _contents(paths):
    return [p.read_bytes() for p in paths]


@needs_fork
def test_two_processes_write_the_same_files_as_one(tmp_path):
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    open_before = set(plt.get_fignums())  # other tests may leave figures open
    one = save_figures(_jobs(), tmp_path / "one", processes=1)
    two = save_figures(_jobs(), tmp_path / "two", processes=2)
    assert [p.name for p in one] == [p.name for p in two] == [f"figure_{k}.png" for k in range(5)]
    assert _contents(one) == _contents(two)
    assert set(plt.get_fignums()) == open_before  # every figure it drew is closed


@needs_fork
def test_a_failing_child_costs_no_plot(tmp_path):
    # every figure raises when drawn in another process: the child's share is redrawn here
    paths = save_figures(_jobs(fail_outside=os.getpid()), tmp_path, processes=2)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert _contents(paths) == _contents(save_figures(_jobs(), tmp_path, processes=1))


@needs_fork
def test_a_hanging_child_is_killed_and_its_plots_drawn_here(tmp_path, monkeypatch):
    import voxslam.viz.render as render

    parent = os.getpid()
    monkeypatch.setattr(render, "CHILD_MIN_WAIT_S", 0.5)
    monkeypatch.setattr(render, "CHILD_WAIT_FACTOR", 0.0)

    def hang_outside_parent():
        if os.getpid() != parent:
            import time
            time.sleep(3600)  # as a child stuck on a lock would
        fig, ax = plt.subplots(figsize=(3, 2))
        ax.plot([0, 1], [1, 0])
        return fig

    jobs = [(f"h{k}.png", hang_outside_parent) for k in range(2)]
    paths = save_figures(jobs, tmp_path, processes=2)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
