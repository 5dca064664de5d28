"""Measured FRFs of a known model, for tests and benchmarks: the receptance
of Z = (1 + iη) K − ω² M by a sparse solve at each frequency, with optional
relative complex noise."""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla

from .rfm import MeasuredColumn, MeasuredSet


def receptance(K, M, eta, rows, ref, freq_hz):
    rows = np.asarray(rows)
    n = K.shape[0]
    e = np.zeros(n, dtype=complex)
    e[ref] = 1.0
    H = np.empty((rows.size, len(freq_hz)), dtype=complex)
    Kc, Mc = K.tocsc(), M.tocsc()
    for k, f in enumerate(freq_hz):
        w = 2 * np.pi * f
        H[:, k] = spla.splu(((1 + 1j * eta) * Kc - w * w * Mc).tocsc()).solve(e)[rows]
    return H


def measured_set(K, M, eta, rows, refs, freq_hz, noise=0.0, seed=0):
    """One MeasuredColumn per reference; ``noise``: relative std of complex
    Gaussian noise on every FRF value (e.g. 0.01 for 1 %)."""
    rng = np.random.default_rng(seed)
    cols = []
    for ref in np.atleast_1d(refs):
        H = receptance(K, M, eta, rows, int(ref), freq_hz)
        if noise:
            H = H * (1 + noise / np.sqrt(2) * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)))
        cols.append(MeasuredColumn(int(ref), np.asarray(rows), H))
    return MeasuredSet(np.asarray(freq_hz, float), cols, ["synthetic"])
