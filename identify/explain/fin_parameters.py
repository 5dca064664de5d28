"""``parameter_error`` on the coupled fin: before missing physics is
searched, does refitting the fin model's own hinge parameters (K1 K2 K3 s1
s2 C1 Fc P of Eq. 3) explain the mismatch?

Each parameter is one column: the response's sensitivity to it along the
baseline trajectory, from the tangent-linear model (identify.fin.tangent)
with the load e·(−∂f_h/∂θ) per step, where f_h = P + K1·a + K2·b + K3·c +
C1·φ̇ + Fc·sign(φ̇) (identify.hinge.stiffness_basis: a, b, c):

- ∂/∂K1 = a = min(φ−s1, 0), ∂/∂K2 = b = clip(φ, s1, s2)−s1, ∂/∂K3 = c =
  max(φ−s2, 0): each acts on the branch where it holds (and K2 above s2,
  through the gap's span);
- ∂/∂s1 = −K1 below s1, −K2 above it; ∂/∂s2 = K2−K3 above s2, 0 below
  (the break point's shift moves the branch's line);
- ∂/∂C1 = φ̇; ∂/∂Fc = sign(φ̇) while slipping, 0 while stuck (a stuck
  hinge takes up a small change of its friction limit); ∂/∂P = 1.

The eight columns enter the misfit regression like a term's (one
"parameter_error" term with eight coefficients = the parameter changes),
are scored by the same held-out rule against the baseline, and a
parameter is named only when its change is resolved: beyond N_SE
delete-a-fold jackknife errors.

A hinge-line spring k (``interface_stiffness``) is exactly K1, K2, K3 all
+k and P +k·s1: it lies inside the parameter span. The engine therefore
prefers the spring (one parameter) unless the refit beats the spring alone
by the rule itself (held-out gain ≥ MIN_GAIN against the spring with
p ≤ MAX_P): a uniformly wrong hinge-line stiffness is reported as
``interface_stiffness``, a K2-only (or otherwise non-uniform) error as
``parameter_error``. Once ``parameter_error`` is in the model, the spring
adds nothing more (its column is in the span) and the physics search
runs on top.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..physics import N_SE
from ..physics.structural import FinTerm
from ..physics.structural import fin_term as _structural_fin_term
from .search import MAX_P, MIN_GAIN

NAME = "parameter_error"
#: The hinge's Eq. 3 parameters (columns from the tangent model) ...
PARAMS = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P")
#: ... and the structure's damping ratio (the FIN_MODEL's zeta; its
#: coefficient is the relative change, its column a finite difference of
#: the simulation with C scaled by 1 + ZETA_STEP).
ALL = PARAMS + ("zeta",)
ZETA_STEP = 0.05
UNITS = {"K1": "N·m/rad", "K2": "N·m/rad", "K3": "N·m/rad", "s1": "rad", "s2": "rad",
         "C1": "N·m·s/rad", "Fc": "N·m", "P": "N·m", "zeta": "relative"}


def hinge_sensitivities(hinge, phi: np.ndarray, dphi: np.ndarray, kinds: np.ndarray) -> np.ndarray:
    """(steps × 8) ∂f_h/∂θ along a trajectory, θ in PARAMS order (see the
    module docstring); ``kinds`` from identify.fin.tangent.branches."""
    from ..hinge import stiffness_basis
    a, b, c = stiffness_basis(phi, hinge.s1, hinge.s2)
    below, above = phi < hinge.s1, phi > hinge.s2
    slip = kinds != 3
    return np.column_stack([
        a, b, c,
        np.where(below, -hinge.K1, -hinge.K2),
        np.where(above, hinge.K2 - hinge.K3, 0.0),
        dphi,
        np.where(slip, np.sign(dphi), 0.0),
        np.ones_like(phi)])


class ParameterError(FinTerm):
    """The fin model's own Eq. 3 parameters refitted (eight columns; the
    coefficients are the changes Δθ)."""
    name = NAME
    fin_units = {k: UNITS[k] for k in ALL}

    def fin_columns(self, fc, nl, name):
        """nl None: the first-order columns at the baseline; nl REFINED: the
        exact change of the response from the baseline to the Gauss–Newton
        refit (coefficient ≈ 1) and the columns at the refit."""
        if is_refined(nl):
            return fc._cols[(REFINED_KEY, nl)]
        key = "parameter_error_columns"
        if key not in fc._cols:
            cols = sensitivity_columns(fc, fc.hinge, fc.phi, fc.dphi, fc.kinds)
            cols["zeta"] = zeta_column(fc, fc.hinge, 0.0, fc.y_sim)
            fc._cols[key] = cols
        return fc._cols[key]

    def fin_parameters(self, coef, nl, name):
        return {k: coef[k] for k in ALL}

    def fin_evidence(self, params):
        s = params.get("summary") if isinstance(params, dict) else None
        return f"the fin model's own hinge parameters being off: {s}" if s else ""

    def fin_simulate(self, coef, nl, sim, name):
        # the refitted hinge itself in the exact re-simulation
        base = sim.hinge
        if base is None:
            return False
        delta = {k: coef[k] + base_delta(nl).get(k, 0.0) for k in ALL}
        if not 1.0 + delta["zeta"] > 0:
            return False
        sim.C = sim.C * (1.0 + delta["zeta"])
        try:
            sim.hinge = refit_hinge(base, delta)
        except ValueError:          # s1 >= s2 or Fc < 0: no Eq. 3 hinge to simulate
            return False
        return True


PARAMETER_ERROR = ParameterError()
#: The nonlinear value of a Gauss–Newton-refined parameter_error is
#: (REFINED, the refit's changes in PARAMS order).
REFINED = "refined"
REFINED_KEY = "parameter_error_refined"


def is_refined(nl) -> bool:
    return isinstance(nl, tuple) and len(nl) == 2 and nl[0] == REFINED


def base_delta(nl) -> dict:
    return dict(zip(ALL, nl[1])) if is_refined(nl) else {}


def zeta_column(fc, hinge, dzeta, y) -> np.ndarray:
    """Response per unit relative change of the structure's damping, at
    hinge ``hinge`` and relative change ``dzeta`` (response ``y`` there)."""
    sim = fc.baseline_sim()
    sim.hinge = hinge
    sim.C = sim.C * (1.0 + dzeta + ZETA_STEP)
    return (fc.simulate(sim) - y) / ZETA_STEP
#: Gauss–Newton: simulations at most, and the relative fall of the
#: in-sample misfit below which it stops.
GN_ITERATIONS = 4
GN_RTOL = 1e-3


def sensitivity_columns(fc, hinge, phi, dphi, kinds) -> dict:
    """(samples × 2) response per unit change of each parameter, by the
    tangent model along the trajectory (phi, dphi, kinds) of ``hinge``."""
    from ..fin.tangent import respond
    S = hinge_sensitivities(hinge, phi, dphi, kinds)
    e = fc.model.e
    d, a = respond(fc.model, hinge, fc.h, kinds, np.tile(e[:, None], (1, len(PARAMS))), -S)
    return {k: fc.process(d[:, 0, i], a[:, 0, i]) for i, k in enumerate(PARAMS)}


def refine(fc, delta: dict, others: list | None = None) -> tuple:
    """Gauss–Newton from the first-order change ``delta``: simulate the
    refitted hinge exactly, linearise there, correct, while the in-sample
    misfit falls by more than GN_RTOL (an 8 % K2 comes out 7 % at first
    order; a shifted break point moves the switching instants, which the
    first order holds). Stores the columns of the REFINED term: 'exact' =
    the simulated response change from the baseline to the refit, and the
    sensitivities at the refit; returns the term's nonlinear value.
    ``others``: terms fitted jointly (their columns held as they are), so
    a physics term found on top does not leave the refit where the
    parameters alone had put it."""
    from ..fin.tangent import branches
    from .fin_baseline import design
    from .search import solve_normal
    Xo = design(fc, others)[0] if others else np.empty((len(fc.r0), 0))
    Ao = Xo.T @ Xo

    def cost_of(r):
        if not Xo.shape[1]:
            return float(r @ r)
        th = solve_normal(Ao, Xo.T @ r)
        e = r - Xo @ th
        return float(e @ e)

    def at(d) -> tuple[float, np.ndarray, np.ndarray, dict]:
        h = refit_hinge(fc.hinge, d)
        sim = fc.baseline_sim()
        sim.hinge = h
        sim.C = sim.C * (1.0 + d["zeta"])
        res = fc._simulate(sim)
        y = fc.process(res.y[:, 0], res.ydd[:, 0]) + fc.step_correction
        r = fc.flat(fc.y_rec - y)
        cols = sensitivity_columns(fc, h, res.phi, res.dphi, branches(h, res.phi, res.dphi))
        cols["zeta"] = zeta_column(fc, h, d["zeta"], y)
        return cost_of(r), r, y, cols

    delta = dict(delta)
    best = (delta,) + at(delta)
    for _ in range(GN_ITERATIONS - 1):
        d0, cost0, r, _, cols = best
        X = np.column_stack([fc.flat(cols[k]) for k in ALL] + [Xo])
        step = solve_normal(X.T @ X, X.T @ r)[:len(ALL)]
        d1 = {k: d0[k] + float(step[i]) for i, k in enumerate(ALL)}
        if not 1.0 + d1["zeta"] > 0:
            break
        try:
            trial = (d1,) + at(d1)
        except ValueError:              # stepped out of Eq. 3 (s1 >= s2, Fc < 0)
            break
        if trial[1] >= cost0:
            break
        best = trial
        if trial[1] > (1.0 - GN_RTOL) * cost0:
            break
    delta, _, _, y, cols = best
    nl = (REFINED, tuple(float(delta[k]) for k in ALL))
    fc._cols[(REFINED_KEY, nl)] = {"exact": y - fc.y_sim, **cols}
    return nl


#: A truncated mode found within this share of one of the model's own
#: modes (hinge line at K2, as stepped and as continuous) is that mode.
MODE_COINCIDE = 0.02


def own_mode(fc, name, nl) -> str | None:
    """Why an ``unmodelled_mode`` at the model's own mode is no missing
    mode (None otherwise): a mode on top of a modelled one, with its own
    residue and damping, changes that resonance's height and width - it
    absorbs a wrong damping ratio or frequency of the model's mode."""
    if name != "unmodelled_mode" or nl is None:
        return None
    f = float(nl[0])
    if "own_modes" not in fc._cols:
        fm = fc.model.frequencies_hz(fc.hinge.K2)
        fm = fm[fm > 0]
        fd = np.arctan(np.pi * fm * fc.h) / (np.pi * fc.h)      # as Newmark steps them
        fc._cols["own_modes"] = np.concatenate([fm, fd])
    fm = fc._cols["own_modes"]
    k = int(np.argmin(np.abs(fm - f) / fm))
    if abs(fm[k] - f) / fm[k] < MODE_COINCIDE:
        return (f"a mode at {f:.4g} Hz is the model's own mode at {fm[k]:.4g} Hz (within "
                f"{100 * MODE_COINCIDE:g} %): the misfit there reads as that mode's damping or frequency "
                "being off, not as a missing mode")
    return None


