"""Resumable implicit Newmark stepper: the fin (or any second-order system
with the Eq. 3 hinge on one coordinate) advanced block by block.

``newmark.simulate`` runs a whole record from a force function; a streaming
simulator (the simulated rig) gets its input a block at a time and must
carry the state — [u, v, a], the hinge branch (stiffness region and
slip+/slip−/stick) and the last hinge residual ρ — from one block to the
next. This module keeps exactly that state and reuses newmark's step
operator and its event handling (``operator``, ``_event_fraction``,
``_split``) and the per-branch exact solve (``events.solve_step``), so a
record cut into blocks is the same trajectory as one run through
``simulate`` (the tests compare them).

The system: M ü + C u̇ + K u + e f_h(φ, φ̇) = load F(t), φ = eᵀ u, with e a
unit vector (the hinge rotation is one coordinate). C and K are the
structure's own (no hinge terms): the stepper adds C1 e eᵀ and k_ref e eᵀ
itself, as ``simulate`` does. C may be non-symmetric (a shaker's
back-EMF coupling is gyroscopic).
"""

from __future__ import annotations

import numpy as np

from ..hinge import HingeParams
from .events import STICK, region, slopes, solve_step
from .newmark import _event_fraction, _split, operator


class HingeStepper:
    """State-carrying Newmark (β = 1/4, γ = 1/2) with located hinge events.

    ``run(F)`` advances len(F) steps; F[i] is the load at the END of step
    i (the load at the start of the first step is the last one given
    before, ``F_start`` initially). Returns the state after every step
    (rows [u, v, a]).
    """

    def __init__(self, M, C, K, e, load, hinge: HingeParams, h: float, *, k_ref: float | None = None,
                 x0=None, F_start: float = 0.0, locate_events: bool = True):
        M = np.asarray(M, float)
        e = np.asarray(e, float)
        n = M.shape[0]
        nz = np.flatnonzero(e)
        if nz.size != 1 or e[nz[0]] != 1.0:
            raise ValueError("the hinge vector e must select one coordinate (a unit vector)")
        self.n, self.h = n, float(h)
        self.ip, self.iv = int(nz[0]), n + int(nz[0])
        self.M, self.e = M, e
        self.load = np.asarray(load, float)
        self.k_ref = float(hinge.K2 if k_ref is None else k_ref)
        self._C0, self._K0 = np.asarray(C, float), np.asarray(K, float)
        self.locate_events = bool(locate_events)
        self.events = 0
        self.hinge = hinge
        self._build()
        self.F_last = float(F_start)
        self.x = np.zeros(3 * n) if x0 is None else np.array(x0, float)
        self.rho = 0.0
        self.last_friction = np.zeros(0, dtype=np.int8)
        self.last_region = np.zeros(0, dtype=np.int8)
        self.last_rho = np.zeros(0)
        self.branch = self._initial_branch()
        if x0 is None or not np.any(self.x[2 * n:]):
            self.x[2 * n:] = self._consistent_acceleration(self.x, self.F_last)

    def _build(self):
        e, h = self.e, self.h
        self.C = self._C0 + self.hinge.C1 * np.outer(e, e)
        self.K = self._K0 + self.k_ref * np.outer(e, e)
        op = operator(self.M, self.C, self.K, e, self.load, h)
        self.Phi, self.g, self.w = op.Phi, op.g, op.w
        # Newmark's a_k meets the equilibrium at step k, so it is a function of
        # [u, v]_k, F_k and ρ_k (as in simulate): the loop carries the
        # predictor p of [u, v] only, s_k = p_k + w_s ρ_k, and one matvec
        # Q @ [p_k, ρ_k, F_k, F_{k+1}] gives p_{k+1}.
        n2 = 2 * self.n
        Minv = np.linalg.inv(self.M)
        self._Aa = np.hstack([-Minv @ self.K, -Minv @ self.C])
        self._aF, self._arho = Minv @ self.load, -Minv @ e
        Pa = op.Phi[:n2, n2:]
        Phis = op.Phi[:n2, :n2] + Pa @ self._Aa
        self._ws = op.w[:n2]
        self._Q = np.ascontiguousarray(np.column_stack(
            [Phis, Phis @ self._ws + Pa @ self._arho, Pa @ self._aF, op.g[:n2]]))
        self._kk = [k - self.k_ref for k in slopes(self.hinge)[0]]
        self._ds = slopes(self.hinge)[1]

    def set_hinge(self, hinge: HingeParams):
        """A changed hinge law (drift of its stiffnesses) from the next step on.
        k_ref is kept, so only a changed C1 rebuilds the operator."""
        rebuild = hinge.C1 != self.hinge.C1
        self.hinge = hinge
        if rebuild:
            self._build()
        else:
            self._kk = [k - self.k_ref for k in slopes(hinge)[0]]
            self._ds = slopes(hinge)[1]

    def _initial_branch(self):
        """The branch of the state, and its hinge residual ρ: stuck when at
        rest and friction can hold the elastic moment."""
        from ..hinge import elastic_force
        p, x = self.hinge, self.x
        phi, dphi = float(x[self.ip]), float(x[self.iv])
        j = region(p, phi)
        fel = float(elastic_force(p, phi))
        if dphi == 0.0 and p.Fc > 0 and abs(fel) <= p.Fc:
            self.rho = 0.0            # friction holds it: the hinge passes no moment yet
            return j, STICK
        # moving, or about to move against the elastic moment
        s = (1 if dphi > 0 else -1) if dphi != 0.0 else (-1 if fel > 0 else 1)
        self.rho = fel - self.k_ref * phi + p.Fc * s
        return j, s

    def _consistent_acceleration(self, x, F):
        n = self.n
        u, v = x[:n], x[n:2 * n]
        rhs = self.load * F - self.C @ v - self.K @ u - self.e * self.rho
        return np.linalg.solve(self.M, rhs)

    def restart(self, x, F: float | None = None, branch=None, rho: float | None = None):
        """Continue from state x (e.g. after the input system changed), in
        ``branch`` with residual ``rho`` if given (else the current ones):
        the acceleration is made consistent with the load F and ρ."""
        self.x = np.array(x, float)
        if F is not None:
            self.F_last = float(F)
        if branch is not None:
            self.branch = (int(branch[0]), int(branch[1]))
        if rho is not None:
            self.rho = float(rho)
        self.x[2 * self.n:] = self._consistent_acceleration(self.x, self.F_last)

    def set_load(self, F: float):
        """The load at the current instant changed (a new drive setting): the
        acceleration follows it, the state does not."""
        if float(F) != self.F_last:
            self.restart(self.x, F=F)

    @property
    def stuck(self) -> bool:
        return self.branch[1] == STICK

    def _full(self, sk, Fk, rk):
        """[u, v, a] from [u, v], the load and ρ at a step."""
        return np.concatenate([sk, self._Aa @ sk + self._aF * Fk + self._arho * rk])

    def _split_row(self, x):
        """(p, ρ) of a full state x: ρ from its equilibrium (exact when x meets
        it, as a split step's end does), p = s − w_s ρ."""
        n2 = 2 * self.n
        r = x[n2:] - self._Aa @ x[:n2] - self._aF * self.F_last
        rho = float(self._arho @ r) / float(self._arho @ self._arho)
        return x[:n2] - self._ws * rho, rho

    def run(self, F) -> np.ndarray:
        F = np.asarray(F, float)
        ns, n2 = F.size, 2 * self.n
        if ns == 0:
            return np.empty((0, 3 * self.n))
        Q, w, ws = self._Q, self.w, self._ws
        ip, iv = self.ip, self.iv
        wp, wv = float(w[ip]), float(w[iv])
        p_ = self.hinge
        P0, Fc, s1, s2 = p_.P, p_.Fc, p_.s1, p_.s2
        kk, ds = self._kk, self._ds
        branch, F0 = self.branch, self.F_last
        locate = self.locate_events
        # Row k: [p_k, ρ_k, F_k, F_{k+1}] with [u, v]_k = p_k + w_s ρ_k; the
        # states are assembled from the rows after the loop.
        R = np.empty((ns + 1, n2 + 3))
        R[0, :n2], R[0, n2] = self._split_row(self.x)
        R[0, n2 + 1] = F0
        R[1:, n2 + 1] = F
        R[:ns, n2 + 2] = F
        R[ns, n2 + 2] = F[-1]
        xk_phi, xk_dphi = float(self.x[ip]), float(self.x[iv])
        fric = np.empty(ns, dtype=np.int8)
        regs = np.empty(ns, dtype=np.int8)
        for k in range(ns):
            row = R[k + 1]
            np.dot(Q, R[k], out=row[:n2])
            pp, pv = float(row[ip]), float(row[iv])
            j, s = branch
            kj = kk[j]
            # fast path: the previous branch, in closed form, checked (as in simulate)
            if s == STICK:
                rho = -pv / wv
                ph = pp + wp * rho
                ok = abs(rho - (P0 + kj * ph + ds[j])) <= Fc * (1 + 1e-12)
            else:
                rho = (P0 + Fc * s + kj * pp + ds[j]) / (1.0 - kj * wp)
                ph = pp + wp * rho
                ok = Fc <= 0 or s * (pv + wv * rho) >= 0
            ok = ok and (ph < s1 if j == 0 else (ph > s2 if j == 2 else s1 <= ph <= s2))
            if not ok:
                rho, j, s = solve_step(p_, self.k_ref, pp, pv, wp, wv, hint=branch)
            th = -1.0
            if (j, s) != branch and locate:
                th = _event_fraction(p_, branch, (j, s), xk_phi, pp + wp * rho, xk_dphi, pv + wv * rho)
            F1 = float(F[k])
            if 1e-9 < th < 1 - 1e-9:
                self.events += 1
                dF = F1 - F0
                prev = R[k]
                xk = self._full(prev[:n2] + ws * prev[n2], F0, float(prev[n2]))
                # the load is linear across the step (first-order hold of the samples)
                x1, (j, s) = _split(p_, self.k_ref, self.M, self.C, self.K, self.e, self.load, self.h, th,
                                    xk, 0.0, lambda t, F0=F0, dF=dF: F0 + dF * (t / self.h),
                                    branch, ip, iv)
                self.F_last = F1
                row[:n2], rho = self._split_row(x1)
                row[n2] = rho
                xk_phi, xk_dphi = float(x1[ip]), float(x1[iv])
            else:
                row[n2] = rho
                xk_phi, xk_dphi = ph, pv + wv * rho
            self.rho = rho
            branch = (j, s)
            fric[k] = s
            regs[k] = j
            F0 = F1
        #: friction state (slip +1 / −1, stick 0) at the end of every step of the last run
        self.last_friction = fric
        #: stiffness region (0, 1, 2) at the end of every step of the last run
        self.last_region = regs
        #: hinge residual ρ at the end of every step of the last run
        self.last_rho = R[1:, n2].copy()
        S = R[1:, :n2] + np.outer(R[1:, n2], ws)
        X = np.empty((ns, 3 * self.n))
        X[:, :n2] = S
        X[:, n2:] = S @ self._Aa.T + np.outer(F, self._aF) + np.outer(R[1:, n2], self._arho)
        self.x, self.branch, self.F_last = X[-1].copy(), branch, F0
        return X
