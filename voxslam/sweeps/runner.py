"""``sweep(spec)``: expand, skip what is done, run the rest, keep the table up to date.

Resumable: the table is read first; cells whose id has an ``"ok"`` row are skipped
(failed ones run again unless ``retry_failed=False``). Rows are kept for every cell ever
run, including cells no longer in the spec, so a re-run never loses earlier rows. The
table is rewritten atomically as outcomes arrive (at most every ``flush_every_s``
seconds, and always at the end, also after an interrupt), so a crash loses at most the
cells finished since the last write. Rows are ordered by the spec's cell order, then
earlier rows not in the spec. Cell ids include the code version (a digest of the source,
:func:`~voxslam.sweeps.spec.code_digest`), so after an edit of the method every cell runs
again; each row also records ``code_version`` (package version and git commit) to read.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import socket
import struct
import subprocess
import time
import warnings
from dataclasses import dataclass
from pathlib import Path


from .. import __version__
from ..core.config import doubtful_settings, unused_settings
from ..core.errors import ConfigError, ConfigWarning, DatasetError, DatasetWarning, VoxslamError
from ..core.fileio import atomic_write_text, dump_yaml
from ..core.progress import ProgressBar
from ..validation.results import check_output_root
from .cells import run_cell
from .execute import run_dask, run_local, run_serial
from .spec import Cell, SweepSpec, load_spec
from .table import TIMING_COLUMNS, TIMING_PREFIXES, make_row, read_table, rows_to_frame, write_table

__all__ = ["sweep", "SweepResult", "plan", "code_version", "cell_function_name", "CONNECT_TIMEOUT"]

#: How long to try to reach a Dask scheduler given by address.
CONNECT_TIMEOUT = "20s"
#: A Dask scheduler greets a new connection first (its handshake's 8-byte frame length); a
#: server that stays silent this long (s, as long as the connect timeout), or greets with another
#: protocol, is not one. (The scheduler logs the probe as a connection "closed before handshake".)
GREETING_TIMEOUT_S = 20.0
MAX_GREETING_BYTES = 1 << 20   #: a handshake frame longer than this is not Dask's


@dataclass
class SweepResult:
    """What :func:`sweep` did: the whole table and counts of this invocation."""

    table: object              # pandas.DataFrame, every row of the table file
    path: Path                 # the table file
    cells: int                 # cells in the spec
    ran: int                   # cells run now
    skipped: int               # cells already finished before
    failed: int                # cells that failed now
    elapsed_s: float
    cell_ids: tuple = ()       # ids of the spec's cells, in spec order

    @property
    def spec_table(self):
        """Only the rows of this spec's cells (the file may hold rows of earlier specs)."""
        return self.table[self.table["cell_id"].isin(set(self.cell_ids))].reset_index(drop=True)

    def __repr__(self) -> str:
        return (f"SweepResult({self.cells} cells: {self.ran} ran, {self.skipped} skipped, {self.failed} failed, "
                f"{self.elapsed_s:.1f} s; table {self.path})")


def cell_function_name(cell_fn=None) -> str:
    """The name a table's ``cell_fn`` column records for a cell function (``None``: the
    default, :func:`~voxslam.sweeps.cells.run_cell`): ``module:qualified name``."""
    cell_fn = cell_fn or run_cell
    while isinstance(cell_fn, functools.partial):   # the function it wraps (every partial is "functools:partial")
        cell_fn = cell_fn.func
    name = getattr(cell_fn, "__qualname__", None) or type(cell_fn).__qualname__   # a callable object: its class
    return f"{getattr(cell_fn, '__module__', None) or type(cell_fn).__module__}:{name}"


def _previous_rows(path: Path, cell_fn_name: str) -> dict[str, dict]:
    """The rows of an existing table by cell id. A table that is not a sweep table (no
    ``cell_id`` / ``status`` columns), or whose rows another cell function computed (its
    columns are other metrics), is refused: the sweep would skip cells it never ran or
    overwrite the file."""
    if not path.is_file():
        return {}
    frame = read_table(path)
    missing = [c for c in ("cell_id", "status") if c not in frame.columns]
    if missing:
        raise DatasetError(f"{path}: not a voxslam sweep table (no {' / '.join(missing)} column); move it away or "
                           "set another 'table' (or 'out') in the spec")
    if "cell_fn" in frame.columns:   # tables written before the column existed were run_cell's
        others = sorted({str(v) for v in frame["cell_fn"].dropna()} - {cell_fn_name})
        if others:
            raise VoxslamError(f"{path}: its rows were computed by the cell function {others[0]}, this sweep runs "
                               f"{cell_fn_name}; one table would mix their columns and skip cells the other "
                               "function ran. Pass that function (Python: cell_fn= to plan() / sweep(); CLI: --cell), "
                               "or set another 'table' (or 'out') in the spec, or move the table away")
    return _one_row_per_cell(path, frame.to_dict("records"))


