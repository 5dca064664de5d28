"""Function generator driver (Keysight 33500B command subset, over VISA).

Drives the shaker's power amplifier input.  Commands used (short forms):

=====================  ==========================================  ==========
setting / method       command                                     range
=====================  ==========================================  ==========
``waveform``           ``FUNC SIN|SQU|NOIS|DC``
``frequency``          ``FREQ <Hz>``                               1 µHz … 20 MHz
``amplitude``          ``VOLT <Vpp>`` (``VOLT:UNIT VPP``)          1 mVpp … 10 Vpp
``offset``             ``VOLT:OFFS <V>``                           −5 … +5 V
``output``             ``OUTP ON|OFF``
``load``               ``OUTP:LOAD <ohm>|INF``                     1 Ω … 10 kΩ, INF
``voltage_unit``       ``VOLT:UNIT VPP|VRMS|DBM``
``range_auto``         ``VOLT:RANG:AUTO ON|OFF``
``noise_bandwidth``    ``FUNC:NOIS:BAND <Hz>``                     1 mHz … 20 MHz
``sweep_enabled``      ``SWE:STAT ON|OFF``
``sweep_spacing``      ``SWE:SPAC LIN|LOG``
``sweep_start``        ``FREQ:STAR <Hz>``                          1 µHz … 20 MHz
``sweep_stop``         ``FREQ:STOP <Hz>``                          1 µHz … 20 MHz
``sweep_time``         ``SWE:TIME <s>``                            1 ms … 250 000 s
``burst_enabled``      ``BURS:STAT ON|OFF``
``burst_cycles``       ``BURS:NCYC <n>``                           1 … 100 000 000
``identify()``         ``*IDN?``
``reset()``            ``*RST`` + ``*OPC?``
``clear_status()``     ``*CLS``
``wait_complete()``    ``*OPC?``
``errors()``           ``SYST:ERR?`` until ``+0,"No error"``
=====================  ==========================================  ==========

Output load and units (Keysight 33500B Series Operating and Service Guide,
"OUTPut[1|2]:LOAD" and "[SOURce[1|2]:]VOLTage:UNIT", "VOLTage:RANGe:AUTO"):
the generator computes the voltage it puts out from the load it is told;
after ``*RST`` that is 50 Ω, so into a high-impedance amplifier input the
terminals carry **twice** the programmed Vpp.  The driver is given the load
(``FunctionGenerator.open(..., load=50)``; default INF, the high-impedance
input of a shaker amplifier; :class:`~rigctl.rig_setup.Rig` passes the rig
file's ``load``; ``load=None`` leaves the instrument's setting) and sends
``OUTP:LOAD``, ``VOLT:UNIT VPP`` and ``VOLT:RANG:AUTO ON`` after every
``*RST`` (:meth:`FunctionGenerator.reset`; never at connect, so a second
connection opened to switch the output off changes nothing else).  Amplitude
range: the first amplitude after a ``configure_*`` is set with autoranging
on and followed by ``VOLT:RANG:AUTO OFF`` in the same message, so that the
range relays do not click while a level is ramped or controlled (a relay
switch glitches the drive).  Only an amplitude above every one set since
then autoranges once more (``VOLT:RANG:AUTO ON;:VOLT <v>;:VOLT:RANG:AUTO
OFF``): going down, to hold or end a level, never switches a range.

Every setting is validated before anything is sent and every set is followed
by ``SYST:ERR?`` in the same message; a refusal (e.g. −221 *Settings
conflict* when ``|offset| + amplitude/2`` exceeds 5 V) raises
:class:`~rigctl.drivers.errors.InstrumentError`.
"""

from __future__ import annotations

import math
import threading
import time

from .adapters import VisaAdapter
from .base import ScpiInstrument
from .properties import Setting

FREQ_MIN, FREQ_MAX = 1e-6, 20e6
#: What a 33500B answers to ``OUTP:LOAD?`` for INF (9.9E+37, the SCPI infinity).
SCPI_INF = 9.9e37


# Output state each generator (by resource) was last confirmed in, by any
# connection to it: a manual amplifier's disable() waits for "off" here.
_output_cond = threading.Condition()
_output_state: dict[str, tuple[bool, float]] = {}


def _note_output(resource: str, on: bool) -> None:
    with _output_cond:
        _output_state[resource] = (bool(on), time.monotonic())
        _output_cond.notify_all()


