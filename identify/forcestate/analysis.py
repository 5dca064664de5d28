"""The force-state map of the paper's Fig. 4: the measured restoring moment
f = M - J*theta_ddot (Eq. 2) over the (theta, theta_dot) plane, its gridded
bin means, and two sections through it that show the stiffness (f against
theta at small rate, both velocity signs) and the damping (f against rate in
the middle of the free-play gap).

Nothing here assumes Eq. 3. The effective inertia J, when not given, comes
from a linear least-squares fit of the applied moment on

    [theta_ddot, theta_dot (one column per excitation frequency), sign(theta_dot),
     one offset per further frequency, piecewise-linear hats in theta on n_knots knots]

over the samples of all excitation segments away from velocity reversals
(also when the map is restricted to one frequency: J belongs to the fin). The hats stand for any
elastic law (the free-play break points fall anywhere between knots, which
is why the default knot count is well above a dozen: with 12 knots a kink
between two knots is mis-modelled and that error leaks into J by 5 to 10 %).
The same fit gives a model-free elastic curve g(theta), whose softest
stretch marks the free-play gap used for the damping section.

Its figures are in :mod:`.figures`, its files in :mod:`.files`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..conditioning import HingeData, hinge_data
from ..errors import RecordingError

#: Samples within this fraction of a segment's peak rate count as "near a reversal".
REVERSAL_REL_RATE = 0.05
#: Default knot count of the piecewise-linear elastic basis of the J fit.
N_KNOTS = 48
#: Relative tolerance that puts a segment at a requested frequency.
FREQ_TOL = 0.03


# --------------------------------------------------------------------------
# units and labels
# --------------------------------------------------------------------------

def axis_units(rotational: bool) -> dict:
    """Units of position, rate, restoring force and inertia."""
    if rotational:
        return {"theta": "rad", "theta_dot": "rad/s", "f": "N*m", "J": "kg*m^2"}
    return {"theta": "m", "theta_dot": "m/s", "f": "N", "J": "kg"}


# --------------------------------------------------------------------------
# samples
# --------------------------------------------------------------------------

def near_reversals(qd, segments, fs, band_hz, noise_qd=0.0, rel_rate=REVERSAL_REL_RATE):
    """True for samples near a velocity reversal (or stuck): the rate is
    below ``rel_rate`` of the segment's peak (99.5th percentile) or a few
    noise std, or a sign change lies within the reach of the analysis and
    anti-alias filters (0.3/band + 3 samples)."""
    near = np.zeros(len(qd), dtype=bool)
    for s in segments:
        sl = s.slice()
        v = qd[sl]
        if len(v) == 0:
            continue
        peak = np.quantile(np.abs(v), 0.995)
        near[sl] = np.abs(v) < max(rel_rate * peak, 4.0 * noise_qd)
    sc = np.flatnonzero(np.signbit(qd[:-1]) != np.signbit(qd[1:]))
    near[sc] = True
    near[np.minimum(sc + 1, len(qd) - 1)] = True
    guard = int(np.ceil(0.3 * fs / max(band_hz, 1e-9))) + 3
    k = np.ones(2 * guard + 1)
    return np.convolve(near.astype(float), k, mode="same") > 0


def hat_basis(x, knots):
    """Piecewise-linear 'hat' functions on ``knots`` evaluated at ``x``
    (a partition of unity inside the knot span, constant beyond)."""
    x = np.clip(np.asarray(x, float), knots[0], knots[-1])
    n = len(knots)
    i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, n - 2)
    t = (x - knots[i]) / (knots[i + 1] - knots[i])
    B = np.zeros((len(x), n))
    r = np.arange(len(x))
    B[r, i] = 1.0 - t
    B[r, i + 1] += t
    return B


@dataclass
class ElasticFit:
    """The model-free fit M = J*qdd + C_g*qd + Fc*sign(qd) + g(q) + P_g, with
    a viscous coefficient C_g and an offset P_g per frequency group g."""

    J: float
    J_estimated: bool
    knots: np.ndarray
    g: np.ndarray                 # elastic curve at the knots
    damping: dict                 # frequency group label -> C
    offsets: dict                 # frequency group label -> offset of g (first group: 0)
    Fc: float
    counts: np.ndarray            # fit samples per knot interval
    rms_residual: float
    n_samples: int

    def elastic(self, q):
        return hat_basis(q, self.knots) @ self.g

    def viscous(self, qd, group):
        """C*qd with each sample's own group coefficient (0 for unknown groups)."""
        c = np.zeros(len(qd))
        for g, C in self.damping.items():
            c[np.asarray(group) == g] = C
        return c * qd

    def offset(self, group):
        """Each sample's group offset of the elastic curve."""
        o = np.zeros(len(group))
        for g, v in self.offsets.items():
            o[np.asarray(group) == g] = v
        return o

    def slopes(self):
        return np.diff(self.g) / np.diff(self.knots)

    def gap(self) -> tuple[float, float] | None:
        """The softest contiguous stretch of g (the free-play gap), or None
        when the curve has no soft stretch worth the name."""
        s = self.slopes()
        ok = self.counts >= max(5, 0.002 * self.counts.sum())
        if ok.sum() < 4:
            return None
        lo, hi = np.quantile(s[ok], [0.1, 0.9])
        if not (hi > 0 and hi > 2.0 * max(lo, 0.0)):
            return None
        thr = np.sqrt(max(lo, 1e-3 * hi) * hi)
        soft = ok & (s < thr)
        best, cur, start = (0, 0, 0), 0, 0
        for i, flag in enumerate(soft):
            if flag:
                if cur == 0:
                    start = i
                cur += 1
                if cur > best[0]:
                    best = (cur, start, i)
            else:
                cur = 0
        if best[0] == 0:
            return None
        return float(self.knots[best[1]]), float(self.knots[best[2] + 1])