def _one_row_per_cell(path: Path, records: list[dict]) -> dict[str, dict]:
    """The rows by cell id. A cell id on several lines (tables merged by hand: a sweep writes
    one row per cell) keeps its ``ok`` row over ``failed`` ones, with a warning; two ``ok``
    rows of one id that disagree are refused (which one is the result is not for the sweep to
    guess)."""
    rows: dict[str, list[dict]] = {}
    for row in records:
        rows.setdefault(row["cell_id"], []).append(row)
    out, merged = {}, []
    for cid, same in rows.items():
        ok = [r for r in same if r.get("status") == "ok"]
        if len(ok) > 1 and any(not _same_row(ok[0], r) for r in ok[1:]):
            raise DatasetError(f"{path}: cell {cid} has {len(ok)} 'ok' rows that differ; a sweep writes one row "
                               "per cell (the table looks merged by hand): keep one of them and run again")
        out[cid] = ok[0] if ok else same[-1]
        if len(same) > 1:
            merged.append(cid)
    if merged:
        warnings.warn(f"{path}: {len(merged)} cell id(s) appear on more than one row (first: {merged[0]}); each "
                      "keeps its 'ok' row (else its last), and the table is written back with one row per cell",
                      DatasetWarning, stacklevel=3)
    return out


def _same_row(a: dict, b: dict) -> bool:
    """Whether two table rows hold the same values (NaN equal to NaN; timing columns aside)."""
    keys = {k for k in set(a) | set(b) if k not in TIMING_COLUMNS and not k.startswith(TIMING_PREFIXES)}
    return all(a.get(k) == b.get(k) or (_is_nan(a.get(k)) and _is_nan(b.get(k))) for k in keys)


def _is_nan(value) -> bool:
    return isinstance(value, float) and value != value


def plan(spec, *, retry_failed: bool = True, progress: bool = True, cell_fn=None, simulate: bool = True
         ) -> tuple[SweepSpec, list[Cell], list[Cell]]:
    """``(spec, all cells, cells still to run by cell_fn)`` without running anything (with
    ``simulate=False`` not even generating the built-in sequence: its cells are then to run)."""
    spec, cells, todo, _ = _plan(spec, retry_failed=retry_failed, progress=progress, cell_fn=cell_fn,
                                 simulate=simulate)
    return spec, cells, todo


def _plan(spec, *, retry_failed: bool, progress: bool, cell_fn, simulate: bool = True):
    """:func:`plan` and the table's rows it read (by cell id), so a sweep reads the table once."""
    spec = load_spec(spec)
    cells = spec.cells(progress=progress, simulate=simulate)
    if cell_fn is None or cell_fn is run_cell:   # the pipeline: settings the method ignores are said
        _warn_unused_settings(spec, cells)
    previous = _previous_rows(spec.table_path, cell_function_name(cell_fn))
    skip = {"ok"} if retry_failed else {"ok", "failed"}
    todo = [c for c in cells if previous.get(c.cell_id, {}).get("status") not in skip]
    return spec, cells, todo, previous


def _warn_unused_settings(spec: SweepSpec, cells: list[Cell]) -> None:
    """A :class:`ConfigWarning` per setting the cells' method ignores (as ``voxslam run`` says
    them, :func:`~voxslam.core.config.unused_settings`): a grid over ``thesis.*`` keys under the
    default method would give identical rows."""
    seen: set[str] = set()
    checked: set[tuple[str, bool]] = set()
    for cell in cells:
        key = (json.dumps(cell.config, sort_keys=True), cell.noise)   # datasets and seeds share a config
        if key in checked:
            continue
        checked.add(key)
        config = cell.resolved_config()
        for line in [*unused_settings(config, noise=cell.noise), *doubtful_settings(config)]:
            if line not in seen:
                seen.add(line)
                warnings.warn(f"{spec.source}: {line}", ConfigWarning, stacklevel=4)


