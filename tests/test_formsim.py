"""The independent form-error simulator (identify.formsim): its integrator
against closed-form solutions, its stop and friction laws, its measurement
chain, and that its recordings are ordinary recordings the fit reads."""

import numpy as np
import pytest

from identify import formsim as F
from identify.fit import fit_recording
from identify.hinge import paper_hinge


def _linear(K=100.0, C=0.05, J=1e-3, Fc=0.0, **kw):
    # K1 = K2 = K3, no preload: a linear oscillator (with friction if Fc > 0).
    return F.FormHinge(K1=K, K2=K, K3=K, s1=0.0, s2=0.02, C1=C, Fc=Fc, P=0.0, J=J, **kw)


def test_linear_steady_state_matches_closed_form():
    h = _linear()
    f, a = 30.0, 1.0
    d = F.stepped_sine((f,), (a,), min_duration_s=1.5, settle_s=1.0)
    t = np.linspace(0, d.duration_s - 0.3, 40001)
    q, v, acc, stuck = F.integrate(h, d, t, breaks=d.breaks)
    w = 2 * np.pi * f
    H = 1.0 / (h.K2 - h.J * w * w + 1j * w * h.C1)
    s0 = d.segments[0][2] - (np.ceil(max(0.3, 3 / f) * f) / f)   # start of the drive
    sel = (t > d.segments[0][2]) & (t < d.segments[0][3])
    exact = a * np.imag(H * np.exp(1j * w * (t[sel] - s0)))
    assert np.max(np.abs(q[sel] - exact)) < 1e-4 * np.max(np.abs(exact))
    # The reported acceleration satisfies the equation of motion.
    m = d.vector(t[sel])
    assert np.allclose(h.J * acc[sel] + h.C1 * v[sel] + h.K2 * q[sel], m, atol=1e-6 * a)
    assert not stuck[sel].any()


def test_stiction_holds_until_static_friction_then_slides():
    h = _linear(Fc=0.2, friction="stiction", Fs=0.3)
    # A slow ramp of moment: stuck until |M - K*q| exceeds Fs = 0.3.
    d = F.Drive(vector=lambda t: 0.5 * np.asarray(t), duration_s=1.0, segments=[], breaks=[])
    t = np.linspace(0, 1.0, 2001)
    q, v, a, stuck = F.integrate(h, d, t)
    first_move = t[np.argmax(~stuck)]
    assert first_move == pytest.approx(0.3 / 0.5, abs=2e-3)
    assert np.all(q[t < 0.59] == 0.0)
    # Then stick-slip: each slip starts Fs - Fc above the kinetic level and,
    # lightly damped, overshoots to about twice that before it sticks again.
    levels = np.unique(np.round(q[stuck & (t > 0.5)], 6))
    jumps = np.diff(levels[levels > 0])
    assert len(jumps) >= 1
    jump0 = levels[levels > 0][0]
    assert 0.8 * 2 * (h.Fs - h.Fc) / h.K2 < jump0 < 2 * (h.Fs - h.Fc) / h.K2


def test_break_away_is_not_stepped_over():
    """Stuck, the state does not change and the solver's steps would grow
    past whole drive cycles: a dwell well above Fc must move the hinge in
    every cycle, whatever it did before (here: every level of the paper)."""
    h = F.FormHinge.from_params(paper_hinge())
    d = F.stepped_sine((5.0,), (0.8, 1.067, 1.423), min_duration_s=0.4, settle_s=0.2, rest_s=0.1)
    t = np.arange(int(d.duration_s * 4000)) / 4000
    q = F.integrate(h, d, t, breaks=d.breaks, rtol=1e-6)[0]
    for _, _, ta, tb, f, lev in d.segments:
        for c in range(int((tb - ta) * f)):
            m = (t >= ta + c / f) & (t < ta + (c + 1) / f)
            assert np.ptp(q[m]) > 0.5 * lev / h.K1, (lev, c)


