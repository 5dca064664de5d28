"""Craig–Bampton reduction of one substructure (Eqs. 5–9).

K_RR is factorised once (SuperLU); the same factors give every constraint
mode (Eq. 6, all interface columns in one multi-right-hand-side solve) and
the shift-invert operator of the fixed-interface eigenproblem (Eq. 5,
σ = 0). No dense N×N matrix is formed: only the n_R×(m + n_I) mode and
constraint-mode blocks and the reduced matrices are dense.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .dense_eigen import scaled_eigh
from .errors import ModelError
from .model import Substructure, check_matrices

#: up to this interior size the fixed-interface problem is solved densely
#: (LAPACK on an n_R × n_R matrix of at most 1.3 MB); above it, always eigsh
DENSE_LIMIT = 400


@dataclass
class CBReduced:
    """One substructure in Craig–Bampton coordinates q = [ξ_R (modes), ξ_I (interface)].

    u[interior] = Φ ξ_R + Ψ ξ_I and u[interface] = ξ_I (Eq. 7), so the
    recovery matrix of Eq. 16/26 for this substructure is [[Φ, Ψ], [0, I]]
    in (interior, interface) order.
    """

    sub: Substructure
    interface: np.ndarray       # rows of the full model, in the user's order
    interior: np.ndarray
    Phi: np.ndarray             # n_R × m, mass-normalised fixed-interface modes
    Psi: np.ndarray             # n_R × n_I constraint modes
    omega2: np.ndarray          # m
    Mr: np.ndarray              # (m + n_I)²
    Kr: np.ndarray

    @property
    def n_modes(self) -> int:
        return self.Phi.shape[1]

    @property
    def n_interface(self) -> int:
        return self.interface.size

    @property
    def size(self) -> int:
        return self.n_modes + self.n_interface

    def expand(self, q: np.ndarray) -> np.ndarray:
        """Physical DOF (full model order) from CB coordinates (n_red × k)."""
        q = np.atleast_2d(q.T).T
        m = self.n_modes
        u = np.zeros((self.sub.n, q.shape[1]))
        u[self.interior] = self.Phi @ q[:m] + self.Psi @ q[m:]
        u[self.interface] = q[m:]
        return u

    def frequencies_hz(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.omega2, 0)) / (2 * np.pi)


def factorize_spd(A: sp.spmatrix, name: str, what: str):
    """SuperLU factors of a matrix that must be symmetric positive definite.

    With diagonal pivoting and a symmetric column order, U's diagonal holds
    the pivots of L D Lᵀ, whose signs give the inertia (Sylvester): a zero
    pivot means singular, a negative one indefinite.
    """
    A = sp.csc_matrix(A)
    scale = float(abs(A.diagonal()).max()) if A.shape[0] else 1.0
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:
        raise ModelError(name, f"{what} is singular: fixing the interface does not restrain the "
                               "substructure (add interface DOF or boundary conditions)") from None
    piv = lu.U.diagonal()
    tiny = np.abs(piv) <= 1e-11 * scale
    if np.any(tiny):
        raise ModelError(name, f"{what} is singular ({int(tiny.sum())} zero pivot(s)): fixing the interface "
                               "does not restrain the substructure (add interface DOF or boundary conditions)")
    if np.any(piv < 0):
        raise ModelError(name, f"{what} is indefinite ({int((piv < 0).sum())} negative pivot(s)); "
                               "a stiffness matrix must be positive semi-definite")
    return lu


#: right-hand sides per SuperLU solve call. Measured on a 30,300-DOF plate
#: (180 columns, one BLAS thread): 1 per call 9.9 s, 4: 2.9 s, 16: 2.1 s,
#: all at once 2.0 s; with multi-threaded OpenBLAS on a loaded machine large
#: blocks were slower again, so a middle size
SOLVE_BLOCK = 16


def _solve_columns(lu, B: sp.spmatrix) -> np.ndarray:
    """K_RR⁻¹ B with the one factorisation, a few columns per call."""
    B = sp.csc_matrix(B)
    X = np.empty(B.shape)
    for j in range(0, B.shape[1], SOLVE_BLOCK):
        X[:, j:j + SOLVE_BLOCK] = lu.solve(np.asfortranarray(B[:, j:j + SOLVE_BLOCK].toarray()))
    return X


def interface_rows(sub: Substructure, refs) -> np.ndarray:
    rows = [sub.resolve(r) for r in refs]
    seen: dict[int, object] = {}
    for r, ref in zip(rows, refs):
        if r in seen:
            raise ModelError(sub.name, f"interface DOF {ref!r} is listed twice "
                                       f"(same DOF as {seen[r]!r}: {sub.label(r)})")
        seen[r] = ref
    return np.asarray(rows, dtype=int)


def reduce(sub: Substructure, interface, modes: int | None = None,
           cutoff_hz: float | None = None, timings: dict | None = None) -> CBReduced:
    """Craig–Bampton reduction: ``modes`` fixed-interface modes, or all below ``cutoff_hz``.

    ``timings``, if given, receives the wall time of each step (benchmarks).
    """
    import time
    clock = [time.perf_counter()]

    def lap(key):
        if timings is not None:
            now = time.perf_counter()
            timings[key] = now - clock[0]
            clock[0] = now
    if (modes is None) == (cutoff_hz is None):
        raise ModelError(sub.name, "give exactly one of modes (a count) or cutoff_hz (Hz)")
    if modes is not None and (isinstance(modes, bool) or not isinstance(modes, (int, np.integer)) or modes < 0):
        raise ModelError(sub.name, f"modes must be a non-negative integer, got {modes!r}")
    if cutoff_hz is not None and not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ModelError(sub.name, f"cutoff_hz must be > 0, got {cutoff_hz!r}")
    K, M = check_matrices(sub.name, sub.K, sub.M)
    I = interface_rows(sub, interface)
    R = np.setdiff1d(np.arange(sub.n), I)
    if R.size == 0:
        raise ModelError(sub.name, "every DOF is an interface DOF; nothing left to reduce")
    Kc, Mc = K.tocsc(), M.tocsc()
    KRR, MRR = Kc[R][:, R].tocsc(), Mc[R][:, R].tocsc()
    KRI, MRI = Kc[R][:, I], Mc[R][:, I]
    lap("checks_s")
    lu = factorize_spd(KRR, sub.name, "K_RR (stiffness with the interface fixed)")
    lap("factorisation_s")

    # Eq. 6: every constraint mode from the same factors
    Psi = -_solve_columns(lu, KRI) if I.size else np.zeros((R.size, 0))

    lap("constraint_modes_s")
    omega2, Phi = _fixed_interface_modes(KRR, MRR, lu, modes, cutoff_hz, sub.name)
    lap("normal_modes_s")

    # Eq. 9, dense only in the reduced size
    MRR_Psi = MRR @ Psi
    MRI_Psi = np.asarray(MRI.T @ Psi)          # M_RI is sparse: never densify the n_R × n_I block
    mRR = Phi.T @ (MRR @ Phi)
    mRI = Phi.T @ MRR_Psi + np.asarray(MRI.T @ Phi).T
    mII = Psi.T @ MRR_Psi + MRI_Psi + MRI_Psi.T + np.asarray(Mc[I][:, I].todense())
    kII = np.asarray(Kc[I][:, I].todense()) + np.asarray(KRI.T @ Psi)
    m = Phi.shape[1]
    Mr = np.block([[mRR, mRI], [mRI.T, mII]])
    Kr = np.zeros_like(Mr)
    Kr[:m, :m] = np.diag(omega2)
    Kr[m:, m:] = kII
    Mr, Kr = 0.5 * (Mr + Mr.T), 0.5 * (Kr + Kr.T)
    _check_reduced(sub.name, Kr, Mr, m)
    lap("reduced_matrices_s")
    return CBReduced(sub, I, R, Phi, Psi, omega2, Mr, Kr)


def _fixed_interface_modes(KRR, MRR, lu, modes, cutoff_hz, name):
    n = KRR.shape[0]
    if modes == 0:
        return np.zeros(0), np.zeros((n, 0))
    if modes is not None and modes > n:
        raise ModelError(name, f"modes = {modes} but the substructure has only {n} interior DOF")
    if n <= DENSE_LIMIT:
        w2, V = scaled_eigh(KRR, MRR)
    else:
        OPinv = spla.LinearOperator((n, n), matvec=lu.solve, dtype=float)
        if modes is not None:
            if modes >= n - 1:
                raise ModelError(name, f"modes = {modes}: the sparse eigensolver finds at most "
                                       f"{n - 2} of the {n} interior modes")
            w2, V = spla.eigsh(KRR, k=modes, M=MRR, sigma=0.0, OPinv=OPinv, which="LM")
        else:
            # grow the block until it passes the cut-off; the factors are reused each time
            lam_cut = (2 * np.pi * cutoff_hz) ** 2
            k = min(20, n - 2)
            while True:
                w2, V = spla.eigsh(KRR, k=k, M=MRR, sigma=0.0, OPinv=OPinv, which="LM")
                if w2.max() > lam_cut or k >= n - 2:
                    break
                k = min(2 * k, n - 2)
        order = np.argsort(w2)
        w2, V = w2[order], V[:, order]
    if np.any(w2 <= 0):
        raise ModelError(name, f"fixed-interface eigenvalue {w2.min():.3g} ≤ 0: the mass matrix is "
                               "not positive definite on the interior DOF (indefinite or massless DOF)")
    if modes is not None:
        w2, V = w2[:modes], V[:, :modes]
    else:
        keep = w2 <= (2 * np.pi * cutoff_hz) ** 2
        w2, V = w2[keep], V[:, keep]
    # mass-normalise so that m_RR = I and k_RR = diag(ω²) (Eqs. 9a, 9d)
    mm = np.einsum("ij,ij->j", V, MRR @ V)
    V = V / np.sqrt(mm)
    return w2, V


def _check_reduced(name, Kr, Mr, m):
    lk = la.eigvalsh(Kr[m:, m:]) if Kr.shape[0] > m else np.zeros(1)
    if lk.size and lk.min() < -1e-9 * max(abs(lk).max(), 1e-300):
        raise ModelError(name, f"stiffness matrix is indefinite: the interface stiffness k_I (Eq. 9e) "
                               f"has eigenvalue {lk.min():.3g} < 0")
    lm = la.eigvalsh(Mr)
    if lm.min() <= -1e-9 * abs(lm).max():
        raise ModelError(name, f"mass matrix is indefinite: the reduced mass has eigenvalue {lm.min():.3g} < 0")
