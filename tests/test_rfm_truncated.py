"""The truncated H_A of identify update (modes by shift-invert + second-order
residual, one shared factorisation of K + σM) against the exact receptance
of the modal_cases plate."""

import numpy as np
import scipy.linalg as la

from identify.modal.rfm import ModalFRF, eigen, shifted_lu
from modal_cases import TRUE, plate_model, w_rows


def _plate():
    m = plate_model()
    K, M = m.matrices(TRUE)
    return m, K, M


def test_shift_invert_with_the_shared_factors_gives_the_dense_eigenvalues():
    _, K, M = _plate()
    s = (2 * np.pi * 50.0) ** 2
    lam, phi, complete = eigen(K, M, n_modes=12, shift=s, lu=shifted_lu(K, M, s))
    Kd, Md = K.toarray(), M.toarray()
    w, V = la.eigh(Kd, Md)
    # the dense solver is accurate to eps·λ_max absolute (λ_max ~ 6e13 here: ~3e-8 relative at the
    # first elastic mode), which CPUs' kernels spend differently; the Rayleigh quotients of its
    # vectors are second-order accurate, so they are the reference at 1e-9
    V = V[:, :12]
    ref = np.einsum("ij,ij->j", V, Kd @ V) / np.einsum("ij,ij->j", V, Md @ V)
    ref[w[:12] <= 1e-6 * w[11]] = w[:12][w[:12] <= 1e-6 * w[11]]
    assert not complete and lam.shape == (12,) and phi.shape == (K.shape[0], 12)
    elastic = ref > 1e-6 * ref[-1]
    assert np.all(lam[~elastic] == 0.0)          # rigid-body modes set to exactly zero
    assert np.allclose(lam[elastic], ref[elastic], rtol=1e-9, atol=0)
    e = np.flatnonzero(elastic)
    R = K @ phi[:, e] - (M @ phi[:, e]) * lam[e]
    assert np.all(np.linalg.norm(R, axis=0) <= 1e-9 * lam[e] * np.linalg.norm(M @ phi[:, e], axis=0))
    # M-orthonormal modes, as the modal sum assumes
    assert np.allclose(phi.T @ (M @ phi), np.eye(12), atol=1e-9)


def test_the_residual_from_the_shared_factors_makes_truncated_h_a_near_exact():
    m, K, M = _plate()
    cols = w_rows(m, 0.1)
    f = np.array([30.0, 120.0, 333.0])
    w_max = 2 * np.pi * f.max()
    Z = [(1 + 1j * m.loss_factor) * K.toarray() - (2 * np.pi * fk) ** 2 * M.toarray() for fk in f]
    exact = [np.linalg.inv(z)[np.ix_(cols, cols)] for z in Z]
    err = {}
    for residual in (False, True):
        e = ModalFRF(n_modes=15, residual=residual)
        e.prepare(K, M, m.parameters, m.loss_factor, cols, w_max)
        assert e.lam.size == 15 and e.n_res == (cols.size if residual else 0)
        err[residual] = max(np.abs(e.Bc @ e._C(2 * np.pi * fk) - h).max() / np.abs(h).max()
                            for fk, h in zip(f, exact))
    # the 90 left-out modes cost about 1 % (all frequencies below the 15th
    # mode at 1.4 kHz); their residual brings that below 10⁻⁴
    assert err[False] > 1e-3
    assert err[True] < 1e-4 and err[True] < 1e-2 * err[False]


def test_the_shifted_factors_solve_k_plus_sigma_m():
    _, K, M = _plate()
    s = 1e4
    b = np.random.default_rng(0).standard_normal(K.shape[0])
    x = shifted_lu(K, M, s).solve(b)
    A = (K + s * M).toarray()
    assert np.linalg.norm(A @ x - b) <= 1e-9 * np.linalg.norm(A, 2) * np.linalg.norm(x)