def test_rounded_friction_creeps_and_coulomb_does_not():
    d = F.Drive(vector=lambda t: 0.1 * np.ones_like(np.asarray(t, float)), duration_s=0.5,
                segments=[], breaks=[])
    t = np.linspace(0, 0.5, 501)
    q_c = F.integrate(_linear(C=0.0, Fc=0.2), d, t)[0]
    q_t = F.integrate(_linear(C=0.0, Fc=0.2, friction="tanh", vs=1e-3), d, t)[0]
    assert np.all(q_c == 0.0)               # below Fc: stuck
    assert abs(q_t[-1]) > 1e-5              # a rounded law lets it move


def test_smooth_stop_matches_kink_outside_its_width():
    w = 0.004
    x = np.linspace(-0.01, 0.01, 2001)
    e = F._smooth_excess(x, w)
    assert np.allclose(e[np.abs(x) >= w / 2], np.maximum(x, 0)[np.abs(x) >= w / 2])
    de = np.gradient(e, x)
    assert np.all(np.diff(de) >= -1e-9) and de[0] == pytest.approx(0) and de[-1] == pytest.approx(1)
    # Scalar and vector paths agree.
    assert all(F._smooth_excess(float(xi), w) == pytest.approx(ei) for xi, ei in zip(x[::97], e[::97]))


def test_sigma_delta_chain_is_flat_and_aligned_in_band():
    fs, os_ = 2500.0, 8
    rate = fs * os_
    t = np.arange(int(rate * 2)) / rate
    for f in (5.0, 300.0, 600.0):
        x = np.sin(2 * np.pi * f * t)
        y = F._sigma_delta(x, os_)
        n = len(y)
        ref = x[::os_][:n]
        mid = slice(n // 4, 3 * n // 4)
        gain = np.std(y[mid]) / np.std(ref[mid])
        lag = np.angle(np.sum(y[mid] * np.exp(-2j * np.pi * f * np.arange(n)[mid] / fs))
                       / np.sum(ref[mid] * np.exp(-2j * np.pi * f * np.arange(n)[mid] / fs)))
        assert gain == pytest.approx(1.0, abs=0.03), f
        assert abs(lag) < 1e-3, f


def test_laser_latency_is_documented_as_its_group_delay():
    rate, fc = 40000.0, 3000.0
    t = np.arange(int(rate)) / rate
    f = 20.0
    y, lat = F._laser(np.sin(2 * np.pi * f * t), rate, fc)
    ph = np.angle(np.sum(y[4000:] * np.exp(-2j * np.pi * f * t[4000:])))
    delay = -(ph + np.pi / 2) / (2 * np.pi * f)
    assert delay == pytest.approx(lat, rel=0.02)


def test_recording_reads_like_any_other_and_fit_recovers_the_hinge():
    """Cross-check of two independent simulators: Eq. 3's own form through a
    sigma-delta chain, fitted by the product, gives the hinge back."""
    p = paper_hinge()
    h = F.FormHinge.from_params(p)
    d = F.stepped_sine((15.0, 50.0), (0.8, 1.8, 3.4, 6.0), min_duration_s=0.4)
    rec = F.simulate(h, d, sample_rate_hz=2500.0, chain=F.FormChain(noise_frac=0.0), seed=1)
    assert set(rec.channels) == {"force", "displacement", "acceleration"}
    assert rec.metadata["generator"] == "identify.formsim.simulate"
    assert [s.kind for s in rec.segments].count("sine") == 8
    assert [s.kind for s in rec.segments].count("rest") == 8
    rep = fit_recording(rec, n_boot=0)
    for row in rep.per_frequency:
        for k, tol in (("K2", 0.03), ("K1", 0.03), ("K3", 0.03), ("Fc", 0.05), ("C1", 0.05), ("J", 0.05)):
            assert row.params[k] == pytest.approx(getattr(p, k), rel=tol), (row.label, k)


def test_bad_form_options_are_refused():
    p = paper_hinge()
    with pytest.raises(ValueError, match="friction"):
        F.FormHinge.from_params(p, friction="viscous")
    with pytest.raises(ValueError, match="vs"):
        F.FormHinge.from_params(p, friction="tanh")
