"""``identify explain REC --baseline FIN.toml``: the recording against the
coupled nonlinear fin.

The fin is simulated under the recorded tip force (identify.fin.newmark,
``identify.fin.sampling.steps_for(fs)`` steps per sample) and compared with the recorded tip
displacement and acceleration. The misfit is the recorded minus simulated
response, both channels through the same band, each scaled by the
baseline's misfit on it so both count alike. A candidate from the fin
catalogue (identify.physics.structural.FIN_TERMS) gives columns: how the
response changes per unit of its parameter, from the tangent-linear model
along the baseline trajectory (one simulation per candidate) or, for
sensor effects and a truncated mode, from the outputs and the force. The
columns enter linearly (at most one grid-searched parameter set), so a
candidate is one regression of the misfit; the held-out rule, the
sign-flip significance test and backward elimination are those of the
single-DOF engine (explain.search): units are blocks of the record, cut
into folds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import RecordingError
from ..fin.sampling import decimate, interpolate, steps_for
from ..physics.structural import FinTerm, fin_catalogue
from .fin_parameters import NAME as PARAMETER_ERROR
from .fin_parameters import fin_term, own_mode, parameter_error_step, refit_with, spanned
from .search import MAX_FOLDS, MAX_P, MIN_GAIN, Trial, sign_flip_p, solve_downdated, solve_normal

#: Statistical units (blocks of the record).
N_BLOCKS = 16
#: Analysis band: up to this share of the sample rate (the anti-alias range) ...
LOWPASS_SHARE = 0.4
#: ... and no higher than the force's spectrum stays this far (power) above
#: its floor: above that the simulated response is the model's reply to the
#: force sensor's noise, which the structure never felt (errors in the
#: input), and a term fitted there explains noise. Measured on a rig record
#: driven 10-400 Hz: residual/recorded acceleration 0.3-1 % below 1 kHz,
#: 7-50 % above it where the force is at its noise floor.
FORCE_SNR_POWER = 1e4
#: Below this the record's start from rest and any sensor drift are left out.
HIGHPASS_HZ = 5.0
#: Samples left out at each end (filter edges), share of the record.
EDGE_SHARE = 0.02
#: Damping ratios tried at the best frequency of a truncated mode.
MODE_DAMPING = (0.005, 0.01, 0.02, 0.05)
CHANNELS = ("displacement", "acceleration")


@dataclass
class FinSim:
    """The matrices an exact re-simulation uses, and the terms acting on
    its outputs (a truncated mode, a sensor delay)."""
    M: np.ndarray
    C: np.ndarray
    Ks: np.ndarray
    e: np.ndarray
    b_tip: np.ndarray
    node_rows: dict
    output_terms: list = field(default_factory=list)
    hinge: Any = None                # Eq. 3 parameters (refitted by parameter_error)


class FinContext:
    """The recording and the baseline simulation, as the terms see them."""

    def __init__(self, rec, spec, model):
        ch = rec.channels
        missing = [c for c in ("force",) + CHANNELS if c not in ch]
        if missing:
            raise RecordingError(rec.source, f"a fin recording needs channels force, displacement and "
                                 f"acceleration (tip force [N], tip w [m], tip w acceleration [m/s^2]); "
                                 f"it lacks {', '.join(missing)}")
        self.rec, self.spec, self.model, self.hinge = rec, spec, model, spec.hinge
        self.fs = float(rec.sample_rate_hz)
        self.n = len(ch["force"])
        if self.n < 20 * N_BLOCKS:
            raise RecordingError(rec.source, f"{self.n} samples are too few for the fin comparison "
                                 f"(expected at least {20 * N_BLOCKS})")
        # Newmark steps per sample (the force band-limited-interpolated, the
        # outputs low-passed before decimation: identify.fin.sampling)
        self.steps = steps_for(self.fs)
        self.h = 1.0 / (self.steps * self.fs)
        rec_ch = {c: _undo_latency(rec, c) for c in ("force",) + CHANNELS}
        self.force = rec_ch["force"]
        if not np.all(np.isfinite(self.force)):
            raise RecordingError(rec.source, "channel 'force' holds non-finite samples")
        self.lowpass_hz = force_band_top(self.force, self.fs)
        self.n_steps = self.steps * (self.n - 1)
        ts = np.arange(self.n) / self.fs
        self.t_steps = self.h * np.arange(self.n_steps + 1)
        self.F_steps = interpolate(self.force, self.steps)
        self.time_s = rec.start_time_s + ts
        self.y_rec = self._band(np.column_stack([rec_ch[c] for c in CHANNELS]))
        self.node_rows = _b_node_rows(model)
        sim = self.baseline_sim()
        res = self._simulate(sim)
        self.phi, self.dphi = res.phi, res.dphi
        from ..fin.tangent import branches
        self.kinds = branches(self.hinge, self.phi, self.dphi)
        a_tip = res.ydd[:, 0]
        # Newmark's velocity update is the trapezoid rule on the acceleration.
        vel = np.vstack([np.zeros((1, res.ydd.shape[1])),
                         np.cumsum(0.5 * self.h * (res.ydd[1:] + res.ydd[:-1]), axis=0)])
        self.node_velocity = {nd: vel[:, 1 + i] for i, nd in enumerate(self.node_rows)}
        self.y_sim = self.process(res.y[:, 0], a_tip)
        edge = max(int(EDGE_SHARE * self.n), 20)
        self.keep = np.zeros(self.n, bool)
        self.keep[edge:self.n - edge] = True
        # the baseline's own time-step error, fitted out (explain.fin_stepping)
        # (d kept: explain.fin_refine refits its coefficient for a refined model)
        from .fin_stepping import coefficient, step_error
        self.step_error = step_error(self)
        self.step_coefficient = coefficient(self.step_error, self.y_rec - self.y_sim, self.keep)
        self.step_correction = self.step_coefficient * self.step_error
        self.y_sim = self.y_sim + self.step_correction
        r0 = (self.y_rec - self.y_sim)[self.keep]
        self.scale = 1.0 / np.maximum(np.sqrt(np.mean(r0 ** 2, axis=0)), 1e-300)
        nk = int(self.keep.sum())
        block = (np.arange(nk) * N_BLOCKS) // nk
        self.unit = np.repeat(block, 2)          # (sample, channel) entries, sample-major
        self.n_units = N_BLOCKS
        self.n_folds = min(MAX_FOLDS, N_BLOCKS)
        perm = np.random.default_rng(0).permutation(N_BLOCKS)
        fold_of_unit = np.empty(N_BLOCKS, int)
        fold_of_unit[perm] = np.arange(N_BLOCKS) % self.n_folds
        self.fold = fold_of_unit[self.unit]
        self.r0 = self.flat(self.y_rec - self.y_sim)
        self._cols: dict = {}

    # --- simulation ---------------------------------------------------------

    def baseline_sim(self) -> FinSim:
        m = self.model
        return FinSim(m.M, m.C, m.Ks, m.e, m.b_tip, dict(self.node_rows), hinge=self.hinge)

    def _simulate(self, sim: FinSim):
        from dataclasses import replace

        from ..fin.newmark import simulate
        model = replace(self.model, M=sim.M, C=sim.C, Ks=sim.Ks)
        F = self.F_steps
        R = np.vstack([model.b_tip] + list(sim.node_rows.values()))
        # Events are not located: a split step sets the stiff constraint
        # modes ringing in the acceleration (average acceleration keeps all
        # of it), and the tangent model below is that of the uniform step.
        hinge = self.hinge if sim.hinge is None else sim.hinge
        return simulate(model, hinge, lambda t: F, self.h, self.n_steps, outputs=R, locate_events=False)

    def simulate(self, sim: FinSim) -> np.ndarray:
        """Processed (samples × 2) response of ``sim``, output terms applied."""
        res = self._simulate(sim)
        return self.simulate_outputs(self.process(res.y[:, 0], res.ydd[:, 0]) + self.step_correction, sim)

    def simulate_outputs(self, y, sim: FinSim) -> np.ndarray:
        """The processed response ``y`` (the baseline's time-step correction
        included) with ``sim``'s output terms applied."""
        for name, coef, nl in sim.output_terms:
            if name == "unmodelled_mode":
                y = y + coef["residue"] * self.mode_column(*nl)
            elif name.startswith("sensor_delay:"):
                ch = name.split(":", 1)[1]
                lag = coef["tau"] * self.fs
                if ch == "force":
                    y = np.column_stack([_advance(y[:, 0], lag), _advance(y[:, 1], lag)])
                else:
                    j = CHANNELS.index(ch)
                    y[:, j] = _advance(y[:, j], -lag)
        return y

    def process(self, w_steps, a_steps) -> np.ndarray:
        """Simulated outputs at the recorded samples, in the analysis band:
        low-passed at the step rate before decimation (flat to 0.4·fs), so the
        stiff modes' step-to-step ringing does not alias into the band."""
        return self._band(decimate(np.column_stack([w_steps, a_steps]), self.steps))

    def _band(self, y):
        from ..spectral import apply
        return np.column_stack([apply(y[:, j], self.fs, lowpass_hz=self.lowpass_hz, highpass_hz=HIGHPASS_HZ)
                                for j in range(y.shape[1])])

    def flat(self, y) -> np.ndarray:
        """Kept samples of both channels, scaled, sample-major."""
        return (y[self.keep] * self.scale).ravel()

    # --- columns the terms use ------------------------------------------------

    def tangent(self, name, nl) -> np.ndarray:
        """Response to term ``name``'s extra load at nonlinear value ``nl``;
        every catalogue load is run in one pass of the tangent model (one
        column each) the first time one is asked for."""
        key = (name, nl)
        if ("tangent", key) not in self._cols:
            self.tangent_pass()
        return self._cols[("tangent", key)]

    def tangent_pass(self, want=None) -> None:
        """One pass of the tangent model for the catalogue loads not yet
        held (only those in ``want``, a set of (term, value), when given)."""
        from ..fin.tangent import respond
        loads = {}
        for tn, t in fin_catalogue().items():
            for v, ld in t.fin_loads(self).items():
                k = (tn, v)
                if (want is None or k in want) and ("tangent", k) not in self._cols:
                    loads[k] = ld
        if not loads:
            return
        names = list(loads)
        d, a = respond(self.model, self.hinge, self.h, self.kinds,
                       np.column_stack([loads[k][0] for k in names]),
                       np.column_stack([loads[k][1] for k in names]))
        for i, k in enumerate(names):
            self._cols[("tangent", k)] = self.process(d[:, 0, i], a[:, 0, i])

    def mode_column(self, f_hz, zeta) -> np.ndarray:
        """Tip displacement and acceleration of a unit-residue mode driven by
        the recorded force, static part included (the tip force is not an
        interface load of B, so the Craig–Bampton constraint modes do not
        hold a truncated mode's static flexibility for it): causal
        (zero-padded FFT), in the analysis band."""
        if "force_spectrum" not in self._cols:
            from scipy.fft import next_fast_len

            from ..spectral import band_gain, highpass_gain
            # zero padding of 0.25 s: the slowest mode tried (50 Hz, ζ 0.5 %) has
            # decayed to a few % of itself by then ... and the band's edges are trimmed
            nfft = next_fast_len(self.n + int(0.25 * self.fs), real=True)
            f = np.fft.rfftfreq(nfft, 1.0 / self.fs)
            G = band_gain(f, self.lowpass_hz) * highpass_gain(f, HIGHPASS_HZ)
            self._cols["force_spectrum"] = (nfft, np.fft.rfft(self.force - np.mean(self.force), nfft) * G,
                                            2 * np.pi * f)
        nfft, Fw, W = self._cols["force_spectrum"]
        w = 2 * np.pi * f_hz
        H = 1.0 / (w * w - W * W + 2j * zeta * w * W)
        d = np.fft.irfft(Fw * H, nfft)[:self.n]
        a = np.fft.irfft(Fw * H * -(W * W), nfft)[:self.n]
        return np.column_stack([d, a])

    def output_rates(self) -> np.ndarray:
        from ..spectral import apply
        if "rates" not in self._cols:
            self._cols["rates"] = np.column_stack([apply(self.y_sim[:, j], self.fs, derivative=1)
                                                   for j in range(2)])
        return self._cols["rates"]


