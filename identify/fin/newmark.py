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
from .events import STICK, region, solve_step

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
    Y = np.empty((n_steps + 1, R.shape[0]))
    Ydd = np.empty_like(Y)
    PH = np.empty(n_steps + 1)
    DPH = np.empty(n_steps + 1)
    Y[0], Ydd[0], PH[0], DPH[0] = R @ x[:n], R @ x[2 * n:], x[ip], x[iv]
    branch = (region(hinge, x[ip]), 1 if x[iv] >= 0 else -1)
    Phi, g, w = op.Phi, op.g, op.w
    wp, wv = w[ip], w[iv]
    n_events = 0
    for k in range(n_steps):
        p = Phi @ x + g * F[k + 1]
        rho, j, s = solve_step(hinge, k_ref, p[ip], p[iv], wp, wv, hint=branch)
        x1 = p + w * rho
        if locate_events and (j, s) != branch:
            th = _event_fraction(hinge, branch, (j, s), x[ip], x1[ip], x[iv], x1[iv])
            if 1e-9 < th < 1 - 1e-9:
                n_events += 1
                x1, (j, s) = _split(hinge, k_ref, M, C, K, e, load, h, th, x, t[k], force, branch, ip, iv)
        x = x1
        branch = (j, s)
        Y[k + 1], Ydd[k + 1], PH[k + 1], DPH[k + 1] = R @ x[:n], R @ x[2 * n:], x[ip], x[iv]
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


def _split(hinge, k_ref, M, C, K, e, load, h, th, x, t0, force, branch, ip, iv):
    """The step split at the event: old branch up to it, then the new one."""
    o1 = operator(M, C, K, e, load, th * h)
    p = o1.Phi @ x + o1.g * float(np.asarray(force(t0 + th * h)))
    rho, _, _ = solve_step(hinge, k_ref, p[ip], p[iv], o1.w[ip], o1.w[iv], only=branch)
    xm = p + o1.w * rho
    o2 = operator(M, C, K, e, load, (1 - th) * h)
    p = o2.Phi @ xm + o2.g * float(np.asarray(force(t0 + h)))
    # at a velocity zero the new state starts from φ̇ ≈ 0: let the branch be chosen afresh
    rho, j, s = solve_step(hinge, k_ref, p[ip], p[iv], o2.w[ip], o2.w[iv], hint=None)
    return p + o2.w * rho, (j, s)