def elastic_fit(q, qd, qdd, load, keep, groups=None, *, J=None, n_knots=N_KNOTS,
                source="") -> ElasticFit:
    """Least-squares fit of the applied moment with a flexible elastic law.

    ``keep`` selects the samples to use (away from reversals); ``groups``
    gives each sample a label (e.g. its excitation frequency) with its own
    viscous coefficient, so that damping falling with frequency does not
    leak into J. With ``J`` given, M - J*qdd is fitted instead.
    """
    keep = np.asarray(keep, bool)
    if keep.sum() < 4 * n_knots:
        raise RecordingError(source, f"only {int(keep.sum())} samples away from velocity reversals; "
                             "too few for a force-state map")
    qk, vk, ak, yk = q[keep], qd[keep], qdd[keep], load[keep]
    gk = np.zeros(len(qk), int) if groups is None else np.asarray(groups)[keep]
    labels = list(dict.fromkeys(gk.tolist()))
    lo, hi = float(qk.min()), float(qk.max())
    if not hi > lo:
        raise RecordingError(source, "the position does not vary: no force-state map")
    knots = np.linspace(lo, hi, n_knots)
    H = hat_basis(qk, knots)
    cols = []
    if J is None:
        cols.append(ak)
    cols += [vk * (gk == g) for g in labels]
    cols.append(np.sign(vk))
    # Each further group gets its own offset (the preload may differ between
    # frequencies); the hats carry the first group's.
    cols += [(gk == g).astype(float) for g in labels[1:]]
    n_lin = len(cols)
    X = np.column_stack(cols + [H])
    y = yk - (0.0 if J is None else J * ak)
    scale = np.sqrt(np.mean(X ** 2, axis=0))
    scale[scale == 0] = 1.0
    Xs = X / scale
    # A whisper of second-difference penalty on g: it only decides knots
    # with no data (between measured orbits) and leaves the rest alone.
    D = np.diff(np.eye(n_knots), 2, axis=0)
    R = np.zeros((n_knots - 2, X.shape[1]))
    R[:, n_lin:] = D / scale[n_lin:]
    # (Both the residual and D @ g are forces, so the weight is unit-free.)
    lam = 1e-6 * len(y)
    # Normal equations of the scaled, penalised problem (a few dozen
    # columns against up to millions of rows).
    G = Xs.T @ Xs + lam * (R.T @ R)
    rhs = Xs.T @ y
    try:
        c = np.linalg.solve(G, rhs)
    except np.linalg.LinAlgError:
        c = np.linalg.lstsq(G, rhs, rcond=None)[0]
    c = c / scale
    r = y - X @ c
    k = 0
    if J is None:
        J_val, k = float(c[0]), 1
    else:
        J_val = float(J)
    damping = {g: float(c[k + i]) for i, g in enumerate(labels)}
    Fc = float(c[k + len(labels)])
    offsets = {labels[0]: 0.0}
    offsets.update({g: float(c[k + len(labels) + 1 + i]) for i, g in enumerate(labels[1:])})
    g = c[n_lin:]
    idx = np.clip(np.searchsorted(knots, qk, side="right") - 1, 0, n_knots - 2)
    counts = np.bincount(idx, minlength=n_knots - 1)
    return ElasticFit(J=J_val, J_estimated=J is None, knots=knots, g=g, damping=damping,
                      offsets=offsets, Fc=Fc,
                      counts=counts, rms_residual=float(np.sqrt(np.mean(r ** 2))),
                      n_samples=int(len(yk)))