def force_band_top(force, fs) -> float:
    """Top of the analysis band [Hz]: the highest frequency below
    LOWPASS_SHARE·fs where the force's spectrum (Welch, ~20 Hz resolution,
    smoothed over 5 bins) is FORCE_SNR_POWER above its lowest level in
    HIGHPASS_HZ … LOWPASS_SHARE·fs (the noise floor, or the weakest drive)."""
    from scipy.signal import welch
    top = LOWPASS_SHARE * fs
    nper = int(min(len(force), 2 ** int(np.ceil(np.log2(fs / 20.0)))))
    f, P = welch(np.asarray(force, float) - np.mean(force), fs, nperseg=nper)
    P = np.convolve(P, np.ones(5) / 5, mode="same")
    inb = (f >= HIGHPASS_HZ) & (f <= top)
    if not inb.any():
        return top
    floor = float(P[inb].min())
    ok = np.flatnonzero(inb & (P >= FORCE_SNR_POWER * max(floor, 1e-300)))
    if ok.size == 0:
        return top
    return float(min(top, max(f[ok[-1]], 10 * HIGHPASS_HZ)))


def _b_node_rows(model) -> dict:
    """Reduced-coordinate row of w at every node of B off the hinge line."""
    from ..fin.geometry import build_fin
    from ..fin.model import W
    from ..structure.coupling import recovery_matrix
    _, gphys, offs = recovery_matrix(model.coupled)
    B = model.coupled.assembly.parts["B"].sub
    fin = build_fin(model.geometry)
    hinge = set(int(x) for x in fin.hinge_b)
    return {int(nd): model.T[int(gphys[offs["B"] + B.resolve([int(nd), W])])].copy()
            for nd in B.node_ids if int(nd) not in hinge}


