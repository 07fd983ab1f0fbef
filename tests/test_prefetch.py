"""Reading ahead (voxslam.data.prefetch): same frames, same order, errors where they happened,
and a reader that stops when the consumer does."""

import threading

import numpy as np
import pytest

from voxslam.core.frame import Frame
from voxslam.data.prefetch import read_ahead


def _frame(i: int) -> Frame:
    return Frame(i, i / 30.0, np.full((5, 3), float(i)))


class _Source:
    """A dataset-like iterable that records how far it was read and whether its clean-up ran."""

    def __init__(self, n: int, fail_at: int | None = None):
        self.n, self.fail_at = n, fail_at
        self.read, self.cleaned, self.threads = 0, False, set()

    def __iter__(self):
        try:
            for i in range(self.n):
                self.threads.add(threading.current_thread().name)
                if i == self.fail_at:
                    raise ValueError(f"frame {i} is corrupt")
                self.read += 1
                yield _frame(i)
        finally:
            self.cleaned = True


@pytest.mark.parametrize("depth", [0, 1, 4])
def test_frames_come_out_unchanged_and_in_order(depth):
    source = _Source(25)
    frames = list(read_ahead(source, depth=depth))
    assert [f.index for f in frames] == list(range(25))
    assert all(np.array_equal(f.points, _frame(f.index).points) for f in frames)
    assert source.cleaned
    if depth > 0:
        assert source.threads == {"voxslam-read-ahead"}  # read by the worker, not the caller


def test_an_error_is_raised_at_its_frame_after_the_frames_before_it():
    source = _Source(10, fail_at=6)
    seen = []
    with pytest.raises(ValueError, match="frame 6 is corrupt"):
        for frame in read_ahead(source, depth=3):
            seen.append(frame.index)
    assert seen == [0, 1, 2, 3, 4, 5]
    assert source.cleaned


def test_stopping_early_stops_the_reader_and_runs_the_source_clean_up():
    source = _Source(1000)
    frames = read_ahead(source, depth=4)
    for frame in frames:
        if frame.index == 9:
            break
    frames.close()
    assert source.cleaned  # closed and joined before close() returned
    assert source.read <= 10 + 4 + 1  # at most depth + 1 frames nobody used
    assert not any(t.name == "voxslam-read-ahead" for t in threading.enumerate())


def test_an_error_in_the_consumer_stops_the_reader():
    source = _Source(1000)
    frames = read_ahead(source, depth=2)
    with pytest.raises(RuntimeError):
        try:
            for frame in frames:
                if frame.index == 3:
                    raise RuntimeError("the method failed")
        finally:
            frames.close()
    assert source.cleaned and source.read < 10