@dataclass
class ForceStateSamples:
    """Every sample of the selected non-rest segments, with its restoring force."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    load: np.ndarray
    f: np.ndarray
    segment: np.ndarray           # index of the segment each sample is from
    frequency_hz: np.ndarray      # that segment's excitation frequency (NaN if none)
    group: np.ndarray             # damping group of the elastic fit (frequency label)
    near_reversal: np.ndarray     # True near velocity reversals / sticking
    J: float
    fit: ElasticFit
    data: HingeData
    frequency_filter: float | None
    segments: list = field(default_factory=list)

    @property
    def rotational(self) -> bool:
        return self.data.rotational

    @property
    def units(self) -> dict:
        return axis_units(self.rotational)


class RestoringSamples(NamedTuple):
    q: np.ndarray
    qd: np.ndarray
    f: np.ndarray
    data: HingeData
    J: float


def _freq_key(f):
    return float(np.round(f, 6)) if np.isfinite(f) else -1.0


def collect(rec, *, J=None, frequency_hz=None, n_knots=N_KNOTS, data: HingeData | None = None,
            ) -> ForceStateSamples:
    """States, restoring force and the elastic fit for the non-rest segments
    of ``rec`` (only those within 3 % of ``frequency_hz`` when given).

    J, when not given, is estimated from all non-rest segments (J belongs
    to the fin, not to a frequency, and several frequencies pin it better);
    each excitation frequency gets its own viscous column.
    """
    hd = data if data is not None else hinge_data(rec)
    active = [s for s in hd.segments if s.kind != "rest" and s.n_samples >= 16]
    if not active:
        raise RecordingError(rec.source, "holds no excitation segment: nothing to map")
    near = near_reversals(hd.qd, active, hd.fs, hd.band_hz, hd.noise.get("qd", 0.0))
    sel = np.zeros(hd.n, bool)
    seg_of = np.full(hd.n, -1, int)
    freq_of = np.full(hd.n, np.nan)
    for s in active:
        sel[s.slice()] = True
        seg_of[s.slice()] = s.index
        freq_of[s.slice()] = s.frequency_hz if s.kind == "sine" else np.nan
    # One viscous column per excitation frequency (frequencies within the
    # tolerance share one; segments without a frequency share another).
    keys = sorted({_freq_key(s.frequency_hz if s.kind == "sine" else np.nan) for s in active})
    merged, last = {}, None
    for k in keys:
        if last is not None and k > 0 and last > 0 and k <= last * (1 + FREQ_TOL):
            merged[k] = merged[last]
        else:
            merged[k] = k
        last = k
    groups = np.full(hd.n, -1.0)
    for s in active:
        groups[s.slice()] = merged[_freq_key(s.frequency_hz if s.kind == "sine" else np.nan)]
    fit = elastic_fit(hd.q, hd.qd, hd.qdd, hd.load, sel & ~near, groups, J=J, n_knots=n_knots,
                      source=rec.source)
    Jv = fit.J
    chosen = active
    if frequency_hz is not None:
        chosen = [s for s in active if s.kind == "sine" and np.isfinite(s.frequency_hz)
                  and abs(s.frequency_hz - frequency_hz) <= FREQ_TOL * frequency_hz]
        if not chosen:
            have = sorted({round(s.frequency_hz, 3) for s in active if s.kind == "sine"})
            raise RecordingError(rec.source, f"no sine segment within 3 % of {frequency_hz:g} Hz "
                                 f"(sine frequencies: {', '.join(f'{f:g}' for f in have) or 'none'})")
    m = np.zeros(hd.n, bool)
    for s in chosen:
        m[s.slice()] = True
    f = hd.load - Jv * hd.qdd
    return ForceStateSamples(q=hd.q[m], qd=hd.qd[m], qdd=hd.qdd[m], load=hd.load[m], f=f[m],
                             segment=seg_of[m], frequency_hz=freq_of[m], group=groups[m],
                             near_reversal=near[m],
                             J=Jv, fit=fit, data=hd, frequency_filter=frequency_hz,
                             segments=chosen)


def restoring_samples(rec, *, J=None, frequency_hz=None) -> RestoringSamples:
    """The measured restoring force f = M - J*theta_ddot (Eq. 2) at every
    sample of the non-rest segments.

    Returns (q, qd, f, data, J): the states and f on those samples, the
    record-wide :class:`HingeData` they came from, and the J used (the
    given one, or the least-squares estimate described in the module doc).
    """
    s = collect(rec, J=J, frequency_hz=frequency_hz)
    return RestoringSamples(s.q, s.qd, s.f, s.data, s.J)


def estimate_inertia(rec, **kw) -> float:
    """J from the model-free fit (see the module doc)."""
    return collect(rec, **kw).J


# --------------------------------------------------------------------------
# gridded map
# --------------------------------------------------------------------------

@dataclass
class ForceStateMap:
    """Bin means of f on an n_theta x n_theta_dot grid (index [i_theta, j_rate]).

    ``f_mean`` is NaN where a bin holds fewer than ``min_count`` samples;
    ``f_filled`` additionally interpolates (linearly) empty bins that lie
    inside the convex hull of the measured points and within ``max_hole``
    bins of a measured one, and is NaN elsewhere: nothing is extrapolated.
    """

    theta_edges: np.ndarray
    theta_dot_edges: np.ndarray
    f_mean: np.ndarray
    count: np.ndarray
    f_std: np.ndarray
    theta_mean: np.ndarray
    theta_dot_mean: np.ndarray
    f_filled: np.ndarray
    fill: str
    max_hole: int

    @property
    def theta(self):
        e = self.theta_edges
        return 0.5 * (e[1:] + e[:-1])

    @property
    def theta_dot(self):
        e = self.theta_dot_edges
        return 0.5 * (e[1:] + e[:-1])

    @property
    def shape(self):
        return self.f_mean.shape

    @property
    def filled(self):
        """True for bins whose value was interpolated, not measured."""
        return np.isnan(self.f_mean) & np.isfinite(self.f_filled)

    def zero_rate_index(self) -> int:
        """Column of the bin that holds theta_dot = 0."""
        e = self.theta_dot_edges
        return int(np.clip(np.searchsorted(e, 0.0, side="right") - 1, 0, len(e) - 2))

    def long_table(self):
        """(theta, theta_dot, f_mean, count) rows, theta varying slowest."""
        T, V = np.meshgrid(self.theta, self.theta_dot, indexing="ij")
        return T.ravel(), V.ravel(), self.f_mean.ravel(), self.count.ravel()


def grid_map(q, qd, f, n=(41, 41), *, theta_range=None, theta_dot_range=None, min_count=1,
             fill="holes", max_hole=2) -> ForceStateMap:
    """Grid the force-state samples into bin means.

    The rate axis is symmetric about zero by default, so with an odd bin
    count the middle bin is centred on theta_dot = 0 and holds both sides of
    every reversal alike. ``fill``: "none", "holes" (empty bins within
    ``max_hole`` bins of data) or "hull" (every empty bin inside the convex
    hull of the measured points); interpolation is linear on the measured
    bin means and never reaches beyond their hull.
    """
    q, qd, f = (np.asarray(a, float).ravel() for a in (q, qd, f))
    ok = np.isfinite(q) & np.isfinite(qd) & np.isfinite(f)
    q, qd, f = q[ok], qd[ok], f[ok]
    if len(q) == 0:
        raise ValueError("no finite samples to grid")
    nq, nv = (int(v) for v in np.broadcast_to(np.asarray(n, dtype=float), (2,)))  # n or (nq, nv)
    if theta_range is None:
        lo, hi = float(q.min()), float(q.max())
        pad = 1e-9 * max(abs(lo), abs(hi), 1e-300)
        theta_range = (lo - pad, hi + pad)
    if theta_dot_range is None:
        vm = float(np.max(np.abs(qd))) * (1 + 1e-9) or 1.0
        theta_dot_range = (-vm, vm)
    eq = np.linspace(theta_range[0], theta_range[1], nq + 1)
    ev = np.linspace(theta_dot_range[0], theta_dot_range[1], nv + 1)
    iq = np.searchsorted(eq, q, side="right") - 1
    iv = np.searchsorted(ev, qd, side="right") - 1
    inside = (iq >= 0) & (iq < nq) & (iv >= 0) & (iv < nv)
    flat = iq[inside] * nv + iv[inside]
    size = nq * nv
    cnt = np.bincount(flat, minlength=size).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        s1 = np.bincount(flat, weights=f[inside], minlength=size)
        s2 = np.bincount(flat, weights=f[inside] ** 2, minlength=size)
        sq = np.bincount(flat, weights=q[inside], minlength=size)
        sv = np.bincount(flat, weights=qd[inside], minlength=size)
        good = cnt >= min_count
        mean = np.where(good, s1 / cnt, np.nan)
        std = np.where(good & (cnt > 1), np.sqrt(np.maximum(s2 / cnt - (s1 / cnt) ** 2, 0.0)), np.nan)
        qm = np.where(good, sq / cnt, np.nan)
        vm_ = np.where(good, sv / cnt, np.nan)
    shape = (nq, nv)
    mean, std, qm, vm_ = (a.reshape(shape) for a in (mean, std, qm, vm_))
    count = cnt.reshape(shape).astype(int)
    filled = _fill(mean, qm, vm_, eq, ev, fill, max_hole)
    return ForceStateMap(theta_edges=eq, theta_dot_edges=ev, f_mean=mean, count=count, f_std=std,
                         theta_mean=qm, theta_dot_mean=vm_, f_filled=filled, fill=fill,
                         max_hole=max_hole)


def _near(mask, k):
    """True within ``k`` bins (chessboard distance) of a True bin of ``mask``."""
    if k <= 0:
        return mask.copy()
    c = np.pad(mask.astype(int), ((k + 1, k), (k + 1, k))).cumsum(0).cumsum(1)
    n0, n1 = mask.shape
    w = 2 * k + 1
    box = c[w:w + n0, w:w + n1] - c[:n0, w:w + n1] - c[w:w + n0, :n1] + c[:n0, :n1]
    return box > 0


def _fill(mean, qm, vm, eq, ev, mode, max_hole):
    out = mean.copy()
    if mode == "none":
        return out
    if mode not in ("holes", "hull"):
        raise ValueError(f"fill must be 'none', 'holes' or 'hull', got {mode!r}")
    have = np.isfinite(mean)
    if have.sum() < 3 or have.all():
        return out
    from scipy.spatial import Delaunay, QhullError
    # Interpolate in bin-index space so both axes weigh alike, from each
    # measured bin's mean position (where its mean value belongs; a linear
    # law is then reproduced exactly). A tiny fixed jitter keeps points off
    # exact lattice positions, where degenerate triangles would send the
    # point location on long walks.
    I, Jv = np.meshgrid(np.arange(mean.shape[0]), np.arange(mean.shape[1]), indexing="ij")
    fi = (qm[have] - eq[0]) / (eq[1] - eq[0]) - 0.5
    fj = (vm[have] - ev[0]) / (ev[1] - ev[0]) - 0.5
    pts = np.column_stack([fi, fj])
    pts += np.random.default_rng(0).uniform(-1e-6, 1e-6, pts.shape)
    vals = mean[have]
    want = ~have
    if mode == "holes":
        want &= _near(have, max_hole)
    if not want.any():
        return out
    try:
        tri = Delaunay(pts)
    except (QhullError, ValueError):
        return out
    xi = np.column_stack([I[want], Jv[want]]).astype(float)
    simplex = tri.find_simplex(xi)
    res = np.full(len(xi), np.nan)
    ok = simplex >= 0                                  # outside the hull: left empty
    if ok.any():
        T = tri.transform[simplex[ok]]
        b2 = np.einsum("nij,nj->ni", T[:, :2, :], xi[ok] - T[:, 2, :])
        bary = np.column_stack([b2, 1.0 - b2.sum(axis=1)])
        res[ok] = np.sum(bary * vals[tri.simplices[simplex[ok]]], axis=1)
    out[want] = res
    return out


# --------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------

@dataclass
class StiffnessSection:
    """f against theta for small rates, split by the sign of the rate.

    ``y`` is what the section shows: f with the viscous part C*theta_dot
    removed, C from the elastic fit of all the data (one per excitation
    frequency; inside a narrow rate band C and Fc cannot be told apart), so
    the two branches are the elastic curve shifted by +-Fc and nothing else;
    ``f_pos``/``f_neg`` are the branch means of y per theta bin.
    """

    rel_band: float               # the band, as a fraction of each segment's peak rate
    band: float                   # the widest absolute rate the band admits
    in_band: np.ndarray           # mask over the samples
    positive: np.ndarray          # mask: in band, theta_dot > 0, away from reversals
    negative: np.ndarray          # mask: in band, theta_dot < 0, away from reversals
    transition: np.ndarray        # mask: in band but within the reversal guard
    y: np.ndarray                 # f less the viscous part, on all samples
    theta_bins: np.ndarray        # centres of the theta bins of the branch means
    f_pos: np.ndarray             # branch means of y per theta bin (NaN where empty)
    f_neg: np.ndarray
    r_pos: np.ndarray             # branch means of y - g(theta) per theta bin: the offset of
    r_neg: np.ndarray             # each branch from the elastic curve, free of the slope in a bin
    gap: float                    # branch separation at equal theta and zero rate (= 2 Fc)
    gap_stderr: float
    viscous: dict                 # the viscous coefficients removed, per frequency group
    gap_by_group: dict = field(default_factory=dict)  # 2 Fc per frequency group

    def branch_difference(self) -> np.ndarray:
        """Per theta bin, the (+) branch's offset from the elastic curve less
        the (-) branch's (NaN unless the bin holds both)."""
        return self.r_pos - self.r_neg

    def branch_gap(self) -> float:
        """Median of the per-bin branch difference over the bins holding both."""
        d = self.branch_difference()
        d = d[np.isfinite(d)]
        return float(np.median(d)) if len(d) else float("nan")


