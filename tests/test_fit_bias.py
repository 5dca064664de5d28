"""The measurement chain must not bias friction and damping: with strong
anti-alias smoothing and noisy sensors a naive per-sample fit pulls Fc low
and C1 high; the product's fit stays within the Table 1 tolerances."""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from identify.conditioning import _hinge_channels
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
    ch, _ = _hinge_channels(rec)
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
