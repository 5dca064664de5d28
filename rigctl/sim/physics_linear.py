"""The rig between events: a linear time-invariant system per regime, solved
exactly on the sample grid.

State (SI): coil current i, armature displacement and velocity xa, va, fin
rotation and rate theta, omega, and optionally the wing mode xw, vw.
Between events (a stiffness break point crossed, the fin's rate changing
sign, the fin sticking or breaking loose, the amplifier entering or leaving
its current limit) every equation is linear, with Eq. 3's region stiffness,
a constant friction moment and frozen states (a stuck fin's theta and
omega, a limited or open coil's current). Each such regime is diagonalised
once; with the inputs (amplifier voltage, extra moment) taken piecewise
linear between samples (first-order hold) the exact discrete recursion is a
first-order IIR filter per mode, which ``scipy.signal.lfilter`` runs over a
whole window in C. That is what makes 51.2 kS/s affordable in Python: the
per-sample cost is a few multiply-adds, the Python cost is per window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from identify.hinge import HingeParams

from .config import RigConfig

# State indices.
I, XA, VA, TH, OM, XW, VW = range(7)
# Input indices: amplifier output voltage [V], extra hinge moment [N*m].
U_V, U_M = 0, 1

# Electrical modes.
ELEC_FREE, ELEC_CLAMP_POS, ELEC_CLAMP_NEG, ELEC_OFF = "free", "clamp+", "clamp-", "off"


def region_of(p: HingeParams, theta: float) -> int:
    """0: theta < s1 (K1), 1: inside the free play (K2), 2: theta > s2 (K3)."""
    if theta < p.s1:
        return 0
    if theta > p.s2:
        return 2
    return 1


def region_law(p: HingeParams, r: int) -> tuple[float, float]:
    """(stiffness, offset) with elastic moment = stiffness*theta + offset in region r."""
    if r == 0:
        return p.K1, p.P - p.K1 * p.s1
    if r == 1:
        return p.K2, p.P - p.K2 * p.s1
    return p.K3, p.P + p.K2 * (p.s2 - p.s1) - p.K3 * p.s2


def _e1e2(x: np.ndarray):
    """E1 = (e^x - 1)/x and E2 = (e^x - 1 - x)/x^2, accurate for small |x|.

    expm1 keeps E1 exact to rounding; E2's cancellation costs ~2e-16/|x|
    relative, so below |x| = 1e-3 a 4-term series (error ~|x|^4/720) is used.
    """
    x = np.asarray(x, dtype=complex)
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    em1 = np.expm1(xs)
    e1 = np.where(small, 1.0 + x * (0.5 + x * (1.0 / 6.0 + x / 24.0)), em1 / xs)
    e2 = np.where(small, 0.5 + x * (1.0 / 6.0 + x * (1.0 / 24.0 + x / 120.0)), (em1 - xs) / (xs * xs))
    return e1, e2


try:
    # lfilter's C core without the array-API wrapper (~20 us per call saved,
    # one call per mode per window); same signature for many SciPy releases.
    from scipy.signal._sigtools import _linear_filter as _lfilter_core
except ImportError:  # pragma: no cover - other SciPy layouts
    _lfilter_core = None

_ONE_R = np.array([1.0])
_ONE_C = np.array([1.0 + 0j])


def _iir1(den: np.ndarray, w: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """y[k] = w[k] - den[1]*y[k-1] with y[-1] folded into zi; dtypes must agree."""
    one = _ONE_C if den.dtype.kind == "c" else _ONE_R
    if _lfilter_core is not None:
        return _lfilter_core(one, den, w, -1, zi)[0]
    return lfilter(one, den, w, zi=zi)[0]


#: Windows up to this many samples run all kept modes as one complex batch
#: (fewer NumPy calls); longer ones filter real modes in real arithmetic
#: (2.5x cheaper per sample).
SHORT_WINDOW = 1024


class Structure:
    """One dynamics matrix (a stiffness region or stuck, coil free or frozen),
    its modal decomposition and its exact one-sample discretisation.

    Of each conjugate pair only one mode is filtered and its contribution
    doubled. Matrices are kept in full-state form (zero columns/rows for the
    frozen states) so no fancy indexing is needed per window.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, free: np.ndarray, h: float):
        n = A.shape[0]
        self.A = A                       # full n x n, frozen rows zero
        self.B = B                       # full n x 2
        self.free = free
        self.frozen = np.setdiff1d(np.arange(n), free)
        self.h = h
        AF = A[np.ix_(free, free)]
        self.A_FZ = A[np.ix_(free, self.frozen)]
        lam, V = np.linalg.eig(AF)
        if np.linalg.cond(V) > 1e10:
            raise ValueError("rig regime matrix is (nearly) defective; change the shaker or hinge parameters")
        m = lam.size
        Vinv = np.linalg.inv(V)
        self.lam = lam
        self.VF = np.zeros((n, m), dtype=complex)
        self.VF[free] = V
        self.VinvF = np.zeros((m, n), dtype=complex)
        self.VinvF[:, free] = Vinv
        self.Vinv = Vinv
        self.beta = Vinv @ B[free]                  # modal input matrix (m x 2)
        self.frozen_mask = np.zeros(n)
        self.frozen_mask[self.frozen] = 1.0
        e1, e2 = _e1e2(lam * h)
        mu = np.exp(lam * h)
        phi1 = h * e1                               # int_0^h e^{lam s} ds
        psi_h = h * e2                              # (1/h) int_0^h e^{lam (h-s)} s ds
        a0 = phi1 - psi_h                           # weight of u[k]
        a1 = psi_h                                  # weight of u[k+1]
        self.phi1 = phi1
        k = np.flatnonzero(lam.imag >= 0)
        wgt = np.where(lam.imag[k] > 0, 2.0, 1.0)
        self.k = k
        # All kept modes as one complex batch (short windows).
        self.k_A0 = a0[k, None] * self.beta[k]
        self.k_A1 = a1[k, None] * self.beta[k]
        self.k_phi1, self.k_mu = phi1[k], mu[k]
        self.k_VinvF = self.VinvF[k]
        self.k_VF = self.VF[:, k] * wgt
        self.k_den = [np.array([1.0, -x], dtype=complex) for x in mu[k]]
        self.k_A0v, self.k_A1v = self.k_A0[:, :1].copy(), self.k_A1[:, :1].copy()
        # Split into real and complex groups (long windows).
        kr = np.flatnonzero(lam.imag == 0)
        kc = np.flatnonzero(lam.imag > 0)
        self.kr, self.kc = kr, kc
        self.r_A0 = np.ascontiguousarray((a0[kr, None] * self.beta[kr]).real)
        self.r_A1 = np.ascontiguousarray((a1[kr, None] * self.beta[kr]).real)
        self.r_phi1, self.r_mu = phi1[kr].real, mu[kr].real
        self.r_VinvF = np.ascontiguousarray(self.VinvF[kr].real)
        self.r_VF = np.ascontiguousarray(self.VF[:, kr].real)
        self.r_den = [np.array([1.0, -x]) for x in self.r_mu]
        self.r_A0v, self.r_A1v = self.r_A0[:, :1].copy(), self.r_A1[:, :1].copy()
        self.c_A0 = a0[kc, None] * self.beta[kc]
        self.c_A1 = a1[kc, None] * self.beta[kc]
        self.c_phi1, self.c_mu = phi1[kc], mu[kc]
        self.c_VinvF = self.VinvF[kc]
        self.c_VF = 2.0 * self.VF[:, kc]
        self.c_den = [np.array([1.0, -x], dtype=complex) for x in self.c_mu]
        self.c_A0v, self.c_A1v = self.c_A0[:, :1].copy(), self.c_A1[:, :1].copy()
        self.inv_lam = 1.0 / lam
        self.inv_lam2 = self.inv_lam ** 2

    def modal_constant(self, c: np.ndarray, x_frozen: np.ndarray) -> np.ndarray:
        """Modal constant input: the regime constant plus the frozen states' pull."""
        cf = c[self.free]
        if self.frozen.size:
            cf = cf + self.A_FZ @ x_frozen
        return self.Vinv @ cf

    # -- exact propagation -------------------------------------------------

    def propagate(self, x0: np.ndarray, gamma: np.ndarray, U: np.ndarray, extra_input: bool = True,
                  gamma_terms=None) -> np.ndarray:
        """States at samples 1..W, state-major (n x W), from x0 at sample 0 with
        inputs U (2 x W+1) piecewise linear between samples; ``gamma`` is the
        regime's modal constant (``gamma_terms`` its precomputed per-sample
        contributions, see ``constant_terms``); ``extra_input`` False skips the
        (zero) moment row."""
        W = U.shape[1] - 1
        if gamma_terms is None:
            gamma_terms = self.constant_terms(gamma)
        if W <= SHORT_WINDOW:
            X = self._batch(x0, U, extra_input, self.k_A0, self.k_A1, self.k_A0v, self.k_A1v, gamma_terms[0],
                            self.k_mu, self.k_VinvF, self.k_den, self.k_VF, True)
        else:
            X = None
            if self.kr.size:
                X = self._batch(x0, U, extra_input, self.r_A0, self.r_A1, self.r_A0v, self.r_A1v, gamma_terms[1],
                                self.r_mu, self.r_VinvF, self.r_den, self.r_VF, False)
            if self.kc.size:
                Xc = self._batch(x0, U, extra_input, self.c_A0, self.c_A1, self.c_A0v, self.c_A1v, gamma_terms[2],
                                 self.c_mu, self.c_VinvF, self.c_den, self.c_VF, True)
                X = Xc if X is None else X + Xc
        if self.frozen.size:
            X += (self.frozen_mask * x0)[:, None]
        return X

    def m_response(self, W: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact response of theta and omega at samples 1..W to the extra
        moment at samples 1..W (W x W, lower triangular Toeplitz): the
        regime is linear, so theta = theta(m = 0) + R_theta @ m."""
        cached = getattr(self, "_mresp", None)
        if cached is None or cached[0].shape[0] < W:
            U = np.zeros((2, W + 1))
            U[1, 1] = 1.0                      # unit hat at sample 1
            zero = np.zeros(self.lam.size, dtype=complex)
            Xh = self.propagate(np.zeros(self.A.shape[0]), zero, U, True, self.constant_terms(zero))
            from scipy.linalg import toeplitz
            col = np.zeros(W)
            cached = (toeplitz(Xh[TH], col), toeplitz(Xh[OM], col))
            self._mresp = cached
        R_th, R_om = cached
        return R_th[:W, :W], R_om[:W, :W]

    def constant_terms(self, gamma: np.ndarray):
        """phi1 * gamma per mode group, as columns (fixed per regime instance)."""
        return ((self.k_phi1 * gamma[self.k])[:, None], (self.r_phi1 * gamma[self.kr].real)[:, None],
                (self.c_phi1 * gamma[self.kc])[:, None])

    @staticmethod
    def _batch(x0, U, extra_input, A0, A1, A0v, A1v, cst, mu, VinvF, den, VF, cplx):
        if extra_input:
            Uw = U.astype(complex) if cplx else U
            w = A0 @ Uw[:, :-1]
            w += A1 @ Uw[:, 1:]
        else:
            uv = U[0]
            w = A0v * uv[:-1]
            w += A1v * uv[1:]
        w += cst
        zi = (mu * (VinvF @ x0))[:, None]
        Z = np.empty_like(w)
        one = _ONE_C if cplx else _ONE_R
        core = _lfilter_core
        if core is not None:
            for row, d in enumerate(den):
                Z[row] = core(one, d, w[row], -1, zi[row])[0]
        else:  # pragma: no cover
            for row, d in enumerate(den):
                Z[row] = lfilter(one, d, w[row], zi=zi[row])[0]
        return (VF @ Z).real if cplx else VF @ Z

    def step(self, x0: np.ndarray, gamma: np.ndarray, u0: np.ndarray, du_rate: np.ndarray, tau: float) -> np.ndarray:
        """Exact state after tau [s] from x0 with input u0 + du_rate * t.

        Uses the closed forms (e^{lt}-1)/lam and (e^{lt}-1-lt)/lam^2 with
        expm1; the latter's cancellation at small lt only touches a term of
        size tau^2 (absolute error ~1e-16 * tau / |lam|).
        """
        if tau <= 0.0:
            return x0.copy()
        lt = self.lam * tau
        em1 = np.expm1(lt)
        z = (em1 + 1.0) * (self.VinvF @ x0)
        z += (em1 * self.inv_lam) * (self.beta @ u0 + gamma)
        z += ((em1 - lt) * self.inv_lam2) * (self.beta @ du_rate)
        x = (self.VF @ z).real
        if self.frozen.size:
            x += self.frozen_mask * x0
        return x

    def derivative(self, x: np.ndarray, c: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ u + c


@dataclass
class Regime:
    """One regime instance: structure, constant vector and its constraints.

    While the regime holds, every constraint g = Gx @ x + Gu @ u + g0 stays
    >= 0; the first sample where one goes negative marks an event of the
    matching ``kinds`` entry.
    """

    region: int           # stiffness region (meaningful while slipping)
    fin: int              # +1 / -1 slipping in that direction, 0 stuck
    elec: str             # ELEC_* mode
    structure: Structure
    c: np.ndarray
    Gx: np.ndarray
    Gu: np.ndarray
    g0: np.ndarray
    kinds: tuple
    theta_stuck: float = 0.0
    #: Modal constant input (regime constant plus frozen states), see Structure.
    gamma: np.ndarray | None = None
    _terms: tuple | None = None
    _stacked: tuple | None = None

    @property
    def modal_input(self) -> np.ndarray:
        """``gamma``, which every regime made by the rig has."""
        if self.gamma is None:
            raise RuntimeError("regime built without its modal constant input")
        return self.gamma

    def propagate(self, x0: np.ndarray, U: np.ndarray, extra_input: bool = True) -> np.ndarray:
        if self._terms is None:
            self._terms = self.structure.constant_terms(self.modal_input)
        return self.structure.propagate(x0, self.modal_input, U, extra_input, self._terms)

    def step(self, x0, u0, du_rate, tau: float) -> np.ndarray:
        return self.structure.step(x0, self.modal_input, u0, du_rate, tau)

    def constraints(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Constraint values (n_c x W) for state-major X (n x W) and inputs U (2 x W)."""
        G = self.Gx @ X
        G += self.Gu @ U
        G += self.g0[:, None]
        return G

    def g(self, x, u):
        return self.Gx @ x + self.Gu @ u + self.g0

    def stacked(self):
        """[Gx; A], [Gu; B], [g0; c]: constraints and state derivative in one
        product (the event location needs both at both ends of an interval)."""
        st = self._stacked
        if st is None:
            S = self.structure
            st = self._stacked = (np.vstack([self.Gx, S.A]), np.vstack([self.Gu, S.B]),
                                  np.concatenate([self.g0, self.c])[:, None])
        return st

    def gdot(self, x, u, du_rate):
        xd = self.structure.derivative(x, self.c, u)
        return self.Gx @ xd + self.Gu @ du_rate


class LinearRig:
    """Builds and caches the regimes of one rig configuration."""

    def __init__(self, cfg: RigConfig, stiffness_scale: float = 1.0):
        self.cfg = cfg
        self.h = 1.0 / cfg.sample_rate_hz
        self.L = cfg.arm_length_m
        p = cfg.hinge
        self.hinge = p.replace(K1=p.K1 * stiffness_scale, K2=p.K2 * stiffness_scale, K3=p.K3 * stiffness_scale)
        self.stiffness_scale = stiffness_scale
        self.wing = cfg.extra.wing_mode.enabled
        self.n = 7 if self.wing else 5
        sh = cfg.shaker
        self.R = sh.coil_resistance_ohm
        self.Lc = sh.coil_inductance_h
        self.Bl = sh.force_factor_n_per_a
        self.ma = sh.armature_mass_kg
        self.ksu = sh.suspension_stiffness_n_per_m
        self.csu = sh.suspension_damping_n_s_per_m
        self.kst = sh.stinger_stiffness_n_per_m
        self.cst = sh.stinger_damping_n_s_per_m
        if min(self.R, self.Lc, self.Bl, self.ma, self.kst) <= 0:
            raise ValueError("shaker resistance, inductance, force factor, armature mass and "
                             "stinger stiffness must be > 0")
        if self.wing:
            wm = cfg.extra.wing_mode
            self.mw = wm.modal_mass_kg
            wn = 2 * np.pi * wm.frequency_hz
            self.kw = self.mw * wn * wn
            self.cw = 2 * wm.damping_ratio * self.mw * wn
        else:
            self.mw = self.kw = self.cw = 0.0
        self.I_lim = cfg.amplifier.current_limit_a
        self._structures: dict = {}
        self._regimes: dict = {}

    # -- forces ------------------------------------------------------------

    def stinger_force(self, X: np.ndarray) -> np.ndarray:
        """Stinger force on the fin tip [N] (what the force sensor measures);
        X is a state vector or state-major array."""
        L = self.L
        return self.kst * (X[XA] - L * X[TH]) + self.cst * (X[VA] - L * X[OM])

    def wing_force(self, X: np.ndarray):
        """Force [N] the fin tip applies to the wing mode (its reaction acts on the fin)."""
        if not self.wing:
            return 0.0
        L = self.L
        return self.kw * (L * X[TH] - X[XW]) + self.cw * (L * X[OM] - X[VW])

    def elastic(self, theta: float) -> float:
        """P + F_nonlinear(theta) (Eq. 3) at one angle, current (drifted) stiffness."""
        p = self.hinge
        if theta < p.s1:
            return p.P + p.K1 * (theta - p.s1)
        if theta > p.s2:
            return p.P + p.K2 * (p.s2 - p.s1) + p.K3 * (theta - p.s2)
        return p.P + p.K2 * (theta - p.s1)

    # -- matrices ----------------------------------------------------------

    def structure(self, region: int | None, coil_frozen: bool) -> Structure:
        """region None = fin stuck."""
        key = (region, coil_frozen)
        s = self._structures.get(key)
        if s is None:
            s = self._build(region, coil_frozen)
            self._structures[key] = s
        return s

    def _build(self, region, coil_frozen) -> Structure:
        n, L, J = self.n, self.L, self.hinge.J
        A = np.zeros((n, n))
        B = np.zeros((n, 2))
        if not coil_frozen:
            A[I, I] = -self.R / self.Lc
            A[I, VA] = -self.Bl / self.Lc
            B[I, U_V] = 1.0 / self.Lc
        A[XA, VA] = 1.0
        A[VA, I] = self.Bl / self.ma
        A[VA, XA] = -(self.ksu + self.kst) / self.ma
        A[VA, VA] = -(self.csu + self.cst) / self.ma
        A[VA, TH] = self.kst * L / self.ma
        A[VA, OM] = self.cst * L / self.ma
        if region is not None:
            K, _ = region_law(self.hinge, region)
            A[TH, OM] = 1.0
            A[OM, XA] = L * self.kst / J
            A[OM, VA] = L * self.cst / J
            A[OM, TH] = -(L * L * (self.kst + self.kw) + K) / J
            A[OM, OM] = -(L * L * (self.cst + self.cw) + self.hinge.C1) / J
            B[OM, U_M] = -1.0 / J
            if self.wing:
                A[OM, XW] = L * self.kw / J
                A[OM, VW] = L * self.cw / J
        if self.wing:
            A[XW, VW] = 1.0
            A[VW, TH] = self.kw * L / self.mw
            A[VW, OM] = self.cw * L / self.mw
            A[VW, XW] = -self.kw / self.mw
            A[VW, VW] = -self.cw / self.mw
        frozen = []
        if coil_frozen:
            frozen.append(I)
        if region is None:
            frozen += [TH, OM]
        free = np.setdiff1d(np.arange(n), frozen)
        return Structure(A, B, free, self.h)

    # -- regimes -----------------------------------------------------------

    def regime(self, region: int, fin: int, elec: str, theta_stuck: float = 0.0) -> Regime:
        """The regime instance (cached: slipping ones by key, stuck ones from a
        per-mode template shifted to theta_stuck)."""
        if fin != 0:
            key = (region, fin, elec)
            r = self._regimes.get(key)
            if r is None:
                r = self._regimes[key] = self._make_regime(region, fin, elec, 0.0)
            return r
        tpl = self._regimes.get(("stuck", elec))
        if tpl is None:
            base = self._make_regime(region, 0, elec, 0.0)
            unit = self._make_regime(region, 0, elec, 1.0)
            tpl = self._regimes[("stuck", elec)] = (base, unit.modal_input - base.modal_input)
        base, dgamma = tpl
        E = self.elastic(float(theta_stuck))
        g0 = base.g0.copy()
        g0[0] += E            # break+: Fc - N >= 0 with N = a.x - E(theta_s) - m
        g0[1] -= E            # break-: Fc + N >= 0
        return Regime(region, 0, elec, base.structure, base.c, base.Gx, base.Gu, g0, base.kinds,
                      float(theta_stuck), base.gamma + theta_stuck * dgamma)

    def _make_regime(self, region: int, fin: int, elec: str, theta_stuck: float) -> Regime:
        n, L, J, p = self.n, self.L, self.hinge.J, self.hinge
        S = self.structure(None if fin == 0 else region, elec != ELEC_FREE)
        c = np.zeros(n)
        rows_x, rows_u, rows_0, kinds = [], [], [], []

        def add(gx, gu, g0, kind):
            rows_x.append(gx)
            rows_u.append(gu)
            rows_0.append(g0)
            kinds.append(kind)

        if fin != 0:
            _, e = region_law(p, region)
            c[OM] = -(e + p.Fc * fin) / J
            gx = np.zeros(n)
            gx[OM] = fin
            add(gx, np.zeros(2), 0.0, "reversal")
            if fin > 0 and region < 2:
                gx = np.zeros(n)
                gx[TH] = -1.0
                add(gx, np.zeros(2), p.s1 if region == 0 else p.s2, "region_up")
            if fin < 0 and region > 0:
                gx = np.zeros(n)
                gx[TH] = 1.0
                add(gx, np.zeros(2), -(p.s1 if region == 1 else p.s2), "region_down")
        else:
            # Net moment on a stuck fin apart from friction: N = L*F_stinger
            # - E(theta_s) - L*F_wing - m_extra; it stays stuck while |N| <= Fc.
            a = np.zeros(n)
            a[XA] = L * self.kst
            a[VA] = L * self.cst
            a[TH] = -L * L * (self.kst + self.kw)
            if self.wing:
                a[XW] = L * self.kw
                a[VW] = L * self.cw
            au = np.array([0.0, -1.0])
            # E(theta_s) is added by ``regime`` (these rows must stay first).
            add(-a, -au, p.Fc, "break+")     # Fc - N >= 0
            add(a, au, p.Fc, "break-")       # Fc + N >= 0
        if elec == ELEC_FREE:
            gx = np.zeros(n)
            gx[I] = -1.0
            add(gx, np.zeros(2), self.I_lim, "clamp+")
            gx = np.zeros(n)
            gx[I] = 1.0
            add(gx, np.zeros(2), self.I_lim, "clamp-")
        elif elec in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
            s = 1.0 if elec == ELEC_CLAMP_POS else -1.0
            # Still limiting while the command would push the current further:
            # s*(V - R*s*I_lim - Bl*va) >= 0.
            gx = np.zeros(n)
            gx[VA] = -s * self.Bl
            add(gx, np.array([s, 0.0]), -self.R * self.I_lim, "release")
        x_frozen = np.zeros(n)
        if elec == ELEC_CLAMP_POS:
            x_frozen[I] = self.I_lim
        elif elec == ELEC_CLAMP_NEG:
            x_frozen[I] = -self.I_lim
        x_frozen[TH] = theta_stuck
        gamma = S.modal_constant(c, x_frozen[S.frozen])
        return Regime(region, fin, elec, S, c, np.array(rows_x).reshape(-1, n),
                      np.array(rows_u).reshape(-1, 2), np.array(rows_0, dtype=float), tuple(kinds),
                      theta_stuck, gamma)

    def net_moment(self, x: np.ndarray, m_extra: float) -> float:
        """Moment on the fin apart from friction and viscous damping [N*m]."""
        L = self.L
        th, om = float(x[TH]), float(x[OM])
        m = L * (self.kst * (float(x[XA]) - L * th) + self.cst * (float(x[VA]) - L * om))
        if self.wing:
            m -= L * (self.kw * (L * th - float(x[XW])) + self.cw * (L * om - float(x[VW])))
        return m - self.elastic(th) - m_extra
