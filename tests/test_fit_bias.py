"""The measurement chain must not bias friction and damping: with strong
anti-alias smoothing and noisy sensors a naive per-sample fit pulls Fc low
and C1 high; the product's fit stays within the Table 1 tolerances."""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from identify.conditioning import hinge_channels
from identify.fit import fit_recording
from identify.hinge import TABLE1, paper_hinge, stiffness_basis
from identify.synthetic import SensorChain, make_stepped_sine


@pytest.fixture(scope="module")
def hard_recording():
    return make_stepped_sine(params=paper_hinge, frequencies_hz=(15.0, 30.0),
                             chain=SensorChain(noise_frac=0.05, aa_cutoff_frac=0.2), seed=11)


def naive_fit(rec, f0, truth):
    """What a straightforward restoring-force fit does: Savitzky-Golay rate
    from the laser, sign of that rate, every sample, true break points."""
    ch, _ = hinge_channels(rec)
    fs = rec.sample_rate_hz
    sel = np.zeros(rec.n_samples, bool)
    for s in rec.segments:
        if s.kind == "sine" and abs(s.frequency_hz - f0) < 0.5:
            sel[s.slice()] = True
    q = ch["angle"]
    qd = savgol_filter(q, 21, 3, deriv=1, delta=1 / fs)
    qdd = ch["angular_acceleration"]
    a, b, c = stiffness_basis(q, truth["s1"], truth["s2"])
    X = np.column_stack([qdd, np.ones_like(q), qd, np.sign(qd), a, b, c])[sel]
    theta = np.linalg.lstsq(X, ch["moment"][sel], rcond=None)[0]
    return {"C1": theta[2], "Fc": theta[3]}


def test_naive_fit_is_biased_and_ours_is_not(hard_recording):
    rep = fit_recording(hard_recording, n_boot=0)
    for row in rep.per_frequency:
        f0 = round(row.frequency_hz)
        truth = TABLE1[f0]
        naive = naive_fit(hard_recording, f0, truth)
        # The naive estimate shows the bias the issue describes...
        assert naive["Fc"] < 0.85 * truth["Fc"], naive
        assert naive["C1"] > truth["C1"], naive
        # ...and ours does not.
        assert row.params["Fc"] == pytest.approx(truth["Fc"], rel=0.10)
        assert row.params["C1"] == pytest.approx(truth["C1"], rel=0.20)


# --- Per-frequency bias on noise-free constant hinges (issue 9) ---------------

from identify import formsim  # noqa: E402
from identify.trends import frequency_trends  # noqa: E402

FREQS = (5.0, 15.0, 30.0, 50.0)
LEVELS = (0.8, 1.8, 3.4, 6.0)


def _form(noise, seed=0):
    # The independent simulator (solve_ivp with events, sigma-delta chain) at
    # 2.5 kS/s, where the harmonics of the friction jumps reach the band edge.
    d = formsim.stepped_sine(FREQS, LEVELS, min_duration_s=0.3)
    return formsim.simulate(formsim.FormHinge.from_params(paper_hinge()), d, sample_rate_hz=2500.0,
                            chain=formsim.FormChain(noise_frac=noise), seed=seed, rtol=1e-6)


@pytest.fixture(scope="module")
def clean_recordings():
    own = make_stepped_sine(params=paper_hinge(), levels=LEVELS, min_duration_s=0.5,
                            chain=SensorChain(noise_frac=0.0))
    return {"own": own, "form": _form(0.0)}


@pytest.mark.parametrize("sim", ["own", "form"])
def test_per_frequency_c1_and_j_unbiased_at_every_frequency(clean_recordings, sim):
    """A constant hinge gives the same C1 and J at every frequency: C1 within
    3 % and J within 2 % of the truth (the fit's band stays where the
    recording's anti-alias chain is flat; at 0.4 fs the 15 Hz row of the
    independent simulator came out C1 +2.1 %, J -2.2 %)."""
    p = paper_hinge()
    rep = fit_recording(clean_recordings[sim], n_boot=0)
    assert [round(r.frequency_hz) for r in rep.per_frequency] == [5, 15, 30, 50]
    for row in rep.per_frequency:
        assert row.params["C1"] == pytest.approx(p.C1, rel=0.03), (sim, row.label)
        assert row.params["J"] == pytest.approx(p.J, rel=0.02), (sim, row.label)
        assert row.params["Fc"] == pytest.approx(p.Fc, rel=0.03), (sim, row.label)


@pytest.mark.parametrize("sim", ["own", "form"])
def test_no_c1_trend_on_a_constant_hinge(clean_recordings, sim):
    """Noise-free, the bootstrap's standard errors shrink to nothing, so the
    exponent itself must be negligible: C1 changing by less than 1.2 % per
    decade of frequency, and no physics named."""
    tr = frequency_trends(clean_recordings[sim], n_boot=10)
    assert abs(tr["exponent"]) < 0.005, tr
    assert tr["indicates"] is None, tr


def test_c1_trend_within_two_standard_errors_on_noisy_independent_sim():
    tr = frequency_trends(_form(0.01, seed=3), n_boot=20)
    assert abs(tr["exponent"]) <= 2 * tr["exponent_stderr"], tr
    assert tr["indicates"] is None, tr
