"""The fin on the shaker as one second-order system, for the Newmark stepper.

Coordinates: the reduced fin r (``identify.fin.model.build_model``, the
hinge rotation φ its last), then the shaker's armature x_a [m] and the coil
charge q [C] (so the coil current I = q̇ is a velocity and the whole rig is
second order, which average-acceleration Newmark integrates exactly like
the trapezoidal rule would the first-order circuit):

    M r̈ + C ṙ + K r + e f_h(φ, φ̇) = b F_st               (fin, b = b_tip)
    m_a ẍ_a + c_su ẋ_a + k_su x_a + F_st − Bl q̇ = 0     (armature)
    L q̈ + R q̇ + Bl ẋ_a = V_amp                           (coil)
    F_st = k_st (x_a − bᵀr) + c_st (ẋ_a − bᵀṙ)            (stinger, the force sensor)

Bl q̇ / Bl ẋ_a is a gyroscopic (power-conserving) coupling: C is not
symmetric. With the amplifier off the output relay is open: I = 0 and no
Bl coupling (``C_off``, zero load). At the current limit the amplifier is
a current source: I held at ±I_lim (q̈ = 0, ``C_clamp``) and Bl·I on the
armature (``load_clamp``).

The rig's fin is the model's plus its concealed effects (``FinConfig``):
more modes of B, a linear spring on φ, a discrete damper at a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la

from identify.fin.events import slopes
from identify.fin.geometry import build_fin
from identify.fin.model import FinModel, build_model
from identify.hinge import HingeParams, elastic_force
from identify.structure.coupling import recovery_matrix

from .config import RigConfig
from .fin_config import FinConfig

W = 3      # the w component of a plate node (identify.fin.model.W)


@dataclass
class FinRig:
    model: FinModel          # the rig's fin (with extra_modes_b)
    M: np.ndarray
    C: np.ndarray            # amplifier on
    C_off: np.ndarray        # output relay open
    C_clamp: np.ndarray      # at the current limit: the coil current held (q̈ = 0)
    load_clamp: np.ndarray   # the held current's load vector (Bl on the armature)
    K: np.ndarray
    e: np.ndarray
    load: np.ndarray         # the amplifier voltage's load vector
    tip: np.ndarray          # w_tip = tip @ u
    i_xa: int
    i_q: int
    k_st: float
    c_st: float

    @property
    def n(self) -> int:
        return self.M.shape[0]

    def stinger_force(self, X: np.ndarray) -> np.ndarray:
        """F_st [N] of states X (rows [u, v, a])."""
        n = self.n
        return (self.k_st * (X[:, self.i_xa] - X[:, :n] @ self.tip)
                + self.c_st * (X[:, n + self.i_xa] - X[:, n:2 * n] @ self.tip))


def point_row(model: FinModel, location: str) -> np.ndarray:
    """w of a point on B's tip edge as a row of the recovery (w = row @ r)."""
    fin = build_fin(model.geometry)
    nodes = fin.tip_b
    node = {"tip_leading": nodes[0], "tip_mid": nodes[len(nodes) // 2], "tip_trailing": nodes[-1]}[location]
    _, g, offs = recovery_matrix(model.coupled)
    B = model.coupled.assembly.parts["B"].sub
    return model.T[int(g[offs["B"] + B.resolve([int(node), W])])].copy()


def suspension(model: FinModel, k_hinge: float, f_hz: float) -> np.ndarray:
    """Stiffness that hangs the free fin's three rigid-body modes at f_hz."""
    w2, V = la.eigh(model.K(k_hinge), model.M)
    Vr = V[:, :3]                                  # mass-normalised rigid-body modes
    MV = model.M @ Vr
    return (2 * np.pi * f_hz) ** 2 * (MV @ MV.T)


def build_fin_rig(cfg: RigConfig, hinge: HingeParams) -> FinRig:
    fc: FinConfig = cfg.fin
    model = build_model(fc.modes_a, fc.rig_modes_b, fixed=fc.fixed, zeta=fc.zeta)
    nf = model.n
    Ks, Cs = model.Ks.copy(), model.C.copy()
    if fc.interface_stiffness.enabled:
        Ks += fc.interface_stiffness.stiffness_nm_per_rad * np.outer(model.e, model.e)
    if fc.nonproportional_damping.enabled:
        r = point_row(model, fc.nonproportional_damping.location)
        Cs += fc.nonproportional_damping.damping_n_s_per_m * np.outer(r, r)
    if not fc.fixed:
        Ks += suspension(model, hinge.K2, fc.suspension_hz)
    sh = cfg.shaker
    k_st, c_st = sh.stinger_stiffness_n_per_m, sh.stinger_damping_n_s_per_m
    n = nf + 2
    ia, iq = nf, nf + 1
    b = np.zeros(n)
    b[:nf] = model.b_tip
    xa = np.zeros(n)
    xa[ia] = 1.0
    d = xa - b                                     # stinger elongation x_a − w_tip
    M = np.zeros((n, n))
    M[:nf, :nf] = model.M
    M[ia, ia] = sh.armature_mass_kg
    M[iq, iq] = sh.coil_inductance_h
    K = np.zeros((n, n))
    K[:nf, :nf] = Ks
    K += k_st * np.outer(d, d)
    K[ia, ia] += sh.suspension_stiffness_n_per_m
    C_off = np.zeros((n, n))
    C_off[:nf, :nf] = Cs
    C_off += c_st * np.outer(d, d)
    C_off[ia, ia] += sh.suspension_damping_n_s_per_m
    C_off[iq, iq] = sh.coil_resistance_ohm
    C = C_off.copy()
    Bl = sh.force_factor_n_per_a
    C[ia, iq] = -Bl                                # Lorentz force Bl*I on the armature
    C[iq, ia] = Bl                                 # back-EMF Bl*v in the coil
    # at the limit the amplifier is a current source: I = q̇ is held, no coil
    # equation and no back-EMF; the armature feels Bl*I
    C_clamp = C_off.copy()
    C_clamp[iq, iq] = 0.0
    load_clamp = np.zeros(n)
    load_clamp[ia] = Bl
    e = np.zeros(n)
    e[:nf] = model.e
    load = np.zeros(n)
    load[iq] = 1.0
    return FinRig(model, M, C, C_off, C_clamp, load_clamp, K, e, load, b, ia, iq, k_st, c_st)


def rest_state(rig: FinRig, hinge: HingeParams) -> np.ndarray:
    """[u, v, a] at rest: zero when friction holds the hinge at φ = 0, else the
    static equilibrium of Eq. 3's elastic part (coil charge 0)."""
    n = rig.n
    x = np.zeros(3 * n)
    f0 = float(elastic_force(hinge, 0.0))
    if abs(f0) <= hinge.Fc:
        return x
    mech = [i for i in range(n) if i != rig.i_q]
    Km, em = rig.K[np.ix_(mech, mech)], rig.e[mech]
    # Eq. 3's elastic part is affine per region j: f_el(φ) = k_j φ + d_j;
    # solve each, keep the consistent one (the least inconsistent on a tie at a corner)
    ks, ds = slopes(hinge)
    best = None
    for j in (1, 0, 2):
        u = np.linalg.solve(Km + ks[j] * np.outer(em, em), -em * (ds[j] + hinge.P))
        phi = float(em @ u)
        miss = (max(phi - hinge.s1, 0.0) if j == 0 else max(hinge.s2 - phi, 0.0) if j == 2
                else max(hinge.s1 - phi, phi - hinge.s2, 0.0))
        if best is None or miss < best[0]:
            best = (miss, u)
    assert best is not None
    x[mech] = best[1]
    return x