def _undo_latency(rec, name):
    """A sensor's documented latency (calibration ``latency_s``) undone, as
    the single-DOF engine does (identify.conditioning)."""
    from ..spectral import advance
    x = np.asarray(rec.channels[name], float)
    lat = float(rec.calibration.get(name, {}).get("latency_s", 0.0) or 0.0)
    if lat <= 0 or not np.isfinite(lat):
        return x
    return advance(x, lat * rec.sample_rate_hz)


def _advance(x, n_samples):
    from ..spectral import advance
    return advance(x, n_samples)


# --------------------------------------------------------------------------
# Regression of the misfit on the columns, held out by folds
# --------------------------------------------------------------------------

@dataclass
class FinModelState:
    """A model: the baseline plus terms (name, nonlinear value) with their
    coefficients (full-data fit)."""
    terms: list
    coef: dict = field(default_factory=dict)

    def copy(self):
        return FinModelState(list(self.terms), dict(self.coef))


def columns(fc: FinContext, name: str, nl) -> dict[str, np.ndarray]:
    key = (name, nl if not isinstance(nl, np.ndarray) else tuple(nl))
    if key not in fc._cols:
        cols = fin_term(name).fin_columns(fc, nl, name)
        fc._cols[key] = {k: fc.flat(v) for k, v in cols.items()}
    return fc._cols[key]


