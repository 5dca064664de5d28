"""STAND-IN for the ``nidaqmx`` package, at its API boundary only.

The NI-DAQmx driver cannot run here, so the tests of
:mod:`rigctl.drivers.nidaq` install this module's fake ``nidaqmx`` (and its
``constants``, ``errors``, ``stream_readers``, ``system`` submodules) into
``sys.modules``.  It is NOT a simulator of the product: it is the library's
surface, strict about it:

* every function and method has the signature of nidaqmx-python's
  (``nidaqmx._task_modules.ai_channel_collection``, ``.timing``,
  ``.in_stream``, ``nidaqmx.stream_readers``, ``nidaqmx.system``), with no
  ``**kwargs``: an argument the real API does not take is a TypeError;
* enum-typed arguments and properties refuse anything but the enum's
  members (the real library calls ``.value`` on them);
* an AIChannel accepts only the properties it has (the real one would
  silently keep a misspelt attribute and configure nothing);
* ``read_many_sample`` checks the array as the real reader does
  ((channels, samples), float64, C-contiguous) and fills it from a
  bench of known signals, so values can be checked against truth;
* DAQmx rules the product must follow: IEPE current needs AC coupling,
  ``overloaded_chans`` must be read after ``overloaded_chans_exist``, a
  TEDS channel needs ``configure_teds`` first.

Every call is logged in :attr:`Bench.calls` as ``(name, args dict)``.
"""

from __future__ import annotations

import enum
import math
import sys
import types
from dataclasses import dataclass, field

import numpy as np

READ_ALL_AVAILABLE = -1


# -- nidaqmx.constants (values as in nidaqmx.constants) ------------------------
class TerminalConfiguration(enum.Enum):
    DEFAULT = -1
    RSE = 10083
    NRSE = 10078
    DIFF = 10106
    PSEUDO_DIFF = 12529


class VoltageUnits(enum.Enum):
    VOLTS = 10348
    FROM_CUSTOM_SCALE = 10065


class Coupling(enum.Enum):
    AC = 10045
    DC = 10050
    GND = 10066


class ExcitationSource(enum.Enum):
    EXTERNAL = 10167
    INTERNAL = 10200
    NONE = 10230


class AcquisitionType(enum.Enum):
    FINITE = 10178
    CONTINUOUS = 10123
    HW_TIMED_SINGLE_POINT = 12522


class Edge(enum.Enum):
    RISING = 10280
    FALLING = 10171


class AccelUnits(enum.Enum):
    G = 10186
    METERS_PER_SECOND_SQUARED = 12470
    INCHES_PER_SECOND_SQUARED = 12471
    FROM_CUSTOM_SCALE = 10065


class AccelSensitivityUnits(enum.Enum):
    MILLIVOLTS_PER_G = 12509
    VOLTS_PER_G = 12510


# -- nidaqmx.errors ------------------------------------------------------------
class DaqError(Exception):
    def __init__(self, message, error_code, task_name=""):
        super().__init__(message)
        self.error_code = int(error_code)
        self.task_name = task_name


class DaqWarning(Warning):
    pass


def _enum(value, cls, what):
    if not isinstance(value, cls):
        raise TypeError(f"{what} must be a nidaqmx.constants.{cls.__name__}, got {value!r}")
    return value


# -- the bench behind the stand-in -----------------------------------------------
@dataclass
class Signal:
    """What one physical channel sees (volts at the input)."""

    amplitude_v: float = 0.0
    frequency_hz: float = 100.0
    offset_v: float = 0.0
    #: an IEPE sensor: reads 0 V unless the input's excitation current is on
    iepe_sensor: bool = False
    #: TEDS sheet: dict(mfg_id, model, serial, sensitivity, sensitivity_units) or None
    teds: dict | None = None


@dataclass
class Bench:
    device: str = "cDAQ1Mod1"
    product_type: str = "NI 9234"
    serial: int = 0x1A2B3C4D
    base_rate: float = 51200.0
    max_v: float = 5.0
    signals: dict[str, Signal] = field(default_factory=dict)
    calls: list = field(default_factory=list)
    #: raise DAQmx −200279 on this read (1-based), None: never
    overrun_on_read: int | None = None
    reads: int = 0
    resets: int = 0
    tasks: list = field(default_factory=list)

    def log(self, name, **args):
        self.calls.append((name, args))

    def calls_named(self, name):
        return [a for n, a in self.calls if n == name]


