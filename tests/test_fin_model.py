"""The coupled fin (identify/fin): meshes, linear cases, Newmark with events."""

import numpy as np
import pytest

from identify.fin.geometry import build_fin, describe
from identify.fin.model import build_model
from identify.fin.newmark import simulate
from identify.fin.reference import reference
from identify.hinge import TABLE1_AVERAGE, HingeParams


@pytest.fixture(scope="module")
def fixed():
    return build_model(fixed=True)


def test_meshes_have_the_papers_dof_and_element_types():
    d = describe()
    assert d["A"]["dof"] == 105 and d["A"]["trias"] > 0 and d["A"]["quads"] > 0
    assert d["B"]["dof"] == 99 and "trias" not in d["B"]
    m = build_fin()
    assert len(m.hinge_a) == len(m.hinge_b) == 11
    assert np.allclose(m.A.coords[np.searchsorted(m.A.node_ids, m.hinge_a), :2],
                       m.B.coords[np.searchsorted(m.B.node_ids, m.hinge_b), :2])


def test_default_reduction_is_one_mode_of_a_and_six_of_b(fixed):
    assert fixed.modes_a == 1 and fixed.modes_b == 6
    assert fixed.n <= 50
    assert fixed.coupled.reduced["A"].n_modes == 1 and fixed.coupled.reduced["B"].n_modes == 6


def test_fixed_first_frequency_follows_the_hinge_stiffness(fixed):
    f = {k: fixed.frequencies_hz(TABLE1_AVERAGE[k], 1)[0] for k in ("K1", "K2", "K3")}
    # the in-gap mode is the upper wing turning on K2 (geometry chosen for Table 4's 61.4 Hz)
    assert f["K2"] == pytest.approx(61.4, rel=0.03)
    assert f["K2"] < f["K1"] < f["K3"]
    # stiff hinge: the wing's own flexibility lowers the rigid-rotation estimate sqrt(K/J)
    J = TABLE1_AVERAGE["K2"] / (2 * np.pi * f["K2"]) ** 2
    assert f["K1"] < np.sqrt(TABLE1_AVERAGE["K1"] / J) / (2 * np.pi)


def test_free_fin_has_three_rigid_modes_and_a_mechanism_without_hinge():
    m = build_model(fixed=False)
    import scipy.linalg as la
    w2 = la.eigh(m.K(0.0), m.M, eigvals_only=True)
    assert np.sum(np.abs(w2) < 1e-3 * w2[4]) == 4          # 3 rigid + free hinge
    w2 = la.eigh(m.K(TABLE1_AVERAGE["K1"]), m.M, eigvals_only=True)
    assert np.sum(np.abs(w2) < 1e-3 * w2[3]) == 3


def _linear_hinge(k=61.22, C1=0.05):
    # equal slopes: P = k s1 puts the equilibrium at φ = 0
    return HingeParams(K1=k, K2=k, K3=k, s1=-0.0048, s2=0.0194, C1=C1, Fc=0.0, P=k * -0.0048)


def test_linear_limit_reproduces_the_frf_at_20_frequencies(fixed):
    hp = _linear_hinge()
    C = fixed.C + hp.C1 * np.outer(fixed.e, fixed.e)
    h, T = 2e-5, 0.25
    errs = []
    for f in np.geomspace(12.0, 390.0, 20):
        w = 2 * np.pi * f
        H = fixed.b_tip @ np.linalg.solve(fixed.K(hp.K1) - w * w * fixed.M + 1j * w * C, fixed.b_tip)
        r = simulate(fixed, hp, lambda t: np.sin(w * t), h, int(T / h))
        sel = r.t >= r.t[-1] - np.floor(0.1 * f) / f - 1e-12
        Hest = 2j * np.mean(r.y[sel, 0] * np.exp(-1j * w * r.t[sel]))
        errs.append(abs(Hest / H - 1))
    assert max(errs) < 1e-3, errs


def test_energy_is_conserved_undamped_linear():
    m = build_model(fixed=True, zeta=0.0)
    hp = _linear_hinge(C1=0.0)
    n = m.n
    x0 = np.zeros(3 * n)
    x0[n - 1] = 0.01                                     # φ displaced, at rest
    K = m.K(hp.K1)
    x0[2 * n:] = np.linalg.solve(m.M, -K @ x0[:n])
    r = simulate(m, hp, lambda t: 0.0 * t, 2e-5, 10_000, x0=x0, outputs=np.eye(n))
    E0 = 0.5 * x0[:n] @ K @ x0[:n]
    u, v = r.x[:n], r.x[n:2 * n]
    E1 = 0.5 * u @ K @ u + 0.5 * v @ m.M @ v
    assert abs(E1 / E0 - 1) < 1e-6
    assert np.ptp(r.phi) > 0.015                         # it did oscillate


def test_free_play_steady_state_matches_solve_ivp_with_events(fixed):
    hp = HingeParams(**{**TABLE1_AVERAGE, "Fc": 0.0, "C1": 0.05, "J": 0.0})
    w = 2 * np.pi * 40.0
    force = lambda t: 15.0 * np.sin(w * t)
    T, h = 0.2, 1e-5
    r = simulate(fixed, hp, force, h, int(T / h))
    assert r.events > 10                                 # it crosses the break points
    te = r.t[::20]
    tr, Y, ne = reference(fixed, hp, force, T, te, rtol=1e-9, atol=1e-13)
    sel, selr = r.t >= T - 0.05, tr >= T - 0.05
    a_nm, a_ref = np.ptp(r.phi[sel]), np.ptp(Y[fixed.n - 1, selr])
    assert a_nm == pytest.approx(a_ref, rel=5e-3)
    assert ne > 10


def test_base_acceleration_load_matches_the_full_model_statically(fixed):
    from identify.structure.coupling import full_model
    from identify.fin.geometry import build_fin
    from identify.fin.model import hinge_transform, TX, W
    k = TABLE1_AVERAGE["K1"]
    # reduced: static relative deflection of the tip under 1 m/s² of base acceleration
    u_red = np.linalg.solve(fixed.K(k), fixed.base_load())
    tip_red = fixed.b_tip @ u_red
    # full FE model, same hinge: K u = −M ι
    asm = fixed.coupled.assembly
    K, M, g, offs = full_model(asm)
    fin = build_fin()
    gb = lambda name, nd, c: int(g[offs[name] + asm.parts[name].sub.resolve([int(nd), c])])
    P, _ = hinge_transform(K.shape[0], [gb("A", n, TX) for n in fin.hinge_a], [gb("B", n, TX) for n in fin.hinge_b])
    iota = np.zeros(K.shape[0])
    for name, p in asm.parts.items():
        iota[g[offs[name] + np.flatnonzero(p.sub.dof_map[:, 1] == W)]] = 1.0
    Kf = P.T @ (K @ P)
    Kf[-1, -1] += k
    u_full = P @ np.linalg.solve(Kf, -(P.T @ (M @ iota)))
    tip_node = int(fin.tip_b[len(fin.tip_b) // 2])
    tip_full = u_full[gb("B", tip_node, W)]
    assert tip_red < 0 and tip_red == pytest.approx(tip_full, rel=0.02)
    # a tip force gives the same deflection through the same model (reciprocity): b_tip is the tip row of T
    assert fixed.b_tip @ np.linalg.solve(fixed.K(k), fixed.b_tip) > 0