def _client_for(client, scheduler):
    if client is not None and scheduler is not None:
        raise ConfigError("pass either client or scheduler, not both")
    if scheduler is None:
        return client, False
    from distributed import Client

    hint = "check the address (tcp://HOST:8786) or start one with `dask scheduler`"
    try:
        _check_greeting(scheduler)
        return Client(scheduler, timeout=CONNECT_TIMEOUT), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise VoxslamError(f"cannot connect to the Dask scheduler {scheduler!r} ({type(exc).__name__}: {exc}); "
                           f"{hint}") from None
    except _NotDask as exc:
        raise VoxslamError(f"{scheduler!r} is not a Dask scheduler: {exc} (the dashboard's port, 8787, or another "
                           f"service?); {hint}") from None


class _NotDask(Exception):
    pass


def _check_greeting(scheduler: str) -> None:
    """Before ``distributed.Client`` (which waits for ever on a server that never answers its
    handshake, and fails on an allocation of exabytes when one answers in another protocol):
    a plain ``tcp://`` address must greet a new connection as a Dask scheduler does. Raises
    :class:`_NotDask`, or the ``OSError`` of a failed connection; other protocols pass."""
    from distributed.comm.addressing import parse_address, parse_host_port

    protocol, location = parse_address(scheduler)
    if protocol != "tcp":
        return
    host, port = parse_host_port(location)
    with socket.create_connection((host, port), timeout=GREETING_TIMEOUT_S) as sock:
        sock.settimeout(GREETING_TIMEOUT_S)
        head = b""
        try:
            while len(head) < 8:
                chunk = sock.recv(8 - len(head))
                if not chunk:
                    raise _NotDask("it closed the connection without a word")
                head += chunk
        except socket.timeout:
            raise _NotDask(f"it said nothing in {GREETING_TIMEOUT_S:g} s") from None
    length = struct.unpack("<Q", head)[0]
    if not 0 < length <= MAX_GREETING_BYTES:
        raise _NotDask(f"it answered in another protocol ({head!r})")


@contextlib.contextmanager
def _table_lock(out_dir: Path):
    """One sweep at a time per output folder (a second writer would drop the other's rows)."""
    lock = out_dir / ".sweep.lock"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            break
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and _alive(pid):
                raise VoxslamError(f"{out_dir}: another sweep (process {pid}) is writing this table; wait for it "
                                   f"or use another 'out' folder (remove {lock} if that process is gone)") from None
            lock.unlink(missing_ok=True)  # stale: its process has ended
    else:  # pragma: no cover - lost a race twice
        raise VoxslamError(f"{out_dir}: cannot take the sweep lock {lock}")
    try:
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep(spec, *, workers: int | None = None, client=None, scheduler: str | None = None, cell_fn=None,
          threads: int | None = None, retry_failed: bool = True, progress: bool = True,
          flush_every_s: float = 2.0) -> SweepResult:
    """Run a parameter sweep and return its table.

    Args:
        spec: a YAML path, a mapping (see :mod:`voxslam.sweeps.spec`) or a :class:`SweepSpec`.
        workers: local processes (default: the spec's ``workers``, else the number of
            cores); ``0`` runs the cells in this process. Ignored on Dask.
        client: a ``dask.distributed.Client``: run the cells on its cluster.
        scheduler: a Dask scheduler address (``tcp://host:8786``): connect, run, disconnect.
        cell_fn: ``cell_fn(cell) -> dict`` of metrics, picklable (default
            :func:`~voxslam.sweeps.cells.run_cell`, i.e. ``pipeline.run``).
        threads: threads per worker process for Open3D (TBB) and, locally, OpenMP/BLAS
            (default 1: runs are then reproducible and a table does not depend on the
            worker count or the backend; 0 = uncapped).
        retry_failed: run cells whose earlier row failed again.
        progress: tqdm bar over cells (and the simulator's bar if it must generate data).
        flush_every_s: rewrite the table at most this often while cells finish.
    """
    started = time.perf_counter()
    spec = load_spec(spec)
    check_output_root(spec.out_dir, option="the sweep spec's 'out'")
    with _table_lock(spec.out_dir):
        return _sweep_locked(spec, started, workers=workers, client=client, scheduler=scheduler, cell_fn=cell_fn,
                             threads=threads, retry_failed=retry_failed, progress=progress,
                             flush_every_s=flush_every_s)


