"""Segments of a recording: found from the signal when the file has no
segment table, classified (sine / sweep / random), and each sine segment's
excitation frequency measured from the data rather than trusted from a plan.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from .recording import Segment


def sine_frequency(x, fs: float) -> float:
    """Excitation frequency [Hz] of a sine-dominated stretch.

    Peak of a zero-padded Hann spectrum, then refined by least squares on a
    sine with free phase and offset, so the estimate is well below one bin.
    """
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    nfft = 1 << int(np.ceil(np.log2(n * 8)))
    spec = np.abs(np.fft.rfft(x * np.hanning(n), nfft))
    spec[0] = 0.0
    k = int(np.argmax(spec))
    if 0 < k < len(spec) - 1:
        a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2 * b + c)
    f0 = k * fs / nfft
    t = np.arange(n) / fs

    def cost(f):
        X = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones(n)])
        r = x - X @ np.linalg.lstsq(X, x, rcond=None)[0]
        return r @ r

    df = fs / n
    res = optimize.minimize_scalar(cost, bounds=(max(f0 - df, 1e-9), f0 + df), method="bounded",
                                   options={"xatol": 1e-7 * max(f0, 1.0)})
    return float(res.x)


def harmonic_share(x, fs: float, f0: float, n_harmonics: int = 10) -> float:
    """Share of the variance of ``x`` carried by f0 and its harmonics."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    t = np.arange(n) / fs
    cols = []
    for h in range(1, n_harmonics + 1):
        if h * f0 >= fs / 2:
            break
        cols += [np.sin(2 * np.pi * h * f0 * t), np.cos(2 * np.pi * h * f0 * t)]
    if not cols:
        return 0.0  # at or above the Nyquist frequency: no resolvable sine
    X = np.column_stack(cols)
    # Normal equations: the harmonics are nearly orthogonal over whole
    # cycles, so this is well conditioned and far faster than lstsq.
    b = X.T @ x
    coef = np.linalg.solve(X.T @ X + 1e-12 * np.eye(X.shape[1]), b)
    explained = coef @ b
    return float(explained / max(x @ x, 1e-300))


def classify(x, fs: float) -> tuple[str, float]:
    """('sine', f0), ('sweep', nan) or ('random', nan) for a stretch of force."""
    f0 = sine_frequency(x, fs)
    if harmonic_share(x, fs, f0) > 0.9:
        return "sine", f0
    # A sweep's zero-crossing rate drifts steadily; random excitation's does not.
    xc = x - np.mean(x)
    zc = np.flatnonzero(np.diff(np.signbit(xc)))
    if len(zc) > 8:
        period = np.diff(zc)
        trend = np.corrcoef(np.arange(len(period)), period)[0, 1]
        if abs(trend) > 0.7:
            return "sweep", float("nan")
    return "random", float("nan")


def detect_segments(force, fs: float, *, rest_frac: float = 0.05,
                    step_frac: float = 0.15) -> list[Segment]:
    """Split a record into segments of steady excitation and rests.

    A rest is where the force envelope falls below ``rest_frac`` of its
    largest value; within an active stretch a new segment starts where the
    envelope or the local frequency steps by more than ``step_frac`` and
    stays there, as it does between the levels of a stepped-sine test.
    """
    x = np.asarray(force, dtype=float)
    x = x - np.median(x)
    n = len(x)
    env_win = max(int(0.05 * fs), 8)
    env = np.sqrt(np.convolve(x ** 2, np.ones(env_win) / env_win, mode="same"))
    peak = np.max(env)
    active = env > rest_frac * peak
    # Clean short flickers of activity or rest (shorter than two envelope windows).
    active = _remove_short_runs(active, 2 * env_win)
    segments = []
    min_len = max(int(0.1 * fs), 16)
    for first, last in _runs(active):
        # The smoothed envelope blurs the edges by half a window: move them to
        # the first and last samples that really carry the drive.
        strong = np.flatnonzero(np.abs(x[first:last + 1]) > 0.3 * np.max(np.abs(x[first:last + 1])))
        first, last = first + strong[0], first + strong[-1]
        pieces = _split_steps(x[first:last + 1], fs, step_frac)
        # Short pieces are transients: at the end of a stretch the decay after
        # the drive stops (dropped), elsewhere a level change settling
        # (merged into the piece that follows).
        while len(pieces) > 1 and pieces[-1][1] - pieces[-1][0] < min_len:
            pieces.pop()
        merged: list[tuple[int, int]] = []
        for a, b in pieces:
            if merged and merged[-1][1] - merged[-1][0] < min_len:
                a = merged.pop()[0]
            merged.append((a, b))
        for f2, l2 in merged:
            segments.append((first + f2, first + l2))
    out, prev = [], 0
    for i, (a, b) in enumerate(segments):
        if a > prev:
            out.append(Segment(index=-1, kind="rest", first=prev, last=a - 1))
        out.append(Segment(index=i, kind="unknown", first=a, last=b))
        prev = b + 1
    if prev < n:
        out.append(Segment(index=-1, kind="rest", first=prev, last=n - 1))
    return out


def _runs(mask):
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _remove_short_runs(mask, min_len):
    m = mask.copy()
    for val in (True, False):
        d = np.diff(np.concatenate([[not val], m == val, [not val]]).astype(int))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        for s, e in zip(starts, ends):
            if e - s < min_len and s > 0 and e < len(m):
                m[s:e] = not val
    return m


def _split_steps(x, fs, step_frac):
    """Split an active stretch where amplitude or zero-crossing period steps."""
    n = len(x)
    xc = x - np.mean(x)
    up = np.flatnonzero((xc[:-1] < 0) & (xc[1:] >= 0))
    if len(up) < 6:
        return [(0, n - 1)]
    # Per cycle (between upward zero crossings): period and RMS amplitude.
    per = np.diff(up).astype(float)
    # Steps only mean something for periodic excitation: a random or swept
    # drive has no steady cycle to compare, so its stretch stays whole.
    if np.median(np.abs(per - np.median(per))) > 0.1 * np.median(per):
        return [(0, n - 1)]
    amp = np.array([np.sqrt(np.mean(xc[a:b] ** 2)) for a, b in zip(up[:-1], up[1:])])
    from scipy import signal  # only when a record has no segment table: a slow import

    med_per = signal.medfilt(per, 5)
    med_amp = signal.medfilt(amp, 5)
    cuts = []
    for i in range(1, len(per)):
        if (abs(med_amp[i] - med_amp[i - 1]) > step_frac * max(med_amp[i - 1], 1e-300)
                or abs(med_per[i] - med_per[i - 1]) > step_frac * med_per[i - 1]):
            if not cuts or i - cuts[-1] > 3:
                cuts.append(i)
    bounds = [0] + [int(up[c]) for c in cuts] + [n]
    return [(a, b - 1) for a, b in zip(bounds[:-1], bounds[1:]) if b - a > 1]
