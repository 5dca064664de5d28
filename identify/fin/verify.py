"""The verification runs of section IV on the reduced fin: the linear
tables (Tables 3–4) with the MAC against the unreduced FE model, random
excitation at several levels (Fig. 17), stepped-sine sweeps up and down
(Fig. 2) and the 40 Hz tip sine against a "recorded" response (Fig. 18).
Every run returns a JSON-ready dict; figures are written by verify_plots.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from ..hinge import HingeParams
from ..structure.mac import mac
from .model import FinModel, full_modes
from .newmark import simulate

#: the paper's Table 3 (free–free, Hz): K1, K2, K3 synthesis and the measured (mode 1 not measured)
PAPER_TABLE3 = {"K1": [329.5, 1283.0, 1457.3, 2788.3, 3415.7, 3735.5],
                "K2": [106.2, 1255.7, 1435.1, 2785.6, 3414.2, 3721.9],
                "K3": [300.7, 1279.5, 1453.8, 2787.9, 3415.5, 3733.7],
                "measured": [None, 1265.0, 1545.0, 2625.0, 3273.0, 3753.0]}
#: Table 4 (A clamped): first frequency per linear case, and the measured against input level [rad/s²]
PAPER_TABLE4 = {"K1": 154.8, "K2": 61.4, "K3": 146.4,
                "measured": [[3.1, 145.0], [50.7, 70.1], [266.0, 91.4]]}


#: a reduction counts as converged when every compared frequency is this close to the full FE model's
CONVERGED_PERCENT = 1.0


def converged_free(modes_a: int, modes_b: int, hinge: HingeParams, n_modes=6, max_modes_a=12,
                   tol_percent=CONVERGED_PERCENT) -> FinModel:
    """The free–free fin with A modes added, from ``modes_a`` on, until the
    first ``n_modes`` frequencies of every linear case are within
    ``tol_percent`` of the unreduced FE model's.

    The paper's 1 mode of A is enough with A clamped, but with A free its
    own bending takes part in modes 3–5, which one fixed-interface mode of A
    cannot represent (our fin: 15–23 % high, MAC 0.77–0.84)."""
    from .model import build_model
    for ma in range(modes_a, max_modes_a + 1):
        m = build_model(ma, modes_b, fixed=False)
        worst = max(_worst_error(m, getattr(hinge, k), n_modes) for k in ("K1", "K2", "K3"))
        if worst <= tol_percent:
            return m
    raise ValueError(f"free–free reduction not within {tol_percent:g} % of the full FE model "
                     f"with up to {max_modes_a} modes of A (worst {worst:.2f} %)")


def _worst_error(m: FinModel, k: float, n: int) -> float:
    fr = m.frequencies_hz(k, n)
    ff, _, _ = full_modes(m, k, n)
    return float(np.max(np.abs(100 * (fr / ff - 1))))


def linear_cases(fixed: FinModel, free: FinModel, hinge: HingeParams, n_modes=6,
                 free_converged: FinModel | None = None) -> dict:
    """Frequencies of the linear cases beside the paper's, with the MAC of
    the reduced model against the full FE model for every case.

    ``free_converged`` (see `converged_free`) adds a case ``free_converged``:
    the same free–free tables from a reduction that represents A's bending."""
    out: dict[str, dict] = {"fixed": {}, "free": {}}
    cases: list[tuple[str, FinModel, dict | None]] = [("fixed", fixed, None), ("free", free, PAPER_TABLE3)]
    if free_converged is not None:
        out["free_converged"] = {}
        cases.append(("free_converged", free_converged, PAPER_TABLE3))
    for tag, model, paper in cases:
        for k in ("K1", "K2", "K3"):
            kh = getattr(hinge, k)
            nm = 1 if tag == "fixed" else n_modes
            fr, V = model.frequencies_hz(kh, n_modes, shapes=True)
            ff, U, rows = full_modes(model, kh, n_modes)
            M = mac(model.T[rows] @ V, U)
            d = {"stiffness": kh, "reduced_hz": fr.tolist(), "full_hz": ff.tolist(),
                 "reduction_error_percent": (100 * (fr / ff - 1)).tolist(), "mac": M.tolist(),
                 "mac_diagonal_ok": bool(np.all(np.diag(M) >= 0.9)),
                 "mac_offdiagonal_max": float((M - np.diag(np.diag(M))).max()),
                 # w-only shapes are not orthogonal: the full model's own AutoMAC bounds the off-diagonal
                 "automac_offdiagonal_max": float((mac(U, U) - np.eye(U.shape[1])).max()),
                 "modes_failing_diagonal": [int(i) + 1 for i in np.flatnonzero(np.diag(M) < 0.9)]}
            if tag == "fixed":
                d["paper_hz"] = PAPER_TABLE4[k]
                d["error_vs_paper_percent"] = 100 * (fr[0] / PAPER_TABLE4[k] - 1)
            else:
                assert paper is not None  # the free case has the paper's Table 3
                d["paper_hz"] = paper[k]
                d["error_vs_paper_percent"] = (100 * (fr[:6] / np.array(paper[k]) - 1)).tolist()
                d["measured_hz"] = paper["measured"]
            d["n_compared"] = nm
            d["modes"] = {"A": model.modes_a, "B": model.modes_b}
            out[tag][k] = d
    return out


