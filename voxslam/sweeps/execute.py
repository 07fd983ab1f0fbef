"""Running cells: in this process, on a local process pool, or on a Dask cluster.

Every backend calls the same :func:`execute_cell` wrapper around the cell function, so
a cell's outcome (and its table row) does not depend on where it ran. A cell function
that raises yields a ``"failed"`` outcome with the error text; it never stops the sweep.

Local pool: ``workers`` *processes* (not threads: Open3D and numpy hold the GIL and are
not all thread-safe), started with ``spawn`` so no thread-pool state is inherited.

Threads: each worker runs one thread by default (``threads=1``): ``OMP_NUM_THREADS=1``
etc. for OpenMP/BLAS/numba (set in the pool initializer, before those libraries load)
and ``open3d.utility.set_max_threads(1)`` — Open3D 0.20 parallelises with oneTBB, which
ignores ``OMP_NUM_THREADS``. Besides not oversubscribing the cores, this makes runs
reproducible: with several TBB threads Open3D's parallel reductions round differently
from run to run (measured on the thesis config, 30 frames: two identical runs in one
process differ by up to 0.6 mm in ATE; 20 frames with one thread: bit-identical poses).
So with one thread a table does not depend on the worker count or the backend.

Dask: ``client.map`` + ``as_completed``; outcomes come back to the client. Workers must
see the datasets (and, with results folders, the output folder) at the same absolute
paths, e.g. on a shared file system. Dask's nanny already starts workers with
``OMP_NUM_THREADS=1`` (``distributed.nanny.pre-spawn-environ``); a worker that dies is
retried by Dask and, after ``distributed.scheduler.allowed-failures``, recorded here as
failed (``KilledWorker``).
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable

import open3d

from .spec import Cell
from .table import flatten_metrics

__all__ = ["execute_cell", "run_serial", "run_local", "run_dask", "init_worker", "limit_open3d_threads",
           "THREAD_VARIABLES",
           "WORKER_DIED"]

#: Environment variables that cap the threads of OpenMP (Open3D), BLAS and numba.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
WORKER_DIED = ("WorkerDied: the worker process running this cell died (segfault, out of memory or "
               "os._exit); it broke the pool when run alone")

OnOutcome = Callable[[Cell, dict], None]


def _error_text(exc: BaseException, frames: int = 3, limit: int = 2000) -> str:
    """``Type: message`` plus the innermost ``frames`` traceback lines (file:line in func)."""
    text = f"{type(exc).__name__}: {exc}"
    stack = traceback.extract_tb(exc.__traceback__)[-frames:]
    if stack:
        text += "\n" + "\n".join(f"  at {os.path.basename(f.filename)}:{f.lineno} in {f.name}" for f in stack)
    return text[:limit]


def failed_outcome(cell: Cell, error: str, duration_s: float = float("nan")) -> dict:
    """The outcome of a cell that could not run (or whose worker died)."""
    return {"cell_id": cell.cell_id, "status": "failed", "error": error, "duration_s": duration_s,
            "metrics": {}, "run_dir": None}


def execute_cell(cell_fn, cell: Cell, threads: int | None = None) -> dict:
    """Run ``cell_fn(cell)`` and return its outcome; exceptions become a failed outcome.

    ``cell_fn`` may be a callable or its cloudpickle bytes (how the pool ships functions
    defined in a notebook). ``threads`` (if given) caps Open3D's TBB threads in this
    process first. The outcome: ``cell_id``, ``status`` (``"ok"``/``"failed"``),
    ``error`` (text, ``""`` when ok), ``duration_s`` (wall time), ``metrics`` (flattened)
    and ``run_dir`` (the ``run_dir`` the cell function reported, or ``None``).
    """
    started = time.perf_counter()
    try:
        if threads is not None:
            limit_open3d_threads(threads)
        if isinstance(cell_fn, bytes):
            import cloudpickle

            cell_fn = cloudpickle.loads(cell_fn)
        metrics = cell_fn(cell)
        if not isinstance(metrics, dict):
            raise TypeError(f"the cell function must return a dict of metrics, got {type(metrics).__name__}")
        metrics = dict(metrics)
        run_dir = metrics.pop("run_dir", None)
        outcome = {"cell_id": cell.cell_id, "status": "ok", "error": "", "metrics": flatten_metrics(metrics),
                   "run_dir": None if run_dir is None else str(run_dir)}
    except Exception as exc:  # the sweep goes on; the row records why
        outcome = failed_outcome(cell, _error_text(exc))
    outcome["duration_s"] = time.perf_counter() - started
    return outcome


def init_worker(threads: int | None) -> None:
    """Process-pool initializer: cap OpenMP/BLAS/numba threads (before those libraries load)."""
    if threads is not None:
        for name in THREAD_VARIABLES:
            os.environ[name] = str(int(threads))


def limit_open3d_threads(threads: int) -> None:
    """``open3d.utility.set_max_threads(threads)`` in this process (Open3D uses oneTBB, which
    ignores OMP_NUM_THREADS)."""
    open3d.utility.set_max_threads(int(threads))


def _shippable(cell_fn):
    """``cell_fn`` as cloudpickle bytes when cloudpickle exists (notebook functions work)."""
    try:
        import cloudpickle
    except ImportError:  # pragma: no cover - cloudpickle comes with dask
        return cell_fn
    return cloudpickle.dumps(cell_fn)


def run_serial(cells: Iterable[Cell], cell_fn, on_outcome: OnOutcome) -> None:
    """Run cells one after another in this process (``workers=0``; debugging, notebooks)."""
    for cell in cells:
        on_outcome(cell, execute_cell(cell_fn, cell))


def _pool(workers: int, threads: int | None) -> ProcessPoolExecutor:
    import multiprocessing

    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=init_worker, initargs=(threads,))


def _stop_workers(pool) -> None:
    """Cancel what is queued and end the pool's worker processes now (an interrupted sweep
    resumes from its table; the cells in flight are run again then)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())   # shutdown() forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()


