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
    ``LIMIT_RAMP_S``; Ctrl-C: ``INTERRUPT_RAMP_S``), then switches the
    generator output off and disables the amplifier.  An instrument fault
    or a second Ctrl-C switches the output off at once.  Every step goes
    to whichever instrument still answers: a failure of one never stops
    the others from being told.

Exit statuses of ``rigctl run`` (and ``check``) are :data:`EXIT`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["EXIT", "EXIT_OK", "EXIT_USAGE", "EXIT_LIMIT", "EXIT_FAULT", "EXIT_LEVEL",
           "EXIT_STREAM", "EXIT_INTERRUPT", "EXIT_INTERNAL", "Trip", "Watchdog", "Shutdown",
           "LIMIT_RAMP_S", "INTERRUPT_RAMP_S"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_LIMIT = 3
EXIT_FAULT = 4
EXIT_LEVEL = 5
EXIT_STREAM = 6
EXIT_INTERRUPT = 130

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
}

#: Ramp-down time after a broken limit [s] (output off well inside 100 ms).
LIMIT_RAMP_S = 0.04
#: Ramp-down time after the first Ctrl-C [s].
INTERRUPT_RAMP_S = 0.5
#: Ramp steps.
RAMP_STEPS = 8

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
    t_off: float = math.nan   # time.monotonic() when the output-off command was acknowledged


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


class Shutdown:
    """Brings the rig to a safe state once (module docstring).

    ``rig`` needs ``generator`` (or None), ``amplifier`` (or None); the
    generator's current amplitude is ``drive_vpp()`` of the caller."""

    def __init__(self, rig, *, log=None, drive_vpp=None):
        self.rig = rig
        self.log = log or (lambda msg: None)
        self.drive_vpp = drive_vpp or (lambda: math.nan)
        self._lock = threading.Lock()
        self.trip: Trip | None = None
        self.later: list[Trip] = []
        self.done = threading.Event()
        self.actions: list[str] = []

    @property
    def tripped(self) -> bool:
        return self.trip is not None

    def request(self, kind: str, message: str, status: int, *, ramp_s: float | None) -> Trip:
        """Trip (first call wins) and make the rig safe in the calling thread.

        ``ramp_s``: ramp the amplitude down over this time first (None: off at once)."""
        t = Trip(kind, message, status, time.monotonic())
        with self._lock:
            first = self.trip is None
            if first:
                self.trip = t
            else:
                self.later.append(t)
        if not first:
            return self.trip
        self.log(f"{kind}: {message}")
        self.make_safe(ramp_s=ramp_s)
        t.t_off = self._t_off
        self.done.set()
        return t

    _t_off = math.nan

    def _tell(self, driver, action, done: str) -> bool:
        """Do ``action``; if the instrument does not answer, reconnect once and
        try again. Records what happened; True when it was done."""
        try:
            action()
            self.actions.append(done)
            return True
        except Exception as exc:
            self.actions.append(f"{done.split()[0]} did not answer ({exc}); retrying after reconnect")
        try:
            driver.reconnect()
            action()
            self.actions.append(f"{done} after reconnect")
            return True
        except Exception as exc:
            self.actions.append(f"{done} FAILED: {exc}")
            return False

    def make_safe(self, *, ramp_s: float | None = None) -> list[str]:
        """Ramp (optional), generator output off, amplifier disabled.

        Safe to call repeatedly and from any thread; each instrument is told
        independently."""
        gen = getattr(self.rig, "generator", None)
        amp = getattr(self.rig, "amplifier", None)
        if gen is not None and ramp_s:
            try:
                a0 = float(self.drive_vpp())
                if math.isfinite(a0) and a0 > 2e-3:
                    for k in range(1, RAMP_STEPS):
                        gen.amplitude = max(1e-3, a0 * (1.0 - k / RAMP_STEPS))
                        time.sleep(ramp_s / RAMP_STEPS)
            except Exception as exc:   # the ramp is a courtesy; output off is what matters
                self.actions.append(f"ramp failed: {exc}")
        if gen is not None:
            if getattr(gen, "_stale", False):
                # After a timeout a drain of the old connection takes ~0.1 s:
                # a fresh connection is quicker and cannot see a late reply.
                try:
                    gen.reconnect()
                except Exception:
                    pass
            if self._tell(gen, gen.output_off, "generator output off"):
                self._t_off = time.monotonic()
        if amp is not None:
            if self._tell(amp, amp.disable, "amplifier disabled") and not math.isfinite(self._t_off):
                self._t_off = time.monotonic()
        return list(self.actions)