def wait_output_off(resource: str, timeout_s: float) -> bool:
    """True once the generator at ``resource`` is confirmed off (at once if it is)."""
    deadline = time.monotonic() + timeout_s
    with _output_cond:
        while True:
            st = _output_state.get(resource)
            if st is not None and not st[0]:
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            _output_cond.wait(left)


def _format_load(ohm: float) -> str:
    return "INF" if math.isinf(ohm) else repr(float(ohm))


def _parse_load(text: str) -> float:
    v = float(text)
    return math.inf if v >= SCPI_INF else v


def parse_load(value) -> float:
    """``50``, ``"50"``, ``"INF"`` -> ohms (``math.inf`` for a high-impedance load);
    ValueError for anything else."""
    if isinstance(value, str):
        t = value.strip().upper()
        if t in ("INF", "INFINITY", "HIGHZ", "HIGH-Z"):
            return math.inf
        value = float(t)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(value)
    v = float(value)
    if math.isinf(v) and v > 0:
        return math.inf
    if not 1.0 <= v <= 10e3:
        raise ValueError(value)
    return v


class _LoadSetting(Setting):
    """1 Ω … 10 kΩ, or INF (``math.inf``, ``"INF"``)."""

    def validate(self, value):
        try:
            return parse_load(value)
        except (TypeError, ValueError):
            raise self._refuse(value) from None

    def allowed(self) -> str:
        return "1 .. 10000 ohm or INF"


