"""Regularised least squares for the stacked RFM system A Δp = b.

Columns are scaled to unit norm first (parameters of stiffness and mass
groups differ by orders of magnitude in their columns), then the SVD
A = U S Vᵀ gives either
  * truncated SVD: keep the k largest singular values, or
  * Tikhonov: filter factors s²/(s² + λ²),
with k or λ chosen by a stated rule:
  * GCV (generalised cross-validation): minimise ‖r‖² / (m − Σ filter)²;
  * L-curve: the corner of (log ‖r‖, log ‖x‖), as the point of largest
    curvature (Tikhonov, λ on a log grid) or of largest turning angle
    between successive truncation levels (TSVD).
The level is chosen on the first iteration of the RFM, where the right-hand
side still carries the model error, and kept for the later ones: once the
model fits, b is noise alone and GCV would truncate to one singular value,
freezing the other directions before they converge.
Uncertainties: the covariance σ² V F² S⁻² Vᵀ of the filtered solution with
σ² = ‖r‖² / (m − Σ filter), the residual variance of the stacked (weighted)
equations, unscaled back to the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la


@dataclass
class Solution:
    x: np.ndarray
    std: np.ndarray
    kept: float          # number of kept singular values (TSVD) or Σ filter factors (Tikhonov)
    reg: float           # λ for Tikhonov, or the smallest kept singular value ratio for TSVD
    singular_values: np.ndarray
    level: int = 0       # index of the chosen truncation level / λ on the grid


def solve_regularised(A, b, method="tsvd", rule="gcv", fixed=None) -> Solution:
    """``fixed``: the level chosen earlier (``Solution.level``) to reuse
    instead of choosing again."""
    m, n = A.shape
    norms = np.linalg.norm(A, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    U, s, Vt = la.svd(A / norms, full_matrices=False)
    beta = U.T @ b
    r_out = max(float(b @ b - beta @ beta), 0.0)     # part of b outside the range of A
    if method == "tsvd":
        filters = [np.r_[np.ones(k), np.zeros(n - k)] for k in range(1, n + 1)]
        pars = [s[k - 1] / s[0] for k in range(1, n + 1)]
    else:
        lams = s[0] * np.logspace(-14, 0, 141)
        filters = [s ** 2 / (s ** 2 + lam ** 2) for lam in lams]
        pars = list(lams)
    rn, xn, gcv = [], [], []
    for F in filters:
        r2 = float(np.sum(((1 - F) * beta) ** 2)) + r_out
        x2 = float(np.sum((F * beta / s) ** 2))
        dof = m - F.sum()
        rn.append(np.sqrt(r2))
        xn.append(np.sqrt(x2))
        gcv.append(r2 / dof ** 2)
    if fixed is not None:
        best = int(fixed)
    elif rule == "gcv":
        best = int(np.argmin(gcv))
    else:
        best = _lcurve_corner(np.log(np.maximum(rn, 1e-300)), np.log(np.maximum(xn, 1e-300)), method)
    F = filters[best]
    z = F * beta / s
    x = (Vt.T @ z) / norms
    dof = max(m - F.sum(), 1.0)
    sigma2 = rn[best] ** 2 / dof
    cov_z = (Vt.T * (F / s) ** 2) @ Vt * sigma2
    std = np.sqrt(np.diag(cov_z)) / norms
    return Solution(x, std, float(F.sum()), float(pars[best]), s, best)


def _lcurve_corner(lr, lx, method):
    if len(lr) < 3:
        return len(lr) - 1
    if method == "tsvd":
        # largest turn of the polyline (log‖r‖, log‖x‖) over truncation levels
        best, ang = len(lr) - 1, -np.inf
        for k in range(1, len(lr) - 1):
            v1 = np.array([lr[k] - lr[k - 1], lx[k] - lx[k - 1]])
            v2 = np.array([lr[k + 1] - lr[k], lx[k + 1] - lx[k]])
            n1, n2 = np.linalg.norm(v1), np.linalg.norm(v2)
            if n1 == 0 or n2 == 0:
                continue
            a = np.arccos(np.clip(v1 @ v2 / (n1 * n2), -1, 1))
            if a > ang:
                best, ang = k, a
        # a residual that keeps falling to the last level has no corner: keep all
        if lr[-1] < lr[best] - 1.0:
            return len(lr) - 1
        return best
    t = np.arange(len(lr), dtype=float)
    d1r, d1x = np.gradient(lr, t), np.gradient(lx, t)
    d2r, d2x = np.gradient(d1r, t), np.gradient(d1x, t)
    kappa = (d1r * d2x - d2r * d1x) / np.maximum((d1r ** 2 + d1x ** 2) ** 1.5, 1e-300)
    return int(np.argmax(kappa))
