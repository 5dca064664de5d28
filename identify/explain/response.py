"""Response-level check of ``identify explain``: the recorded excitation
simulated through the baseline and through the final model, each compared
with the recorded response."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conditioning import hinge_channels
from ..hinge import HingeParams
from ..physics import lookup
from ..simulate import ExtraTerms, simulate_hinge
from ..spectral import advance as _advance


@dataclass
class Setup:
    """A simulation being set up from a model: the hinge's Eq. 3 parameters
    (HingeParams fields), the extra physics, and a lagging channel
    (channel, seconds) or None. Each term switches itself on in it
    (identify.physics.Term.simulate)."""
    hinge: dict
    extra: ExtraTerms = field(default_factory=ExtraTerms)
    delay: tuple | None = None


def to_simulation(model, q_range):
    """The model as simulator parameters, or None when it cannot be
    simulated (no positive inertia, or a term the simulator cannot carry).
    Returns (HingeParams, ExtraTerms, delay)."""
    # Without free play the three stiffnesses are equal and Eq. 3's elastic
    # moment is K*(q - s1) everywhere: s1 = 0 makes it K*q (break points
    # outside the record instead would add a moment K*|s1| and start the
    # simulation far from its equilibrium). Free play sets its own.
    lo, hi = q_range
    span = hi - lo
    sim = Setup(hinge=dict(K1=0.0, K2=0.0, K3=0.0, s1=0.0, s2=max(hi, 0.0) + 10 * span + 1.0, C1=0.0,
                           Fc=0.0, P=0.0, J=0.0))
    for t in model.terms:
        if not lookup(t).simulate(t, model, sim):
            return None
    if not sim.hinge["J"] > 0:
        return None
    return HingeParams(**sim.hinge), sim.extra, sim.delay


def response_nrmse(rec, model, *, oversample=2):
    """NRMSE of the simulated against the recorded response (rotation if the
    recording has a position channel, else acceleration) over its non-rest
    segments; None when the model cannot be simulated."""
    ch, _ = hinge_channels(rec)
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


