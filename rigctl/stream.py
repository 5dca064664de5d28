"""Streaming acquisition blocks into the HDF5 run file (docs/runfile.md).

Acquisition runs in its own thread and hands :class:`~rigctl.blocks.Block`
objects to :meth:`RunWriter.put`; a writer thread takes them from a bounded
queue and appends them to the run file.  Segments and events go through the
same queue, so what is recorded keeps the order it happened in.

How the file survives a crash
-----------------------------
* Every dataset and attribute is created up front
  (:func:`identify.runfile.create_run_group`, plus what the plan kind's
  ``prepare`` hook adds, e.g. an impact test's FRF points), then the file
  switches to SWMR mode (``libver="latest"``) and is only appended to,
  written into and flushed.
* Results made during the run (a point's FRFs) go through the same queue
  (:meth:`RunWriter.write_result`) into the datasets ``prepare`` made, and
  are flushed and fsync-ed at once.
* The chunk is the flush unit: samples are buffered in memory and written
  to HDF5 a whole chunk at a time, then flushed (a compressed chunk flushed
  half full would be rewritten on the next flush).  ``chunk_rows`` defaults
  to the largest power of two that fills in 0.4 s at the run's sample rate,
  so a chunk completes before the 0.5 s flush deadline; when data come
  slower than that, the pending rows are written and flushed anyway at
  the deadline (``flush_interval_s``).
* Each chunk is written in two steps: the channels, flush, then the
  sample counter, flush.  So a counter row on disk always has its samples
  on disk, even when the process dies in the middle of a flush.
* The segments and events tables are flushed with the samples; a segment
  is written when it begins (``last_sample = -1``, open) and completed in
  place when it ends, so a crash keeps the open segment.
* After ``kill -9`` the file opens with h5py; every flushed sample and its
  counter are there and consistent, and the run has no ``complete``
  attribute, so :func:`identify.runfile.read_run` reports it incomplete.
  (Such a file still carries HDF5's "open for writing" flag: open it with
  ``h5py.File(path, "r", swmr=True)``, as every reader here does, or make it
  a normal file with ``rigctl recover`` (or ``h5clear -s``) before a plain open.)
* Closing reopens the file ``r+`` to write the end mark; a reader holding
  the file with a lock delays that by at most ``finish_timeout_s`` (then it
  is written without the lock).  ``rigctl monitor`` reads without a lock.
  The OS keeps written pages through ``kill -9``; for power loss the file
  descriptor is also ``fsync``-ed about once a second (``fsync_interval_s``).

Nothing is dropped silently
---------------------------
* A block whose ``first_sample`` is not where the previous one ended is a
  **gap** (or an overlap when it starts earlier): its samples are written
  with their true counters (the counter jumps, the data are never spliced),
  a ``gap`` event goes into the file and the writer records an error.
* When the queue stays full for ``put_timeout_s`` (the writer cannot keep
  up), :meth:`RunWriter.put` raises :class:`Overflow`; the writer records an
  ``overflow`` event naming the lost samples and an error.  The next block
  then also shows as a gap.
* A run with errors ends with ``complete = False`` and an ``end`` event
  giving the errors, and :meth:`RunWriter.close` raises :class:`StreamError`.

One writer, and a full disk
---------------------------
* :meth:`RunWriter.start` takes the run file's write lock
  (:mod:`rigctl.runlock`, a sidecar ``RUN.h5.lock``) before it touches the
  file: a second writer gets :class:`StreamError` naming the first (pid,
  host).  ``mode="w"`` (``--overwrite``) builds the new file under a
  temporary name and renames it over the old one only once the run is
  created and flushed, so a failed start leaves the old file as it was.
* Before each chunk is written the free space of the file system is
  checked: when fewer than ``reserve_bytes`` (default 1 MiB,
  ``RIGCTL_DISK_RESERVE_BYTES``) would be left, the writer stops taking
  samples (``disk_full`` event, an error, :meth:`put` raises) but still
  closes the file cleanly in the reserve, so it ends ``complete = False``
  with every sample up to there.  At start, less free space than the
  reserve refuses the run before a file is created.
* A write or flush that fails anyway (another program filled the disk,
  I/O error) is fatal at once: the writer thread stops, tells ``on_error``
  with a one-line reason, tries one ``close`` and never touches the file
  again; the file keeps every sample of the last good flush.  HDF5 cannot
  always shut down after such a failure (it crashed the interpreter at
  exit), so :func:`hdf5_state_lost` then says so and ``rigctl`` leaves
  with ``os._exit``.
* Fault switch for tests: ``fail_after_bytes`` (or the environment
  variable ``RIGCTL_FAULT_WRITE_LIMIT_BYTES``) makes the writer fail with
  ``ENOSPC`` once that many sample bytes were handed to HDF5.

Example::

    w = RunWriter("run.h5", specs, sample_rate_hz=51200, plan=plan.to_dict(),
                  instruments={"generator": idn, ...})
    w.start()
    w.begin_segment(0, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    for block in acquisition:          # rigctl.blocks.Block
        w.put(block)
    w.end_segment(achieved_level=19.8)
    w.close(complete=True)             # finish_run: n_samples, complete=True
"""

