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

Every setting is validated before anything is sent and every set is followed
by ``SYST:ERR?`` in the same message; a refusal (e.g. −221 *Settings
conflict* when ``|offset| + amplitude/2`` exceeds 5 V) raises
:class:`~rigctl.drivers.errors.InstrumentError`.
"""

from __future__ import annotations

from .adapters import VisaAdapter
from .base import ScpiInstrument
from .properties import Setting

FREQ_MIN, FREQ_MAX = 1e-6, 20e6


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

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, **kw) -> "FunctionGenerator":
        """Open ``resource`` (e.g. ``TCPIP0::127.0.0.1::5025::SOCKET``) through pyvisa-py."""
        return cls(VisaAdapter(resource, timeout_s=timeout_s, **kw))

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
