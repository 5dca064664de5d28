"""The states ``identify explain`` regresses on, and the columns of its
terms over them (cached per term and nonlinear value).

The terms themselves are objects of ``identify.physics``, one per piece of
physics (built-in or a user's own, found through the ``identify.physics``
entry points). Baseline terms: ``inertia``, ``offset`` (a linear model's
constant), ``preload``, ``viscous_damping``, ``coulomb_friction``,
``linear_stiffness``, ``freeplay`` (bilinear stiffness with the gap
s1..s2). Left-out physics: ``cubic_stiffness``, ``quadratic_damping``,
``hysteresis``, ``sensor_delay``, ``parameter_drift``, ``unmodelled_mode``.

States come in pieces: one averaged excitation cycle per sine segment
(periodic, so filters and integrals wrap around) or stretches of raw samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft

from .physics import lookup
from .physics.baseline import HINGE, LINEAR
from .spectral import band_gain


@dataclass
class Piece:
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    load: np.ndarray
    rate_hz: float
    periodic: bool
    edge_hz: float          # analysis band edge (Gaussian, gain 1/2)
    time_s: float           # mid time of the piece in the recording
    segment: int            # index into the prepared segment list
    keep: np.ndarray        # samples fit for comparison
    #: Spectra of the piece's own states, by id: a term searched on a grid
    #: (a mode's frequency) filters the same state once per grid point.
    _spectra: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    #: Band gains on the cosine-transform bins, by length.
    _dct_gain: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def filt(self, x, H):
        """x through the transfer function H(f), periodically or on a mirror
        extension."""
        n_fft = len(x) if self.periodic else 2 * len(x)
        own = any(x is a for a in (self.q, self.qd, self.qdd, self.load))
        X = self._spectra.get(id(x)) if own else None
        if X is None:
            X = np.fft.rfft(x if self.periodic else np.concatenate([x, x[::-1]]))
            if own:
                self._spectra[id(x)] = X
        f = np.fft.rfftfreq(n_fft, 1.0 / self.rate_hz)
        return np.fft.irfft(X * H(f), n_fft)[:len(x)]

    def in_band(self, x):
        """A pointwise nonlinear column (or the columns of a 2-D array)
        through the analysis band, as the recording went through it: model
        and recording compared alike.

        On a raw piece the band's gain is real and even, so filtering the
        mirror extension is a cosine transform (DCT-II, gain, its inverse)
        of the piece itself: half the work of the two transforms of twice
        its length, with the same result."""
        if self.periodic:
            X = np.fft.rfft(x, axis=0)
            g = band_gain(np.fft.rfftfreq(len(x), 1.0 / self.rate_hz), self.edge_hz)
            return np.fft.irfft(X * (g[:, None] if x.ndim == 2 else g), len(x), axis=0)
        n = len(x)
        g = self._dct_gain.get(n)
        if g is None:
            # Bin k of the cosine transform is frequency k*fs/(2n), as in the
            # transform of the mirror extension (whose bin n is zero).
            g = self._dct_gain[n] = band_gain(np.arange(n) * self.rate_hz / (2 * n), self.edge_hz)
        return sfft.idct(sfft.dct(x, type=2, axis=0) * (g[:, None] if x.ndim == 2 else g), type=2, axis=0)


@dataclass
class Context:
    pieces: list
    rotational: bool
    duration_s: float
    breaks: tuple | None = None
    elastic: list | None = None   # per piece: current elastic law at q
    slope: list | None = None     # per piece: its local slope
    inertia: float = 0.0
    #: sensor_delay:<channel> -> its column over the kept samples (built by
    #: explain through the whole pipeline, see explain.delay_column).
    delay_cols: dict = field(default_factory=dict)
    #: ac_coupling:<channel> -> {coefficient: [its column on every sample
    #: of each piece]} (built through the whole pipeline, see
    #: explain.search.coupling_column).
    chain_cols: dict = field(default_factory=dict)
    #: Columns that depend on the states only, by (term, nonlinear value).
    cache: dict = field(default_factory=dict)
    #: Largest |q| and |q'| over the record (decoy columns are built in them).
    scales: tuple = (1.0, 1.0)

    def stack(self, attr):
        return np.concatenate([getattr(p, attr)[p.keep] for p in self.pieces])


def columns(term: str, ctx: Context, nl=None) -> dict:
    """Columns of ``term`` over the kept samples of all pieces."""
    if term in ctx.delay_cols:
        return {"delay_s": ctx.delay_cols[term]}
    key = (term, _hashable(nl))
    cacheable = lookup(term).cacheable
    if cacheable and key in ctx.cache:
        return ctx.cache[key]
    parts = [piece_columns(term, ctx, k, p, nl) for k, p in enumerate(ctx.pieces)]
    out = {name: np.concatenate([d[name] for d in parts]) for name in parts[0]}
    if cacheable:
        if len(ctx.cache) > 256:
            ctx.cache.clear()
        ctx.cache[key] = out
    return out


def _hashable(nl):
    if isinstance(nl, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in nl.items()))
    if isinstance(nl, list):
        return tuple(nl)
    return nl


def piece_columns(term: str, ctx: Context, k: int, p: Piece, nl) -> dict:
    if term in ctx.chain_cols:
        return {n: c[k][p.keep] for n, c in ctx.chain_cols[term].items()}
    t = lookup(term)
    cols = t.columns(p, nl, ctx, k, term)
    if t.pointwise:
        cols = {n: p.in_band(c) for n, c in cols.items()}
    return {n: c[p.keep] for n, c in cols.items()}


#: Model names of the baselines of ``identify explain --baseline``.
BASELINES = {"hinge": HINGE.names, "linear": LINEAR.names}
