"""The run engine: acquisition thread, watchdog on every block, plan execution.

Threads
-------
* **acquisition** (:class:`Acquisition`): fetches digitizer blocks without
  pause, converts them to SI and conditions them (:class:`Conditioner`),
  checks EVERY block against the abort limits (:class:`~rigctl.safety.Watchdog`,
  through :func:`limit_view`, which ``rigctl check`` uses too) and trips
  the shutdown at once on a broken limit, then hands the block to the
  run-file writer and to a ring buffer the controller reads.
* **stall watch**: no new block within
  :func:`~rigctl.safety.stall_deadline_s` is a digitizer fault (a hung
  ``FETC?`` would otherwise block for its whole timeout, blind).
* **monitor**: polls the amplifier (latched fault), the laser head (out of
  range / alarm) and the generator (heartbeat) every ``MONITOR_PERIOD_S``
  with a ``POLL_TIMEOUT_S`` reply timeout, and once more after the plan.
* **plan** (:meth:`Engine.run_plan`, in a worker thread): sets the
  generator, waits on the acquisition's sample counter (so ``--fast`` and
  real time behave alike), runs level control, marks segments.
* the main thread only waits, and handles the signals: Ctrl-C (once: ramp
  down and finish; twice: output off at once), SIGTERM and SIGHUP (as the
  first Ctrl-C, with a short ramp; exit 143 / 129).

A driver exception in any thread trips the shutdown as an instrument
fault.  Whatever happened, the file is closed (complete only after a clean
end) and the engine returns an exit status of :data:`rigctl.safety.EXIT`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from identify.runfile import ChannelSpec

from .blocks import Block
from .drivers import RigError
from .level import (LevelNotReachable, SineLevelController, SweepTracker, db, rms, tone,
                    whole_cycles)
from .safety import (DRIVE_OFF_DEADLINE_S, EXIT_FAULT, EXIT_INTERNAL, EXIT_INTERRUPT,
                     EXIT_LEVEL, EXIT_LIMIT, EXIT_OK, EXIT_STREAM, INTERRUPT_RAMP_S, LIMIT_RAMP_S,
                     SIGNAL_RAMP_S, SIGNAL_STATUS, Shutdown, Watchdog, stall_deadline_s)
from .stream import RunWriter, StreamError

__all__ = ["Conditioner", "Acquisition", "Engine", "Aborted", "MONITOR_PERIOD_S", "limit_view"]

MONITOR_PERIOD_S = 0.1
#: Reply timeout of the monitor's polls [s]: a healthy instrument answers a
#: status query in a few ms (the serial ones in < 20 ms), so an instrument
#: silent this long is taken as hung (0.5 s gave false faults with the
#: simulated rig on a heavily loaded PC).
POLL_TIMEOUT_S = 1.0
#: The generator's heartbeat runs when the plan has not used it for this long [s].
GEN_IDLE_S = 0.3
#: How often the stall watch looks at the acquisition's last block [s].
STALL_POLL_S = 0.01
#: Longest interval between two stall-watch polls counted as observed [s].
STALL_GAP_CAP_S = 0.05
#: Reply margin of a FETC? beyond the block's own duration [s]: the stall
#: watch, not this timeout, detects a digitizer that stopped; a short one
#: just frees the acquisition thread soon after.
FETCH_MARGIN_S = 0.3
#: Ring buffer of conditioned samples the controller reads [s].
RING_S = 20.0
#: Steps of an amplitude ramp (one per block): switching on, off and level steps.
RAMP_STEPS = 10


class Aborted(Exception):
    """The plan stops because the shutdown tripped."""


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
        self._buf = None            # SI samples not yet emitted (+ 1 sample of history)
        self._buf_first = None      # counter of _buf[0]
        self._emitted = None        # counter of the next sample to emit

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

    def push(self, first: int, volts: np.ndarray, final: bool = False):
        """Feed one block; returns (first_counter, SI array) ready to record
        (possibly empty), holding back the look-ahead the latency needs."""
        x = self.to_si(volts) if len(volts) else np.zeros((0, len(self.labels)))
        if self._buf is None:
            self._buf, self._buf_first, self._emitted = x, int(first), int(first)
        else:
            self._buf = np.vstack([self._buf, x])
        end = self._buf_first + len(self._buf)          # next counter to come
        upto = end if final else end - self.hold
        n = upto - self._emitted
        if n <= 0:
            return self._emitted, np.zeros((0, len(self.labels)))
        i0 = self._emitted - self._buf_first
        idx = np.arange(i0, i0 + n)
        out = self._buf[i0:i0 + n].copy()
        last = len(self._buf) - 1
        for j, d in enumerate(self.delay):
            if d <= 0:
                continue
            out[:, j] = _lagrange4(self._buf[:, j], idx + d, last)
        first_out = self._emitted
        self._emitted = upto
        keep_from = max(0, (self._emitted - self._buf_first) - 2)
        self._buf = self._buf[keep_from:]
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
    ``(si_first, si)`` the conditioner's output to record.  ``rigctl run``
    and ``rigctl check`` both go through here, so both check every limit on
    every channel."""
    volts = np.asarray(blk.data, dtype=np.float64)
    ovl = {labels[i]: bool(blk.overload[ch]) for i, ch in enumerate(blk.channels)}
    data = {l: volts[:, i] / sensors[l].sensitivity for i, l in enumerate(labels)
            if sensors[l].coupling == "DC"}
    si_first, si = conditioner.push(int(blk.first_sample), volts)
    for i, l in enumerate(labels):
        if sensors[l].coupling == "AC" and len(si):
            data[l] = si[:, i]
    return data, ovl, si_first, si


