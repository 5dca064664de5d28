"""A substructure: sparse stiffness and mass, node coordinates and the DOF
map that lets a user name interface points by node id and component."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .errors import ModelError

#: NASTRAN component numbers: 1–3 translations, 4–6 rotations.
TRANSLATIONS = (1, 2, 3)
ROTATIONS = (4, 5, 6)


@dataclass
class Substructure:
    """Linear undamped FE model of one substructure (Eq. 4 before partitioning).

    ``dof_map[i] = (node_id, component)`` names row ``i`` of K and M;
    ``node_ids``/``coords`` hold every node of the mesh, including restrained
    ones, so that shapes can be drawn; ``elements`` (node-id tuples) is only
    for plots. ``note`` says which DOF were left out and why.
    """

    name: str
    K: sp.csr_matrix
    M: sp.csr_matrix
    dof_map: np.ndarray | None = None          # (n, 2) int
    node_ids: np.ndarray | None = None          # (m,) int
    coords: np.ndarray | None = None            # (m, 3) float
    elements: list = field(default_factory=list)
    note: str = ""

    @property
    def n(self) -> int:
        return self.K.shape[0]

    def dof_index(self, node: int, component: int) -> int:
        """Row of (node, component); a ModelError if the model has no such DOF."""
        if self.dof_map is None:
            raise ModelError(self.name, f"interface given as [node, component] = [{node}, {component}] "
                                        "but the model has no DOF map; give 0-based row indices")
        lookup = self._lookup()
        try:
            return lookup[(int(node), int(component))]
        except KeyError:
            raise ModelError(self.name, f"no DOF (node {node}, component {component}) in the model "
                                        f"(it has {self.n} DOF on {len(np.unique(self.dof_map[:, 0]))} nodes)"
                             ) from None

    def _lookup(self) -> dict:
        if getattr(self, "_lookup_cache", None) is None:
            if self.dof_map is None:
                raise ModelError(self.name, "the model has no DOF map")
            self._lookup_cache = {(int(a), int(b)): i for i, (a, b) in enumerate(self.dof_map)}
        return self._lookup_cache

    def resolve(self, ref) -> int:
        """A DOF reference, either a 0-based row index or ``[node_id, component]``."""
        if isinstance(ref, (bool, np.bool_)):
            raise ModelError(self.name, f"DOF reference {ref!r} is not a row index or [node, component]")
        if isinstance(ref, (int, np.integer)):
            i = int(ref)
            if not 0 <= i < self.n:
                raise ModelError(self.name, f"row index {i} out of range 0..{self.n - 1}")
            return i
        if isinstance(ref, (list, tuple)) and len(ref) == 2 and all(
                isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in ref):
            if not 1 <= int(ref[1]) <= 6:
                raise ModelError(self.name, f"component {ref[1]} of node {ref[0]} is not 1..6")
            return self.dof_index(*ref)
        raise ModelError(self.name, f"DOF reference {ref!r} is not a 0-based row index or [node_id, component]")

    def label(self, i: int) -> str:
        if self.dof_map is None:
            return f"row {i}"
        nid, c = self.dof_map[i]
        return f"node {nid} component {c}"

    def restrained(self, rows) -> "Substructure":
        """The model with the given rows/columns removed (fixed to zero)."""
        keep = np.setdiff1d(np.arange(self.n), np.asarray(rows, dtype=int))
        return Substructure(self.name, self.K[keep][:, keep].tocsr(), self.M[keep][:, keep].tocsr(),
                            None if self.dof_map is None else self.dof_map[keep],
                            self.node_ids, self.coords, self.elements,
                            (self.note + "; " if self.note else "") + f"{self.n - keep.size} DOF restrained")


def check_matrices(name: str, K, M) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Square, same size, finite, symmetric; K and M with non-negative diagonals.

    Definiteness is checked where it is cheap and exact: the pivots of the
    one factorisation of K_RR and the dense reduced matrices (craig_bampton).
    """
    K = sp.csr_matrix(K, dtype=float)
    M = sp.csr_matrix(M, dtype=float)
    for what, A in (("stiffness", K), ("mass", M)):
        if A.shape[0] != A.shape[1]:
            raise ModelError(name, f"{what} matrix is {A.shape[0]}×{A.shape[1]}, expected square")
    if K.shape != M.shape:
        raise ModelError(name, f"mass matrix is {M.shape[0]}×{M.shape[1]} but stiffness is "
                               f"{K.shape[0]}×{K.shape[1]}; expected the same size")
    for what, A in (("stiffness", K), ("mass", M)):
        if A.nnz and not np.all(np.isfinite(A.data)):
            raise ModelError(name, f"{what} matrix holds NaN or infinite entries")
        scale = abs(A).max() if A.nnz else 0.0
        if scale == 0.0:
            raise ModelError(name, f"{what} matrix is all zero")
        asym = abs(A - A.T).max() if A.nnz else 0.0
        if asym > 1e-9 * scale:
            i, j = _worst_entry(A - A.T)
            raise ModelError(name, f"{what} matrix is not symmetric: entry ({i}, {j}) differs from "
                                   f"({j}, {i}) by {asym:.3g} (largest entry {scale:.3g})")
        d = A.diagonal()
        if np.any(d < 0):
            i = int(np.argmin(d))
            raise ModelError(name, f"{what} matrix is indefinite: diagonal entry {i} is {d[i]:.3g} < 0")
    return _symmetrised(K), _symmetrised(M)


def _symmetrised(A: sp.csr_matrix) -> sp.csr_matrix:
    """(A + Aᵀ)/2 with A's sparsity pattern kept, explicit zeros included.

    ``A + A.T`` drops entries that sum to zero; on a pyfe3d plate that broke
    the node-block pattern, and SuperLU's ordering of K_RR then took 4.5×
    longer (20 s against 4.5 s at 10^5 DOF).
    """
    C = A.tocoo()
    out = sp.coo_matrix((np.concatenate([C.data, C.data]) * 0.5,
                         (np.concatenate([C.row, C.col]), np.concatenate([C.col, C.row]))), shape=A.shape)
    return out.tocsr()


def _worst_entry(A) -> tuple[int, int]:
    A = sp.coo_matrix(A)
    k = int(np.argmax(abs(A.data)))
    return int(A.row[k]), int(A.col[k])
