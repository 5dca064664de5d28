"""Gauss–Newton refinement of a fin candidate by re-simulation.

The engine's columns (fin_baseline) are first-order sensitivities along the
BASELINE trajectory. For a large effect that is not enough: a hinge-line
spring of a quarter of K2 moves the in-gap hinge mode by ~12 %, and the
first-order column of the spring (the baseline's response to −φ) no longer
has the shape of the change, so a cubic spring's column fits it better.

Refinement compares every candidate at its own optimum: with the model's
terms at their current coefficients the fin is re-simulated exactly (each
term's ``fin_simulate``: a spring or damper into the matrices, a mode or a
delay on the outputs), the tangent-linear model is re-built along the NEW
trajectory (identify.fin.tangent, every term's ``fin_loads`` evaluated on
it), and the NEW misfit is regressed on the new columns: a Gauss–Newton
step. It stops when the step changes the fitted response by less than
STEP_TOL of itself.

A ``Linearised`` context is the fin linearised about such a model: its
misfit is r* + J*·θ* (the re-simulated misfit, plus the columns times the
coefficients they were simulated with), so fitting the same terms to it
gives back θ* and adding a candidate's column is the first-order step from
the refined model. The engine's regression, held-out rule and backward
elimination (fin_baseline.fit / heldout / _eliminate) run on it unchanged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .fin_baseline import CHANNELS, FinContext, FinModelState, design, fit
from .fin_parameters import NAME as PARAMETER_ERROR
from .fin_parameters import fin_term

#: Gauss–Newton stops when a step changes the fitted response by less than
#: this share of it (in the scaled misfit's norm).
STEP_TOL = 2e-3
#: The first-order fit holds when one exact re-simulation's misfit (sum of
#: squares) is within this share of the misfit first order predicts would
#: remain: the rule's own MIN_GAIN, so what first order gets wrong could not
#: pass the rule as a next finding (nor hide one).
LINEAR_TOL = 0.03
#: Candidates refined: first-order gain at least this share of the round's best.
REFINE_SHARE = 0.5
#: At most this many re-simulations per candidate.
MAX_ITER = 6
#: A step that raises the re-simulated misfit is halved at most this often.
MAX_HALVINGS = 3


class Linearised(FinContext):
    """The fin linearised about ``state`` (baseline + terms at their
    coefficients, every one re-simulated exactly). Shares the recording,
    band, scaling, blocks and folds of the baseline context ``base``.

    ``lazy``: tangent columns only for the state's own terms (a
    Gauss–Newton iteration needs no others); otherwise every catalogue load
    in one pass, as the baseline context does for a forward round."""

    def __init__(self, base: FinContext, state: FinModelState, *, lazy: bool = True):
        self.__dict__.update(base.__dict__)
        self.base = base
        self.state = state
        self.lazy = lazy
        self._cols = {}
        if "force_spectrum" in base._cols:             # the truncated mode's drive: trajectory-free
            self._cols["force_spectrum"] = base._cols["force_spectrum"]
        sim = base.baseline_sim()
        for name, nl in state.terms:
            coef = {k: v for (n, k), v in state.coef.items() if n == name}
            if not fin_term(name).fin_simulate(coef, nl, sim, name):
                raise NotSimulated(name)
        self.sim = sim
        self.model = replace(base.model, M=sim.M, C=sim.C, Ks=sim.Ks)
        res = base._simulate(sim)
        self.phi, self.dphi = res.phi, res.dphi
        from ..fin.tangent import branches
        self.kinds = branches(self.hinge, self.phi, self.dphi)
        vel = np.vstack([np.zeros((1, res.ydd.shape[1])),
                         np.cumsum(0.5 * self.h * (res.ydd[1:] + res.ydd[:-1]), axis=0)])
        self.node_velocity = {nd: vel[:, 1 + i] for i, nd in enumerate(self.node_rows)}
        # the baseline's own time-step error (explain.fin_stepping), its one
        # coefficient refitted for this model (fitted on the baseline's
        # misfit it had also taken up part of the effect now modelled)
        y = base.simulate_outputs(base.process(res.y[:, 0], res.ydd[:, 0]), sim)
        from .fin_stepping import coefficient
        d = base.step_error
        self.step_coefficient = coefficient(d, self.y_rec - y, self.keep)
        self.step_correction = self.step_coefficient * d
        self.y_sim = y + self.step_correction
        self.r_sim = self.flat(self.y_rec - self.y_sim)
        self._r0: np.ndarray | None = None

    @property
    def r0(self) -> np.ndarray:
        """r* + J*·θ* (the columns built on first use: a model found linear
        enough by ``refine``'s check never needs them)."""
        if self._r0 is None:
            X, names = design(self, self.state.terms)
            th = np.array([self.state.coef[nk] for nk in names]) if names else np.empty(0)
            self._r0 = self.r_sim + (X @ th if names else 0.0)
        return self._r0

    @r0.setter
    def r0(self, v):
        self._r0 = v

    def baseline_sim(self):
        return self.base.baseline_sim()

    def tangent(self, name, nl) -> np.ndarray:
        if not self.lazy:
            return super().tangent(name, nl)
        key = (name, nl)
        if ("tangent", key) not in self._cols:
            # every load the state's terms need, in one pass
            self.tangent_pass({(n, v) for n, v in self.state.terms} | {key})
        return self._cols[("tangent", key)]

    def misfit_ss(self) -> float:
        return float(self.r_sim @ self.r_sim)


class NotSimulated(Exception):
    """A term that only has a first-order form (no ``fin_simulate``)."""


def refine(base: FinContext, ctx: FinContext, state: FinModelState):
    """Gauss–Newton from ``state`` (a first-order fit on ``ctx``): returns
    (Linearised context at the refined model, refined state, re-simulations),
    or None when the first-order fit holds (or a term cannot be simulated).

    The first re-simulation checks the first-order fit: when the exactly
    simulated misfit is within LINEAR_TOL of the misfit first order predicts
    would remain, the columns are linear enough and the candidate keeps its
    first-order fit (no tangent pass is spent on it).

    A state holding ``parameter_error`` is not refined here: that term has
    its own Gauss-Newton refit by re-simulation (explain.fin_parameters:
    refine, and refit_with jointly with the physics found on top), and its
    columns are those of the baseline context; the candidates on top of it
    keep their first-order fit."""
    terms = list(state.terms)
    if any(n == PARAMETER_ERROR for n, _ in terms):
        return None
    try:
        lin = Linearised(base, state)
    except NotSimulated:
        return None
    X0, names = design(ctx, terms)
    th0 = np.array([state.coef[k] for k in names])
    r_pred = ctx.r0 - X0 @ th0
    left = float(r_pred @ r_pred)
    if abs(lin.misfit_ss() - left) <= LINEAR_TOL * left:
        return None
    st = state
    it = 1
    while True:
        new = fit(lin, terms)
        X, names = design(lin, terms)
        d = np.array([new.coef[k] - st.coef[k] for k in names])
        th = np.array([new.coef[k] for k in names])
        step = float(np.linalg.norm(X @ d)) / max(float(np.linalg.norm(X @ th)), 1e-300)
        if step < STEP_TOL or it >= MAX_ITER:
            # lin is within STEP_TOL of the optimum: its linear problem is the refined fit
            return lin, new, it
        cand = Linearised(base, new)
        it += 1
        halvings = 0
        while cand.misfit_ss() > lin.misfit_ss() and halvings < MAX_HALVINGS and it < MAX_ITER:
            new = FinModelState(terms, {k: 0.5 * (st.coef[k] + new.coef[k]) for k in names})
            cand = Linearised(base, new)
            it += 1
            halvings += 1
        lin, st = cand, new


def refine_round(base: FinContext, ctx: FinContext, trials: list, cur_um, rescore) -> None:
    """Refine the round's candidates that could win: first-order held-out
    gain >= the rule's MIN_GAIN and at least REFINE_SHARE of the round's best
    (a candidate further behind would need a first-order error larger than
    most of its own effect to overtake). Each refined trial is re-scored by
    ``rescore(lin, state) -> Trial`` on its own linearisation, which
    it keeps as ``trial.ctx`` (the next round starts there)."""
    from .search import MIN_GAIN
    if not trials:
        return
    top = max(t.gain for t in trials)
    for k, t in enumerate(trials):
        if t.gain < MIN_GAIN or t.gain < REFINE_SHARE * top:
            continue
        out = refine(base, ctx, t.model)
        if out is None:
            continue
        lin, st, iters = out
        tr = rescore(lin, st)
        moved = research_value(base, lin, st)
        if moved is not None:
            lin2, st2, iters2 = moved
            tr2 = rescore(lin2, st2)
            iters += iters2                 # spent, whichever is kept
            if (tr2.accepted, tr2.gain) > (tr.accepted, tr.gain):
                lin, st, tr = lin2, st2, tr2
        tr.round, tr.at_edge = t.round, t.at_edge
        # Trial (explain.search) is shared with the single-DOF engine: the
        # refinement's record rides along as plain attributes
        setattr(tr, "refined", {"iterations": iters, "first_order_coef": dict(t.model.coef),
                                "first_order_gain": t.gain})
        setattr(tr, "ctx", lin)
        trials[k] = tr


def research_value(base: FinContext, lin: FinContext, state: FinModelState):
    """A discrete nonlinear value (a damper's node) chosen at first order
    along the baseline's trajectory, searched again at the refined model:
    on the rig's non-modal damper the baseline's columns put it at the
    leading tip corner, and the refined model's columns at the trailing
    one, where it was (held-out error 8 % lower). Returns the refinement
    at the new value, or None when the value stays."""
    from .fin_baseline import _search_values
    name, v = state.terms[-1]
    values = fin_term(name).fin_values(lin)
    if not values:
        return None
    full(lin)          # every node's column in one tangent pass
    v2 = _search_values(lin, state.terms[:-1], name, values)
    if v2 == v:
        return None
    terms = state.terms[:-1] + [(name, v2)]
    first = fit(lin, terms)
    out = refine(base, lin, first)
    # None: the re-simulation at the new value (one) matched its first-order
    # fit on lin, so lin (linearised at the old value) stands for it
    return (lin, first, 1) if out is None else out


def full(lin: FinContext) -> FinContext:
    """The context a forward round runs on: every catalogue load in one
    tangent pass."""
    if isinstance(lin, Linearised):
        lin.lazy = False
    return lin


__all__ = ["CHANNELS", "Linearised", "NotSimulated", "refine", "refine_round", "research_value", "full"]
