"""Trends of the hinge parameters across excitation frequency: evidence,
not claims.

Eq. 3 is fitted per excitation frequency and C1 against frequency as a power
law. The paper's Table 1 shows C1 falling with frequency; viscous damping
dissipates pi*C1*omega*X^2 per cycle, so a C1 that falls as f^alpha means a
dissipation per cycle growing only as f^(1+alpha), which hysteresis in the
joint would cause. But a per-frequency estimate can also drift with
frequency through a bias of the fit (the conditioning at low frequency, a
form error of Eq. 3): on independent null simulations C1 came out 8-13 %
higher at 5 Hz than at 50 Hz with no hysteresis at all. So a significant
trend is reported as what it is, the estimate's frequency dependence, and
names physics only when the term it would indicate passes the held-out rule
in the final model of ``identify explain`` - the same evidence as any
finding.
"""

from __future__ import annotations

import numpy as np

from .conditioning import classify_segments
from .fit import fit_group, group_by_frequency, prepare

#: A trend counts as significant when its exponent differs from zero by this
#: many standard errors.
MIN_SIGMAS = 3.0
#: The physics a falling C1 would indicate, and the final-model terms that
#: stand for it.
INDICATED = "hysteresis"


def frequency_trends(rec, *, result=None, n_boot=30, seed=0):
    """Per-frequency Eq. 3 fits and the power-law trend of C1 with frequency.

    Returns None when the recording has fewer than three excitation
    frequencies. Otherwise a dict with ``per_frequency`` (every Eq. 3
    parameter and J at each frequency, with standard errors), the C1 values,
    the exponent alpha of C1 ~ f^alpha with its standard error, and
    ``indicates``: "hysteresis" only when the trend is a significant fall AND
    ``result`` (an :func:`identify.explain.explain` result) holds a
    hysteresis term in its final model; otherwise None.
    """
    groups = group_by_frequency(classify_segments(rec))
    if len(groups) < 3:
        return None
    rows = [fit_group(prepare(rec, g), rec.source, n_boot=n_boot, seed=seed + i)
            for i, g in enumerate(groups)]
    f = np.array([r.frequency_hz for r in rows])
    c1 = np.array([r.params["C1"] for r in rows])
    se = np.array([r.stderr.get("C1", np.nan) for r in rows])
    per = {"frequency_hz": f.tolist()}
    for k in rows[0].params:
        per[k] = [float(r.params[k]) for r in rows]
        per[k + "_stderr"] = [float(r.stderr.get(k, np.nan)) for r in rows]
    out = {"parameter": "C1", "frequencies_hz": f.tolist(), "values": c1.tolist(),
           "stderr": se.tolist(), "per_frequency": per, "indicates": None}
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
    significant = abs(alpha) > MIN_SIGMAS * a_se
    out.update(exponent=alpha, exponent_stderr=a_se, significant=bool(significant))
    values = ", ".join(f"{c:.4g} at {fr:.3g} Hz" for fr, c in zip(f, c1))
    head = (f"the per-frequency estimate of C1 ({values}) varies as f^{alpha:.2f} (+/- {a_se:.2f})")
    if not significant:
        out["evidence"] = head + ": no significant frequency dependence; viscous damping is consistent"
        return out
    held = _holds(result, INDICATED)
    if alpha < 0 and held:
        out["indicates"] = INDICATED
        out["evidence"] = (
            head + f": the energy a viscous term would dissipate per cycle grows only as "
            f"f^{1 + alpha:.2f} instead of f^1, part of the dissipation does not depend on rate, and "
            f"the {INDICATED} term passes the held-out rule in the final model")
    else:
        why = ("no term that would explain it passes the held-out rule in the final model"
               if result is not None else "no term was tested against it")
        out["evidence"] = (head + f": a frequency dependence of the estimate, with no physics named "
                           f"({why}; a fit bias or a form error of Eq. 3 moves per-frequency "
                           "estimates too)")
    return out


def _holds(result, term):
    return result is not None and term in getattr(result.final, "terms", ())
