"""Impact-test processing: trigger, hit checks, windows and H1/H2 by pyFRF.

Offline and instrument-free (``rigctl run impact`` calls it on the recorded
channels; tests call it on synthetic records).  A hit is cut from the force
and response channels at the first rising crossing of the trigger level,
``pre_trigger_s`` before it; it is rejected with a reason when the force or
the response reaches its overload level, or when the force rises again
above ``double_hit_fraction`` of the first peak after the first pulse has
ended (a double hit).  The accepted hits are averaged by pyFRF (force window
on the force, exponential window on the response) into H1, H2 and the
coherence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyFRF

__all__ = ["ImpactSettings", "HitCheck", "find_trigger", "cut_record", "check_hit",
           "FrfEstimate", "estimate_frf"]


@dataclass
class ImpactSettings:
    fs: float
    record_s: float = 1.0            # length of one hit's record [s]
    pre_trigger_s: float = 0.01      # kept before the trigger crossing [s]
    trigger_n: float = 5.0           # force trigger level [N]
    force_window_s: float = 0.005    # force window: ones up to this after the trigger [s]
    exponential_end: float = 1.0     # response window's value at the record end (1 = none)
    double_hit_fraction: float = 0.1  # a second rise above this × the first peak is a double hit
    pulse_end_fraction: float = 0.02  # the first pulse ends when the force falls below this × peak
    force_overload_n: float = math.inf
    response_overload: float = math.inf

    @property
    def n_record(self) -> int:
        return int(round(self.record_s * self.fs))

    @property
    def n_pre(self) -> int:
        return int(round(self.pre_trigger_s * self.fs))

    @property
    def window(self) -> tuple[str, str]:
        """pyFRF's (excitation, response) window names."""
        frac = min(1.0, (self.pre_trigger_s + self.force_window_s) / self.record_s)
        resp = "none" if self.exponential_end >= 1.0 else f"exponential:{self.exponential_end:g}"
        return f"force:{frac:.6g}", resp

    @property
    def added_damping_ratio_s(self) -> float:
        """Decay rate the exponential window adds [1/s] (ζ_added·ω = this)."""
        return -math.log(self.exponential_end) / self.record_s if self.exponential_end < 1 else 0.0


def find_trigger(force: np.ndarray, level: float, start: int = 0) -> int | None:
    """Index of the first sample at or after ``start`` where |force| rises
    through ``level`` (the sample before it below; the one before ``start``
    counts), or None."""
    above = np.abs(np.asarray(force, dtype=float)) >= level
    rising = above.copy()
    rising[1:] &= ~above[:-1]
    idx = np.flatnonzero(rising[start:])
    return int(start + idx[0]) if idx.size else None


def cut_record(x: np.ndarray, trigger: int, s: ImpactSettings) -> np.ndarray | None:
    """The record of one hit: ``n_pre`` samples before the trigger, ``n_record`` in all."""
    a = trigger - s.n_pre
    b = a + s.n_record
    if a < 0 or b > len(x):
        return None
    return np.asarray(x[a:b], dtype=float)


@dataclass
class HitCheck:
    accepted: bool
    reason: str              # "" when accepted
    peak_n: float


def check_hit(force: np.ndarray, response: np.ndarray, s: ImpactSettings) -> HitCheck:
    """Overload and double-hit checks of one record (force [N], response in its units)."""
    f = np.asarray(force, dtype=float)
    peak_i = int(np.argmax(np.abs(f)))
    peak = float(abs(f[peak_i]))
    if peak >= s.force_overload_n:
        return HitCheck(False, f"force overload: peak {peak:.4g} N >= {s.force_overload_n:.4g} N",
                        peak)
    r_peak = float(np.max(np.abs(response)))
    if r_peak >= s.response_overload:
        return HitCheck(False, f"response overload: peak {r_peak:.4g} >= "
                               f"{s.response_overload:.4g} (the sensor's range)", peak)
    below = np.flatnonzero(np.abs(f[peak_i:]) < s.pulse_end_fraction * peak)
    if below.size:
        end = peak_i + int(below[0])
        later = np.abs(f[end:])
        j = int(np.argmax(later))
        if later[j] > s.double_hit_fraction * peak:
            dt = (end + j - peak_i) / s.fs
            return HitCheck(False, f"double hit: a second impact {1e3 * dt:.3g} ms after the "
                                   f"first (peak {later[j]:.4g} N, "
                                   f"{100 * later[j] / peak:.0f} % of {peak:.4g} N)", peak)
    return HitCheck(True, "", peak)


@dataclass
class FrfEstimate:
    frequency_hz: np.ndarray
    H1: np.ndarray
    H2: np.ndarray
    coherence: np.ndarray
    averages: int


def estimate_frf(forces: np.ndarray, responses: np.ndarray, s: ImpactSettings,
                 response_type: str = "v", quantity: str = "receptance") -> FrfEstimate:
    """H1, H2 and coherence from accepted records (rows of ``forces`` /
    ``responses``, force [N], response ``"d"`` [m], ``"v"`` [m/s] or ``"a"``
    [m/s²]), converted to ``quantity`` (receptance, mobility, accelerance)."""
    f = np.atleast_2d(np.asarray(forces, dtype=float))
    x = np.atleast_2d(np.asarray(responses, dtype=float))
    if f.shape != x.shape or f.shape[0] < 1:
        raise ValueError(f"forces {f.shape} and responses {x.shape}: expected the same "
                         "(averages, samples) shape")
    fs = int(round(s.fs))
    if abs(fs - s.fs) > 1e-9 * s.fs:
        raise ValueError(f"sample rate {s.fs:g} Hz: pyFRF takes a whole number of Hz")
    frf = pyFRF.FRF(fs, exc=f, resp=x, exc_type="f", resp_type=response_type,
                    window=list(s.window), fft_len=f.shape[1])
    freq = np.asarray(frf.get_f_axis(), dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        h1 = np.asarray(frf.get_FRF("H1", quantity))[0, 0]
        h2 = np.asarray(frf.get_FRF("H2", quantity))[0, 0]
        coh = np.asarray(frf.get_coherence())[0].real
    # the 0 Hz line of a velocity/acceleration FRF is undefined: start at the first line
    return FrfEstimate(freq[1:], h1[1:], h2[1:], np.clip(coh[1:], 0.0, 1.0), f.shape[0])