BENCH = Bench()


# -- channels -----------------------------------------------------------------------
class AIChannel:
    _PROPS = ("ai_coupling", "ai_excit_src", "ai_excit_val")

    def __init__(self, task, physical, name, min_val, max_val, kind="voltage",
                 accel_sensitivity=None, accel_sensitivity_units=None):
        object.__setattr__(self, "_task", task)
        object.__setattr__(self, "_state", dict(
            physical=physical, name=name, min_val=min_val, max_val=max_val, kind=kind,
            ai_coupling=Coupling.DC, ai_excit_src=ExcitationSource.NONE, ai_excit_val=0.0,
            accel_sensitivity=accel_sensitivity, accel_sensitivity_units=accel_sensitivity_units))

    @property
    def name(self):
        return self._state["name"]

    def __setattr__(self, key, value):
        if key not in AIChannel._PROPS:
            raise AttributeError(f"AIChannel has no property {key!r}")
        if key == "ai_coupling":
            _enum(value, Coupling, key)
        elif key == "ai_excit_src":
            _enum(value, ExcitationSource, key)
        else:
            if not isinstance(value, (int, float)) or isinstance(value, bool) or value < 0:
                raise TypeError(f"ai_excit_val must be a float >= 0, got {value!r}")
            value = float(value)
        BENCH.log(key, channel=self._state["name"], value=value)
        self._state[key] = value

    def __getattr__(self, key):
        st = object.__getattribute__(self, "_state")
        if key in AIChannel._PROPS:
            return st[key]
        if key == "ai_accel_sensitivity" and st["kind"] == "teds_accel":
            return st["accel_sensitivity"]
        if key == "ai_accel_sensitivity_units" and st["kind"] == "teds_accel":
            return st["accel_sensitivity_units"]
        raise AttributeError(key)


class AIChannelCollection:
    def __init__(self, task):
        self._task = task
        self.channels: list[AIChannel] = []

    def _check_phys(self, physical_channel):
        if physical_channel not in BENCH.signals:
            raise DaqError(f"Physical channel {physical_channel!r} does not exist", -200170)

    def add_ai_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0,
                            max_val=5.0, units=VoltageUnits.VOLTS, custom_scale_name=""):
        _enum(terminal_config, TerminalConfiguration, "terminal_config")
        _enum(units, VoltageUnits, "units")
        self._check_phys(physical_channel)
        BENCH.log("add_ai_voltage_chan", physical_channel=physical_channel,
                  name_to_assign_to_channel=name_to_assign_to_channel,
                  terminal_config=terminal_config, min_val=min_val, max_val=max_val, units=units)
        if max(abs(min_val), abs(max_val)) > BENCH.max_v + 1e-12:
            raise DaqError("Requested range exceeds the device's input range", -200077)
        ch = AIChannel(self._task, physical_channel, name_to_assign_to_channel or physical_channel,
                       float(min_val), float(max_val))
        self.channels.append(ch)
        return ch

    def add_teds_ai_accel_chan(self, physical_channel, name_to_assign_to_channel="",
                               terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0,
                               max_val=5.0, units=AccelUnits.G,
                               current_excit_source=ExcitationSource.INTERNAL,
                               current_excit_val=0.004, custom_scale_name=""):
        _enum(terminal_config, TerminalConfiguration, "terminal_config")
        _enum(units, AccelUnits, "units")
        _enum(current_excit_source, ExcitationSource, "current_excit_source")
        self._check_phys(physical_channel)
        sig = BENCH.signals[physical_channel]
        BENCH.log("add_teds_ai_accel_chan", physical_channel=physical_channel, units=units,
                  current_excit_source=current_excit_source, current_excit_val=current_excit_val)
        if sig.teds is None or not sig.teds.get("_configured"):
            raise DaqError("TEDS sensor not detected or not configured", -200709)
        ch = AIChannel(self._task, physical_channel, name_to_assign_to_channel or physical_channel,
                       min_val, max_val, kind="teds_accel",
                       accel_sensitivity=sig.teds["sensitivity"],
                       accel_sensitivity_units=sig.teds["sensitivity_units"])
        self.channels.append(ch)
        return ch


