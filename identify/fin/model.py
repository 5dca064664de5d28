"""The coupled fin: Craig–Bampton substructures A and B joined along the
hinge line (Fig. 15), with the hinge rotation as one coordinate of the
reduced model.

Along the hinge line w and θy are tied rigidly node by node (Eq. 22). The
rotation about the hinge axis, θx, is free across it except through the
hinge: every B hinge node turns by θx_A + φ, with one hinge rotation φ
(the pin does not twist), so the reduced coordinates are those of the
rigid coupling with B's hinge θx replaced by φ. The hinge moment of Eq. 3
acts on φ: M r̈ + C ṙ + K_s r + e f_h(φ, φ̇) = b F(t), φ = eᵀ r.
A linear case K1, K2 or K3 puts k e eᵀ into K (Eqs. 23–25 with one spring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la

from ..hinge import HingeParams
from ..structure.coupling import Assembly, Coupled, Part, couple, recovery_matrix
from .geometry import FinGeometry, build_fin

W, TX, TY = 3, 4, 5


@dataclass
class FinModel:
    M: np.ndarray
    Ks: np.ndarray               # structure only, no hinge spring
    C: np.ndarray                # structural damping (stiffness-proportional)
    e: np.ndarray                # φ = e @ r
    b_tip: np.ndarray            # w_tip = b_tip @ r, tip force enters as b_tip * F
    T: np.ndarray                # physical DOF (global numbering of the couple) × reduced
    labels: list
    fixed: bool
    modes_a: int
    modes_b: int
    coupled: Coupled
    geometry: FinGeometry
    zeta: float

    @property
    def n(self) -> int:
        return self.M.shape[0]

    def base_load(self) -> np.ndarray:
        """Load vector of a base acceleration along w (A clamped): in
        coordinates relative to the moving base, M_red r̈ + … = −Tᵀ M ι ẅ_b
        with ι the rigid w translation of the physical DOF (the consistent
        projection of the inertia load; the CB basis does not hold ι
        itself, its constraint modes being built with the root fixed).
        Use ``load=model.base_load()`` and ``force=ẅ_b(t)``; the tip's
        absolute acceleration is the relative one plus ẅ_b."""
        from ..structure.coupling import full_model
        if not self.fixed:
            raise ValueError("base excitation needs the clamped fin (fixed=True)")
        _, Mp, g, offs = full_model(self.coupled.assembly)
        iota = np.zeros(Mp.shape[0])
        for name, p in self.coupled.assembly.parts.items():
            assert p.sub.dof_map is not None  # built from fin meshes, which have one
            rows = np.flatnonzero(p.sub.dof_map[:, 1] == W)
            iota[g[offs[name] + rows]] = 1.0
        return -(self.T.T @ (Mp @ iota))

    def K(self, k_hinge: float) -> np.ndarray:
        return self.Ks + k_hinge * np.outer(self.e, self.e)

    def frequencies_hz(self, k_hinge: float, n: int | None = None, shapes=False):
        w2, V = la.eigh(self.K(k_hinge), self.M)
        f = np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi)
        if not self.fixed:
            f, V = f[3:], V[:, 3:]         # the free fin's three rigid-body modes (w, θx, θy)
        if n is not None:
            f, V = f[:n], V[:, :n]
        return (f, V) if shapes else f


def build_model(modes_a: int = 1, modes_b: int = 6, fixed: bool = True,
                g: FinGeometry = FinGeometry(), zeta: float = 0.005) -> FinModel:
    """Reduced model of the fin, A clamped at its root if ``fixed``.

    ``zeta``: damping ratio of the structure at its own first hinge-clamped
    frequency (stiffness-proportional, C = β K_s); the hinge adds C1 on φ.
    """
    m = build_fin(g)
    A = m.A
    assert A.dof_map is not None  # a plate mesh has one
    if fixed:
        A = A.restrained(np.flatnonzero(np.isin(A.dof_map[:, 0], m.root_a)))
    iface_a = [[int(n), c] for n in m.hinge_a for c in (W, TX, TY)]
    iface_b = [[int(n), c] for n in m.hinge_b for c in (W, TX, TY)]
    conns = [(("A", [int(a), c]), ("B", [int(b), c])) for a, b in zip(m.hinge_a, m.hinge_b) for c in (W, TY)]
    asm = Assembly({"A": Part(A, iface_a, modes_a), "B": Part(m.B, iface_b, modes_b)}, conns,
                   free=not fixed, source="fin")
    from ..structure.coupling import reduce_all
    c = couple(asm, reduce_all(asm))
    g_all = c.L.indices                           # coupled index of each stacked coordinate
    red = c.reduced

    def idx(name, node, comp):
        r = red[name]
        row = r.sub.resolve([int(node), comp])
        pos = int(np.flatnonzero(r.interface == row)[0])
        return int(g_all[c.offsets[name] + r.n_modes + pos])

    tx_a = [idx("A", n, TX) for n in m.hinge_a]
    tx_b = [idx("B", n, TX) for n in m.hinge_b]
    P, keep = hinge_transform(c.size, tx_a, tx_b)
    nr = P.shape[1]
    M = P.T @ c.Mc @ P
    Ks = P.T @ c.Kc @ P
    M, Ks = 0.5 * (M + M.T), 0.5 * (Ks + Ks.T)
    e = np.zeros(nr)
    e[-1] = 1.0
    Tphys, gphys, offs = recovery_matrix(c)
    T = Tphys @ P
    # tip: B's tip edge, mid-chord node, w
    tip_node = int(m.tip_b[len(m.tip_b) // 2])
    row_tip = int(gphys[offs["B"] + m.B.resolve([tip_node, W])])
    b_tip = T[row_tip].copy()
    # β from the structure with the hinge locked stiff (its own bending modes)
    w2 = la.eigh(Ks + 1e3 * np.outer(e, e) * np.abs(np.diag(Ks)).max(), M, eigvals_only=True)
    w_ref = np.sqrt(w2[3 if not fixed else 0])
    C = (2 * zeta / w_ref) * Ks
    labels = [c.labels[k] for k in keep] + [("hinge", "phi", 0)]
    return FinModel(M, Ks, C, e, b_tip, T, labels, fixed, modes_a, modes_b, c, g, zeta)


def hinge_transform(n: int, tx_a, tx_b):
    """q = P r: B's hinge-line θx replaced by θx_A + φ, φ the last of r."""
    drop = set(tx_b)
    keep = [i for i in range(n) if i not in drop]
    nr = len(keep) + 1
    P = np.zeros((n, nr))
    P[keep, np.arange(len(keep))] = 1.0
    col = {k: j for j, k in enumerate(keep)}
    for ia, ib in zip(tx_a, tx_b):
        P[ib, col[ia]] = 1.0
        P[ib, nr - 1] = 1.0
    return P, keep