#: Terms whose columns lie in the parameter span: not candidates once
#: parameter_error is in the model (on top of a refit linearised elsewhere
#: they would only take up its linearisation's remainder).
SPANNED = ("interface_stiffness",)


def spanned(terms: list) -> set:
    return set(SPANNED) if any(n == NAME for n, _ in terms) else set()


def refit_with(fc, terms: list) -> list:
    """``terms`` with a parameter_error among other terms refined jointly
    with them (refine's ``others``); unchanged otherwise."""
    pe = [t for t in terms if t[0] == NAME]
    others = [t for t in terms if t[0] != NAME]
    if not pe or not others or not is_refined(pe[0][1]):
        return terms
    nl = refine(fc, base_delta(pe[0][1]), others)
    return [(NAME, nl) if t[0] == NAME else t for t in terms]


def fin_term(name: str) -> FinTerm:
    """identify.physics.structural.fin_term, plus ``parameter_error``."""
    return PARAMETER_ERROR if name == NAME else _structural_fin_term(name)


def refit_hinge(hinge, delta: dict):
    return replace(hinge, **{k: getattr(hinge, k) + float(delta.get(k, 0.0)) for k in PARAMS})


def fold_coefs(fc, state) -> list[dict]:
    """The coefficients fitted without each fold (for jackknife errors).
    A refined parameter_error's 'exact' column is held at its full-data
    coefficient: the errors are those of the changes at the refit (the
    'exact' column is nearly the sensitivities' own combination there)."""
    from .fin_baseline import design
    from .search import solve_downdated
    X, names = design(fc, state.terms)
    r = fc.r0
    if (NAME, "exact") in names:
        j = names.index((NAME, "exact"))
        r = r - state.coef[(NAME, "exact")] * X[:, j]
        X = np.delete(X, j, axis=1)
        names = names[:j] + names[j + 1:]
    A, b = X.T @ X, X.T @ r
    out = []
    for k in range(fc.n_folds):
        te = fc.fold == k
        Xt = X[te]
        th = solve_downdated(A, b, Xt.T @ Xt, Xt.T @ r[te])
        out.append({nk: float(v) for nk, v in zip(names, th)})
    return out


