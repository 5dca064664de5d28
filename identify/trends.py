"""Trends of the hinge parameters across excitation frequency, and what they
indicate. The paper's Table 1 shows C1 falling with frequency; viscous
damping dissipates pi*C1*omega*X^2 per cycle, so a C1 that falls as f^alpha
means a dissipation per cycle growing only as f^(1+alpha): with alpha near
-1 it is rate-independent, the signature of hysteresis in the joint (Dahl or
Bouc-Wen friction, or Coulomb friction that the model already holds)."""

from __future__ import annotations

import numpy as np

from .conditioning import classify_segments
from .fit import fit_group, group_by_frequency, prepare

#: A trend counts when its exponent differs from zero by this many standard errors.
MIN_SIGMAS = 3.0


def frequency_trends(rec, *, n_boot=30, seed=0):
    """Per-frequency Eq. 3 fits and the power-law trend of C1 with frequency.

    Returns None when the recording has fewer than three excitation
    frequencies. Otherwise a dict with the per-frequency values, the
    exponent alpha of C1 ~ f^alpha with its standard error, and, when the
    trend is significant and falling, the physics it indicates.
    """
    groups = group_by_frequency(classify_segments(rec))
    if len(groups) < 3:
        return None
    rows = [fit_group(prepare(rec, g), rec.source, n_boot=n_boot, seed=seed + i)
            for i, g in enumerate(groups)]
    f = np.array([r.frequency_hz for r in rows])
    c1 = np.array([r.params["C1"] for r in rows])
    se = np.array([r.stderr.get("C1", np.nan) for r in rows])
    out = {"parameter": "C1", "frequencies_hz": f.tolist(), "values": c1.tolist(),
           "stderr": se.tolist(), "indicates": None}
    if np.any(c1 <= 0) or not np.all(np.isfinite(se)):
        out["evidence"] = "C1 is not positive at every frequency; no power-law trend fitted"
        return out
    # Weighted fit of log C1 against log f; the scatter about the line enters
    # the exponent's standard error when it exceeds the stated errors.
    x, y = np.log(f), np.log(c1)
    w = 1.0 / np.maximum(se / c1, 1e-6) ** 2
    X = np.column_stack([np.ones_like(x), x])
    A = X.T @ (X * w[:, None])
    beta = np.linalg.solve(A, X.T @ (w * y))
    res = y - X @ beta
    chi2 = float(np.sum(w * res ** 2) / max(len(x) - 2, 1))
    cov = np.linalg.inv(A) * max(chi2, 1.0)
    alpha, a_se = float(beta[1]), float(np.sqrt(cov[1, 1]))
    out.update(exponent=alpha, exponent_stderr=a_se)
    if alpha < 0 and -alpha > MIN_SIGMAS * a_se:
        out["indicates"] = "hysteresis"
        out["evidence"] = (
            f"C1 falls with frequency as f^{alpha:.2f} (+/- {a_se:.2f}) over "
            f"{f.min():.3g}-{f.max():.3g} Hz: the energy a viscous term would dissipate per cycle "
            f"grows only as f^{1 + alpha:.2f} instead of f^1, i.e. part of the dissipation does not "
            "depend on rate - the signature of hysteresis in the joint, which a constant C1 "
            "cannot represent")
    else:
        out["evidence"] = (f"C1 ~ f^{alpha:.2f} (+/- {a_se:.2f}): no significant trend with "
                           "frequency; viscous damping is consistent")
    return out
