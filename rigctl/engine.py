"""The run engine: one plan on a connected, configured rig, start to end.

Threads
-------
* **acquisition** (:class:`rigctl.acquisition.Acquisition`): fetches
  digitizer blocks without pause, sends EVERY block through the block path
  (:class:`rigctl.acquisition.BlockPath`: conditioning and the watchdog,
  as ``rigctl check`` does) and trips the shutdown at once on a broken
  limit, then hands the block to the run-file writer and to a ring buffer
  the plan reads.
* **stall watch**: no new block within
  :func:`~rigctl.safety.stall_deadline_s` is a digitizer fault (a hung
  ``FETC?`` would otherwise block for its whole timeout, blind).
* **monitor**: polls the amplifier (latched fault), the laser head (out of
  range / alarm) and the generator (heartbeat) every ``MONITOR_PERIOD_S``
  with a ``POLL_TIMEOUT_S`` reply timeout, and once more after the plan.
* **plan** (:meth:`Engine.run_plan`, in a worker thread): rest reference,
  amplifier on, then for each segment the procedure registered for its
  kind (:mod:`rigctl.procedures`) and a rest.  Procedures wait on the
  acquisition's sample counter (so ``--fast`` and real time behave alike).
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
from typing import Any, Callable

import numpy as np

from identify.runfile import ChannelSpec

from .acquisition import Acquisition, BlockPath, Conditioner, Ring, watch_stall
from .blocks import Block
from .drivers import RigError
from .level import LevelNotReachable
from .procedures import SegmentResult, procedure_for
from .safety import (
    DRIVE_OFF_DEADLINE_S,
    DRIVE_OFF_STEPS,
    EXIT_FAULT,
    EXIT_INTERNAL,
    EXIT_INTERRUPT,
    EXIT_LEVEL,
    EXIT_OK,
    EXIT_STREAM,
    INTERRUPT_RAMP_S,
    LIMIT_RAMP_S,
    MIN_AMPLITUDE_VPP,
    SIGNAL_RAMP_S,
    SIGNAL_STATUS,
    Shutdown,
    Watchdog,
    ramp,
    stall_deadline_s,
)
from .stream import RunWriter, StreamError

__all__ = ["Engine", "Aborted", "MONITOR_PERIOD_S", "POLL_TIMEOUT_S", "tolerate_lost_terminal"]

MONITOR_PERIOD_S = 0.1
#: Reply timeout of the monitor's polls [s]: a healthy instrument answers a
#: status query in a few ms (the serial ones in < 20 ms), so an instrument
#: silent this long is taken as hung (0.5 s gave false faults with the
#: simulated rig on a heavily loaded PC).
POLL_TIMEOUT_S = 1.0
#: The generator's heartbeat runs when the plan has not used it for this long [s].
GEN_IDLE_S = 0.3
#: Ring buffer of conditioned samples the plan reads [s].
RING_S = 20.0
#: Steps of an amplitude ramp (one per block): switching on, off and level steps.
RAMP_STEPS = 10


class Aborted(Exception):
    """The plan stops because the shutdown tripped."""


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


def tolerate_lost_terminal() -> None:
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

def _heartbeat_generator(gen) -> str | None:
    gen.wait_complete()
    return None


def _poll_amplifier(amp) -> str | None:
    st = amp.status()
    return f"amplifier tripped: {st.fault}" if st.fault else None


def _poll_laser(laser) -> str | None:
    s = laser.status()
    return f"laser head status {s}" if s != "OK" else None


class Engine:
    """One run of one plan on a connected, configured :class:`~rigctl.rig_setup.Rig`.

    To the procedures it is a :class:`rigctl.procedures.RunContext`."""

    def __init__(self, rig, plan, out_path, *, fs: float, block: int, ac_corner_hz: float,
                 printer: Callable[[str], object] | None = None, mode: str = "w-",
                 rest_reference: bool = True):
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
        self.path = BlockPath(self.labels, self.sensors, self.conditioner, self.watchdog)
        self.drive_vpp = 0.0
        self.shutdown = Shutdown(rig, log=lambda m: self.print(f"# {m}"),
                                 drive_vpp=lambda: self.drive_vpp)
        self.results: list[SegmentResult] = []
        self.memory: dict[str, Any] = {}
        self.interrupts = 0
        self._mode = mode
        self._writer: RunWriter | None = None
        self._acq: Acquisition | None = None
        self.t_detect: float | None = None
        self.status: int | None = None
        self.summary: Any = None
        # the controller stays 5 % inside the drive-voltage abort limit
        self.max_drive_vpp = min(10.0, 0.95 * 2.0 * float(plan.limits.drive_voltage_v))
        self._gen_lock = threading.Lock()
        self.monitor_stop = threading.Event()
        self.stall_deadline_s = stall_deadline_s(self.block, self.fs)
        #: time.monotonic() of the plan's last generator command that answered
        self.gen_last_ok = -math.inf
        # trips are timed on the monotonic clock, run-file events on the wall clock
        self._mono_to_wall = time.time() - time.monotonic()

    def print(self, text: str) -> None:
        # a closed terminal (SIGHUP, dropped SSH) must not stop the shutdown
        try:
            self._printer(text)
        except (OSError, ValueError):
            pass

    @property
    def writer(self) -> RunWriter:
        if self._writer is None:
            raise RuntimeError("the run file is not open yet")
        return self._writer

    @property
    def acq(self) -> Acquisition:
        if self._acq is None:
            raise RuntimeError("the acquisition has not started")
        return self._acq

    # ------------------------------------------------------------ helpers

    def channel_specs(self) -> list[ChannelSpec]:
        specs = []
        for l in self.labels:
            c = self.sensors[l]
            attrs = {"input": int(self.rig.channel_map[l]), "coupling": c.coupling,
                     "iepe": bool(c.iepe), "latency_corrected_s": float(c.latency_s)}
            if c.coupling == "AC":
                attrs["ac_corrected_hz"] = float(self.conditioner.corner_hz)
            specs.append(ChannelSpec(name=l, quantity=c.quantity, units=c.units, dtype="f4",
                                     sensitivity=c.sensitivity, sensitivity_units=c.sensitivity_units,
                                     range=c.range_v / c.sensitivity, attrs=attrs))
        return specs

    def now_s(self) -> float:
        return (self._acq.next_counter if self._acq else 0) / self.fs

    def event(self, kind: str, message: str, sample: int | None = None) -> None:
        try:
            if self._writer is not None:
                self._writer.event(kind, message, sample=sample)
        except Exception:
            pass

    def event_at(self, kind: str, message: str, t_mono: float) -> None:
        """Record an event stamped at ``t_mono`` (time.monotonic()), not when queued."""
        try:
            if self._writer is not None:
                self._writer.event(kind, message, time_s=t_mono + self._mono_to_wall)
        except Exception:
            pass

    def record(self, block: Block) -> None:
        """The acquisition's block to the run file (StreamError propagates)."""
        self.writer.put(block)

    @property
    def tripped(self) -> bool:
        return self.shutdown.tripped

    def trip(self, kind: str, message: str, status: int, *, ramp_s: float | None,
             t_detect: float | None = None):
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
        done = [st for st in steps if st.ok and st.what in DRIVE_OFF_STEPS]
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

    def check(self) -> None:
        trip = self.shutdown.trip
        if trip is not None:
            raise Aborted(trip.message)

    def wait_counter(self, counter: int) -> None:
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

    def gen(self, fn: Callable[..., Any], *args: Any) -> Any:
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

    def set_amplitude(self, vpp: float) -> float:
        vpp = float(min(max(vpp, MIN_AMPLITUDE_VPP), self.max_drive_vpp))
        g = self.rig.generator

        def _set():
            g.amplitude = vpp
        self.gen(_set)
        self.drive_vpp = vpp
        return vpp

    def wait_blocks(self, n: int = 1) -> None:
        """Let ``n`` more blocks be acquired (paces ramps in real time and --fast alike)."""
        target = self.acq.next_counter + n * self.block
        while self.acq.next_counter < target:
            self.check()
            if not self.acq.is_alive():
                raise Aborted("acquisition stopped")
            with self.ring.cond:
                self.ring.cond.wait(0.05)

    def ramp_to(self, vpp: float, steps: int = RAMP_STEPS) -> float:
        """Change the amplitude in ``steps`` steps, one per block (no shock)."""
        a0 = self.drive_vpp
        vpp = float(min(max(vpp, MIN_AMPLITUDE_VPP), self.max_drive_vpp))
        if a0 > 0 and abs(vpp - a0) <= 0.1 * max(a0, vpp):
            steps = 1
        ramp(self.set_amplitude, a0, vpp, steps, self.wait_blocks, pause_after_last=False)
        return self.drive_vpp

    def drive_on(self, configure: Callable[[float], Any], vpp: float) -> float:
        """Configure the waveform at the smallest amplitude, output on, ramp up."""
        g = self.rig.generator
        self.gen(lambda: configure(MIN_AMPLITUDE_VPP))
        self.drive_vpp = MIN_AMPLITUDE_VPP
        self.gen(g.output_on)
        return self.ramp_to(vpp)

    def drive_off(self) -> None:
        g = self.rig.generator
        if self.drive_vpp > MIN_AMPLITUDE_VPP:
            self.ramp_to(MIN_AMPLITUDE_VPP)
        self.gen(g.output_off)
        self.drive_vpp = 0.0

    def status_line(self, seg_no: int, n_segs: int, text: str) -> None:
        self.print(f"[{self.now_s():8.2f} s] seg {seg_no + 1}/{n_segs} {text}")

    # ------------------------------------------------------------ monitor thread

    def poll_instruments(self, *, monitoring: bool) -> str | None:
        """One status poll, each with a ``POLL_TIMEOUT_S`` reply timeout, of
        the amplifier (latched fault) and the laser head (status); while
        ``monitoring``, also the generator (a heartbeat: it may have nothing
        to do during a dwell, and a hung generator must not go unnoticed),
        and none after the run has tripped.  The first problem, or None."""
        rig = self.rig
        polls = [("amplifier", rig.amplifier, _poll_amplifier),
                 ("laser", rig.laser, _poll_laser)]
        if monitoring:
            polls.append(("generator", rig.generator, _heartbeat_generator))
        for name, dev, poll in polls:
            if monitoring and self.shutdown.tripped:
                return None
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
                return problem
        return None

    def _monitor(self) -> None:
        """Poll the instruments every ``MONITOR_PERIOD_S``; once more after
        the stop is asked for, so an instrument that stops answering at the
        very end of the plan is caught before the exit status is decided."""
        while True:
            last = self.monitor_stop.wait(MONITOR_PERIOD_S)
            problem = self.poll_instruments(monitoring=True)
            if problem:
                self.fault(problem)
                return
            if last or self.shutdown.tripped:
                return

    def _stall_watch(self) -> None:
        acq = self.acq
        watch_stall(lambda: acq.last_block_t, self.stall_deadline_s, self.monitor_stop,
                    lambda message, t: self.fault(message, t_detect=t),
                    lambda: not (self.shutdown.tripped or acq.stop_flag.is_set()
                                 or not acq.is_alive()))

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

    def _run(self, meta: dict) -> int:
        rig, plan = self.rig, self.plan
        # a kind whose results are written while it streams (impact: FRFs per
        # point) creates their datasets before the file switches to SWMR
        prepare = getattr(plan, "prepare_run_group", None)
        self._writer = RunWriter(self.out_path, self.channel_specs(), sample_rate_hz=self.fs,
                                plan=plan.to_dict(), instruments=meta.get("instruments"),
                                sensors=meta.get("sensors"), arm_length_m=plan.arm_length_m,
                                mode=self._mode, first_sample=None,
                                on_error=self._stream_error,
                                prepare=None if prepare is None else lambda g: prepare(g, self.fs))
        self.writer.start()
        # during the run every command to these gets the monitor's reply
        # timeout: a hung instrument is a fault after POLL_TIMEOUT_S, whoever asked
        for dev in (rig.generator, rig.amplifier, rig.laser):
            try:
                if dev is not None and dev.timeout_s > POLL_TIMEOUT_S:
                    dev.timeout_s = POLL_TIMEOUT_S
            except Exception:
                pass
        self._acq = Acquisition(self, rig.digitizer, self.block, self.path, self.ring)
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
                problem = self.poll_instruments(monitoring=False)
                if problem:
                    self.fault(problem)
                else:
                    self.trip("level", str(exc), EXIT_LEVEL, ramp_s=LIMIT_RAMP_S)
            except StreamError as exc:
                # the plan's own segment marks can meet a failed writer before
                # the writer's callback has tripped: the same stream failure
                self.trip("stream", str(exc), EXIT_STREAM, ramp_s=LIMIT_RAMP_S)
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
            trip = self.shutdown.trip
            status = EXIT_OK if trip is None else trip.status
            try:
                summary = self.writer.close(complete=complete, raise_on_error=False)
                # the engine closes its writer once, so a summary is always returned here
                assert summary is not None
                if summary.errors and status == EXIT_OK:
                    status = EXIT_STREAM
                    self.print(f"# run file errors: {'; '.join(summary.errors)}")
                self.summary = summary
            except Exception as exc:
                self.print(f"# closing the run file failed: {exc}")
                status = status or EXIT_STREAM
        self.status = status
        return status

    def _stop_acquisition(self) -> None:
        acq = self._acq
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

    def run_plan(self) -> None:
        plan = self.plan
        segs = plan.segments()
        procedures = [procedure_for(seg.kind) for seg in segs]     # before any drive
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
        for seg, proc in zip(segs, procedures):
            self.check()
            proc(self, seg, len(segs))
            self._rest(seg, len(segs))
        self.print(f"[{self.now_s():8.2f} s] plan complete")

    def _rest(self, seg, n_segs: int) -> None:
        self.drive_off()
        if seg.rest_s > 0:
            c = self.effective_counter()
            n = int(round(seg.rest_s * self.fs))
            self.writer.begin_segment(-1, "rest", sample=c)
            self.wait_counter(c + n)
            self.writer.end_segment(sample=c + n - 1)
            self.status_line(seg.index, n_segs, f"rest {seg.rest_s:g} s")
