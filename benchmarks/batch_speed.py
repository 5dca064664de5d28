"""Throughput of ``identify batch`` on a local Dask cluster against a plain
loop over the same files in one process, in the same run.

The runs: simulated stepped-sine run files (15 and 30 Hz x 4 levels, 0.6 s
dwells at 2 kHz, the Table 1 average hinge), fitted with ``--bootstrap 20``.
The loop is ``load_recording`` + ``fit_recording`` per file, what
``identify fit`` does; the batch is ``identify.batch.engine.run_batch`` (the
code ``identify batch`` runs), per-run JSON and table included, on a
``LocalCluster`` of N single-threaded worker processes, its start-up timed
apart.

Printed: runs per minute of each, the ratio (target >= 1.8x on 2 cores),
and the scheduler overhead per run = batch wall time x workers / runs - the
mean time a run takes inside its worker (target <= 0.2 s).  The overhead
includes serialisation, the scheduler's round trips and writing each run's
result; it does not include the cluster start-up (printed apart, paid once
per batch).

Run: .venv/bin/python benchmarks/batch_speed.py [--runs 24] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # the loop gets one BLAS thread too: like against like

import dataclasses  # noqa: E402
import json  # noqa: E402

from identify.batch.engine import cluster_client, run_batch  # noqa: E402
from identify.fit import fit_recording  # noqa: E402
from identify.hinge import paper_hinge  # noqa: E402
from identify.load import load_recording  # noqa: E402
from identify.runfile import write_run  # noqa: E402
from identify.synthetic import make_stepped_sine  # noqa: E402


def make_runs(folder: Path, n: int) -> list[Path]:
    paths = []
    for i in range(n):
        p = dataclasses.replace(paper_hinge(None), K1=paper_hinge(None).K1 * (1 + 0.005 * i))
        rec = make_stepped_sine(params=p, frequencies_hz=(15.0, 30.0), levels=(2.0, 3.0, 4.5, 6.0),
                                sample_rate_hz=2000.0, min_duration_s=0.6, settle_s=0.2, rest_s=0.1,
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--bootstrap", type=int, default=20)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = make_runs(tmp, args.runs)
        print(f"{args.runs} simulated runs, fit with --bootstrap {args.bootstrap}; "
              f"os.cpu_count() = {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")

        def loop(workers="1"):
            # One process, as the baseline says: the fit's own
            # bootstrap pool (identify.fit.default_workers) would otherwise
            # put the loop on both cores too, in child processes whose CPU
            # process_time() does not see.
            old = os.environ.get("IDENTIFY_WORKERS")
            os.environ["IDENTIFY_WORKERS"] = workers
            try:
                t0, c0 = time.perf_counter(), time.process_time()
                for p in paths:
                    fit_recording(load_recording(p), n_boot=args.bootstrap, seed=0)
                return time.perf_counter() - t0, time.process_time() - c0
            finally:
                if old is None:
                    os.environ.pop("IDENTIFY_WORKERS", None)
                else:
                    os.environ["IDENTIFY_WORKERS"] = old

        # The loop before and after the batch, averaged: the machine's load
        # drifts while the benchmark runs.
        loop_s, loop_cpu = loop()

        t0 = time.perf_counter()
        options = {"channels": None, "sample_rate": None, "arm_length": None, "run": None,
                   "figures": False, "bootstrap": args.bootstrap, "seed": 0}
        with cluster_client(None, args.workers) as client:
            client.wait_for_workers(args.workers)
            start_s = time.perf_counter() - t0
            # Warm the workers' imports outside the timing, as the loop's
            # process already had them.
            client.run(_warm)
            t1 = time.perf_counter()
            o = run_batch(paths, do="fit", options=options, out_dir=tmp / "out", client=client,
                          progress_stream=open(os.devnull, "w"))
            batch_s = time.perf_counter() - t1
        loop2_s, loop2_cpu = loop()
        print(f"plain loop, before and after the batch: {loop_s:.1f} s, {loop2_s:.1f} s")
        loop_s, loop_cpu = (loop_s + loop2_s) / 2, (loop_cpu + loop2_cpu) / 2
        assert o.ok == args.runs, f"{o.failed} run(s) failed"
        inside = sorted(json.loads(f.read_text())["elapsed_s"] for f in (tmp / "out" / "runs").glob("*.json"))
        per_run = sum(inside) / len(inside)
        cpu = sum(json.loads(f.read_text())["cpu_s"] for f in (tmp / "out" / "runs").glob("*.json")) / len(inside)
        loop_rate, batch_rate = 60 * args.runs / loop_s, 60 * args.runs / batch_s
        overhead = batch_s * args.workers / args.runs - per_run
        print(f"plain loop, 1 process:   {loop_s:7.1f} s  {loop_rate:6.1f} runs/min  "
              f"({loop_s / args.runs:.2f} s per run)")
        print(f"identify batch, {args.workers} workers: {batch_s:7.1f} s  {batch_rate:6.1f} runs/min  "
              f"({per_run:.2f} s per run inside a worker)")
        print(f"time inside a worker per run: min {inside[0]:.2f} s, median {inside[len(inside) // 2]:.2f} s, "
              f"max {inside[-1]:.2f} s")
        print(f"CPU per run: loop {loop_cpu / args.runs:.2f} s, worker process {cpu:.2f} s "
              f"(x{cpu / (loop_cpu / args.runs):.2f}: what a worker costs beyond the fit itself)")
        print(f"cluster start-up (once per batch): {start_s:.1f} s")
        print(f"ratio batch/loop: {batch_rate / loop_rate:.2f}x (target >= 1.8x on 2 cores)")
        par_s, _ = loop(str(args.workers))
        print(f"for reference, the same loop with the fit's own bootstrap on {args.workers} cores: "
              f"{par_s:.1f} s, {60 * args.runs / par_s:.1f} runs/min (batch/this: "
              f"{par_s / batch_s:.2f}x)")
        print(f"scheduler overhead per run: {overhead:+.3f} s (target <= 0.2 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
