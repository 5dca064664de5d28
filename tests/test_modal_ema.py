"""Modal parameters by sdypy-EMA from the plate's FRFs with 1 % noise."""

import numpy as np

from identify.modal.ema import identify_modes
from identify.modal.frf_io import to_measured_set
from identify.modal.rfm import eigen, measured_peaks, natural_frequencies
from identify.structure.mac import mac
from modal_cases import TRUE, plate_model, true_frfs, w_rows


def test_lscf_frequencies_damping_and_shapes():
    m = plate_model()
    rows = w_rows(m, 0.2)
    meas = to_measured_set(true_frfs(m, rows, int(rows[7]), noise=0.01), m.sub)
    res = identify_modes(meas.freq_hz, meas.columns[0].H, measured_peaks(meas.freq_hz, meas))
    lam, phi, _ = eigen(*m.matrices(TRUE))
    ft = natural_frequencies(lam)
    assert res.freq_hz.size >= 5
    for k, f in enumerate(res.freq_hz):
        j = int(np.argmin(np.abs(ft - f)))
        assert abs(f / ft[j] - 1) < 0.005
        # hysteretic loss factor η = 0.01 ↔ viscous damping ratio η/2 at resonance
        assert abs(res.damping[k] / 0.005 - 1) < 0.1
        assert mac(phi[rows, j], res.shapes[:, k])[0, 0] > 0.95
    fn, stable = res.stable
    assert stable.sum() > 5 * res.freq_hz.size
