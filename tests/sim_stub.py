"""Test helpers for the driver/simulator tests: a stand-in physics and rig fixtures.

``StubPhysics`` has the ``RigPhysics`` interface (set_drive, set_amplifier,
amplifier_state, reset_amplifier_fault, advance, laser_reading, time_s,
sample_index) with trivial, fast, deterministic signals: every channel is a
linear function of the drive.  The fixtures use the real ``RigPhysics`` when
it imports, unless ``RIGCTL_TEST_PHYSICS=stub``.
"""

from __future__ import annotations

import math
import os
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

CHANNELS = ("force", "displacement", "acceleration", "drive", "current")


class StubPhysics:
    def __init__(self, config=None):
        self.config = config if config is not None else SimpleNamespace(sample_rate_hz=51200.0)
        self.fs = float(self.config.sample_rate_hz)
        self._sample = 0
        self._phase = 0.0
        self.drive = dict(waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.1, offset_v=0.0,
                          output_on=False, sweep=None, noise_bandwidth_hz=None)
        self.amp = dict(enabled=False, gain=10.0, fault=None)
        self.calls: list[tuple] = []
        self._last = 0.0
        self.last_overload = {c: False for c in CHANNELS}

    @property
    def sample_index(self) -> int:
        return self._sample

    @property
    def time_s(self) -> float:
        return self._sample / self.fs

    def set_drive(self, waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.1, offset_v=0.0,
                  output_on=False, sweep=None, noise_bandwidth_hz=None):
        if frequency_hz >= self.fs / 2:
            raise ValueError("frequency above Nyquist")
        self.drive = dict(waveform=waveform, frequency_hz=frequency_hz,
                          amplitude_vpp=amplitude_vpp, offset_v=offset_v, output_on=output_on,
                          sweep=sweep, noise_bandwidth_hz=noise_bandwidth_hz)
        self.calls.append(("set_drive", dict(self.drive)))

    def set_amplifier(self, enabled: bool, gain: float | None = None):
        if gain is not None:
            self.amp["gain"] = float(gain)
        self.amp["enabled"] = bool(enabled) and self.amp["fault"] is None
        self.calls.append(("set_amplifier", enabled, gain))

    def amplifier_state(self) -> dict:
        on = self.amp["enabled"] and self.amp["fault"] is None
        v = self.amp["gain"] * self._last if on else 0.0
        return dict(current_a=v / 2.0, voltage_v=v, enabled=on, fault=self.amp["fault"])

    def reset_amplifier_fault(self):
        self.amp["fault"] = None
        self.amp["enabled"] = False

    def advance(self, n_samples):
        n = int(n_samples)
        d = self.drive
        t = np.arange(n) / self.fs
        if d["output_on"] and d["waveform"] in ("SIN", "SQU"):
            ph = self._phase + 2 * math.pi * d["frequency_hz"] * t
            v = 0.5 * d["amplitude_vpp"] * np.sin(ph) + d["offset_v"]
            if d["waveform"] == "SQU":
                v = 0.5 * d["amplitude_vpp"] * np.sign(np.sin(ph)) + d["offset_v"]
            self._phase = (self._phase + 2 * math.pi * d["frequency_hz"] * n / self.fs) % (2 * math.pi)
        elif d["output_on"] and d["waveform"] == "DC":
            v = np.full(n, d["offset_v"])
        else:
            v = np.zeros(n)
        on = self.amp["enabled"] and self.amp["fault"] is None
        u = v * (self.amp["gain"] if on else 0.0)
        self._sample += n
        if n:
            self._last = float(v[-1])
        return {"force": 0.1 * u, "displacement": 0.05 * u, "acceleration": 0.01 * u,
                "drive": v, "current": 0.05 * u}

    def laser_reading(self) -> dict:
        on = self.amp["enabled"] and self.amp["fault"] is None
        x = 1e-4 * self._last * (self.amp["gain"] if on else 0.0)
        return dict(displacement_m=x, status="OK")


def make_physics():
    """Real RigPhysics if available (and not overridden), else StubPhysics."""
    if os.environ.get("RIGCTL_TEST_PHYSICS", "") != "stub":
        try:
            from rigctl.sim import RigConfig, RigPhysics
            return RigPhysics(RigConfig())
        except ImportError:
            pass
    return StubPhysics()


def make_rig(fast=True, faults=None, physics=None, **opts):
    from rigctl.sim.rig import SimOptions, SimulatedRig
    physics = physics if physics is not None else make_physics()
    return SimulatedRig(getattr(physics, "config", None), physics=physics, fast=fast,
                        faults=faults, options=SimOptions(**opts))


def sim_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("sim-")]


def wait_no_sim_threads(timeout=5.0) -> list[threading.Thread]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [t for t in sim_threads() if t.is_alive()]
        if not left:
            return []
        time.sleep(0.02)
    return [t for t in sim_threads() if t.is_alive()]


@pytest.fixture(scope="module")
def shared_rig():
    """One fast rig for a whole test module (faults cleared after each use)."""
    r = make_rig(fast=True).start()
    try:
        yield r
    finally:
        r.stop()
        assert r.internal_errors() == 0
        assert not wait_no_sim_threads()
