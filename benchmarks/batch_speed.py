"""Throughput of ``identify batch`` on a local Dask cluster against a plain
loop over the same files in one process, in the same run.

The runs: simulated stepped-sine run files (15 and 30 Hz x 4 levels,
``--dwell`` seconds per level at 2 kHz, the Table 1 average hinge), fitted
with ``--bootstrap N``.

Like against like, each run gives the same outputs both ways:

- the loop is ``identify fit FILE --bootstrap N --seed 0 --json OUT`` per
  file, called in one Python process (``identify.cli.main``: no interpreter
  start-up per file; a shell loop that pays it is measured apart), with
  ``IDENTIFY_WORKERS=1`` -- the fit's own bootstrap pool would otherwise put
  the loop on both cores too;
- the batch is ``identify.batch.engine.run_batch`` (the code ``identify
  batch`` runs) on a ``LocalCluster`` of N single-threaded worker
  processes: the same fit and its JSON per run, plus what only the batch
  does (each run's provenance and result file, the campaign table), which
  is counted against it.

The loop is timed before and after the batch and averaged: the machine's
load drifts while the benchmark runs.  The target ratio (>= 1.8x on 2
cores) is the steady rate, runs/min of the batch with the cluster up and
its workers' imports done, from the first submission to the last result
file written; the cluster start-up, the imports, hashing the files and the
campaign table are paid once per batch and timed apart, and the ratio with
them is printed too.

Scheduler overhead per run = batch wall time x workers / runs - the mean
time a run takes inside its worker (target <= 0.2 s): serialisation, the
scheduler's round trips and writing each run's result, per worker slot.

CPU seconds per run (independent of the machine's load, unlike the rates):
the loop's process; the batch's worker processes (the task and everything
else the worker does meanwhile) and the client process (scheduler, nannies,
client, result files and table), from psutil.

Run: .venv/bin/python benchmarks/batch_speed.py [--runs 24] [--workers 2]
     [--bootstrap 20] [--dwell 0.6]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # the loop gets one BLAS thread too: like against like

import dataclasses  # noqa: E402
import json  # noqa: E402

import psutil  # noqa: E402  (a dependency of dask.distributed)

from identify.batch.engine import cluster_client, run_batch  # noqa: E402
from identify.cli import main as identify_main  # noqa: E402
from identify.hinge import paper_hinge  # noqa: E402
from identify.runfile import write_run  # noqa: E402
from identify.synthetic import make_stepped_sine  # noqa: E402


def make_runs(folder: Path, n: int, dwell_s: float = 0.6) -> list[Path]:
    paths = []
    for i in range(n):
        p = dataclasses.replace(paper_hinge(None), K1=paper_hinge(None).K1 * (1 + 0.005 * i))
        rec = make_stepped_sine(params=p, frequencies_hz=(15.0, 30.0), levels=(2.0, 3.0, 4.5, 6.0),
                                sample_rate_hz=2000.0, min_duration_s=dwell_s, settle_s=0.2, rest_s=0.1,
                                seed=500 + i)
        path = folder / f"run{i:03d}.h5"
        write_run(path, rec)
        paths.append(path)
    return paths


def _warm():
    import identify.batch.tasks  # noqa: F401
    import identify.fit  # noqa: F401
    import identify.load  # noqa: F401
    import identify.runfile  # noqa: F401


def _cpu(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


@contextlib.contextmanager
def _env(name, value):
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--bootstrap", type=int, default=20)
    ap.add_argument("--dwell", type=float, default=0.6, help="seconds per level and frequency")
    ap.add_argument("--shell-files", type=int, default=2,
                    help="files for the shell-loop reference (a new Python per file; 0: skip)")
    args = ap.parse_args(argv)
    load_start = _load()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = make_runs(tmp, args.runs, args.dwell)
        print(f"{args.runs} simulated runs ({args.dwell:g} s dwells), fit with --bootstrap {args.bootstrap}; "
              f"os.cpu_count() = {os.cpu_count()}; load average (1/5/15 min) at start {load_start}")

        def fit_args(p, out):
            return ["fit", str(p), "--bootstrap", str(args.bootstrap), "--seed", "0", "--json", str(out)]

        def loop(workers="1"):
            out = tmp / f"loop-{workers}"
            out.mkdir(exist_ok=True)
            with _env("IDENTIFY_WORKERS", workers), contextlib.redirect_stdout(io.StringIO()):
                t0, c0 = time.perf_counter(), time.process_time()
                ch0 = os.times().children_user + os.times().children_system
                for p in paths:
                    if identify_main(fit_args(p, out / f"{p.stem}.json")) != 0:
                        raise SystemExit(f"identify fit {p} failed")
                ch1 = os.times().children_user + os.times().children_system
                return time.perf_counter() - t0, time.process_time() - c0 + ch1 - ch0

        loop_s, loop_cpu = loop()

        me = psutil.Process()
        options = {"channels": None, "sample_rate": None, "arm_length": None, "run": None,
                   "figures": False, "bootstrap": args.bootstrap, "seed": 0}
        t0 = time.perf_counter()
        with cluster_client(None, args.workers) as client:
            client.wait_for_workers(args.workers)
            start_s = time.perf_counter() - t0
            # The workers' imports, timed apart: the loop's process already had them.
            t1 = time.perf_counter()
            client.run(_warm)
            warm_s = time.perf_counter() - t1
            workers = [psutil.Process(pid) for pid in client.run(os.getpid).values()]
            w0, m0 = [_cpu(w) for w in workers], _cpu(me)
            t1 = time.perf_counter()
            o = run_batch(paths, do="fit", options=options, out_dir=tmp / "out", client=client,
                          progress_stream=open(os.devnull, "w"))
            total_s = time.perf_counter() - t1
            # The runs: first submission to last result written (outcome.elapsed_s);
            # the rest (hashing the files, the campaign table and pyarrow's
            # import) is paid once per batch, printed apart.
            batch_s = o.elapsed_s
            worker_cpu = sum(_cpu(w) - c for w, c in zip(workers, w0))
            client_cpu = _cpu(me) - m0
        loop2_s, loop2_cpu = loop()
        if o.ok != args.runs:
            raise SystemExit(f"{o.failed} run(s) of the batch failed")
        res = [json.loads(f.read_text()) for f in (tmp / "out" / "runs").glob("*.json")]
        # Same work: the batch's parameters are the loop's, file by file.
        by_path = {r["path"]: r["result"] for r in res}
        for p in paths:
            alone = json.loads((tmp / "loop-1" / f"{p.stem}.json").read_text())
            if by_path[str(p)]["average"] != alone["average"]:
                raise SystemExit(f"{p.name}: the batch's average row differs from identify fit's")
        print(f"plain loop, before and after the batch: {loop_s:.1f} s, {loop2_s:.1f} s")
        loop_s, loop_cpu = (loop_s + loop2_s) / 2, (loop_cpu + loop2_cpu) / 2
        inside = sorted(r["elapsed_s"] for r in res)
        per_run = sum(inside) / len(inside)
        task_cpu = sum(r["cpu_s"] for r in res) / len(res)
        loop_rate, batch_rate = 60 * args.runs / loop_s, 60 * args.runs / batch_s
        full_rate = 60 * args.runs / (total_s + start_s + warm_s)
        overhead = batch_s * args.workers / args.runs - per_run
        n = args.runs
        print(f"plain loop (identify fit --json per file, 1 process): {loop_s:7.1f} s  {loop_rate:6.1f} runs/min  "
              f"({loop_s / n:.2f} s per run)")
        print(f"identify batch, {args.workers} workers:                  {batch_s:7.1f} s  {batch_rate:6.1f} runs/min  "
              f"({per_run:.2f} s per run inside a worker)")
        print(f"time inside a worker per run: min {inside[0]:.2f} s, median {inside[len(inside) // 2]:.2f} s, "
              f"max {inside[-1]:.2f} s")
        print(f"CPU s per run: loop {loop_cpu / n:.3f}; batch {(worker_cpu + client_cpu) / n:.3f} = "
              f"worker processes {worker_cpu / n:.3f} (of which inside the tasks {task_cpu:.3f}) "
              f"+ client process {client_cpu / n:.3f} (scheduler, nannies, client, result files, table); "
              f"batch/loop x{(worker_cpu + client_cpu) / loop_cpu:.2f}")
        print(f"once per batch: cluster start-up {start_s:.1f} s, workers' first imports {warm_s:.1f} s, "
              f"hashes and campaign table {total_s - batch_s:.1f} s")
        print(f"ratio batch/loop: {batch_rate / loop_rate:.2f}x (target >= 1.8x on 2 cores); "
              f"with the once-per-batch costs, for {n} runs: {full_rate / loop_rate:.2f}x")
        print(f"scheduler overhead per run: {overhead:+.3f} s (target <= 0.2 s)")
        par_s, par_cpu = loop(str(args.workers))
        print(f"for reference, the same loop with the fit's own bootstrap on {args.workers} cores: "
              f"{par_s:.1f} s, {60 * n / par_s:.1f} runs/min, {par_cpu / n:.3f} CPU s per run "
              f"(batch/this: {par_s / batch_s:.2f}x)")
        if args.shell_files > 0:
            # What a user without the batch would run: `for f in ...; do identify fit $f --json ...`,
            # a new Python (imports included) per file.
            k = min(args.shell_files, n)
            t1 = time.perf_counter()
            for p in paths[:k]:
                subprocess.run([sys.executable, "-m", "identify", *fit_args(p, tmp / f"shell-{p.stem}.json")],
                               check=True, stdout=subprocess.DEVNULL, env={**os.environ, "IDENTIFY_WORKERS": "1"})
            shell_per = (time.perf_counter() - t1) / k
            print(f"for reference, a shell loop of identify fit (new Python per file, {k} files): "
                  f"{shell_per:.2f} s per run, {60 / shell_per:.1f} runs/min (batch/this: "
                  f"{batch_rate * shell_per / 60:.2f}x)")
    print(f"load average (1/5/15 min) at start {load_start}, at end {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
