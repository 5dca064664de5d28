"""SIGTERM and SIGHUP during `rigctl run` and `rigctl check`: the drive is
off within 100 ms of the signal -- as the simulated instruments record it,
not as rigctl's log says -- the run file is closed, and the exit status is
the documented one (143 for SIGTERM, 129 for SIGHUP).

The simulated rig runs in this test's process (real time); rigctl runs in
its own process and reaches it through the instrument addresses, as it
would a real bench.  Both processes stamp with CLOCK_MONOTONIC."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import pytest

from rigctl.sim.rig import SimulatedRig

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
STATUS = {signal.SIGTERM: 143, signal.SIGHUP: 129}
DEADLINE_S = 0.100


@pytest.fixture
def sim():
    s = SimulatedRig(fast=False)
    s.start()
    yield s
    s.stop()


def _instruments(sim):
    out = []
    for name, res in sim.resources().items():
        out += ["--instrument", f"{name}={res}"]
    return out


def _start(args):
    p = subprocess.Popen([RIGCTL, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    lines = []

    def reader():
        for line in p.stdout:
            lines.append(line.rstrip("\n"))
    th = threading.Thread(target=reader, daemon=True)
    th.start()
    return p, lines, th


def _wait_driving(sim, p, lines, timeout=60.0, after_s=0.3):
    """Until the simulated generator's output is on and the amplifier enabled."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if sim.generator.output and sim.amplifier.enabled:
            time.sleep(after_s)
            assert sim.generator.output and sim.amplifier.enabled
            return
        assert p.poll() is None, "\n".join(lines) + p.stderr.read()
        time.sleep(0.002)
    raise AssertionError("never drove:\n" + "\n".join(lines))


def _signal_and_wait(sim, p, sig):
    t_sig = time.monotonic()
    os.kill(p.pid, sig)
    rc = p.wait(30)
    seen = sim.drive_off_since(t_sig)
    return rc, t_sig, seen


def _assert_off_in_time(sim, t_sig, seen):
    assert seen["generator"] is not None and seen["amplifier"] is not None, sim.state_log[-4:]
    dg, da = seen["generator"] - t_sig, seen["amplifier"] - t_sig
    assert 0 <= dg < DEADLINE_S, dg
    assert 0 <= da < DEADLINE_S, da
    assert not sim.generator.output and not sim.amplifier.enabled
    return dg, da


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_during_run_drive_off_file_closed_documented_status(tmp_path, sim, sig):
    out = tmp_path / "RUN.h5"
    p, lines, th = _start(["run", "stepped-sine", "--out", str(out), "--frequencies", "30",
                           "--levels", "8,12", "--dwell", "3", "--settle", "0.1", "--rest",
                           "0.1", *_instruments(sim)])
    try:
        _wait_driving(sim, p, lines)
        rc, t_sig, seen = _signal_and_wait(sim, p, sig)
    finally:
        if p.poll() is None:
            p.kill()
    th.join(5)
    err = p.stderr.read()
    assert rc == STATUS[sig], "\n".join(lines) + err
    dg, da = _assert_off_in_time(sim, t_sig, seen)
    print(f"{sig.name} during run: generator off {1e3 * dg:.1f} ms, amplifier disabled "
          f"{1e3 * da:.1f} ms after the signal")
    # closed: a plain open (no SWMR) works, and the run says it is incomplete
    with h5py.File(out, "r") as f:
        g = f["runs/run001"]
        assert g.attrs["complete"] == False  # noqa: E712
        ev = [(e["kind"].decode(), e["message"].decode()) for e in g["events"][:]]
        assert g["sample_counter"].shape[0] > 0
    kinds = [k for k, _ in ev]
    assert ("interrupt", f"{sig.name}: terminated by a signal") in ev, ev
    assert "output_off" in kinds and "shutdown_step" in kinds and kinds[-1] == "end"
    off = [m for k, m in ev if k == "output_off"][-1]
    assert "after interrupt detected (within 100 ms)" in off, off
    assert f"stopped: interrupt: {sig.name}" in err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_during_check_drive_off_documented_status(sim, sig):
    p, lines, th = _start(["check", *_instruments(sim)])
    try:
        _wait_driving(sim, p, lines, after_s=0.1)
        rc, t_sig, seen = _signal_and_wait(sim, p, sig)
    finally:
        if p.poll() is None:
            p.kill()
    th.join(5)
    text = "\n".join(lines)
    assert rc == STATUS[sig], text + p.stderr.read()
    dg, da = _assert_off_in_time(sim, t_sig, seen)
    print(f"{sig.name} during check: generator off {1e3 * dg:.1f} ms, amplifier disabled "
          f"{1e3 * da:.1f} ms after the signal")
    assert f"check stopped by {sig.name}" in text
    assert "ok    generator power-on state: output off after *RST" in text