def design(fc, terms):
    cols, names = [], []
    for name, nl in terms:
        for k, c in columns(fc, name, nl).items():
            cols.append(c)
            names.append((name, k))
    X = np.column_stack(cols) if cols else np.empty((len(fc.r0), 0))
    return X, names


def fit(fc, terms) -> FinModelState:
    X, names = design(fc, terms)
    th = solve_normal(X.T @ X, X.T @ fc.r0) if names else np.empty(0)
    return FinModelState(list(terms), {nk: float(v) for nk, v in zip(names, th)})


def residual(fc, state: FinModelState) -> np.ndarray:
    X, names = design(fc, state.terms)
    return fc.r0 - (X @ np.array([state.coef[n] for n in names]) if names else 0.0)


def heldout(fc, terms):
    """Held-out residual of every entry (fitted without its fold)."""
    X, names = design(fc, terms)
    r = fc.r0
    if not names:
        return r.copy()
    A, b = X.T @ X, X.T @ r
    out = np.empty_like(r)
    for k in range(fc.n_folds):
        te = fc.fold == k
        Xt = X[te]
        th = solve_downdated(A, b, Xt.T @ Xt, Xt.T @ r[te])
        out[te] = r[te] - Xt @ th
    return out


def unit_mse(fc, r):
    return np.bincount(fc.unit, r * r, minlength=fc.n_units) / np.maximum(
        np.bincount(fc.unit, minlength=fc.n_units), 1)