def changes(fc, state) -> dict:
    """Which parameters are off and by how much in ``state`` (a
    FinModelState holding parameter_error): model value, refit, jackknife
    standard error, resolved (|Δ| > N_SE·SE), the held-out-unit gain of
    correcting it alone, and the words. Named (``off``): resolved and
    worth the rule's gain alone."""
    from .search import jackknife_se
    h = fc.hinge
    folds = fold_coefs(fc, state)
    nl = dict(state.terms).get(NAME)
    refined = is_refined(nl)
    given = base_delta(nl)
    out: dict[str, Any] = {}
    for k in ALL:
        d = float(state.coef.get((NAME, k), 0.0)) + float(given.get(k, 0.0))
        se = jackknife_se(lambda c, k=k: c[(NAME, k)], state.coef, folds)
        if k == "zeta":                 # coefficient = relative change
            v0 = float(fc.model.zeta)
            out[k] = {"model": v0, "refit": v0 * (1 + d), "change": v0 * d, "se": v0 * se, "relative": d,
                      "resolved": bool(abs(d) > N_SE * se)}
            continue
        v0 = float(getattr(h, k))
        out[k] = {"model": v0, "refit": v0 + d, "change": d, "se": se,
                  "relative": d / abs(v0) if v0 != 0 and k not in ("s1", "s2", "P") else None,
                  "resolved": bool(abs(d) > N_SE * se)}
    # A common shift of s1 and s2 is a rotation offset of the hinge line,
    # which moves φ by a constant: the 5 Hz high-pass of the comparison
    # cannot see it, so the break points are often resolved only as the
    # gap's width s2 - s1.
    d = out["s2"]["change"] - out["s1"]["change"]
    se = jackknife_se(lambda c: c[(NAME, "s2")] - c[(NAME, "s1")], state.coef, folds)
    out["gap"] = {"model": h.s2 - h.s1, "refit": h.s2 - h.s1 + d, "change": d, "se": se, "relative": None,
                  "resolved": bool(abs(d) > N_SE * se) and not (out["s1"]["resolved"] or out["s2"]["resolved"])}
    # ... and, as the single-DOF engine asks (explain.search), correcting
    # it alone (the others as given) must lower the held-out-unit error by
    # the rule's gain: a resolved change that only compensates others'
    # (or a form error of the model) is not named. First order, from the
    # baseline's columns.
    from . import fin_baseline as fb
    base_cols = fb.columns(fc, NAME, None)
    um0 = fb.unit_mse(fc, fc.r0)
    for k, c in out.items():
        keys = ("s1", "s2") if k == "gap" else (k,)
        r = fc.r0.copy()
        for kk in keys:
            dk = out[kk]["change"] / (fc.model.zeta if kk == "zeta" else 1.0)
            r -= base_cols[kk] * dk
        c["gain_alone"] = float(np.mean(1.0 - fb.unit_mse(fc, r) / np.maximum(um0, 1e-300)))
    off = sorted((k for k in out if out[k]["resolved"] and out[k]["gain_alone"] >= MIN_GAIN),
                 key=lambda k: -out[k]["gain_alone"])
    res: dict[str, Any] = {"off": off, "summary": words(out, off), "changes": out}
    if refined:
        res["exact_scale"] = float(state.coef.get((NAME, "exact"), 1.0))
        res["refined"] = "Gauss-Newton: refit simulated exactly"
    return res