class Ring:
    """The last ``capacity`` conditioned samples of every channel."""

    def __init__(self, labels, capacity: int):
        self.labels = list(labels)
        self.cap = int(capacity)
        self.data = np.zeros((self.cap, len(self.labels)))
        self.end = None              # counter after the newest sample
        self.cond = threading.Condition()

    def append(self, first: int, x: np.ndarray):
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


# --------------------------------------------------------------------- acquisition

class Acquisition(threading.Thread):
    def __init__(self, engine: "Engine"):
        super().__init__(name="acquisition", daemon=True)
        self.e = engine
        self.stop_flag = threading.Event()
        self.next_counter = 0        # acquisition counter after the last fetched block
        self.started_evt = threading.Event()
        self.error: BaseException | None = None
        self.blocks = 0
        #: time.monotonic() of the last block received (the stall watch reads it)
        self.last_block_t = time.monotonic()

    def run(self):
        e = self.e
        dig = e.rig.digitizer
        try:
            dig.FETCH_MARGIN_S = FETCH_MARGIN_S
        except Exception:
            pass
        self.last_block_t = time.monotonic()
        try:
            while not self.stop_flag.is_set():
                blk = dig.fetch(e.block)
                self.last_block_t = time.monotonic()
                self._handle(blk)
                if blk.end:
                    break
        except RigError as exc:
            if not self.stop_flag.is_set():
                self.error = exc
                e.fault(f"digitizer: {exc}")
        except BaseException as exc:     # never die silently: the drive must stop
            self.error = exc
            e.trip("internal", f"acquisition failed: {type(exc).__name__}: {exc}", EXIT_INTERNAL,
                   ramp_s=None)
        finally:
            self.started_evt.set()
            try:
                self._flush_tail()
            except Exception:
                pass

    def _handle(self, blk):
        e = self.e
        labels = [blk.labels.get(ch, f"ch{ch}") for ch in blk.channels]
        if labels != e.labels:
            raise RuntimeError(f"digitizer channels changed: {labels} != {e.labels}")
        self.blocks += 1
        # Watchdog first, on the block as it arrived (SI, before alignment).
        first = int(blk.first_sample)
        quick, ovl, si_first, si = limit_view(e.labels, e.sensors, e.conditioner, blk)
        broken = e.watchdog.check_block(quick, ovl)
        self.next_counter = blk.next_sample
        if broken and not e.shutdown.tripped:
            e.trip("limit", broken, EXIT_LIMIT, ramp_s=LIMIT_RAMP_S)
        if blk.gap:
            e.event("gap", f"digitizer samples missing before {first}: {blk.gap}")
        if blk.overrun:
            e.event("overrun", f"digitizer buffer overrun before sample {first}")
        self._emit(si_first, si, ovl, blk)
        self.started_evt.set()

    def _emit(self, first, si, ovl, blk=None):
        e = self.e
        if len(si) == 0:
            return
        e.ring.append(first, si)
        block = Block(first, {l: si[:, i].astype(np.float32) for i, l in enumerate(e.labels)},
                      dict(ovl))
        try:
            e.writer.put(block)
        except StreamError as exc:
            e.trip("stream", str(exc), EXIT_STREAM, ramp_s=LIMIT_RAMP_S)

    def _flush_tail(self):
        e = self.e
        if e.conditioner._buf is None:
            return
        first, si = e.conditioner.push(self.next_counter, np.zeros((0, len(e.labels))),
                                       final=True)
        self._emit(first, si, {})


class _Tolerant:
    """A text stream whose writes may fail (the terminal is gone): the
    failure is swallowed, so that finishing the run and the exit status do
    not depend on a terminal nobody reads any more."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        try:
            return self._stream.write(text)
        except (OSError, ValueError):
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except (OSError, ValueError):
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


def tolerate_lost_terminal():
    import sys
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, _Tolerant):
            setattr(sys, name, _Tolerant(stream))


def _with_timeout(dev, timeout_s, fn):
    """``fn(dev)`` with the device's reply timeout shortened for this transaction."""
    lock = getattr(dev, "_lock", None)
    adapter = getattr(dev, "adapter", None)
    if lock is None or adapter is None or adapter.timeout_s <= timeout_s:
        return fn(dev)
    with lock:
        old = adapter.timeout_s
        adapter.timeout_s = min(old, timeout_s)
        try:
            return fn(dev)
        finally:
            try:
                adapter.timeout_s = old
            except Exception:
                pass


# --------------------------------------------------------------------- engine