def _trial(name, state, um, base_um) -> Trial:
    d = 1.0 - um / base_um
    gain = float(np.mean(d))
    t = float(gain / (np.std(d, ddof=1) / np.sqrt(len(d)) + 1e-300))
    return Trial(term=name, model=state, unit_mse=um, gain=gain, t=t, p=sign_flip_p(d))


def _profiled_mode_cost(fc, have):
    """In-sample cost of ``have`` plus a truncated mode, as a function of
    the mode's (frequency, damping ratio): the other columns' normal
    equations are built once."""
    X0, _ = design(fc, have)
    A00, b0 = X0.T @ X0, X0.T @ fc.r0
    rr = float(fc.r0 @ fc.r0)
    p = X0.shape[1]

    def cost(f, z):
        c = fc.flat(fc.mode_column(f, z))
        A = np.empty((p + 1, p + 1))
        A[:p, :p], A[:p, p] = A00, X0.T @ c
        A[p, :p], A[p, p] = A[:p, p], c @ c
        b = np.append(b0, c @ fc.r0)
        th = solve_normal(A, b)
        return rr - float(th @ b)
    return cost


def _search_mode(fc, have):
    """Frequency of a truncated mode on the catalogue grid at a middle
    damping ratio, refined between its neighbours, then its damping ratio."""
    from scipy import optimize
    grid = [float(f) for f in fin_term("unmodelled_mode").fin_grid or ()]
    grid = [f for f in grid if f < fc.lowpass_hz]
    cost = _profiled_mode_cost(fc, have)
    z0 = 0.02
    costs = [cost(f, z0) for f in grid]
    k = int(np.argmin(costs))
    at_edge = k in (0, len(grid) - 1)
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(lambda lf: cost(float(np.exp(lf)), z0),
                                   bounds=(np.log(lo), np.log(hi)), method="bounded", options={"xatol": 2e-4})
    f = float(np.exp(res.x))
    zc = [cost(f, z) for z in MODE_DAMPING]
    return (f, MODE_DAMPING[int(np.argmin(zc))]), at_edge


def _search_values(fc, have, name, values):
    """The nonlinear value of a one-column term with least in-sample cost."""
    X0, _ = design(fc, have)
    A00, b0 = X0.T @ X0, X0.T @ fc.r0
    p = X0.shape[1]
    best, arg = np.inf, None
    for v in values:
        (c,) = columns(fc, name, v).values()
        A = np.empty((p + 1, p + 1))
        A[:p, :p], A[:p, p] = A00, X0.T @ c
        A[p, :p], A[p, p] = A[:p, p], c @ c
        b = np.append(b0, c @ fc.r0)
        cost = -float(solve_normal(A, b) @ b)
        if cost < best:
            best, arg = cost, v
    return arg


def try_term(fc, current: list, name: str, cur_um) -> Trial:
    term = fin_term(name)
    at_edge = False
    values = term.fin_values(fc)
    if name == "unmodelled_mode":
        nl, at_edge = _search_mode(fc, current)
    elif values is not None:
        nl = _search_values(fc, current, name, values)
    else:
        nl = None
    terms = current + [(name, nl)]
    st = fit(fc, terms)
    tr = _trial(name, st, unit_mse(fc, heldout(fc, terms)), cur_um)
    tr.at_edge = at_edge
    tr.reason = _validity(term, st, name) or own_mode(fc, name, nl)
    return tr


