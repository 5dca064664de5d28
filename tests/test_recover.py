"""`rigctl recover`: a run file left by `kill -9` becomes a normal, closed
file that a plain `h5py.File(path, "r")` opens, with every flushed sample,
segment and event, marked incomplete."""

import hashlib
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np

import pytest

from identify.runfile import read_run
from rigctl.errors import UsageError
from rigctl.commands.recover import recover

sys.path.insert(0, str(Path(__file__).parent))
from test_stream_kill import LineReader, check_consistent, spawn_writer  # noqa: E402

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
PLAN = ["--frequencies", "30", "--levels", "8,12,16", "--dwell", "6", "--settle", "0.2",
        "--rest", "0.2"]


def _rigctl(*args):
    return subprocess.run([RIGCTL, *args], capture_output=True, text=True, timeout=120)


def _crash(out, delay):
    """Start `rigctl run --sim --fast`, kill -9 it ``delay`` s after it says it writes."""
    p = subprocess.Popen([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--out", str(out), *PLAN],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    seen = threading.Event()

    def read():
        for line in p.stdout:
            if line.startswith("# writing"):
                seen.set()
    th = threading.Thread(target=read, daemon=True)
    th.start()
    try:
        assert seen.wait(60), "the run never started writing"
        time.sleep(delay)
        assert p.poll() is None, "the run ended before the kill"
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL


def _snapshot(path):
    """What a SWMR reader sees in the crash-left file (None: it does not open)."""
    try:
        f = h5py.File(path, "r", swmr=True)
    except Exception:
        return None
    with f:
        g = f["runs/run001"]
        counter = g["sample_counter"][()]
        m = min([counter.size] + [d.shape[0] for d in g["channels"].values()])
        return {"m": m, "counter": counter,
                "channels": {k: d[:m] for k, d in g["channels"].items()},
                "segments": g["segments"][()], "events": g["events"][()],
                "attrs": dict(g.attrs)}


def test_kill_9_at_random_moments_then_recover_then_a_plain_open(tmp_path):
    rng = np.random.default_rng(9)
    delays = rng.uniform(0.0, 1.3, 10)
    recovered = 0
    dirs = [tmp_path / f"t{trial}" for trial in range(len(delays))]
    for d in dirs:
        d.mkdir()
    # two runs at a time: each needs a few seconds to start
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda a: _crash(a[0] / "RUN.h5", float(a[1])), zip(dirs, delays)))
    for trial, (d, delay) in enumerate(zip(dirs, delays)):
        out = d / "RUN.h5"
        # (recovered in this process: the command line is tested below, and
        # ten more interpreter start-ups would only make the test slower)
        if not out.exists():          # killed before the file was created: nothing to recover
            with pytest.raises(UsageError, match="no such file"):
                recover(out)
            continue
        before = _snapshot(out)
        raw = out.read_bytes()
        if before is None:            # killed while creating it: refused, file untouched
            with pytest.raises(UsageError):
                recover(out)
            assert out.read_bytes() == raw
            continue
        line = recover(out)
        assert line.startswith("recovered ") and "\n" not in line
        m = before["m"]
        assert m == before["counter"].size      # every counter row has its samples
        with h5py.File(out, "r") as f:          # a plain open, no swmr, no h5clear
            g = f["runs/run001"]
            assert g.attrs["complete"] == False, (trial, delay)  # noqa: E712
            assert g.attrs["n_samples"] == m
            assert str(g.attrs["last_flush_time"]).endswith("Z")
            c = g["sample_counter"][()]
            np.testing.assert_array_equal(c, np.arange(m, dtype=np.uint64))   # continuous
            for k, x in before["channels"].items():
                np.testing.assert_array_equal(g["channels"][k][()], x)        # every flushed sample
                assert np.all(np.isfinite(x))
            assert g["segments"][()].tobytes() == before["segments"].tobytes()   # NaN-exact
            ev = g["events"][()]
            kept = before["events"][before["events"]["kind"] != b""]
            assert ev[:-1].tobytes() == kept.tobytes()
            assert ev[-1]["kind"] == b"recovered" and ev[-1]["sample"] == m
            for k in ("start_time", "plan", "instruments", "sensors", "sample_rate_hz"):
                assert g.attrs[k] == before["attrs"][k]
        assert sorted(p.name for p in d.iterdir()) == ["RUN.h5"]   # no temporary or lock file
        if m:
            rec = read_run(out)
            assert rec.complete is False and rec.n_samples == m
            recovered += 1
    print(f"{recovered} of {len(delays)} kills recovered with samples")
    assert recovered >= 7


def test_recover_refuses_a_file_being_written(tmp_path):
    path = tmp_path / "w.h5"
    proc = spawn_writer(path, seconds=60)
    reader = LineReader(proc)
    try:
        reader.wait_puts(6)
        time.sleep(0.3)
        r = _rigctl("recover", str(path))
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.splitlines()) == 1
        assert f"being written by pid {proc.pid}" in r.stderr and "recover it after" in r.stderr
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    n = check_consistent(path, 10240.0)
    r = _rigctl("recover", str(path))
    assert r.returncode == 0, r.stderr
    assert read_run(path).n_samples == n


def test_recover_bad_input_exit_2_one_line(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5\n")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3)
    for p, want in ((tmp_path / "missing.h5", "no such file"), (text, "not a readable HDF5 file"),
                    (other, "not a run file")):
        raw = p.read_bytes() if p.exists() else None
        r = _rigctl("recover", str(p))
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.splitlines()) == 1 and want in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        if raw is not None:
            assert p.read_bytes() == raw
        assert sorted(x.name for x in tmp_path.iterdir() if x.name.startswith(".")) == []


def test_recover_leaves_a_cleanly_closed_run_alone(tmp_path):
    path = tmp_path / "done.h5"
    proc = spawn_writer(path, seconds=0.5, fast=True)
    assert proc.wait(60) == 0, proc.stderr.read()
    digest = hashlib.sha1(path.read_bytes()).hexdigest()
    r = _rigctl("recover", str(path))
    assert r.returncode == 0 and "nothing to recover" in r.stdout
    assert hashlib.sha1(path.read_bytes()).hexdigest() == digest


def test_recover_refuses_a_newer_format_version_unchanged(tmp_path):
    """A run file from a newer product (no end mark, so recover would act on it)
    is refused with the readers' own version message, and left byte for byte."""
    from identify.runfile import FORMAT_VERSION
    from malformed import good_run

    path = tmp_path / "future.h5"
    good_run(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = np.int64(FORMAT_VERSION + 1)
        for g in f["runs"].values():
            if "complete" in g.attrs:
                del g.attrs["complete"]
    raw = path.read_bytes()
    r = _rigctl("recover", str(path))
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (f"rigctl: {path}: not a run file (format_version {FORMAT_VERSION + 1} "
                                f"is newer than this reader ({FORMAT_VERSION}))"), r.stderr
    assert path.read_bytes() == raw
