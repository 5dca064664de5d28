"""The response function method (Lin & Ewins): model updating from measured FRFs.

For the analytical receptance H_A = Z_A⁻¹ and the measured one H_X = Z_X⁻¹,

    H_A − H_X = H_A ΔZ H_X,   ΔZ = Z_X − Z_A = Σ Δpᵢ (1 + iη) Kᵢ − ω² Σ Δqⱼ Mⱼ

(η: the model's hysteretic loss factor, Z = (1 + iη) K − ω² M). Taking
measured row i and excitation column j: H_A(i,j) − H_X(i,j) =
H_A(i,:) ΔZ h_x, where h_x is column j of H_X with its unmeasured entries
replaced by the analytical model's. This is linear in the increments Δp, Δq;
real and imaginary parts stacked over the chosen frequency points give an
over-determined real system, solved with regularisation (regularise.py) and
iterated: the model is updated with the increments and H_A recomputed until
the largest increment is below the tolerance.

H_A is computed in two ways with the same interface:
  * ``ModalFRF`` (the product's): modal superposition over a truncated
    eigen-solution plus a residual flexibility, both from one shifted
    factorisation per iteration; every group's coefficient at every frequency
    then comes from small projected matrices (Bᵀ Kᵢ B), so the per-frequency
    cost does not depend on the model size. With all modes (small models,
    dense eigen-solution) it is exact.
  * ``DirectFRF`` (the benchmark's baseline and the tests' reference): a
    sparse LU of the dynamic stiffness at every frequency point and iteration.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as la
import scipy.sparse.linalg as spla

from ..structure.dense_eigen import scaled_eigh
from ..structure.errors import ModelError
from .regularise import solve_regularised

DENSE_LIMIT = 1500        # models up to this size: all modes by a dense eigen-solution (exact H_A)


@dataclass
class MeasuredColumn:
    """Measured receptance [m/N] at model rows ``rows`` for excitation at model row ``ref``."""
    ref: int
    rows: np.ndarray           # (nr,) int
    H: np.ndarray              # (nr, nf) complex
    labels: list = field(default_factory=list)


@dataclass
class MeasuredSet:
    freq_hz: np.ndarray        # (nf,)
    columns: list              # [MeasuredColumn]
    sources: list = field(default_factory=list)

    @property
    def n_rows(self):
        return sum(len(c.rows) for c in self.columns)


def shifted_lu(K, M, s):
    """SuperLU factors of K + s·M (s > 0: symmetric positive definite).

    A symmetric column order with diagonal pivots keeps the factors about
    half the size of the default's (COLAMD, partial pivoting) on plate
    meshes, so each of the eigen-solution's hundred-odd solves costs a
    quarter as much; no pivoting is needed on a positive definite matrix."""
    return spla.splu((K + s * M).tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True})


def uses_dense(n, n_modes):
    return n <= DENSE_LIMIT and n_modes is None


def eigen(K, M, n_modes=None, f_cut_hz=None, shift=None, k_hint=None, lu=None):
    """Lowest modes of (K, M): all of them densely for small models, else by
    shift-invert eigsh up to ``f_cut_hz`` (or the ``n_modes`` lowest).
    ``lu``: factors of K + |shift|·M (shifted_lu) when the caller has them.
    Returns (λ, Φ, complete)."""
    n = K.shape[0]
    if uses_dense(n, n_modes):
        lam, phi = scaled_eigh(K, M)
        # rigid-body eigenvalues come out as ±ε·λ_max; their error, not the
        # model, would then limit H_A at low frequency: they are zero
        lam[np.abs(lam) < 1e-12 * np.abs(lam).max()] = 0.0
        return lam, phi, True
    sigma = -abs(shift) if shift else -1.0
    k = n_modes or k_hint or 40
    Kc, Mc = K.tocsc(), M.tocsc()
    # one factorisation for every retry with more modes (and for the caller's residual)
    lu = lu or shifted_lu(Kc, Mc, -sigma)
    OPinv = spla.LinearOperator(Kc.shape, matvec=lu.solve, dtype=float)
    while True:
        k = min(k, n - 2)
        lam, phi = spla.eigsh(Kc, k=k, M=Mc, sigma=sigma, which="LM", OPinv=OPinv)
        order = np.argsort(lam)
        lam, phi = lam[order], phi[:, order]
        lam[np.abs(lam) < 1e-10 * abs(lam[-1])] = 0.0
        if n_modes or f_cut_hz is None or k >= n - 2:
            return lam, phi, False
        f_k = natural_frequencies(lam[-1:])[0]
        if f_k >= f_cut_hz:
            keep = natural_frequencies(lam) <= f_cut_hz
            keep[:max(int(keep.sum()), 1)] = True
            return lam[keep], phi[:, keep], False
        # plate-like modal density: the count grows about linearly with f
        k = int(k * 1.25 * f_cut_hz / max(f_k, 1e-9)) + 4


def natural_frequencies(lam):
    return np.sqrt(np.clip(lam, 0, None)) / (2 * np.pi)


class ModalFRF:
    """H_A from modes + residual; coefficients from projected group matrices."""

    def __init__(self, n_modes=None, f_cut_hz=None, residual=True):
        self.n_modes, self.f_cut_hz, self.residual = n_modes, f_cut_hz, residual
        self.timings = {}

    def prepare(self, K, M, params, eta, cols, omega_max):
        t0 = time.perf_counter()
        sigma = 0.01 * omega_max ** 2
        # the eigen-solution's shift-invert and the residual flexibility share this factorisation
        lu = None if uses_dense(K.shape[0], self.n_modes) else shifted_lu(K, M, sigma)
        lam, phi, complete = eigen(K, M, self.n_modes, self.f_cut_hz, shift=sigma,
                                   k_hint=getattr(self, "_k", None), lu=lu)
        self._k = int(lam.size * 1.1) + 2
        self.lam, self.complete = lam, complete
        self.f_top_hz = natural_frequencies(lam[-1:])[0]
        cols = np.asarray(cols)
        B = phi
        self.n_res = 0
        if not complete and self.residual:
            # left-out modes: Σ φφᵀ/(λ − ω²) ≈ R1 + (ω² + σ) R2 with
            # R1 = Σ φφᵀ/(λ + σ), R2 = Σ φφᵀ/(λ + σ)², both from the one
            # factorisation of K + σM (second-order residual flexibility)
            self.sigma = sigma
            assert lu is not None      # not complete: the sparse path, which factorised K + σM
            S = np.zeros((K.shape[0], cols.size))
            S[cols, np.arange(cols.size)] = 1.0
            X1 = lu.solve(S)
            X2 = lu.solve(np.asarray(M @ X1))
            pc = phi[cols].T
            R1 = X1 - phi @ (pc / (lam + sigma)[:, None])
            R2 = X2 - phi @ (pc / ((lam + sigma) ** 2)[:, None])
            B = np.hstack([phi, R1, R2])
            self.n_res = cols.size
        self.B, self.Bc, self.eta, self.cols = B, B[cols], eta, cols
        P, F = [], []
        for p in params:
            A = p.matrix
            rows = np.unique(A.indices)           # symmetric: its columns are its rows
            Ar = A[rows]
            Br = B[rows]
            P.append(Br.T @ (Ar[:, rows] @ Br))
            F.append(Br.T @ Ar[:, cols].toarray())
        nb = B.shape[1]
        # stacked as 2-D so that each frequency costs two BLAS products
        self.P = np.ascontiguousarray(np.array(P).reshape(len(params) * nb, nb))
        self.F = np.array(F)
        self.nb = nb
        self._Fsel = {}
        self.kind_K = np.array([p.kind == "K" for p in params])
        self.timings["prepare_s"] = self.timings.get("prepare_s", 0.0) + time.perf_counter() - t0

    def _C(self, w):
        d = 1.0 / (self.lam * (1 + 1j * self.eta) - w * w)
        top = d[:, None] * self.Bc[:, :self.lam.size].T
        if self.n_res:
            I = np.eye(self.n_res)
            g = 1.0 / (1 + 1j * self.eta)
            return np.vstack([top, I * g, I * ((w * w + self.sigma) * g * g)])
        return top

    def at(self, w, meas_cols, Hx_cols):
        """For each measured column: H_A at its measured rows, and the coefficients (nr, n_par)."""
        C = self._C(w)
        Hcc = self.Bc @ C                         # H_A among the measured/excited DOF
        out = []
        for (ri, jc), hx in zip(meas_cols, Hx_cols):
            ha = Hcc[ri, jc]
            E = hx - ha
            key = (jc, ri.size, int(ri[0]) if ri.size else -1)
            Fs = self._Fsel.get(key)
            if Fs is None:
                Fs = self._Fsel[key] = np.ascontiguousarray(self.F[:, :, ri].reshape(-1, ri.size))
            # real matrices times complex vectors as real products (no complex copy of P, F)
            c = C[:, jc]
            cv = np.column_stack([c.real, c.imag])
            ev = np.column_stack([E.real, E.imag])
            pv = self.P @ cv + Fs @ ev
            v = (pv[:, 0] + 1j * pv[:, 1]).reshape(-1, self.nb)     # (n_par, nb)
            a = (C[:, ri].T @ v.T)                                  # (nr, n_par)
            out.append((ha, a))
        return out


class DirectFRF:
    """H_A by a sparse LU of Z(ω) at every frequency (the baseline)."""

    def __init__(self):
        self.timings = {}
        self.complete = True

    def prepare(self, K, M, params, eta, cols, omega_max):
        self.K, self.M = K.tocsc(), M.tocsc()
        self.params, self.eta, self.cols = params, eta, np.asarray(cols)
        self.S = np.zeros((K.shape[0], self.cols.size), dtype=complex)
        self.S[self.cols, np.arange(self.cols.size)] = 1.0
        self.f_top_hz = np.inf

    def at(self, w, meas_cols, Hx_cols):
        Z = ((1 + 1j * self.eta) * self.K - (w * w) * self.M).tocsc()
        X = spla.splu(Z).solve(self.S)             # H_A[:, cols]
        out = []
        for (ri, jc), hx in zip(meas_cols, Hx_cols):
            h = X[:, jc].copy()
            h[self.cols[ri]] = hx
            Y = np.column_stack([p.matrix @ h for p in self.params])
            out.append((X[self.cols[ri], jc], X[:, ri].T @ Y))
        return out


# ------------------------------------------------------------------ frequency points

def pick_points(freq_hz, f_analytical, f_measured, eta, n_points, widths, f_lo=None, f_hi=None):
    """Frequency points away from both the analytical and the measured resonances.

    A point is excluded within ``widths × max(η, 0.005) × fᵣ`` of any
    analytical or measured natural frequency fᵣ (η f is the half-power band
    width of a mode), so that neither peak, where the FRFs are dominated by
    damping and by the frequency mismatch itself, enters the equations. Of
    the points left, ``n_points`` are taken evenly spaced in index. Returns
    indices into ``freq_hz``.
    """
    f = np.asarray(freq_hz)
    ok = f > 0
    if f_lo is not None:
        ok &= f >= f_lo
    if f_hi is not None:
        ok &= f <= f_hi
    half = widths * max(eta, 0.005)
    for fr in np.concatenate([np.ravel(f_analytical), np.ravel(f_measured)]):
        if fr > 0:
            ok &= np.abs(f - fr) > half * fr
    idx = np.flatnonzero(ok)
    if idx.size > n_points:
        idx = idx[np.unique(np.round(np.linspace(0, idx.size - 1, n_points)).astype(int))]
    return idx


def measured_peaks(freq_hz, meas: MeasuredSet, prominence=0.3):
    """Resonances of the measured FRFs: peaks of Σ|H| with a prominence of a
    factor 10^0.3 ≈ 2 on a log scale."""
    from scipy.signal import find_peaks
    s = sum(np.abs(c.H).sum(axis=0) for c in meas.columns)
    s = np.log10(np.maximum(s, 1e-300))
    pk, _ = find_peaks(s, prominence=prominence)
    f = np.asarray(freq_hz, float)
    out = []
    for k in pk:
        # vertex of the parabola through the three log-magnitude samples: a
        # peak between two lines of the frequency axis, not on the nearer one
        y0, y1, y2 = s[k - 1], s[k], s[k + 1]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        out.append(f[k] + np.clip(d, -0.5, 0.5) * (f[k + 1] - f[k - 1]) / 2)
    return np.asarray(out)


# ------------------------------------------------------------------ the iteration

@dataclass
class UpdateResult:
    factors: np.ndarray
    uncertainty: np.ndarray
    history: list
    iterations: int
    converged: bool
    points_hz: np.ndarray
    rank: int
    n_equations: int
    timings: dict


def _check_identifiable(A, names, meas):
    norms = np.linalg.norm(A, axis=0)
    top = norms.max()
    for k in np.flatnonzero(norms <= 1e-12 * top):
        raise ModelError(names[k], f"parameter {names[k]} cannot be identified: the measured rows do not "
                                   f"respond to it (its column of the stacked system is zero); measure a DOF "
                                   f"on or near the group or drop it")
    As = A / norms
    s, Vt = la.svd(As, full_matrices=False)[1:]
    rank = int(np.sum(s > 1e-10 * s[0]))
    if rank < A.shape[1]:
        v = Vt[-1]
        involved = [names[k] for k in np.argsort(-np.abs(v)) if abs(v[k]) > 0.1][:4]
        raise ModelError("groups", f"the stacked system has rank {rank} < {A.shape[1]} parameters: "
                                   f"{' and '.join(involved)} cannot be told apart from the measured rows "
                                   f"(condition {s[0] / s[-1]:.3g}); merge them or measure more DOF")
    return rank


def update(model, meas: MeasuredSet, engine=None, points_idx=None, verbose=None, factors0=None):
    """Iterate the response function method; returns an UpdateResult."""
    o = model.options
    params = model.parameters
    names = [p.name for p in params]
    eta = model.loss_factor
    engine = engine or ModalFRF(o.get("modes"), None, o.get("residual", True))
    cols = np.unique(np.concatenate([np.concatenate([c.rows, [c.ref]]) for c in meas.columns]))
    pos = {int(r): k for k, r in enumerate(cols)}
    meas_cols = [(np.array([pos[int(r)] for r in c.rows]), pos[int(c.ref)]) for c in meas.columns]
    f = meas.freq_hz
    if points_idx is None:
        raise ValueError("points_idx")
    w_pts = 2 * np.pi * f[points_idx]
    omega_max = w_pts.max()
    # weights: relative error of each measured FRF value, so that a 1 % noise
    # weighs the same at every frequency and row
    Hx = [c.H[:, points_idx] for c in meas.columns]
    W = [1.0 / np.maximum(np.abs(h), 1e-12 * np.abs(h).max()) for h in Hx]
    x = np.ones(len(params)) if factors0 is None else np.array(factors0, float)
    history, converged, rank, level = [], False, 0, None
    timings = {"coefficients_s": 0.0, "solve_s": 0.0}
    unc = np.full(len(params), np.nan)
    for it in range(1, o["max_iterations"] + 1):
        K, M = model.matrices(x)
        engine.prepare(K, M, params, eta, cols, omega_max)
        t0 = time.perf_counter()
        rows_A, rows_b = [], []
        for k, w in enumerate(w_pts):
            res = engine.at(w, meas_cols, [h[:, k] for h in Hx])
            for c, (ha, a) in enumerate(res):
                coef = np.where(engine_kind(params), 1 + 1j * eta, -w * w)
                wt = W[c][:, k]
                rows_A.append(wt[:, None] * a * coef[None, :])
                rows_b.append(wt * (ha - Hx[c][:, k]))
        Ac = np.vstack(rows_A)
        bc = np.concatenate(rows_b)
        A = np.vstack([Ac.real, Ac.imag])
        b = np.concatenate([bc.real, bc.imag])
        timings["coefficients_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if it == 1:
            rank = _check_identifiable(A, names, meas)
        sol = solve_regularised(A, b, o["regularisation"], o["rule"], fixed=level)
        level = sol.level
        timings["solve_s"] += time.perf_counter() - t0
        dx = sol.x
        x = x + dx
        unc = sol.std
        history.append({"iteration": it, "factors": x.tolist(), "max_change": float(np.max(np.abs(dx))),
                        "residual_norm": float(np.linalg.norm(b)), "kept": sol.kept, "reg": sol.reg})
        if verbose:
            verbose(history[-1])
        if np.max(np.abs(dx)) < o["tolerance"]:
            converged = True
            break
    t = dict(timings)
    t.update(getattr(engine, "timings", {}))
    return UpdateResult(x, unc, history, len(history), converged, f[points_idx], rank, A.shape[0], t)


def engine_kind(params):
    return np.array([p.kind == "K" for p in params])
