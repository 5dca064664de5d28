"""Time simulation of the single-DOF hinge, Eq. 1 with Eq. 3:

    J*theta'' + f(theta, theta') = M(t),
    f = P + C1*theta' + Fc*sign(theta') + F_nonlinear(theta)

Coulomb friction is simulated with true sticking: when the velocity reaches
zero and the net non-friction moment is within +-Fc, the hinge holds still
(theta'' = 0) until that moment exceeds Fc. A smoothed sign would let the
hinge creep, which the recorded data of a real joint do not show.

The integrator is semi-implicit Euler at an internal rate ``oversample``
times the output rate, with the velocity reversal located inside the step.
Reported accelerations are evaluated from the equation of motion at the
reported state, so every noise-free output sample satisfies Eq. 1 exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .hinge import HingeParams


@dataclass
class ExtraTerms:
    """Physics beyond Eq. 3 that test recordings can switch on.

    k3: cubic stiffness [N*m/rad^3], moment k3*theta^3 (hardening if > 0).
    c2: quadratic damping [N*m*s^2/rad^2], moment c2*theta'*|theta'|.
    stiffness_change: relative change of K1, K2, K3 over ``drift_duration_s``
        (linear in time from t = 0), e.g. 0.06 for +6 %; with a zero duration,
        over the simulated span.
    hysteresis_moment, hysteresis_stiffness: a Dahl element in parallel,
        moment Fh*z with dz/dtheta = (kh/Fh)*(1 - z*sign(theta')): elastic
        with stiffness kh for small motions, saturating at +-Fh [N*m, N*m/rad].
    mode_frequency_hz, mode_inertia, mode_damping_ratio: a flexible wing
        mode, a modal inertia [kg*m^2] carried by the fin through a spring
        tuned to that frequency; at low frequency it only adds inertia.
    moments: further restoring moments, each f(theta, theta') [N*m] of the
        state (how a physics term of identify.physics outside these fields
        switches itself on).
    hysteresis_form, hysteresis_gain: a Bouc-Wen or Iwan element in
        parallel (the parameter set ``identify explain`` found, e.g.
        {"form": "bouc_wen", "a", "d", "n"}; see identify.hysteresis), its
        moment hysteresis_gain * state [N*m/rad].
    """

    k3: float = 0.0
    c2: float = 0.0
    stiffness_change: float = 0.0
    drift_duration_s: float = 0.0
    hysteresis_moment: float = 0.0
    hysteresis_stiffness: float = 0.0
    mode_frequency_hz: float = 0.0
    mode_inertia: float = 0.0
    mode_damping_ratio: float = 0.02
    moments: tuple[Callable[[float, float], float], ...] = ()
    hysteresis_form: dict | None = None
    hysteresis_gain: float = 0.0


@dataclass
class SimResult:
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    moment: np.ndarray
    stuck: np.ndarray  # bool per sample: the hinge was sticking


def simulate_hinge(
    moment,
    sample_rate_hz: float,
    params: HingeParams,
    *,
    oversample: int = 8,
    theta0: float = 0.0,
    theta_dot0: float = 0.0,
    extra: ExtraTerms | None = None,
    internal: bool = False,
    t0_s: float = 0.0,
) -> SimResult:
    """Simulate the hinge driven by ``moment`` [N*m] sampled at ``sample_rate_hz``.

    The moment is interpolated linearly between samples. With
    ``internal=True`` the result is returned at the internal rate
    (``oversample * sample_rate_hz``), which lets a caller apply its own
    anti-alias filter before decimating, as a digitizer would. ``t0_s`` is
    the time of the first sample, for a drift that spans several calls.
    """
    if params.J <= 0:
        raise ValueError(f"simulate_hinge needs an inertia J > 0, got {params.J}")
    m_in = np.asarray(moment, dtype=float)
    n_out = len(m_in)
    if oversample < 1:
        raise ValueError("oversample must be >= 1")
    h = 1.0 / (sample_rate_hz * oversample)
    t_out = np.arange(n_out)
    n_int = (n_out - 1) * oversample + 1
    m = np.interp(np.arange(n_int) / oversample, t_out, m_in)

    ex = extra or ExtraTerms()
    J, P, C1, Fc = params.J, params.P, params.C1, params.Fc
    s1, s2 = params.s1, params.s2
    K1, K2, K3 = params.K1, params.K2, params.K3
    k3, c2 = ex.k3, ex.c2
    if ex.drift_duration_s > 0:
        drift_rate = ex.stiffness_change * h / ex.drift_duration_s
        drift0 = ex.stiffness_change * t0_s / ex.drift_duration_s
    else:
        drift_rate = ex.stiffness_change / max(n_int - 1, 1)
        drift0 = 0.0
    Fh = ex.hysteresis_moment
    rh = ex.hysteresis_stiffness / Fh if Fh > 0 else 0.0
    z = 0.0
    mw = ex.mode_inertia if ex.mode_frequency_hz > 0 else 0.0
    kw = mw * (2 * np.pi * ex.mode_frequency_hz) ** 2
    cw = 2 * ex.mode_damping_ratio * np.sqrt(kw * mw) if mw > 0 else 0.0
    eta = eta_d = 0.0
    user = ex.moments
    # A richer hysteresis element, stepped along the path as the position moves.
    gh, zh, hyst = ex.hysteresis_gain, 0.0, None
    if ex.hysteresis_form is not None and gh:
        from .hysteresis_step import stepper
        hyst = stepper(ex.hysteresis_form, float(theta0))

    th = np.empty(n_int)
    om = np.empty(n_int)
    al = np.empty(n_int)
    st = np.zeros(n_int, dtype=bool)
    x, v = float(theta0), float(theta_dot0)
    stuck = v == 0.0

    def elastic(x, scale):
        if x < s1:
            e = K1 * (x - s1)
        elif x < s2:
            e = K2 * (x - s1)
        else:
            e = K3 * (x - s2) + K2 * (s2 - s1)
        return P + scale * e + k3 * x * x * x

    # The loop is plain floats on purpose: numpy scalars are ~10x slower here.
    # Kinematics are kept exactly discrete-consistent (x' = v, v' = a as the
    # semi-implicit Euler steps them), so an integrated acceleration gives
    # back the velocity and position, as a real accelerometer's would.
    for i in range(n_int):
        scale = 1.0 + drift0 + drift_rate * i
        # The wing mode and the Dahl element act on the fin like part of the
        # drive: the friction logic below sees them as such.
        wing = kw * eta + cw * eta_d if mw else 0.0
        drive = m[i] - elastic(x, scale) + wing - Fh * z - gh * zh
        if user:
            drive -= sum(f(x, v) for f in user)
        th[i], om[i], st[i] = x, v, stuck
        if stuck:
            if drive > Fc or drive < -Fc:
                stuck = False
                a = (drive - (Fc if drive > 0 else -Fc)) / J
            else:
                al[i] = 0.0
                if mw:
                    eta_d += h * (-wing / mw)
                    eta += h * eta_d
                continue
        else:
            fr = Fc if v > 0 else -Fc
            a = (drive - C1 * v - c2 * v * abs(v) - fr) / J
        v_new = v + h * a
        if v != 0.0 and (v_new > 0) != (v > 0):
            # Velocity reversal inside the step: stop there, then either stick
            # or slip the other way for the rest of the step.
            frac = v / (v - v_new)
            if -Fc <= drive <= Fc:
                v_new = 0.0
                stuck = True
            else:
                v_new = (drive - (Fc if drive > 0 else -Fc)) / J * (1.0 - frac) * h
        al[i] = (v_new - v) / h
        if mw:
            # Wing: mw*(theta'' + eta'') = -(kw*eta + cw*eta')
            eta_d += h * (-al[i] - wing / mw)
            eta += h * eta_d
        v = v_new
        x_old = x
        x += h * v
        if Fh:
            dz = rh * (x - x_old) * (1.0 - z * (1.0 if v > 0 else -1.0))
            z = min(1.0, max(-1.0, z + dz))
        if hyst is not None:
            zh = hyst(x)

    if internal:
        sel = slice(None)
    else:
        sel = slice(None, None, oversample)
    return SimResult(th[sel].copy(), om[sel].copy(), al[sel].copy(), m[sel].copy(), st[sel].copy())
