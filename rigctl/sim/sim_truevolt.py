"""Simulated Keysight Truevolt digitizing DMM (34465A-like), one per rig signal.

Speaks the command subset :mod:`rigctl.drivers.keysight_daq` documents
(``CONF:VOLT:DC``, ``SAMP:*``, ``TRIG:*``, ``INIT``/``*TRG``/``ABOR``,
``FORM:DATA REAL,32|64``, ``FORM:BORD NORM|SWAP``, ``DATA:REMove?``,
``R?``, ``DATA:POINts?``, ``STAT:QUES:EVEN?``), fed by the rig's physics
like :class:`~rigctl.sim.sim_digitizer.SimDigitizer`: the meter reads its
signal's volts every ``SAMP:TIM`` (a whole number of the physics' sample
periods).  The meter stands behind a signal conditioner for IEPE sensors,
so it reads the conditioned signal as the physics gives it.

Readings beyond 120 % of the range read ``±9.9E37`` and set bit 0 of the
Questionable Data event register; readings beyond the reading memory
overwrite the oldest and set bit 14 (the guide's behaviour).  With
``indefinite=True`` block replies are ``#0<bytes>`` + NL instead of
definite-length blocks.
"""

from __future__ import annotations

import collections
import threading

import numpy as np

from .scpi import Acquiring, Context, ScpiDevice, ScpiError, block, format_real

RANGES_V = (0.1, 1.0, 10.0, 100.0, 1000.0)
OVERLOAD = 9.9e37
MAX_COUNT = 1_000_000_000


