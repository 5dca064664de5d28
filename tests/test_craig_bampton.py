"""Craig–Bampton reduction (Eqs. 5–9): bounds, convergence, rigid body, errors."""

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from identify.structure.craig_bampton import reduce
from identify.structure.errors import ModelError
from identify.structure.model import Substructure
from identify.structure.plate import PlateSpec, build_plate, nodes_on


def _plate(clamped=True, n=10):
    spec = PlateSpec(vertices=[[0, 0], [0.3, 0], [0.3, 0.2], [0, 0.2]], thickness=0.002, E=72e9, nu=0.33,
                     rho=2800, divisions=(n, n), element="tria" if not clamped else "quad",
                     clamp=[[[0, 0], [0, 0.2]]] if clamped else [])
    return build_plate(spec, "P")


def _edge_interface(sub, x=0.3):
    ids = nodes_on(sub.coords, sub.node_ids, [[x, 0], [x, 0.2]])
    return [[int(i), c] for i, c in zip(np.repeat(ids, 3), np.tile([3, 4, 5], ids.size))]


def _full(sub, k):
    return np.sort(eigsh(sub.K, k=k, M=sub.M, sigma=0.0, which="LM")[0])


def test_cb_is_an_upper_bound_and_falls_as_modes_are_added():
    sub = _plate()
    full = _full(sub, 8)
    iface = _edge_interface(sub)
    prev = None
    for m in (2, 5, 10, 20, 40):
        r = reduce(sub, iface, modes=m)
        w2 = la.eigh(r.Kr, r.Mr, eigvals_only=True)[:8]
        assert np.all(w2 >= full * (1 - 1e-9)), m          # Rayleigh–Ritz
        if prev is not None:
            assert np.all(w2 <= prev * (1 + 1e-9)), m      # more modes: never higher
        prev = w2
    assert np.allclose(prev, full, rtol=1e-4)


def test_constraint_modes_and_reduced_matrices_match_eq9():
    sub = _plate(n=4)
    iface = _edge_interface(sub)
    r = reduce(sub, iface, modes=5)
    K, M = sub.K.toarray(), sub.M.toarray()
    I, R = r.interface, r.interior
    Psi = -np.linalg.solve(K[np.ix_(R, R)], K[np.ix_(R, I)])        # Eq. 6, dense check
    assert np.allclose(r.Psi, Psi, rtol=1e-7, atol=1e-9 * abs(Psi).max())
    T = np.zeros((sub.n, r.size))
    T[R, :5], T[R, 5:], T[I, 5:] = r.Phi, r.Psi, np.eye(I.size)
    assert np.allclose(r.Kr, T.T @ K @ T, rtol=1e-8, atol=1e-6 * abs(r.Kr).max())
    assert np.allclose(r.Mr, T.T @ M @ T, rtol=1e-8, atol=1e-9 * abs(r.Mr).max())
    assert np.allclose(r.Mr[:5, :5], np.eye(5), atol=1e-10)          # mass-normalised modes
    assert np.allclose(np.diag(r.Kr[:5, :5]), r.omega2)


def test_free_free_reduced_stiffness_annihilates_rigid_body_motion():
    sub = _plate(clamped=False, n=8)
    r = reduce(sub, _edge_interface(sub), modes=6)
    x, y = sub.coords[:, 0], sub.coords[:, 1]
    pos = {int(n): i for i, n in enumerate(sub.node_ids)}
    rb = np.zeros((sub.n, 3))
    for i, (nid, c) in enumerate(sub.dof_map):
        j = pos[int(nid)]
        if c == 3:
            rb[i] = [1.0, y[j], -x[j]]           # w = a + b y − c x
        elif c == 4:
            rb[i] = [0.0, 1.0, 0.0]              # θx = ∂w/∂y
        elif c == 5:
            rb[i] = [0.0, 0.0, 1.0]              # θy = −∂w/∂x (FSDT: γxz = w,x + θy)
    # in CB coordinates a rigid motion is its interface values with zero modal part
    q = np.zeros((r.size, 3))
    q[r.n_modes:] = rb[r.interface]
    assert np.allclose(r.expand(q), rb, atol=1e-9)
    assert np.linalg.norm(r.Kr @ q) < 1e-8 * np.linalg.norm(r.Kr) * np.linalg.norm(q)


def test_cutoff_selects_all_fixed_interface_modes_below_it():
    sub = _plate()
    iface = _edge_interface(sub)
    r_all = reduce(sub, iface, modes=60)
    f = r_all.frequencies_hz()
    cut = 0.5 * (f[24] + f[25])                      # 25 modes lie below this cut-off
    r = reduce(sub, iface, cutoff_hz=cut)
    assert r.n_modes == 25
    assert np.allclose(r.frequencies_hz(), f[:25], rtol=1e-8)


def test_sparse_path_above_dense_limit_matches():
    sub = _plate(n=14)                                # 600+ interior DOF: eigsh with the shared factors
    assert sub.n - 45 > 400
    r = reduce(sub, _edge_interface(sub), modes=8)
    K, M = sub.K.toarray(), sub.M.toarray()
    R = r.interior
    ref = la.eigh(K[np.ix_(R, R)], M[np.ix_(R, R)], eigvals_only=True)[:8]
    assert np.allclose(r.omega2, ref, rtol=1e-8)


def _sub(K, M, name="X"):
    return Substructure(name, sp.csr_matrix(K), sp.csr_matrix(M))


def test_unrestrained_interior_names_the_substructure():
    sub = _plate(clamped=False, n=3)
    with pytest.raises(ModelError, match=r"P.*K_RR.*singular"):
        reduce(sub, [[1, 3]], modes=2)               # one point fixed: still free to rotate


@pytest.mark.parametrize("K, M, interface, msg", [
    (np.array([[2.0, 1.0, 0], [0.0, 2, -1], [0, -1, 2]]), np.eye(3), [0], "not symmetric"),
    (np.array([[2.0, -1, 0], [-1, -2, -1], [0, -1, 2]]), np.eye(3), [0], "indefinite"),
    (np.diag([1.0, 2, 3]), np.diag([1.0, -1, 1]), [0], "indefinite"),
    (np.diag([1.0, 2, 3]), np.eye(2), [0], "same size"),
    (np.diag([1.0, 2, 3]), np.eye(3), [3], "out of range"),
    (np.diag([1.0, 2, 3]), np.eye(3), [1, 1], "twice"),
    (np.diag([1.0, 2, 3]), np.eye(3), [[5, 3]], "no DOF map"),
])
def test_bad_matrices_and_interfaces(K, M, interface, msg):
    with pytest.raises(ModelError, match=msg):
        reduce(_sub(K, M), interface, modes=1)
