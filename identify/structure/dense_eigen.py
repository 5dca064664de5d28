"""Dense generalized eigen-solutions of plate and shell models, to the
accuracy their low modes need.

A plate's rotational DOF carry ~1e-7 of the translational mass, so M is
ill-conditioned (cond ~ 4e7 for the test plates) and LAPACK's generalized
solver, accurate to ε·λ_max·cond absolute, leaves the lowest modes only
~1e-8 relative — a limit of the arithmetic, not of the model, and one that
CPUs' kernels spend differently. Scaling to a unit mass diagonal first and
taking the Rayleigh quotients of the vectors (second-order accurate in
their error) brings the low modes to ~1e-12.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as la


def scaled_eigh(K, M) -> tuple[np.ndarray, np.ndarray]:
    """All eigenpairs (λ ascending, Φ M-orthonormal) of dense or sparse K, M."""
    Kd = K.toarray() if hasattr(K, "toarray") else np.asarray(K, dtype=float)
    Md = M.toarray() if hasattr(M, "toarray") else np.asarray(M, dtype=float)
    m = np.diag(Md)
    d = 1.0 / np.sqrt(np.where(m > 0, m, 1.0))
    Ks = d[:, None] * Kd * d[None, :]
    Ms = d[:, None] * Md * d[None, :]
    lam, phi = la.eigh(0.5 * (Ks + Ks.T), 0.5 * (Ms + Ms.T))
    lam = np.einsum("ij,ij->j", phi, Ks @ phi) / np.einsum("ij,ij->j", phi, Ms @ phi)
    order = np.argsort(lam, kind="stable")
    return lam[order], d[:, None] * phi[:, order]
