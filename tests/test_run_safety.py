"""Safety of rigctl run on the simulated rig: every broken limit and every
injected instrument fault switches the generator output off (as the
simulated generator itself reports it) within 100 ms of detection, records
the event in the run file and ends with the documented exit status."""

import threading
import time

import h5py
import numpy as np
import pytest

from rigctl.commands.run import execute
from rigctl.plans import load_plan
from rigctl.rig_setup import Rig, sensors_from_sim_config
from rigctl.safety import EXIT_FAULT, EXIT_LIMIT, EXIT_OK, Watchdog
from rigctl.plans import Limits
from rigctl.sim.rig import SimOptions, SimulatedRig

BASE = {"frequencies_hz": [30.0], "levels": [8.0, 20.0], "dwell_s": 0.3, "settle_s": 0.1,
        "rest_s": 0.1}


class OutputWatcher(threading.Thread):
    """Polls the simulated generator's own output state every 0.5 ms."""

    def __init__(self, sim):
        super().__init__(daemon=True)
        self.sim = sim
        self.samples = []
        self.stop = threading.Event()
        self.amp_enabled = None

    def run(self):
        while not self.stop.is_set():
            self.samples.append((time.monotonic(), bool(self.sim.generator.output)))
            self.amp_enabled = bool(self.sim.amplifier.enabled)
            time.sleep(0.0005)

    def off_after(self, t0):
        for t, on in self.samples:
            if t >= t0 and not on:
                return t
        return None

    def was_on_before(self, t0):
        return any(on for t, on in self.samples if t <= t0)


def run_sim(tmp_path, overrides=None, *, faults=None, options=None, sensors=None, after_first=None,
            fast=True):
    sim = SimulatedRig(fast=fast, faults=faults, options=options or SimOptions())
    sim.start()
    cal = sensors_from_sim_config(sim.config)
    if sensors:
        for name, kw in sensors.items():
            for k, v in kw.items():
                setattr(cal[name], k, v)
    rig = Rig(sim.resources(), sensors=cal, sim=sim)
    o = dict(BASE)
    o.update(overrides or {})
    plan = load_plan("stepped-sine", o, simulated=True)
    out = tmp_path / "RUN.h5"
    lines = []
    watcher = OutputWatcher(sim)
    watcher.start()

    def hook(eng):
        if after_first is None:
            return

        def later():
            while not eng.results and not eng.shutdown.tripped:
                time.sleep(0.005)
            after_first(sim, eng)
        threading.Thread(target=later, daemon=True).start()

    try:
        status, eng = execute(rig, plan, out, printer=lines.append, engine_hook=hook)
    finally:
        watcher.stop.set()
        watcher.join()
        rig.close()
    return status, eng, watcher, out, lines


def events_of(path):
    with h5py.File(path, "r", swmr=True) as f:
        g = f["runs/run001"]
        ev = g["events"][:]
        return [(e["kind"].decode(), e["message"].decode()) for e in ev], \
            bool(g.attrs.get("complete", False))


def assert_stopped(status, eng, watcher, out, *, want_status, kind, text):
    assert status == want_status, (eng.shutdown.trip if eng else None)
    trip = eng.shutdown.trip
    assert trip is not None and trip.kind == kind
    assert text in trip.message
    assert watcher.was_on_before(eng.t_detect), "the fault should hit while driving"
    t_off = watcher.off_after(eng.t_detect)
    assert t_off is not None and t_off - eng.t_detect < 0.100, t_off and t_off - eng.t_detect
    print(f"{text}: output off {1e3 * (t_off - eng.t_detect):.1f} ms after detection")
    events, complete = events_of(out)
    assert not complete
    assert any(k == kind and text in m for k, m in events), events
    assert any(k == "output_off" for k, m in events)
    # the amplifier was disabled too
    assert watcher.amp_enabled is False


# ------------------------------------------------------------------ limits

def test_clean_short_run_for_reference(tmp_path):
    status, eng, watcher, out, lines = run_sim(tmp_path)
    assert status == EXIT_OK and eng.shutdown.trip is None
    assert not watcher.samples[-1][1]
    events, complete = events_of(out)
    assert complete