def full_modes(model: FinModel, k_hinge: float, n: int):
    """The unreduced FE model with the same hinge (one rotation φ on the
    hinge line, spring k_hinge): frequencies [Hz] and w-DOF shapes, with
    the matching w rows of the reduced model's recovery, for the MAC."""
    from ..structure.coupling import full_model
    asm = model.coupled.assembly
    K, M, g, offs = full_model(asm)
    parts = asm.parts
    gb = lambda name, node, comp: int(g[offs[name] + parts[name].sub.resolve([int(node), comp])])
    fin = build_fin(model.geometry)
    tx_a = [gb("A", nd, TX) for nd in fin.hinge_a]
    tx_b = [gb("B", nd, TX) for nd in fin.hinge_b]
    P, _ = hinge_transform(K.shape[0], tx_a, tx_b)
    Kf = P.T @ (K @ P)
    Mf = P.T @ (M @ P)
    Kf[-1, -1] += k_hinge
    w2, V = la.eigh(0.5 * (Kf + Kf.T), 0.5 * (Mf + Mf.T))
    f = np.sqrt(np.maximum(w2, 0)) / (2 * np.pi)
    U = P @ V
    if not model.fixed:
        f, U = f[3:], U[:, 3:]
    wrows = []
    for name, p in parts.items():
        sub = p.sub
        wrows += [int(g[offs[name] + r]) for r in np.flatnonzero(sub.dof_map[:, 1] == W)]
    wrows = sorted(set(wrows))
    return f[:n], U[wrows, :n], wrows


def hinge_force(p: HingeParams, phi, dphi):
    from ..hinge import restoring_force
    return restoring_force(p, phi, dphi)
