"""Sampling the coupled fin's continuous response at a recorder's rate.

The reduced fin has modes up to near Nyquist (B's sixth near 4.6 kHz at
10.24 kS/s) and Craig–Bampton constraint modes far above it. Newmark
(average acceleration) at one step per sample puts a 4.6 kHz mode near
3.1 kHz (period error (2/h)·atan(ωh/2)), and a point-sampled acceleration
carries the undamped stiff modes' step-to-step ringing aliased into the
band. Measured on a 2 s random record at 10240 S/s, NRMSE of the tip
acceleration (5 Hz … 0.4·fs) against 32 steps/sample: 1 step 14 %,
2 steps 10–13 %; with this filter 4 steps 3.5 %, 8 steps 0.9 %, 16 steps
0.2 %. 4 (a 40.96 kHz step rate, ``steps_for``) is the default: the rig must step in real time (measured 0.43 s
per second of record at 4 steps, 1.66 s at 8, load ~5 on 2 cores); the
rig and the fin baseline take the same steps, so they agree to the
recurrence, and 3.5 % is the baseline's own error against a converged
(real) fin's acceleration, mostly above 2 kHz.

So the fin is stepped ``STEPS_PER_SAMPLE`` times per sample, and its
outputs are low-passed at the step rate by one FIR (``alias_taps``: flat to
0.4·fs, ~-55 dB from 0.6·fs) before decimation — what a digitizer's analog
front end does to a real continuous signal. The rig uses it causally
(``CausalDecimator``, a pure delay of ``DELAY_SAMPLES`` on every channel),
``identify explain --baseline FIN`` zero-phase (``decimate``); the same
filter on every channel leaves force → response unchanged."""

from __future__ import annotations

import numpy as np
from scipy import signal

#: Newmark step rate [Hz] at least: steps per sample = ceil(this / fs)
#: (4 at 10.24 kS/s, 1 at 51.2 kS/s), on the rig and in the fin baseline.
MIN_STEP_RATE_HZ = 40960.0
#: steps per sample at the 10.24 kS/s of the random plans (and of the tests)
STEPS_PER_SAMPLE = 4


def steps_for(fs: float) -> int:
    """Newmark steps per sample at sample rate ``fs``."""
    return max(1, int(np.ceil(MIN_STEP_RATE_HZ / float(fs) - 1e-9)))
#: FIR half-length in samples (the causal filter's delay).
DELAY_SAMPLES = 12


def alias_taps(steps: int) -> np.ndarray:
    """FIR at the step rate: cut-off at half the sample rate, Blackman
    window, 2·DELAY_SAMPLES·steps + 1 taps (linear phase), unit DC gain."""
    if steps < 1:
        raise ValueError(f"steps per sample must be >= 1, got {steps}")
    if steps == 1:
        return np.ones(1)
    b = signal.firwin(2 * DELAY_SAMPLES * steps + 1, 1.0 / steps, window="blackman")
    return b / b.sum()


def decimate(y: np.ndarray, steps: int) -> np.ndarray:
    """Zero-phase: the step-rate history ``y`` (axis 0, a sample every
    ``steps`` steps, first step at sample 0) at the samples."""
    y = np.asarray(y, float)
    if steps == 1:
        return y.copy()
    n = (y.shape[0] - 1) // steps + 1
    b = alias_taps(steps)
    # the edges: held at the end values (the record's edges are trimmed anyway)
    pad = DELAY_SAMPLES * steps
    yp = np.concatenate([np.repeat(y[:1], pad, axis=0), y, np.repeat(y[-1:], pad, axis=0)], axis=0)
    out = signal.fftconvolve(yp, b.reshape((-1,) + (1,) * (y.ndim - 1)), mode="valid", axes=0)
    return out[::steps][:n]


def interpolate(x: np.ndarray, steps: int) -> np.ndarray:
    """A sampled (band-limited) signal at the step rate, (n−1)·steps + 1
    values: zero-stuffed and filtered by the same FIR (×steps), so the
    input's band is kept flat to 0.4·fs (linear interpolation would
    attenuate it by sinc²: 3 % at 0.1·fs, 42 % at 0.4·fs)."""
    x = np.asarray(x, float)
    if steps == 1:
        return x.copy()
    n = x.size
    up = np.zeros((n - 1) * steps + 1)
    up[::steps] = x
    b = alias_taps(steps) * steps
    pad = DELAY_SAMPLES * steps
    upp = np.concatenate([np.zeros(pad), up, np.zeros(pad)])
    # the edges: a held value, not zero, outside the record
    upp[:pad:steps] = x[0]
    upp[pad + up.size + steps - 1::steps] = x[-1]
    return signal.fftconvolve(upp, b, mode="valid")


class CausalDecimator:
    """``alias_taps`` applied causally to channels stepped block by block;
    the output at sample k is the filtered value DELAY_SAMPLES earlier. The
    filter starts in steady state on the first step it sees."""

    def __init__(self, steps: int, n_channels: int):
        self.steps = int(steps)
        self.b = alias_taps(self.steps)
        self.n_channels = n_channels
        self.zi: np.ndarray | None = None
        self.phase = 0          # steps since the last sample, modulo steps

    def process(self, y: np.ndarray) -> np.ndarray:
        """``y`` (steps × channels), consecutive steps of one stream whose
        step 0 is sample 0; returns the values at the steps that are samples
        (stream index a multiple of ``steps``)."""
        y = np.asarray(y, float)
        if self.steps == 1:
            return y.copy()
        if self.zi is None:
            zi1 = signal.lfilter_zi(self.b, [1.0])
            self.zi = zi1[:, None] * y[:1]
        out, self.zi = signal.lfilter(self.b, [1.0], y, axis=0, zi=self.zi)
        first = (-self.phase) % self.steps
        self.phase = (self.phase + y.shape[0]) % self.steps
        return out[first::self.steps]
