"""Impact processing (identify.modal.impact): H1/H2/coherence by pyFRF on a
single-DOF oscillator whose response scipy computes exactly, trigger with
pre-trigger, and the hit checks (double hit, overload) with their reasons."""

import re

import numpy as np
import pytest
from scipy import signal

from identify.modal.impact import ImpactSettings, check_hit, cut_record, estimate_frf, find_trigger

M, FN, ZETA = 0.5, 80.0, 0.02
K = M * (2 * np.pi * FN) ** 2
C = 2 * ZETA * np.sqrt(K * M)
FS = 16384.0   # lsim interpolates the force linearly: its error (ω·dt)²/12 is 0.1 % at 300 Hz


def half_sine(n, t0, width, peak):
    t = np.arange(n) / FS
    f = np.where((t >= t0) & (t < t0 + width), peak * np.sin(np.pi * (t - t0) / width), 0.0)
    return f


def velocity(force):
    # x'' = (F - c x' - k x)/m ; output x'
    sys = signal.StateSpace([[0, 1], [-K / M, -C / M]], [[0], [1 / M]], [[0, 1]], [[0]])
    t = np.arange(len(force)) / FS
    _, y, _ = signal.lsim(sys, force, t)
    return y


def analytical(f):
    w = 2 * np.pi * f
    return 1.0 / (K - M * w ** 2 + 1j * C * w)


def test_h1_of_a_noise_free_oscillator_matches_the_analytical_frf():
    s = ImpactSettings(fs=FS, record_s=2.0, pre_trigger_s=0.01, trigger_n=2.0,
                       force_window_s=0.01)
    n = int(3.0 * FS)
    forces, vels = [], []
    for k, peak in enumerate([80.0, 120.0, 95.0]):
        f = half_sine(n, 0.2 + 0.01 * k, 1.0e-3, peak)
        v = velocity(f)
        trig = find_trigger(f, s.trigger_n)
        assert trig is not None and abs(trig / FS - (0.2 + 0.01 * k)) < 2 / FS
        fr, vr = cut_record(f, trig, s), cut_record(v, trig, s)
        assert check_hit(fr, vr, s).accepted
        forces.append(fr)
        vels.append(vr)
    est = estimate_frf(np.array(forces), np.array(vels), s, "v", "receptance")
    assert est.averages == 3
    band = (est.frequency_hz > 5) & (est.frequency_hz < 300)
    away = band & (np.abs(est.frequency_hz - FN) > 10 * ZETA * FN)
    ref = analytical(est.frequency_hz)
    err = np.abs(est.H1 - ref) / np.abs(ref)
    assert err[away].max() < 0.005
    assert np.abs(est.H2 - ref)[away].max() / np.abs(ref[away]).min() < 0.05
    assert est.coherence[band].min() > 0.99
    # mobility is the same estimate times i·omega
    mob = estimate_frf(np.array(forces), np.array(vels), s, "v", "mobility")
    w = 2 * np.pi * est.frequency_hz
    np.testing.assert_allclose(mob.H1[band], (1j * w * est.H1)[band], rtol=1e-9)


def test_a_double_hit_is_rejected_with_the_reason():
    s = ImpactSettings(fs=FS, record_s=1.0, trigger_n=2.0)
    n = int(1.5 * FS)
    f = half_sine(n, 0.1, 1.0e-3, 100.0) + half_sine(n, 0.1045, 1.0e-3, 30.0)
    v = velocity(f)
    trig = find_trigger(f, s.trigger_n)
    res = check_hit(cut_record(f, trig, s), cut_record(v, trig, s), s)
    assert not res.accepted
    assert res.reason.startswith("double hit: a second impact 4.")
    assert "30 % of" in res.reason and abs(res.peak_n - 100.0) < 1.0
    # the same hit alone is accepted
    f1 = half_sine(n, 0.1, 1.0e-3, 100.0)
    assert check_hit(cut_record(f1, trig, s), cut_record(velocity(f1), trig, s), s).accepted


def test_overloads_are_rejected_with_the_reason():
    s = ImpactSettings(fs=FS, record_s=1.0, trigger_n=2.0, force_overload_n=200.0,
                       response_overload=1e-3)
    n = int(1.5 * FS)
    f = half_sine(n, 0.1, 1.0e-3, 250.0)
    trig = find_trigger(f, s.trigger_n)
    res = check_hit(cut_record(f, trig, s), np.zeros(s.n_record), s)
    assert not res.accepted and re.fullmatch(r"force overload: peak 24\d\.?\d* N >= 200 N", res.reason)
    f = half_sine(n, 0.1, 1.0e-3, 100.0)
    res = check_hit(cut_record(f, trig, s), cut_record(velocity(f), trig, s), s)
    assert not res.accepted and res.reason.startswith("response overload: peak ")


def test_a_record_that_does_not_fit_is_not_cut_and_bad_shapes_are_refused():
    s = ImpactSettings(fs=FS, record_s=1.0, pre_trigger_s=0.01)
    assert cut_record(np.zeros(100), 10, s) is None          # before the start
    assert find_trigger(np.zeros(100), 1.0) is None
    with pytest.raises(ValueError, match="same"):
        estimate_frf(np.zeros((2, 100)), np.zeros((3, 100)), s)