class SimTruevolt(Acquiring, ScpiDevice):
    IDN_FMT = "Keysight Technologies,34465A,SIM{n:05d},A.03.01-SIM"

    def __init__(self, rig, label: str, number: int = 1, *, memory: int = 2_000_000,
                 indefinite: bool = False):
        super().__init__(self.IDN_FMT.format(n=number))
        self.rig = rig
        self.label = label
        self.base_rate = float(rig.sample_rate)
        self.memory_size = int(memory)
        self.indefinite = bool(indefinite)
        self.cond = threading.Condition(threading.RLock())
        self._defaults()
        self.add("CONFigure:VOLTage:[DC]", set=self._conf)
        self.add("[SENSe]:VOLTage:[DC]:RANGe", set=self._set_range,
                 query=lambda c: self._q(c, format_real(self.range_v)))
        self.add("SAMPle:SOURce", set=self._set_samp_source,
                 query=lambda c: self._q(c, self.samp_source))
        self.add("SAMPle:TIMer", set=self._set_timer,
                 query=lambda c: self._q(c, format_real(self.decim / self.base_rate)))
        self.add("SAMPle:COUNt", set=self._set_count, query=lambda c: self._q(c, str(self.count)))
        self.add("TRIGger:SOURce", set=self._set_trig_source,
                 query=lambda c: self._q(c, self.trig_source))
        self.add("TRIGger:COUNt", set=self._set_trig_count, query=lambda c: self._q(c, "1"))
        self.add("FORMat:[DATA]", set=self._set_format, query=lambda c: self._q(c, self._fmt_text()))
        self.add("FORMat:BORDer", set=self._set_border,
                 query=lambda c: self._q(c, "SWAP" if self.swapped else "NORM"))
        self.add("INITiate:[IMMediate]", set=self._initiate)
        self.add("*TRG", set=self._trigger)
        self.add("ABORt", set=self._abort)
        self.add("DATA:REMove", query=self._remove)
        self.add("R", query=self._r)
        self.add("DATA:POINts", query=lambda c: self._q(c, str(self.buffered)))
        self.add("STATus:QUEStionable:[EVENt]", query=self._ques)

    # -- state -------------------------------------------------------------------
    def _defaults(self):
        with self.cond:
            self.range_v = 10.0
            self.samp_source = "IMM"
            self.decim = 1
            self.count = 1
            self.trig_source = "IMM"
            self.real_bits = 0          # 0: ASCII
            self.swapped = False
            self.state = "IDLE"
            self.readings: collections.deque[np.ndarray] = collections.deque()
            self.buffered = 0
            self.acquired = 0
            self.phase = 0
            self.ques = 0
            self.cond.notify_all()

    def reset(self):
        self._defaults()

    def _q(self, c: Context, value: str) -> str:
        c.count(0)
        return value

    def _idle(self, what: str) -> None:
        if self.state in ("WAIT", "RUN"):
            raise ScpiError(-221, f"{what} while measuring")

    def _fmt_text(self) -> str:
        return "ASC,9" if not self.real_bits else f"REAL,{self.real_bits}"

    # -- settings ---------------------------------------------------------------
    def _range_of(self, c: Context, i: int) -> float:
        r = c.number(i, "V", special={"MIN": RANGES_V[0], "MAX": RANGES_V[-1], "DEF": 10.0})
        steps = [x for x in RANGES_V if x >= r * (1 - 1e-9)]
        if r <= 0 or not steps:
            raise ScpiError(-222, f"range {r:g} V")
        return steps[0]

    def _conf(self, c: Context):
        c.count(0, 2)
        with self.cond:
            self._idle("CONF")
            self.range_v = self._range_of(c, 0) if c.params else 10.0
            self.samp_source, self.count, self.trig_source = "IMM", 1, "IMM"
            self._clear()

    def _set_range(self, c: Context):
        c.count(1)
        with self.cond:
            self._idle("VOLT:RANG")
            self.range_v = self._range_of(c, 0)

    def _set_samp_source(self, c: Context):
        c.count(1)
        self.samp_source = c.choice(0, ["IMMediate", "TIMer"])

    def _set_timer(self, c: Context):
        c.count(1)
        lo = 1.0 / self.base_rate
        t = c.number(0, "S", special={"MIN": lo, "MAX": 3600.0, "DEF": 1e-3})
        if not lo * (1 - 1e-9) <= t <= 3600.0:
            raise ScpiError(-222, f"sample timer {t:g} s not in [{lo:g}, 3600] s")
        with self.cond:
            self._idle("SAMP:TIM")
            self.decim = max(1, int(round(t * self.base_rate)))

    def _set_count(self, c: Context):
        c.count(1)
        v = c.integer_in(0, 1, MAX_COUNT, 1, "sample count")
        with self.cond:
            self._idle("SAMP:COUN")
            self.count = v

    def _set_trig_source(self, c: Context):
        c.count(1)
        with self.cond:
            self._idle("TRIG:SOUR")
            self.trig_source = c.choice(0, ["IMMediate", "BUS"])

    def _set_trig_count(self, c: Context):
        c.count(1)
        if c.integer(0, special={"MIN": 1, "MAX": 1, "DEF": 1}) != 1:
            raise ScpiError(-222, "only TRIG:COUN 1 is simulated")

    def _set_format(self, c: Context):
        c.count(1, 2)
        kind = c.choice(0, ["ASCii", "REAL"])
        if kind == "ASC":
            self.real_bits = 0
            return
        bits = c.integer(1) if len(c.params) > 1 else 32
        if bits not in (32, 64):
            raise ScpiError(-224, f"REAL,{bits}")
        self.real_bits = bits

    def _set_border(self, c: Context):
        c.count(1)
        self.swapped = c.choice(0, ["NORMal", "SWAPped"]) == "SWAP"

    # -- acquisition -------------------------------------------------------------
    def _clear(self):
        self.readings.clear()
        self.buffered = 0

    def _initiate(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state in ("WAIT", "RUN"):
                raise ScpiError(-213, "already initiated")
            self._clear()
            self.acquired = 0
            self.phase = 0
            self.state = "WAIT"
            if self.trig_source == "IMM":
                self.state = "RUN"
            self.cond.notify_all()

    def _trigger(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state != "WAIT" or self.trig_source != "BUS":
                raise ScpiError(-211, "trigger ignored")
            self.state = "RUN"
            self.cond.notify_all()

    def on_samples(self, out: dict, n: int) -> None:
        """Called by the rig (under its lock) with every block of physics output."""
        with self.cond:
            if self.state != "RUN" or n <= 0:
                return
            v = out.get(self.label)
            x = np.zeros(n) if v is None else np.asarray(v, dtype=np.float64)[:n]
            take = x[self.phase::self.decim] if self.samp_source == "TIM" else x[self.phase:self.phase + 1]
            # the next sample this meter reads, counted from the start of the next physics block
            self.phase = (self.phase - n) % self.decim if self.samp_source == "TIM" else n
            take = take[: self.count - self.acquired]
            if take.size == 0:
                return
            limit = 1.2 * self.range_v
            over = np.abs(take) > limit
            if over.any():
                take = np.where(over, np.copysign(OVERLOAD, take), take)
                self.ques |= 1
            self.readings.append(take)
            self.buffered += take.size
            self.acquired += take.size
            while self.buffered > self.memory_size:
                head = self.readings[0]
                k = min(head.size, self.buffered - self.memory_size)
                if k == head.size:
                    self.readings.popleft()
                else:
                    self.readings[0] = head[k:]
                self.buffered -= k
                self.ques |= 1 << 14
            if self.acquired >= self.count:
                self.state = "IDLE"
            self.cond.notify_all()

    def _take(self, n: int) -> np.ndarray:
        parts, got = [], 0
        while got < n and self.readings:
            head = self.readings[0]
            k = min(n - got, head.size)
            parts.append(head[:k])
            if k == head.size:
                self.readings.popleft()
            else:
                self.readings[0] = head[k:]
            got += k
        self.buffered -= got
        return np.concatenate(parts) if parts else np.zeros(0)

    def _wait_for(self, n: int) -> None:
        while True:
            with self.cond:
                if self.buffered >= n:
                    return
                if self.state != "RUN" or self.rig.stopping:
                    raise ScpiError(-230, f"{n} readings will not come ({self.buffered} stored)")
                if not self.rig.fast:
                    self.cond.wait(0.05)
                    continue
                need = (n - self.buffered) * self.decim
            self.rig.advance(min(max(need, 1), 8192))

    def _encode(self, x: np.ndarray) -> bytes:
        if not self.real_bits:
            return ",".join(f"{v:+.8E}" for v in x).encode()
        dt = ("<" if self.swapped else ">") + ("f4" if self.real_bits == 32 else "f8")
        payload = x.astype(dt).tobytes()
        return b"#0" + payload if self.indefinite else block(payload)

    def _remove(self, c: Context):
        # A failing DATA:REM? still answers, with an empty block, so that the
        # client is not left waiting for its timeout; the error is queued.
        try:
            c.count(1, 2)
            n = c.integer_in(0, 1, self.memory_size, what="DATA:REM?")
            wait = len(c.params) > 1 and c.choice(1, ["WAIT"]) == "WAIT"
            if wait:
                self._wait_for(n)
            with self.cond:
                if self.buffered < n:
                    raise ScpiError(-222, f"only {self.buffered} readings stored")
                return self._encode(self._take(n))
        except ScpiError as e:
            self.push_error(e.code, e.detail)
            return block(b"")

    def _r(self, c: Context):
        c.count(0, 1)
        n = c.integer(0, special={"MIN": 1, "MAX": self.memory_size}) if c.params else self.memory_size
        with self.cond:
            if self.indefinite and self.real_bits:
                # R? returns what is stored: an indefinite block would hide its length
                raise ScpiError(-221, "R? with indefinite blocks")
            return self._encode(self._take(min(n, self.buffered)))

    def _ques(self, c: Context):
        c.count(0)
        with self.cond:
            v, self.ques = self.ques, 0
        return str(v)
