"""identify update: the response function method recovers known group
factors of a free–free plate (modal_cases) from its FRFs."""

import numpy as np
import pytest
import scipy.linalg as la

from identify.modal.frf_io import to_measured_set
from identify.modal.rfm import (DirectFRF, ModalFRF, eigen, measured_peaks, natural_frequencies,
                                pick_points, update)
from identify.structure.mac import mac
from modal_cases import TRUE, plate_model, true_frfs, w_rows


def _points(model, meas):
    lam0 = eigen(*model.matrices(np.ones(len(model.parameters))))[0]
    f = meas.freq_hz
    return pick_points(f, natural_frequencies(lam0), measured_peaks(f, meas), model.loss_factor,
                       model.options["points"], model.options["exclude_widths"])


def _run(model, rows, ref, noise=0.0, engine=None, seed=1):
    meas = to_measured_set(true_frfs(model, rows, ref, noise=noise, seed=seed), model.sub)
    return update(model, meas, engine or ModalFRF(), _points(model, meas))


def test_group_matrices_add_up_to_the_plate():
    m = plate_model()
    K = sum(p.matrix for p in m.parameters if p.kind == "K")
    M = sum(p.matrix for p in m.parameters if p.name == "tip.M")
    assert abs(K - m.sub.K).max() <= 1e-12 * abs(m.sub.K).max()
    # the tip's mass is part of the whole mass, nowhere larger
    assert 0 < M.sum() < m.sub.M.sum()


@pytest.mark.parametrize("engine", [ModalFRF, DirectFRF])
def test_complete_noise_free_data_give_exact_factors_in_two_iterations(engine):
    m = plate_model(points=30)
    rows = np.arange(m.sub.n)
    r = _run(m, rows, ref=int(w_rows(m, 0.2)[7]), engine=engine())
    assert r.converged and r.iterations <= 2
    assert np.max(np.abs(r.factors / TRUE - 1)) < 1e-8


def test_twenty_percent_of_dof_one_excitation_noise_free():
    m = plate_model()
    rows = w_rows(m, 0.2)                 # w only, like the paper's LDV: 21 of 105 DOF
    assert rows.size == 21
    r = _run(m, rows, ref=int(rows[7]))
    assert r.converged and r.iterations <= 20
    assert np.max(np.abs(r.factors / TRUE - 1)) < 1e-4


def test_one_percent_noise():
    m = plate_model()
    rows = w_rows(m, 0.2)
    r = _run(m, rows, ref=int(rows[7]), noise=0.01)
    assert r.converged
    assert np.max(np.abs(r.factors / TRUE - 1)) <= 0.01
    lt, pt = la.eigh(*(A.toarray() for A in m.matrices(TRUE)))
    lu, pu = la.eigh(*(A.toarray() for A in m.matrices(r.factors)))
    band = (lt > (2 * np.pi * 20) ** 2) & (lt < (2 * np.pi * 700) ** 2)     # elastic modes in the measured band
    ft, fu = natural_frequencies(lt[band]), natural_frequencies(lu[band])
    assert ft.size >= 6
    assert np.max(np.abs(fu / ft - 1)) <= 0.005
    assert np.min(np.diag(mac(pt[:, band], pu[:, band]))) >= 0.98
    # the stated uncertainty is a real number per parameter
    assert np.all(np.isfinite(r.uncertainty)) and np.all(r.uncertainty > 0)


def test_tikhonov_with_the_l_curve_also_converges():
    m = plate_model(points=30, extra='regularisation = "tikhonov"\nrule = "lcurve"')
    rows = w_rows(m, 0.2)
    r = _run(m, rows, ref=int(rows[7]))
    assert r.converged
    assert np.max(np.abs(r.factors / TRUE - 1)) < 1e-4


def test_points_avoid_both_sets_of_resonances():
    f = np.linspace(10, 500, 491)
    idx = pick_points(f, [100.0, 300.0], [110.0], 0.01, 1000, 3.0)
    chosen = f[idx]
    for fr in (100.0, 300.0, 110.0):
        assert np.all(np.abs(chosen - fr) > 0.03 * fr)
    assert chosen.size > 400
    assert pick_points(f, [100.0], [110.0], 0.01, 20, 3.0).size == 20