#: Candidate rate bands of the stiffness section, as fractions of each segment's peak rate.
STIFFNESS_BANDS = (0.10, 0.15, 0.20, 0.30, 0.40, 0.50)


def _overlap(q, a, b, knots, min_each=3):
    """Samples lying in knot intervals that hold at least ``min_each``
    samples of both masks ``a`` and ``b``."""
    n = len(knots) - 1
    idx = np.clip(np.searchsorted(knots, q, side="right") - 1, 0, n - 1)
    ca = np.bincount(idx[a], minlength=n)
    cb = np.bincount(idx[b], minlength=n)
    ok = (ca >= min_each) & (cb >= min_each)
    return ok[idx]


def _segment_peaks(qd, segment):
    peak = np.zeros(len(qd))
    for k in np.unique(segment):
        m = segment == k
        peak[m] = np.quantile(np.abs(qd[m]), 0.995)
    return peak


def _ols(X, y):
    c, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ c
    dof = max(len(y) - X.shape[1], 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.pinv(X.T @ X)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(X.shape[1], np.nan)
    return c, se


def stiffness_section(s: ForceStateSamples, *, rel_band=None, n_bins=40) -> StiffnessSection:
    """Samples whose rate is within ``rel_band`` of their segment's peak rate
    (each dwell contributes the ends of its stroke, whatever its speed),
    both branches, less the viscous part of the elastic fit. The gap
    between the branches at equal theta comes from a regression on a shared
    piecewise-linear elastic curve and sign(theta_dot), on the samples away
    from the reversal guard where both branches meet, per excitation
    frequency (pooled by inverse variance).

    Without ``rel_band`` the band is the narrowest of :data:`STIFFNESS_BANDS`
    that leaves each branch enough samples outside the reversal guard at a
    common theta (at high frequency the guard, fixed in time, covers a
    larger share of the rate range)."""
    peak = _segment_peaks(s.qd, s.segment)
    need = max(50, int(0.01 * len(s.q)))
    knots = s.fit.knots
    labels = sorted(set(s.group.tolist()))
    for rb in ((rel_band,) if rel_band is not None else STIFFNESS_BANDS):
        in_band = np.abs(s.qd) <= rb * peak
        clean = in_band & ~s.near_reversal
        pos = clean & (s.qd > 0)
        neg = clean & (s.qd < 0)
        # Only where both branches have samples at the same theta, and from
        # the same excitation frequency (whose hinge may differ from the
        # next one's), does the offset between them mean Fc.
        both = np.zeros(len(s.q), bool)
        for g in labels:
            ing = s.group == g
            both |= ing & _overlap(s.q, pos & ing, neg & ing, knots)
        if (both & pos).sum() >= need and (both & neg).sum() >= need:
            break
    rel_band = rb
    y = s.f - s.fit.viscous(s.qd, s.group) - s.fit.offset(s.group)
    per_group = {}
    for g in labels:
        m = both & (pos | neg) & (s.group == g)
        if (m & pos).sum() < 10 or (m & neg).sum() < 10:
            continue
        H = hat_basis(s.q[m], knots)
        used = H.sum(axis=0) > 0
        X = np.column_stack([np.sign(s.qd[m]), H[:, used]])
        c, se = _ols(X, y[m])
        per_group[g] = (2 * c[0], 2 * se[0], int(m.sum()))
    gap, gap_se = np.nan, np.nan
    if per_group:
        v = np.array([x[0] for x in per_group.values()])
        e = np.array([max(x[1], 1e-12) for x in per_group.values()])
        w = 1.0 / e ** 2
        gap = float(np.sum(w * v) / np.sum(w))
        gap_se = float(1.0 / np.sqrt(np.sum(w)))
    edges = np.linspace(s.q.min(), s.q.max(), n_bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])

    resid = y - s.fit.elastic(s.q)

    def means(mask, val=y):
        idx = np.clip(np.searchsorted(edges, s.q[mask], side="right") - 1, 0, n_bins - 1)
        c = np.bincount(idx, minlength=n_bins)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(c >= 3, np.bincount(idx, weights=val[mask], minlength=n_bins) / c, np.nan)

    return StiffnessSection(rel_band=rel_band,
                            band=float(np.max(rel_band * peak)) if len(peak) else np.nan,
                            in_band=in_band, positive=pos, negative=neg,
                            transition=in_band & s.near_reversal, y=y, theta_bins=centres,
                            f_pos=means(pos), f_neg=means(neg), r_pos=means(pos, resid),
                            r_neg=means(neg, resid), gap=float(gap),
                            gap_stderr=float(gap_se), viscous=dict(s.fit.damping),
                            gap_by_group={g: v[0] for g, v in per_group.items()})


