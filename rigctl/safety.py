"""Abort limits, the watchdog that checks them, and the shutdown sequence.

Watchdog
    :meth:`Watchdog.check_block` runs in the acquisition thread on EVERY
    acquired block, before the block is handed to anybody else, whatever the
    plan is doing (level control, dwell, sweep, rest).  It compares the peak
    of each monitored channel in SI units with the plan's limits:

    ============================  ===============  ===========================
    limit (plan ``[limits]``)     channel          test
    ============================  ===============  ===========================
    ``peak_acceleration_m_s2``    acceleration     max |a| > limit
    ``stroke_m``                  displacement     max |x − x_rest| > limit
    ``force_n``                   force            max |F| > limit
    ``drive_voltage_v``           drive            max |v| > limit
    ``amplifier_current_a``       current          max |i| > limit
    ============================  ===============  ===========================

    ``x_rest`` is the laser reading at rest before the first drive (the
    stroke is measured from where the fin sat).  A sensor overload flag
    from the digitizer is treated as a broken limit too: a clipped channel
    can hide an excursion.

Shutdown (:class:`Shutdown`)
    The first trip wins (later ones are only logged).  A broken limit or a
    first Ctrl-C ramps the generator amplitude down (limits: in
    ``LIMIT_RAMP_S``; Ctrl-C: ``INTERRUPT_RAMP_S``; SIGTERM / SIGHUP:
    ``SIGNAL_RAMP_S``), then switches the generator output off and
    disables the amplifier.  An instrument fault or a second Ctrl-C
    switches the output off at once.  The generator and the amplifier are
    told in parallel, each first on its own connection (short reply
    timeout ``OFF_TIMEOUT_S``; not at all if another thread is stuck in a
    transaction with it or its last one timed out), then from a second, new
    connection: a hung instrument never delays the other one, and either
    one off stops the drive.  Every attempt is a :class:`Step` with its
    completion time; :attr:`Trip.t_detect` and the steps let the run file
    show the latency from detection to drive off (promised:
    ``DRIVE_OFF_DEADLINE_S``).

Exit statuses of ``rigctl run`` (and ``check``) are :data:`EXIT`.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

__all__ = ["EXIT", "EXIT_OK", "EXIT_USAGE", "EXIT_LIMIT", "EXIT_FAULT", "EXIT_LEVEL",
           "EXIT_STREAM", "EXIT_INTERRUPT", "EXIT_INTERNAL", "Trip", "Watchdog", "Shutdown",
           "LIMIT_RAMP_S", "INTERRUPT_RAMP_S", "SIGNAL_RAMP_S", "SIGNAL_STATUS", "EXIT_HANGUP",
           "EXIT_TERMINATED", "Step", "stall_deadline_s", "DRIVE_OFF_DEADLINE_S", "ramp",
           "MIN_AMPLITUDE_VPP"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_LIMIT = 3
EXIT_FAULT = 4
EXIT_LEVEL = 5
EXIT_STREAM = 6
EXIT_INTERRUPT = 130
#: 128 + the signal's number, as a shell reports a process the signal killed
EXIT_HANGUP = 129
EXIT_TERMINATED = 143

EXIT = {
    EXIT_OK: "plan completed (check: every test passed)",
    EXIT_INTERNAL: "internal error",
    EXIT_USAGE: "bad plan or usage (nothing was driven)",
    EXIT_LIMIT: "an abort limit was broken (or a sensor overloaded)",
    EXIT_FAULT: "instrument fault (timeout, lost connection, instrument error, amplifier trip, "
                "laser alarm); check: an instrument or sensor failed its check",
    EXIT_LEVEL: "a level could not be reached within the drive limit",
    EXIT_STREAM: "the run file could not keep every sample (overflow, gap, write error)",
    EXIT_INTERRUPT: "interrupted (Ctrl-C)",
    EXIT_HANGUP: "stopped by SIGHUP (terminal closed, SSH session dropped)",
    EXIT_TERMINATED: "stopped by SIGTERM (kill, shutdown, a scheduler's time limit)",
}

#: signal number -> exit status (SIGINT is the operator's Ctrl-C)
SIGNAL_STATUS = {int(signal.SIGINT): EXIT_INTERRUPT, int(signal.SIGHUP): EXIT_HANGUP,
                 int(signal.SIGTERM): EXIT_TERMINATED}

#: Ramp-down time after a broken limit [s] (output off well inside 100 ms).
LIMIT_RAMP_S = 0.04
#: Ramp-down time after the first Ctrl-C [s].
INTERRUPT_RAMP_S = 0.5
#: Ramp-down time after SIGTERM / SIGHUP [s]: shorter than after a broken
#: limit, because a SIGKILL may follow (and nobody may be watching).
SIGNAL_RAMP_S = 0.025
#: Shortest digitizer stall deadline [s] (see :func:`stall_deadline_s`).
STALL_MIN_S = 0.25


def stall_deadline_s(block: int, fs: float) -> float:
    """No new block for this long is a digitizer fault: 3 block periods,
    but at least ``STALL_MIN_S`` (scheduling jitter on a busy PC must not
    stop a healthy run)."""
    return max(3.0 * block / fs, STALL_MIN_S)


#: Ramp steps of a shutdown.
RAMP_STEPS = 8
#: The generator's smallest amplitude [Vpp]: a ramp never commands less.
MIN_AMPLITUDE_VPP = 1e-3


def ramp(set_amplitude: Callable[[float], object], a0: float, a1: float, steps: int,
         pause: Callable[[], object], *, pause_after_last: bool = True) -> None:
    """Change a drive amplitude from ``a0`` to ``a1`` in ``steps`` equal steps
    (the first one step away from ``a0``, the last ``a1``), never below
    ``MIN_AMPLITUDE_VPP``, with ``pause()`` after each step (after the last
    only if ``pause_after_last``).  The one ramp of ``rigctl run`` (paced by
    blocks), the shutdown (paced by time) and ``rigctl check``: switching a
    drive on or off mid-cycle is a shock."""
    for k in range(1, steps + 1):
        set_amplitude(max(MIN_AMPLITUDE_VPP, a0 + (a1 - a0) * k / steps))
        if k < steps or pause_after_last:
            pause()

#: Channel -> (limit attribute, description, unit)
MONITORED = {
    "acceleration": ("peak_acceleration_m_s2", "peak acceleration", "m/s^2"),
    "displacement": ("stroke_m", "displacement stroke", "m"),
    "force": ("force_n", "force", "N"),
    "drive": ("drive_voltage_v", "drive voltage", "V"),
    "current": ("amplifier_current_a", "amplifier current", "A"),
}


@dataclass
class Trip:
    """Why the run stops."""

    kind: str            # "limit", "fault", "level", "stream", "interrupt", "internal"
    message: str
    status: int
    t_detect: float      # time.monotonic() at detection
    t_off: float = math.nan   # time.monotonic() when the drive was off (first step done)
    steps: list = field(default_factory=list)   # the shutdown's Steps


class Watchdog:
    """Checks every block against the limits (module docstring)."""

    def __init__(self, limits, *, channels=None):
        self.limits = limits
        self.rest_position = 0.0
        self.channels = set(channels or MONITORED)
        self.peaks = {name: 0.0 for name in MONITORED}
        self.blocks_checked = 0

    def check_block(self, data: dict, overload: dict | None = None) -> str | None:
        """The first broken limit in this block as a message, or None.

        ``data``: channel name -> samples in SI units."""
        self.blocks_checked += 1
        for name, flagged in (overload or {}).items():
            if flagged and name in MONITORED:
                return f"{name} overloaded (over the digitizer's input range or the sensor's)"
        for name, (attr, what, unit) in MONITORED.items():
            x = data.get(name)
            if x is None or name not in self.channels or len(x) == 0:
                continue
            x = np.asarray(x)
            if name == "displacement":
                peak = float(np.max(np.abs(x - self.rest_position)))
            else:
                peak = float(np.max(np.abs(x)))
            if not math.isfinite(peak):
                return f"{name} reads not-a-number"
            self.peaks[name] = max(self.peaks[name], peak)
            limit = float(getattr(self.limits, attr))
            if peak > limit:
                return (f"{what} {peak:.4g} {unit} beyond limits.{attr} = {limit:g} {unit}")
        return None


@dataclass
class Step:
    """One step of a shutdown, timed when it completed (or failed)."""

    what: str            # "ramp down", "generator output off", "amplifier disabled"
    ok: bool
    t_done: float        # time.monotonic()
    how: str = ""        # "", "second connection"
    detail: str = ""     # why it failed

    def text(self, t0: float | None = None) -> str:
        at = f" at +{1e3 * (self.t_done - t0):.1f} ms" if t0 is not None else ""
        how = f" ({self.how})" if self.how else ""
        if self.ok:
            return f"{self.what}{how}{at}"
        return f"{self.what}{how} FAILED{at}: {self.detail}"[:200]


#: Reply timeout of a shutdown command [s]: a healthy instrument answers in
#: a few ms; waiting the instruments' normal 1 s would keep the drive on.
OFF_TIMEOUT_S = 0.5
#: How long a shutdown waits for a driver another thread is using [s]
#: before going to a second connection (that thread may be stuck in a
#: transaction with a hung instrument).
LOCK_WAIT_S = 0.02
#: Drive off must follow detection within this [s] (the promise the run
#: file's ``output_off`` event proves).
DRIVE_OFF_DEADLINE_S = 0.100

DRIVE_OFF_STEPS = ("generator output off", "amplifier disabled")


class Shutdown:
    """Brings the rig to a safe state once (module docstring).

    ``rig`` needs ``generator`` (or None), ``amplifier`` (or None); the
    generator's current amplitude is ``drive_vpp()`` of the caller.

    The generator and the amplifier are told in parallel (the amplifier in
    its own thread), so one that does not answer never delays the other:
    the drive reaches the shaker only through both, and either one off
    stops it.  Each is first told through its own driver (if no other
    thread is in the middle of a transaction with it), with a short reply
    timeout; failing that, through a second, new connection."""

    def __init__(self, rig, *, log=None, drive_vpp=None):
        self.rig = rig
        self.log = log or (lambda msg: None)
        self.drive_vpp = drive_vpp or (lambda: math.nan)
        self._lock = threading.Lock()
        self._steps_lock = threading.Lock()
        self.trip: Trip | None = None
        self.later: list[Trip] = []
        self.done = threading.Event()
        self.actions: list[str] = []
        self.steps: list[Step] = []

    @property
    def tripped(self) -> bool:
        return self.trip is not None

    def request(self, kind: str, message: str, status: int, *, ramp_s: float | None,
                t_detect: float | None = None) -> Trip:
        """Trip (first call wins) and make the rig safe in the calling thread.

        ``ramp_s``: ramp the amplitude down over this time first (None: off at once).
        ``t_detect``: when the cause was detected (default now)."""
        t = Trip(kind, message, status, time.monotonic() if t_detect is None else t_detect)
        with self._lock:
            first = self.trip is None
            if first:
                self.trip = t
            else:
                self.later.append(t)
        if not first:
            assert self.trip is not None     # set by the first caller, never cleared
            return self.trip
        self.log(f"{kind}: {message}")
        n0 = len(self.steps)
        self.make_safe(ramp_s=ramp_s)
        t.steps = self.steps[n0:]
        t.t_off = drive_off_time(t.steps)
        self.done.set()
        return t

    _t_off = math.nan

    def _record(self, step: Step) -> Step:
        with self._steps_lock:
            self.steps.append(step)
            self.actions.append(step.text())
        return step

    def _on_driver(self, driver, method: str):
        """``driver.<method>()`` on its own connection, if free, with a short
        timeout.  Returns an error text, or None when done."""
        if getattr(driver, "stale", False):
            return "not tried: its last transaction timed out or was garbled"
        lock = getattr(driver, "_lock", None)
        if lock is not None and not lock.acquire(timeout=LOCK_WAIT_S):
            return "not tried: another thread waits on it for a reply"
        try:
            adapter: Any = getattr(driver, "adapter", None)
            old = getattr(adapter, "timeout_s", None)
            try:
                if old is not None:
                    adapter.timeout_s = min(old, OFF_TIMEOUT_S)
                getattr(driver, method)()
                return None
            except Exception as exc:
                return str(exc) or type(exc).__name__
            finally:
                if old is not None:
                    try:
                        adapter.timeout_s = old
                    except Exception:
                        pass
        finally:
            if lock is not None:
                lock.release()

    @staticmethod
    def _on_second_connection(driver, method: str):
        opener = getattr(type(driver), "open", None)
        resource = getattr(driver, "resource", None)
        if opener is None or not resource:
            return "no way to open a second connection"
        try:
            other = opener(resource, timeout_s=OFF_TIMEOUT_S)
        except Exception as exc:
            return f"cannot open a second connection: {exc}"
        try:
            getattr(other, method)()
            return None
        except Exception as exc:
            return str(exc) or type(exc).__name__
        finally:
            try:
                other.close()
            except Exception:
                pass

    def _tell(self, driver, method: str, what: str) -> bool:
        """Do ``driver.<method>()``; if it does not answer, retry from a second
        connection.  Records each attempt as a :class:`Step`."""
        err = self._on_driver(driver, method)
        if err is None:
            self._record(Step(what, True, time.monotonic()))
            return True
        self._record(Step(what, False, time.monotonic(), "", err))
        err = self._on_second_connection(driver, method)
        self._record(Step(what, err is None, time.monotonic(), "second connection", err or ""))
        return err is None

    def _ramp(self, gen, ramp_s: float) -> None:
        try:
            a0 = float(self.drive_vpp())
        except Exception:
            return
        if not (math.isfinite(a0) and a0 > 2e-3) or getattr(gen, "stale", False):
            return

        def set_amplitude(vpp: float) -> None:
            gen.amplitude = vpp
        try:
            # down to a0 / RAMP_STEPS: output off is the ramp's last step
            ramp(set_amplitude, a0, a0 / RAMP_STEPS, RAMP_STEPS - 1,
                 lambda: time.sleep(ramp_s / RAMP_STEPS))
            self._record(Step("ramp down", True, time.monotonic()))
        except Exception as exc:   # the ramp is a courtesy; output off is what matters
            self._record(Step("ramp down", False, time.monotonic(), "", str(exc)))

    def make_safe(self, *, ramp_s: float | None = None) -> list[str]:
        """Ramp (optional), then generator output off and amplifier disabled,
        in parallel.  Safe to call repeatedly and from any thread."""
        gen = getattr(self.rig, "generator", None)
        amp = getattr(self.rig, "amplifier", None)
        if gen is not None and ramp_s:
            self._ramp(gen, ramp_s)
        th = None
        if amp is not None:
            # an amplifier without remote control names its own step (its
            # disable() only confirms the generator's output off)
            step = getattr(amp, "DISABLE_STEP", "amplifier disabled")
            th = threading.Thread(target=self._tell, args=(amp, "disable", step),
                                  name="shutdown-amplifier", daemon=True)
            th.start()
        if gen is not None:
            self._tell(gen, "output_off", "generator output off")
        if th is not None:
            th.join(4 * OFF_TIMEOUT_S + 2.0)
        self._t_off = drive_off_time(self.steps)
        return list(self.actions)

    def failed_steps(self) -> list[Step]:
        """Instruments that could not be told, even on a second connection."""
        last = {}
        for s in self.steps:
            if s.what in DRIVE_OFF_STEPS:
                last[s.what] = s
        return [s for s in last.values() if not s.ok]


def drive_off_time(steps) -> float:
    """When the drive was off: the first of generator off / amplifier disabled."""
    ts = [s.t_done for s in steps if s.ok and s.what in DRIVE_OFF_STEPS]
    return min(ts) if ts else math.nan
