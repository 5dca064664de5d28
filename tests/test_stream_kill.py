"""The run file survives ``kill -9`` of the process streaming into it.

Also a script: ``python tests/test_stream_kill.py PATH [--rate HZ] [--block N]
[--seconds S] [--fast] [--stop-file F]`` streams synthetic blocks (known values, see
:func:`expected`) into PATH with real-time pacing, printing
``put <next counter> <time>`` after each block; other tests use it as the
writer process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
NAMES = ("force", "displacement", "acceleration")
UNITS = {"force": "N", "displacement": "mm", "acceleration": "m/s^2"}
SEGMENT_S = 0.5


def expected(name, c, fs):
    """The value the writer script gives channel ``name`` at counter ``c`` (float32)."""
    ph = 2 * np.pi * 30.0 * np.asarray(c, dtype=np.float64) / fs
    if name == "force":
        y = 20.0 * np.sin(ph) + 0.001 * (np.asarray(c) % 97)
    elif name == "displacement":
        y = 1.5 * np.sin(ph - 0.3)
    else:
        y = -50.0 * np.sin(ph) + 0.01 * (np.asarray(c) % 13)
    return y.astype(np.float32)


def spawn_writer(path, *, rate=10240.0, block=1024, seconds=60.0, fast=False, extra=()):
    args = [sys.executable, str(HERE), str(path), "--rate", str(rate), "--block", str(block),
            "--seconds", str(seconds)] + (["--fast"] if fast else []) + list(extra)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


class LineReader:
    """Collects ``put`` lines of a writer process with their arrival times."""

    def __init__(self, proc):
        self.proc = proc
        self.puts: list[tuple[float, int]] = []   # (time received, next counter)
        self.lines: list[str] = []
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if line.startswith("put "):
                self.puts.append((time.time(), int(line.split()[1])))

    def wait_puts(self, k, timeout=30.0):
        deadline = time.time() + timeout
        while len(self.puts) < k:
            if time.time() > deadline or self.proc.poll() is not None and len(self.puts) < k:
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""
                raise AssertionError(f"writer produced {len(self.puts)} blocks; stderr: {err}")
            time.sleep(0.01)


def check_consistent(path, fs):
    """Open with h5py as a SWMR reader, no repair (h5clear) first; every
    row's counter is continuous from 0 and every channel's value is what
    was generated.  Returns the row count.

    (A crashed SWMR file still carries its "open for writing" flag, so a
    plain ``h5py.File(path, "r")`` refuses it; ``swmr=True`` reads it.)"""
    import h5py

    with h5py.File(path, "r", swmr=True) as f:
        g = f["runs/run001"]
        assert "complete" not in g.attrs and "n_samples" not in g.attrs
        counter = g["sample_counter"][()]
        n = counter.size
        assert n > 0
        np.testing.assert_array_equal(counter, np.arange(n, dtype=np.uint64))
        for name in NAMES:
            d = g["channels"][name]
            assert d.shape[0] >= n
            np.testing.assert_array_equal(d[:n], expected(name, np.arange(n), fs))
        segs = g["segments"][()]
        events = g["events"][()]
    assert len(events) >= 1 and events[0]["kind"] == b"start"
    assert len(segs) >= 1
    return n


def test_kill_9_keeps_every_flushed_sample(tmp_path):
    from identify.runfile import read_run
    from rigctl.commands import info as cmd_info

    fs = 10240.0
    for trial, run_s in enumerate((1.6, 2.3)):
        path = tmp_path / f"kill{trial}.h5"
        proc = spawn_writer(path, rate=fs, block=1024, seconds=60)
        reader = LineReader(proc)
        try:
            reader.wait_puts(1)
            t_first = reader.puts[0][0]
            while time.time() < t_first + run_s:
                time.sleep(0.01)
            t_kill = time.time()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == -signal.SIGKILL
        reader.t.join(5)
        # Everything put at least 1 s before the kill must be in the file.
        before = [c for t, c in reader.puts if t <= t_kill - 1.0]
        must_have = before[-1] if before else 0
        n = check_consistent(path, fs)
        assert n >= must_have, f"trial {trial}: {n} rows on disk, {must_have} were put >= 1 s before the kill"
        # Nothing beyond what was produced: the writer may have stored the
        # block whose "put" line the kill cut off (it prints after put()).
        assert n <= reader.puts[-1][1] + 1024

        rec = read_run(path)
        assert rec.complete is False
        assert rec.n_samples == n
        np.testing.assert_allclose(rec.channels["displacement"],
                                   expected("displacement", np.arange(n), fs).astype(float) * 1e-3)
        d = cmd_info.describe(path)
        assert d["complete"] is False and d["state"] == "open-or-crashed"
        assert d["n_samples"] == n
        assert d["channels"]["force"]["samples"] >= n
        json.dumps(d, allow_nan=False)


# ---------------------------------------------------------------- the writer script

def _writer_main(argv=None):
    import argparse

    from identify.runfile import ChannelSpec
    from rigctl.blocks import Block
    from rigctl.stream import RunWriter, StreamError

    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--rate", type=float, default=10240.0)
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--fast", action="store_true", help="no pacing")
    ap.add_argument("--stop-file", default=None,
                    help="stop streaming (and close the run cleanly) once this file exists")
    a = ap.parse_args(argv)
    fs, nb = a.rate, a.block
    specs = [ChannelSpec(n, n, UNITS[n], sensitivity=1.0, sensitivity_units="V/unit") for n in NAMES]
    w = RunWriter(a.path, specs, sample_rate_hz=fs, plan={"kind": "test", "name": "kill"},
                  instruments={"digitizer": "synthetic"}, arm_length_m=0.1, mode="w")
    w.start()
    total = int(round(a.seconds * fs))
    seg_len = int(SEGMENT_S * fs)
    seg = 0
    w.begin_segment(seg, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    t0 = time.monotonic()
    c = 0
    while c < total:
        if a.stop_file and os.path.exists(a.stop_file):
            break
        k = min(nb, total - c)
        idx = np.arange(c, c + k)
        w.put(Block(c, {n: expected(n, idx, fs) for n in NAMES}, {}, time.time()))
        c += k
        if c // seg_len != seg and c < total:
            w.end_segment(achieved_level=20.0, sample=(c // seg_len) * seg_len - 1)
            seg = c // seg_len
            w.begin_segment(seg, "sine", frequency_hz=30.0, target_level=20.0, level_units="N",
                            sample=seg * seg_len)
            w.event("note", f"segment {seg}")
        print(f"put {c} {time.time():.6f}", flush=True)
        if not a.fast:
            lag = c / fs - (time.monotonic() - t0)
            if lag > 0:
                time.sleep(lag)
    w.end_segment(achieved_level=20.0)
    try:
        s = w.close(complete=True)
    except StreamError as exc:
        print(f"error {exc}", flush=True)
        return 1
    print(f"done {s.samples} {s.status}", flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parents[1]))
    sys.exit(_writer_main())