from __future__ import annotations

import errno
import getpass
import math
import os
import queue
import re
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from identify.runfile import (
    ChannelSpec,
    append_rows,
    create_run_group,
    event_row,
    finish_run,
    segment_record,
    utc_now_iso,
)

from . import runlock
from .blocks import Block

__all__ = ["RunWriter", "StreamError", "Overflow", "StreamSummary", "software_version",
           "default_chunk_rows", "hdf5_state_lost", "free_space_problem"]

#: Environment variable of the fault switch: fail with ENOSPC after this many sample bytes.
FAULT_ENV = "RIGCTL_FAULT_WRITE_LIMIT_BYTES"
#: Environment variable overriding the free space kept in reserve [bytes].
RESERVE_ENV = "RIGCTL_DISK_RESERVE_BYTES"
#: Free space the writer keeps to close the file cleanly when the disk fills [bytes].
DEFAULT_RESERVE_BYTES = 1 << 20

# Run files a RunWriter of this process is writing (the file lock is per process).
_writing: set[str] = set()
_writing_guard = threading.Lock()

# h5py objects of files whose close failed: kept alive, because freeing them
# makes HDF5 retry the failed writes (tracebacks from __dealloc__).
_lost: list = []


def hdf5_state_lost() -> bool:
    """True once a run file could not be closed after a write error: HDF5 may
    then crash while it shuts down, so the process should end with ``os._exit``."""
    return bool(_lost)


def _env_int(name, default):
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        return int(float(text))
    except ValueError:
        raise StreamError(f"environment variable {name}={text!r}: expected a number of bytes") from None


def _free_bytes(folder) -> int | None:
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return None
    return int(st.f_bavail) * int(st.f_frsize)


def free_space_problem(path, reserve_bytes=None) -> str | None:
    """A one-line reason when the file system of ``path`` has less free
    space than the writer's reserve, else None."""
    reserve = _env_int(RESERVE_ENV, DEFAULT_RESERVE_BYTES) if reserve_bytes is None else int(reserve_bytes)
    folder = Path(path).parent
    free = _free_bytes(folder if str(folder) else ".")
    if reserve > 0 and free is not None and free < reserve:
        return (f"{Path(path).parent}: disk full ({free} bytes free; a run file needs at "
                f"least {reserve} free to start)")
    return None


