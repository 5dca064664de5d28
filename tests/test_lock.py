"""One writer per run file: a second `rigctl run` on the same --out (with or
without --overwrite) exits 2 naming the first; the first run's file stays
valid; readers are never blocked by the lock."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from identify.runfile import ChannelSpec, read_run
from rigctl import runlock
from rigctl.stream import RunWriter, StreamError

sys.path.insert(0, str(Path(__file__).parent))
from test_stream_kill import LineReader, check_consistent, spawn_writer  # noqa: E402

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
# long enough to outlast the second runs' start-ups on a loaded machine; ended by Ctrl-C
PLAN = ["--frequencies", "30", "--levels", "8", "--dwell", "60", "--settle", "0.2", "--rest", "0.2"]


def _rigctl(*args, timeout=60):
    return subprocess.run([RIGCTL, *args], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_second_run_on_the_same_out_exits_2_naming_the_first(tmp_path):
    out = tmp_path / "RUN.h5"
    first = subprocess.Popen([RIGCTL, "run", "stepped-sine", "--sim", "--out", str(out), *PLAN],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
    lines = []
    th = threading.Thread(target=lambda: lines.extend(first.stdout), daemon=True)
    th.start()
    try:
        t_end = time.monotonic() + 60
        while not any(l.startswith("[") for l in lines):       # driving, file being written
            assert first.poll() is None and time.monotonic() < t_end, "".join(lines)
            time.sleep(0.05)
        for extra in ([], ["--overwrite"]):
            r = _rigctl("run", "stepped-sine", "--sim", "--fast", "--out", str(out), *PLAN, *extra)
            err = [l for l in r.stderr.splitlines() if l.strip()]
            assert r.returncode == 2, r.stderr
            assert len(err) == 1 and "Traceback" not in r.stderr, r.stderr
            assert f"being written by pid {first.pid} on host " in err[0], err[0]
            assert not any(l.startswith("[") for l in r.stdout.splitlines())   # nothing driven
            # readers are not blocked while it writes
            info = _rigctl("info", str(out), "--json")
            assert info.returncode == 0, info.stderr
            assert json.loads(info.stdout)["state"] == "open-or-crashed"
        assert first.poll() is None, "the first run should still be writing"
        first.send_signal(signal.SIGINT)     # ramp down, close the file
        rc = first.wait(60)
    finally:
        if first.poll() is None:
            first.kill()
    th.join(5)
    assert rc == 130, first.stderr.read()
    with h5py.File(out, "r") as f:           # a normal, valid, closed file
        g = f["runs/run001"]
        assert g.attrs["complete"] == False  # noqa: E712  (interrupted)
        c = g["sample_counter"][()]
        np.testing.assert_array_equal(c, np.arange(c.size, dtype=np.uint64))
        assert g.attrs["n_samples"] == c.size
        kinds = [e["kind"] for e in g["events"][()]]
        assert kinds[0] == b"start" and kinds[-1] == b"end" and b"interrupt" in kinds
        assert np.ptp(g["channels/force"][()]) > 5
    rec = read_run(out)
    assert rec.n_samples == c.size
    assert not runlock.lock_path(out).exists()


def test_writer_lock_against_another_process_and_a_stale_lock(tmp_path):
    path = tmp_path / "w.h5"
    fs = 10240.0
    proc = spawn_writer(path, rate=fs, seconds=60)
    reader = LineReader(proc)
    try:
        reader.wait_puts(6)
        time.sleep(0.3)     # past the first chunk flush
        specs = [ChannelSpec("force", "force", "N")]
        for mode in ("w", "w-", "a"):
            with pytest.raises(StreamError, match=f"being written by pid {proc.pid} on host"):
                RunWriter(path, specs, sample_rate_hz=fs, mode=mode).start()
        # a reader in this process is not blocked
        assert read_run(path).n_samples > 0
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    n = check_consistent(path, fs)     # the refused writers did not touch it
    assert n > 0
    # The killed writer left its lock file: stale (the kernel released the lock).
    assert runlock.lock_path(path).exists()
    w = RunWriter(path, [ChannelSpec("force", "force", "N")], sample_rate_hz=fs, mode="w")
    w.start()
    info = json.loads(runlock.lock_path(path).read_text())
    assert info["pid"] == os.getpid()
    w.close(complete=True)
    assert not runlock.lock_path(path).exists()


def test_two_writers_in_one_process_are_refused_too(tmp_path):
    path = tmp_path / "two.h5"
    specs = [ChannelSpec("force", "force", "N")]
    a = RunWriter(path, specs, sample_rate_hz=1000.0).start()
    with pytest.raises(StreamError, match="another RunWriter of this process"):
        RunWriter(path, specs, sample_rate_hz=1000.0, mode="w").start()
    a.close(complete=True)
    b = RunWriter(path, specs, sample_rate_hz=1000.0, mode="w").start()   # free after close
    b.close(complete=True)
    with h5py.File(path, "r") as f:
        assert f["runs/run001"].attrs["complete"] == True  # noqa: E712


def test_lock_is_counted_within_a_process(tmp_path):
    p = tmp_path / "x.h5"
    a = runlock.acquire(p)
    b = runlock.acquire(p)
    assert a is b and runlock.lock_path(p).exists()
    a.release()
    assert runlock.lock_path(p).exists()
    b.release()
    assert not runlock.lock_path(p).exists()
    runlock.acquire(p).release()     # free again


def test_two_runs_started_together_one_writes_the_other_exits_2(tmp_path):
    out = tmp_path / "RUN.h5"
    # real-time pacing: the winner holds the file for seconds, longer than the
    # two start-ups can differ
    cmd = [RIGCTL, "run", "stepped-sine", "--sim", "--out", str(out), "--overwrite",
           "--frequencies", "30", "--levels", "8", "--dwell", "4", "--settle", "0.1",
           "--rest", "0.1"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    res = [(p.wait(120), p.stdout.read(), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _, _ in res)
    assert codes == [0, 2], res
    loser = next(r for r in res if r[0] == 2)
    winner = procs[[r[0] for r in res].index(0)]
    assert f"being written by pid {winner.pid}" in loser[2] and len(loser[2].splitlines()) == 1
    rec = read_run(out)
    assert rec.complete and rec.n_samples > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["RUN.h5"]


def test_left_over_temporary_files_of_a_killed_start_are_removed(tmp_path):
    path = tmp_path / "RUN.h5"
    stale = [tmp_path / ".RUN.h5.new-99999", tmp_path / ".RUN.h5.recover-12345"]
    other = tmp_path / ".RUN.h5.notes"
    for p in stale + [other]:
        p.write_bytes(b"x" * 100)
    w = RunWriter(path, [ChannelSpec("force", "force", "N")], sample_rate_hz=1000.0, mode="w")
    w.start()
    w.close(complete=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".RUN.h5.notes", "RUN.h5"]


def test_two_names_of_one_file_share_the_lock(tmp_path):
    real = tmp_path / "data" / "RUN.h5"
    real.parent.mkdir()
    (tmp_path / "link").symlink_to(real.parent)
    specs = [ChannelSpec("force", "force", "N")]
    proc = spawn_writer(real, seconds=60)
    reader = LineReader(proc)
    try:
        reader.wait_puts(2)
        with pytest.raises(StreamError, match=f"pid {proc.pid}"):
            RunWriter(tmp_path / "link" / "RUN.h5", specs, sample_rate_hz=1000.0, mode="w").start()
    finally:
        proc.kill()
        proc.wait(10)
