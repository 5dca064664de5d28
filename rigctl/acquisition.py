"""Acquisition: digitizer blocks to SI, conditioned, checked, recorded.

* :class:`Conditioner`: volts → SI, the inverse of the IEPE inputs' AC
  coupling, the laser's latency removed (see :mod:`rigctl.rig_setup`).
* :class:`BlockPath`: what happens to EVERY digitizer block, in ``rigctl
  run`` and ``rigctl check`` alike -- conversion (:func:`limit_view`) and
  the watchdog (:meth:`~rigctl.safety.Watchdog.check_block`).  It is the
  one place the watchdog is fed.
* :class:`Ring`: the last seconds of conditioned samples the plan reads.
* :class:`Acquisition`: the run's thread that fetches blocks without pause,
  sends each through the block path (tripping the shutdown at once on a
  broken limit), then hands it to the run-file writer and to the ring.
* :func:`watch_stall`: the one stall watch (run and check): no new block
  within the deadline is a fault.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from .blocks import Block
from .drivers import RigError
from .safety import EXIT_INTERNAL, EXIT_LIMIT, EXIT_STREAM, LIMIT_RAMP_S, Watchdog
from .stream import StreamError

__all__ = ["Conditioner", "limit_view", "BlockPath", "Fed", "Ring", "Acquisition",
           "FETCH_MARGIN_S", "watch_stall"]

#: Reply margin of a FETC? beyond the block's own duration [s]: the stall
#: watch, not this timeout, detects a digitizer that stopped; a short one
#: just frees the acquisition thread soon after.
FETCH_MARGIN_S = 0.3
#: How often the stall watch looks at the last block's time [s].
STALL_POLL_S = 0.01
#: Longest interval between two stall-watch polls counted as observed [s].
STALL_GAP_CAP_S = 0.05


def watch_stall(last_block_t: Callable[[], float], deadline_s: float, stop: threading.Event,
                on_stall: Callable[[str, float], None],
                keep_watching: Callable[[], bool] = lambda: True) -> None:
    """Until ``stop`` is set or ``keep_watching()`` is false: when no new block
    arrives (``last_block_t()``, a ``time.monotonic()`` stamp, does not change)
    for more than ``deadline_s``, call ``on_stall(message, t_detect)`` once and
    return.  The limits cannot be checked without samples, and a hung fetch
    blocks for its whole timeout, so this runs in a thread of its own."""
    prev = time.monotonic()
    seen_t = last_block_t()
    quiet = 0.0
    while not stop.wait(STALL_POLL_S):
        if not keep_watching():
            return
        now = time.monotonic()
        t = last_block_t()
        if t != seen_t:
            seen_t = t
            quiet = now - seen_t
        else:
            # Time this thread itself did not run (the whole process
            # descheduled on a busy machine) is not counted: the digitizer
            # was not seen to stall then.
            quiet += min(now - prev, STALL_GAP_CAP_S)
        prev = now
        if quiet > deadline_s:
            on_stall(f"digitizer: no new samples for {1e3 * (now - seen_t):.0f} ms "
                     f"(deadline {1e3 * deadline_s:.0f} ms)", now)
            return


# --------------------------------------------------------------------- conditioning

class Conditioner:
    """Volts → SI, AC-coupling inverse, latency alignment (see rig_setup)."""

    def __init__(self, labels, sensors, fs: float, ac_corner_hz: float):
        self.labels = list(labels)
        self.fs = float(fs)
        self.sens = np.array([sensors[l].sensitivity for l in self.labels])
        self.ac = [i for i, l in enumerate(self.labels) if sensors[l].coupling == "AC"]
        self.a = 1.0 / (1.0 + 2.0 * math.pi * ac_corner_hz / self.fs)
        self._x_prev = np.zeros(len(self.labels))
        self._y_prev = np.zeros(len(self.labels))
        self.delay = np.array([sensors[l].latency_s * self.fs for l in self.labels])
        # look-ahead held back: the largest latency plus the interpolation stencil
        self.hold = int(math.ceil(self.delay.max())) + 2 if self.delay.max() > 0 else 0
        self._buf: np.ndarray | None = None   # SI samples not yet emitted (+ 1 sample of history)
        self._buf_first = 0                   # counter of _buf[0]
        self._emitted = 0                     # counter of the next sample to emit

    @property
    def started(self) -> bool:
        """Whether any block went in (there is a tail to flush)."""
        return self._buf is not None

    @property
    def corner_hz(self) -> float:
        """The AC-coupling corner whose inverse is applied [Hz]."""
        return (1.0 / self.a - 1.0) * self.fs / (2 * math.pi)

    def to_si(self, volts: np.ndarray) -> np.ndarray:
        x = np.asarray(volts, dtype=np.float64) / self.sens
        if self.ac:
            a = self.a
            for j in self.ac:
                y = x[:, j]
                d = y / a
                d[1:] -= y[:-1]
                d[0] -= self._y_prev[j]
                out = self._x_prev[j] + np.cumsum(d)
                self._y_prev[j] = y[-1]
                self._x_prev[j] = out[-1]
                x[:, j] = out
        return x

    def push(self, first: int, volts: np.ndarray, final: bool = False) -> tuple[int, np.ndarray]:
        """Feed one block; returns (first_counter, SI array) ready to record
        (possibly empty), holding back the look-ahead the latency needs."""
        x = self.to_si(volts) if len(volts) else np.zeros((0, len(self.labels)))
        if self._buf is None:
            self._buf, self._buf_first, self._emitted = x, int(first), int(first)
        else:
            self._buf = np.vstack([self._buf, x])
        buf = self._buf
        end = self._buf_first + len(buf)          # next counter to come
        upto = end if final else end - self.hold
        n = upto - self._emitted
        if n <= 0:
            return self._emitted, np.zeros((0, len(self.labels)))
        i0 = self._emitted - self._buf_first
        idx = np.arange(i0, i0 + n)
        out = buf[i0:i0 + n].copy()
        last = len(buf) - 1
        for j, d in enumerate(self.delay):
            if d <= 0:
                continue
            out[:, j] = _lagrange4(buf[:, j], idx + d, last)
        first_out = self._emitted
        self._emitted = upto
        keep_from = max(0, (self._emitted - self._buf_first) - 2)
        self._buf = buf[keep_from:]
        self._buf_first += keep_from
        return first_out, out


def _lagrange4(y, t, last):
    """y at fractional positions t (4-point Lagrange; clamped at the ends)."""
    t = np.clip(t, 0, last)
    i = np.clip(np.floor(t).astype(int), 1, max(1, last - 2))
    u = t - i
    ym1 = y[np.clip(i - 1, 0, last)]
    y0 = y[np.clip(i, 0, last)]
    y1 = y[np.clip(i + 1, 0, last)]
    y2 = y[np.clip(i + 2, 0, last)]
    return (-u * (u - 1) * (u - 2) / 6 * ym1 + (u + 1) * (u - 1) * (u - 2) / 2 * y0
            - (u + 1) * u * (u - 2) / 2 * y1 + (u + 1) * u * (u - 1) / 6 * y2)


def limit_view(labels, sensors, conditioner, blk):
    """What the watchdog checks in one digitizer block, and the conditioned block.

    Returns ``(data, overload, si_first, si)``: ``data`` maps every channel
    to its samples in SI units -- DC-coupled inputs straight from the block
    (volts / sensitivity, no look-ahead wait), AC-coupled ones (force,
    acceleration) from the conditioner, whose inverse of the AC coupling
    gives the true level -- ``overload`` the block's flags by channel, and
    ``(si_first, si)`` the conditioner's output to record."""
    volts = np.asarray(blk.data, dtype=np.float64)
    ovl = {labels[i]: bool(blk.overload[ch]) for i, ch in enumerate(blk.channels)}
    data = {l: volts[:, i] / sensors[l].sensitivity for i, l in enumerate(labels)
            if sensors[l].coupling == "DC"}
    si_first, si = conditioner.push(int(blk.first_sample), volts)
    for i, l in enumerate(labels):
        if sensors[l].coupling == "AC" and len(si):
            data[l] = si[:, i]
    return data, ovl, si_first, si


