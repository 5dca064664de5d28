"""Zero-phase filtering, differentiation and integration in the frequency
domain, on an even (mirror) extension of the record so that its two ends
meet without a jump.

Restoring-force practice (Worden 1990): differentiate only after low-pass
filtering, integrate with the drift removed, and give every channel the
same filter so the equation of motion still holds between them.
"""

from __future__ import annotations

import numpy as np


def _spectrum(x):
    x = np.asarray(x, dtype=float)
    ext = np.concatenate([x, x[::-1]])
    return np.fft.rfft(ext), len(ext)


def _back(X, n_ext, n):
    return np.fft.irfft(X, n_ext)[:n]


def frequencies(n_ext: int, fs: float) -> np.ndarray:
    return np.fft.rfftfreq(n_ext, 1.0 / fs)


def lowpass_gain(f, cutoff_hz, order=4):
    """Butterworth magnitude squared (the gain of a forward-backward pass)."""
    if cutoff_hz is None or not np.isfinite(cutoff_hz):
        return np.ones_like(f)
    return 1.0 / (1.0 + (f / cutoff_hz) ** (2 * order))


def band_gain(f, edge_hz):
    """Gaussian low-pass, gain 1/2 at ``edge_hz``.

    The analysis band uses a Gaussian because its impulse response is the
    most compact for its bandwidth and does not ring: a friction jump smeared
    by it stays within about 0.75/edge_hz of the reversal, so only that much
    must be set aside, where a sharp filter would ring for several periods.
    """
    if edge_hz is None or not np.isfinite(edge_hz):
        return np.ones_like(f)
    return np.exp(-np.log(2.0) * (f / edge_hz) ** 2)


def highpass_gain(f, cutoff_hz, order=2):
    if not cutoff_hz:
        return np.ones_like(f)
    return 1.0 - lowpass_gain(f, cutoff_hz, order)


def apply(x, fs, *, lowpass_hz=None, highpass_hz=None, derivative=0):
    """Filter ``x`` and take its ``derivative``-th time derivative.

    derivative < 0 integrates; the DC bin is then removed (integration
    constants are unknown) and a high-pass at ``highpass_hz`` keeps the
    drift of the integral out.
    """
    n = len(x)
    X, n_ext = _spectrum(x)
    f = frequencies(n_ext, fs)
    w = 2j * np.pi * f
    H = band_gain(f, lowpass_hz) * highpass_gain(f, highpass_hz)
    if derivative > 0:
        H = H * w ** derivative
    elif derivative < 0:
        with np.errstate(divide="ignore", invalid="ignore"):
            H = H / w ** (-derivative)
        H[0] = 0.0
    return _back(X * H, n_ext, n)


def advance(x, n_samples: float):
    """x moved earlier by ``n_samples`` (fractional allowed), band-limited,
    on the mirror extension: undoes a lag of that many samples."""
    n = len(x)
    X, n_ext = _spectrum(x)
    f = np.fft.rfftfreq(n_ext, 1.0)
    return _back(X * np.exp(2j * np.pi * f * n_samples), n_ext, n)


def _fuse(x, a, fs, crossover_hz, lowpass_hz, order):
    """G*D^order(x) + (1 - G)*I^(2-order)(a): position (order 0) or rate
    (order 1) from a position and an acceleration, with complementary
    crossover gains G, 1 - G that add to one."""
    n = len(x)
    X, n_ext = _spectrum(x)
    A, _ = _spectrum(a)
    f = frequencies(n_ext, fs)
    w = 2j * np.pi * f
    G = lowpass_gain(f, crossover_hz, order=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        Ai = A / w ** (2 - order)
    Ai[0] = 0.0
    return _back((G * w ** order * X + (1.0 - G) * Ai) * band_gain(f, lowpass_hz), n_ext, n)


def fuse_rate(x, a, fs, *, crossover_hz, lowpass_hz=None):
    """Velocity from a position ``x`` and an acceleration ``a`` on one time base.

    Below the crossover the derivative of x, above it the integral of a, with
    complementary gains that add to one so nothing is lost at the crossover.
    The acceleration integral's drift is suppressed by the position branch.
    """
    return _fuse(x, a, fs, crossover_hz, lowpass_hz, 1)


def fuse_position(x, a, fs, *, crossover_hz, lowpass_hz=None):
    """Position with the laser's high-frequency noise replaced by the doubly
    integrated acceleration above the crossover."""
    return _fuse(x, a, fs, crossover_hz, lowpass_hz, 0)


def noise_floor(x) -> float:
    """Std of a channel's white noise: the smaller of two estimates.

    - The MAD of the third difference: for an oversampled smooth signal the
      third difference is tiny, while white noise of std s gives one of std
      s*sqrt(20); the median ignores the few large values at friction jumps.
    - The spectral floor in the top fifth of the band, where a recording
      that is not oversampled (signal up to near Nyquist) still has little
      signal: the third difference of such a record is mostly signal.
    """
    x = np.asarray(x, dtype=float)
    d = np.diff(x, 3)
    if len(d) == 0:
        return 0.0
    mad = np.median(np.abs(d - np.median(d)))
    est = 1.4826 * mad / np.sqrt(20.0)
    if len(x) >= 256:
        n = 1 << min(int(np.log2(len(x) // 4)), 12)
        segs = x[: len(x) // n * n].reshape(-1, n)
        segs = segs - segs.mean(axis=1, keepdims=True)
        w = np.hanning(n)
        P = np.mean(np.abs(np.fft.rfft(segs * w, axis=1)) ** 2, axis=0) / np.sum(w * w)
        top = P[int(0.8 * len(P)):-1]
        if len(top):
            # Two-sided white noise of variance s^2 gives P = s^2 per bin.
            est = min(est, float(np.sqrt(np.median(top) / np.log(2))))
    return float(est)