def describe_write_error(exc: BaseException) -> str:
    """A short reason for a failed write: HDF5 messages carry the OS error
    deep inside a long text."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    m = re.search(r"errno = (\d+)", text)
    if code is None and m:
        code = int(m.group(1))
    if code == errno.ENOSPC or "No space left" in text:
        return "no space left on device"
    if code == errno.EDQUOT:
        return "disk quota exceeded"
    if code == errno.EFBIG:
        return "file too large for this file system"
    if code is not None and code in errno.errorcode:
        return os.strerror(code).lower()
    m = re.search(r"error message = '([^']*)'", text)
    if m:
        return m.group(1)
    first = text.splitlines()[0] if text else type(exc).__name__
    return first[:200]

#: Longest a flushed-data horizon may lag the acquisition [s].
FLUSH_INTERVAL_S = 0.5
#: A chunk should fill within this share of the flush interval at the nominal rate.
_CHUNK_FILL = 0.8


class StreamError(RuntimeError):
    """The stream lost or could not write samples; the run ended with an error."""

    #: what the writer did, when raised by :meth:`RunWriter.close`
    summary: StreamSummary | None = None


class Overflow(StreamError):
    """The writer did not keep up: the queue stayed full and a block was refused."""


class DiskFull(StreamError):
    """The file system is (nearly) full: the writer stopped taking samples."""


def software_version() -> str:
    """``rigctl <version>`` of the installed package."""
    try:
        from importlib.metadata import version
        v = version("finrig")
    except Exception:  # not installed: the source tree's version
        from identify import __version__ as v
    return f"rigctl {v}"


def _login() -> str:
    try:
        return getpass.getuser()
    except Exception:   # no login name in this environment
        return ""


def default_chunk_rows(sample_rate_hz: float, flush_interval_s: float = FLUSH_INTERVAL_S) -> int:
    """Largest power of two of rows that fills within 80 % of the flush interval,
    clamped to 256 .. 65536."""
    target = max(1.0, float(sample_rate_hz) * flush_interval_s * _CHUNK_FILL)
    rows = 1 << int(math.floor(math.log2(target)))
    return int(min(65536, max(256, rows)))


@dataclass
class StreamSummary:
    """What :meth:`RunWriter.close` reports."""

    path: str
    run: str
    samples: int              # rows written per channel
    blocks: int
    status: str               # "complete", "aborted" (closed with complete=False) or "error"
    errors: list[str] = field(default_factory=list)
    events: int = 0
    segments: int = 0
    flushes: int = 0
    max_queue: int = 0        # most items that waited in the queue
    overload_blocks: dict[str, int] = field(default_factory=dict)
    first_counter: int | None = None


_BLOCK, _SEG_BEGIN, _SEG_END, _EVENT, _STOP, _RESULT = range(6)


class RunWriter:
    """Write one run of a run file from a stream of blocks, in a thread of its own.

    Parameters
    ----------
    path : run file; created (``mode="w-"``: refused if it exists, ``"w"``:
        replaced, ``"a"``: a new run added to an existing run file).
    channel_specs : list of :class:`identify.runfile.ChannelSpec`; every
        block must carry exactly these channel names.
    sample_rate_hz : sample rate of every channel.
    run : run name under ``/runs``.
    plan, instruments, sensors : JSON-able metadata (a plan object with
        ``to_dict()`` is converted); ``sensors`` holds the calibrations.
    operator, host : default to the login name and the host name.
    arm_length_m, start_time : run attributes (start time defaults to now, UTC).
    first_sample : counter the first block must start at; None accepts
        whatever the first block says.
    chunk_rows : HDF5 chunk = flush unit (default :func:`default_chunk_rows`).
    queue_blocks : queue capacity (items).
    put_timeout_s : how long :meth:`put` waits for room before :class:`Overflow`.
    flush_interval_s : longest time between flushes while data are pending.
    fsync_interval_s : ``os.fsync`` at most this often (None: never).
    on_error : called (from the writer thread) with the message of each error
        as it is detected, e.g. to abort the drive at once.
    reserve_bytes : free space kept to close the file cleanly when the disk
        fills (default ``RIGCTL_DISK_RESERVE_BYTES`` or 1 MiB; 0: no check).
    fail_after_bytes : fault switch for tests (default
        ``RIGCTL_FAULT_WRITE_LIMIT_BYTES``): writes fail with ENOSPC once this
        many sample bytes were written.
    prepare : called with the new run's h5py group before the file switches
        to SWMR: the only moment a plan kind can create the datasets its
        results go into (e.g. an impact test's FRF points), which
        :meth:`write_result` then fills while the run streams.
    """

    def __init__(self, path, channel_specs, *, sample_rate_hz, run="run001", plan=None,
                 instruments=None, sensors=None, operator=None, host=None, arm_length_m=None,
                 start_time=None, mode="w-", first_sample=0, chunk_rows=None,
                 queue_blocks=256, put_timeout_s=1.0, flush_interval_s=FLUSH_INTERVAL_S,
                 fsync_interval_s=1.0, finish_timeout_s=2.0, on_error=None,
                 reserve_bytes=None, fail_after_bytes=None, prepare=None):
        if mode not in ("w-", "w", "a"):
            raise ValueError(f"mode {mode!r}: expected 'w-', 'w' or 'a'")
        specs = list(channel_specs)
        if not specs:
            raise ValueError("no channels to record")
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"channel names repeat: {names}")
        if not float(sample_rate_hz) > 0:
            raise ValueError(f"sample_rate_hz {sample_rate_hz!r} must be > 0")
        self.path = Path(path)
        self.run = str(run)
        self.specs: list[ChannelSpec] = specs
        self.names = names
        self.sample_rate_hz = float(sample_rate_hz)
        self.chunk_rows = int(chunk_rows or default_chunk_rows(self.sample_rate_hz, flush_interval_s))
        if self.chunk_rows < 1:
            raise ValueError(f"chunk_rows {chunk_rows!r} must be >= 1")
        if hasattr(plan, "to_dict"):
            plan = plan.to_dict()
        self._meta = dict(plan=plan, instruments=instruments, sensors=sensors,
                          operator=_login() if operator is None else operator,
                          host=socket.gethostname() if host is None else host,
                          arm_length_m=arm_length_m, start_time=start_time or utc_now_iso())
        self._mode = mode
        self._prepare = prepare
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_blocks))
        self.put_timeout_s = float(put_timeout_s)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync_interval_s = fsync_interval_s
        self.finish_timeout_s = float(finish_timeout_s)
        self.on_error = on_error
        self.reserve_bytes = (_env_int(RESERVE_ENV, DEFAULT_RESERVE_BYTES) if reserve_bytes is None
                              else int(reserve_bytes))
        self.fail_after_bytes = (_env_int(FAULT_ENV, None) if fail_after_bytes is None
                                 else int(fail_after_bytes))
        self._bytes_written = 0
        self._row_bytes = sum(np.dtype(s.dtype).itemsize for s in specs) + 8   # + the counter
        self._run_lock = None
        self._disk_full = None                # message once the writer stopped for lack of space
        self._rows_lost = 0                   # rows refused after the disk filled
        self._rows_flushed = 0

        # producer side (any thread calling put/event/...)
        self._lock = threading.Lock()
        self._overflows: list[tuple] = []    # (first_sample, n, t_wall), written by the writer
        self._seg_open = None
        self._started = False
        self._closed = False
        self._summary: StreamSummary | None = None
        self._t0_wall = time.time()

        # writer side
        self._thread: threading.Thread | None = None
        self._fatal: BaseException | None = None
        self._fatal_msg = ""
        self._errors: list[str] = []
        self._file = None
        self._group = None
        self._expected = None if first_sample is None else int(first_sample)
        self._first_counter = None
        self._rows_written = 0                # rows in the datasets (per channel)
        self._pending: list[tuple[np.ndarray, dict]] = []  # (counters, {name: samples})
        self._pending_rows = 0
        # (row, counter) where the current contiguous stretch of counters began
        self._stretch = (0, None if first_sample is None else int(first_sample))
        self._tables_dirty = False
        self._last_flush = time.monotonic()
        self._last_fsync = time.monotonic()
        self._n_blocks = 0
        self._n_events = 0
        self._n_segments = 0
        self._n_flushes = 0
        self._max_queue = 0
        self._overloaded: set[str] = set()
        self._overload_blocks = {n: 0 for n in names}
        self._open_seg_row = None             # (row in the segments table, its segment_record arguments)
        self._deferred: list[tuple] = []      # control items waiting for the first block

    # ------------------------------------------------------------ life cycle

    def __enter__(self):
        if not self._started:
            self.start()
        return self

    def __exit__(self, exc_type, exc, tb):
        if not self._closed:
            self.close(complete=exc_type is None, raise_on_error=exc_type is None)
        return False

    def start(self) -> "RunWriter":
        """Take the write lock, create the file and the run (in the calling
        thread, so a bad path raises here), switch to SWMR and start the
        writer thread.  On failure nothing new is left on disk."""
        if self._started:
            raise RuntimeError("RunWriter already started")
        key = os.path.realpath(self.path)
        with _writing_guard:
            if key in _writing:
                raise StreamError(f"{self.path} is being written by another RunWriter of this "
                                  f"process (pid {os.getpid()})")
            _writing.add(key)
        self._key = key
        try:
            self._run_lock = runlock.acquire(self.path)
        except runlock.RunLocked as exc:
            self._unregister()
            raise StreamError(str(exc)) from None
        except OSError as exc:
            self._unregister()
            raise StreamError(f"{self.path}: cannot create the lock file "
                              f"{runlock.lock_path(self.path).name} ({exc.strerror or exc})") from None
        try:
            self._create()
        except BaseException:
            self._run_lock.release()
            self._run_lock = None
            self._unregister()
            raise
        self._started = True
        self._thread = threading.Thread(target=self._run, name=f"RunWriter[{self.path.name}]",
                                        daemon=True)
        self._thread.start()
        return self

    def _unregister(self):
        with _writing_guard:
            _writing.discard(getattr(self, "_key", None))

    def _create(self):
        import h5py

        if self._mode == "w-" and self.path.exists():
            raise StreamError(f"{self.path}: cannot create the run file (it exists)")
        problem = free_space_problem(self.path, self.reserve_bytes)
        if problem:
            raise StreamError(problem)
        runlock.remove_left_overs(self.path)
        # --overwrite: the old file stays until the new run is created and flushed.
        if self._mode == "w":
            target = self.path.with_name(f".{self.path.name}.new-{os.getpid()}")
            new_file = True
        else:
            target = self.path
            new_file = self._mode == "w-" or not self.path.exists()
        try:
            f = h5py.File(target, "w" if self._mode == "w" else self._mode, libver="latest")
        except (OSError, FileExistsError) as exc:
            mine = new_file and not isinstance(exc, FileExistsError)
            self._discard(None, target if mine else None)
            raise StreamError(f"{self.path}: cannot create the run file "
                              f"({describe_write_error(exc)})") from None
        self._file = f
        try:
            m = self._meta
            self._group = create_run_group(
                f, self.run, self.specs, sample_rate_hz=self.sample_rate_hz,
                start_time=m["start_time"], software_version=software_version(), plan=m["plan"],
                instruments=m["instruments"], sensors=m["sensors"], arm_length_m=m["arm_length_m"],
                operator=m["operator"], host=m["host"], chunk_rows=self.chunk_rows)
            # Handles looked up once: a group lookup under SWMR costs about a millisecond.
            self._datasets = [(spec, self._group["channels"][spec.name]) for spec in self.specs]
            self._counter_ds = self._group["sample_counter"]
            self._segments_ds = self._group["segments"]
            self._events_ds = self._group["events"]
            if self._prepare is not None:
                self._prepare(self._group)
            f.swmr_mode = True
            self._t0_wall = time.time()
            self._last_flush = self._last_fsync = time.monotonic()
            self._append_event(self._t0_wall, 0, "start", f"{software_version()} streaming at "
                                                           f"{self.sample_rate_hz:g} Hz")
            self._flush(force_fsync=True)
            if target != self.path:
                os.replace(target, self.path)
        except Exception as exc:
            self._file = None
            self._discard(f, target if new_file else None)
            raise StreamError(f"{self.path}: cannot set up run {self.run!r} for streaming "
                              f"({describe_write_error(exc)})") from None

    def _discard(self, f, path):
        """Close ``f`` after a failed start and remove ``path`` (a file this writer created)."""
        self._datasets, self._counter_ds, self._segments_ds, self._events_ds = [], None, None, None
        self._group = None
        if f is not None:
            try:
                f.close()
            except Exception:
                _lost.append(f)
        if path is not None:
            try:
                os.unlink(path)
            except OSError:
                pass

    # ------------------------------------------------------------ producer API

    @property
    def error(self) -> str | None:
        """The first error recorded so far (gap, overflow, write failure), or None."""
        if self._fatal is not None and not self._errors:
            return self._fatal_msg
        return self._errors[0] if self._errors else None

    @property
    def errors(self) -> list[str]:
        out = list(self._errors)
        if self._fatal is not None:
            out.append(self._fatal_msg)
        return out

    @property
    def samples_written(self) -> int:
        """Rows written to the datasets so far (flushed or about to be)."""
        return self._rows_written

    def put(self, block: Block) -> None:
        """Queue one block.  Raises :class:`Overflow` when the queue stays full
        for ``put_timeout_s`` (the block is then NOT written, and the file
        says so), :class:`StreamError` when the writer has failed."""
        self._check_open()
        if self._disk_full is not None:
            raise DiskFull(self._disk_full)
        n = self._validate(block)
        if n == 0:
            return
        try:
            self._queue.put((_BLOCK, block), timeout=self.put_timeout_s)
        except queue.Full:
            with self._lock:
                self._overflows.append((int(block.first_sample), n, float(block.t_wall)))
            raise Overflow(f"{self.path}: the writer fell {self._queue.maxsize} items behind for "
                           f"{self.put_timeout_s:g} s; block of {n} samples from sample "
                           f"{int(block.first_sample)} was not written") from None

    def begin_segment(self, index: int, kind: str, *, frequency_hz=math.nan, target_level=math.nan,
                      level_units: str = "", sample: int | None = None) -> None:
        """Open a segment at acquisition counter ``sample`` (default: the
        first sample of the next block put).  The row is in the file at once,
        open (``last_sample = -1``), so a crash keeps it."""
        self._check_open()
        with self._lock:
            if self._seg_open is not None:
                raise RuntimeError(f"segment {self._seg_open} is still open; end it first")
            self._seg_open = int(index)
        self._control((_SEG_BEGIN, int(index), str(kind), float(frequency_hz), float(target_level),
                       str(level_units), sample))

    def end_segment(self, *, achieved_level=math.nan, sample: int | None = None) -> None:
        """Close the open segment at acquisition counter ``sample`` (inclusive;
        default: the last sample put so far) with the level achieved."""
        self._check_open()
        with self._lock:
            if self._seg_open is None:
                raise RuntimeError("no segment is open")
            self._seg_open = None
        self._control((_SEG_END, float(achieved_level), sample))

    def event(self, kind: str, message: str = "", *, sample: int | None = None,
              time_s: float | None = None) -> None:
        """Record an event at acquisition counter ``sample`` (default: the
        next sample to be put), timed ``time_s`` (wall-clock seconds since the
        epoch; default now): a shutdown's events are stamped when each step
        happened, not when they reach the queue."""
        self._check_open()
        t = time.time() if time_s is None or not math.isfinite(time_s) else float(time_s)
        self._control((_EVENT, str(kind), str(message), sample, t))

    def write_result(self, write, what: str) -> None:
        """Queue ``write(run_group)``: the writer thread (the only one that
        touches the file) calls it in order with the samples and events, then
        flushes and fsyncs, so a SWMR reader sees the result at once and a
        crash after that keeps it.  ``write`` may only write into datasets
        that ``prepare`` created (SWMR cannot create any); it is told
        ``what`` (e.g. ``"FRF of p017"``) for the error line if it fails.
        Check the values before queuing: a TypeError/ValueError/KeyError
        from ``write`` is recorded as an error of the run, anything else (an
        I/O error) stops the writer as a failed sample write does."""
        self._check_open()
        try:
            self._queue.put((_RESULT, write, str(what)), timeout=max(self.put_timeout_s, 5.0))
        except queue.Full:
            raise Overflow(f"{self.path}: the writer is stuck; {what} could not be queued") from None

    def close(self, complete: bool = True, *, raise_on_error: bool = True,
              timeout_s: float | None = None) -> StreamSummary | None:
        """Drain the queue, write and flush everything, close the SWMR file,
        then reopen it ``r+`` and write ``n_samples`` and ``complete``
        (``complete`` is True only when asked for and no error occurred).

        Raises :class:`StreamError` after closing when errors were recorded
        (unless ``raise_on_error`` is False); the summary is in
        ``err.summary`` and :attr:`summary`.  A second call returns the
        first one's summary (None if that one did not get so far).
        """
        if self._closed:
            return self._summary
        if not self._started:
            raise RuntimeError("RunWriter was never started")
        self._closed = True
        thread = self._thread
        assert thread is not None  # started
        stop = (_STOP, bool(complete))
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while thread.is_alive():
            try:
                self._queue.put(stop, timeout=0.2)
                break
            except queue.Full:
                if deadline is not None and time.monotonic() > deadline:
                    break
        thread.join(timeout_s)
        if thread.is_alive():
            raise StreamError(f"{self.path}: the writer did not finish within {timeout_s} s")
        status = "error" if self.errors else ("complete" if complete else "aborted")
        if self._fatal is None:
            try:
                self._finish(status == "complete")
            except Exception as exc:   # the data are safe; only the end marker is missing
                self._errors.append(f"cannot mark the end of run {self.run!r} "
                                    f"({describe_write_error(exc)})")
                status = "error"
        if self._run_lock is not None:
            self._run_lock.release()
            self._run_lock = None
        self._unregister()
        s = StreamSummary(path=str(self.path), run=self.run, samples=self._rows_written,
                          blocks=self._n_blocks, status=status, errors=self.errors,
                          events=self._n_events, segments=self._n_segments,
                          flushes=self._n_flushes, max_queue=self._max_queue,
                          overload_blocks={k: v for k, v in self._overload_blocks.items() if v},
                          first_counter=self._first_counter)
        self._summary = s
        if s.errors and raise_on_error:
            err = StreamError(f"{self.path}: run {self.run!r} ended with errors: " + "; ".join(s.errors))
            err.summary = s
            raise err
        return s

    @property
    def summary(self) -> StreamSummary | None:
        return self._summary

    # ------------------------------------------------------------ producer helpers

    def _check_open(self):
        if not self._started:
            raise RuntimeError("RunWriter.start() was not called")
        if self._closed:
            raise RuntimeError("RunWriter is closed")
        if self._fatal is not None:
            raise StreamError(self._fatal_msg)

    def _validate(self, block: Block) -> int:
        data = block.data
        if set(data) != set(self.names):
            missing = sorted(set(self.names) - set(data))
            extra = sorted(set(data) - set(self.names))
            raise ValueError(f"block channels do not match the run: missing {missing}, unknown {extra}")
        n = None
        for name, x in data.items():
            m = int(np.shape(x)[0]) if np.ndim(x) == 1 else -1
            if m < 0:
                raise ValueError(f"block channel {name!r} is not 1-D (shape {np.shape(x)})")
            if n is not None and m != n:
                raise ValueError(f"block channel {name!r} has {m} samples, others {n}")
            n = m
        return n or 0

    def _control(self, item):
        try:
            self._queue.put(item, timeout=max(self.put_timeout_s, 5.0))
        except queue.Full:
            what = {_SEG_BEGIN: "begin_segment", _SEG_END: "end_segment", _EVENT: "event"}[item[0]]
            raise Overflow(f"{self.path}: the writer is stuck; {what} could not be queued") from None

    # ------------------------------------------------------------ writer thread

    def _run(self):
        try:
            while True:
                timeout = None
                if self._pending_rows or self._tables_dirty:
                    timeout = max(0.0, self._last_flush + self.flush_interval_s - time.monotonic())
                elif self._overflows:
                    timeout = 0.0
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is not None:
                    self._max_queue = max(self._max_queue, self._queue.qsize() + 1)
                    if item[0] == _STOP:
                        self._drain_overflows()
                        self._write_pending(all_rows=True)
                        self._end_event(item[1])
                        self._flush(force_fsync=True)
                        break
                    self._handle(item)
                self._drain_overflows()
                if (self._pending_rows or self._tables_dirty) and \
                        time.monotonic() - self._last_flush >= self.flush_interval_s:
                    if self._pending_rows:
                        self._write_pending(all_rows=True)   # a part chunk: the deadline wins
                    else:
                        self._flush()
        except BaseException as exc:  # disk full, I/O error, ...: stop writing at once
            fs = self.sample_rate_hz
            self._fatal_msg = (f"writing {self.path} failed: {describe_write_error(exc)}; the file "
                               f"keeps the {self._rows_flushed} samples "
                               f"({self._rows_flushed / fs:.2f} s) of the last good flush")
            self._fatal = exc
            self._pending, self._pending_rows = [], 0
            if self.on_error:
                try:
                    self.on_error(self._fatal_msg)
                except Exception:
                    pass
        finally:
            f, self._file = self._file, None
            if f is not None:
                # One close, from this thread only; if HDF5 cannot finish it, every
                # handle is kept alive: freeing one makes HDF5 retry the failed writes.
                try:
                    f.close()
                except Exception:
                    _lost.append((f, self._group, self._datasets, self._counter_ds,
                                  self._segments_ds, self._events_ds))

    def _error(self, message):
        self._errors.append(message)
        if self.on_error:
            try:
                self.on_error(message)
            except Exception:
                pass

    def _next_row(self):
        return self._rows_written + self._pending_rows

    def _row_of(self, counter):
        """Row index of acquisition counter ``counter`` within the current contiguous stretch."""
        row0, c0 = self._stretch
        if c0 is None:
            return row0
        return row0 + (int(counter) - c0)

    def _handle(self, item):
        kind = item[0]
        if kind == _BLOCK:
            self._handle_block(item[1])
        elif kind == _RESULT:
            self._handle_result(item[1], item[2])
        elif self._first_counter is None and self._expected is None:
            self._deferred.append(item)   # no counter -> row mapping before the first block
        else:
            self._handle_control(item)

    def _handle_control(self, item):
        kind = item[0]
        if kind == _SEG_BEGIN:
            _, index, skind, freq, target, units, sample = item
            first = self._next_row() if sample is None else self._row_of(sample)
            opened = dict(index=index, kind=skind, first=first, frequency_hz=freq,
                          target_level=target, level_units=units)
            pos = append_rows(self._segments_ds, [segment_record(**opened)]) - 1
            self._open_seg_row = (pos, opened)
            self._n_segments += 1
            self._tables_dirty = True
        elif kind == _SEG_END:
            _, achieved, sample = item
            if self._open_seg_row is None:
                return
            pos, opened = self._open_seg_row
            last = self._next_row() - 1 if sample is None else self._row_of(sample)
            self._segments_ds[pos] = segment_record(**opened, last=max(last, opened["first"] - 1),
                                                    achieved_level=achieved)
            self._open_seg_row = None
            self._tables_dirty = True
        elif kind == _EVENT:
            _, ekind, message, sample, t_wall = item
            row = self._next_row() if sample is None else self._row_of(sample)
            self._append_event(t_wall, row, ekind, message)

    def _handle_result(self, write, what):
        if self._disk_full is not None:
            self._error(f"{what} not written: {self._disk_full}")
            return
        try:
            write(self._group)
        except (TypeError, ValueError, KeyError) as exc:
            self._error(f"{what} not written ({type(exc).__name__}: {exc})")
        self._flush(force_fsync=True)

    def _append_event(self, t_wall, row, kind, message):
        append_rows(self._events_ds, [event_row(t_wall - self._t0_wall, row, kind, message)])
        self._n_events += 1
        self._tables_dirty = True

    def _handle_block(self, block: Block):
        first = int(block.first_sample)
        n = block.n_samples
        if self._disk_full is not None:
            self._rows_lost += n          # queued before put() began refusing
            return
        if self._first_counter is None:
            self._first_counter = first
            if self._expected is None:
                self._expected = first
                self._stretch = (0, first)
            if self._deferred:
                # Queued before the first block: they belong at its start.
                deferred, self._deferred = self._deferred, []
                for item in deferred:
                    self._handle_control(item)
        if first != self._expected:
            gap = first - self._expected
            row = self._next_row()
            if gap > 0:
                msg = (f"sample counter jumps from {self._expected - 1} to {first} at row {row}: "
                       f"{gap} samples missing")
            else:
                msg = (f"sample counter goes back from {self._expected - 1} to {first} at row {row}: "
                       f"{-gap} samples repeated")
            self._append_event(block.t_wall, row, "gap", msg)
            self._error(f"gap: {msg}")
            self._stretch = (row, first)
        counters = np.arange(first, first + n, dtype=np.uint64)
        self._pending.append((counters, block.data))
        self._pending_rows += n
        self._expected = first + n
        self._n_blocks += 1
        for name in self.names:
            flagged = bool(block.overload.get(name, False))
            if flagged:
                self._overload_blocks[name] += 1
                if name not in self._overloaded:
                    self._overloaded.add(name)
                    self._append_event(block.t_wall, self._next_row() - n, "overload",
                                       f"{name} over its range in the block from sample {first}")
            else:
                self._overloaded.discard(name)
        self._write_pending(all_rows=False)

    def _drain_overflows(self):
        if not self._overflows:
            return
        with self._lock:
            lost, self._overflows = self._overflows, []
        for first, n, t_wall in lost:
            msg = (f"queue full for {self.put_timeout_s:g} s: block of {n} samples from sample "
                   f"{first} was refused (samples {first}..{first + n - 1} lost)")
            self._append_event(t_wall, self._next_row(), "overflow", msg)
            self._error(f"overflow: {msg}")

    def _write_pending(self, all_rows: bool):
        """Write buffered rows: whole chunks (then flush), or everything."""
        if not self._pending_rows:
            return
        total = self._rows_written + self._pending_rows
        if all_rows:
            k = self._pending_rows
        else:
            k = (total // self.chunk_rows) * self.chunk_rows - self._rows_written
            if k <= 0:
                return
        need = k * self._row_bytes
        if self.reserve_bytes > 0:
            free = _free_bytes(self.path.parent)
            if free is not None and free - need < self.reserve_bytes:
                self._stop_disk_full(free)
                return
        if self.fail_after_bytes is not None and self._bytes_written + need > self.fail_after_bytes:
            raise OSError(errno.ENOSPC, f"No space left on device (fault switch {FAULT_ENV}="
                                        f"{self.fail_after_bytes})")
        self._bytes_written += need
        if len(self._pending) == 1:
            counters, data = self._pending[0]
        else:
            counters = np.concatenate([c for c, _ in self._pending])
            data = {name: np.concatenate([np.asarray(d[name]).reshape(-1) for _, d in self._pending])
                    for name in self.names}
        m = self._rows_written
        for spec, ds in self._datasets:
            x = np.asarray(data[spec.name]).reshape(-1)[:k].astype(spec.dtype, copy=False)
            ds.resize((m + k,))
            ds[m:m + k] = x
        # The counter goes last, after the samples are flushed: a counter row on
        # disk implies its samples are on disk, even if the process dies mid-flush.
        self._file.flush()
        self._counter_ds.resize((m + k,))
        self._counter_ds[m:m + k] = counters[:k]
        self._rows_written += k
        rest = self._pending_rows - k
        if rest:
            self._pending = [(counters[k:], {name: np.asarray(data[name]).reshape(-1)[k:]
                                             for name in self.names})]
        else:
            self._pending = []
        self._pending_rows = rest
        self._flush()

    def _stop_disk_full(self, free):
        """Stop taking samples while there is still room to close the file cleanly."""
        fs = self.sample_rate_hz
        self._rows_lost += self._pending_rows
        self._pending, self._pending_rows = [], 0
        self._disk_full = (f"{self.path}: disk full ({free} bytes free, {self.reserve_bytes} kept "
                           f"to close the file); recording stopped after {self._rows_written} "
                           f"samples ({self._rows_written / fs:.2f} s)")
        self._append_event(time.time(), self._rows_written, "disk_full", self._disk_full)
        self._error(self._disk_full)
        self._flush(force_fsync=True)

    def _flush(self, force_fsync=False):
        self._file.flush()
        self._rows_flushed = self._rows_written
        self._tables_dirty = False
        self._n_flushes += 1
        now = time.monotonic()
        self._last_flush = now
        if self.fsync_interval_s is not None and (force_fsync or now - self._last_fsync >= self.fsync_interval_s):
            try:
                handle = self._file.id.get_vfd_handle()
            except (TypeError, ValueError):   # a driver without a file descriptor
                handle = None
            if handle is not None:
                try:
                    os.fsync(handle)
                except OSError as exc:
                    # ENOSPC or EIO from fsync: the kernel could not write pages
                    # back and may have dropped them; the file is not what we wrote.
                    if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
                        raise
            self._last_fsync = now

    def _end_event(self, complete):
        if self._open_seg_row is not None:
            self._handle_control((_SEG_END, math.nan, None))
        errors = self.errors
        if errors:
            text = f"error: {len(errors)} problem(s): " + "; ".join(errors)
        else:
            text = "complete" if complete else "aborted"
        self._append_event(time.time(), self._next_row(), "end", text)

    def _finish(self, complete):
        import h5py

        deadline = time.monotonic() + self.finish_timeout_s
        while True:
            try:
                f = h5py.File(self.path, "r+")
                break
            except OSError as exc:
                if "lock" not in str(exc).lower():
                    raise
                if time.monotonic() > deadline:
                    # A reader holds the file (e.g. a viewer): the two attributes
                    # are written anyway; readers see them when they reopen.
                    f = h5py.File(self.path, "r+", locking=False)
                    break
                time.sleep(0.05)
        with f:
            finish_run(f["runs"][self.run], self._rows_written, complete=complete)