@dataclass
class Fed:
    """One block after the block path."""

    broken: str | None        # the watchdog's message for a broken limit
    overload: dict[str, bool]
    first: int                # counter of si[0]
    si: np.ndarray            # conditioned samples ready to record (possibly none)


class BlockPath:
    """Every digitizer block of a run or a check goes through :meth:`feed`:
    converted to SI and checked by the watchdog on every channel."""

    def __init__(self, labels, sensors, conditioner: Conditioner, watchdog: Watchdog):
        self.labels = list(labels)
        self.sensors = sensors
        self.conditioner = conditioner
        self.watchdog = watchdog

    def feed(self, blk) -> Fed:
        labels = [blk.labels.get(ch, f"ch{ch}") for ch in blk.channels]
        if labels != self.labels:
            raise RuntimeError(f"digitizer channels changed: {labels} != {self.labels}")
        data, ovl, si_first, si = limit_view(self.labels, self.sensors, self.conditioner, blk)
        return Fed(self.watchdog.check_block(data, ovl), ovl, si_first, si)

    def flush(self, next_counter: int) -> tuple[int, np.ndarray]:
        """The conditioner's held-back tail, once the stream has ended."""
        if not self.conditioner.started:
            return next_counter, np.zeros((0, len(self.labels)))
        return self.conditioner.push(next_counter, np.zeros((0, len(self.labels))), final=True)


