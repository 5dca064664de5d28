"""Synchronous (cycle) averaging of stepped-sine segments.

A sine segment in steady state repeats every excitation period, so its
cycles can be averaged: noise falls by the square root of the number of
cycles while every harmonic is kept, and derivatives and integrals of the
averaged cycle are exact periodic operations with no drift to remove. This
is what lets a displacement-only or acceleration-only recording give the
same hinge as a full one, and it is what a vibration controller does with
each stepped-sine dwell.

Each segment is resampled to a whole number of samples per period (quintic
spline; the content that matters lies far below the Nyquist frequency),
cut into cycles, and leading cycles that still carry the settling
transient are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_interp_spline

from .recording import Segment


@dataclass
class CycleStack:
    segment: Segment
    frequency_hz: float
    rate_hz: float                 # resampled rate: samples_per_cycle * frequency_hz
    channels: dict[str, np.ndarray]  # name -> (n_cycles, samples_per_cycle)
    first_cycle: int               # cycles dropped as settling

    @property
    def n_cycles(self) -> int:
        return next(iter(self.channels.values())).shape[0]

    @property
    def samples_per_cycle(self) -> int:
        return next(iter(self.channels.values())).shape[1]

    def average(self, weights=None) -> dict[str, np.ndarray]:
        w = np.ones(self.n_cycles) if weights is None else np.asarray(weights, float)
        w = w / w.sum()
        return {k: w @ v for k, v in self.channels.items()}


def stack_cycles(channels: dict[str, np.ndarray], fs: float, seg: Segment, f0: float,
                 *, settle_tol: float = 3.0, min_cycles: int = 2) -> CycleStack | None:
    """Cut a sine segment into whole excitation cycles on a common grid.

    Returns None when fewer than ``min_cycles`` whole cycles remain.
    """
    n = seg.n_samples
    n_cyc = int(np.floor((n - 1) * f0 / fs))
    if n_cyc < min_cycles:
        return None
    spc = int(round(fs / f0))
    t = np.arange(n) / fs
    tn = np.arange(n_cyc * spc) / (spc * f0)
    out = {}
    for name, x in channels.items():
        spl = make_interp_spline(t, np.asarray(x[seg.slice()], float), k=5)
        out[name] = spl(tn).reshape(n_cyc, spc)
    first = _settled_from(out, settle_tol, min_cycles)
    out = {k: v[first:] for k, v in out.items()}
    return CycleStack(segment=seg, frequency_hz=f0, rate_hz=spc * f0, channels=out, first_cycle=first)


def _settled_from(chans, tol, min_cycles):
    """Index of the first cycle that looks like the steady state.

    A cycle is settled when its distance from the mean of the last half of
    the cycles is within ``tol`` times the median such distance, on every
    channel (the noise sets the median).
    """
    n = next(iter(chans.values())).shape[0]
    if n <= min_cycles:
        return 0
    first = 0
    for v in chans.values():
        ref = v[n // 2:].mean(axis=0)
        d = np.sqrt(np.mean((v - ref) ** 2, axis=1))
        med = np.median(d[n // 2:])
        bad = np.flatnonzero(d[: n // 2] > tol * max(med, 1e-300))
        if len(bad):
            first = max(first, int(bad[-1]) + 1)
    return min(first, n - min_cycles)