@dataclass
class SegmentResult:
    index: int
    kind: str
    frequency_hz: float
    target: float
    achieved: float
    drive_vpp: float
    first: int
    last: int


class Engine:
    """One run of one plan on a connected, configured :class:`~rigctl.rig_setup.Rig`."""

    def __init__(self, rig, plan, out_path, *, fs: float, block: int, ac_corner_hz: float,
                 printer=None, mode="w-", rest_reference: bool = True):
        self.rig = rig
        self.plan = plan
        self.fs = float(fs)
        self.block = int(block)
        self.out_path = out_path
        self._printer = printer or (lambda s: print(s, flush=True))
        self.labels = [l for l, _ in sorted(rig.channel_map.items(), key=lambda kv: kv[1])]
        self.sensors = rig.sensors
        self.conditioner = Conditioner(self.labels, self.sensors, self.fs, ac_corner_hz)
        self.ring = Ring(self.labels, int(RING_S * self.fs))
        self.watchdog = Watchdog(plan.limits)
        self.drive_vpp = 0.0
        self.shutdown = Shutdown(rig, log=lambda m: self.print(f"# {m}"),
                                 drive_vpp=lambda: self.drive_vpp)
        self.results: list[SegmentResult] = []
        self.interrupts = 0
        self._mode = mode
        self.writer = None
        self.acq = None
        self.t_detect = None
        self.status = None
        # the controller stays 5 % inside the drive-voltage abort limit
        self.max_drive_vpp = min(10.0, 0.95 * 2.0 * float(plan.limits.drive_voltage_v))
        self._gen_lock = threading.Lock()
        self.monitor_stop = threading.Event()
        self.stall_deadline_s = stall_deadline_s(self.block, self.fs)
        #: time.monotonic() of the plan's last generator command that answered
        self.gen_last_ok = -math.inf
        # trips are timed on the monotonic clock, run-file events on the wall clock
        self._mono_to_wall = time.time() - time.monotonic()

    def print(self, text):
        # a closed terminal (SIGHUP, dropped SSH) must not stop the shutdown
        try:
            self._printer(text)
        except (OSError, ValueError):
            pass

    # ------------------------------------------------------------ helpers

    def channel_specs(self):
        specs = []
        for l in self.labels:
            c = self.sensors[l]
            attrs = {"input": int(self.rig.channel_map[l]), "coupling": c.coupling,
                     "iepe": bool(c.iepe), "latency_corrected_s": float(c.latency_s)}
            if c.coupling == "AC":
                attrs["ac_corrected_hz"] = float(self.conditioner_corner)
            specs.append(ChannelSpec(name=l, quantity=c.quantity, units=c.units, dtype="f4",
                                     sensitivity=c.sensitivity, sensitivity_units=c.sensitivity_units,
                                     range=c.range_v / c.sensitivity, attrs=attrs))
        return specs

    @property
    def conditioner_corner(self):
        a = self.conditioner.a
        return (1.0 / a - 1.0) * self.fs / (2 * math.pi)

    def now_s(self) -> float:
        return (self.acq.next_counter if self.acq else 0) / self.fs

    def event(self, kind, message, sample=None):
        try:
            if self.writer is not None:
                self.writer.event(kind, message, sample=sample)
        except Exception:
            pass

    def event_at(self, kind, message, t_mono):
        """Record an event stamped at ``t_mono`` (time.monotonic()), not when queued."""
        try:
            if self.writer is not None:
                self.writer.event(kind, message, time_s=t_mono + self._mono_to_wall)
        except Exception:
            pass

    def trip(self, kind, message, status, *, ramp_s, t_detect=None):
        """Stop the run: make the rig safe and record the detection, each
        shutdown step and the latency (module docstring of rigctl.safety)."""
        t_detect = time.monotonic() if t_detect is None else t_detect
        t = self.shutdown.request(kind, message, status, ramp_s=ramp_s, t_detect=t_detect)
        ev_kind = kind if kind != "internal" else "error"
        if t.t_detect != t_detect or t.message != message:
            # a later trip: the run is already stopping; still on record
            if kind != "interrupt":
                self.event_at(ev_kind, f"{message} (while stopping after {t.kind})", t_detect)
            return t
        if self.t_detect is None:
            self.t_detect = t.t_detect
        self.drive_vpp = 0.0
        self.event_at(ev_kind, message, t.t_detect)
        # the 100 ms promise includes a limit's 40 ms ramp; the operator's
        # Ctrl-C asks for a gentler one, on top
        deadline = DRIVE_OFF_DEADLINE_S
        if ramp_s and ramp_s > LIMIT_RAMP_S:
            deadline += ramp_s
        self.record_shutdown(t.steps, t.t_detect, f"{kind} detected", deadline)
        return t

    def record_shutdown(self, steps, t0, why, deadline_s=DRIVE_OFF_DEADLINE_S):
        """One ``shutdown_step`` event per step (at its completion) and an
        ``output_off`` event at the moment the drive was off, with the latency."""
        rows = [(st.t_done, "shutdown_step", st.text(t0)) for st in steps]
        done = [st for st in steps if st.ok and st.what in ("generator output off",
                                                             "amplifier disabled")]
        if done:
            first = min(done, key=lambda st: st.t_done)
            lat = first.t_done - t0
            verdict = "within" if lat <= deadline_s else "OVER"
            rows.append((first.t_done, "output_off",
                         f"drive off {1e3 * lat:.1f} ms after {why} ({verdict} "
                         f"{1e3 * deadline_s:.0f} ms): {first.text(t0)}; "
                         f"{len(steps)} shutdown step(s)"))
        else:
            rows.append((time.monotonic(), "output_off", f"drive NOT confirmed off after {why}: "
                         + "; ".join(st.text(t0) for st in steps)))
        # in time order (the two instruments were told in parallel)
        for t, kind, msg in sorted(rows, key=lambda r: r[0]):
            self.event_at(kind, msg, t)

    def _stream_error(self, message):
        # called in the writer thread: trip from another thread (the trip
        # writes events through the writer's queue)
        threading.Thread(target=self.trip, args=("stream", message, EXIT_STREAM),
                         kwargs={"ramp_s": LIMIT_RAMP_S}, daemon=True).start()

    def fault(self, message, t_detect=None):
        return self.trip("fault", message, EXIT_FAULT, ramp_s=None, t_detect=t_detect)

    def check(self):
        if self.shutdown.tripped:
            raise Aborted(self.shutdown.trip.message)

    def wait_counter(self, counter: int):
        """Block until the acquisition has passed ``counter`` (or a trip)."""
        while True:
            self.check()
            if self.ring.end is not None and self.ring.end >= counter:
                return
            if not self.acq.is_alive():
                self.check()
                raise Aborted("acquisition stopped")
            with self.ring.cond:
                self.ring.cond.wait(0.05)

    def effective_counter(self) -> int:
        """A counter from which a generator change just made is surely in effect."""
        return int(self.acq.next_counter + 2 * self.block + self.conditioner.hold)

    def gen(self, fn, *args):
        """Run a generator command from the plan thread (a fault trips)."""
        self.check()
        try:
            with self._gen_lock:
                out = fn(*args)
            self.gen_last_ok = time.monotonic()
            return out
        except RigError as exc:
            self.fault(f"generator: {exc}")
            raise Aborted(str(exc)) from None

    def set_amplitude(self, vpp):
        vpp = float(min(max(vpp, 1e-3), self.max_drive_vpp))
        g = self.rig.generator

        def _set():
            g.amplitude = vpp
        self.gen(_set)
        self.drive_vpp = vpp
        return vpp

    def wait_blocks(self, n: int = 1):
        """Let ``n`` more blocks be acquired (paces ramps in real time and --fast alike)."""
        target = self.acq.next_counter + n * self.block
        while self.acq.next_counter < target:
            self.check()
            if not self.acq.is_alive():
                raise Aborted("acquisition stopped")
            with self.ring.cond:
                self.ring.cond.wait(0.05)

    def ramp_to(self, vpp, steps: int = RAMP_STEPS):
        """Change the amplitude in ``steps`` steps, one per block (no shock)."""
        a0 = self.drive_vpp
        vpp = float(min(max(vpp, 1e-3), self.max_drive_vpp))
        if a0 > 0 and abs(vpp - a0) <= 0.1 * max(a0, vpp):
            steps = 1
        for k in range(1, steps + 1):
            self.set_amplitude(a0 + (vpp - a0) * k / steps)
            if k < steps:
                self.wait_blocks(1)
        return self.drive_vpp

    def drive_on(self, configure, vpp):
        """Configure the waveform at the smallest amplitude, output on, ramp up."""
        g = self.rig.generator
        self.gen(lambda: configure(1e-3))
        self.drive_vpp = 1e-3
        self.gen(g.output_on)
        return self.ramp_to(vpp)

    def drive_off(self):
        g = self.rig.generator
        if self.drive_vpp > 1e-3:
            self.ramp_to(1e-3)
        self.gen(g.output_off)
        self.drive_vpp = 0.0

    def status_line(self, seg_no, n_segs, text):
        self.print(f"[{self.now_s():8.2f} s] seg {seg_no + 1}/{n_segs} {text}")

    # ------------------------------------------------------------ monitor thread

    def _monitor(self):
        """Poll the amplifier (latched fault), the laser head (status) and the
        generator (a heartbeat: it may have nothing to do during a dwell, and
        a hung generator must not go unnoticed), each with a
        ``POLL_TIMEOUT_S`` reply timeout; once more after the stop is asked for, so an instrument that
        stops answering at the very end of the plan is caught before the exit
        status is decided."""
        rig = self.rig
        polls = [("amplifier", rig.amplifier, self._poll_amplifier),
                 ("laser", rig.laser, self._poll_laser),
                 ("generator", rig.generator, self._heartbeat_generator)]
        while True:
            last = self.monitor_stop.wait(MONITOR_PERIOD_S)
            for name, dev, poll in polls:
                if self.shutdown.tripped:
                    return
                if dev is None:
                    continue
                if name == "generator" and time.monotonic() - self.gen_last_ok < GEN_IDLE_S:
                    # only while the plan leaves the generator alone (a dwell,
                    # a rest): a plan command that gets no reply is caught by
                    # its own timeout, and a sweep's once-per-block frequency
                    # steps must not wait for a heartbeat
                    continue
                try:
                    problem = _with_timeout(dev, POLL_TIMEOUT_S, poll)
                except RigError as exc:
                    problem = f"{name}: {exc}"
                if problem:
                    self.fault(problem)
                    return
            if last:
                return

    def _instrument_problem(self) -> str | None:
        """One status poll of the amplifier and the laser head now."""
        for name, dev, poll in (("amplifier", self.rig.amplifier, self._poll_amplifier),
                                ("laser", self.rig.laser, self._poll_laser)):
            if dev is None:
                continue
            try:
                problem = _with_timeout(dev, POLL_TIMEOUT_S, poll)
            except RigError as exc:
                problem = f"{name}: {exc}"
            if problem:
                return problem
        return None

    @staticmethod
    def _heartbeat_generator(gen):
        gen.wait_complete()
        return None

    @staticmethod
    def _poll_amplifier(amp):
        st = amp.status()
        return f"amplifier tripped: {st.fault}" if st.fault else None

    @staticmethod
    def _poll_laser(laser):
        s = laser.status()
        return f"laser head status {s}" if s != "OK" else None

    def _stall_watch(self):
        """No new digitizer block within the stall deadline is a fault: the
        limits cannot be checked without samples (the fetch itself may hang
        for its whole timeout)."""
        acq = self.acq
        prev = time.monotonic()
        seen_t = acq.last_block_t
        quiet = 0.0
        while not self.monitor_stop.wait(STALL_POLL_S):
            if self.shutdown.tripped or acq.stop_flag.is_set() or not acq.is_alive():
                return
            now = time.monotonic()
            if acq.last_block_t != seen_t:
                seen_t = acq.last_block_t
                quiet = now - seen_t
            else:
                # Time this thread itself did not run (the whole process
                # descheduled on a busy machine) is not counted: the
                # digitizer was not seen to stall then.
                quiet += min(now - prev, STALL_GAP_CAP_S)
            prev = now
            if quiet > self.stall_deadline_s:
                self.fault(f"digitizer: no new samples for {1e3 * (now - seen_t):.0f} ms "
                           f"(deadline {1e3 * self.stall_deadline_s:.0f} ms)", t_detect=now)
                return

    # ------------------------------------------------------------ the run

    def run(self, metadata: dict | None = None) -> int:
        """Execute the plan; returns the exit status.  Never leaves the drive on."""
        import signal

        meta = metadata or {}
        in_main = threading.current_thread() is threading.main_thread()
        old_handlers = {}

        def on_signal(signum, frame):
            t_sig = time.monotonic()
            self.interrupts += 1
            name = signal.Signals(signum).name
            if signum == signal.SIGHUP:
                tolerate_lost_terminal()
            if self.interrupts == 1:
                if signum == signal.SIGINT:
                    self.print("# Ctrl-C: ramping down and finishing the file "
                               "(Ctrl-C again: output off now)")
                    args = ("interrupt", "interrupted by the operator", EXIT_INTERRUPT)
                    ramp = INTERRUPT_RAMP_S
                else:
                    self.print(f"# {name}: ramping down, output off, finishing the file")
                    args = ("interrupt", f"{name}: terminated by a signal", SIGNAL_STATUS[signum])
                    ramp = SIGNAL_RAMP_S
                threading.Thread(target=self.trip, args=args,
                                 kwargs={"ramp_s": ramp, "t_detect": t_sig}, daemon=True).start()
            else:
                what = "second Ctrl-C" if signum == signal.SIGINT else f"{name} while stopping"
                self.print(f"# {what}: output off now")
                n0 = len(self.shutdown.steps)
                self.shutdown.make_safe(ramp_s=None)
                self.event_at("interrupt", f"{what}: output off at once", t_sig)
                self.record_shutdown(self.shutdown.steps[n0:], t_sig, what)

        if in_main:
            # installed first: from here on a signal can only stop the run safely
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                old_handlers[sig] = signal.signal(sig, on_signal)
        try:
            return self._run(meta)
        finally:
            for sig, h in old_handlers.items():
                signal.signal(sig, h)

    def _run(self, meta) -> int:
        rig, plan = self.rig, self.plan
        self.writer = RunWriter(self.out_path, self.channel_specs(), sample_rate_hz=self.fs,
                                plan=plan.to_dict(), instruments=meta.get("instruments"),
                                sensors=meta.get("sensors"), arm_length_m=plan.arm_length_m,
                                mode=self._mode, first_sample=None,
                                on_error=self._stream_error)
        self.writer.start()
        # during the run every command to these gets the monitor's reply
        # timeout: a hung instrument is a fault after POLL_TIMEOUT_S, whoever asked
        for dev in (rig.generator, rig.amplifier, rig.laser):
            try:
                if dev is not None and dev.timeout_s > POLL_TIMEOUT_S:
                    dev.timeout_s = POLL_TIMEOUT_S
            except Exception:
                pass
        self.acq = Acquisition(self)
        try:
            rig.digitizer.start()
        except RigError as exc:
            self.fault(f"digitizer: cannot start the acquisition: {exc}")
            self.summary = self.writer.close(complete=False, raise_on_error=False)
            self.status = EXIT_FAULT
            return EXIT_FAULT
        self.acq.start()
        self.acq.started_evt.wait(10)
        mon = threading.Thread(target=self._monitor, name="monitor", daemon=True)
        mon.start()
        stall = threading.Thread(target=self._stall_watch, name="stall-watch", daemon=True)
        stall.start()

        done = threading.Event()
        outcome = {}

        def worker():
            try:
                self.run_plan()
                outcome["status"] = EXIT_OK
            except Aborted:
                pass
            except LevelNotReachable as exc:
                # a level lost because the amplifier tripped (or the laser
                # failed) is that instrument's fault, whichever noticed first
                problem = self._instrument_problem()
                if problem:
                    self.fault(problem)
                else:
                    self.trip("level", str(exc), EXIT_LEVEL, ramp_s=LIMIT_RAMP_S)
            except BaseException as exc:
                self.trip("internal", f"{type(exc).__name__}: {exc}", EXIT_INTERNAL,
                          ramp_s=LIMIT_RAMP_S)
            finally:
                done.set()

        try:
            th = threading.Thread(target=worker, name="plan", daemon=True)
            th.start()
            # short waits: the main thread runs the signal handlers
            while not done.wait(0.02):
                pass
            # finishing: output off (also after a clean end), stop acquiring.
            # The plan's last rest has switched the drive off already; the
            # monitor's last poll comes first, so that the shutdown does not
            # find a driver busy and go to a second connection, which on a
            # serial port would steal the poll's reply (a false fault).
            if not self.shutdown.tripped:
                self.monitor_stop.set()
                mon.join(5)
            if not self.shutdown.tripped:
                t0 = time.monotonic()
                n0 = len(self.shutdown.steps)
                self.shutdown.make_safe(ramp_s=None)
                self.record_shutdown(self.shutdown.steps[n0:], t0, "end of plan")
                failed = self.shutdown.failed_steps()
                if failed:
                    self.fault("; ".join(f"{st.what.split()[0]}: did not answer at the end of "
                                         f"the plan: {st.detail}" for st in failed))
            else:
                self.shutdown.done.wait(5)
        finally:
            # the monitor polls once more, so a fault at the very end is not lost
            self.monitor_stop.set()
            mon.join(5)
            stall.join(1)
            if self.shutdown.tripped:
                self.shutdown.done.wait(5)
            self._stop_acquisition()
            complete = not self.shutdown.tripped
            status = EXIT_OK if complete else self.shutdown.trip.status
            try:
                summary = self.writer.close(complete=complete, raise_on_error=False)
                if summary.errors and status == EXIT_OK:
                    status = EXIT_STREAM
                    self.print(f"# run file errors: {'; '.join(summary.errors)}")
                self.summary = summary
            except Exception as exc:
                self.print(f"# closing the run file failed: {exc}")
                status = status or EXIT_STREAM
        self.status = status
        return status

    def _stop_acquisition(self):
        acq = self.acq
        if acq is None:
            return
        # let the last samples after the output went off reach the file
        target = acq.next_counter + self.block
        t_end = time.monotonic() + 1.0
        while acq.is_alive() and acq.next_counter < target and time.monotonic() < t_end:
            time.sleep(0.01)
        acq.stop_flag.set()
        try:
            self.rig.digitizer.abort()
        except Exception:
            pass
        acq.join(5)

    # ------------------------------------------------------------ plan execution

    def run_plan(self):
        plan = self.plan
        segs = plan.segments()
        rig = self.rig
        # rest reference: where the fin sits before any drive
        c0 = self.effective_counter()
        n_rest = max(int(0.2 * self.fs), self.block)
        self.wait_counter(c0 + n_rest)
        x = self.ring.window(c0, c0 + n_rest, "displacement") if "displacement" in self.labels else None
        if x is not None:
            self.watchdog.rest_position = float(np.mean(x))
        if rig.amplifier is not None:
            try:
                rig.amplifier.enable()
            except RigError as exc:
                self.fault(f"amplifier: {exc}")
                raise Aborted(str(exc))
            self.event("amplifier", f"enabled, gain {rig.amplifier_gain:g} V/V")
        self.print(f"# plan {plan.name or plan.kind}: {len(segs)} segments, about "
                   f"{plan.total_duration_s():.1f} s of drive; control channel "
                   f"{plan.control_channel} [{plan.level_units}]; drive limit "
                   f"{self.max_drive_vpp:g} Vpp")
        gain_guess = {}          # frequency -> level per Vpp from the previous level
        for seg in segs:
            self.check()
            if seg.kind == "sine":
                self._sine(seg, len(segs), gain_guess)
            elif seg.kind == "sweep":
                self._sweep(seg, len(segs))
            elif seg.kind == "random":
                self._random(seg, len(segs))
            self._rest(seg, len(segs))
        self.print(f"[{self.now_s():8.2f} s] plan complete")

    def _rest(self, seg, n_segs):
        self.drive_off()
        if seg.rest_s > 0:
            c = self.effective_counter()
            n = int(round(seg.rest_s * self.fs))
            self.writer.begin_segment(-1, "rest", sample=c)
            self.wait_counter(c + n)
            self.writer.end_segment(sample=c + n - 1)
            self.status_line(seg.index, n_segs, f"rest {seg.rest_s:g} s")

    def _measure_sine(self, f, n_meas, settle_n, control):
        c = self.effective_counter() + settle_n
        self.wait_counter(c + n_meas)
        x = self.ring.window(c, c + n_meas, control)
        d = self.ring.window(c, c + n_meas, "drive") if "drive" in self.labels else None
        a, _ = tone(x, self.fs, f)
        return a, (tone(d, self.fs, f)[0] if d is not None else math.nan)

    def _sine(self, seg, n_segs, gain_guess):
        plan, g = self.plan, self.rig.generator
        f, target, control = seg.frequency_hz, seg.level, plan.control_channel
        units = seg.level_units
        per = self.fs / f
        # measurement: whole cycles, at least 0.1 s and 2 cycles; settle 3 cycles / 0.1 s
        n_meas = whole_cycles(int(max(0.1 * self.fs, 2 * per)) + int(per), self.fs, f, 2)
        settle_n = int(max(0.1 * self.fs, 3 * per))
        gpv = gain_guess.get(f)
        init = (target / gpv) if gpv else 0.05
        ctl = SineLevelController(target, self.max_drive_vpp, initial_vpp=init)
        self.drive_on(lambda a: g.configure_sine(f, a), ctl.propose())
        self.event("drive", f"segment {seg.index}: sine {f:g} Hz, target {target:g} {units}")
        while True:
            vpp = self.ramp_to(ctl.propose())
            level, drive_pk = self._measure_sine(f, n_meas, settle_n, control)
            ok = ctl.update(vpp, level)      # LevelNotReachable propagates
            self.status_line(seg.index, n_segs,
                             f"sine {f:g} Hz level {target:g} {units}: drive {vpp:.4g} Vpp -> "
                             f"{level:.4g} {units} ({ctl.error_db(level):+.2f} dB)"
                             + (" ok" if ok else ""))
            if level > 0:
                gain_guess[f] = level / vpp
            if ok:
                break
        self.event("level", f"segment {seg.index}: {level:.4g} {units} at {vpp:.4g} Vpp "
                            f"({ctl.error_db(level):+.2f} dB) after {ctl.iterations} step(s)")
        # settle at level, then the recorded dwell of whole cycles
        settle = int(round(seg.settle_s * self.fs))
        n_dwell = int(round(max(1, round(seg.duration_s * f)) * per))
        start = max(self.effective_counter(), (self.ring.end or 0)) + settle
        self.writer.begin_segment(seg.index, "sine", frequency_hz=f, target_level=target,
                                  level_units=units, sample=start)
        self.status_line(seg.index, n_segs, f"sine {f:g} Hz recording a {n_dwell / self.fs:.3g} s "
                                            f"dwell after {seg.settle_s:g} s settling")
        self.wait_counter(start + n_dwell)
        m0 = start + n_dwell - whole_cycles(min(n_dwell, self.ring.cap // 2), self.fs, f, 1)
        x = self.ring.window(m0, start + n_dwell, control)
        achieved, _ = tone(x, self.fs, f) if x is not None else (math.nan, 0)
        d = self.ring.window(m0, start + n_dwell, "drive") if "drive" in self.labels else None
        drive_pk = tone(d, self.fs, f)[0] if d is not None else math.nan
        self.writer.end_segment(achieved_level=achieved, sample=start + n_dwell - 1)
        err = db(achieved / target) if achieved > 0 else -math.inf
        self.event("segment_end", f"segment {seg.index}: sine {f:g} Hz, drive {vpp:.4g} Vpp "
                                  f"({drive_pk:.4g} V peak measured), achieved {achieved:.4g} "
                                  f"{units} ({err:+.2f} dB)")
        if abs(err) > ctl.tolerance_db:
            self.event("warning", f"segment {seg.index}: dwell level {err:+.2f} dB off target")
        self.results.append(SegmentResult(seg.index, "sine", f, target, achieved, vpp, start,
                                          start + n_dwell - 1))
        self.status_line(seg.index, n_segs,
                         f"sine {f:g} Hz dwell {n_dwell / self.fs:.3g} s: target {target:g} {units}, "
                         f"achieved {achieved:.4g} {units} ({err:+.2f} dB), drive {vpp:.4g} Vpp")

    def _sweep(self, seg, n_segs):
        plan, g = self.plan, self.rig.generator
        f0, f1, T = seg.frequency_hz, seg.stop_hz, seg.duration_s
        target, control, units = seg.level, plan.control_channel, seg.level_units
        # start: level control at the start frequency, as for a dwell
        per = self.fs / f0
        n_meas = whole_cycles(int(max(0.1 * self.fs, 2 * per)) + int(per), self.fs, f0, 2)
        ctl = SineLevelController(target, self.max_drive_vpp, initial_vpp=0.05)
        self.drive_on(lambda a: g.configure_sine(f0, a), ctl.propose())
        while True:
            vpp = self.ramp_to(ctl.propose())
            level, _ = self._measure_sine(f0, n_meas, int(max(0.1 * self.fs, 3 * per)), control)
            if ctl.update(vpp, level):
                break
        tracker = SweepTracker(target, self.max_drive_vpp, initial_vpp=vpp)
        start = self.effective_counter()
        n_total = int(round(T * self.fs))
        self.writer.begin_segment(seg.index, "sweep", frequency_hz=f0, target_level=target,
                                  level_units=units, sample=start)
        self.status_line(seg.index, n_segs, f"sweep {f0:g} -> {f1:g} Hz in {T:.1f} s at "
                                            f"{target:g} {units} (drive {vpp:.4g} Vpp)")
        tick = self.block
        c = start
        clipped_once = False
        last_print = start
        while c < start + n_total:
            # The step takes effect where the stream will be when it lands
            # (effective_counter), which may be ahead of the block last waited
            # for: scheduling by that sample keeps the drive on the sweep's
            # law instead of lagging it by the acquisition's lead.
            t = min(max(c, self.effective_counter()) - start, n_total) / self.fs
            f = f0 * (f1 / f0) ** (t / T)
            self.gen(lambda: setattr(g, "frequency", f))
            c_next = c + tick
            self.wait_counter(c_next)
            n_win = whole_cycles(max(tick, int(2 * self.fs / f)) + 1, self.fs, f, 1)
            x = self.ring.window(c_next - n_win, c_next, control)
            if x is not None and c_next - n_win >= start:
                level, _ = tone(x, self.fs, f)
                new = tracker.update(level)
                if abs(new - self.drive_vpp) > 1e-4:
                    self.set_amplitude(new)
                if tracker.clipping and not clipped_once:
                    clipped_once = True
                    self.event("warning", f"segment {seg.index}: drive at its limit "
                                          f"{self.max_drive_vpp:g} Vpp near {f:.1f} Hz; level "
                                          f"{level:.4g} {units} below target")
            if c_next - last_print >= 2.0 * self.fs:
                last_print = c_next
                self.status_line(seg.index, n_segs, f"sweep at {f:7.2f} Hz: level "
                                 f"{tracker.level:.4g} {units} (target {target:g}), drive "
                                 f"{self.drive_vpp:.4g} Vpp")
            c = c_next
        self.writer.end_segment(achieved_level=tracker.level, sample=start + n_total - 1)
        self.results.append(SegmentResult(seg.index, "sweep", f0, target, tracker.level,
                                          self.drive_vpp, start, start + n_total - 1))
        self.event("segment_end", f"segment {seg.index}: sweep {f0:g} -> {f1:g} Hz done")

    def _random(self, seg, n_segs):
        plan, g = self.plan, self.rig.generator
        lo, hi = seg.band_hz
        target, control, units = seg.level, plan.control_channel, seg.level_units
        ctl = SineLevelController(target, self.max_drive_vpp, initial_vpp=0.1, max_iterations=12)
        self.drive_on(lambda a: g.configure_noise(hi, a), ctl.propose())
        n_meas = int(max(1.0 * self.fs, 20 * self.fs / lo))
        from scipy.signal import butter, sosfiltfilt
        sos = butter(2, [lo / (self.fs / 2), min(0.99, hi / (self.fs / 2))], btype="band", output="sos")
        while True:
            vpp = self.ramp_to(ctl.propose())
            c = self.effective_counter() + int(0.2 * self.fs)
            self.wait_counter(c + n_meas)
            x = self.ring.window(c, c + n_meas, control)
            level = rms(sosfiltfilt(sos, x))
            ok = ctl.update(vpp, level)
            self.status_line(seg.index, n_segs, f"random {lo:g}-{hi:g} Hz level {target:g} {units}:"
                             f" drive {vpp:.4g} Vpp -> {level:.4g} ({ctl.error_db(level):+.2f} dB)")
            if ok:
                break
        start = self.effective_counter()
        n = int(round(seg.duration_s * self.fs))
        self.writer.begin_segment(seg.index, "random", target_level=target, level_units=units,
                                  sample=start)
        self.wait_counter(start + n)
        x = self.ring.window(start, start + n, control)
        achieved = rms(sosfiltfilt(sos, x)) if x is not None else math.nan
        self.writer.end_segment(achieved_level=achieved, sample=start + n - 1)
        self.results.append(SegmentResult(seg.index, "random", math.nan, target, achieved, vpp,
                                          start, start + n - 1))
        self.status_line(seg.index, n_segs, f"random {seg.duration_s:g} s: achieved {achieved:.4g} "
                                            f"{units} (target {target:g})")