def words(ch: dict, off: list) -> str:
    """"K2 is 8.0 % lower than the model's, s2 0.40 mrad higher"."""
    parts = []
    for i, k in enumerate(off):
        c = ch[k]
        way = "higher" if c["change"] > 0 else "lower"
        is_, tail = ("is ", " than the model's") if i == 0 else ("", "")
        if c["relative"] is not None:
            parts.append(f"{k} {is_}{100 * abs(c['relative']):.1f} % {way}{tail}")
        elif k == "gap":
            parts.append(f"the gap s2 - s1 {is_}{1e3 * abs(c['change']):.2f} mrad "
                         f"{'wider' if c['change'] > 0 else 'narrower'}{tail} (s1 {1e3 * ch['s1']['change']:+.2f}, "
                         f"s2 {1e3 * ch['s2']['change']:+.2f} mrad; which side moved is not resolved)")
        elif k in ("s1", "s2"):
            parts.append(f"{k} {is_}{1e3 * abs(c['change']):.2f} mrad {way}{tail}")
        else:
            parts.append(f"{k} {is_}{abs(c['change']):.3g} N·m {way}{tail}")
    return ", ".join(parts)


def _physical(fc, state) -> str | None:
    """Why the refitted hinge is no Eq. 3 hinge, or None."""
    v = {k: c["refit"] for k, c in changes(fc, state)["changes"].items()}
    bad = [f"{k} = {v[k]:.4g}" for k in ("K1", "K2", "K3", "zeta") if not v[k] > 0]
    bad += [f"{k} = {v[k]:.4g}" for k in ("C1", "Fc") if v[k] < 0]
    if not v["s1"] < v["s2"]:
        bad.append(f"s1 = {v['s1']:.4g} not below s2 = {v['s2']:.4g}")
    return f"the refitted hinge is not physical ({', '.join(bad)})" if bad else None


