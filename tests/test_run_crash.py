"""kill -9 and Ctrl-C of a running `rigctl run --sim` (real-time pacing)."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
LINE = re.compile(r"^\[\s*([0-9.]+) s\]")
ARGS = ["--frequencies", "30", "--levels", "8,12,16,20,24", "--dwell", "2", "--settle", "0.2",
        "--rest", "0.2"]


def _start(out):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([RIGCTL, "run", "stepped-sine", "--sim", "--out", str(out), *ARGS],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines = []

    def reader():
        for line in p.stdout:
            lines.append((time.monotonic(), line.rstrip("\n")))
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    return p, lines, th


def _wait_for(lines, pred, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        for t, l in list(lines):
            if pred(l):
                return t, l
        time.sleep(0.02)
    raise AssertionError("no such line: " + "\n".join(l for _, l in lines))


def _info(path):
    r = subprocess.run([RIGCTL, "info", str(path), "--json"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_kill_9_leaves_a_readable_file_with_every_sample_up_to_1_s_before(tmp_path):
    out = tmp_path / "RUN.h5"
    p, lines, th = _start(out)
    try:
        # let it drive for a while: into the first dwell
        _wait_for(lines, lambda l: "ok" in l and "level" in l and l.startswith("["), 60)
        time.sleep(1.5)
        stamped = [(t, float(LINE.match(l).group(1))) for t, l in list(lines) if LINE.match(l)]
        os.kill(p.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    # acquisition time at the kill, from the last status line and the wall clock since
    t_line, acq_line = stamped[-1]
    acq_at_kill = acq_line + (t_kill - t_line)
    with h5py.File(out, "r", swmr=True) as f:
        g = f["runs/run001"]
        fs = g.attrs["sample_rate_hz"]
        assert "complete" not in g.attrs
        n = {k: g["channels"][k].shape[0] for k in g["channels"]}
        counter = g["sample_counter"][:]
        m = len(counter)
        assert m > 0 and all(v >= m for v in n.values())
        assert np.array_equal(counter, np.arange(m, dtype=np.uint64))   # consistent, no break
        for k in g["channels"]:
            x = g["channels"][k][:m]
            assert np.all(np.isfinite(x)), k
        assert np.ptp(g["channels/force"][:m]) > 5     # real drive data were kept
        segs = g["segments"][:]
        assert len(segs) >= 1
    assert m / fs >= acq_at_kill - 1.0, (m / fs, acq_at_kill)
    print(f"kept {m / fs:.2f} s of {acq_at_kill:.2f} s acquired at the kill")
    info = _info(out)
    assert info["complete"] is False and info["state"] == "open-or-crashed"


def test_ctrl_c_once_ramps_down_closes_the_file_exit_130(tmp_path):
    out = tmp_path / "RUN.h5"
    p, lines, th = _start(out)
    try:
        _wait_for(lines, lambda l: "ok" in l and "level" in l and l.startswith("["), 60)
        p.send_signal(signal.SIGINT)
        rc = p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    th.join(5)
    assert rc == 130, "\n".join(l for _, l in lines) + p.stderr.read()
    info = _info(out)
    assert info["complete"] is False and info["state"] == "closed-incomplete"
    kinds = [e["kind"] for e in info["events"]]
    assert "interrupt" in kinds and "output_off" in kinds and kinds[-1] == "end"


def test_ctrl_c_twice_switches_off_at_once_exit_130(tmp_path):
    out = tmp_path / "RUN.h5"
    p, lines, th = _start(out)
    try:
        _wait_for(lines, lambda l: "ok" in l and "level" in l and l.startswith("["), 60)
        p.send_signal(signal.SIGINT)
        time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        rc = p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    th.join(5)
    assert rc == 130
    text = "\n".join(l for _, l in lines)
    assert "second Ctrl-C" in text
    info = _info(out)
    assert info["state"] == "closed-incomplete"
