"""Keysight Truevolt digitizing DMMs (34465A / 34470A, DIG option) as the rig's digitizer.

One meter per signal; :class:`KeysightDaq` runs them as one multi-input
digitizer and hands the acquisition loop the same block stream as the
rigctl digitizer (:mod:`rigctl.drivers.blockstream`).

Commands used, per meter (Keysight *Truevolt Series Digital Multimeters
Operating and Service Guide*, chapter "SCPI Programming Reference"):

====================================  =============================================
``*RST``, ``*CLS``, ``SYST:ERR?``     IEEE 488.2 common commands; error queue
``CONF:VOLT:DC <range>``              "CONFigure Subsystem": DC volts, fixed range
                                      (0.1, 1, 10, 100, 1000 V)
``VOLT:DC:RANG?``                     "[SENSe:]VOLTage Subsystem": the range set
``SAMP:SOUR TIM``, ``SAMP:TIM <s>``   "SAMPle Subsystem": readings paced by the
                                      sample timer (20 µs minimum with DIG)
``SAMP:COUN <n>``                     readings per trigger (1 … 1E9; continuous
                                      acquisition uses ``MAX``)
``TRIG:SOUR BUS``, ``TRIG:COUN 1``    "TRIGger Subsystem"
``INIT``, ``*TRG``, ``ABOR``          "INITiate", "*TRG", "ABORt"
``FORM:DATA REAL,32|REAL,64``         "FORMat Subsystem": binary readings in an
``FORM:BORD NORM|SWAP``               IEEE 488.2 block, big-endian (NORMal) or
                                      little-endian (SWAPped)
``DATA:REMove? <n>,WAIT``             "DATA Subsystem": wait for, read and erase
                                      the ``n`` oldest readings
``STAT:QUES:EVEN?``                   "STATus Subsystem": Questionable Data event
                                      register; bit 14 *Reading Mem Ovfl* (the
                                      meter overwrote unread readings: overrun),
                                      bit 0 *Voltage Overload*
====================================  =============================================

Readings over the range come as ``±9.9E37`` ("Overload" in the guide's
"Measurement Tutorial"); they flag the input's overload and are clipped to
the range.  A block reply is ``#<n><len><bytes>`` (definite length); an
indefinite block ``#0<bytes>`` ended by NL (IEEE 488.2 §8.7.10) is also
accepted: its length is known from the count asked for, so a NL byte inside
the binary readings cannot end it early.

Address (``open``): the meters' VISA resources, one per signal, each named
by the signal it carries, separated by ``;``::

    force=TCPIP0::10.0.0.11::5025::SOCKET;displacement=TCPIP0::10.0.0.12::5025::SOCKET;...

Limits of this set-up, said plainly: a DMM has no IEPE current source and
no AC coupling (IEPE sensors need an external signal conditioner, and the
rig file says ``iepe = false``, ``coupling = "DC"`` for them); the meters
are triggered one after another by ``*TRG``, so their first readings are
apart by the command latency (tens of µs on a LAN) unless they share an
external trigger.  After an overrun the meter does not say how many
readings it overwrote: the block has OVERRUN set and the counter goes on
from the readings received.
"""

from __future__ import annotations

import numpy as np

from .adapters import VisaAdapter
from .base import Identity, ScpiInstrument
from .blockstream import ChannelBank, InputConfig, parse_labelled_resource
from .errors import ProtocolError, RigError

RANGES_V = (0.1, 1.0, 10.0, 100.0, 1000.0)
QUES_MEM_OVERFLOW = 1 << 14
#: the meter's base sample-timer resolution is fine; the simulator coerces
#: to its own clock and the driver reads the timer back
MIN_TIMER_S = 20e-6


class TruevoltMeter(ScpiInstrument):
    """One Truevolt DMM: the commands of the module docstring."""

    NAME = "digitizing DMM"

    def __init__(self, adapter, *, real_bits: int = 32, swapped: bool = True, **kw):
        if real_bits not in (32, 64):
            raise ValueError("real_bits must be 32 or 64")
        self.real_bits = int(real_bits)
        self.swapped = bool(swapped)
        super().__init__(adapter, **kw)

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, **kw) -> "TruevoltMeter":
        opts = {k: kw.pop(k) for k in ("real_bits", "swapped") if k in kw}
        return cls(VisaAdapter(resource, timeout_s=timeout_s, **kw), **opts)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(("<" if self.swapped else ">") + ("f4" if self.real_bits == 32 else "f8"))

    def configure(self, range_v: float, timer_s: float, count: int | str) -> float:
        """DC volts at ``range_v``, ``count`` readings paced by ``timer_s``;
        returns the sample timer the meter set."""
        self.write_checked(f"CONF:VOLT:DC {range_v:g}")
        self.write_checked(f"FORM:DATA REAL,{self.real_bits}")
        self.write_checked("FORM:BORD " + ("SWAP" if self.swapped else "NORM"))
        self.write_checked("SAMP:SOUR TIM")
        self.write_checked(f"SAMP:TIM {timer_s:.12g}")
        self.write_checked(f"SAMP:COUN {count}")
        self.write_checked("TRIG:SOUR BUS")
        self.write_checked("TRIG:COUN 1")
        return float(self.query_checked("SAMP:TIM?"))

    def arm(self) -> None:
        self.query_checked("STAT:QUES:EVEN?")       # clear stale events
        self.write_checked("INIT")

    def fire(self) -> None:
        self.write("*TRG")

    def questionable(self) -> int:
        return int(float(self.query_checked("STAT:QUES:EVEN?")))

    def remove(self, n: int) -> np.ndarray:
        """``DATA:REMove? n,WAIT``: the ``n`` oldest readings (volts)."""
        size = self.dtype.itemsize
        with self._lock:
            self.write(f"DATA:REM? {int(n)},WAIT")
            payload = self.read_real_block(n * size)
            if not payload:
                first = self.next_error()
                if first[0] != 0:
                    self._raise_errors(first, "DATA:REM?")
        if len(payload) != n * size:
            self._stale = True
            raise ProtocolError(self.resource, f"expected {n} readings, got {len(payload)} bytes",
                                payload[:16])
        return np.frombuffer(payload, dtype=self.dtype).astype(np.float64)

    def read_real_block(self, expected: int) -> bytes:
        """A definite block, or an indefinite ``#0`` one of ``expected`` bytes."""
        return self.read_block(indefinite_bytes=expected)


