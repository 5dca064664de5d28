"""Level control: measure the control channel, adjust the generator amplitude.

Stepped sine (:class:`SineLevelController`)
    The level of a dwell is the amplitude (peak) of the control channel
    (force or acceleration) at the drive frequency, measured with a
    single-bin DFT (a lock-in) over a whole number of drive cycles
    (:func:`tone`).  After each amplitude change the controller lets the
    response settle, measures, and corrects the generator amplitude by the
    ratio target / measured (the local gain drive → level, clamped to a
    factor of 4 per step, so the nonlinear hinge is handled by iteration).
    It stops when the level is within ``tolerance_db`` (±0.5 dB) of the
    target.  A level that needs more than the drive limit is tried once AT
    the limit; if it is still short, :class:`LevelNotReachable` is raised.

Sweep (:class:`SweepTracker`)
    A tracking estimate of the control channel's amplitude at the current
    sweep frequency (single-bin DFT over the last whole cycles, at least
    one block), and a slow correction of the drive towards the target
    (at most ±0.5 dB per update, ``max_step_db``), clipped to the drive
    limit; the tracker reports when it is clipping.

Random (:class:`RmsLevelController`)
    As the sine controller (same iteration, same ±0.5 dB tolerance), the
    level being the RMS of the control channel band-passed to the
    excitation band (:meth:`RmsLevelController.level_of`): the drive's
    out-of-band noise and the shaker's harmonics do not count.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["tone", "db", "LevelNotReachable", "SineLevelController", "RmsLevelController",
           "SweepTracker", "TOLERANCE_DB", "MIN_DRIVE_VPP", "rms", "whole_cycles"]

#: Allowed deviation of the achieved level from the target [dB].
TOLERANCE_DB = 0.5
#: Smallest generator amplitude [Vpp] (the generator's minimum is 1 mVpp).
MIN_DRIVE_VPP = 2e-3
#: Largest correction factor of one iteration.
MAX_STEP = 4.0


class LevelNotReachable(RuntimeError):
    """The target level needs more drive than the drive limit allows."""


def db(ratio: float) -> float:
    """20 log10 of an amplitude ratio (−inf for 0)."""
    if not ratio > 0:
        return -math.inf
    return 20.0 * math.log10(ratio)


def whole_cycles(n_samples: int, fs: float, f: float, min_cycles: int = 1) -> int:
    """Samples in the largest whole number of cycles of ``f`` within ``n_samples``."""
    per = fs / f
    k = int(math.floor(n_samples / per + 1e-9))
    if k < min_cycles:
        return 0
    return int(round(k * per))


def tone(x, fs: float, f: float) -> tuple[float, float]:
    """(amplitude, phase) of the component at ``f`` of ``x``: a single-bin
    DFT (lock-in) over the LAST whole number of cycles in ``x``, the mean
    removed.  Returns (nan, nan) if ``x`` holds less than one cycle."""
    x = np.asarray(x, dtype=np.float64)
    n = whole_cycles(x.size, fs, f)
    if n < 2:
        return math.nan, math.nan
    x = x[-n:]
    x = x - x.mean()
    t = np.arange(n) / fs
    z = 2.0 / n * np.dot(x, np.exp(-2j * math.pi * f * t))
    return float(abs(z)), float(np.angle(z))


def rms(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.mean((x - x.mean()) ** 2))) if x.size else math.nan


class SineLevelController:
    """Iterates the drive amplitude of one dwell (module docstring).

    ``propose()`` gives the next amplitude to set; ``update(drive, level)``
    feeds back what was measured at that drive and returns True once the
    level is within tolerance.
    """

    def __init__(self, target: float, max_drive_vpp: float, *, initial_vpp: float,
                 tolerance_db: float = TOLERANCE_DB, max_iterations: int = 12):
        if not target > 0:
            raise ValueError("target must be > 0")
        self.target = float(target)
        self.max_drive = float(max_drive_vpp)
        self.tolerance_db = float(tolerance_db)
        self.max_iterations = int(max_iterations)
        self.drive = float(min(max(initial_vpp, MIN_DRIVE_VPP), self.max_drive))
        self.level = math.nan
        self.iterations = 0
        self.history: list[tuple[float, float]] = []
        self._at_limit = False

    def error_db(self, level=None) -> float:
        level = self.level if level is None else level
        return db(level / self.target) if level > 0 else -math.inf

    def within(self, level=None) -> bool:
        return abs(self.error_db(level)) <= self.tolerance_db

    def propose(self) -> float:
        return self.drive

    def update(self, drive: float, level: float) -> bool:
        """Record ``level`` measured at ``drive``; choose the next drive.

        Returns True when converged.  Raises :class:`LevelNotReachable` when
        the limit does not suffice, RuntimeError after too many iterations."""
        self.iterations += 1
        self.level = float(level)
        self.history.append((float(drive), float(level)))
        if self.within():
            self.drive = float(drive)
            return True
        if self._at_limit and level < self.target:
            raise LevelNotReachable(
                f"level {self.target:g} not reachable within the drive limit "
                f"{self.max_drive:g} Vpp: {level:.4g} at the limit ({self.error_db():+.2f} dB)")
        if self.iterations >= self.max_iterations:
            raise LevelNotReachable(
                f"level {self.target:g} not reached after {self.iterations} iterations "
                f"(last {level:.4g}, {self.error_db():+.2f} dB)")
        new = self._next(float(drive), float(level))
        if new >= self.max_drive:
            new = self.max_drive
            self._at_limit = True
        self.drive = new
        return False

    def _next(self, drive, level):
        """Secant step in log-log, regula falsi once the target is bracketed."""
        if not level > 0 or not math.isfinite(level):
            return max(MIN_DRIVE_VPP, drive * MAX_STEP)
        lo = [(d, l) for d, l in self.history if 0 < l < self.target]
        hi = [(d, l) for d, l in self.history if l > self.target]
        if lo and hi:
            d_lo, l_lo = max(lo)            # the largest drive still below
            d_hi, l_hi = min(hi)            # the smallest drive above
            if d_lo < d_hi:
                # interpolate in log-log between the bracket, kept inside it
                u = (math.log(self.target) - math.log(l_lo)) / (math.log(l_hi) - math.log(l_lo))
                u = min(0.9, max(0.1, u))
                return math.exp(math.log(d_lo) + u * (math.log(d_hi) - math.log(d_lo)))
        slope = 1.0
        pts = [(d, l) for d, l in self.history if l > 0 and d > 0]
        if len(pts) >= 2:
            (d1, l1), (d2, l2) = pts[-2], pts[-1]
            if abs(math.log(d2 / d1)) > 1e-3:
                slope = (math.log(l2) - math.log(l1)) / math.log(d2 / d1)
                slope = min(5.0, max(0.5, slope))
        factor = (self.target / level) ** (1.0 / slope)
        factor = min(MAX_STEP, max(1.0 / MAX_STEP, factor))
        return max(MIN_DRIVE_VPP, drive * factor)


class RmsLevelController(SineLevelController):
    """Same iteration, the level being the band-passed RMS (random excitation)."""

    def __init__(self, target: float, max_drive_vpp: float, *, band_hz: tuple[float, float],
                 fs: float, initial_vpp: float, tolerance_db: float = TOLERANCE_DB,
                 max_iterations: int = 12):
        super().__init__(target, max_drive_vpp, initial_vpp=initial_vpp,
                         tolerance_db=tolerance_db, max_iterations=max_iterations)
        from scipy.signal import butter

        lo, hi = band_hz
        nyq = fs / 2
        # 2nd-order band-pass run forwards and backwards (no phase, 4th-order skirts)
        self._sos = butter(2, [lo / nyq, min(0.99, hi / nyq)], btype="band", output="sos")

    def level_of(self, x) -> float:
        """RMS of ``x`` band-passed to the excitation band."""
        from scipy.signal import sosfiltfilt

        return rms(sosfiltfilt(self._sos, np.asarray(x, dtype=np.float64)))


class SweepTracker:
    """Drive correction during a sweep (module docstring)."""

    def __init__(self, target: float, max_drive_vpp: float, *, initial_vpp: float,
                 max_step_db: float = 0.5, gain: float = 0.3):
        self.target = float(target)
        self.max_drive = float(max_drive_vpp)
        self.drive = float(min(max(initial_vpp, MIN_DRIVE_VPP), self.max_drive))
        self.max_step = 10 ** (max_step_db / 20.0)
        self.gain = float(gain)
        self.level = math.nan
        self.clipping = False

    def update(self, level: float) -> float:
        """Feed the tracked level at the current drive; returns the new drive."""
        self.level = float(level)
        if not (level > 0 and math.isfinite(level)):
            factor = self.max_step
        else:
            factor = (self.target / level) ** self.gain
            factor = min(self.max_step, max(1.0 / self.max_step, factor))
        new = max(MIN_DRIVE_VPP, self.drive * factor)
        self.clipping = new > self.max_drive
        self.drive = min(new, self.max_drive)
        return self.drive