class FunctionGenerator(ScpiInstrument):
    NAME = "function generator"

    waveform = Setting("FUNC", "Waveform", kind=str, choices=("SIN", "SQU", "NOIS", "DC"),
                       aliases={"SINUSOID": "SIN", "SINE": "SIN", "SQUARE": "SQU",
                                "NOISE": "NOIS"})
    frequency = Setting("FREQ", "Output frequency (CW)", unit="Hz",
                        minimum=FREQ_MIN, maximum=FREQ_MAX)
    amplitude = Setting("VOLT", "Amplitude (peak to peak)", unit="Vpp",
                        minimum=1e-3, maximum=10.0)
    offset = Setting("VOLT:OFFS", "DC offset", unit="V", minimum=-5.0, maximum=5.0)
    output = Setting("OUTP", "Output relay on/off", kind=bool)
    load = _LoadSetting("OUTP:LOAD", "Output load the amplitude refers to (INF: high impedance)",
                        unit="ohm", minimum=1.0, maximum=10e3, fmt=_format_load,
                        parse=_parse_load)
    voltage_unit = Setting("VOLT:UNIT", "Amplitude unit", kind=str,
                           choices=("VPP", "VRMS", "DBM"))
    range_auto = Setting("VOLT:RANG:AUTO", "Amplitude autoranging", kind=bool)
    noise_bandwidth = Setting("FUNC:NOIS:BAND", "Noise bandwidth (FUNC NOIS)", unit="Hz",
                              minimum=1e-3, maximum=20e6)
    sweep_enabled = Setting("SWE:STAT", "Frequency sweep on/off", kind=bool)
    sweep_spacing = Setting("SWE:SPAC", "Sweep spacing", kind=str, choices=("LIN", "LOG"),
                            aliases={"LINEAR": "LIN", "LOGARITHMIC": "LOG"})
    sweep_start = Setting("FREQ:STAR", "Sweep start frequency", unit="Hz",
                          minimum=FREQ_MIN, maximum=FREQ_MAX)
    sweep_stop = Setting("FREQ:STOP", "Sweep stop frequency", unit="Hz",
                         minimum=FREQ_MIN, maximum=FREQ_MAX)
    sweep_time = Setting("SWE:TIME", "Sweep time", unit="s", minimum=1e-3, maximum=250e3)
    burst_enabled = Setting("BURS:STAT", "Burst mode on/off", kind=bool)
    burst_cycles = Setting("BURS:NCYC", "Cycles per burst", kind=int, minimum=1,
                           maximum=100_000_000)

    def __init__(self, adapter, *, load: float | str | None = math.inf, **kw):
        #: the load the amplitude refers to (None: leave the instrument's setting)
        self.output_load = None if load is None else parse_load(load)
        #: largest amplitude since the range was fixed (None: autoranging)
        self._range_vpp: float | None = None
        super().__init__(adapter, **kw)

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, load: float | str | None = math.inf,
             **kw) -> "FunctionGenerator":
        """Open ``resource`` (e.g. ``TCPIP0::127.0.0.1::5025::SOCKET``) through pyvisa
        (``resource_manager=``: another VISA library; default pyvisa-py)."""
        return cls(VisaAdapter(resource, timeout_s=timeout_s, **kw), load=load)

    # -- load, unit and range ----------------------------------------------
    # Not at connect: the shutdown's second connection must not change the
    # load (and with it the output voltage) of a generator that is driving.
    def _prepare_output(self) -> None:
        """Load, Vpp and autoranging on (``*RST`` restores 50 Ω, so after every reset)."""
        if self.output_load is not None:
            self.load = self.output_load
        self.voltage_unit = "VPP"
        self.range_auto = True
        self._range_vpp = None

    def reset(self) -> None:
        """``*RST``, then the output load, ``VOLT:UNIT VPP`` and autoranging on."""
        with self._lock:
            with _output_cond:
                _output_state.pop(self.resource, None)    # unknown until read or set
            super().reset()
            self._prepare_output()

    def _write_setting(self, setting: Setting, message: str) -> None:
        if setting is type(self).output:
            super()._write_setting(setting, message)
            _note_output(self.resource, message.split()[-1].upper() in ("ON", "1"))
            return
        if setting is not type(self).amplitude:
            super()._write_setting(setting, message)
            return
        with self._lock:
            vpp = float(message.split()[-1])
            if self._range_vpp is None:
                message += ";:VOLT:RANG:AUTO OFF"
            elif vpp > self._range_vpp * (1 + 1e-9):
                message = f"VOLT:RANG:AUTO ON;:{message};:VOLT:RANG:AUTO OFF"
            else:
                super()._write_setting(setting, message)
                return
            super()._write_setting(setting, message)
            self._range_vpp = vpp if self._range_vpp is None else max(vpp, self._range_vpp)

    def _release_range(self) -> None:
        """A new waveform: its first amplitude picks its range again."""
        if self._range_vpp is not None:
            self.range_auto = True
            self._range_vpp = None

    # -- convenience -----------------------------------------------------
    def configure_sine(self, frequency: float, amplitude_vpp: float, offset_v: float = 0.0) -> None:
        """Continuous sine (sweep and burst off); the output state is unchanged."""
        for s, v in ((type(self).frequency, frequency), (type(self).amplitude, amplitude_vpp),
                     (type(self).offset, offset_v)):
            s.validate(v)
        self.sweep_enabled = False
        self.burst_enabled = False
        self.waveform = "SIN"
        self.frequency = frequency
        self.offset = offset_v
        self._release_range()
        self.amplitude = amplitude_vpp

    def configure_sweep(self, start_hz: float, stop_hz: float, time_s: float,
                        spacing: str = "LIN", amplitude_vpp: float | None = None) -> None:
        """Sine sweep from ``start_hz`` to ``stop_hz`` in ``time_s`` (LIN or LOG)."""
        cls = type(self)
        cls.sweep_start.validate(start_hz)
        cls.sweep_stop.validate(stop_hz)
        cls.sweep_time.validate(time_s)
        cls.sweep_spacing.validate(spacing)
        if amplitude_vpp is not None:
            cls.amplitude.validate(amplitude_vpp)
        self.burst_enabled = False
        self.waveform = "SIN"
        self.sweep_start = start_hz
        self.sweep_stop = stop_hz
        self.sweep_time = time_s
        self.sweep_spacing = spacing
        if amplitude_vpp is not None:
            self._release_range()
            self.amplitude = amplitude_vpp
        self.sweep_enabled = True

    def configure_noise(self, bandwidth_hz: float, amplitude_vpp: float) -> None:
        """Band-limited random noise."""
        cls = type(self)
        cls.noise_bandwidth.validate(bandwidth_hz)
        cls.amplitude.validate(amplitude_vpp)
        self.sweep_enabled = False
        self.burst_enabled = False
        self.waveform = "NOIS"
        self.noise_bandwidth = bandwidth_hz
        self._release_range()
        self.amplitude = amplitude_vpp

    def configure_burst(self, cycles: int) -> None:
        """Burst of ``cycles`` cycles (switches a sweep off first)."""
        type(self).burst_cycles.validate(cycles)
        self.sweep_enabled = False
        self.burst_cycles = cycles
        self.burst_enabled = True

    def output_on(self) -> None:
        self.output = True

    def output_off(self) -> None:
        self.output = False

    def state(self) -> dict:
        """All settings read back from the instrument."""
        return {name: getattr(self, name) for name in self.settings()}
