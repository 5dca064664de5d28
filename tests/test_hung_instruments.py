"""An instrument that stops answering mid-dwell ends in drive-off within its
stated deadline, as the simulated instruments themselves record it (their
drive-state log), and the run file records the detection, each shutdown
step and the latency.

Deadlines (README, Safety): a digitizer with no new block for
max(3 block periods, 0.25 s) is a fault; the generator, the amplifier and
the laser head are polled every 0.1 s with a 1 s reply timeout; drive off
(generator output off or amplifier disabled, whichever comes first) follows
detection within 100 ms."""

import re
import threading
import time

import h5py
import pytest

from rigctl.commands.run import execute
from rigctl.engine import MONITOR_PERIOD_S, POLL_TIMEOUT_S
from rigctl.plans import load_plan
from rigctl.rig_setup import Rig, sensors_from_sim_config
from rigctl.safety import EXIT_FAULT, STALL_MIN_S
from rigctl.sim.rig import SimulatedRig

PLAN = {"frequencies_hz": [30.0], "levels": [8.0], "dwell_s": 1.5, "settle_s": 0.1,
        "rest_s": 0.1}
#: scheduling slack on a loaded 2-core test machine [s]
SLACK_S = 0.4
LATENCY = re.compile(r"drive off ([0-9.]+) ms after")
STEP_AT = re.compile(r"at \+([0-9.]+) ms")


def run_with_hang(tmp_path, instrument, *, trigger="recording a", delay_s=0.3, keys=None,
                  plan=None):
    """Run a short real-time stepped sine; ``delay_s`` after the status line
    containing ``trigger`` the instrument stops answering (every message
    from then on is swallowed, on every connection)."""
    sim = SimulatedRig(fast=False)
    sim.start()
    rig = Rig(sim.resources(), sensors=sensors_from_sim_config(sim.config), sim=sim)
    o = dict(PLAN)
    o.update(plan or {})
    out = tmp_path / "RUN.h5"
    lines = []
    injected = {}

    def hook(eng):
        def later():
            t_end = time.monotonic() + 60
            while time.monotonic() < t_end and not eng.shutdown.tripped:
                if any(trigger in l for l in list(lines)):
                    time.sleep(delay_s)
                    injected["t"] = time.monotonic()
                    sim.inject(instrument, **(keys or {"no_reply_after": 0}))
                    return
                time.sleep(0.005)
        threading.Thread(target=later, daemon=True).start()

    try:
        status, eng = execute(rig, load_plan("stepped-sine", o, simulated=True), out,
                              printer=lines.append, engine_hook=hook)
    finally:
        rig.close()
    assert "t" in injected, "\n".join(lines)
    return status, eng, sim, out, injected["t"], lines


def events_of(path):
    with h5py.File(path, "r") as f:
        g = f["runs/run001"]
        return [(float(e["time_s"]), e["kind"].decode(), e["message"].decode())
                for e in g["events"][:]], bool(g.attrs.get("complete", False))


def check_trip_record(out, eng, *, text):
    """The file: the fault at detection, one shutdown_step per step (timed at
    its completion, after the detection), output_off with the latency."""
    events, complete = events_of(out)
    assert not complete
    trip = eng.shutdown.trip
    faults = [(t, m) for t, k, m in events if k == "fault" and text in m]
    assert faults, events
    t_fault = faults[0][0]
    steps = [(t, m) for t, k, m in events if k == "shutdown_step"]
    assert len(steps) == len(trip.steps) >= 2, events
    for (t, m), st in zip(steps, trip.steps):
        assert t >= t_fault - 1e-6, (t, t_fault, m)
        # the time written is the step's completion, as the message says
        ms = float(STEP_AT.search(m).group(1))
        assert abs((t - t_fault) * 1e3 - ms) < 2.0, (t - t_fault, m)
    offs = [(t, m) for t, k, m in events if k == "output_off" and "detected" in m]
    assert len(offs) == 1, events
    lat_ms = float(LATENCY.search(offs[0][1]).group(1))
    assert abs((offs[0][0] - t_fault) * 1e3 - lat_ms) < 2.0
    assert lat_ms < 100.0 and "within 100 ms" in offs[0][1]
    return events, steps, lat_ms


def sim_drive_off(sim, eng):
    """When the simulated instruments saw the drive go off, after detection."""
    seen = sim.drive_off_since(eng.t_detect)
    assert seen["drive"] is not None, sim.state_log[-5:]
    return seen


def test_digitizer_stall_is_a_fault_within_its_deadline(tmp_path):
    status, eng, sim, out, t_hang, lines = run_with_hang(tmp_path, "digitizer")
    assert status == EXIT_FAULT
    trip = eng.shutdown.trip
    assert trip.kind == "fault" and trip.message.startswith("digitizer: no new samples")
    # detected within the stall deadline of the last block before the hang
    assert eng.stall_deadline_s == pytest.approx(max(3 * eng.block / eng.fs, STALL_MIN_S))
    assert t_hang < eng.t_detect < t_hang + eng.stall_deadline_s + SLACK_S
    seen = sim_drive_off(sim, eng)
    assert seen["generator"] - eng.t_detect < 0.100
    assert seen["amplifier"] - eng.t_detect < 0.100
    check_trip_record(out, eng, text="no new samples")
    print(f"digitizer: detected {1e3 * (eng.t_detect - t_hang):.0f} ms after the hang, drive "
          f"off {1e3 * (seen['drive'] - eng.t_detect):.1f} ms after detection")


