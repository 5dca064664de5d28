"""Submitting the runs to Dask and collecting them as they finish.

Dask is the scheduler; this module only decides what a task is, writes each
result the moment it arrives, and turns what Dask reports about a lost task
(``KilledWorker``: the worker running it died more often than the
scheduler's ``allowed-failures``) into a failure row.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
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


def local_cluster(workers: int | None):
    """One single-threaded worker process per core (the fits hold the GIL
    in Python loops, so threads would not run them in parallel)."""
    from dask.distributed import LocalCluster
    n = workers or os.cpu_count() or 1
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=40)


def run_batch(paths, *, do: str, options: dict, out_dir, scheduler: str | None = None,
              workers: int | None = None, resume_done: bool = False, upload: bool = False,
              progress_stream=None, client=None) -> Outcome:
    from dask.distributed import Client, as_completed
    from distributed.scheduler import KilledWorker

    out_dir = Path(out_dir)
    opt_key = options_key(do, options)
    jobs = [Job(i, str(p), sha256_of(p)) for i, p in enumerate(paths)]
    todo = [j for j in jobs if not (resume_done and resume.finished(out_dir, j.sha256, opt_key))]
    # A file copied twice into the campaign is one task, with two rows.
    unique = list({j.sha256: j for j in reversed(todo)}.values())[::-1]
    outcome = Outcome(total=len(jobs), skipped=len(jobs) - len(todo))
    t0 = time.perf_counter()
    if unique:
        own = client is None
        cluster = None
        if own:
            if scheduler:
                client = Client(scheduler, timeout="30s")
            else:
                cluster = local_cluster(workers)
                client = Client(cluster)
        prog = Progress(len(unique), skipped=outcome.skipped, stream=progress_stream)
        futures = {}
        try:
            for j in unique:
                spec = {"path": j.path, "sha256": j.sha256, "do": do, "options": options}
                data = client.scatter(Path(j.path).read_bytes()) if upload else None
                # retries: an OSError the task could not blame on the file (a
                # network file system, a full scratch disk) is tried again;
                # a bad file is a failure row at once, never retried.
                f = client.submit(run_task, spec, data, key=f"identify-{do}-{j.sha256[:16]}-{opt_key}",
                                  retries=1, pure=False)
                futures[f] = spec
            for f in as_completed(list(futures)):
                spec = futures[f]
                try:
                    res = f.result()
                except KilledWorker as e:
                    res = failure(spec, f"worker died while running it ({' '.join(str(e).split())})")
                except Exception as e:  # e.g. an OSError still there after the retry
                    res = failure(spec, f"{type(e).__name__}: {' '.join(str(e).split())}")
                resume.save_result(out_dir, opt_key, res)
                outcome.ran += 1
                prog.update(res["status"] == "ok")
                f.release()
            prog.show(force=True)
        finally:
            for f in futures:
                f.cancel()
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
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