@dataclass
class DampingFit:
    """One line pair of the damping section: f = a + C*v + (jump/2)*sign(v) + k*(q - q_c)."""

    slope: float                  # viscous coefficient C (common to both branches)
    slope_stderr: float
    jump: float                   # branch separation at zero rate (= 2 Fc)
    jump_stderr: float
    intercept: float              # mean of the branches at zero rate and theta_c
    local_stiffness: float        # d f / d theta removed inside the band
    n: int

    def line(self, v):
        """The fitted f at theta_c (sign(0) = 0: the mean of the branches)."""
        return self.intercept + self.slope * v + 0.5 * self.jump * np.sign(v)


@dataclass
class DampingSection:
    """f against the rate for theta near the middle of the free-play gap."""

    theta_c: float
    half_width: float
    gap: tuple | None             # the gap (lo, hi) found from the elastic curve, if any
    in_band: np.ndarray
    positive: np.ndarray
    negative: np.ndarray
    transition: np.ndarray
    pooled: DampingFit | None     # one line pair for all samples in the band
    per_group: dict               # frequency group -> DampingFit (when there are several)
    y: np.ndarray                 # f moved to theta_c with the local stiffness of its fit

    # the pooled fit's numbers, for convenience
    @property
    def slope(self):
        return self.pooled.slope if self.pooled else float("nan")

    @property
    def jump(self):
        return self.pooled.jump if self.pooled else float("nan")


