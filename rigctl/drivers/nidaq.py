"""NI-DAQmx digitizer backend (e.g. NI 9234: IEPE, AC coupling, 51.2 kS/s, 24 bit).

Through the NI-DAQmx Python API (``pip install 'finrig[nidaq]'``; the NI-DAQmx
driver itself comes from NI).  ``nidaqmx`` is imported when a digitizer is
opened, so the rest of rigctl runs without it.  The acquisition loop gets
the same block stream as from the SCPI digitizers
(:mod:`rigctl.drivers.blockstream`): volts at the inputs, a sample counter
from the start of the task, per-input overload flags.

Calls made (nidaqmx-python documentation, ``nidaqmx.task.Task``,
``nidaqmx._task_modules.ai_channel_collection.AIChannelCollection``,
``nidaqmx._task_modules.channels.ai_channel.AIChannel``,
``nidaqmx._task_modules.timing.Timing``, ``nidaqmx._task_modules.in_stream.InStream``,
``nidaqmx.stream_readers.AnalogMultiChannelReader``, ``nidaqmx.system``):

========================================================  ============================================
``nidaqmx.Task()``                                        one task for all enabled inputs
``task.ai_channels.add_ai_voltage_chan(physical_channel,  one virtual channel per input, named by
name_to_assign_to_channel=, terminal_config=, min_val=,   its signal, range ±``range`` V
max_val=, units=VoltageUnits.VOLTS)``
``chan.ai_coupling = Coupling.AC | Coupling.DC``          input coupling
``chan.ai_excit_src = ExcitationSource.INTERNAL | NONE``  IEPE current on / off
``chan.ai_excit_val = <A>``                               IEPE current (NI 9234: 0.002 A)
``task.timing.cfg_samp_clk_timing(rate, sample_mode=      continuous (or finite, ``points``) buffered
AcquisitionType.CONTINUOUS, samps_per_chan=<buffer>)``    acquisition; ``task.timing.samp_clk_rate``
                                                          is the rate the device coerced to
``AnalogMultiChannelReader(task.in_stream)``              the stream reader;
``reader.read_many_sample(data,                           ``data`` is a (channels, n) float64 array
number_of_samples_per_channel=n, timeout=s)``
``task.in_stream.overloaded_chans_exist`` /               overload since the last read, and which
``task.in_stream.overloaded_chans``                       channels (read in that order: DAQmx rule)
``nidaqmx.system.PhysicalChannel(name).configure_teds()`` TEDS: the sensor's sheet (manufacturer,
``.teds_mfg_id``, ``.teds_model_num``, ``.teds_serial_num`` model, serial) and, through a TEDS
``add_teds_ai_accel_chan(...)`` → ``ai_accel_sensitivity``  channel, its sensitivity
``nidaqmx.system.Device(name).reset_device()``            ``reset()``
========================================================  ============================================

Overrun: DAQmx error −200279 (the buffer was not read fast enough) ends the
task; it is raised as :class:`~rigctl.drivers.errors.InstrumentError` with
that code and says so – a restarted task could not say how many samples
were lost, so the stream is not continued with a counter that would lie.
A read timeout (−200284) is :class:`~rigctl.drivers.errors.InstrumentTimeout`.

Address: the inputs' physical channels, each named by its signal, ``;``
separated: ``force=cDAQ1Mod1/ai0;displacement=cDAQ1Mod1/ai1;...``.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from .base import Identity
from .blockstream import ChannelBank, InputConfig, parse_labelled_resource
from .errors import ConnectionLost, InstrumentError, InstrumentTimeout, ProtocolError

ERR_OVERRUN = -200279
ERR_TIMEOUT = -200284
#: NI 9234: IEPE excitation current
NI9234_IEPE_A = 0.002
G = 9.80665


def _nidaqmx():
    try:
        return importlib.import_module("nidaqmx")
    except ImportError as exc:
        raise ConnectionLost("nidaqmx", "the nidaqmx package is not installed "
                             f"(pip install 'finrig[nidaq]'): {exc}") from None


def _submodule(name: str):
    return importlib.import_module(f"nidaqmx.{name}")


class NiDaq(ChannelBank):
    """NI-DAQmx analog inputs as the rig's digitizer (module docstring)."""

    NAME = "nidaqmx"
    RATE_LIMITS = (10.0, 204800.0)
    #: NI 9234: ±5 V
    RANGES_V: tuple[float, ...] = (5.0,)
    #: samples per channel of the host buffer (DAQmx ``samps_per_chan`` in
    #: continuous mode): 10 s at 51.2 kS/s
    BUFFER_SAMPLES = 512_000

    def __init__(self, physical: list[str], labels: list[str], *, timeout_s: float = 2.0,
                 iepe_current_a: float = NI9234_IEPE_A, terminal_config: str = "PSEUDO_DIFF"):
        if len(physical) != len(labels) or not physical:
            raise ValueError("one label per physical channel")
        self.nidaqmx = _nidaqmx()
        self.constants = _submodule("constants")
        self.physical = list(physical)
        self.terminal_config = terminal_config
        inputs = [InputConfig(label, enabled=True, range=self.RANGES_V[-1], coupling="DC",
                              excitation_a=float(iepe_current_a)) for label in labels]
        super().__init__(inputs, ";".join(f"{lab}={p}" for lab, p in zip(labels, physical)),
                         timeout_s=timeout_s)
        self.task: Any = None
        self.reader: Any = None
        self._names: dict[str, int] = {}
        self.teds_info: dict[int, dict] = {}

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, read_teds: bool = True,
             **kw) -> "NiDaq":
        entries = parse_labelled_resource(resource)
        labels = [lab or f"ch{i + 1}" for i, (lab, _) in enumerate(entries)]
        dig = cls([p for _, p in entries], labels, timeout_s=timeout_s, **kw)
        if read_teds:
            dig.read_teds()
        return dig

    # -- errors ---------------------------------------------------------------
    def _daq_error(self):
        return _submodule("errors").DaqError

    def _translate(self, exc, what: str):
        code = int(getattr(exc, "error_code", 0) or 0)
        if code == ERR_TIMEOUT:
            return InstrumentTimeout(self.resource, self.timeout_s, what)
        if code == ERR_OVERRUN:
            return InstrumentError(self.name, code, "overrun: the acquisition buffer was not "
                                   "read in time and samples were lost", what)
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return InstrumentError(self.name, code, text[:200], what)

    # -- identity ------------------------------------------------------------
    @property
    def device_names(self) -> list[str]:
        out: list[str] = []
        for p in self.physical:
            dev = p.split("/")[0]
            if dev not in out:
                out.append(dev)
        return out

    def identify(self) -> Identity:
        system = _submodule("system")
        try:
            devs = [system.Device(d) for d in self.device_names]
            models = ",".join(str(d.product_type) for d in devs)
            serials = ",".join(f"{int(d.dev_serial_num):X}" for d in devs)
        except self._daq_error() as exc:
            raise self._translate(exc, "identify") from None
        return Identity("National Instruments", models, serials, "NI-DAQmx")

    def reset(self) -> None:
        super().reset()
        system = _submodule("system")
        try:
            for d in self.device_names:
                system.Device(d).reset_device()
        except self._daq_error() as exc:
            raise self._translate(exc, "reset_device") from None

    # -- TEDS -----------------------------------------------------------------
    def read_teds(self) -> dict[int, dict]:
        """The TEDS of the IEPE-capable inputs that carry one: manufacturer,
        model, serial and (accelerometers) sensitivity in V/(m/s²), which
        also lands in the input's ``teds_sensitivity``."""
        system = _submodule("system")
        const = self.constants
        DaqError = self._daq_error()
        self.teds_info = {}
        for i, (phys, cfg) in enumerate(zip(self.physical, self.inputs)):
            try:
                pc = system.PhysicalChannel(phys)
                pc.configure_teds()
                info: dict[str, Any] = {"manufacturer_id": int(pc.teds_mfg_id), "model": int(pc.teds_model_num),
                        "serial": int(pc.teds_serial_num), "sensitivity": None,
                        "sensitivity_units": None}
            except DaqError:
                continue               # no TEDS on this input: nothing to read
            try:
                with self.nidaqmx.Task() as t:
                    ch = t.ai_channels.add_teds_ai_accel_chan(
                        phys, units=const.AccelUnits.METERS_PER_SECOND_SQUARED,
                        current_excit_source=const.ExcitationSource.INTERNAL,
                        current_excit_val=cfg.excitation_a)
                    s = float(ch.ai_accel_sensitivity)
                    u = ch.ai_accel_sensitivity_units
                if u == const.AccelSensitivityUnits.MILLIVOLTS_PER_G:
                    s = s * 1e-3 / G
                elif u == const.AccelSensitivityUnits.VOLTS_PER_G:
                    s = s / G
                info["sensitivity"] = s
                info["sensitivity_units"] = "V/(m/s^2)"
                cfg.teds_sensitivity = s
            except DaqError:
                pass                   # a TEDS that is not an accelerometer's
            self.teds_info[i + 1] = info
        return dict(self.teds_info)

    def _coerce_rate(self, value: float) -> float:
        """The rate DAQmx sets for ``value`` (a device coerces, e.g. the
        NI 9234 to 51.2 kS/s / n), asked of a throw-away task so that
        ``sample_rate`` reads back the true rate before the acquisition."""
        const = self.constants
        try:
            with self.nidaqmx.Task() as t:
                t.ai_channels.add_ai_voltage_chan(self.physical[0], min_val=-self.inputs[0].range,
                                                  max_val=self.inputs[0].range)
                t.timing.cfg_samp_clk_timing(value, sample_mode=const.AcquisitionType.CONTINUOUS,
                                             samps_per_chan=self.BUFFER_SAMPLES)
                return float(t.timing.samp_clk_rate)
        except self._daq_error() as exc:
            raise self._translate(exc, "sample rate") from None

    # -- ChannelBank hooks --------------------------------------------------------
    def _apply(self, rate: float) -> float:
        const = self.constants
        readers = _submodule("stream_readers")
        DaqError = self._daq_error()
        self._halt()
        task = self.nidaqmx.Task()
        try:
            self._names = {}
            for c in self._acq:
                cfg = self.inputs[c - 1]
                phys = self.physical[c - 1]
                ch = task.ai_channels.add_ai_voltage_chan(
                    phys, name_to_assign_to_channel=cfg.label,
                    terminal_config=getattr(const.TerminalConfiguration, self.terminal_config),
                    min_val=-cfg.range, max_val=cfg.range, units=const.VoltageUnits.VOLTS)
                ch.ai_coupling = const.Coupling.AC if cfg.coupling == "AC" else const.Coupling.DC
                if cfg.iepe:
                    ch.ai_excit_src = const.ExcitationSource.INTERNAL
                    ch.ai_excit_val = float(cfg.excitation_a)
                else:
                    ch.ai_excit_src = const.ExcitationSource.NONE
                self._names[cfg.label] = c
                self._names[phys] = c
            if self._points:
                task.timing.cfg_samp_clk_timing(rate, sample_mode=const.AcquisitionType.FINITE,
                                                samps_per_chan=int(self._points))
            else:
                task.timing.cfg_samp_clk_timing(rate, sample_mode=const.AcquisitionType.CONTINUOUS,
                                                samps_per_chan=self.BUFFER_SAMPLES)
            actual = float(task.timing.samp_clk_rate)
            self.reader = readers.AnalogMultiChannelReader(task.in_stream)
        except DaqError as exc:
            task.close()
            raise self._translate(exc, "task set-up") from None
        except Exception:
            task.close()
            raise
        self.task = task
        return actual

    def _begin(self) -> None:
        try:
            self.task.start()
        except self._daq_error() as exc:
            raise self._translate(exc, "start") from None

    def _read(self, n: int):
        data = np.zeros((len(self._acq), n), dtype=np.float64)
        timeout = self.timeout_s + n / self.sample_rate + self.FETCH_MARGIN_S
        try:
            got = self.reader.read_many_sample(data, number_of_samples_per_channel=n,
                                               timeout=timeout)
            over: list[int] = []
            stream = self.task.in_stream
            # DAQmx: overloaded_chans_exist must be read first (it latches the list)
            if stream.overloaded_chans_exist:
                for name in stream.overloaded_chans:
                    c = self._names.get(str(name))
                    if c is not None:
                        over.append(c)
        except self._daq_error() as exc:
            raise self._translate(exc, "read_many_sample") from None
        if int(got) != n:
            raise ProtocolError(self.resource, f"read {got} samples per channel, asked for {n}")
        return data.T, over, False

    def _halt(self) -> None:
        task, self.task, self.reader = self.task, None, None
        if task is None:
            return
        try:
            task.stop()
        except self._daq_error():
            pass
        finally:
            task.close()

    def _close(self) -> None:
        self._halt()


__all__ = ["NiDaq"]
