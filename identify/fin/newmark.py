"""Implicit Newmark (average acceleration, β = 1/4, γ = 1/2) for the reduced
fin with the Eq. 3 hinge on its one coordinate φ.

The linear part (M, C + C1 e eᵀ, K_s + k_ref e eᵀ) gives a fixed step
operator, precomputed once: x_{n+1} = Φ x_n + g F_{n+1} + w ρ_{n+1} with
x = [u, v, a] and ρ the rest of the hinge moment (events.solve_step, exact
per branch). When a step changes branch — φ crosses s1 or s2, or φ̇
changes sign or sticks — the event time is located inside the step by
linear interpolation, the step is split there (the part before keeps the
old branch) and the rest is taken with the new one; only these split steps
build a new operator. Average acceleration conserves the energy of an
undamped linear system exactly, which the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hinge import HingeParams
from .events import STICK, region, slopes, solve_step

BETA, GAMMA = 0.25, 0.5


@dataclass
class Operator:
    Phi: np.ndarray
    g: np.ndarray
    w: np.ndarray


def operator(M, C, K, e, load, h) -> Operator:
    n = M.shape[0]
    S = M + GAMMA * h * C + BETA * h * h * K
    Si = np.linalg.inv(S)
    Au = -Si @ K
    Av = -Si @ (C + h * K)
    Aa = -Si @ (h * (1 - GAMMA) * C + h * h * (0.5 - BETA) * K)
    I, Z = np.eye(n), np.zeros((n, n))
    A = np.hstack([Au, Av, Aa])
    U = np.hstack([I, h * I, h * h * (0.5 - BETA) * I]) + BETA * h * h * A
    V = np.hstack([Z, I, h * (1 - GAMMA) * I]) + GAMMA * h * A
    Phi = np.vstack([U, V, A])
    sb, z = Si @ load, -Si @ e
    g = np.concatenate([BETA * h * h * sb, GAMMA * h * sb, sb])
    w = np.concatenate([BETA * h * h * z, GAMMA * h * z, z])
    return Operator(Phi, g, w)


@dataclass
class Result:
    t: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    y: np.ndarray              # outputs rows R @ u at every step
    ydd: np.ndarray            # R @ a
    events: int
    x: np.ndarray              # final state [u, v, a]


def simulate(model, hinge: HingeParams, force, h: float, n_steps: int, load=None, outputs=None,
             x0=None, k_ref: float | None = None, locate_events: bool = True) -> Result:
    """``force(t)``: the load's time history (vectorised), N or N·m; ``load``:
    its vector in reduced coordinates (default: a tip force, model.b_tip);
    ``outputs``: rows R (k × n) recorded as R u and R a (default: tip w)."""
    M, e = model.M, model.e
    n = M.shape[0]
    k_ref = hinge.K2 if k_ref is None else k_ref
    C = model.C + hinge.C1 * np.outer(e, e)
    K = model.Ks + k_ref * np.outer(e, e)
    load = model.b_tip if load is None else np.asarray(load, float)
    R = np.atleast_2d(model.b_tip if outputs is None else outputs)
    op = operator(M, C, K, e, load, h)
    ip, iv = n - 1, 2 * n - 1                    # φ and φ̇ in x (e is the last coordinate)
    assert e[-1] == 1.0 and np.count_nonzero(e) == 1
    t = h * np.arange(n_steps + 1)
    F = np.asarray(force(t), float) * np.ones(n_steps + 1)
    x = np.zeros(3 * n) if x0 is None else np.array(x0, float)
    if x0 is None:
        # consistent initial acceleration: M a0 = load F0 − C v − K u − e ρ0
        rho0 = hinge.P + _elastic_rest(hinge, 0.0, k_ref)
        x[2 * n:] = np.linalg.solve(M, load * F[0] - e * rho0)
    nr = R.shape[0]
    N3 = 3 * n
    # every recorded quantity in one matvec per step: R u, R a, φ, φ̇
    Rb = np.zeros((2 * nr + 2, N3))
    Rb[:nr, :n], Rb[nr:2 * nr, 2 * n:] = R, R
    Rb[2 * nr, ip] = Rb[2 * nr + 1, iv] = 1.0
    out = np.empty((n_steps + 1, 2 * nr + 2))
    out[0] = Rb @ x
    branch = (region(hinge, x[ip]), 1 if x[iv] >= 0 else -1)
    Phi, g, w = op.Phi, op.g, op.w
    N2 = 2 * n
    # Newmark's a_k satisfies the equilibrium at step k, so it is a function of
    # (u_k, v_k, F_k, ρ_k): a_k = Au u + Av v + aF F_k + aρ ρ_k. The loop carries
    # the predictor of [u, v] only, p_k = Φs s_k + φF F_k + φρ ρ_k + gs F_{k+1},
    # s_{k+1} = p_k + ws ρ_{k+1}; one matvec on q = [p_k, ρ_{k+1}, F_{k+1}, F_{k+2}]
    # gives p_{k+1} and every recorded output at k+1.
    Minv = np.linalg.inv(M)
    Aa = np.hstack([-Minv @ K, -Minv @ C])                 # a from [u, v]
    aF, arho = Minv @ load, -Minv @ e
    Phis = Phi[:N2, :N2] + Phi[:N2, N2:] @ Aa
    phF, phR = Phi[:N2, N2:] @ aF, Phi[:N2, N2:] @ arho
    gs, ws = g[:N2], w[:N2]
    RbU, RbA = Rb[:, :N2], Rb[:, N2:]                      # outputs of [u, v] and of a
    Ro = RbU + RbA @ Aa                                    # outputs from s_{k+1} ...
    no = Rb.shape[0]
    nq = N2 + 3
    Q = np.zeros((nq + no, nq))
    Q[:N2, :N2], Q[:N2, N2], Q[:N2, N2 + 1], Q[:N2, N2 + 2] = Phis, Phis @ ws + phR, phF, gs
    Q[nq:, :N2], Q[nq:, N2], Q[nq:, N2 + 1] = Ro, Ro @ ws + RbA @ arho, RbA @ aF
    Fx = np.append(F, 0.0)                                 # F_{k+2} past the end is never used
    cur = np.zeros(nq + no)
    nxt = np.zeros_like(cur)
    cur[:N2] = Phi[:N2] @ x + gs * Fx[1]
    wp, wv = float(w[ip]), float(w[iv])
    ks, ds = slopes(hinge)
    P0, Fc, s1, s2 = hinge.P, hinge.Fc, hinge.s1, hinge.s2
    kk = [ks[j] - k_ref for j in range(3)]
    n_events = 0
    x_known: np.ndarray | None = x  # the full state x_k when known directly (start, after a split), else None:
    rho_prev = 0.0         # then s_k = nxt[:N2] + ws ρ_k, nxt still holding p_{k-1} until the next dot

    def full(sk, Fk, rk):
        return np.concatenate([sk, Aa @ sk + aF * Fk + arho * rk])

    for k in range(n_steps):
        pp, pv = cur[ip], cur[iv]
        j, s = branch
        # fast path: the previous branch, solved in closed form and checked
        kj = kk[j]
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
            rho, j, s = solve_step(hinge, k_ref, pp, pv, wp, wv, hint=branch)
        th = -1.0
        if (j, s) != branch and locate_events:
            x_k = x_known if x_known is not None else full(nxt[:N2] + ws * rho_prev, Fx[k], rho_prev)
            s1_ = cur[:N2] + ws * rho
            th = _event_fraction(hinge, branch, (j, s), x_k[ip], s1_[ip], x_k[iv], s1_[iv])
        if 1e-9 < th < 1 - 1e-9:
            n_events += 1
            x1, (j, s) = _split(hinge, k_ref, M, C, K, e, load, h, th, x_k.copy(), t[k], force, branch, ip, iv)
            nxt[:N2] = Phi[:N2] @ x1 + gs * Fx[k + 2]
            nxt[nq:] = Rb @ x1
            x_known = x1
        else:
            cur[N2] = rho
            cur[N2 + 1] = Fx[k + 1]
            cur[N2 + 2] = Fx[k + 2]
            np.dot(Q, cur[:nq], out=nxt)
            x_known = None
            rho_prev = rho
        out[k + 1] = nxt[nq:]
        cur, nxt = nxt, cur
        branch = (j, s)
    x = x_known if x_known is not None else full(nxt[:N2] + ws * rho_prev, Fx[n_steps], rho_prev)
    Y, Ydd, PH, DPH = out[:, :nr], out[:, nr:2 * nr], out[:, 2 * nr], out[:, 2 * nr + 1]
    return Result(t, PH, DPH, Y, Ydd, n_events, x)


def _elastic_rest(p: HingeParams, phi, k_ref):
    from ..hinge import elastic_force
    return float(elastic_force(p, phi)) - p.P - k_ref * phi


def _event_fraction(p, old, new, phi0, phi1, v0, v1):
    cands = []
    if old[0] != new[0]:
        sb = p.s1 if min(old[0], new[0]) == 0 else p.s2
        if phi1 != phi0:
            cands.append((sb - phi0) / (phi1 - phi0))
    if old[1] != new[1] and old[1] != STICK and p.Fc > 0:
        if v1 != v0:
            cands.append(v0 / (v0 - v1))            # φ̇ reaches zero
    cands = [c for c in cands if 0 < c < 1]
    return min(cands) if cands else -1.0


def _direct(M, C, K, e, load, hh, x, Fend):
    """One Newmark step of length hh without building its operator: the
    predicted end state p and its response w to the hinge residual ρ."""
    n = M.shape[0]
    u, v, a = x[:n], x[n:2 * n], x[2 * n:]
    up = u + hh * v + hh * hh * (0.5 - BETA) * a
    vp = v + hh * (1 - GAMMA) * a
    S = M + GAMMA * hh * C + BETA * hh * hh * K
    sol = np.linalg.solve(S, np.column_stack([load * Fend - C @ vp - K @ up, -e]))
    a0, z = sol[:, 0], sol[:, 1]
    p = np.concatenate([up + BETA * hh * hh * a0, vp + GAMMA * hh * a0, a0])
    w = np.concatenate([BETA * hh * hh * z, GAMMA * hh * z, z])
    return p, w


def _split(hinge, k_ref, M, C, K, e, load, h, th, x, t0, force, branch, ip, iv):
    """The step split at the event: old branch up to it, then the new one."""
    p, w = _direct(M, C, K, e, load, th * h, x, float(np.asarray(force(t0 + th * h))))
    rho, _, _ = solve_step(hinge, k_ref, p[ip], p[iv], w[ip], w[iv], only=branch)
    xm = p + w * rho
    p, w = _direct(M, C, K, e, load, (1 - th) * h, xm, float(np.asarray(force(t0 + h))))
    # at a velocity zero the new state starts from φ̇ ≈ 0: let the branch be chosen afresh
    rho, j, s = solve_step(hinge, k_ref, p[ip], p[iv], w[ip], w[iv], hint=None)
    return p + w * rho, (j, s)