def test_closed_terminal_is_a_sighup_exit_129(tmp_path, sim):
    # rigctl on its own controlling terminal, which then goes away (an SSH
    # session dropped): the kernel sends SIGHUP and every later write to the
    # terminal fails; the run still stops safely and exits 129
    import fcntl
    import pty
    import termios
    out = tmp_path / "RUN.h5"
    master, slave = pty.openpty()

    def own_terminal():
        os.setsid()
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    p = subprocess.Popen([RIGCTL, "run", "stepped-sine", "--out", str(out), "--frequencies",
                          "30", "--levels", "8,12", "--dwell", "3", "--settle", "0.1",
                          "--rest", "0.1", *_instruments(sim)],
                         stdin=slave, stdout=slave, stderr=slave, preexec_fn=own_terminal,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    os.close(slave)
    got = bytearray()
    stop = threading.Event()

    def drain():
        # never blocked in read(): a close() of the master must really close it
        import select
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.01)
            if r:
                try:
                    data = os.read(master, 4096)
                except OSError:
                    return
                if not data:
                    return
                got.extend(data)
    th = threading.Thread(target=drain, daemon=True)
    th.start()
    try:
        _wait_driving(sim, p, [])
        stop.set()
        th.join(5)
        t_hup = time.monotonic()
        os.close(master)                 # the terminal is gone
        rc = p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    seen = sim.drive_off_since(t_hup)
    assert rc == 129, got.decode(errors="replace")
    _assert_off_in_time(sim, t_hup, seen)
    with h5py.File(out, "r") as f:
        g = f["runs/run001"]
        assert g.attrs["complete"] == False  # noqa: E712
        kinds = [e["kind"].decode() for e in g["events"][:]]
        msgs = [e["message"].decode() for e in g["events"][:]]
    assert "SIGHUP: terminated by a signal" in msgs and kinds[-1] == "end"


def test_sigterm_on_run_with_sim_in_process(tmp_path):
    # the reproduction: `kill PID` on `rigctl run --sim`; the
    # simulated instruments die with the process, so the file is the witness
    out = tmp_path / "RUN.h5"
    p, lines, th = _start(["run", "stepped-sine", "--sim", "--out", str(out), "--frequencies",
                           "30", "--levels", "8,12", "--dwell", "3", "--settle", "0.1"])
    try:
        t_end = time.monotonic() + 60
        while not any("recording a" in l for l in list(lines)):
            assert time.monotonic() < t_end and p.poll() is None, "\n".join(lines)
            time.sleep(0.01)
        p.send_signal(signal.SIGTERM)
        rc = p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    th.join(5)
    assert rc == 143
    with h5py.File(out, "r") as f:
        ev = [(float(e["time_s"]), e["kind"].decode(), e["message"].decode())
              for e in f["runs/run001/events"][:]]
    t_sig = next(t for t, k, m in ev if k == "interrupt" and m.startswith("SIGTERM"))
    off = next((t, m) for t, k, m in ev if k == "output_off" and "interrupt detected" in m)
    assert 0 <= off[0] - t_sig < DEADLINE_S and "within 100 ms" in off[1], off
    steps = [m for t, k, m in ev if k == "shutdown_step"]
    assert any(m.startswith("ramp down") for m in steps)
    assert any(m.startswith("generator output off at") for m in steps)
    assert any(m.startswith("amplifier disabled at") for m in steps)