@pytest.mark.parametrize("overrides, text", [
    ({"limits.peak_acceleration_m_s2": 20.0}, "peak acceleration"),
    ({"limits.stroke_m": 0.0008}, "displacement stroke"),
    ({"limits.amplifier_current_a": 0.3}, "amplifier current"),
    ({"level_units": "m/s^2", "levels": [30.0], "limits.force_n": 3.0}, "force"),
])
def test_broken_limit_ramps_down_output_off_exit_3(tmp_path, overrides, text):
    status, eng, watcher, out, _ = run_sim(tmp_path, overrides)
    assert_stopped(status, eng, watcher, out, want_status=EXIT_LIMIT, kind="limit", text=text)


def test_drive_voltage_limit(tmp_path):
    # a drive monitor calibrated at half its real sensitivity reads double:
    # the drive looks twice what the controller set and breaks the limit
    status, eng, watcher, out, _ = run_sim(tmp_path, {"limits.drive_voltage_v": 0.5},
                                           sensors={"drive": {"sensitivity": 0.5}})
    assert_stopped(status, eng, watcher, out, want_status=EXIT_LIMIT, kind="limit",
                   text="drive voltage")


def test_sensor_overload_is_a_broken_limit(tmp_path):
    status, eng, watcher, out, _ = run_sim(
        tmp_path, faults={"digitizer": {"overload": ["acceleration"], "overload_after_s": 1.5}})
    assert_stopped(status, eng, watcher, out, want_status=EXIT_LIMIT, kind="limit",
                   text="acceleration overloaded")


def test_watchdog_checks_every_block_against_every_limit():
    w = Watchdog(Limits(peak_acceleration_m_s2=10, stroke_m=1e-3, force_n=5, drive_voltage_v=1,
                        amplifier_current_a=2))
    ok = {"acceleration": np.ones(4), "displacement": np.full(4, 5e-4), "force": np.ones(4),
          "drive": np.full(4, 0.5), "current": np.ones(4)}
    assert w.check_block(ok) is None
    for name, bad in [("acceleration", 11), ("displacement", 2e-3), ("force", -6), ("drive", 1.2),
                      ("current", 2.5)]:
        d = dict(ok)
        d[name] = np.r_[np.zeros(3), bad]
        assert w.check_block(d) is not None, name
    assert "overloaded" in w.check_block(ok, {"force": True})
    assert w.blocks_checked == 7


# ------------------------------------------------------------------ instrument faults

def test_amplifier_over_current_trip_is_a_fault_exit_4(tmp_path):
    status, eng, watcher, out, _ = run_sim(tmp_path, faults={"amplifier": {"over_current_after_s": 1.0}})
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault",
                   text="amplifier tripped")


def test_digitizer_connection_lost_is_a_fault_exit_4(tmp_path):
    status, eng, watcher, out, _ = run_sim(tmp_path, faults={"digitizer": {"drop_after": 150}})
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault", text="digitizer")


def test_digitizer_timeout_is_a_fault_exit_4(tmp_path):
    status, eng, watcher, out, _ = run_sim(tmp_path, faults={"digitizer": {"no_reply_after": 150}})
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault", text="digitizer")


def test_generator_error_is_a_fault_exit_4(tmp_path):
    def inject(sim, eng):
        sim.inject("generator", error_on={"VOLT": -222})
    status, eng, watcher, out, _ = run_sim(tmp_path, after_first=inject)
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault", text="generator")


def test_generator_timeout_is_a_fault_exit_4(tmp_path):
    def inject(sim, eng):
        sim.inject("generator", no_reply_on=["VOLT"])
    status, eng, watcher, out, _ = run_sim(tmp_path, after_first=inject)
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault", text="generator")


def test_laser_alarm_is_a_fault_exit_4(tmp_path):
    def inject(sim, eng):
        sim.inject("laser", alarm=True)
    status, eng, watcher, out, _ = run_sim(tmp_path, {"levels": [8.0, 20.0, 30.0]}, after_first=inject)
    assert_stopped(status, eng, watcher, out, want_status=EXIT_FAULT, kind="fault", text="laser")
