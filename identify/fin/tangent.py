"""The fin's response to small extra loads along a simulated trajectory:
the tangent-linear model of the Newmark recurrence (newmark.py).

On each branch of the hinge (stiffness region, slip or stick) the step is
affine, so a small extra load δu changes the state by
δx_{k+1} = Φ δx_k + G δu_{k+1} + w δρ_{k+1}, with the hinge's reply δρ set
by the branch the baseline took at k+1: slip on region j,
δρ = (K_j − k_ref) δφ; stick, δφ̇ = 0. This is the derivative of the
response with the switching sequence held, i.e. exact to first order away
from the (measure-zero) switching instants, and linear in δu: the
sensitivity of the recording to a candidate's parameter is one call, with
the candidate's load computed on the baseline trajectory. Only four step
matrices exist (three slip regions and stick), built once.
"""

from __future__ import annotations

import numpy as np

from ..hinge import HingeParams
from .events import slopes
from .newmark import BETA, GAMMA, operator


def branches(hinge: HingeParams, phi: np.ndarray, dphi: np.ndarray) -> np.ndarray:
    """Branch type of every step of a trajectory: 0, 1, 2 the slip regions
    (φ < s1, gap, φ > s2), 3 stick (Coulomb friction holds φ̇ at zero; the
    event-locating integrator ends a sticking step with φ̇ exactly zero)."""
    j = np.where(phi < hinge.s1, 0, np.where(phi > hinge.s2, 2, 1))
    if hinge.Fc > 0:
        tol = 1e-9 * max(float(np.max(np.abs(dphi))), 1e-300)
        j = np.where(np.abs(dphi) <= tol, 3, j)
    return j


def respond(model, hinge: HingeParams, h: float, kinds: np.ndarray, loads: np.ndarray,
            series: np.ndarray, outputs=None, k_ref: float | None = None):
    """Responses ``R δu`` and ``R δa`` (outputs R, default the tip w) to each
    of c extra loads: column i is the load vector ``loads[:, i]`` (n) times
    the time history ``series[:, i]`` (one value per step, len(kinds)).
    Returns two arrays (steps × c) per output row: (disp, acc), each
    shaped (steps, rows, c)."""
    M, e = model.M, model.e
    n = M.shape[0]
    k_ref = hinge.K2 if k_ref is None else k_ref
    C = model.C + hinge.C1 * np.outer(e, e)
    K = model.Ks + k_ref * np.outer(e, e)
    loads = np.atleast_2d(np.asarray(loads, float).T).T       # n × c
    series = np.asarray(series, float).reshape(len(kinds), -1)
    c = loads.shape[1]
    op = operator(M, C, K, e, np.zeros(n), h)
    S = M + GAMMA * h * C + BETA * h * h * K
    Si = np.linalg.inv(S)
    sb = Si @ loads
    G = np.vstack([BETA * h * h * sb, GAMMA * h * sb, sb])     # 3n × c
    ip, iv = n - 1, 2 * n - 1
    wp, wv = float(op.w[ip]), float(op.w[iv])
    ks, _ = slopes(hinge)
    N3 = 3 * n
    A, B = [], []
    for kind in range(4):
        row = np.zeros(N3)                                     # δρ = row · (predicted δx)
        if kind == 3:
            row[iv] = -1.0 / wv
        else:
            kj = ks[kind] - k_ref
            row[ip] = kj / (1.0 - kj * wp)
        T = np.eye(N3) + np.outer(op.w, row)
        A.append(T @ op.Phi)
        B.append(T @ G)
    R = np.atleast_2d(model.b_tip if outputs is None else outputs)
    nr = R.shape[0]
    Ro = np.zeros((2 * nr, N3))
    Ro[:nr, :n], Ro[nr:, 2 * n:] = R, R
    X = np.zeros((N3, c))
    X[2 * n:] = np.linalg.solve(M, loads * series[0])          # consistent start from rest
    out = np.empty((len(kinds), 2 * nr, c))
    out[0] = Ro @ X
    for k in range(1, len(kinds)):
        t = kinds[k]
        X = A[t] @ X + B[t] * series[k]
        out[k] = Ro @ X
    return out[:, :nr], out[:, nr:]