class KeysightDaq(ChannelBank):
    """Several :class:`TruevoltMeter` as one digitizer (module docstring)."""

    NAME = "keysight-daq"
    RATE_LIMITS = (1.0, 1.0 / MIN_TIMER_S)
    RANGES_V = RANGES_V
    COUPLINGS = ("DC",)
    IEPE_SUPPORTED = False

    def __init__(self, meters: list[TruevoltMeter], labels: list[str], *, timeout_s: float = 2.0):
        if len(meters) != len(labels) or not meters:
            raise ValueError("one label per meter")
        inputs = [InputConfig(label, enabled=True, range=10.0, coupling="DC") for label in labels]
        super().__init__(inputs, ";".join(f"{lab}={m.resource}" for lab, m in zip(labels, meters)),
                         timeout_s=timeout_s)
        self.meters = list(meters)

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, real_bits: int = 32,
             swapped: bool = True, **kw) -> "KeysightDaq":
        entries = parse_labelled_resource(resource)
        meters: list[TruevoltMeter] = []
        try:
            for _, addr in entries:
                meters.append(TruevoltMeter.open(addr, timeout_s=timeout_s, real_bits=real_bits,
                                                 swapped=swapped, **kw))
        except Exception:
            for m in meters:
                m.close()
            raise
        labels = [lab or f"ch{i + 1}" for i, (lab, _) in enumerate(entries)]
        return cls(meters, labels, timeout_s=timeout_s)

    def identify(self) -> Identity:
        ids = [m.identify() for m in self.meters]
        first = ids[0]
        return Identity(first.manufacturer, f"{len(ids)} x {first.model}",
                        ",".join(i.serial for i in ids), first.firmware)

    def reset(self) -> None:
        super().reset()
        for m in self.meters:
            m.reset()

    def errors(self) -> list[tuple[int, str]]:
        out = []
        for m in self.meters:
            out.extend(m.errors())
        return out

    def _coerce_rate(self, value: float) -> float:
        """The rate the meters will run at: the first meter's sample timer
        for ``1/value``, read back (it rounds to its timer resolution)."""
        m = self.meters[0]
        m.write_checked(f"SAMP:TIM {1.0 / value:.12g}")
        return 1.0 / float(m.query_checked("SAMP:TIM?"))

    def _active(self):
        return [(c, self.meters[c - 1]) for c in self._acq]

    def _apply(self, rate: float) -> float:
        count = self._points if self._points else "MAX"
        timers = {m.configure(self.inputs[c - 1].range, 1.0 / rate, count)
                  for c, m in self._active()}
        if len(timers) != 1:
            raise ProtocolError(self.resource, f"the meters set different sample timers {sorted(timers)}")
        return 1.0 / timers.pop()

    def _begin(self) -> None:
        for _, m in self._active():
            m.arm()
        for _, m in self._active():
            m.fire()

    def _read(self, n: int):
        cols = []
        over: list[int] = []
        overrun = False
        old = self.timeout_s
        wait = old + n / self.sample_rate + self.FETCH_MARGIN_S
        for c, m in self._active():
            m.timeout_s = wait
            try:
                cols.append(m.remove(n))
            finally:
                m.timeout_s = old
            # Overload comes from the ±9.9E37 readings themselves (exact to the
            # sample); the register's overload bit may belong to readings not
            # fetched yet, so only its memory-overflow bit is used.
            if m.questionable() & QUES_MEM_OVERFLOW:
                overrun = True
        return np.column_stack(cols), over, overrun

    def _halt(self) -> None:
        for _, m in self._active():
            try:
                m.write("ABOR")
            except RigError:
                pass

    def _close(self) -> None:
        for m in self.meters:
            m.close()


__all__ = ["KeysightDaq", "TruevoltMeter"]
