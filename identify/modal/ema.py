"""Modal parameters from measured FRFs by sdypy-EMA (LSCF poles, LSFD
constants), with the stabilisation diagram.

The approximate natural frequencies that pick the stable poles are the peaks
of Σ|H| (rfm.measured_peaks); LSCF is run on the receptances of the measured
column with the most rows, in the band of the measurement.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from dataclasses import dataclass

import numpy as np

from ..figures import save_figure


@dataclass
class EMAResult:
    freq_hz: np.ndarray        # (n_modes,)
    damping: np.ndarray        # damping ratios
    shapes: np.ndarray         # (n_rows, n_modes) real (normal) mode shapes at the measured rows
    rows: np.ndarray
    stable: tuple              # (fn (2N, N), stable mask) for the stabilisation diagram
    model_order: int
    band_hz: tuple


def identify_modes(freq_hz, H, approx_hz, lower=None, upper=None, order=None) -> EMAResult:
    import sdypy.EMA as EMA
    from sdypy.EMA import stabilization
    f = np.asarray(freq_hz, float)
    ok = np.all(np.isfinite(H), axis=0) & (f > 0)
    f, H = f[ok], H[:, ok]
    lower = float(f.min() if lower is None else lower)
    upper = float(f.max() if upper is None else upper)
    approx = np.asarray([a for a in approx_hz if lower < a < upper])
    order = order or int(min(60, max(20, 6 * approx.size)))
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), \
            contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        m = EMA.Model(frf=H, freq=f, lower=lower, upper=upper, pol_order_high=order, frf_form="receptance")
        m.get_poles(method="lscf", show_progress=False)
        if approx.size == 0:
            return EMAResult(np.zeros(0), np.zeros(0), np.zeros((H.shape[0], 0)), np.arange(H.shape[0]),
                             (np.zeros((0, 0)), np.zeros((0, 0), bool)), order, (lower, upper))
        m.select_closest_poles(list(approx), f_window=max(4.0, 0.05 * float(approx.min())))
        m.get_constants(method="lsfd")
        shapes = np.real(m.normal_mode())
        fn, xi, tfn, txi = stabilization._stabilization(m.all_poles, m.n_bands * order if hasattr(m, "n_bands")
                                                        else order, err_fn=0.001, err_xi=0.05)
    stable = (tfn > 0) & (txi > 0) & (xi > 0)
    return EMAResult(np.asarray(m.nat_freq, float), np.asarray(m.nat_xi, float), shapes, np.arange(H.shape[0]),
                     (fn, stable), order, (lower, upper))


def stabilisation_figure(res: EMAResult, freq_hz, H, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fn, stable = res.stable
    fig, a = plt.subplots(figsize=(8, 4.5))
    orders = np.broadcast_to(np.arange(fn.shape[1])[None, :], fn.shape)
    lo, hi = res.band_hz
    inband = (fn > lo) & (fn < hi)
    a.plot(fn[inband & ~stable], orders[inband & ~stable], ".", ms=2, color="0.6", label="pole")
    a.plot(fn[inband & stable], orders[inband & stable], "o", ms=3, mfc="none", color="tab:red",
           label="stable in frequency and damping")
    for k, fr in enumerate(res.freq_hz):
        a.axvline(fr, color="tab:blue", lw=0.6, ls="--", label="selected" if k == 0 else None)
    a.set_xlabel("frequency [Hz]")
    a.set_ylabel("model order")
    a.set_xlim(lo, hi)
    b = a.twinx()
    f = np.asarray(freq_hz)
    s = np.nansum(np.abs(H), axis=0)
    b.semilogy(f, s, color="k", lw=0.8)
    b.set_ylabel("Σ |H| [m/N]")
    a.legend(fontsize=8, loc="upper left")
    a.set_title("stabilisation diagram (sdypy-EMA LSCF)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110, make_parents=False)