class Timing:
    def __init__(self, task):
        self._task = task
        self.rate = None
        self.sample_mode = None
        self.samps_per_chan = None

    def cfg_samp_clk_timing(self, rate, source="", active_edge=Edge.RISING,
                            sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        _enum(active_edge, Edge, "active_edge")
        _enum(sample_mode, AcquisitionType, "sample_mode")
        if not isinstance(samps_per_chan, int) or isinstance(samps_per_chan, bool):
            raise TypeError("samps_per_chan must be an int")
        BENCH.log("cfg_samp_clk_timing", rate=rate, source=source, sample_mode=sample_mode,
                  samps_per_chan=samps_per_chan)
        # NI 9234: fs = 51.2 kS/s / n, n = 1..31, coerced up to the next rate
        n = max(1, min(31, int(math.floor(BENCH.base_rate / float(rate) + 1e-9))))
        self.rate = BENCH.base_rate / n
        self.sample_mode = sample_mode
        self.samps_per_chan = samps_per_chan

    @property
    def samp_clk_rate(self):
        if self.rate is None:
            raise DaqError("sample clock not configured", -200300)
        return self.rate


class InStream:
    def __init__(self, task):
        self._task = task
        self._overloaded: set[str] = set()
        self._latched: list[str] | None = None

    @property
    def overloaded_chans_exist(self):
        BENCH.log("overloaded_chans_exist")
        self._latched = sorted(self._overloaded)
        self._overloaded.clear()
        return bool(self._latched)

    @property
    def overloaded_chans(self):
        if self._latched is None:
            raise DaqError("read overloaded_chans_exist before overloaded_chans", -200608)
        out, self._latched = self._latched, None
        BENCH.log("overloaded_chans", value=list(out))
        return out


class Task:
    def __init__(self, new_task_name=""):
        self.name = new_task_name
        self.ai_channels = AIChannelCollection(self)
        self.timing = Timing(self)
        self.in_stream = InStream(self)
        self.running = False
        self.closed = False
        self.position = 0
        BENCH.tasks.append(self)
        BENCH.log("Task", new_task_name=new_task_name)

    def start(self):
        BENCH.log("start")
        if self.closed:
            raise DaqError("task closed", -200088)
        for ch in self.ai_channels.channels:
            st = ch._state
            if st["ai_excit_src"] == ExcitationSource.INTERNAL and st["ai_coupling"] != Coupling.AC:
                raise DaqError("IEPE excitation requires AC coupling on this device", -201088)
        self.running = True

    def stop(self):
        BENCH.log("stop")
        self.running = False

    def close(self):
        BENCH.log("close")
        self.running = False
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- nidaqmx.stream_readers ------------------------------------------------------------
class AnalogMultiChannelReader:
    def __init__(self, task_in_stream):
        if not isinstance(task_in_stream, InStream):
            raise TypeError("AnalogMultiChannelReader takes task.in_stream")
        self._stream = task_in_stream
        self._task = task_in_stream._task

    def read_many_sample(self, data, number_of_samples_per_channel=READ_ALL_AVAILABLE,
                         timeout=10.0):
        task = self._task
        chans = task.ai_channels.channels
        n = int(number_of_samples_per_channel)
        BENCH.log("read_many_sample", shape=getattr(data, "shape", None), n=n, timeout=timeout)
        if not isinstance(data, np.ndarray) or data.dtype != np.float64 \
                or not data.flags.c_contiguous or data.shape != (len(chans), n):
            raise DaqError("Read cannot be performed because the NumPy array passed into this "
                           "function is not shaped correctly", -200229)
        if not task.running:
            raise DaqError("task not running", -200473)
        BENCH.reads += 1
        if BENCH.overrun_on_read is not None and BENCH.reads >= BENCH.overrun_on_read:
            raise DaqError("The application is not able to keep up with the hardware "
                           "acquisition.", -200279)
        fs = task.timing.samp_clk_rate
        k = task.position + np.arange(n)
        for i, ch in enumerate(chans):
            st = ch._state
            sig = BENCH.signals[st["physical"]]
            powered = st["ai_excit_src"] == ExcitationSource.INTERNAL and st["ai_excit_val"] > 0
            if sig.iepe_sensor and not powered:
                x = np.zeros(n)
            else:
                x = sig.offset_v + sig.amplitude_v * np.sin(2 * np.pi * sig.frequency_hz * k / fs)
                if st["ai_coupling"] == Coupling.AC:
                    x = x - sig.offset_v
            hi, lo = st["max_val"], st["min_val"]
            if np.any(x > hi) or np.any(x < lo):
                self._stream._overloaded.add(st["name"])
            data[i, :] = np.clip(x, lo, hi)
        task.position += n
        return n


# -- nidaqmx.system ------------------------------------------------------------------------
class Device:
    def __init__(self, name):
        if name != BENCH.device:
            raise DaqError(f"Device {name!r} not found", -200220)
        self.name = name

    @property
    def product_type(self):
        return BENCH.product_type

    @property
    def dev_serial_num(self):
        return BENCH.serial

    def reset_device(self):
        BENCH.log("reset_device", device=self.name)
        BENCH.resets += 1


class PhysicalChannel:
    def __init__(self, name):
        self._name = name

    def _teds(self, need_configured=True):
        sig = BENCH.signals.get(self._name)
        if sig is None:
            raise DaqError(f"Physical channel {self._name!r} does not exist", -200170)
        if sig.teds is None or (need_configured and not sig.teds.get("_configured")):
            raise DaqError("No TEDS sensor detected", -200709)
        return sig.teds

    def configure_teds(self, file_path=""):
        BENCH.log("configure_teds", physical_channel=self._name, file_path=file_path)
        self._teds(need_configured=False)["_configured"] = True

    @property
    def teds_mfg_id(self):
        return self._teds()["mfg_id"]

    @property
    def teds_model_num(self):
        return self._teds()["model"]

    @property
    def teds_serial_num(self):
        return self._teds()["serial"]


# -- installing the stand-in ------------------------------------------------------------
NAMES = ("nidaqmx", "nidaqmx.constants", "nidaqmx.errors", "nidaqmx.stream_readers",
         "nidaqmx.system")


def install(bench: Bench) -> dict:
    """Put the stand-in modules into ``sys.modules`` (returns what was there)."""
    global BENCH
    BENCH = bench
    saved = {n: sys.modules.get(n) for n in NAMES}
    root = types.ModuleType("nidaqmx")
    root.__doc__ = "STAND-IN for nidaqmx (tests/nidaqmx_standin.py)"
    root.Task = Task  # type: ignore[attr-defined]
    consts = types.ModuleType("nidaqmx.constants")
    for cls in (TerminalConfiguration, VoltageUnits, Coupling, ExcitationSource, AcquisitionType,
                Edge, AccelUnits, AccelSensitivityUnits):
        setattr(consts, cls.__name__, cls)
    consts.READ_ALL_AVAILABLE = READ_ALL_AVAILABLE  # type: ignore[attr-defined]
    errors = types.ModuleType("nidaqmx.errors")
    errors.DaqError = DaqError  # type: ignore[attr-defined]
    errors.DaqWarning = DaqWarning  # type: ignore[attr-defined]
    readers = types.ModuleType("nidaqmx.stream_readers")
    readers.AnalogMultiChannelReader = AnalogMultiChannelReader  # type: ignore[attr-defined]
    system = types.ModuleType("nidaqmx.system")
    system.Device = Device  # type: ignore[attr-defined]
    system.PhysicalChannel = PhysicalChannel  # type: ignore[attr-defined]
    for mod, attr in ((consts, "constants"), (errors, "errors"), (readers, "stream_readers"),
                      (system, "system")):
        setattr(root, attr, mod)
    sys.modules.update({"nidaqmx": root, "nidaqmx.constants": consts, "nidaqmx.errors": errors,
                        "nidaqmx.stream_readers": readers, "nidaqmx.system": system})
    return saved


def uninstall(saved: dict) -> None:
    for n, mod in saved.items():
        if mod is None:
            sys.modules.pop(n, None)
        else:
            sys.modules[n] = mod
