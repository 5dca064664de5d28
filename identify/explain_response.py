"""Response-level check of ``identify explain``: the recorded excitation
simulated through the baseline and through the final model, each compared
with the recorded response."""

from __future__ import annotations

import numpy as np

from .conditioning import _hinge_channels
from .hinge import HingeParams
from .simulate import ExtraTerms, simulate_hinge
from .spectral import advance as _advance


def to_simulation(model, q_range):
    """The model as simulator parameters, or None when it cannot be
    simulated (no positive inertia). Returns (HingeParams, ExtraTerms, delay)."""
    c = model.coef
    J = c.get("J", 0.0)
    if not J > 0:
        return None
    if "hysteresis" in model.terms and "kh" in c:
        # identify.simulate has the Dahl element only: a Bouc-Wen or Iwan
        # loop is not simulated rather than simulated wrong.
        return None
    if "freeplay" in model.terms:
        s1, s2 = model.nl["freeplay"]
        K1, K2, K3 = c["K1"], c["K2"], c["K3"]
    else:
        # A linear stiffness: break points outside anything the record reaches.
        lo, hi = q_range
        span = hi - lo
        s1, s2 = lo - 10 * span, hi + 10 * span
        K1 = K2 = K3 = c.get("K", 0.0)
    hp = HingeParams(K1=K1, K2=K2, K3=K3, s1=s1, s2=s2, C1=c.get("C1", 0.0),
                     Fc=max(c.get("Fc", 0.0), 0.0), P=c.get("P", 0.0), J=J)
    ex = ExtraTerms(k3=c.get("k3", 0.0), c2=c.get("c2", 0.0),
                    stiffness_change=c.get("stiffness_change", 0.0))
    if "hysteresis" in model.terms and c.get("Fh", 0.0) > 0:
        ex.hysteresis_moment = c["Fh"]
        ex.hysteresis_stiffness = c["Fh"] * model.nl["hysteresis"]
    if "unmodelled_mode" in model.terms and c.get("mode_inertia", 0.0) > 0:
        ex.mode_frequency_hz = model.nl["unmodelled_mode"]
        ex.mode_inertia = c["mode_inertia"]
    delay = None
    for t in model.terms:
        if t.startswith("sensor_delay:"):
            delay = (t.split(":", 1)[1], c["delay_s"])
    return hp, ex, delay


def response_nrmse(rec, model, *, oversample=2):
    """NRMSE of the simulated against the recorded response (rotation if the
    recording has a position channel, else acceleration) over its non-rest
    segments; None when the model cannot be simulated."""
    ch, _ = _hinge_channels(rec)
    if "moment" not in ch:
        return None
    ref_name = "angle" if "angle" in ch else ("angular_acceleration" if "angular_acceleration" in ch else None)
    if ref_name is None:
        return None
    ref = ch[ref_name]
    q_range = (float(np.min(ref)), float(np.max(ref))) if ref_name == "angle" else (-1.0, 1.0)
    sim = to_simulation(model, q_range)
    if sim is None:
        return None
    hp, ex, delay = sim
    fs = rec.sample_rate_hz
    ex.drift_duration_s = rec.duration_s if ex.stiffness_change else 0.0
    # The fit's drift is centred on the middle of the record.
    t0 = -0.5 * rec.duration_s if ex.stiffness_change else 0.0
    moment = ch["moment"]
    if delay and delay[0] in ("force", "moment"):
        moment = _advance(moment, delay[1] * fs)
    try:
        with np.errstate(all="ignore"):
            r = simulate_hinge(moment, fs, hp, oversample=oversample, extra=ex, t0_s=t0,
                               theta0=float(ref[0]) if ref_name == "angle" else 0.0)
    except (ValueError, OverflowError, FloatingPointError):
        return None
    out = r.theta if ref_name == "angle" else r.theta_ddot
    if delay and delay[0] in ("displacement", "angle", "acceleration", "angular_acceleration"):
        # What the lagging sensor would have read.
        out = _advance(out, -delay[1] * fs)
    if not np.all(np.isfinite(out)):
        return None
    sel = np.zeros(len(ref), bool)
    for s in rec.segments or []:
        if s.kind != "rest":
            sel[s.slice()] = True
    if not sel.any():
        sel[:] = True
    # Compare shapes: a friction hinge can settle at another mean position,
    # which is no error of the dynamics.
    d = (out - ref)[sel]
    if ref_name == "angle":
        d = d - np.mean(d)
    return float(np.sqrt(np.mean(d ** 2)) / max(np.std(ref[sel]), 1e-300))