def _validity(term: FinTerm, st: FinModelState, name) -> str | None:
    if term.positive is not None:
        v = st.coef.get((name, term.positive))
        if v is not None and not v > 0:
            return f"it needs a negative {term.positive} ({v:.4g} {term.fin_units.get(term.positive, '')})"
    return None


@dataclass
class FinResult:
    fc: FinContext
    final: FinModelState
    steps: list                  # (Trial of the finding against the final model without it, terms before)
    trials: list                 # forward rounds
    rejected: list               # (Trial, reason)
    base_unit: np.ndarray
    #: The context the final model was scored on: ``fc`` itself, or the fin
    #: linearised about a refined model (explain.fin_refine.Linearised).
    lin: FinContext | None = None


def explain_fin(rec, spec, *, max_terms=4, model=None) -> FinResult:
    from ..blas import single_threaded_blas
    # Many small products and long dot products: threaded BLAS only spins.
    with single_threaded_blas():
        return _explain_fin(rec, spec, max_terms, model)


def _explain_fin(rec, spec, max_terms, model) -> FinResult:
    model = spec.build() if model is None else model
    fc = FinContext(rec, spec, model)
    base_um = unit_mse(fc, fc.r0)
    cur: list = []
    cur_um = base_um
    steps: list = []
    # The model's own parameters first (explain.fin_parameters), the
    # physics search on top of them.
    pe, spring = parameter_error_step(fc, base_um)
    rounds = [[pe] + ([spring] if spring is not None else [])]
    if pe.accepted:
        steps.append(pe)
        cur, cur_um = list(pe.model.terms), pe.unit_mse
    ctx = fc        # the linearisation point: the baseline, or the refined current model
    for i in range(len(rounds), len(rounds) + max_terms):
        have = {n for n, _ in cur} | spanned(cur)
        trials = [try_term(ctx, cur, name, cur_um) for name in fin_catalogue() if name not in have]
        for t in trials:
            t.round = i
        _refine(fc, ctx, trials, cur_um)
        rounds.append(trials)
        ok = [t for t in trials if t.accepted]
        if not ok:
            break
        # a tie up to rounding (two entries with the same column, e.g. a
        # user's term and a built-in one) goes to the earlier catalogue entry
        top = max(t.gain for t in ok)
        best = next(t for t in ok if t.gain >= top - 1e-9 * abs(top))
        steps.append(best)
        cur = list(best.model.terms)
        cur_um = best.unit_mse
        from .fin_refine import full
        ctx = full(getattr(best, "ctx", ctx))
    # parameter_error refined jointly with the physics on top (the search's
    # candidates on top of a parameter_error are not re-simulated:
    # explain.fin_refine.refine, so ctx is then the baseline)
    cur = refit_with(ctx, cur)
    superseded = None
    if len(steps) > 1 and steps[0].term == PARAMETER_ERROR:
        alone = _physics_alone(fc, steps[1:], base_um, len(rounds))
        if alone is not None:
            cur2, found2, ctx2, rounds2 = alone
            over = _trial(PARAMETER_ERROR, steps[0].model, unit_mse(ctx, heldout(ctx, cur)),
                          unit_mse(ctx2, heldout(ctx2, cur2)))
            over.round = steps[0].round
            if not (over.gain >= MIN_GAIN and over.p <= MAX_P):
                names = ", ".join(t.term for t in found2)
                if over.gain < MIN_GAIN:
                    how = (f"keeping the parameter changes on top of it lowers the held-out error by "
                           f"{100 * over.gain:.1f} % (the rule asks {100 * MIN_GAIN:g} %)")
                else:
                    how = (f"keeping the parameter changes on top of it lowers the held-out error by "
                           f"{100 * over.gain:.1f} %, but not significantly (p = {over.p:.2g})")
                # reported with its own figures: the gain of keeping it
                superseded = (over, f"the physics found on top of it ({names}), searched again without it, "
                              f"explains the recording as well: {how}")
                cur, steps, ctx = cur2, found2, ctx2
                rounds = rounds + rounds2
    final, kept, dropped = _eliminate(ctx, cur, steps)
    if superseded is not None:
        dropped = [superseded] + dropped
    taken = {t.term for t in kept} | {t.term for t, _ in dropped}
    refused: dict = {}
    for trials in rounds:
        for t in trials:
            if (t.term not in taken and (t.reason or t.at_edge) and t.gain >= MIN_GAIN and t.p <= MAX_P
                    and (t.term not in refused or t.gain > refused[t.term].gain)):
                refused[t.term] = t
    rejected = dropped + [(t, t.why_not) for t in sorted(refused.values(), key=lambda t: -t.gain)]
    return FinResult(fc, final, kept, rounds, rejected, base_um, ctx)


