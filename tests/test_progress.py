"""Progress bars: tqdm's in a terminal; in a notebook a widget whose saved output ends as the
bar's last line (before: a saved notebook without widget state showed '0%' for every run)."""

from __future__ import annotations

import pytest

from voxslam.core import progress


class _Handle:
    def __init__(self, shown):
        self.shown = [shown]

    def update(self, data, raw=False):
        assert raw
        self.shown.append(data)


def test_outside_a_notebook_track_is_a_plain_loop(capsys):
    assert progress._notebook_display() is None
    assert list(progress.track(range(4), 4, "counting")) == [0, 1, 2, 3]


def test_in_a_notebook_the_widget_is_replaced_by_its_last_line(monkeypatch):
    notebook = pytest.importorskip("tqdm.notebook")
    pytest.importorskip("ipywidgets")
    handles = []

    def display(obj, display_id=False):
        assert display_id
        handles.append(_Handle(obj))
        return handles[-1]

    monkeypatch.setattr(progress, "tqdm", notebook.tqdm)
    monkeypatch.setattr(progress, "_notebook_display", lambda: display)
    assert list(progress.track(range(3), 3, "voxslam run")) == [0, 1, 2]
    (handle,) = handles
    last = handle.shown[-1]["text/plain"]
    assert last.startswith("voxslam run: 100%") and "3/3" in last and "frame/s" in last

    with pytest.raises(RuntimeError):   # a failed loop still leaves where it stopped
        for i in progress.track(range(5), 5, "failing"):
            if i == 2:
                raise RuntimeError("boom")
    assert "2/5" in handles[-1].shown[-1]["text/plain"]

    with progress.ProgressBar(None, "sweep s", "cell") as bar:   # a manual bar of unknown length
        bar.update(2)
        bar.set_postfix_str("1 failed")
    bar.close()   # closing twice is harmless
    assert handles[-1].shown[-1]["text/plain"].startswith("sweep s: 2cell") and len(handles[-1].shown) == 2
