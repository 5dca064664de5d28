"""The simulated rig: instruments on real transports around one ``RigPhysics``.

:class:`SimulatedRig` owns one physics engine and a simulated clock, and
serves

* ``generator`` – :class:`SimGenerator`, Keysight 33500B-like SCPI, on a TCP port;
* ``digitizer`` – :class:`SimDigitizer`, SCPI with binary data blocks, on a TCP port;
* ``amplifier`` – the ASCII amplifier protocol on a pseudo-terminal;
* ``laser`` – the laser head protocol on a pseudo-terminal.

Clock: in real time (default) a clock thread advances the physics so that
simulated time follows the wall clock, and a ``FETC?`` waits for its samples
to exist; with ``fast=True`` there is no clock thread and a ``FETC?``
advances the physics as quickly as it can compute the samples it needs
(simulated time then only moves while the digitizer acquires).

::

    with SimulatedRig(fast=True) as rig:
        gen = FunctionGenerator.open(rig.resources()["generator"])

``rigctl sim --config FILE`` reads the TOML file with
:func:`load_sim_config`: ``[sim]`` (options below) and ``[faults.*]``
(:mod:`rigctl.sim.faults`) are this module's; every other key is the
physics' ``RigConfig`` (``RigConfig.from_dict``).  ``[sim]`` keys:

=============================  ==========  ==========================================
key                            default     meaning
=============================  ==========  ==========================================
``fast``                       false       run faster than real time
``generator_port``             0           TCP port (0: the OS picks)
``digitizer_port``             0           TCP port (0: the OS picks)
``digitizer_buffer_samples``   1048576     acquisition buffer per channel; beyond it
                                           new samples are discarded (OVERRUN flag)
``ac_coupling_corner_hz``      0.5         −3 dB corner of AC coupling (1st order)
``iepe_sensors``               ["force", "acceleration"]  signals that read 0 V
                                           unless their input's IEPE current is on
``tick_s``                     0.005       real-time clock step
=============================  ==========  ==========================================
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
import time
import tomllib
from dataclasses import dataclass, field

import numpy as np

from ..drivers.digitizer import MAX_BLOCK, pack_block
from .faults import (INSTRUMENTS, FaultConfigError, FaultPlan, InstrumentFaults,
                     parse_faults)
from .scpi import Context, ScpiDevice, ScpiError, block, format_real
from .serial_protocol import AmplifierProtocol, LaserProtocol
from .servers import PtySerialServer, ScpiTcpServer

log = logging.getLogger(__name__)

DEFAULT_CHANNELS = ("force", "displacement", "acceleration", "drive", "current")


class SimConfigError(ValueError):
    """A simulator configuration problem, as one line naming the key."""


@dataclass
class SimOptions:
    fast: bool = False
    generator_port: int = 0
    digitizer_port: int = 0
    digitizer_buffer_samples: int = 1 << 20
    ac_coupling_corner_hz: float = 0.5
    iepe_sensors: list = field(default_factory=lambda: ["force", "acceleration"])
    tick_s: float = 0.005


@dataclass
class SimConfigFile:
    rig: object            # RigConfig
    sim: SimOptions
    faults: dict           # name -> InstrumentFaults


def parse_sim_options(table: dict | None, where: str = "sim") -> SimOptions:
    opts = SimOptions()
    if not table:
        return opts
    if not isinstance(table, dict):
        raise SimConfigError(f"[{where}] must be a table")
    names = [f.name for f in dataclasses.fields(SimOptions)]
    for key, value in table.items():
        if key not in names:
            raise SimConfigError(f"unknown key '{where}.{key}'; expected one of {', '.join(names)}")
        default = getattr(opts, key)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
            value = float(value) if ok else value
        else:
            ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        if not ok:
            raise SimConfigError(f"{where}.{key}: bad value {value!r}")
        setattr(opts, key, value)
    if opts.generator_port > 65535 or opts.digitizer_port > 65535:
        raise SimConfigError(f"{where}: ports must be 0..65535")
    if opts.digitizer_buffer_samples < MAX_BLOCK:
        raise SimConfigError(f"{where}.digitizer_buffer_samples must be >= {MAX_BLOCK}")
    return opts


def load_sim_config(path=None, data: dict | None = None) -> SimConfigFile:
    """Read a simulator config (TOML); :class:`SimConfigError` names a bad key."""
    where = str(path) if path is not None else "config"
    if data is None:
        data = {}
        if path is not None:
            try:
                with open(path, "rb") as fh:
                    data = tomllib.load(fh)
            except OSError as exc:
                raise SimConfigError(f"{where}: cannot read: {exc.strerror or exc}") from None
            except tomllib.TOMLDecodeError as exc:
                raise SimConfigError(f"{where}: not valid TOML: {exc}") from None
    data = dict(data)
    try:
        sim = parse_sim_options(data.pop("sim", None))
        faults = parse_faults(data.pop("faults", None))
    except (SimConfigError, FaultConfigError) as exc:
        raise SimConfigError(f"{where}: {exc}") from None
    try:
        from .config import RigConfig
    except ImportError as exc:  # pragma: no cover - the physics package is missing
        raise SimConfigError(f"{where}: rig configuration unavailable: {exc}") from None
    try:
        rig = RigConfig.from_dict(data) if hasattr(RigConfig, "from_dict") else RigConfig(**data)
    except (ValueError, TypeError, KeyError) as exc:
        raise SimConfigError(f"{where}: {exc}") from None
    for name in sim.iepe_sensors:
        if name not in _channel_names(rig):
            raise SimConfigError(f"{where}: sim.iepe_sensors: unknown signal {name!r}")
    return SimConfigFile(rig, sim, faults)


def _channel_names(config) -> tuple[str, ...]:
    try:
        from .config import CHANNELS
        return tuple(CHANNELS)
    except ImportError:  # pragma: no cover
        return DEFAULT_CHANNELS


# ---------------------------------------------------------------------------
# function generator
# ---------------------------------------------------------------------------

class SimGenerator(ScpiDevice):
    """Keysight 33500B-like function generator (one channel, 50 Ω source).

    Output load as on a 33500B: the amplitude and offset are set for the load
    ``OUTP:LOAD`` names (50 Ω after ``*RST``; 1 Ω … 10 kΩ or ``INF``), and
    the terminals carry what a 50 Ω source gives into the load actually
    connected: the amplifier input, ``amplifier.input_impedance_ohm`` of the
    rig config (high impedance unless configured).  So ``OUTP:LOAD 50`` into
    the default amplifier delivers twice the programmed Vpp.  Changing
    ``OUTP:LOAD`` rescales the programmed amplitude and offset so that the
    output voltage stays the same (the 33500B does so), and the amplitude
    limit follows the load (10 Vpp into 50 Ω, 20 Vpp into INF).
    ``VOLT:RANG:AUTO ON|OFF|ONCE`` is held and answered (the attenuator
    relays are not modelled); ``VOLT:UNIT`` accepts VPP only.
    """

    IDN = "rigctl,SIM-33500B,SIM0001,1.0"
    FREQ = (1e-6, 20e6)
    AMPL = (1e-3, 10.0)
    OFFS = (-5.0, 5.0)
    SWTIME = (1e-3, 250e3)
    NCYC = (1, 100_000_000)
    NOISBW = (1e-3, 20e6)
    LIMIT_V = 5.0           # |offset| + amplitude/2 into 50 Ω
    SOURCE_OHM = 50.0
    LOAD = (1.0, 10e3)
    SCPI_INF = 9.9e37

    def __init__(self, rig):
        super().__init__(self.IDN)
        self.rig = rig
        self._pushed = None
        self._defaults()
        S = "[SOURce#]:"
        self.add(S + "FUNCtion", set=self._set_func, query=self._q_src(lambda: self.func))
        self.add(S + "FUNCtion:NOISe:BANDwidth", set=self._num("noise_bw", self.NOISBW, "HZ", 100e3),
                 query=self._qnum("noise_bw", self.NOISBW))
        self.add(S + "FREQuency:[CW]", set=self._num("freq", self.FREQ, "HZ", 1e3),
                 query=self._qnum("freq", self.FREQ))
        self.add(S + "FREQuency:STARt", set=self._num("start", self.FREQ, "HZ", 100.0),
                 query=self._qnum("start", self.FREQ))
        self.add(S + "FREQuency:STOP", set=self._num("stop", self.FREQ, "HZ", 1e3),
                 query=self._qnum("stop", self.FREQ))
        self.add(S + "VOLTage:[LEVel]:[IMMediate]:[AMPLitude]", set=self._set_ampl,
                 query=self._q_ampl)
        self.add(S + "VOLTage:[LEVel]:[IMMediate]:OFFSet", set=self._set_offs,
                 query=self._qnum("offs", self.OFFS))
        self.add(S + "VOLTage:UNIT", set=self._set_unit, query=self._q_src(lambda: "VPP"))
        self.add(S + "VOLTage:RANGe:AUTO", set=self._set_range_auto,
                 query=self._qbool("range_auto"))
        self.add("OUTPut#:LOAD", set=self._set_load, query=self._q_load)
        self.add(S + "SWEep:STATe", set=self._bool("sweep"), query=self._qbool("sweep"))
        self.add(S + "SWEep:SPACing", set=self._set_spacing, query=self._q_src(lambda: self.spacing))
        self.add(S + "SWEep:TIME", set=self._num("swtime", self.SWTIME, "S", 1.0),
                 query=self._qnum("swtime", self.SWTIME))
        self.add(S + "BURSt:STATe", set=self._bool("burst"), query=self._qbool("burst"))
        self.add(S + "BURSt:NCYCles", set=self._num("ncyc", self.NCYC, None, 1, integer=True),
                 query=self._qnum("ncyc", self.NCYC))
        self.add("OUTPut#:[STATe]", set=self._bool("output"), query=self._qbool("output"))

    # -- state -----------------------------------------------------------
    def _defaults(self):
        self.func = "SIN"
        self.freq = 1e3
        self.ampl = 0.1
        self.offs = 0.0
        self.output = False
        self.noise_bw = 100e3
        self.sweep = False
        self.spacing = "LIN"
        self.start = 100.0
        self.stop = 1e3
        self.swtime = 1.0
        self.burst = False
        self.ncyc = 1
        self.load = self.SOURCE_OHM
        self.range_auto = True

    def reset(self):
        self._defaults()
        # fault injection: a generator whose power-on (and *RST) state is output on
        plan = getattr(self.rig, "plans", {}).get("generator")
        if plan is not None and plan.faults.output_on_at_reset:
            self.output = True
        self._push()

    def state(self) -> dict:
        return {k: getattr(self, k) for k in ("func", "freq", "ampl", "offs", "output",
                                             "noise_bw", "sweep", "spacing", "start", "stop",
                                             "swtime", "burst", "ncyc")}

    # -- output load ----------------------------------------------------------
    @staticmethod
    def _divider(load_ohm: float) -> float:
        """Terminal voltage per open-circuit volt of the 50 Ω source into ``load_ohm``."""
        return 1.0 if math.isinf(load_ohm) else load_ohm / (load_ohm + SimGenerator.SOURCE_OHM)

    def _scale(self, load_ohm: float | None = None) -> float:
        """Limits for the programmed load: a multiple of the 50 Ω ones (2 into INF)."""
        return 2.0 * self._divider(self.load if load_ohm is None else load_ohm)

    def delivered_gain(self) -> float:
        """Volts at the amplifier input per programmed volt."""
        amp = getattr(getattr(self.rig, "config", None), "amplifier", None)
        rin = float(getattr(amp, "input_impedance_ohm", math.inf))
        return self._divider(rin) / self._divider(self.load)

    def _set_load(self, c: Context):
        c.suffix(0)
        c.count(1)
        if c.params[0].text.strip().upper() in ("INF", "INFINITY"):
            ohm = math.inf
        else:
            lo, hi = self.LOAD
            ohm = c.number(0, "OHM", special={"MIN": lo, "MAX": hi, "DEF": self.SOURCE_OHM})
            if not lo <= ohm <= hi:
                raise ScpiError(-222, f"{c.header} {ohm:g} not in [{lo:g}, {hi:g}] or INF")
        # the output voltage stays; what it is called changes with the load
        k = self._divider(ohm) / self._divider(self.load)
        self.load = ohm
        self.ampl = min(max(self.ampl * k, self.AMPL[0]), self.AMPL[1] * self._scale())
        self.offs = self.offs * k
        self._push()

    def _q_load(self, c: Context):
        c.suffix(0)
        c.count(0, 1)
        if c.params:
            which = c.choice(0, ["MINimum", "MAXimum"])
            return format_real(self.LOAD[0] if which == "MIN" else self.LOAD[1])
        return format_real(self.SCPI_INF if math.isinf(self.load) else self.load)

    def _set_ampl(self, c: Context):
        c.suffix(0)
        c.count(1)
        lo, hi = self.AMPL[0], self.AMPL[1] * self._scale()
        v = c.number(0, "VPP", special={"MIN": lo, "MAX": hi, "DEF": 0.1}, units=("V",))
        if not lo <= v <= hi:
            raise ScpiError(-222, f"{c.header} {v:g} not in [{lo:g}, {hi:g}]")
        self._apply(ampl=v)

    def _q_ampl(self, c: Context):
        c.suffix(0)
        c.count(0, 1)
        if c.params:
            which = c.choice(0, ["MINimum", "MAXimum"])
            return format_real(self.AMPL[0] if which == "MIN" else self.AMPL[1] * self._scale())
        return format_real(self.ampl)

    def _set_range_auto(self, c: Context):
        c.suffix(0)
        c.count(1)
        if c.params[0].text.strip().upper() == "ONCE":
            self.range_auto = False          # one autorange now, then held
        else:
            self.range_auto = c.boolean(0)

    def _check(self, new: dict):
        s = {**self.state(), **new}
        limit = self.LIMIT_V * self._scale()
        if s["func"] == "DC":
            if abs(s["offs"]) > limit + 1e-12:
                raise ScpiError(-221, f"offset exceeds {limit:g} V")
        elif abs(s["offs"]) + s["ampl"] / 2 > limit + 1e-12:
            raise ScpiError(-221, f"|offset| + amplitude/2 exceeds {limit:g} V")
        if s["sweep"] and s["burst"]:
            raise ScpiError(-221, "sweep and burst are exclusive")
        if s["sweep"] and s["func"] not in ("SIN", "SQU"):
            raise ScpiError(-221, f"no sweep with {s['func']}")

    def _apply(self, **new):
        self._check(new)
        old = {k: getattr(self, k) for k in new}
        for k, v in new.items():
            setattr(self, k, v)
        try:
            self._push()
        except ValueError as exc:          # the physics refused the drive
            for k, v in old.items():
                setattr(self, k, v)
            raise ScpiError(-221, str(exc)[:80]) from None

    def drive_settings(self) -> dict:
        """The ``RigPhysics.set_drive`` arguments for the current state.

        The physics runs at the digitizer's sample rate: a frequency at or
        above 0.45 fs cannot reach the shaker through it, so such a drive is
        passed as output off; the noise bandwidth is limited to 0.45 fs.
        """
        fmax = 0.45 * self.rig.sample_rate
        on = self.output
        freq = self.freq
        sweep = None
        if self.sweep:
            sweep = dict(start_hz=self.start, stop_hz=self.stop, time_s=self.swtime,
                         spacing=self.spacing)
            if max(self.start, self.stop) >= fmax:
                sweep, on = None, False
        if self.func in ("SIN", "SQU") and freq >= fmax and sweep is None:
            on = False
        if freq >= fmax:
            freq = fmax
        k = self.delivered_gain()
        return dict(waveform=self.func, frequency_hz=freq, amplitude_vpp=self.ampl * k,
                    offset_v=self.offs * k, output_on=on, sweep=sweep,
                    noise_bandwidth_hz=min(self.noise_bw, fmax) if self.func == "NOIS" else None)

    def _push(self):
        self.rig.note_drive_state()
        kw = self.drive_settings()
        key = repr(sorted(kw.items()))
        if key == self._pushed:
            return
        with self.rig.lock:
            self.rig.physics.set_drive(**kw)
        self._pushed = key

    # -- handler factories ---------------------------------------------------
    def _q_src(self, fn):
        def q(c: Context):
            c.suffix(0)
            c.count(0)
            return fn()
        return q

    def _num(self, attr, limits, unit, default, *, units=(), integer=False):
        lo, hi = limits

        def s(c: Context):
            c.suffix(0)
            c.count(1)
            v = c.number(0, unit, special={"MIN": lo, "MAX": hi, "DEF": default}, units=units)
            if not lo <= v <= hi:
                raise ScpiError(-222, f"{c.header} {v:g} not in [{lo:g}, {hi:g}]")
            if integer:
                if v != int(v):
                    raise ScpiError(-224, f"{c.header} {v:g} is not an integer")
                v = int(v)
            self._apply(**{attr: v})
        return s

    def _qnum(self, attr, limits):
        lo, hi = limits

        def q(c: Context):
            c.suffix(0)
            c.count(0, 1)
            if c.params:
                which = c.choice(0, ["MINimum", "MAXimum"])
                return format_real(lo if which == "MIN" else hi)
            return format_real(getattr(self, attr))
        return q

    def _bool(self, attr):
        def s(c: Context):
            c.suffix(0)
            c.count(1)
            self._apply(**{attr: c.boolean(0)})
        return s

    def _qbool(self, attr):
        def q(c: Context):
            c.suffix(0)
            c.count(0)
            return "1" if getattr(self, attr) else "0"
        return q

    def _set_func(self, c: Context):
        c.suffix(0)
        c.count(1)
        self._apply(func=c.choice(0, ["SINusoid", "SQUare", "NOISe", "DC"]))

    def _set_spacing(self, c: Context):
        c.suffix(0)
        c.count(1)
        self._apply(spacing=c.choice(0, ["LINear", "LOGarithmic"]))

    def _set_offs(self, c: Context):
        c.suffix(0)
        c.count(1)
        lim = self.OFFS[1] * self._scale()
        v = c.number(0, "V", special={"MIN": -lim, "MAX": lim, "DEF": 0.0})
        if not -lim <= v <= lim:
            raise ScpiError(-222, f"{c.header} {v:g} not in [{-lim:g}, {lim:g}]")
        self._apply(offs=v)

    def _set_unit(self, c: Context):
        c.suffix(0)
        c.count(1)
        u = c.choice(0, ["VPP", "VRMS", "DBM"])
        if u != "VPP":
            raise ScpiError(-221, "only VPP is supported")


# ---------------------------------------------------------------------------
# digitizer
# ---------------------------------------------------------------------------

RANGES_V = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


@dataclass
class _Chan:
    label: str
    enabled: bool = False
    range_v: float = 10.0
    coupling: str = "DC"
    iepe: bool = False
    sensitivity: float = 1.0
    unit: str = "V"


class _Segment:
    __slots__ = ("first", "data", "ovl")

    def __init__(self, first, data, ovl):
        self.first = first
        self.data = data
        self.ovl = ovl


class SimDigitizer(ScpiDevice):
    """Multi-channel digitizer fed by ``RigPhysics.advance`` (see the driver docs)."""

    IDN = "rigctl,SIM-DAQ5,SIM0002,1.0"
    #: lowest sample rate = base rate / MAX_DECIMATION (10 S/s at 51.2 kS/s)
    MAX_DECIMATION = 5120

    def __init__(self, rig, channels=DEFAULT_CHANNELS, *, buffer_samples: int = 1 << 20,
                 ac_corner_hz: float = 0.5, iepe_sensors=("force", "acceleration")):
        super().__init__(self.IDN)
        self.rig = rig
        self.labels = tuple(channels)
        self.base_rate = float(rig.sample_rate)
        self.buffer_samples = int(buffer_samples)
        self.ac_corner_hz = float(ac_corner_hz)
        self.iepe_sensors = set(iepe_sensors)
        self.cond = threading.Condition(threading.RLock())
        self.overload_forced: set[int] = set()
        self.faults: FaultPlan | None = None
        self._defaults()
        self.add("ACQuire:SRATe", set=self._set_srat, query=lambda c: self._q0(c, format_real(self.base_rate / self.decim)))
        self.add("ACQuire:POINts", set=self._set_points, query=lambda c: self._q0(c, str(self.points)))
        self.add("ACQuire:BLOCk", set=self._set_block, query=lambda c: self._q0(c, str(self.block)))
        self.add("ACQuire:STATe", query=lambda c: self._q0(c, self.state))
        self.add("ACQuire:AVAilable", query=lambda c: self._q0(c, str(self.buffered)))
        self.add("TRIGger:SOURce", set=self._set_trig_source, query=lambda c: self._q0(c, self.trig_source))
        self.add("TRIGger:[IMMediate]", set=self._trigger)
        self.add("*TRG", set=self._trigger)
        self.add("INITiate:[IMMediate]", set=self._initiate)
        self.add("ABORt", set=self._abort)
        self.add("FETCh:[DATA]", query=self._fetch)
        self.add("SYSTem:CHANnels", query=lambda c: self._q0(c, str(len(self.chans))))
        self.add("CHANnel#:STATe", set=self._chset("enabled"), query=self._chq("enabled"))
        self.add("CHANnel#:RANGe", set=self._chset("range_v"), query=self._chq("range_v"))
        self.add("CHANnel#:COUPling", set=self._chset("coupling"), query=self._chq("coupling"))
        self.add("CHANnel#:IEPE", set=self._chset("iepe"), query=self._chq("iepe"))
        self.add("CHANnel#:SENSitivity", set=self._chset("sensitivity"), query=self._chq("sensitivity"))
        self.add("CHANnel#:UNIT", set=self._chset("unit"), query=self._chq("unit"))
        self.add("CHANnel#:LABel", query=self._chq("label"))

    # -- state -----------------------------------------------------------
    def _defaults(self):
        sensors = getattr(self.rig.config, "sensors", None)
        chans = []
        for i, label in enumerate(self.labels):
            ch = _Chan(label, enabled=i < 3)
            sc = getattr(sensors, label, None) if sensors is not None else None
            if sc is not None:
                ch.sensitivity = float(getattr(sc, "sensitivity", 1.0))
                ch.unit = str(getattr(sc, "unit", "V"))
                r = float(getattr(sc, "range_v", 10.0))
                ch.range_v = next((x for x in RANGES_V if x >= r * (1 - 1e-9)), RANGES_V[-1])
            chans.append(ch)
        for ch in chans:
            self._push_range(ch)
        with self.cond:
            self.chans = chans
            self.decim = 1
            self.points = 0
            self.block = 4096
            self.trig_source = "IMM"
            self.state = "IDLE"
            self.segments: collections.deque[_Segment] = collections.deque()
            self.buffered = 0
            self.acquired = 0
            self.fetched_upto = 0
            self.trigger_time = 0.0
            self.dropped = 0
            self._acq: list[int] = []
            self._left = None
            self._zi = None
            self.cond.notify_all()

    def reset(self):
        self._defaults()

    def _push_range(self, ch: _Chan) -> None:
        set_range = getattr(self.rig.physics, "set_input_range", None)
        if set_range is not None:
            with self.rig.lock:
                set_range(ch.label, ch.range_v)

    def _q0(self, c: Context, value: str) -> str:
        c.count(0)
        return value

    @property
    def sample_rate(self) -> float:
        return self.base_rate / self.decim

    def _idle_required(self, what: str):
        if self.state in ("WAIT", "RUN"):
            raise ScpiError(-221, f"{what} while acquiring")

    def _set_srat(self, c: Context):
        c.count(1)
        lo = self.base_rate / self.MAX_DECIMATION
        v = c.number(0, "HZ", special={"MIN": lo, "MAX": self.base_rate, "DEF": self.base_rate})
        if not lo * (1 - 1e-9) <= v <= self.base_rate * (1 + 1e-9):
            raise ScpiError(-222, f"sample rate {v:g} not in [{lo:g}, {self.base_rate:g}]")
        k = min(self.MAX_DECIMATION, max(1, int(round(self.base_rate / v))))
        with self.cond:
            self._idle_required("ACQ:SRAT")
            self.decim = k

    def _set_points(self, c: Context):
        c.count(1)
        v = c.integer(0, special={"MIN": 0, "MAX": 2**48, "DEF": 0})
        if not 0 <= v <= 2**48:
            raise ScpiError(-222, f"points {v}")
        with self.cond:
            self._idle_required("ACQ:POIN")
            self.points = v

    def _set_block(self, c: Context):
        c.count(1)
        v = c.integer(0, special={"MIN": 1, "MAX": MAX_BLOCK, "DEF": 4096})
        if not 1 <= v <= MAX_BLOCK:
            raise ScpiError(-222, f"block {v} not in 1..{MAX_BLOCK}")
        self.block = v

    def _set_trig_source(self, c: Context):
        c.count(1)
        src = c.choice(0, ["IMMediate", "BUS"])
        with self.cond:
            self._idle_required("TRIG:SOUR")
            self.trig_source = src

    def _chan(self, c: Context) -> _Chan:
        return self.chans[c.suffix(0, 1, len(self.chans)) - 1]

    def _chset(self, attr):
        def s(c: Context):
            ch = self._chan(c)
            c.count(1)
            with self.cond:
                if attr == "enabled":
                    v = c.boolean(0)
                    self._idle_required("CHAN:STAT")
                elif attr == "range_v":
                    r = c.number(0, "V", special={"MIN": RANGES_V[0], "MAX": RANGES_V[-1],
                                                  "DEF": RANGES_V[-1]})
                    if not 0 < r <= RANGES_V[-1] * (1 + 1e-9):
                        raise ScpiError(-222, f"range {r:g} V not in (0, {RANGES_V[-1]:g}]")
                    v = next(x for x in RANGES_V if x >= r * (1 - 1e-9))
                elif attr == "coupling":
                    v = c.choice(0, ["AC", "DC"])
                    if v == "DC" and ch.iepe:
                        raise ScpiError(-221, "IEPE needs AC coupling")
                    self._idle_required("CHAN:COUP")
                elif attr == "iepe":
                    v = c.boolean(0)
                    if v and ch.coupling != "AC":
                        raise ScpiError(-221, "IEPE needs AC coupling")
                elif attr == "sensitivity":
                    v = c.number(0, "V")
                    if not 1e-9 <= v <= 1e3:
                        raise ScpiError(-222, f"sensitivity {v:g} not in [1e-09, 1000]")
                else:  # unit
                    v = c.string(0, 16)
                    if not v.isprintable():
                        raise ScpiError(-150, "unit")
                setattr(ch, attr, v)
            # Outside the digitizer's lock: the clock takes the rig's lock
            # first and then this one, so taking them the other way round
            # here could deadlock a CHAN:RANG sent while the clock runs.
            if attr == "range_v":
                self._push_range(ch)
        return s

    def _chq(self, attr):
        def q(c: Context):
            ch = self._chan(c)
            c.count(0)
            v = getattr(ch, attr)
            if isinstance(v, bool):
                return "1" if v else "0"
            if isinstance(v, float):
                return format_real(v)
            if attr in ("unit", "label"):
                return '"' + v.replace('"', "'") + '"'
            return v
        return q

    # -- acquisition -------------------------------------------------------
    def _start(self):
        self._acq = [i for i, ch in enumerate(self.chans) if ch.enabled]
        self.state = "RUN"
        self.acquired = 0
        self.fetched_upto = 0
        self.trigger_time = self.rig.time_s
        self._left = None
        self._zi = None
        self.cond.notify_all()

    def _initiate(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state in ("WAIT", "RUN"):
                raise ScpiError(-213, "already initiated")
            if not any(ch.enabled for ch in self.chans):
                raise ScpiError(-221, "no channel enabled")
            self.segments.clear()
            self.buffered = 0
            self.dropped = 0
            if self.trig_source == "IMM":
                self._start()
            else:
                self.state = "WAIT"
                self._acq = [i for i, ch in enumerate(self.chans) if ch.enabled]
            self.cond.notify_all()

    def _trigger(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state != "WAIT":
                raise ScpiError(-211, f"state {self.state}")
            self._start()

    def _abort(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state in ("WAIT", "RUN"):
                self.state = "IDLE"
            self.cond.notify_all()

    def _forced_overload(self) -> set[int]:
        """Channel indices forced to overload by fault injection."""
        if self.faults is None:
            return set()
        f = self.faults.faults
        if not f.overload or self.rig.time_s < f.overload_after_s:
            return set()
        out = set()
        for item in f.overload:
            if isinstance(item, int):
                if 1 <= item <= len(self.chans):
                    out.add(item - 1)
            elif item in self.labels:
                out.add(self.labels.index(item))
        return out

    def on_samples(self, out: dict, n: int) -> None:
        """Called by the rig (under its lock) with every block of physics output."""
        with self.cond:
            if self.state != "RUN" or n <= 0:
                return
            idx = self._acq
            phys_ovl = out.get("overload")
            if phys_ovl is None:
                phys_ovl = getattr(self.rig.physics, "last_overload", None) or {}
            x = np.zeros((n, len(idx)), dtype=np.float64)
            ovl = np.zeros((n, len(idx)), dtype=bool)
            forced = self._forced_overload()
            for j, i in enumerate(idx):
                ch = self.chans[i]
                v = out.get(ch.label)
                if v is not None and not (ch.label in self.iepe_sensors and not ch.iepe):
                    x[:, j] = np.asarray(v, dtype=np.float64)[:n]
                if phys_ovl.get(ch.label):
                    ovl[:, j] = True
                if i in forced:
                    ovl[:, j] = True
            ac = [j for j, i in enumerate(idx) if self.chans[i].coupling == "AC"]
            if ac:
                self._highpass(x, ac)
            rng = np.array([self.chans[i].range_v for i in idx])
            over = np.abs(x) > rng
            if over.any():
                ovl |= over
                np.clip(x, -rng, rng, out=x)
            if self.decim > 1:
                if self._left is not None:
                    x = np.vstack([self._left[0], x])
                    ovl = np.vstack([self._left[1], ovl])
                m = x.shape[0] // self.decim
                cut = m * self.decim
                self._left = (x[cut:], ovl[cut:]) if cut < x.shape[0] else None
                x = x[:cut].reshape(m, self.decim, -1).mean(axis=1)
                ovl = ovl[:cut].reshape(m, self.decim, -1).any(axis=1)
            m = x.shape[0]
            if self.points:
                m = min(m, self.points - self.acquired)
                x, ovl = x[:m], ovl[:m]
            if m <= 0:
                return
            room = self.buffer_samples - self.buffered
            keep = max(0, min(m, room))
            if keep:
                self.segments.append(_Segment(self.acquired, x[:keep].astype(np.float32), ovl[:keep]))
                self.buffered += keep
            self.dropped += m - keep
            self.acquired += m
            if self.points and self.acquired >= self.points:
                self.state = "DONE"
            self.cond.notify_all()

    def _highpass(self, x: np.ndarray, cols: list[int]) -> None:
        from scipy.signal import lfilter
        fs = self.base_rate
        a = 1.0 / (1.0 + 2 * math.pi * self.ac_corner_hz / fs)
        b_, a_ = [a, -a], [1.0, -a]
        if self._zi is None:
            self._zi = {}
        for j in cols:
            zi = self._zi.get(j)
            if zi is None:
                zi = np.array([-a * x[0, j]])    # settled: a constant input gives 0
            y, zf = lfilter(b_, a_, x[:, j], zi=zi)
            x[:, j] = y
            self._zi[j] = zf

    def _contiguous(self) -> int:
        total, expect = 0, None
        for seg in self.segments:
            if expect is not None and seg.first != expect:
                break
            total += seg.data.shape[0]
            expect = seg.first + seg.data.shape[0]
            if total >= MAX_BLOCK:
                break
        return total

    def _take(self, n: int):
        parts, oparts = [], []
        first = self.segments[0].first
        expect = first
        got = 0
        while got < n and self.segments and self.segments[0].first == expect:
            seg = self.segments[0]
            k = min(n - got, seg.data.shape[0])
            parts.append(seg.data[:k])
            oparts.append(seg.ovl[:k])
            if k == seg.data.shape[0]:
                self.segments.popleft()
            else:
                seg.data = seg.data[k:]
                seg.ovl = seg.ovl[k:]
                seg.first += k
            got += k
            expect += k
        self.buffered -= got
        return first, np.concatenate(parts), np.concatenate(oparts)

    def _fetch(self, c: Context):
        try:
            c.count(0, 1)
            n = c.integer(0, special={"MIN": 1, "MAX": MAX_BLOCK, "DEF": self.block}) if c.params else self.block
            if not 1 <= n <= MAX_BLOCK:
                raise ScpiError(-222, f"FETC? {n} not in 1..{MAX_BLOCK}")
            return block(self._collect(n))
        except ScpiError as e:
            self.push_error(e.code, e.detail)
            return block(b"")

    def _collect(self, n: int) -> bytes:
        while True:
            with self.cond:
                avail = self._contiguous()
                if avail >= n:
                    break
                if self.state == "WAIT" and self.buffered == 0:
                    raise ScpiError(-214, "waiting for a BUS trigger")
                if self.state != "RUN" or self.rig.stopping:
                    if self.buffered == 0:
                        raise ScpiError(-230, "no data acquired")
                    break
                if not self.rig.fast:
                    self.cond.wait(0.05)
                    continue
                need = (n - avail) * self.decim
                if self._left is not None:
                    need = max(1, need - self._left[0].shape[0])
            # fast mode: compute the samples now (outside our lock)
            self.rig.advance(min(max(need, 1), 8192))
        with self.cond:
            first, data, ovl = self._take(n)
            overrun = first > self.fetched_upto
            self.fetched_upto = first + data.shape[0]
            end = self.state == "DONE" and not self.segments
            chans = [i + 1 for i in self._acq]
            over = [chans[j] for j in range(len(chans)) if ovl[:, j].any()]
            return pack_block(first, data, chans, over, sample_rate=self.sample_rate,
                              trigger_time_s=self.trigger_time, overrun=overrun, end=end)


# ---------------------------------------------------------------------------
# the rig
# ---------------------------------------------------------------------------

class SimulatedRig:
    """One physics engine, a clock and four simulated instruments (module docstring).

    Parameters
    ----------
    config:
        ``RigConfig`` (default ``RigConfig()``).
    physics:
        An object with the ``RigPhysics`` interface (default
        ``RigPhysics(config)``); tests pass a stand-in.
    fast:
        Run faster than real time.
    faults:
        The ``[faults]`` table (dict of instrument → keys) or a dict of
        :class:`~rigctl.sim.faults.InstrumentFaults`.
    options:
        :class:`SimOptions` (ports, buffer size, AC corner, IEPE sensors).
    """

    def __init__(self, config=None, *, physics=None, fast: bool | None = None,
                 faults: dict | None = None, options: SimOptions | None = None):
        self.options = options or SimOptions()
        if config is None:
            config = getattr(physics, "config", None)
        if config is None:
            from .config import RigConfig
            config = RigConfig()
        self.config = config
        if physics is None:
            from .physics import RigPhysics
            physics = RigPhysics(config)
        self.physics = physics
        self.fast = self.options.fast if fast is None else bool(fast)
        self.sample_rate = float(getattr(config, "sample_rate_hz", 51200.0))
        self.lock = threading.RLock()
        self.stopping = False
        self._samples = 0
        self._clock_thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self.lag_warned = False
        self.started = False
        #: drive-state transitions as the instruments themselves hold them:
        #: (time.monotonic(), time.time(), generator output on, amplifier enabled).
        #: time.monotonic() is the system-wide CLOCK_MONOTONIC, comparable
        #: with another process's on the same machine.
        self.state_log: list[tuple[float, float, bool, bool]] = []
        self._state_lock = threading.Lock()

        if faults and all(isinstance(v, InstrumentFaults) for v in faults.values()):
            fcfg = {n: faults.get(n, InstrumentFaults()) for n in INSTRUMENTS}
        else:
            fcfg = parse_faults(faults)

        self.generator = SimGenerator(self)
        self.digitizer = SimDigitizer(self, _channel_names(config),
                                      buffer_samples=self.options.digitizer_buffer_samples,
                                      ac_corner_hz=self.options.ac_coupling_corner_hz,
                                      iepe_sensors=self.options.iepe_sensors)
        self.amplifier = AmplifierProtocol(self)
        amp_cfg = getattr(config, "amplifier", None)
        if amp_cfg is not None and hasattr(amp_cfg, "gain_v_per_v"):
            self.amplifier.gain = round(float(amp_cfg.gain_v_per_v), 2)
        self.laser = LaserProtocol(self)
        self.plans = {
            "generator": FaultPlan("generator", fcfg["generator"], self.generator.canonical),
            "digitizer": FaultPlan("digitizer", fcfg["digitizer"], self.digitizer.canonical),
            "amplifier": FaultPlan("amplifier", fcfg["amplifier"], self.amplifier.canonical),
            "laser": FaultPlan("laser", fcfg["laser"], self.laser.canonical),
        }
        self.generator.inject_error = self.plans["generator"].injected_error
        self.digitizer.inject_error = self.plans["digitizer"].injected_error
        self.digitizer.faults = self.plans["digitizer"]
        self.amplifier.faults = self.plans["amplifier"]
        self.laser.faults = self.plans["laser"]
        self.servers = {
            "generator": ScpiTcpServer("generator", self.generator, self.plans["generator"],
                                       port=self.options.generator_port),
            "digitizer": ScpiTcpServer("digitizer", self.digitizer, self.plans["digitizer"],
                                       port=self.options.digitizer_port),
            "amplifier": PtySerialServer("amplifier", self.amplifier, self.plans["amplifier"]),
            "laser": PtySerialServer("laser", self.laser, self.plans["laser"]),
        }
        # bring the physics in line with the instruments' power-up state
        self.generator.reset()
        with self.amplifier.lock:
            self.amplifier._apply()

    def note_drive_state(self) -> None:
        """Append to :attr:`state_log` if the drive state changed."""
        g = bool(getattr(getattr(self, "generator", None), "output", False))
        a = bool(getattr(getattr(self, "amplifier", None), "enabled", False))
        with self._state_lock:
            if not self.state_log or self.state_log[-1][2:] != (g, a):
                self.state_log.append((time.monotonic(), time.time(), g, a))

    def drive_off_since(self, t0: float):
        """First time.monotonic() at or after ``t0`` when the generator output
        was off or the amplifier disabled (and the one each became so), or None."""
        with self._state_lock:
            log_ = list(self.state_log)
        out = {"drive": None, "generator": None, "amplifier": None}
        state = None
        for t, _, g, a in log_:
            if t < t0:
                state = (g, a)
                continue
            if out["generator"] is None and not g:
                out["generator"] = t
            if out["amplifier"] is None and not a:
                out["amplifier"] = t
        if state is not None:
            # already off at t0
            if not state[0]:
                out["generator"] = t0
            if not state[1]:
                out["amplifier"] = t0
        ts = [t for t in (out["generator"], out["amplifier"]) if t is not None]
        out["drive"] = min(ts) if ts else None
        return out

    # -- clock -------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self._samples / self.sample_rate

    @property
    def sample_index(self) -> int:
        return self._samples

    def advance(self, n: int) -> None:
        """Advance the physics by ``n`` samples and feed the digitizer."""
        n = int(n)
        if n <= 0:
            return
        with self.lock:
            out = self.physics.advance(n)
            self._samples += n
            self.digitizer.on_samples(out, n)
        self.amplifier.check_timers()

    def _clock(self) -> None:
        t0 = time.monotonic()
        s0 = self._samples
        tick = self.options.tick_s
        while not self._stop_event.wait(tick):
            target = s0 + int((time.monotonic() - t0) * self.sample_rate)
            n = target - self._samples
            if n > 2 * self.sample_rate and not self.lag_warned:
                self.lag_warned = True
                log.warning("simulated rig is %.1f s behind real time", n / self.sample_rate)
            while n > 0 and not self._stop_event.is_set():
                k = min(n, 4096)
                try:
                    self.advance(k)
                except Exception:  # pragma: no cover - physics bug: keep serving
                    log.exception("physics advance failed")
                    self._stop_event.wait(0.1)
                    break
                n -= k

    # -- life cycle -------------------------------------------------------
    def start(self) -> "SimulatedRig":
        if self.started:
            return self
        self.stopping = False
        self._stop_event.clear()
        started = []
        try:
            for srv in self.servers.values():
                srv.start()
                started.append(srv)
        except Exception:
            for srv in started:
                srv.stop()
            raise
        if not self.fast:
            self._clock_thread = threading.Thread(target=self._clock, name="sim-clock",
                                                  daemon=True)
            self._clock_thread.start()
        self.started = True
        return self

    def stop(self) -> None:
        if not self.started:
            return
        self.stopping = True
        self._stop_event.set()
        with self.digitizer.cond:
            self.digitizer.cond.notify_all()
        if self._clock_thread is not None:
            self._clock_thread.join(5)
            self._clock_thread = None
        for srv in self.servers.values():
            srv.stop()
        self.started = False

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- introspection and faults -------------------------------------------
    def resources(self) -> dict[str, str]:
        """``{"generator": "TCPIP0::127.0.0.1::<port>::SOCKET", ..., "amplifier": "/dev/pts/N", ...}``"""
        return {name: srv.resource for name, srv in self.servers.items()}

    def inject(self, instrument: str, **keys) -> None:
        """Add fault keys (see :mod:`rigctl.sim.faults`) to one instrument at run time."""
        if instrument not in self.plans:
            raise FaultConfigError(f"unknown instrument {instrument!r}")
        self.plans[instrument].update(**keys)

    def clear_faults(self, instrument: str | None = None) -> None:
        for name in ([instrument] if instrument else list(self.plans)):
            self.plans[name].clear()

    def drop(self, instrument: str, mode: str = "reset") -> None:
        """Drop an instrument's connection now (TCP reset / pty hang-up)."""
        srv = self.servers[instrument]
        if isinstance(srv, ScpiTcpServer):
            srv.drop_connections(mode)
        else:
            srv.hang_up()

    def internal_errors(self) -> int:
        """Handler bugs caught by the simulated instruments (0 in a healthy run)."""
        return (self.generator.internal_errors + self.digitizer.internal_errors
                + self.amplifier.internal_errors + self.laser.internal_errors)
