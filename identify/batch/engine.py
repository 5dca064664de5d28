"""Submitting the runs to Dask and collecting them as they finish.

Dask is the scheduler; this module only decides what a task is, writes each
result the moment it arrives, and turns what Dask reports about a lost task
(``KilledWorker``: the worker running it died more often than the
scheduler's ``allowed-failures``) into a failure row.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..errors import RecordingError
from . import resume
from .progress import Progress
from .table import rows_of, write_table
from .tasks import failure, options_key, run_task, sha256_of


@dataclass
class Job:
    index: int
    path: str
    sha256: str


@dataclass
class Outcome:
    total: int
    ran: int = 0
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    table: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    elapsed_s: float = 0.0


#: Dask settings of the local cluster (scheduler, nannies and workers),
#: against Dask's defaults; each measured on 2 workers:
#:
#: - ``MALLOC_TRIM_THRESHOLD_`` unset: Dask's nanny sets it to 64 KiB before
#:   each worker starts, so that freed memory goes back to the system.  Set
#:   at all, it also fixes glibc's mmap threshold at 128 KiB (no longer
#:   dynamic): every numpy temporary above it (a 2 kHz channel of a few
#:   seconds) is a fresh mmap, zeroed page by page on first touch and
#:   unmapped when freed.  Measured: 8x the page faults of the same fit in
#:   a plain process and +0.25 s of CPU on a 0.55 s fit (+45 %).  Unset,
#:   the workers allocate as ``identify fit`` does.
#: - the worker's statistical profiler off: it samples the running task's
#:   stack every 10 ms on the worker's event loop (for the dashboard's
#:   profile page): about 1 % of a core while a task runs (measured
#:   0.03-0.06 s of CPU per fit where, on a loaded machine, a fit took 4 s).
#: - the event loops' "tick" every 100 ms, not 20 ms, and the system monitor
#:   every 2 s, not 0.5 s: both only watch (event-loop latency warnings, the
#:   dashboard's graphs), and an idle local cluster burnt 0.073 CPU s per
#:   second with the defaults against 0.037 with these -- CPU the fits
#:   share on the same cores.
LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "100ms",
    "distributed.admin.system-monitor.interval": "2s",
}


def local_cluster(workers: int | None):
    """One single-threaded worker process per core (the fits hold the GIL
    in Python loops, so threads would not run them in parallel).  Dask's
    nanny sets OMP/MKL/OPENBLAS_NUM_THREADS=1 in each worker before it
    starts (``distributed.nanny.pre-spawn-environ``); see
    :data:`LOCAL_CLUSTER_CONFIG` for what is changed from Dask's defaults."""
    import dask
    from dask.distributed import LocalCluster  # loads distributed's defaults first
    n = workers or os.cpu_count() or 1
    # The nanny reads the environment when it is made and hands the config
    # to the worker processes it (re)starts, so the setting lasts the
    # cluster's life.
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=40)


@contextlib.contextmanager
def cluster_client(scheduler: str | None = None, workers: int | None = None):
    """A Dask client: of a running scheduler, or of a local cluster made
    (and closed) here."""
    from dask.distributed import Client
    if scheduler:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as e:
            raise RecordingError("--scheduler", f"cannot reach the Dask scheduler at {scheduler} "
                                                f"({' '.join(str(e).split())})") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = local_cluster(workers)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def completed(client, fn, items, *, key=None, data=None, retries=1):
    """Submit ``fn(item[, data(item)])`` for each item; yield ``(item, result,
    error)`` as each finishes, ``error`` a one-line reason when the task
    never came back (``KilledWorker``: its worker died more often than the
    scheduler's ``allowed-failures``; or an exception left after the
    retries).  Used by ``identify batch`` and by the benchmarks, so that
    they run on any Dask cluster the same way."""
    from dask.distributed import as_completed
    from distributed.scheduler import KilledWorker
    futures = {}
    try:
        for i, item in enumerate(items):
            args = (item,) if data is None else (item, data(item))
            f = client.submit(fn, *args, key=key(item) if key else None, retries=retries, pure=False)
            futures[f] = item
        for f in as_completed(list(futures)):
            item = futures[f]
            try:
                res, err = f.result(), None
            except KilledWorker as e:
                res, err = None, f"worker died while running it ({' '.join(str(e).split())})"
            except Exception as e:
                res, err = None, f"{type(e).__name__}: {' '.join(str(e).split())}"
            f.release()
            yield item, res, err
    finally:
        for f in futures:
            f.cancel()


def run_batch(paths, *, do: str, options: dict, out_dir, scheduler: str | None = None,
              workers: int | None = None, resume_done: bool = False, upload: bool = False,
              progress_stream=None, client=None) -> Outcome:
    out_dir = Path(out_dir)
    opt_key = options_key(do, options)
    jobs = [Job(i, str(p), sha256_of(p)) for i, p in enumerate(paths)]
    todo = [j for j in jobs if not (resume_done and resume.finished(out_dir, j.sha256, opt_key))]
    # A file copied twice into the campaign is one task, with two rows.
    unique = list({j.sha256: j for j in reversed(todo)}.values())[::-1]
    outcome = Outcome(total=len(jobs), skipped=len(jobs) - len(todo))
    t0 = time.perf_counter()
    if unique:
        specs = [{"path": j.path, "sha256": j.sha256, "do": do, "options": options} for j in unique]
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(cluster_client(scheduler, workers))
            t0 = time.perf_counter()
            prog = Progress(len(unique), skipped=outcome.skipped, stream=progress_stream)
            # --upload: the bytes go to the cluster once (scatter), not through
            # every task's arguments.
            data = (lambda spec: client.scatter(Path(spec["path"]).read_bytes())) if upload else None
            # retries: an OSError the task could not blame on the file (a
            # network file system, a full scratch disk) is tried again; a bad
            # file is a failure row at once, never retried.
            for spec, res, err in completed(client, run_task, specs, data=data, retries=1,
                                            key=lambda s: f"identify-{do}-{s['sha256'][:16]}-{opt_key}"):
                if err is not None:
                    res = failure(spec, err)
                resume.save_result(out_dir, opt_key, res)
                outcome.ran += 1
                prog.update(res["status"] == "ok")
            prog.show(force=True)
    outcome.elapsed_s = time.perf_counter() - t0
    outcome.rows = collect_rows(out_dir, jobs, opt_key)
    outcome.table = write_table(out_dir, outcome.rows)
    for j in jobs:
        res = resume.load_result(out_dir, j.sha256, opt_key)
        if res and res.get("status") == "ok":
            outcome.ok += 1
        else:
            outcome.failed += 1
    return outcome


def collect_rows(out_dir: Path, jobs, opt_key: str) -> list[dict]:
    rows = []
    for j in jobs:
        res = resume.load_result(out_dir, j.sha256, opt_key)
        rel = str(resume.result_path(Path("."), j.sha256, opt_key))
        if res is None:
            res = {"sha256": j.sha256, "status": "failed", "reason": "no result (batch stopped before it ran)"}
        rows.extend(rows_of(j.index, j.path, res, rel, __version__))
    return rows