def parameter_error_step(fc, base_um):
    """The parameter_error trial against the baseline (its reason set when
    it is no finding), and the trial of the spring it was compared with
    (or None). First order decides whether it is worth refining; the
    refit is then refined by Gauss-Newton and compared with the spring,
    the simpler, at ITS refined optimum (explain.fin_refine: a large spring,
    25 % of K2, moves the hinge's switching instants and its first-order
    column is poor, so the refit would beat a first-order spring only by
    taking up that linearisation error; both compared at their own optimum,
    as the search compares its candidates); if the spring does as well it
    is reported instead, otherwise the refit is scored by the rule and its
    changes named."""
    from . import fin_baseline as fb
    terms = [(NAME, None)]
    st = fb.fit(fc, terms)
    tr = fb._trial(NAME, st, fb.unit_mse(fc, fb.heldout(fc, terms)), base_um)
    tr.round = 0
    if not (tr.gain >= MIN_GAIN and tr.p <= MAX_P):
        return tr, None
    nl = refine(fc, {k: st.coef[(NAME, k)] for k in ALL})
    terms = [(NAME, nl)]
    st = fb.fit(fc, terms)
    ref = fb._trial(NAME, st, fb.unit_mse(fc, fb.heldout(fc, terms)), base_um)
    ref.round = 0
    spring = fb.try_term(fc, [], "interface_stiffness", base_um)
    spring.round = 0
    tried = [spring]
    fb._refine(fc, fc, tried, base_um)
    spring = tried[0]
    if spring.accepted:
        over = fb._trial(NAME, st, ref.unit_mse, spring.unit_mse)
        if not (over.gain >= MIN_GAIN and over.p <= MAX_P):
            k = spring.model.coef.get(("interface_stiffness", "k_interface"), 0.0)
            ref.reason = (f"the refit is one hinge-line spring ({k:+.4g} N·m/rad on φ: K1, K2, K3 alike): "
                          f"refitting all eight parameters lowers the held-out error by only "
                          f"{100 * over.gain:.1f} % more than interface_stiffness alone (p = {over.p:.2g})")
            return ref, spring
    ref.reason = _physical(fc, st)
    if ref.reason is None and not changes(fc, st)["off"]:
        ref.reason = (f"no parameter's change is both resolved (beyond {N_SE:g} jackknife standard errors) "
                      f"and worth {100 * MIN_GAIN:g} % of the error alone: the parameters only trade off "
                      "against each other")
    return ref, spring
