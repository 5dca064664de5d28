"""Coupling Craig–Bampton substructures: rigid compatibility (Eqs. 12–16)
through a Boolean locating matrix, and the expanded coupling of Eqs. 17–25
where chosen interface coordinates are joined through springs.

Every substructure's coordinates q_s = [ξ_R, ξ_I] are stacked into q_all;
rigid connections make interface coordinates equal, so q_all = L q with a
Boolean L (one 1 per row). The coupled matrices are Lᵀ diag(M_s) L and
Lᵀ diag(K_s) L + Σ Gᵀ k G, where G takes, for each spring, the difference
of its two ends (Eqs. 23–24: F = K_θ (u_b − u_a)). The same locating, applied
to the physical DOF, gives the full model that the reduction is checked
against.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .craig_bampton import CBReduced, reduce
from .dense_eigen import scaled_eigh
from .errors import ModelError
from .model import ROTATIONS, TRANSLATIONS, Substructure, check_matrices

#: an eigenvalue below this fraction of the largest eigenvalue of the
#: substructures' own reduced systems counts as a rigid-body mode (springs
#: are left out of the scale: a very stiff one would otherwise make every
#: soft mode look rigid)
RIGID_TOL = 1e-10


@dataclass
class Part:
    """One substructure of an assembly and how to reduce it."""

    sub: Substructure
    interface: list                      # DOF refs: row indices or [node, component]
    modes: int | None = None
    cutoff_hz: float | None = None


@dataclass
class Spring:
    """A spring between interface DOF ``a`` and ``b`` (equal-length lists of
    (substructure, ref)); ``k`` is n×n (a 6×6 joint stiffness, or 1×1)."""

    a: list
    b: list
    k: np.ndarray
    kind: str = ""          # "torsional", "linear" or "" (not checked)


@dataclass
class Assembly:
    parts: dict                                   # name → Part
    connections: list = field(default_factory=list)   # [((name, ref), (name, ref)), ...]
    springs: list = field(default_factory=list)
    free: bool = False                            # rigid-body modes expected (free–free)
    source: str = "assembly"


@dataclass
class Coupled:
    """The coupled reduced system and what is needed to recover shapes."""

    assembly: Assembly
    reduced: dict                 # name → CBReduced
    offsets: dict                 # name → start of its block in q_all
    L: sp.csr_matrix              # q_all = L q
    Kc: np.ndarray
    Mc: np.ndarray
    labels: list                  # per coupled coordinate: (name, "mode", k) or (name, "interface", row)
    omega2: np.ndarray | None = None
    Q: np.ndarray | None = None   # coupled eigenvectors, mass-normalised
    n_rigid: int = 0

    @property
    def size(self) -> int:
        return self.Kc.shape[0]

    def frequencies_hz(self) -> np.ndarray:
        if self.omega2 is None:
            raise ValueError("the coupled system has not been solved (coupling.solve)")
        return np.sqrt(np.maximum(self.omega2, 0)) / (2 * np.pi)


def _parent(p, i):
    while p[i] != i:
        p[i] = p[p[i]]
        i = p[i]
    return i


def locate(n_all: int, pairs) -> np.ndarray:
    """Independent-coordinate index of every stacked coordinate after the
    rigid ties ``pairs`` (i, j); numbering follows first appearance."""
    p = list(range(n_all))
    for i, j in pairs:
        ri, rj = _parent(p, i), _parent(p, j)
        if ri != rj:
            p[max(ri, rj)] = min(ri, rj)
    roots = np.array([_parent(p, i) for i in range(n_all)])
    _, first, inv = np.unique(roots, return_index=True, return_inverse=True)
    rank = np.empty_like(first)
    rank[np.argsort(first)] = np.arange(first.size)
    return rank[inv]


def _boolean(g: np.ndarray, n_c: int) -> sp.csr_matrix:
    return sp.csr_matrix((np.ones(g.size), (np.arange(g.size), g)), shape=(g.size, n_c))


def _check_names(asm: Assembly):
    for (a, b) in asm.connections:
        for end in (a, b):
            if end[0] not in asm.parts:
                raise ModelError(asm.source, f"connection {list(a)} – {list(b)} names substructure "
                                             f"{end[0]!r}, which is not defined (have {', '.join(asm.parts)})")
    for s in asm.springs:
        for end in list(s.a) + list(s.b):
            if end[0] not in asm.parts:
                raise ModelError(asm.source, f"spring names substructure {end[0]!r}, which is not defined "
                                             f"(have {', '.join(asm.parts)})")


def check_spring(s: Spring, source: str) -> np.ndarray:
    k = np.atleast_2d(np.asarray(s.k, dtype=float))
    n = len(s.a)
    if len(s.b) != n or n == 0:
        raise ModelError(source, f"spring ends have {len(s.a)} and {len(s.b)} DOF; expected the same number ≥ 1")
    if k.shape == (1, 1) and n > 1:
        k = k[0, 0] * np.eye(n)          # one stiffness on each DOF pair
    if k.shape != (n, n):
        raise ModelError(source, f"spring stiffness is {k.shape[0]}×{k.shape[1]} for {n} DOF pairs; "
                                 f"expected a scalar or {n}×{n}")
    if not np.all(np.isfinite(k)):
        raise ModelError(source, "spring stiffness must be finite (use a connection for a rigid tie)")
    if np.any(np.diag(k) < 0):
        raise ModelError(source, f"negative spring stiffness {np.diag(k).min():g}; expected k ≥ 0")
    if abs(k - k.T).max() > 1e-12 * max(abs(k).max(), 1e-300):
        raise ModelError(source, "joint stiffness matrix is not symmetric")
    if n > 1 and la.eigvalsh(k).min() < -1e-12 * abs(k).max():
        raise ModelError(source, "joint stiffness matrix is not positive semi-definite")
    return k


def _check_kind(s: Spring, parts, source):
    if s.kind not in ("", "torsional", "linear"):
        raise ModelError(source, f"spring kind {s.kind!r} is not 'torsional' or 'linear'")
    if not s.kind:
        return
    want = ROTATIONS if s.kind == "torsional" else TRANSLATIONS
    for name, ref in list(s.a) + list(s.b):
        sub = parts[name].sub
        if sub.dof_map is None:
            continue
        c = int(sub.dof_map[sub.resolve(ref), 1])
        if c not in want:
            raise ModelError(source, f"{s.kind} spring on {name} {sub.label(sub.resolve(ref))}: "
                                     f"component {c} is a {'translation' if c in TRANSLATIONS else 'rotation'}")


def reduce_all(asm: Assembly) -> dict:
    _check_names(asm)
    return {name: reduce(p.sub, p.interface, p.modes, p.cutoff_hz) for name, p in asm.parts.items()}


def _interface_position(red: CBReduced, name, ref, source) -> int:
    row = red.sub.resolve(ref)
    hit = np.flatnonzero(red.interface == row)
    if hit.size == 0:
        raise ModelError(source, f"{name} {red.sub.label(row)} is used in a connection or spring "
                                 "but is not in that substructure's interface list")
    return int(hit[0])


def couple(asm: Assembly, reduced: dict) -> Coupled:
    """Eq. 15 (rigid ties) and Eq. 25 (springs) for any number of substructures."""
    offsets, labels_all, n_all = {}, [], 0
    for name, r in reduced.items():
        offsets[name] = n_all
        labels_all += [(name, "mode", k) for k in range(r.n_modes)]
        labels_all += [(name, "interface", int(row)) for row in r.interface]
        n_all += r.size

    def coord(end):
        name, ref = end
        r = reduced[name]
        return offsets[name] + r.n_modes + _interface_position(r, name, ref, asm.source)

    pairs = [(coord(a), coord(b)) for a, b in asm.connections]
    g = locate(n_all, pairs)
    n_c = int(g.max()) + 1
    L = _boolean(g, n_c)
    Kbd = la.block_diag(*[r.Kr for r in reduced.values()])
    Mbd = la.block_diag(*[r.Mr for r in reduced.values()])
    Kc = np.asarray(L.T @ (L.T @ Kbd).T)
    Mc = np.asarray(L.T @ (L.T @ Mbd).T)
    for s in asm.springs:
        k = check_spring(s, asm.source)
        _check_kind(s, asm.parts, asm.source)
        G = np.zeros((len(s.a), n_c))
        for i, (ea, eb) in enumerate(zip(s.a, s.b)):
            G[i, g[coord(ea)]] += 1.0
            G[i, g[coord(eb)]] -= 1.0
        Kc += G.T @ k @ G
    labels: list[tuple | None] = [None] * n_c
    for i, lab in enumerate(labels_all):
        if labels[g[i]] is None:
            labels[g[i]] = lab
    return Coupled(asm, reduced, offsets, L, 0.5 * (Kc + Kc.T), 0.5 * (Mc + Mc.T), labels)


def count_rigid(omega2: np.ndarray, scale: float) -> int:
    return int(np.count_nonzero(omega2 < RIGID_TOL * max(scale, 1e-300)))


def solve(c: Coupled) -> Coupled:
    """Coupled frequencies and mode shapes (dense, reduced size)."""
    # unit mass diagonal first: translations (m) and rotations (rad) differ
    # by orders of magnitude, and a stiff spring would otherwise cost digits
    w2, Q = scaled_eigh(c.Kc, c.Mc)
    scale = max(la.eigh(r.Kr, r.Mr, eigvals_only=True).max() for r in c.reduced.values())
    c.n_rigid = count_rigid(w2, scale)
    if c.n_rigid and not c.assembly.free:
        raise ModelError(c.assembly.source, f"the assembly is unrestrained ({c.n_rigid} rigid-body "
                                            "mode(s)) but fixed-base results were asked for: add boundary "
                                            "conditions, or set free = true in [assembly]")
    w2[:c.n_rigid] = 0.0
    c.omega2, c.Q = w2, Q
    return c


def synthesize(asm: Assembly) -> Coupled:
    return solve(couple(asm, reduce_all(asm)))


# --- recovery (Eqs. 16, 26) and the full model --------------------------------------------

def physical_numbering(asm: Assembly):
    """Global physical DOF number of every substructure DOF, rigid ties merged."""
    offsets, n_all = {}, 0
    for name, p in asm.parts.items():
        offsets[name] = n_all
        n_all += p.sub.n
    pairs = [(offsets[a[0]] + asm.parts[a[0]].sub.resolve(a[1]), offsets[b[0]] + asm.parts[b[0]].sub.resolve(b[1]))
             for a, b in asm.connections]
    g = locate(n_all, pairs)
    return offsets, g, int(g.max()) + 1


def recovery_matrix(c: Coupled):
    """T (global physical DOF × coupled coordinates): u = T q (Eq. 26)."""
    offsets, g, n_phys = physical_numbering(c.assembly)
    T = np.zeros((n_phys, c.size))
    for name, r in c.reduced.items():
        o = c.offsets[name]
        Ls = c.L[o:o + r.size]                       # q_s = L_s q
        Ts = r.expand(np.asarray(Ls.todense()))      # n_s × n_c
        T[g[offsets[name]:offsets[name] + r.sub.n]] = Ts
    return T, g, offsets


def recover(c: Coupled, Q: np.ndarray | None = None) -> dict:
    """Physical shapes of each substructure, name → (n_s × k)."""
    Q = c.Q if Q is None else Q
    out = {}
    for name, r in c.reduced.items():
        o = c.offsets[name]
        out[name] = r.expand(np.asarray(c.L[o:o + r.size] @ Q))
    return out


def full_model(asm: Assembly):
    """Sparse K, M of the whole structure on the merged physical DOF, springs included."""
    _check_names(asm)
    offsets, g, n_phys = physical_numbering(asm)
    P = _boolean(g, n_phys)
    blocks = [check_matrices(name, p.sub.K, p.sub.M) for name, p in asm.parts.items()]
    K = (P.T @ sp.block_diag([b[0] for b in blocks]) @ P).tolil()
    M = (P.T @ sp.block_diag([b[1] for b in blocks]) @ P).tocsr()
    for s in asm.springs:
        k = check_spring(s, asm.source)
        G = sp.lil_matrix((len(s.a), n_phys))
        for i, (ea, eb) in enumerate(zip(s.a, s.b)):
            G[i, g[offsets[ea[0]] + asm.parts[ea[0]].sub.resolve(ea[1])]] += 1.0
            G[i, g[offsets[eb[0]] + asm.parts[eb[0]].sub.resolve(eb[1])]] -= 1.0
        G = G.tocsr()
        K = K + G.T @ sp.csr_matrix(k) @ G
    return sp.csr_matrix(K), M, g, offsets


def solve_full(asm: Assembly, k: int, shift: float):
    """Lowest k modes of the full model by shift-invert eigsh about ``shift`` (rad²/s²)."""
    K, M, g, offsets = full_model(asm)
    n = K.shape[0]
    if n <= 400:
        w2, V = scaled_eigh(K, M)
        w2, V = w2[:k], V[:, :k]
    else:
        w2, V = spla.eigsh(K, k=min(k, n - 2), M=M, sigma=shift, which="LM")
        o = np.argsort(w2)
        w2, V = w2[o], V[:, o]
    return w2, V, g, offsets
