"""The simulated multi-channel digitizer: SCPI with binary data blocks, fed by the rig's physics."""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass

import numpy as np

from ..drivers.digitizer import MAX_BLOCK, pack_block
from .faults import FaultPlan
from .scpi import Acquiring, Context, ScpiDevice, ScpiError, block, format_real

DEFAULT_CHANNELS = ("force", "displacement", "acceleration", "drive", "current")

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


class SimDigitizer(Acquiring, ScpiDevice):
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
        v = c.integer_in(0, 0, 2**48, 0, "points")
        with self.cond:
            self._idle_required("ACQ:POIN")
            self.points = v

    def _set_block(self, c: Context):
        c.count(1)
        v = c.integer_in(0, 1, MAX_BLOCK, 4096, "block")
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
            v: bool | float | str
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
                    v = text = c.string(0, 16)
                    if not text.isprintable():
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
                ovl = np.asarray(ovl[:cut].reshape(m, self.decim, -1).any(axis=1))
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
