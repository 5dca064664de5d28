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

import numpy as np

from .hinge import HingeParams


@dataclass
class ExtraTerms:
    """Physics beyond Eq. 3 that test recordings can switch on.

    k3: cubic stiffness [N*m/rad^3], moment k3*theta^3 (hardening if > 0).
    c2: quadratic damping [N*m*s^2/rad^2], moment c2*theta'*|theta'|.
    stiffness_change: relative change of K1, K2, K3 from the first to the
        last sample (linear in time), e.g. 0.06 for +6 %.
    """

    k3: float = 0.0
    c2: float = 0.0
    stiffness_change: float = 0.0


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
) -> SimResult:
    """Simulate the hinge driven by ``moment`` [N*m] sampled at ``sample_rate_hz``.

    The moment is interpolated linearly between samples. With
    ``internal=True`` the result is returned at the internal rate
    (``oversample * sample_rate_hz``), which lets a caller apply its own
    anti-alias filter before decimating, as a digitizer would.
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
    drift_rate = ex.stiffness_change / max(n_int - 1, 1)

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
        scale = 1.0 + drift_rate * i
        drive = m[i] - elastic(x, scale)
        th[i], om[i], st[i] = x, v, stuck
        if stuck:
            if drive > Fc or drive < -Fc:
                stuck = False
                a = (drive - (Fc if drive > 0 else -Fc)) / J
            else:
                al[i] = 0.0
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
        v = v_new
        x += h * v

    if internal:
        sel = slice(None)
    else:
        sel = slice(None, None, oversample)
    return SimResult(th[sel].copy(), om[sel].copy(), al[sel].copy(), m[sel].copy(), st[sel].copy())
