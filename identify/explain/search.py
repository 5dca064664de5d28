"""``identify explain``: find where a model and a recording disagree, name
the physics the model leaves out, add it, refit, and show on held-out data
that the fit improved.

Everything is decided by held-out evidence. The recording is cut into units
(its sine segments, or blocks of a long record), the units into folds, and a
model is scored by its restoring-moment error on each unit when fitted
without that unit's fold. A candidate is accepted only when it lowers that
held-out error by at least ``MIN_GAIN`` on average over the units AND the
improvement is significant by a one-sided sign-flip (randomisation) test
over units, p <= ``MAX_P``: under "no improvement" each unit's relative
change is as likely negative as positive. The test makes no assumption on
how the improvement spreads over units (a drift improves the first and last
segments only). Candidates are added greedily, best first, until none
passes. Both thresholds were calibrated on recordings with no extra physics
(benchmarks/explain_calibration.py).

The measurement chain's own structured residuals are kept out the way the
hinge fit keeps them out: sine dwells are cycle-averaged, every pointwise
nonlinear column goes through the same band filter as the recording, and
samples near velocity reversals and sticking, where a noisy rate's sign is
unresolved, are set aside.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from .. import catalogue as cat
from ..breakpoints import BreakpointProblem
from ..conditioning import classify_segments, hinge_channels, hinge_data
from ..errors import RecordingError
from ..physics import N_SE, Term, Terms, lookup, registered
from ..physics.decoys import DECOYS
from .parallel import try_round

#: Smallest mean relative reduction of held-out error over units that counts.
MIN_GAIN = 0.03
#: Largest p-value of the one-sided sign-flip test over units.
MAX_P = 0.01
MAX_FOLDS = 8
BLOCKS_PER_RECORD = 16


@dataclass
class Model:
    terms: list
    nl: dict = field(default_factory=dict)
    coef: dict = field(default_factory=dict)
    #: Coefficients used as given, never refitted (a model "in hand").
    fixed: dict = field(default_factory=dict)

    def copy(self):
        return Model(list(self.terms), dict(self.nl), dict(self.coef), dict(self.fixed))


_EQ3_TERMS = ("inertia", "preload", "viscous_damping", "coulomb_friction", "freeplay")


def model_from_file(path, *, fixed=False) -> Model:
    """A model written by ``identify fit --model-out``, by ``identify explain
    --json`` (its "final" entry) or by hand:
    {"terms": [...], "parameters": {column: value}, "nonlinear_parameters": {term: value}}
    or {"model": "hinge_eq3", "parameters": {"K1": .., ..., "J": ..}}."""
    from ..modelfile import read_model_file
    d = read_model_file(path)
    p = d["parameters"]
    nl: dict[str, Any] = {}
    if d.get("model") == "hinge_eq3" or "terms" not in d:
        need = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J")
        missing = [k for k in need if k not in p]
        if missing:
            raise RecordingError(path, f"hinge_eq3 model lacks parameter(s) {', '.join(missing)}")
        terms = list(_EQ3_TERMS)
        nl["freeplay"] = (float(p["s1"]), float(p["s2"]))
        coef = {k: float(p[k]) for k in ("J", "P", "C1", "Fc", "K1", "K2", "K3")}
    else:
        terms = []
        for t in d["terms"]:
            if not _known_term(str(t)):
                raise RecordingError(path, f"unknown model term {t!r}")
            terms.append(t)
        for k, v in d.get("nonlinear_parameters", {}).items():
            if isinstance(v, dict):
                nl[k] = v
            else:
                nl[k] = tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v)
        coef = {k: float(v) for k, v in p.items()}
    m = Model(terms=terms, nl=nl, coef=coef)
    if fixed:
        m.fixed = dict(coef)
    return m


def _known_term(name: str) -> bool:
    """A registered physics term (a decoy names none)."""
    try:
        return not lookup(name).name.startswith("decoy:")
    except KeyError:
        return False


@dataclass
class Prepared:
    ctx: cat.Context
    y: np.ndarray          # load at the kept samples, stacked
    unit: np.ndarray       # statistical unit of each kept sample
    fold: np.ndarray       # fold of each kept sample
    n_units: int
    n_folds: int
    segments: list         # segment of each piece
    channels: tuple
    source: str
    rec: Any = None
    plan: list | None = None
    #: Weight of each kept sample: one over its unit's baseline misfit, so
    #: every segment counts alike whatever its level (None before the
    #: baseline is fitted).
    w: np.ndarray | None = None
    shifted: dict = field(default_factory=dict)   # channel -> pieces with it advanced
    #: First-stage grid states of a hysteresis form, by form: they depend on
    #: the recording only, so every round reuses them (kept apart from the
    #: column cache, which is cleared when full).
    grid_states: dict = field(default_factory=dict)


def prepare(rec) -> Prepared:
    segments = [s for s in classify_segments(rec) if s.kind != "rest"]
    fs = rec.sample_rate_hz
    plan: list[tuple[str, Any]] = []
    for s in segments:
        if s.kind == "sine" and s.n_samples * s.frequency_hz / fs >= 3:
            plan.append(("sine", s))
        else:
            plan.append(("raw", s))
    if not segments:
        plan = [("raw", None)]
    pieces, segs = _pieces(rec, plan)
    if sum(int(p.keep.sum()) for p in pieces) < 200:
        raise RecordingError(rec.source, "too few usable samples after setting aside velocity reversals")
    _, rotational = hinge_channels(rec)
    ctx = cat.Context(pieces=pieces, rotational=rotational, duration_s=rec.duration_s)
    ctx.scales = (max(float(np.max(np.abs(ctx.stack("q")))), 1e-300),
                  max(float(np.max(np.abs(ctx.stack("qd")))), 1e-300))
    # Units: each periodic piece is one; a raw piece is cut into blocks.
    units = []
    nu = 0
    for p in pieces:
        n = int(p.keep.sum())
        if p.periodic:
            units.append(np.full(n, nu))
            nu += 1
        else:
            nb = max(2, min(BLOCKS_PER_RECORD, n // 200))
            units.append(nu + (np.arange(n) * nb) // n)
            nu += nb
    unit = np.concatenate(units)
    n_folds = min(MAX_FOLDS, nu)
    perm = np.random.default_rng(0).permutation(nu)
    fold_of_unit = np.empty(nu, int)
    fold_of_unit[perm] = np.arange(nu) % n_folds
    return Prepared(ctx=ctx, y=ctx.stack("load"), unit=unit, fold=fold_of_unit[unit], n_units=nu,
                    n_folds=n_folds, segments=segs, channels=tuple(rec.channels), source=rec.source,
                    rec=rec, plan=plan)


def _pieces(rec, plan, keeps=None):
    """States of every planned piece: averaged cycles of sine segments, raw
    stretches otherwise. ``keeps`` reuses the masks of an earlier call, so a
    perturbed recording is compared sample for sample."""
    from ..cycles import stack_cycles
    from ..cyclestates import Deriver, keep_away_from_reversals
    from ..spectral import noise_floor

    fs = rec.sample_rate_hz
    ch, _ = hinge_channels(rec)
    pieces, segs = [], []
    data = None
    for kind, s in plan:
        st = stack_cycles(ch, fs, s, s.frequency_hz) if kind == "sine" else None
        k = len(pieces)
        if st is not None:
            floors = {c: noise_floor(v[s.slice()]) for c, v in ch.items()}
            cs = Deriver(st, floors).states()
            keep = keep_away_from_reversals(cs) if keeps is None else keeps[k]
            pieces.append(cat.Piece(q=cs.q, qd=cs.qd, qdd=cs.qdd, load=cs.load, rate_hz=cs.rate_hz,
                                    periodic=True, edge_hz=cs.edge_hz,
                                    time_s=(s.first + s.last) / 2 / fs, segment=k, keep=keep))
        else:
            if data is None:
                data = hinge_data(rec)
            sl = s.slice() if s is not None else slice(0, data.n)
            keep = _raw_mask(data, sl) if keeps is None else keeps[k]
            start, stop = sl.start or 0, sl.stop or data.n
            pieces.append(cat.Piece(q=data.q[sl], qd=data.qd[sl], qdd=data.qdd[sl], load=data.load[sl],
                                    rate_hz=fs, periodic=False, edge_hz=data.band_hz,
                                    time_s=(start + stop) / 2 / fs, segment=k, keep=keep))
        segs.append(s)
    return pieces, segs


def _raw_mask(data, sl, n_sigma=4.0):
    """Raw samples fit for comparison: the rate's sign is resolved (it is
    beyond n_sigma noise std from zero). No wider guard: the pointwise
    columns are compared in band, so a smeared friction jump is modelled;
    a record excited at random reverses too often to give more away."""
    qd = data.qd[sl]
    near = np.abs(qd) < n_sigma * data.noise.get("qd", 0.0)
    near = np.convolve(near.astype(float), np.ones(3), mode="same") > 0
    keep = ~near
    edge = max(20, int(0.002 * len(qd)))
    keep[:edge] = keep[-edge:] = False
    return keep


# --------------------------------------------------------------------------
# Fitting a model
# --------------------------------------------------------------------------

def design(pr: Prepared, model: Model):
    cols, names = [], []
    for t in model.terms:
        for name, c in cat.columns(t, pr.ctx, model.nl.get(t)).items():
            cols.append(c)
            names.append(name)
    return np.column_stack(cols), names


def solve(X, y, w=None):
    if w is None:
        return solve_normal(X.T @ X, X.T @ y)
    Xw = X * w[:, None]
    return solve_normal(Xw.T @ X, Xw.T @ y)


def solve_normal(A, b):
    """Least squares from its normal equations, columns scaled to unit
    diagonal (a tiny ridge keeps an all-but-collinear candidate finite)."""
    d = np.sqrt(np.maximum(np.diag(A), 1e-300))
    An = A / d[:, None] / d[None, :] + 1e-10 * np.eye(len(d))
    if b.ndim == 2:
        return np.linalg.solve(An, b / d[:, None]) / d[:, None]
    return np.linalg.solve(An, b / d) / d


#: A column is held at zero in a fold's fit when the training folds hold
#: less than this share of its energy (its sum of squares).
DOWNDATE_FLOOR = 1e-6


def solve_downdated(A, b, At, bt):
    """The fit without a fold: normal equations ``A − At``, ``b − bt``. A
    column the training folds (almost) do not hold - a sensitivity that
    lives where only the held-out fold goes, e.g. beyond a stop reached
    once - is held at zero for this fold: its downdated diagonal is then
    rounding, and solving it predicted the held-out fold 10^10 times its
    size (a held-out gain of −10^9 on the rig's damper recording)."""
    At_ = A - At
    d = np.diag(At_)
    live = d > DOWNDATE_FLOOR * np.maximum(np.diag(A), 1e-300)
    if live.all():
        return solve_normal(At_, b - bt)
    th = np.zeros((len(d),) + np.shape(b)[1:])
    if live.any():
        th[live] = solve_normal(At_[np.ix_(live, live)], (b - bt)[live])
    return th


def fit(pr: Prepared, model: Model, *, refine_breaks=False) -> Model:
    """Fit the coefficients (and the free-play break points) on all data.

    ``refine_breaks`` re-searches the break points locally with every term in
    place (done once a term is accepted: a left-out term, cubic stiffness
    above all, is partly absorbed by break points fitted without it).
    """
    m = model.copy()
    if "freeplay" in m.terms and ("freeplay" not in m.nl or refine_breaks) and "K1" not in m.fixed:
        m.nl["freeplay"] = _search_breaks(pr, m, start=m.nl.get("freeplay"))
    X, names = design(pr, m)
    free = [i for i, n in enumerate(names) if n not in m.fixed]
    y = pr.y - sum((X[:, i] * m.fixed[n] for i, n in enumerate(names) if n in m.fixed), np.zeros(len(pr.y)))
    theta = solve(X[:, free], y, pr.w) if free else np.empty(0)
    m.coef = {**{n: m.fixed[n] for n in names if n in m.fixed},
              **{names[i]: float(v) for i, v in zip(free, theta)}}
    _update_context(pr, m)
    return m


def _search_breaks(pr, m, start=None):
    """Global grid with the profiled problem on the pointwise states (unless
    a start is given), then a local refinement with every term of the model,
    in band."""
    ctx = pr.ctx
    if start is None:
        st = {a: ctx.stack(a) for a in ("q", "qd", "qdd")}
        s = BreakpointProblem(st["q"], st["qd"], st["qdd"], pr.y).search()
        start = (s.s1, s.s2)
    s1, s2 = start
    profiled = profiled_cost(pr, m, "freeplay")

    def cost(z):
        if z[1] <= z[0]:
            return np.inf
        return profiled(tuple(z))

    gap = s2 - s1
    # Stopped once the simplex is within 0.1 % of the gap and the cost
    # within 1e-8 of itself: the break points are then resolved far below
    # their uncertainty, and a change of the cost that small moves no
    # held-out decision. Tighter, the search ran to its iteration limit
    # (on a 2e5-sample random record, 2.6 s for a 1e-11 better cost).
    res = optimize.minimize(cost, [s1, s2], method="Nelder-Mead",
                            options=dict(xatol=1e-3 * gap, fatol=1e-8 * cost([s1, s2]), maxiter=60,
                                         initial_simplex=[[s1, s2], [s1 + 0.02 * gap, s2],
                                                          [s1, s2 + 0.02 * gap]]))
    return tuple(float(v) for v in res.x)


def profiled_cost(pr, m, term):
    """The weighted in-sample cost of ``m`` refitted, as a function of
    ``term``'s nonlinear value. The other terms' columns and their normal
    equations do not change with it: they are built once, and each value
    costs only its own columns (through the band, if pointwise) and their
    products with the rest."""
    w = pr.w if pr.w is not None else np.ones(len(pr.y))
    rest = m.copy()
    rest.terms = [t for t in m.terms if t != term]
    X0 = design(pr, rest)[0] if rest.terms else np.empty((len(pr.y), 0))
    Xw0 = X0 * w[:, None]
    A00, b0 = Xw0.T @ X0, Xw0.T @ pr.y
    p = X0.shape[1]

    def cost(nl):
        F = np.column_stack(list(cat.columns(term, pr.ctx, nl).values()))
        Fw = F * w[:, None]
        A01 = Xw0.T @ F
        A = np.block([[A00, A01], [A01.T, Fw.T @ F]])
        th = solve_normal(A, np.concatenate([b0, Fw.T @ pr.y]))
        r = pr.y - X0 @ th[:p] - F @ th[p:]
        return float(r @ (w * r))
    return cost


def _update_context(pr, m):
    """The fitted elastic law and its local slope, which the drift and delay
    columns are built from."""
    ctx = pr.ctx
    c = m.coef
    parts = [lookup(t) for t in m.terms]
    el, sl = [], []
    for p in ctx.pieces:
        e, k = np.zeros_like(p.q), np.zeros_like(p.q)
        for t, name in zip(parts, m.terms):
            part = t.elastic(c, m.nl.get(name), p.q)
            if part is not None:
                e, k = e + part[0], k + part[1]
        el.append(e)
        sl.append(k)
    ctx.elastic, ctx.slope = el, sl
    ctx.inertia = c.get("J", 0.0)
    ctx.breaks = m.nl.get("freeplay")


def heldout_residuals(pr: Prepared, model: Model):
    """Residual of every kept sample predicted by the model fitted without
    its fold (nonlinear parameters as fitted on all data)."""
    return heldout_fit(pr, model)[0]


def heldout_fit(pr: Prepared, model: Model):
    """Held-out residuals and the coefficients fitted without each fold
    (a list of dicts, one per fold; fixed coefficients as given)."""
    if model.coef:
        _update_context(pr, model)
    X, names = design(pr, model)
    free = [i for i, n in enumerate(names) if n not in model.fixed]
    y = pr.y - sum((X[:, i] * model.fixed[n] for i, n in enumerate(names) if n in model.fixed),
                   np.zeros(len(pr.y)))
    fixed = {n: model.fixed[n] for n in names if n in model.fixed}
    if not free:
        return y, [dict(fixed) for _ in range(pr.n_folds)]
    X = X[:, free]
    w = pr.w if pr.w is not None else np.ones(len(y))
    Xw = X * w[:, None]
    A = Xw.T @ X
    b = Xw.T @ y
    r = np.empty(len(y))
    folds = []
    for k in range(pr.n_folds):
        te = pr.fold == k
        Xt = X[te]
        theta = solve_downdated(A, b, Xw[te].T @ Xt, Xw[te].T @ y[te])
        r[te] = y[te] - Xt @ theta
        folds.append({**fixed, **{names[i]: float(v) for i, v in zip(free, theta)}})
    return r, folds


def jackknife_se(value_of, coef, folds):
    """Delete-a-fold jackknife standard error of ``value_of(coef)``: the
    folds are whole units, so the error holds however the residuals are
    correlated inside a unit."""
    if len(folds) < 2:
        return float("inf")
    v = np.array([value_of(c) for c in folds], float)
    k = len(v)
    return float(np.sqrt((k - 1) / k * np.sum((v - v.mean()) ** 2)))


def unit_mse(pr, r):
    return np.bincount(pr.unit, r * r, minlength=pr.n_units) / np.maximum(
        np.bincount(pr.unit, minlength=pr.n_units), 1)


def residual(pr, model):
    _update_context(pr, model)
    X, names = design(pr, model)
    return pr.y - X @ np.array([model.coef[n] for n in names])


def nrmse(pr, model, r=None):
    if r is None:
        r = residual(pr, model)
    f = pr.y - model.coef.get("J", 0.0) * pr.ctx.stack("qdd")
    return float(np.sqrt(np.mean(r * r)) / max(np.std(f), 1e-300))


# --------------------------------------------------------------------------
# The search
# --------------------------------------------------------------------------

@dataclass
class Trial:
    term: str
    model: Model
    unit_mse: np.ndarray
    gain: float
    t: float
    p: float = 1.0
    at_edge: bool = False   # nonlinear parameter on the edge of its grid
    #: Why the fitted term is not the physics it names (unphysical or
    #: unresolved parameters), or None.
    reason: str | None = None
    #: The model a sensor_delay column was built from (explain.delay_column).
    built_on: Model | None = None
    #: Index of the forward round that tried it.
    round: int = -1

    @property
    def accepted(self):
        return (self.gain >= MIN_GAIN and self.p <= MAX_P and not self.at_edge
                and self.reason is None)

    @property
    def why_not(self) -> str:
        """The first reason the rule refuses it, in words ("" if accepted)."""
        if self.reason is not None:
            return self.reason
        if self.at_edge:
            return "its nonlinear parameter is at the edge of the searched grid"
        if self.gain < MIN_GAIN:
            return (f"it lowers the held-out error by only {100 * self.gain:.1f} % "
                    f"(the rule asks {100 * MIN_GAIN:g} %)")
        if self.p > MAX_P:
            return f"its gain is not significant (sign-flip p = {self.p:.2g} > {MAX_P:g})"
        return ""


def sign_flip_p(d, *, n_draws=20000, seed=0):
    """One-sided p-value that the mean of ``d`` is this large by chance when
    each element's sign is equally likely either way (exact for <= 16)."""
    d = np.asarray(d, float)
    n = len(d)
    obs = d.mean()
    if n <= 16:
        signs = ((np.arange(1 << n)[:, None] >> np.arange(n)) & 1) * 2 - 1
    else:
        signs = np.random.default_rng(seed).choice([-1, 1], size=(n_draws, n))
    means = (signs * np.abs(d)).mean(axis=1)
    return float(np.mean(means >= obs - 1e-15))


def candidates(pr: Prepared, model: Model):
    """(model name, grid) of every term the search tries on ``model``, in
    the registry's order: the baseline physics a weaker baseline lacks, then
    the left-out physics, the built-in terms first."""
    have = set(model.terms)
    return [c for t in registered() for c in t.candidates(have, pr.channels)]


#: Shift used for the numerical derivative of the model with respect to a
#: channel's delay, in samples.
DELAY_STEP_SAMPLES = 0.5


def _shifted_pieces(pr, channel):
    """The pieces re-derived from the recording with ``channel`` advanced by
    DELAY_STEP_SAMPLES, i.e. with a lag of that size undone."""
    if channel not in pr.shifted:
        from dataclasses import replace
        rec = pr.rec
        from ..spectral import advance
        adv = advance(rec.channels[channel], DELAY_STEP_SAMPLES)
        shifted = replace(rec, channels={**rec.channels, channel: adv})
        pr.shifted[channel] = _pieces(shifted, pr.plan, keeps=[p.keep for p in pr.ctx.pieces])[0]
    return pr.shifted[channel]


#: Size of the coupling perturbation, as a share of the channel's RMS over
#: its integral's: small enough that nothing the pipeline decides from the
#: data (segments, noise floors, bands) moves, large against rounding.
COUPLING_STEP = 1e-4


#: Largest corner [share of the lowest excitation frequency] a fitted
#: sensor coupling may have and still be one: a force sensor whose
#: coupling leads the drive by more than about a degree (2 %) is unfit for
#: damping and hysteresis measurements (IEPE force sensors' corners are
#: 0.001-0.05 Hz). A larger fitted corner is the column standing in for
#: something else (on the Bouc-Wen benchmark, which has no coupling, 4.3 Hz
#: against its 5 Hz multisine and 1.2 Hz on its sweep: a history integral
#: taking part of the hysteresis), and the term is left out.
MAX_COUPLING_SHARE = 0.02
#: Share of the force's power (above DC) below the lowest excitation
#: frequency of a record that is not sine dwells.
LOW_POWER_SHARE = 0.01


def lowest_drive_hz(pr) -> float:
    """Lowest excitation frequency [Hz]: the lowest sine dwell's, else
    where the force's spectrum has LOW_POWER_SHARE of its power."""
    f = [s.frequency_hz for kind, s in (pr.plan or []) if kind == "sine"]
    raw = [s for kind, s in (pr.plan or []) if kind == "raw"]
    if f and not raw:
        return float(min(f))
    from scipy.signal import welch

    from ..conditioning import hinge_channels
    load = hinge_channels(pr.rec)[0].get("moment")
    if load is None:
        return float(min(f)) if f else 0.0
    fs = pr.rec.sample_rate_hz
    fr, P = welch(load - load.mean(), fs, nperseg=int(min(len(load), max(256, 4 * fs))))
    c = np.cumsum(P[1:])
    if not c[-1] > 0:
        return float(min(f)) if f else 0.0
    low = float(fr[1:][np.searchsorted(c, LOW_POWER_SHARE * c[-1])])
    return min([low] + f)


def implausible_chain(pr, model) -> list:
    """The model's chain terms whose fitted corner no sensor used at this
    excitation could have (MAX_COUPLING_SHARE)."""
    top = MAX_COUPLING_SHARE * lowest_drive_hz(pr)
    out = []
    for t in model.terms:
        if t in pr.ctx.chain_cols:
            corner = lookup(t).parameters(t, model, pr.ctx.rotational)["corner_hz"]
            if not abs(corner) <= top:
                out.append(t)
    return out


def form_terms(model) -> list:
    """The nuisance terms (identify.physics: ``nuisance``) whose ``needs``
    the model has and it does not yet carry."""
    return [t.name for t in registered() if getattr(t, "nuisance", False)
            and t.needs in model.terms and t.name not in model.terms]


def nuisance_coefs(pr, model) -> set:
    """Coefficients of the model's nuisance terms."""
    return {k for t in model.terms if lookup(t).nuisance for k in cat.columns(t, pr.ctx)}


def chain_coefs(pr) -> set:
    """Coefficients of the measurement chain's terms: the recording's, not
    the model's (a model file must not carry them to another recording)."""
    return {k for cols in pr.ctx.chain_cols.values() for k in cols}


def _without_coefs(model, names):
    m = model.copy()
    for k in names:
        m.coef.pop(k, None)
        m.fixed.pop(k, None)
    return m


def coupling_terms(pr):
    """ac_coupling:<channel> for every channel of the recording that can
    be AC-coupled (identify.physics.coupling), its columns built."""
    from ..physics.coupling import COUPLED, coefficient
    names = []
    for ch in pr.rec.channels:
        if ch in COUPLED:
            name = f"ac_coupling:{ch}"
            pr.ctx.chain_cols[name] = {coefficient(name): coupling_column(pr, ch)}
            names.append(name)
    return names


def coupling_column(pr, channel):
    """How the load changes, on every sample of each piece, per unit corner
    [rad/s] of a first-order high-pass on the force ``channel``, through the
    steps the recording went through: a sine dwell's cycles re-averaged
    with the channel plus a small multiple of its running integral; a raw
    stretch's load is the moment through the record's band, linear in it,
    so there the integral itself goes through that band."""
    from dataclasses import replace

    from scipy.integrate import cumulative_trapezoid

    from ..conditioning import hinge_channels
    from ..spectral import apply
    rec = pr.rec
    fs = rec.sample_rate_hz
    # From the record's start, not demeaned: a coupled sensor read from rest
    # satisfies true = measured + wc * this integral exactly, and a record
    # whose drive is not zero-mean (a ramped sine, an offset) is common.
    x = np.asarray(rec.channels[channel], float)
    integral = cumulative_trapezoid(x, dx=1.0 / fs, initial=0.0)
    pieces = pr.ctx.pieces
    out: list = [None] * len(pieces)
    periodic = [k for k, p in enumerate(pieces) if p.periodic]
    if periodic:
        eps = COUPLING_STEP * max(float(np.std(x)), 1e-300) / max(float(np.std(integral)), 1e-300)
        moved = replace(rec, channels={**rec.channels, channel: x + eps * integral})
        again = _pieces(moved, [pr.plan[k] for k in periodic], keeps=[pieces[k].keep for k in periodic])[0]
        for k, a in zip(periodic, again):
            out[k] = (a.load - pieces[k].load) / eps
    raw = [k for k, p in enumerate(pieces) if not p.periodic]
    if raw:
        m = hinge_channels(rec)[0]["moment"]
        im = cumulative_trapezoid(m, dx=1.0 / fs, initial=0.0)
        band = {}
        for k in raw:
            s = pr.plan[k][1]
            sl = s.slice() if s is not None else slice(0, len(m))
            e = pieces[k].edge_hz
            if e not in band:
                band[e] = apply(im, fs, lowpass_hz=e)
            out[k] = band[e][sl]
    # The true load is the measured one plus wc times the change: the
    # model's prediction of the measured load has it with a minus sign
    # (coefficient +wc).
    return [-c for c in out]


def delay_column(pr, model, channel):
    """How the model's misfit changes when ``channel`` is advanced, through
    the whole pipeline (cycle averaging, fusion, filters), per second of
    advance: regressed on, its coefficient is the channel's lag."""
    from dataclasses import replace
    ctx2 = replace(pr.ctx, pieces=_shifted_pieces(pr, channel), cache={}, delay_cols={})
    pr2 = replace(pr, ctx=ctx2, y=ctx2.stack("load"))
    _update_context(pr2, model)
    r0 = residual(pr, model)
    r1 = residual(pr2, model)
    _update_context(pr, model)
    dt = DELAY_STEP_SAMPLES / pr.rec.sample_rate_hz
    # Advancing the channel by tau changes the misfit by about tau*g with
    # g = (r1 - r0)/dt. If it lags by tau, advancing it by tau leaves only
    # noise, so the misfit now is -tau*g: y = X*theta + tau*(-g).
    return -(r1 - r0) / dt


def try_term(pr, model, term, grid, base_unit):
    # Every candidate starts from the round's state (the break points and
    # elastic law the stop rounding and the drift are made of), whatever
    # ran before it: in one process or spread over several.
    _update_context(pr, model)
    m = model.copy()
    T = lookup(term)
    if term.startswith("sensor_delay:"):
        pr.ctx.delay_cols[term] = delay_column(pr, model, term.split(":", 1)[1])
    m.terms = T.add_to(m.terms, term)
    nl0 = T.start_nl(model)
    if nl0 is not None:
        m.nl[term] = nl0
    at_edge = False
    if isinstance(grid, str):
        m.nl[term], at_edge = _search_family(pr, m, term, grid)
    elif grid is not None:
        m.nl[term] = _search_nl(pr, m, term, grid)
        # An optimum on the edge of the grid is not located: the data ask for
        # something outside the catalogue entry's range, not for this entry.
        at_edge = not (grid[0] * 1.02 < m.nl[term] < grid[-1] / 1.02)
    # A term that changes the elastic law moves the break points the model
    # was fitted with (a cubic's softening is partly taken by a wider gap):
    # it is scored at its own break points, as it would be once accepted.
    m = fit(pr, m, refine_breaks=_changes_elastic(T))
    r, folds = heldout_fit(pr, m)
    tr = _trial(term, m, unit_mse(pr, r), base_unit)
    tr.at_edge = at_edge
    tr.reason = validity(pr, term, m, folds)
    if term.startswith("sensor_delay:"):
        tr.built_on = model
    return tr


def _changes_elastic(T) -> bool:
    from ..physics import Term as _Term
    return type(T).elastic is not _Term.elastic


def validity(pr, term, m, folds):
    """Why the fitted ``term`` is not the physics it names, or None when its
    parameters are physical and resolved by the data: its sign constraint,
    then the term's own rule (identify.physics). Refitting the model's own
    parameters is no physics and has no such rule."""
    if term == "parameter_error":
        return None
    c = m.coef
    T = lookup(term)
    key = T.positive_coef(c)
    if key is not None and not c.get(key, 0.0) > 0:
        return f"its {key} = {c.get(key, 0.0):.3g} is not positive, so it is not {term}"
    return T.validity(pr, term, m, lambda f: jackknife_se(f, c, folds))


def _trial(term, m, um, base_unit):
    """Score a candidate by each unit's relative change of held-out error:
    its mean is the gain, the sign-flip test on them the significance. The
    fit weights every unit by its own baseline misfit, so a relative change
    is what the fit itself trades between units."""
    d = 1.0 - um / base_unit
    gain = float(np.mean(d))
    t = float(gain / (np.std(d, ddof=1) / np.sqrt(len(d)) + 1e-300)) if len(d) > 1 else 0.0
    return Trial(term=term, model=m, unit_mse=um, gain=gain, t=t, p=sign_flip_p(d))


def _search_nl(pr, m, term, grid):
    """The nonlinear parameter by in-sample cost on a log grid, refined
    between the neighbours of the best grid point."""
    cost = profiled_cost(pr, m, term)
    costs = [cost(g) for g in grid]
    k = int(np.argmin(costs))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(lambda lg: cost(float(np.exp(lg))),
                                   bounds=(np.log(lo), np.log(hi)), method="bounded",
                                   options={"xatol": 1e-3})
    return float(np.exp(res.x))


def _score_sets(pr, X0, A, Xw, r0, w, sets, cache_key=None):
    """Profiled in-sample cost reduction of each parameter set of a
    hysteresis form (its element stiffness must come out positive)."""
    from .. import hysteresis as hy
    ctx = pr.ctx
    cuts = _search_cuts(pr)
    sub = _search_subset(pr, cuts)
    if len(sub) < len(pr.y):
        X0, Xw, w = X0[sub], Xw[sub], w[sub]
        A = Xw.T @ X0
        r0 = pr.y[sub] - X0 @ solve_normal(A, Xw.T @ pr.y[sub])
    n = len(r0)
    Zc = pr.grid_states.get(cache_key) if cache_key is not None else None
    chunk = max(8, int(1.5e7 // max(n, 1)))
    score = np.full(len(sets), -np.inf)
    parts = []
    for c0 in range(0, len(sets), chunk):
        part = sets[c0:c0 + chunk]
        if Zc is not None:
            Z = Zc[:, c0:c0 + len(part)].astype(float)
        else:
            Z = np.concatenate([p.in_band(hy.grid_states(p.q[:c], p.qd[:c], part,
                                                         periodic=p.periodic))[p.keep[:c]]
                                for p, c in zip(ctx.pieces, cuts) if c])
            parts.append(Z.astype(np.float32))
        Zp = Z - X0 @ solve_normal(A, Xw.T @ Z)
        num = (Zp * w[:, None]).T @ r0
        den = np.einsum("ij,ij->j", Zp * w[:, None], Zp)
        ok = (num > 0) & (den > 0) & np.all(np.isfinite(Z), axis=0)
        score[c0:c0 + len(part)] = np.where(ok, num * num / np.where(den > 0, den, 1.0), -np.inf)
    if cache_key is not None and Zc is None and n * len(sets) <= 2e7:
        # The first-stage states depend on the recording only: every round reuses them.
        pr.grid_states[cache_key] = np.concatenate(parts, axis=1)
    return score


#: Most kept samples the grid search of a hysteresis form runs its states
#: over: long raw records are searched on their first part (the state needs
#: the path from the start), then fitted on all of it.
SEARCH_SAMPLES = 12000


def _search_cuts(pr):
    """Per piece, how many leading samples the family search uses."""
    pieces = pr.ctx.pieces
    n = sum(int(p.keep.sum()) for p in pieces)
    if n <= SEARCH_SAMPLES:
        return [len(p.q) for p in pieces]
    f = SEARCH_SAMPLES / n
    return [len(p.q) if p.periodic else max(int(f * len(p.q)), min(len(p.q), 64)) for p in pieces]


def _search_subset(pr, cuts):
    """Indices (into the stacked kept samples) of the samples the cuts keep."""
    out, off = [], 0
    for p, c in zip(pr.ctx.pieces, cuts):
        idx = np.flatnonzero(p.keep)
        out.append(off + np.flatnonzero(idx < c))
        off += len(idx)
    return np.concatenate(out)


def _search_family(pr, m, term, form):
    """A richer hysteresis form: a grid of its parameter sets scored at once
    by the in-sample cost profiled over the other coefficients (a positive
    element stiffness only), then two finer local grids around the best.
    Returns the parameter set and whether the optimum lies on the edge of
    the searched range."""
    from .. import hysteresis as hy
    ctx = pr.ctx
    q_all = ctx.stack("q")
    q_scale = float(np.std(q_all)) or 1.0
    radii = hy.iwan_radii(q_all) if form == "iwan" else None
    sets = hy.family_grid(form, q_scale, radii)
    base = m.copy()
    base.terms = [t for t in base.terms if t != term]
    X0, _ = design(pr, base)
    w = pr.w if pr.w is not None else np.ones(len(pr.y))
    Xw = X0 * w[:, None]
    A = Xw.T @ X0
    r0 = pr.y - X0 @ solve_normal(A, Xw.T @ pr.y)
    score = _score_sets(pr, X0, A, Xw, r0, w, sets, cache_key=("family-grid", form))
    g = int(np.argmax(score))
    best, best_score = dict(sets[g]), score[g]
    if form == "bouc_wen":
        n = best["n"]
        lo_a, hi_a = 0.1 / q_scale ** n, 30.0 / q_scale ** n
        for da, dr in ((0.35, 0.2), (0.1, 0.05)):
            la, rho = np.log(best["a"]), best["d"] / best["a"]
            local = [{"form": "bouc_wen", "a": float(np.exp(la + x)), "d": float((rho + y) * np.exp(la + x)),
                      "n": n} for x in np.linspace(-da, da, 7) for y in np.linspace(-dr, dr, 7)]
            sc = _score_sets(pr, X0, A, Xw, r0, w, local)
            k = int(np.argmax(sc))
            if sc[k] > best_score:
                best, best_score = local[k], sc[k]
        rho = best["d"] / best["a"]
        edge = not (lo_a * 1.02 < best["a"] < hi_a / 1.02) or abs(rho) >= hy.RHO_MAX
    else:
        for dl, dc in ((0.35, 0.5), (0.1, 0.15)):
            lr, chi = np.log(best["r_max"]), best["chi"]
            local = [{"form": "iwan", "r_max": float(np.exp(lr + x)), "chi": float(max(chi + y, -0.9)),
                      "radii": best["radii"]} for x in np.linspace(-dl, dl, 7) for y in np.linspace(-dc, dc, 7)]
            sc = _score_sets(pr, X0, A, Xw, r0, w, local)
            k = int(np.argmax(sc))
            if sc[k] > best_score:
                best, best_score = local[k], sc[k]
        edge = not (radii[4] * 1.02 < best["r_max"] < radii[-1] / 1.02)
    return best, bool(edge)


def _prefer_simple(ok):
    """Of several accepted hysteresis forms keep one: Dahl unless a richer
    form gains FORM_MARGIN more held-out error."""
    from ..hysteresis import FORM_MARGIN
    hys = [t for t in ok if t.term == "hysteresis"]
    if len(hys) < 2:
        return ok
    dahl = [t for t in hys if "Fh" in t.model.coef]
    best = max(hys, key=lambda t: t.gain)
    if dahl and best.gain < dahl[0].gain + FORM_MARGIN:
        best = dahl[0]
    return [t for t in ok if t.term != "hysteresis"] + [best]


def _beat_decoys(pr, model, trials, cur_unit):
    """Every candidate that would pass must lower the held-out error more
    than each decoy (a generic shape naming no physics) does on the same
    model: otherwise what it lowers is form error of the model. A candidate
    scored at its own break points (try_term) meets decoys given the same
    freedom: with the break points free too, a cubic takes up stops that
    engage over a width, and so does any flexible shape."""
    passed = [t for t in trials if t.accepted]
    if not passed:
        return
    best: dict = {}
    for refine in sorted({_changes_elastic(lookup(t.term)) for t in passed}):
        b, name = -np.inf, None
        for d in DECOYS:
            m = model.copy()
            m.terms.append(d)
            m = fit(pr, m, refine_breaks=refine)
            g = _trial(d, m, unit_mse(pr, heldout_residuals(pr, m)), cur_unit).gain
            if g > b:
                b, name = g, d
        best[refine] = (b, name)
    _update_context(pr, model)
    for t in passed:
        b, name = best[_changes_elastic(lookup(t.term))]
        if t.gain <= b:
            t.reason = (f"a generic shape that names no physics ({name.split(':')[1]}) lowers the held-out "
                        f"error as much ({100 * b:.1f} % against {100 * t.gain:.1f} %): what it "
                        "lowers is form error of the model, not this physics")


def _complexity(t):
    """Nonlinear parameters a candidate searched: 0 for a plain column set,
    1 for one searched parameter, 2 or more for the richer hysteresis forms."""
    return lookup(t.term).complexity(t.model.nl.get(t.term))


def _occam(ok):
    """The best accepted candidate, except that a simpler one within the
    margin of its held-out gain is preferred: a saturating hysteresis
    element that slips at once is Coulomb friction, and the data do not
    tell them apart."""
    from ..hysteresis import FORM_MARGIN
    best = max(ok, key=lambda t: t.gain)
    close = [t for t in ok if t.gain >= best.gain - FORM_MARGIN]
    c = min(_complexity(t) for t in close)
    return max((t for t in close if _complexity(t) == c), key=lambda t: t.gain)


@dataclass
class Result:
    prepared: Prepared
    baseline: Model
    final: Model
    steps: list            # surviving findings: (Trial against the final model without it, that model, its unit MSE)
    trials: list           # every forward round's trials
    base_unit: np.ndarray
    #: Terms that are not findings although the data "improved" with them:
    #: (Trial, reason), reason in words.
    rejected: list = field(default_factory=list)


def explain(rec, *, baseline="hinge", max_terms=4, workers=None) -> Result:
    """``workers``: processes a round's candidates are spread over (None:
    identify.fit.default_workers, ``IDENTIFY_WORKERS``); the result does not
    depend on it. BLAS runs on one thread throughout: the parallelism is the
    worker processes, and a threaded BLAS would sum products in another
    order in one process than in several."""
    from ..blas import single_threaded_blas
    with single_threaded_blas():
        return _explain(rec, baseline=baseline, max_terms=max_terms, workers=workers)


def _explain(rec, *, baseline, max_terms, workers) -> Result:
    pr = prepare(rec)
    if isinstance(baseline, str):
        model = Model(list(cat.BASELINES[baseline]))
    elif isinstance(baseline, (Term, Terms)):
        # A composition of terms (identify.physics), e.g. HINGE + CUBIC_STIFFNESS.
        model = Model(list((baseline + Terms()).names))
    else:
        model = baseline
    # The measurement chain's AC coupling, a nuisance of every baseline.
    # It is the recording's, never the model's: a model in hand brings none.
    model = model.copy()
    chain = coupling_terms(pr)
    model.terms = [t for t in model.terms if t not in chain] + chain
    model = fit(pr, _without_coefs(model, chain_coefs(pr)))
    odd = implausible_chain(pr, model)
    if odd:
        model.terms = [t for t in model.terms if t not in odd]
        for t in odd:
            del pr.ctx.chain_cols[t]
        model = fit(pr, model)
    # The baseline's form nuisances (stops that engage over a width), made
    # of what the first fit found, then fitted with it. Not for a model in
    # hand (--fixed): its stops are compared as given, and free roundings
    # at its break points would take up part of a wrong K2 or s2, which
    # parameter_error is there to name.
    form = [] if model.fixed else form_terms(model)
    if form:
        model.terms = model.terms + form
        model = fit(pr, _without_coefs(model, nuisance_coefs(pr, model)))
    # Weights from the baseline's in-sample misfit per unit, then refit.
    mse_u = unit_mse(pr, residual(pr, model))
    pr.w = 1.0 / np.maximum(mse_u, 1e-12 * max(mse_u.max(), 1e-300))[pr.unit]
    model = fit(pr, model)
    base = model
    base_unit = unit_mse(pr, heldout_residuals(pr, model))
    cur_unit = base_unit
    steps, rounds = [], []
    if base.fixed:
        # A simulation with wrong numbers is the commonest reason it and a
        # recording differ: first ask whether refitting the model's own
        # parameters explains the mismatch, then search physics on top.
        tr = parameter_error_trial(pr, base, base_unit)
        rounds.append([tr])
        tr.round = 0
        if tr.accepted:
            steps.append((tr, base, base_unit))
            model, cur_unit = tr.model, tr.unit_mse
    prog = _Progress()
    for i in range(len(rounds), len(rounds) + max_terms):
        cands = candidates(pr, model)
        trials = try_round(pr, model, cands, cur_unit, lambda what, i=i: prog.say(f"round {i + 1}, {what}"),
                           workers=workers)
        if trials:
            # The context as trying them in one process leaves it.
            _update_context(pr, trials[-1].model)
        for t in trials:
            t.round = i
        rounds.append(trials)
        _beat_decoys(pr, model, trials, cur_unit)
        ok = _prefer_simple([t for t in trials if t.accepted])
        if not ok:
            break
        best = _occam(ok)
        refit = fit(pr, best.model, refine_breaks=True)
        r, folds = heldout_fit(pr, refit)
        again = _trial(best.term, refit, unit_mse(pr, r), cur_unit)
        again.reason = validity(pr, best.term, refit, folds)
        again.built_on, again.round = best.built_on, i
        if again.accepted:
            best = again
        steps.append((best, model, cur_unit))
        model, cur_unit = best.model, best.unit_mse
    rejected = _refused_in_rounds(rounds, steps)
    prog.say("backward elimination")
    model, steps, dropped = eliminate(pr, model, steps, base)
    prog.done()
    rejected += dropped
    # A linear baseline's offset is only a constant; once free play is
    # found it is the hinge's preload, and it is named when the data need it:
    # taking it out must cost as much held-out error as a finding must gain,
    # and it must differ from what the force sensor reads with no drive.
    if "offset" in base.terms and "freeplay" in model.terms:
        without = fit(pr, Model([t for t in model.terms if t != "offset"], dict(model.nl)))
        um_without = unit_mse(pr, heldout_residuals(pr, without))
        r, folds = heldout_fit(pr, model)
        tr = _trial("offset", model, unit_mse(pr, r), um_without)
        tr.reason = _preload_reason(pr, model, folds)
        if tr.accepted:
            steps.append((tr, without, um_without))
            rounds.append([tr])
        elif tr.gain >= MIN_GAIN and tr.p <= MAX_P:
            rejected.append((tr, tr.reason))
    return Result(prepared=pr, baseline=base, final=model, steps=steps, trials=rounds,
                  base_unit=base_unit, rejected=rejected)


class _Progress:
    """One overwritten progress line on a terminal's stderr, once a run has
    taken more than 2 s (nothing when stderr is not a terminal)."""

    def __init__(self, after_s=2.0):
        import sys
        import time
        self.t0, self.after, self.shown, self.time = time.monotonic(), after_s, False, time.monotonic
        self.out = sys.stderr if sys.stderr.isatty() else None

    def say(self, what):
        t = self.time() - self.t0
        if self.out is not None and t > self.after:
            self.out.write(f"\r\033[Kidentify explain: {what} ({t:.0f} s)")
            self.out.flush()
            self.shown = True

    def done(self):
        if self.shown:
            self.out.write("\r\033[K")
            self.out.flush()


def _refused_in_rounds(rounds, steps):
    """Candidates that passed the gain and significance of the rule but whose
    parameters are not physical: one per physics, the strongest."""
    taken = {t.term for t, _, _ in steps}
    best = {}
    for trials in rounds:
        for t in trials:
            if (t.term not in taken and t.reason is not None and t.gain >= MIN_GAIN
                    and t.p <= MAX_P and (t.term not in best or t.gain > best[t.term].gain)):
                best[t.term] = t
    return [(t, t.reason) for t in sorted(best.values(), key=lambda t: -t.gain)]


def parameter_error_trial(pr, base, base_unit):
    """The fixed model with its own parameters refitted (break points
    refined from the given ones), scored by the rule against the model as
    given; the parameters that are off are named in ``nl["parameter_error"]``."""
    free = fit(pr, Model(list(base.terms), dict(base.nl)), refine_breaks=True)
    r, folds = heldout_fit(pr, free)
    tr = _trial("parameter_error", free, unit_mse(pr, r), base_unit)
    free.nl["parameter_error"] = _parameter_changes(pr, base, free, folds)
    return tr


def _parameter_changes(pr, base, free, folds):
    """Which of the model's parameters are off and by how much: a parameter
    is named when its refitted value differs from the given one beyond
    N_SE jackknife errors AND correcting it alone (the others as given)
    lowers the in-sample error by the rule's gain."""
    rot = pr.ctx.rotational
    um0 = unit_mse(pr, residual(pr, base))
    vals = {k: v for k, v in free.coef.items() if k in base.coef}
    if "freeplay" in base.nl and "freeplay" in free.nl:
        vals["s1"], vals["s2"] = free.nl["freeplay"]
    given = dict(base.coef)
    if "freeplay" in base.nl:
        given["s1"], given["s2"] = base.nl["freeplay"]
    changes, gains = {}, {}
    for k, v1 in vals.items():
        v0 = given[k]
        one = base.copy()
        if k in ("s1", "s2"):
            s1, s2 = one.nl["freeplay"]
            one.nl["freeplay"] = (v1, s2) if k == "s1" else (s1, v1)
            se = 0.0    # break points are not refitted per fold
        else:
            one.coef[k] = v1
            one.fixed[k] = v1
            se = jackknife_se(lambda c, k=k: c[k], free.coef, folds)
        gains[k] = float(np.mean(1.0 - unit_mse(pr, residual(pr, one)) / np.maximum(um0, 1e-300)))
        _update_context(pr, base)
        rel = (v1 - v0) / abs(v0) if v0 != 0 and k not in ("s1", "s2", "P") else None
        changes[k] = {"model": float(v0), "refit": float(v1), "relative": rel,
                      "significant": bool(abs(v1 - v0) > N_SE * se), "gain_alone": gains[k]}
    off = [k for k, c in changes.items() if c["significant"] and c["gain_alone"] >= MIN_GAIN]
    if not off and changes:
        off = [max(changes, key=lambda k: changes[k]["gain_alone"])]
    off.sort(key=lambda k: -changes[k]["gain_alone"])
    words = []
    for i, k in enumerate(off):
        c = changes[k]
        d = c["refit"] - c["model"]
        way = "higher" if d > 0 else "lower"
        tail = " than the model's" if i == 0 else ""
        if c["relative"] is not None:
            words.append(f"{k} is {100 * abs(c['relative']):.1f} % {way}{tail}" if i == 0
                         else f"{k} {100 * abs(c['relative']):.1f} % {way}")
        elif k in ("s1", "s2"):
            scale, u = (1e3, "mrad") if rot else (1e3, "mm")
            words.append(f"{k} {'is ' if i == 0 else ''}{scale * abs(d):.2f} {u} {way}{tail}")
        else:
            words.append(f"{k} {'is ' if i == 0 else ''}{abs(d):.3g} {'N·m' if rot else 'N'} {way}{tail}")
    return {"off": off, "summary": ", ".join(words), "changes": changes}


def _without(pr, model, term, base=None):
    """The model refitted without ``term`` (a free play falls back to the
    linear stiffness it replaced; without ``parameter_error`` the baseline's
    parameters are used as given again)."""
    if term == "parameter_error":
        m = model.copy()
        m.fixed = dict(base.fixed)
        for k in ("freeplay",):
            if k in base.nl:
                m.nl[k] = base.nl[k]
        m.nl.pop("parameter_error", None)
        m.coef = {}
        return fit(pr, m)
    m = model.copy()
    m.terms = lookup(term).remove_from(m.terms, term)
    m.nl.pop(term, None)
    m.coef = {}
    return fit(pr, m)


def eliminate(pr, model, steps, base=None):
    """Backward elimination: every finding must survive removal from the
    final model - dropping it must cost the rule's held-out gain with the
    rule's significance, and its parameters in the final model must still be
    physical. The weakest that fails is dropped and the rest re-tested, until
    all survive. Returns the final model, the survivors as steps (most
    important first) and the dropped ones with their reasons."""
    order = {t.term: k for k, (t, _, _) in enumerate(steps)}
    found = [t for t, _, _ in steps]
    live = [t.term for t in found]
    dropped = []
    while True:
        r, folds = heldout_fit(pr, model)
        um = unit_mse(pr, r)
        tests = {}
        for term in live:
            without = _without(pr, model, term, base)
            um_w = unit_mse(pr, heldout_residuals(pr, without))
            tr = _trial(term, model, um, um_w)
            tr.reason = validity(pr, term, model, folds)
            old = found[order[term]]
            tr.built_on, tr.round, tr.at_edge = old.built_on, old.round, old.at_edge
            tests[term] = (tr, without, um_w)
        weak = [t for t in live if not tests[t][0].accepted]
        if not weak:
            break
        worst = min(weak, key=lambda t: tests[t][0].gain)
        tr = tests[worst][0]
        earlier = [t for t in live if order[t] < order[worst]]
        why = tr.why_not
        if not tr.reason and tr.gain < MIN_GAIN:
            why = (f"dropping it from the final model raises the held-out error by only "
                   f"{100 * tr.gain:.1f} % (the rule asks {100 * MIN_GAIN:g} %)")
        elif not tr.reason:
            why = f"dropping it from the final model costs no significant error (p = {tr.p:.2g})"
        if earlier:
            names = " and ".join(_name(t) for t in earlier)
            why += (f"; it only absorbs part of the shape residual that the {names} model leaves, "
                    "not new physics")
        dropped.append((tr, why))
        model = tests[worst][1]
        live.remove(worst)
    kept = sorted((tests[t] for t in live), key=lambda s: -s[0].gain)
    return model, kept, dropped


def _name(term):
    return "sensor_delay" if term.startswith("sensor_delay:") else term


def rest_zero(pr):
    """Mean load the sensor reads in the recording's rests (no drive), its
    standard error and the number of rest samples; None without rests."""
    rec = pr.rec
    rests = [s for s in classify_segments(rec) if s.kind == "rest"]
    if not rests:
        return None
    ch, _ = hinge_channels(rec)
    load = ch.get("moment")
    if load is None:
        return None
    x = np.concatenate([load[s.slice()][len(load[s.slice()]) // 4:] for s in rests])
    if len(x) < 20:
        return None
    # Blocks of 20 samples: the noise may be coloured by the anti-alias filter.
    nb = len(x) // 20
    means = x[:nb * 20].reshape(nb, 20).mean(axis=1)
    se = float(np.std(means, ddof=1) / np.sqrt(nb)) if nb > 1 else float(np.std(x))
    return float(np.mean(x)), se, len(x)


def _preload_reason(pr, model, folds):
    """Why the model's constant is not a preload of the hinge, or None. A
    constant moment is also what a force-sensor offset adds: only rests
    (no drive, so no hinge moment) show the sensor's zero."""
    z = rest_zero(pr)
    if z is None:
        return ("a constant moment is indistinguishable from a force-sensor offset: the recording "
                "has no rest (zero-drive) stretch that shows the sensor's zero")
    P = model.coef["P"]
    se = np.hypot(jackknife_se(lambda c: c["P"], model.coef, folds), z[1])
    if abs(P - z[0]) < N_SE * se:
        return (f"P = {P:.4g} is within {N_SE:g} standard errors of what the force sensor reads at "
                f"rest ({z[0]:.4g}): a sensor offset, not a preload")
    return None
