"""The simulated modal-test set-up (rigctl.sim.modal_rig): the structure's
response against its own modal FRF, the hammer's pulse and double hits, the
LDV's point, noise and range."""

import math

import numpy as np
import pytest

from identify.modal.impact import ImpactSettings, cut_record, estimate_frf, find_trigger
from rigctl.sim.modal_rig import HammerConfig, LdvConfig, ModalPhysics, ModalRigConfig


def run(p, seconds, block=4096):
    out = [p.advance(block) for _ in range(int(seconds * p.fs / block) + 1)]
    f = np.concatenate([o["force"] for o in out]) / p.config.force_volts_per_n
    v = np.concatenate([o["velocity"] for o in out]) / p.config.ldv.volts_per_m_s
    return f, v


def w_dofs(p):
    dm = p.model.sub.dof_map
    return [tuple(int(x) for x in dm[i]) for i in np.flatnonzero(dm[:, 1] == 3)]


def test_the_response_is_the_true_structures_modal_frf():
    p = ModalPhysics(ModalRigConfig(ldv=LdvConfig(noise_m_s=0.0)))
    # the true factors differ from the analytical model, so do its frequencies
    assert p.factors.tolist() == [1.2, 0.85, 1.1, 0.95]
    pts = w_dofs(p)
    p.operator_point(reference=pts[7], response=pts[20])
    p.operator_hits(2, 0.1)
    f, v = run(p, 5.3)
    s = ImpactSettings(fs=p.fs, record_s=2.0, pre_trigger_s=0.01, trigger_n=2.0)
    recs, start = [], 0
    for _ in range(2):
        tr = find_trigger(f, s.trigger_n, start)
        recs.append((cut_record(f, tr, s), cut_record(v, tr, s)))
        start = tr + s.n_record
    est = estimate_frf(np.array([r[0] for r in recs]), np.array([r[1] for r in recs]), s, "v")
    om = 2 * np.pi * est.frequency_hz
    i, j = p.response, p.reference
    H = sum(p.phi[i, r] * p.phi[j, r] / (p.omega[r] ** 2 - om ** 2 + 2j * p.zeta[r] * p.omega[r] * om)
            for r in range(len(p.omega)))
    band = (est.frequency_hz > 40) & (est.frequency_hz < 700)
    assert np.max(np.abs(est.H1 - H)[band] / np.abs(H[band])) < 0.01
    assert est.coherence[band].min() > 0.999


def test_hammer_pulse_width_from_tip_stiffness_and_double_hits_on_demand():
    h = HammerConfig(mass_kg=0.2, tip_stiffness_n_m=2e6, peak_scatter=0.0, double_hits=[1])
    assert h.pulse_width_s == pytest.approx(math.pi * math.sqrt(0.1e-6))
    p = ModalPhysics(ModalRigConfig(hammer=h))
    p.operator_hits(2, 0.1)
    f, _ = run(p, 5.5)
    above = f > 0.01 * h.peak_n
    starts = np.flatnonzero(above & ~np.r_[False, above[:-1]])
    # hit 0 single, hit 1 double: three pulses
    assert len(starts) == 3
    width = np.count_nonzero(above[starts[0]:starts[0] + 2000]) / p.fs
    assert width == pytest.approx(h.pulse_width_s, rel=0.05)
    assert (starts[2] - starts[1]) / p.fs == pytest.approx(h.pulse_width_s + h.double_hit_delay_s,
                                                           abs=2 / p.fs)
    assert f[starts[2]:starts[2] + 200].max() == pytest.approx(h.double_hit_fraction * h.peak_n,
                                                               rel=0.02)


def test_ldv_moves_per_point_and_has_noise_and_range():
    p = ModalPhysics(ModalRigConfig(ldv=LdvConfig(noise_m_s=1e-4, range_m_s=0.05)))
    _, v = run(p, 0.5)
    assert np.std(v) == pytest.approx(1e-4, rel=0.05)           # at rest: decoder noise
    pts = w_dofs(p)
    p.operator_point(reference=pts[0], response=pts[-1])
    assert p.response == p.dof(*pts[-1])
    p.operator_hits(1, 0.05)
    _, v = run(p, 1.0)
    assert np.abs(v).max() == pytest.approx(0.05)                # clipped at the range
    with pytest.raises(Exception, match="no DOF"):
        p.operator_point(response=(9999, 3))
    with pytest.raises(ValueError, match="true_factors: unknown parameter"):
        ModalPhysics(ModalRigConfig(true_factors={"wing.K": 1.1}))