def test_generator_hang_disables_the_amplifier_at_once_then_retries(tmp_path):
    status, eng, sim, out, t_hang, lines = run_with_hang(tmp_path, "generator")
    assert status == EXIT_FAULT
    trip = eng.shutdown.trip
    assert trip.message.startswith("generator:"), trip
    assert t_hang < eng.t_detect < t_hang + MONITOR_PERIOD_S + POLL_TIMEOUT_S + SLACK_S
    seen = sim_drive_off(sim, eng)
    # the generator answers nobody: the amplifier stopped the drive, at once
    assert seen["generator"] is None
    assert seen["amplifier"] - eng.t_detect < 0.100
    events, steps, lat = check_trip_record(out, eng, text="generator")
    texts = [m for _, m in steps]
    assert any(m.startswith("amplifier disabled at") for m in texts), texts
    assert any(m.startswith("generator output off FAILED") for m in texts), texts
    assert any(m.startswith("generator output off (second connection) FAILED") for m in texts)


def test_generator_hung_on_its_connection_is_switched_off_from_a_second_one(tmp_path):
    # a generator that ignores the run's connection only (its LAN stack
    # stuck on one socket) still takes OUTP OFF from a new connection
    status, eng, sim, out, t_hang, lines = run_with_hang(
        tmp_path, "generator", keys={"no_reply_after": 0, "no_reply_scope": "connection"})
    assert status == EXIT_FAULT and eng.shutdown.trip.message.startswith("generator:")
    seen = sim_drive_off(sim, eng)
    assert seen["amplifier"] - eng.t_detect < 0.100
    assert seen["generator"] is not None and seen["generator"] - eng.t_detect < 0.5
    assert not sim.generator.output
    events, steps, lat = check_trip_record(out, eng, text="generator")
    assert any(m.startswith("generator output off (second connection) at") for _, m in steps)


def test_amplifier_hang_output_off_at_once(tmp_path):
    status, eng, sim, out, t_hang, lines = run_with_hang(tmp_path, "amplifier")
    assert status == EXIT_FAULT
    trip = eng.shutdown.trip
    assert trip.message.startswith("amplifier:"), trip
    assert t_hang < eng.t_detect < t_hang + MONITOR_PERIOD_S + POLL_TIMEOUT_S + SLACK_S
    seen = sim_drive_off(sim, eng)
    assert seen["generator"] - eng.t_detect < 0.100
    assert seen["amplifier"] is None           # it answers nobody
    check_trip_record(out, eng, text="amplifier")


def test_laser_hang_is_a_laser_fault_exit_4(tmp_path):
    status, eng, sim, out, t_hang, lines = run_with_hang(tmp_path, "laser")
    assert status == EXIT_FAULT
    trip = eng.shutdown.trip
    assert trip.message.startswith("laser:") and "amplifier" not in trip.message, trip
    assert t_hang < eng.t_detect < t_hang + 2 * MONITOR_PERIOD_S + POLL_TIMEOUT_S + SLACK_S
    seen = sim_drive_off(sim, eng)
    assert seen["generator"] - eng.t_detect < 0.100
    assert seen["amplifier"] - eng.t_detect < 0.100
    check_trip_record(out, eng, text="laser")


@pytest.mark.parametrize("instrument", ["laser", "amplifier"])
def test_hang_at_the_end_of_the_plan_is_still_a_fault(tmp_path, instrument):
    # the hang starts as the last dwell ends: whether the monitor sees it in
    # the last rest or in its final poll after the plan, it is a fault of
    # that instrument, on record, and the exit status says so
    status, eng, sim, out, t_hang, lines = run_with_hang(
        tmp_path, instrument, delay_s=0.0, trigger="dwell 1.5 s:",
        plan={"rest_s": 0.05})
    assert status == EXIT_FAULT, "\n".join(lines)
    assert eng.shutdown.trip.message.startswith(f"{instrument}:")
    events, complete = events_of(out)
    assert not complete
    assert any(k == "fault" and m.startswith(f"{instrument}:") for _, k, m in events), events
    assert not sim.generator.output


def test_digitizer_connection_closed_by_fin_within_the_stall_deadline(tmp_path):
    # an orderly close (FIN) mid-dwell used to leave the drive on for ~10 s
    status, eng, sim, out, t_hang, lines = run_with_hang(
        tmp_path, "digitizer", keys={"drop_after": 0, "drop_mode": "close"})
    assert status == EXIT_FAULT
    assert eng.shutdown.trip.message.startswith("digitizer:"), eng.shutdown.trip
    assert t_hang < eng.t_detect < t_hang + eng.stall_deadline_s + SLACK_S
    seen = sim_drive_off(sim, eng)
    assert seen["drive"] - eng.t_detect < 0.100
    check_trip_record(out, eng, text="digitizer")


def test_digitizer_hang_during_the_check_loop(tmp_path):
    # rigctl check in its own process against this process's simulated rig
    import os
    import subprocess
    import sys
    from pathlib import Path
    sim = SimulatedRig(fast=False)
    sim.start()
    try:
        args = [str(Path(sys.executable).parent / "rigctl"), "check"]
        for name, res in sim.resources().items():
            args += ["--instrument", f"{name}={res}"]
        p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            t_end = time.monotonic() + 60
            while not (sim.generator.output and sim.amplifier.enabled):
                assert time.monotonic() < t_end and p.poll() is None
                time.sleep(0.002)
            time.sleep(0.2)
            t_hang = time.monotonic()
            sim.inject("digitizer", no_reply_after=0)
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        seen = sim.drive_off_since(t_hang)
    finally:
        sim.stop()
    assert p.returncode == EXIT_FAULT, out + err
    assert "FAIL  loop check: digitizer: no new samples" in out, out
    assert seen["generator"] is not None and seen["amplifier"] is not None
    assert seen["drive"] - t_hang < STALL_MIN_S + 0.100 + SLACK_S, seen["drive"] - t_hang