def _damping_fit(q, qd, f, theta_c) -> DampingFit:
    X = np.column_stack([np.ones(len(q)), qd, np.sign(qd), q - theta_c])
    c, se = _ols(X, f)
    return DampingFit(slope=float(c[1]), slope_stderr=float(se[1]), jump=float(2 * c[2]),
                      jump_stderr=float(2 * se[2]), intercept=float(c[0]),
                      local_stiffness=float(c[3]), n=len(q))


def damping_section(s: ForceStateSamples, *, rel_width=0.08, min_samples=200) -> DampingSection:
    """Samples with |theta - theta_c| small, theta_c the middle of the gap
    found on the elastic curve (the median position without one). The band
    is ``rel_width`` of the gap (of the position range without one),
    widened until it holds ``min_samples`` samples. A line pair with a
    common slope, a jump at zero rate and a local stiffness term is fitted
    to all of it and, with several excitation frequencies, to each (the
    viscous coefficient may fall with frequency); ``y`` holds f moved to
    theta_c with the local stiffness of the sample's own fit."""
    gap = s.fit.gap()
    if gap is not None:
        theta_c = 0.5 * (gap[0] + gap[1])
        width = gap[1] - gap[0]
    else:
        theta_c = float(np.median(s.q))
        width = float(np.ptp(s.q))
    d = np.abs(s.q - theta_c)
    hw = rel_width * width
    if np.sum(d <= hw) < min_samples and len(d) > 0:
        hw = float(np.sort(d)[min(min_samples, len(d)) - 1])
    in_band = d <= hw
    clean = in_band & ~s.near_reversal
    pos = clean & (s.qd > 0)
    neg = clean & (s.qd < 0)
    pooled = None
    y = s.f.copy()
    if pos.sum() >= 5 and neg.sum() >= 5:
        m = pos | neg
        pooled = _damping_fit(s.q[m], s.qd[m], s.f[m], theta_c)
        y = s.f - pooled.local_stiffness * (s.q - theta_c)
    per_group = {}
    labels = sorted(set(s.group[pos | neg].tolist()))
    if len(labels) > 1:
        for g in labels:
            ing = s.group == g
            if (pos & ing).sum() >= 5 and (neg & ing).sum() >= 5:
                m = (pos | neg) & ing
                fit = _damping_fit(s.q[m], s.qd[m], s.f[m], theta_c)
                per_group[g] = fit
                y[ing] = s.f[ing] - fit.local_stiffness * (s.q[ing] - theta_c)
    return DampingSection(theta_c=float(theta_c), half_width=float(hw), gap=gap, in_band=in_band,
                          positive=pos, negative=neg, transition=in_band & s.near_reversal,
                          pooled=pooled, per_group=per_group, y=y)
