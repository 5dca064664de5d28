"""Checks of signal quality that decide whether a channel can be trusted."""

from __future__ import annotations

import numpy as np

#: Shortest run of equal samples at an extreme that counts as a flat top.
MIN_FLAT_RUN = 3


def _flat_run_samples(at_extreme: np.ndarray) -> int:
    """Samples inside runs of >= MIN_FLAT_RUN consecutive True values."""
    edges = np.diff(np.concatenate(([0], at_extreme.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    lengths = ends - starts
    return int(lengths[lengths >= MIN_FLAT_RUN].sum())


def clipped_fraction(x) -> float:
    """Share of samples sitting in flat tops at the channel's extreme values.

    A saturated ADC or amplifier holds its limit for several samples, while
    a noisy signal touches its maximum once: only runs of at least three
    equal consecutive samples at the global max or min count.  Non-finite
    samples are ignored.  A constant channel counts as fully clipped.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    finite = x[np.isfinite(x)]
    if finite.size == 0:
        return 0.0
    hi, lo = finite.max(), finite.min()
    n = _flat_run_samples(x == hi)
    if lo != hi:
        n += _flat_run_samples(x == lo)
    return n / finite.size
