"""The fin baseline's own time-step error, taken out before anything is
explained (``identify explain --baseline FIN.toml``).

The baseline steps the fin ``steps_for(fs)`` Newmark steps per sample
(identify.fin.sampling: a 41 kHz step rate). Average acceleration has no
amplitude error but a period error: a mode of ω is stepped at
ω_d = (2/h)·atan(ωh/2), 1.8 % low at B's 3 kHz mode, 4 % at 4.6 kHz -
several half-power bandwidths of a mode damped 0.5 %. A real fin is
continuous; on 1 s random records whose true fin was stepped 4x finer
(benchmarks/explain_fin_calibration.py) the baseline missed 20-40 % of
the recorded acceleration at 20 kS/s, which the catalogue then "explained"
as a truncated mode or a sensor delay.

The error is the method's, not physics, and for the linear structure it
is known exactly: pre-warping each mode, ω' = (2/h)·tan(ωh/2), makes the
stepped frequency the continuous one (the Tustin pre-warp; modes above
PREWARP_SHARE of the step rate - Craig-Bampton constraint modes far above
the band - are left alone). So the baseline is simulated once more with
the pre-warped structure (hinge line at K2, the hinge's nonlinearity as
before), and the difference d = y_prewarped − y_h enters the baseline with
the coefficient the recording asks for, fitted once on the whole record
and clipped to [0, 1]: 0 for a recording stepped like the baseline (the
project's own simulated rig and fixtures), 1 for a continuous structure.
One coefficient on tens of thousands of samples: no degree of freedom
worth holding out. The correction is part of every simulated response
(FinContext.simulate), so differences of simulations (a parameter's
finite difference, a refit's exact change) do not see it.
"""

from __future__ import annotations

import numpy as np

#: Modes below this share of the step rate are pre-warped.
PREWARP_SHARE = 0.4


def prewarped(model, k_hinge: float, h: float):
    """The model with its linear structure (hinge line at ``k_hinge``)
    pre-warped for Newmark steps of ``h``: K + M Φ diag(ω'² − ω²) Φᵀ M
    over the modes below PREWARP_SHARE / h (Φ mass-normalised)."""
    from dataclasses import replace

    import scipy.linalg as la
    K = model.Ks + k_hinge * np.outer(model.e, model.e)
    w2, V = la.eigh(K, model.M)
    w = np.sqrt(np.maximum(w2, 0.0))
    sel = (w > 0) & (w < 2 * np.pi * PREWARP_SHARE / h)
    wp = (2.0 / h) * np.tan(w[sel] * h / 2.0)
    MV = model.M @ V[:, sel]
    return replace(model, Ks=model.Ks + MV @ np.diag(wp ** 2 - w[sel] ** 2) @ MV.T)


def step_error(fc) -> np.ndarray:
    """(samples × 2) d = y_prewarped − y_h of the baseline: tip
    displacement and acceleration in the analysis band."""
    from ..fin.newmark import simulate
    m = prewarped(fc.model, fc.hinge.K2, fc.h)
    res = simulate(m, fc.hinge, lambda t: fc.F_steps, fc.h, fc.n_steps,
                   outputs=np.atleast_2d(m.b_tip), locate_events=False)
    return fc.process(res.y[:, 0], res.ydd[:, 0]) - fc.y_sim


def coefficient(d: np.ndarray, r: np.ndarray, keep: np.ndarray) -> float:
    """The step error's coefficient in the misfit ``r`` (uncorrected), fitted
    on the kept samples (each channel scaled by that misfit, as the
    comparison scales them), clipped to [0, 1]."""
    s = 1.0 / np.maximum(np.sqrt(np.mean(r[keep] ** 2, axis=0)), 1e-300)
    dd, rr = (d[keep] * s).ravel(), (r[keep] * s).ravel()
    c = float(dd @ rr / max(float(dd @ dd), 1e-300))
    return float(np.clip(c, 0.0, 1.0))


def correction(fc, keep: np.ndarray) -> np.ndarray:
    """c·d for the baseline context ``fc`` (FinContext does this itself,
    keeping d as ``fc.step_error``): c is fitted on the baseline's misfit,
    where it also takes up a part of an effect the baseline lacks that
    correlates with d (9 % on the rig's non-modal damper), so
    explain.fin_refine refits it for every re-simulated model."""
    d = step_error(fc)
    fc.step_coefficient = coefficient(d, fc.y_rec - fc.y_sim, keep)
    return fc.step_coefficient * d
