"""Connect to the instruments, bring them into a known state, describe the sensors.

``--sim`` starts a :class:`~rigctl.sim.rig.SimulatedRig` in this process
(``--fast``: faster than real time) and connects to it through the same
drivers and transports as to the real rig; ``--sim-config FILE`` is the
simulator's TOML (physics keys, ``[sim]``, ``[faults.*]``, as for
``rigctl sim --config``).

Sensors (:class:`SensorCal`) – what the digitizer inputs carry
---------------------------------------------------------------
=============  ============  ==============  ========  =========================
input label    quantity      sensitivity     coupling  notes
=============  ============  ==============  ========  =========================
force          force [N]     22.5 mV/N       AC, IEPE  ICP force link
displacement   displacement  1 V/mm          DC        laser head analog output,
               [m]                                     0.2 ms internal latency
acceleration   acceleration  1.0197 mV/m/s²  AC, IEPE  10 mV/g accelerometer
               [m/s^2]
drive          voltage [V]   1 V/V           DC        generator output monitor
current        current [A]   0.1 V/A         DC        amplifier current monitor
=============  ============  ==============  ========  =========================

With ``--sim`` the sensitivities are this table's (the calibration sheet),
latencies and input ranges the simulator's (:func:`sensors_from_sim_config`).
Sensitivities are also written to the digitizer (``CHAN<n>:SENS``) and
into the run file.

Conditioning applied before samples are recorded (so the recorded channels
are time-aligned physical quantities; each channel's attributes say what
was done): volts / sensitivity → SI; AC-coupled inputs are corrected for
the digitizer's first-order 0.5 Hz high-pass (its exact inverse,
``ac_corrected_hz``); a sensor latency (the laser's 0.2 ms) is removed by
reading that channel ``latency_s`` later (4-point Lagrange interpolation,
``latency_corrected_s``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .drivers import (AsciiPowerAmplifier, Digitizer, FunctionGenerator, LaserHead, RigError)

__all__ = ["SensorCal", "DEFAULT_SENSORS", "AC_CORNER_HZ", "Rig", "start_sim", "block_size_for"]

#: -3 dB corner of the digitizer's AC coupling [Hz] (first order).
AC_CORNER_HZ = 0.5


@dataclass
class SensorCal:
    label: str
    quantity: str
    units: str
    sensitivity: float          # V per unit
    coupling: str = "DC"
    iepe: bool = False
    latency_s: float = 0.0
    range_v: float = 10.0
    noise_limit: float = math.inf   # largest acceptable noise std at rest [units]

    @property
    def sensitivity_units(self) -> str:
        return f"V/{self.units}"

    def as_json(self) -> dict:
        return dataclasses.asdict(self)


def _defaults() -> dict[str, SensorCal]:
    return {
        "force": SensorCal("force", "force", "N", 0.0225, "AC", True, 0.0, 5.0, noise_limit=0.05),
        "displacement": SensorCal("displacement", "displacement", "m", 1000.0, "DC", False,
                                  0.2e-3, 10.0, noise_limit=20e-6),
        "acceleration": SensorCal("acceleration", "acceleration", "m/s^2", 1.0197e-3, "AC", True,
                                  0.0, 5.0, noise_limit=0.5),
        "drive": SensorCal("drive", "voltage", "V", 1.0, "DC", False, 0.0, 10.0, noise_limit=0.01),
        "current": SensorCal("current", "current", "A", 0.1, "DC", False, 0.0, 10.0,
                             noise_limit=0.05),
    }


DEFAULT_SENSORS = _defaults()


def sensors_from_sim_config(cfg) -> dict[str, SensorCal]:
    """The calibration sheet used with a simulated rig: the nominal
    sensitivities of the table above (what the lab believes), the latency
    and input range of the simulator's sensors.  A simulator config that
    changes a sensitivity (a reversed or mis-calibrated sensor) thus makes
    the hardware differ from the sheet, as on a real bench, and ``rigctl
    check`` catches it."""
    out = _defaults()
    for name, cal in out.items():
        sc = getattr(cfg.sensors, name, None)
        if sc is None:
            continue
        cal.latency_s = float(sc.latency_s)
        cal.range_v = float(sc.range_v)
    return out


def block_size_for(fs: float) -> int:
    """Samples per fetch: a power of two near 25 ms (256 .. 8192)."""
    n = 1 << int(round(math.log2(max(1.0, fs * 0.025))))
    return int(min(8192, max(256, n)))


def start_sim(*, fast: bool, config_path=None):
    """Start a simulated rig in this process; returns it (``.resources()``)."""
    from .sim.rig import SimulatedRig, load_sim_config

    cfg = load_sim_config(config_path)        # SimConfigError -> caller's usage error
    rig = SimulatedRig(cfg.rig, fast=bool(fast or cfg.sim.fast), faults=cfg.faults,
                       options=cfg.sim)
    rig.start()
    return rig


class Rig:
    """The four instruments of the bench, connected (any may be None)."""

    def __init__(self, resources: dict, *, sensors: dict | None = None, sim=None,
                 timeout_s: float = 1.0):
        self.resources = {k: v for k, v in resources.items() if v}
        self.sensors = dict(sensors or DEFAULT_SENSORS)
        self.sim = sim
        self.timeout_s = float(timeout_s)
        self.generator = None
        self.digitizer = None
        self.amplifier = None
        self.laser = None
        self.identities: dict[str, dict] = {}
        self.problems: list[str] = []
        self.channel_map: dict[str, int] = {}     # label -> digitizer input
        self.amplifier_gain = math.nan

    OPENERS = {"generator": FunctionGenerator, "digitizer": Digitizer,
               "amplifier": AsciiPowerAmplifier, "laser": LaserHead}

    def connect(self, *, required=("generator", "digitizer", "amplifier")) -> list[str]:
        """Open every configured instrument and read its identity.  Returns
        the problems (one line each); a required instrument missing is one."""
        self.problems = []
        for name, cls in self.OPENERS.items():
            res = self.resources.get(name)
            if not res:
                if name in required:
                    self.problems.append(f"{name}: no address configured")
                continue
            try:
                dev = cls.open(res, timeout_s=self.timeout_s)
            except RigError as exc:
                self.problems.append(f"{name}: cannot connect to {res}: {exc}")
                continue
            except Exception as exc:   # e.g. a serial port that does not exist
                self.problems.append(f"{name}: cannot connect to {res}: {exc}")
                continue
            setattr(self, name, dev)
            try:
                idn = dev.identify()
                self.identities[name] = {"resource": res, "manufacturer": idn.manufacturer,
                                         "model": idn.model, "serial": idn.serial,
                                         "firmware": idn.firmware}
            except RigError as exc:
                self.problems.append(f"{name}: no identity from {res}: {exc}")
        return self.problems

    def error_queues(self) -> dict[str, list]:
        """Pending errors of the SCPI instruments (read, so the queues are empty after)."""
        out = {}
        for name in ("generator", "digitizer"):
            dev = getattr(self, name)
            if dev is not None:
                out[name] = [(int(c), str(m)) for c, m in dev.errors()]
        return out

    def configure(self, sample_rate_hz: float, block: int) -> dict:
        """Known state: generator reset with output off; amplifier disabled;
        digitizer reset, every labelled input configured from the sensor
        table, continuous acquisition at ``sample_rate_hz``."""
        gen, dig, amp = self.generator, self.digitizer, self.amplifier
        gen.output_off()
        gen.reset()
        gen.output_off()
        gen.configure_sine(10.0, 0.01)
        if amp is not None:
            amp.disable()
            self.amplifier_gain = float(amp.gain)
        dig.reset()
        dig.sample_rate = float(sample_rate_hz)
        actual = float(dig.sample_rate)
        if abs(actual - sample_rate_hz) > 1e-6 * sample_rate_hz:
            raise RigError(f"digitizer: sample rate {sample_rate_hz:g} Hz was coerced to "
                           f"{actual:g} Hz; choose a rate the digitizer supports")
        dig.points = 0
        dig.trigger_source = "IMM"
        dig.block_size = int(block)
        labels = dig.labels()
        self.channel_map = {}
        for number, label in labels.items():
            cal = self.sensors.get(label)
            ch = dig.channel(number)
            if cal is None:
                ch.enabled = False
                continue
            # The range is only sent when it differs: the simulated digitizer can
            # deadlock on CHAN:RANG while its real-time clock runs (lock order in
            # rigctl.sim.rig.SimDigitizer), and a real one re-settles its input.
            rng = None if abs(float(ch.range) - cal.range_v) <= 1e-9 * cal.range_v else cal.range_v
            ch.configure(enabled=True, coupling=cal.coupling, iepe=cal.iepe, range=rng,
                         sensitivity=cal.sensitivity, unit=cal.units)
            self.channel_map[label] = number
        dig.labels()
        return dict(sample_rate_hz=actual, block=int(block), channels=dict(self.channel_map))

    def close(self) -> None:
        for name in ("generator", "amplifier", "laser", "digitizer"):
            dev = getattr(self, name)
            if dev is not None:
                try:
                    dev.close()
                except Exception:
                    pass
        if self.sim is not None:
            try:
                self.sim.stop()
            except Exception:
                pass
            self.sim = None