def band_random(fs, n, f_lo, f_hi, rms, seed):
    """Gaussian noise band-limited to [f_lo, f_hi] by zeroing its spectrum, scaled to ``rms``."""
    rng = np.random.default_rng(seed)
    X = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / fs)
    X[(f < f_lo) | (f > f_hi)] = 0
    x = np.fft.irfft(X, n)
    return x * rms / x.std()


def _interp_force(t, x):
    def force(tt):
        return np.interp(tt, t, x)
    return force


def sdof_fit(f, H_acc, coh, min_coh=0.5):
    """Natural frequency from a one-mode fit of the receptance H_acc/(−ω²):
    1/H = k − m ω² + i c ω is linear in k, m, c (least squares), fn = √(k/m)/2π.
    Fitted once over the band, then over 0.6–1.6 fn; the uncertainty is half
    the change between the two plus half a frequency bin. A heavily damped
    hinge moves the H1 peak of accelerance well above fn, so no peak picking."""
    w = 2 * np.pi * np.asarray(f)
    ok = (np.asarray(coh) >= min_coh) & (w > 0)
    Hd = H_acc / (-(w ** 2))
    df = float(f[1] - f[0])

    def fit(m):
        if m.sum() < 4:
            return np.nan
        Y = 1.0 / Hd[m]
        A = np.vstack([np.ones(m.sum()), -(w[m] ** 2)]).T
        kk, mm = np.linalg.lstsq(A, Y.real, rcond=None)[0]
        return float(np.sqrt(kk / mm) / (2 * np.pi)) if kk > 0 and mm > 0 else np.nan

    f0 = fit(ok)
    if not np.isfinite(f0):
        return f0, np.nan
    f1 = fit(ok & (f >= 0.6 * f0) & (f <= 1.6 * f0))
    if not np.isfinite(f1):
        return f0, abs(df)
    return f1, 0.5 * abs(f1 - f0) + 0.5 * df


def random_levels(model: FinModel, hinge: HingeParams, levels, duration=8.0, h=1e-4, band=(10.0, 400.0),
                  seed=1, nperseg=4096) -> dict:
    """Tip-force random excitation per RMS level [N]: H1 of tip accelerance
    and the first natural frequency from a one-mode fit of it (sdof_fit)."""
    fs = 1 / h
    n = int(round(duration * fs))
    rows = []
    for i, lev in enumerate(levels):
        t = h * np.arange(n + 1)
        x = band_random(fs, n + 1, band[0], band[1], lev, seed + i)
        r = simulate(model, hinge, _interp_force(t, x), h, n)
        y = r.ydd[:, 0]
        skip = int(0.5 * fs)
        f, Pxy = signal.csd(x[skip:], y[skip:], fs=fs, nperseg=nperseg)
        _, Pxx = signal.welch(x[skip:], fs=fs, nperseg=nperseg)
        _, Pyy = signal.welch(y[skip:], fs=fs, nperseg=nperseg)
        H1 = Pxy / Pxx
        coh = np.abs(Pxy) ** 2 / (Pxx * Pyy)
        sel = (f >= 20.0) & (f <= band[1])
        fi, Hi = f[sel], np.abs(H1[sel])
        k = int(np.argmax(Hi))
        fn, un = sdof_fit(f[sel], H1[sel], coh[sel])
        rows.append({"level_N_rms": float(lev), "first_frequency_hz": fn, "uncertainty_hz": un,
                     "outside_band": bool(not np.isfinite(fn) or fn > band[1]),
                     "h1_peak_hz": float(fi[k]), "coherence_at_peak": float(coh[sel][k]), "events": int(r.events),
                     "phi_rms_rad": float(np.std(r.phi[skip:])),
                     "phi_range_rad": [float(r.phi[skip:].min()), float(r.phi[skip:].max())],
                     "_spectrum": (f, np.abs(H1))})
    return {"band_hz": list(band), "duration_s": duration, "step_s": h, "levels": rows}


