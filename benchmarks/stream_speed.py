"""Sustained throughput of the acquisition -> HDF5 path (rigctl.stream).

A synthetic producer, not paced, hands blocks of 4096 rows x 3 float32
channels (what a digitizer at 51.2 kS/s delivers about 12.5 times a second:
sines plus noise, so compression does real work) to a
:class:`rigctl.stream.RunWriter`, which writes them in its own thread to a
SWMR run file with lzf+shuffle, a per-sample uint64 counter, segment and
event tables, a flush per chunk and an fsync about once a second.

Baseline, measured in the same run on the same blocks: a plain h5py append,
one ``resize`` + write per block into three lzf+shuffle datasets chunked by
the block, no counter, no SWMR, one flush at the end.

Printed figures:

* ratio of the streamed rate to the baseline rate (target >= 0.5);
* streamed rate as a multiple of real time for 3 channels at 51.2 kS/s
  (target >= 100x), by the wall clock and per CPU second of the process
  (the second does not depend on what else the machine runs);
* the largest queue depth seen (how far the writer fell behind an unpaced
  producer).

Times are the best of ``--repeat`` interleaved rounds (other jobs share the
machine).  Usage::

    python benchmarks/stream_speed.py [--seconds 60] [--repeat 5] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from identify.runfile import ChannelSpec  # noqa: E402
from rigctl.blocks import Block  # noqa: E402
from rigctl.stream import RunWriter  # noqa: E402

RATE = 51200.0
BLOCK = 4096
NAMES = ("force", "displacement", "acceleration")
SPECS = [ChannelSpec("force", "force", "N"), ChannelSpec("displacement", "displacement", "mm"),
         ChannelSpec("acceleration", "acceleration", "m/s^2")]


def make_pool(n_distinct=32, seed=3):
    """Distinct blocks of realistic (sine + noise, 24-bit-like) float32 data."""
    rng = np.random.default_rng(seed)
    pool = []
    for k in range(n_distinct):
        t = (k * BLOCK + np.arange(BLOCK)) / RATE
        f = 20 * np.sin(2 * np.pi * 30 * t) + 0.05 * rng.standard_normal(BLOCK)
        x = 1.5 * np.sin(2 * np.pi * 30 * t - 0.3) + 0.002 * rng.standard_normal(BLOCK)
        a = 50 * np.sin(2 * np.pi * 30 * t + 2.8) + 0.3 * rng.standard_normal(BLOCK)
        pool.append({n: v.astype(np.float32) for n, v in zip(NAMES, (f, x, a))})
    return pool


def run_stream(path, pool, n_blocks):
    w = RunWriter(path, SPECS, sample_rate_hz=RATE, mode="w", plan={"kind": "benchmark"},
                  queue_blocks=256, put_timeout_s=30.0)
    t0, c0 = time.perf_counter(), time.process_time()
    w.start()
    w.begin_segment(0, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    for i in range(n_blocks):
        w.put(Block(i * BLOCK, pool[i % len(pool)], {}, time.time()))
        if i and i % 100 == 0:
            w.end_segment(achieved_level=20.0)
            w.event("note", f"block {i}")
            w.begin_segment(i // 100, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    w.end_segment(achieved_level=20.0)
    s = w.close(complete=True)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert s.samples == n_blocks * BLOCK and s.status == "complete", s
    return dt, cpu, s.max_queue


def run_plain(path, pool, n_blocks):
    import h5py

    t0, c0 = time.perf_counter(), time.process_time()
    with h5py.File(path, "w") as f:
        ds = [f.create_dataset(n, shape=(0,), maxshape=(None,), dtype="f4", chunks=(BLOCK,),
                               compression="lzf", shuffle=True) for n in NAMES]
        for i in range(n_blocks):
            b = pool[i % len(pool)]
            for d, n in zip(ds, NAMES):
                m = d.shape[0]
                d.resize((m + BLOCK,))
                d[m:] = b[n]
    return time.perf_counter() - t0, time.process_time() - c0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0,
                    help="seconds of 51.2 kS/s data per round (default 60)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dir", default=None, help="where to write the files (default: a temp dir)")
    args = ap.parse_args(argv)
    n_blocks = max(1, int(round(args.seconds * RATE / BLOCK)))
    pool = make_pool()
    raw_mb = n_blocks * BLOCK * len(NAMES) * 4 / 1e6
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        ps, pp = Path(tmp) / "stream.h5", Path(tmp) / "plain.h5"
        best_s = best_p = cpu_s = cpu_p = float("inf")
        max_q = 0
        for _ in range(args.repeat):
            tp, cp = run_plain(pp, pool, n_blocks)
            ts, cs, q = run_stream(ps, pool, n_blocks)
            best_p, best_s = min(best_p, tp), min(best_s, ts)
            cpu_p, cpu_s = min(cpu_p, cp), min(cpu_s, cs)
            max_q = max(max_q, q)
        size_s, size_p = os.path.getsize(ps), os.path.getsize(pp)
    realtime_s = n_blocks * BLOCK / RATE
    print(f"data: {n_blocks} blocks x {BLOCK} rows x {len(NAMES)} float32 channels "
          f"= {raw_mb:.1f} MB ({realtime_s:.1f} s at {RATE:g} S/s)")
    print(f"plain h5py append : {best_p:7.3f} s wall ({cpu_p:.3f} s CPU)  {raw_mb / best_p:7.1f} MB/s  "
          f"file {size_p / 1e6:.1f} MB")
    print(f"RunWriter stream  : {best_s:7.3f} s wall ({cpu_s:.3f} s CPU)  {raw_mb / best_s:7.1f} MB/s  "
          f"file {size_s / 1e6:.1f} MB (with uint64 counter, SWMR, tables, fsync)")
    print(f"stream / plain throughput ratio : {best_p / best_s:.2f}   (target >= 0.5)")
    print(f"stream / real time (3 x 51.2 kS/s): {realtime_s / best_s:.0f}x wall-clock, "
          f"{realtime_s / cpu_s:.0f}x per CPU second  (target >= 100x)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
          f"(other jobs slow the wall-clock figures)")
    print(f"largest queue depth (unpaced producer): {max_q} of 256")
    return 0


if __name__ == "__main__":
    sys.exit(main())