def run_local(cells: Iterable[Cell], cell_fn, on_outcome: OnOutcome, *, workers: int,
              threads: int | None = None) -> None:
    """Run cells on a pool of ``workers`` spawned processes, ``on_outcome`` as each ends.

    ``threads`` caps each worker's OpenMP/BLAS threads (default 1, see the module
    docstring; ``0`` leaves them uncapped). At most ``workers`` cells are in flight, so a
    dying worker affects only those: they are run again one at a time.
    """
    threads = 1 if threads is None else (None if threads == 0 else int(threads))
    payload = _shippable(cell_fn)
    queue = deque(cells)
    suspects: list[Cell] = []
    while queue:
        pool = _pool(min(workers, len(queue)), threads)
        running: dict = {}
        broken = False
        try:
            while (queue or running) and not broken:
                while queue and len(running) < workers:
                    cell = queue.popleft()
                    try:
                        running[pool.submit(execute_cell, payload, cell, threads)] = cell
                    except BrokenProcessPool:
                        queue.appendleft(cell)
                        broken = True
                        break
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    broken |= _collect(future, running.pop(future), on_outcome, suspects)
            if broken:  # the other cells in flight die with the pool
                wait(running)
                for future, cell in running.items():
                    _collect(future, cell, on_outcome, suspects)
        except BaseException:
            _stop_workers(pool)   # a SIGTERM reaches this process only: its workers would run their cells out
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)
    pool = None
    for cell in suspects:  # each alone: a break now is this cell's own
        pool = pool or _pool(1, threads)
        try:
            outcome = pool.submit(execute_cell, payload, cell, threads).result()
        except BrokenProcessPool:
            outcome = failed_outcome(cell, WORKER_DIED)
            pool.shutdown(wait=False, cancel_futures=True)
            pool = None
        except Exception as exc:
            outcome = failed_outcome(cell, _error_text(exc))
        on_outcome(cell, outcome)
    if pool is not None:
        pool.shutdown(wait=True)


def _collect(future, cell: Cell, on_outcome: OnOutcome, suspects: list[Cell]) -> bool:
    """Report a finished future's outcome; True (and the cell kept as suspect) if the pool broke."""
    try:
        outcome = future.result()
    except BrokenProcessPool:
        suspects.append(cell)
        return True
    except Exception as exc:  # e.g. the cell could not be pickled
        outcome = failed_outcome(cell, _error_text(exc))
    on_outcome(cell, outcome)
    return False


def run_dask(cells: Iterable[Cell], cell_fn, on_outcome: OnOutcome, *, client, threads: int | None = 1) -> None:
    """Run cells on a Dask cluster through ``client``; outcomes return to this process.

    ``threads`` caps Open3D's threads in each worker process (default 1; ``0``/``None``:
    uncapped). Start workers with one thread each (``--nthreads 1``): the cap is per
    process.
    """
    threads = None if not threads else int(threads)
    from distributed import as_completed as dask_completed

    cells = list(cells)
    if not cells:
        return
    by_key = {}
    futures = client.map(execute_cell, [cell_fn] * len(cells), cells, [threads] * len(cells),
                         key=[f"voxslam-cell-{c.cell_id}-{time.time_ns()}" for c in cells], pure=False)
    for future, cell in zip(futures, cells):
        by_key[future.key] = cell
    try:
        for future in dask_completed(futures):
            cell = by_key[future.key]
            try:
                outcome = future.result()
            except Exception as exc:  # KilledWorker, deserialisation errors, ...
                outcome = failed_outcome(cell, _error_text(exc))
            on_outcome(cell, outcome)
            future.release()
    except BaseException:
        client.cancel(futures)
        raise