def stepped_sweep(model: FinModel, hinge: HingeParams, amplitude, freqs, hold_cycles=40, measure_cycles=10,
                  steps_per_cycle=100) -> dict:
    """Stepped sine up then down, the state carried from step to step;
    tip-w amplitude (first harmonic) per frequency and the jump, if any."""
    out = {}
    x = None                      # the down sweep starts where the up sweep ended
    for direction, fs_ in (("up", freqs), ("down", freqs[::-1])):
        amp = []
        for i, f in enumerate(fs_):
            h = 1.0 / (f * steps_per_cycle)
            # the very first frequency starts from rest: hold it longer to settle
            n = (4 if x is None else 1) * hold_cycles * steps_per_cycle
            w = 2 * np.pi * f
            r = simulate(model, hinge, lambda t: amplitude * np.sin(w * t), h, n, x0=x)
            x = r.x                   # each step's sine restarts at phase 0, where the last period ended
            sel = slice(n - measure_cycles * steps_per_cycle, n)
            tt, yy = r.t[sel], r.y[sel, 0]
            amp.append(float(2 * abs(np.mean(yy * np.exp(-1j * w * tt)))))
        out[direction] = amp if direction == "up" else amp[::-1]
    up, down = np.array(out["up"]), np.array(out["down"])
    fr = np.asarray(freqs)
    # the hysteresis band: where the up and down branches differ by more than 20 %;
    # the down sweep jumps up at its lower end, the up sweep jumps down past its upper end
    ratio = np.abs(np.log(up / down))
    band = np.flatnonzero(ratio > np.log(1.2))
    d = {"amplitude_N": float(amplitude), "freqs_hz": fr.tolist(), "up_m": up.tolist(), "down_m": down.tolist(),
         "peak_up_hz": float(fr[np.argmax(up)]), "peak_down_hz": float(fr[np.argmax(down)]),
         "max_up_down_ratio": float(np.exp(ratio.max())), "jump": bool(band.size > 0)}
    if band.size:
        lo, hi = int(band[0]), int(band[-1])
        d["jump_down_sweep_hz"] = float(fr[lo])
        d["jump_up_sweep_hz"] = float(fr[min(hi + 1, len(fr) - 1)])
        d["jump_separation_percent"] = float(100 * (d["jump_up_sweep_hz"] / d["jump_down_sweep_hz"] - 1))
    else:
        d["jump_separation_percent"] = 0.0
    return d


def tip_sine(model: FinModel, hinge: HingeParams, recorded_hinge: HingeParams, amplitude=10.0, f=40.0,
             duration=0.5, h=5e-5, noise=0.02, seed=3) -> dict:
    """Fig. 18: model response to the 40 Hz tip sine against a "recorded" one
    — a simulation of the same fin with concealed hinge parameters plus
    sensor noise (the simulated rig does not run the coupled fin yet)."""
    w = 2 * np.pi * f
    n = int(round(duration / h))
    force = lambda t: amplitude * np.sin(w * t)
    rec = simulate(model, recorded_hinge, force, h, n)
    sim = simulate(model, hinge, force, h, n)
    rng = np.random.default_rng(seed)
    y_rec = rec.ydd[:, 0] + noise * np.std(rec.ydd[:, 0]) * rng.standard_normal(n + 1)
    y_sim = sim.ydd[:, 0]
    sel = rec.t >= duration / 2
    nrmse = float(np.sqrt(np.mean((y_sim[sel] - y_rec[sel]) ** 2)) / np.ptp(y_rec[sel]))
    return {"frequency_hz": f, "amplitude_N": amplitude, "nrmse": nrmse, "noise_fraction": noise,
            "recorded_from": "concealed-parameter simulation of the same reduced fin + 2 % sensor noise",
            "concealed": recorded_hinge.as_dict(), "events": [int(rec.events), int(sim.events)],
            "_series": (rec.t, force(rec.t), y_rec, y_sim, sim.phi, rec.phi)}