def _physics_alone(fc, found, base_um, first_round):
    """The physics found on top of a parameter_error (``found``, in order),
    searched again from the baseline without it: in each round every
    catalogue entry is tried (values searched, the leaders refined) as in
    a forward round, and the round must name the same entry next. A
    candidate on top of a parameter_error keeps its first-order fit and
    the value chosen there (the rig's non-modal damper: its node chosen on
    top of a ζ change, 1022, where alone and refined it is at 1033, with a
    third of the held-out error). Returns (terms, trials, context, rounds;
    the rounds numbered from ``first_round``), or None when the search
    alone goes another way."""
    from .fin_refine import full
    cur: list = []
    cur_um, ctx, trials, rounds = base_um, fc, [], []
    for k, t in enumerate(found):
        have = {n for n, _ in cur}
        tried = [try_term(ctx, cur, name, cur_um) for name in fin_catalogue() if name not in have]
        for x in tried:
            x.round = first_round + k
        _refine(fc, ctx, tried, cur_um)
        rounds.append(tried)
        ok = [x for x in tried if x.accepted]
        if not ok or max(ok, key=lambda x: x.gain).term != t.term:
            return None
        tr = max(ok, key=lambda x: x.gain)
        trials.append(tr)
        cur, cur_um = list(tr.model.terms), tr.unit_mse
        ctx = full(getattr(tr, "ctx", ctx))
    return cur, trials, ctx, rounds


def _refine(fc, ctx, trials, cur_um):
    """Gauss–Newton refinement by re-simulation of the round's leading
    candidates (explain.fin_refine): each is then scored at its own
    refined optimum."""
    from .fin_refine import refine_round

    def rescore(lin, st):
        name = st.terms[-1][0]
        tr = _trial(name, st, unit_mse(lin, heldout(lin, st.terms)), cur_um)
        tr.reason = _validity(fin_term(name), st, name) or own_mode(lin, name, dict(st.terms)[name])
        return tr
    refine_round(fc, ctx, trials, cur_um, rescore)


def _eliminate(fc, terms, found):
    """Every finding must survive removal from the final model by the rule."""
    order = {t.term: k for k, t in enumerate(found)}
    live = list(terms)
    dropped = []
    while True:
        um = unit_mse(fc, heldout(fc, live))
        st = fit(fc, live)
        tests = {}
        for item in live:
            rest = [x for x in live if x is not item]
            um_w = unit_mse(fc, heldout(fc, rest))
            tr = _trial(item[0], st, um, um_w)
            tr.reason = _validity(fin_term(item[0]), st, item[0])
            tr.round = found[order[item[0]]].round
            tests[item[0]] = (tr, rest)
        weak = [n for n in tests if not tests[n][0].accepted]
        if not weak:
            break
        worst = min(weak, key=lambda n: tests[n][0].gain)
        tr = tests[worst][0]
        why = tr.why_not
        if not tr.reason and tr.gain < MIN_GAIN:
            why = (f"dropping it from the final model raises the held-out error by only "
                   f"{100 * tr.gain:.1f} % (the rule asks {100 * MIN_GAIN:g} %)")
        dropped.append((tr, why))
        live = tests[worst][1]
    kept = sorted((tests[n][0] for n in tests), key=lambda t: -t.gain) if live else []
    return fit(fc, live), kept, dropped