class Ring:
    """The last ``capacity`` conditioned samples of every channel."""

    def __init__(self, labels, capacity: int):
        self.labels = list(labels)
        self.cap = int(capacity)
        self.data = np.zeros((self.cap, len(self.labels)))
        self.end: int | None = None        # counter after the newest sample
        self.cond = threading.Condition()

    def append(self, first: int, x: np.ndarray) -> None:
        n = len(x)
        if n == 0:
            return
        with self.cond:
            if n >= self.cap:
                x, first, n = x[-self.cap:], first + n - self.cap, self.cap
            pos = first % self.cap
            k = min(n, self.cap - pos)
            self.data[pos:pos + k] = x[:k]
            if k < n:
                self.data[:n - k] = x[k:]
            self.end = first + n
            self.cond.notify_all()

    def window(self, c0: int, c1: int, label: str) -> np.ndarray | None:
        with self.cond:
            if self.end is None or c1 > self.end or c0 < self.end - self.cap or c1 <= c0:
                return None
            j = self.labels.index(label)
            idx = np.arange(c0, c1) % self.cap
            return self.data[idx, j].copy()


# --------------------------------------------------------------------- the run's thread

class Host(Protocol):
    """What the acquisition thread needs of the run it serves."""

    @property
    def tripped(self) -> bool: ...

    def trip(self, kind: str, message: str, status: int, *, ramp_s: float | None,
             t_detect: float | None = None) -> Any: ...

    def fault(self, message: str, t_detect: float | None = None) -> Any: ...

    def event(self, kind: str, message: str, sample: int | None = None) -> None: ...

    def record(self, block: Block) -> None:
        """Hand a block to the run file (may raise StreamError)."""


class Acquisition(threading.Thread):
    """Fetches blocks until stopped or the stream ends (module docstring)."""

    def __init__(self, host: Host, digitizer, block: int, path: BlockPath, ring: Ring):
        super().__init__(name="acquisition", daemon=True)
        self.host = host
        self.digitizer = digitizer
        self.block = int(block)
        self.path = path
        self.ring = ring
        self.stop_flag = threading.Event()
        self.next_counter = 0        # acquisition counter after the last fetched block
        self.started_evt = threading.Event()
        self.error: BaseException | None = None
        self.blocks = 0
        #: time.monotonic() of the last block received (the stall watch reads it)
        self.last_block_t = time.monotonic()

    def run(self) -> None:
        dig = self.digitizer
        try:
            dig.FETCH_MARGIN_S = FETCH_MARGIN_S
        except Exception:
            pass
        self.last_block_t = time.monotonic()
        try:
            while not self.stop_flag.is_set():
                blk = dig.fetch(self.block)
                self.last_block_t = time.monotonic()
                self._handle(blk)
                if blk.end:
                    break
        except RigError as exc:
            if not self.stop_flag.is_set():
                self.error = exc
                self.host.fault(f"digitizer: {exc}")
        except BaseException as exc:     # never die silently: the drive must stop
            self.error = exc
            self.host.trip("internal", f"acquisition failed: {type(exc).__name__}: {exc}",
                           EXIT_INTERNAL, ramp_s=None)
        finally:
            self.started_evt.set()
            try:
                first, si = self.path.flush(self.next_counter)
                self._emit(first, si, {})
            except Exception:
                pass

    def _handle(self, blk) -> None:
        self.blocks += 1
        # Watchdog first, on the block as it arrived (SI, before alignment).
        first = int(blk.first_sample)
        fed = self.path.feed(blk)
        self.next_counter = blk.next_sample
        if fed.broken and not self.host.tripped:
            self.host.trip("limit", fed.broken, EXIT_LIMIT, ramp_s=LIMIT_RAMP_S)
        if blk.gap:
            self.host.event("gap", f"digitizer samples missing before {first}: {blk.gap}")
        if blk.overrun:
            self.host.event("overrun", f"digitizer buffer overrun before sample {first}")
        self._emit(fed.first, fed.si, fed.overload)
        self.started_evt.set()

    def _emit(self, first: int, si: np.ndarray, ovl: dict[str, bool]) -> None:
        if len(si) == 0:
            return
        self.ring.append(first, si)
        labels = self.path.labels
        block = Block(first, {l: si[:, i].astype(np.float32) for i, l in enumerate(labels)},
                      dict(ovl))
        try:
            self.host.record(block)
        except StreamError as exc:
            self.host.trip("stream", str(exc), EXIT_STREAM, ramp_s=LIMIT_RAMP_S)