def _sweep_locked(spec: SweepSpec, started: float, *, workers, client, scheduler, cell_fn, threads, retry_failed,
                  progress, flush_every_s) -> SweepResult:
    spec, cells, todo, rows = _plan(spec, retry_failed=retry_failed, progress=progress, cell_fn=cell_fn)
    fn_name = cell_function_name(cell_fn)
    cell_fn = cell_fn or run_cell
    out_dir = spec.out_dir
    _write_spec_copy(out_dir, spec)
    order = [c.cell_id for c in cells]
    in_order = set(order)
    param_keys = spec.swept_keys
    state = {"last_flush": time.monotonic(), "failed": 0, "dirty": False}

    def flush() -> None:
        in_spec = [rows[cid] for cid in order if cid in rows]
        rest = [row for cid, row in rows.items() if cid not in in_order]
        write_table(rows_to_frame(in_spec + rest, param_keys), spec.table_path)
        state["last_flush"], state["dirty"] = time.monotonic(), False

    bar = _bar(len(todo), progress, spec.name)

    code = code_version()

    def on_outcome(cell: Cell, outcome: dict) -> None:
        rows[cell.cell_id] = {**make_row(cell.columns(), outcome, config=cell.config, out_dir=out_dir),
                              "code_version": code, "cell_fn": fn_name}
        state["dirty"] = True
        if outcome["status"] != "ok":
            state["failed"] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{state['failed']} failed" if state["failed"] else "")
        if time.monotonic() - state["last_flush"] >= flush_every_s:
            flush()

    client, own_client = _client_for(client, scheduler)
    try:
        if client is not None:
            run_dask(todo, cell_fn, on_outcome, client=client, threads=1 if threads is None else threads)
        else:
            n = spec.workers if workers is None else workers
            n = (os.cpu_count() or 1) if n is None else int(n)
            if n <= 0:
                run_serial(todo, cell_fn, on_outcome)
            elif todo:
                run_local(todo, cell_fn, on_outcome, workers=min(n, len(todo)), threads=threads)
    finally:
        if bar is not None:
            bar.close()
        flush()  # always: also re-orders earlier rows by the current spec
        if own_client:
            client.close()
    table = read_table(spec.table_path)
    return SweepResult(table=table, path=spec.table_path, cells=len(cells), ran=len(todo),
                       skipped=len(cells) - len(todo), failed=state["failed"], elapsed_s=time.perf_counter() - started,
                       cell_ids=tuple(order))


def code_version() -> str:
    """The voxslam version plus the git commit of its source tree (``+dirty`` with local edits).

    For reading only: the cell ids carry their own code version (a digest of the source files,
    :func:`~voxslam.sweeps.spec.code_digest`), which also sees edits this ``+dirty`` hides.
    """

    root = Path(__file__).resolve().parent.parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                "voxslam"], capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{commit}{'.dirty' if dirty else ''}" if commit else __version__


def _bar(total: int, enabled: bool, name: str):
    if not enabled or total == 0:
        return None

    return ProgressBar(total, f"sweep {name}", "cell")


#: the spec as last run, in the sweep's ``out`` folder (not ``spec.yaml``: a user's own spec kept
#: in its ``out`` folder, e.g. with ``out: .``, is never written over)
SPEC_COPY = "spec_as_run.yaml"


def _write_spec_copy(out_dir: Path, spec: SweepSpec) -> Path:
    """Write :data:`SPEC_COPY` in ``out_dir``; a different spec's copy already there (another
    spec sharing ``out``, or this one edited: its rows stay in the table) is kept first as
    ``spec_as_run-<its 8-hex digest>.yaml``, so every spec the table holds rows of stays on disk."""
    path, text = out_dir / SPEC_COPY, _spec_yaml(spec)
    try:
        old = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        old = None
    if old is not None and _spec_body(old) != _spec_body(text):
        keep = path.with_name(f"{path.stem}-{hashlib.sha256(_spec_body(old).encode()).hexdigest()[:8]}.yaml")
        if not keep.exists():
            atomic_write_text(keep, old)
    atomic_write_text(path, text)
    return path


def _spec_body(text: str) -> str:
    """A spec copy without its header line (which names where the spec was read from)."""
    return text.split("\n", 1)[-1]


def _spec_yaml(spec: SweepSpec) -> str:
    header = f"# sweep spec as run (from {spec.source}); relative paths are relative to the working directory\n"
    return header + dump_yaml(json.loads(json.dumps(spec.to_dict())))
