"""Reading ahead: frames decoded by a worker thread while the method works on earlier ones.

Decoding a frame (a depth PNG, a PointCloud2 message, a simulator render) costs as much
as several milliseconds of the method's time per frame; :func:`read_ahead` moves it off
the critical path. The decoders release the GIL (Pillow's PNG decoder, the numba
back-projection), so on a machine with a spare core the next frames are ready when the
method asks for them. Frames come out in the order the source yields them, unchanged, so
a run is the same with or without reading ahead.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator

from ..core.frame import Frame

__all__ = ["read_ahead"]

_FRAME, _ERROR, _END = 0, 1, 2


def read_ahead(frames: Iterable[Frame], depth: int = 4) -> Iterator[Frame]:
    """Yield the frames of ``frames`` in order, read by a worker thread up to ``depth`` ahead.

    An error raised by the source is raised here, at the position where it happened (the
    frames before it are yielded first), with its original traceback. When the consumer
    stops early (``break``, an exception, ``close()``), the worker stops reading: it closes
    the source (so a dataset's own clean-up, e.g. its end-of-iteration warnings, runs)
    and is joined before this generator finishes, so at most ``depth + 1`` frames are read
    that nobody uses. With ``depth <= 0`` the frames are read inline, without a thread.
    """
    if depth <= 0:
        yield from frames
        return
    slots: queue.Queue = queue.Queue(maxsize=int(depth))
    stop = threading.Event()

    def produce() -> None:
        source = iter(frames)
        try:
            for frame in source:
                if stop.is_set():
                    break
                slots.put((_FRAME, frame))
            else:
                slots.put((_END, None))
                return
        except BaseException as exc:  # handed to the consumer, raised in its thread
            slots.put((_ERROR, exc))
            return
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()
        slots.put((_END, None))

    worker = threading.Thread(target=produce, name="voxslam-read-ahead", daemon=True)
    worker.start()
    try:
        while True:
            kind, item = slots.get()
            if kind == _FRAME:
                yield item
            elif kind == _ERROR:
                raise item
            else:
                return
    finally:
        stop.set()
        while worker.is_alive():  # unblock a worker waiting on a full queue, then wait for it
            try:
                slots.get(timeout=0.05)
            except queue.Empty:
                pass
        worker.join()
