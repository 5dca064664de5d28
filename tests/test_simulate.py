"""The hinge simulator against physics that can be computed independently."""

import numpy as np
import pytest

from identify.hinge import HingeParams, paper_hinge, restoring_force
from identify.simulate import simulate_hinge


def linear(K=100.0, C=0.05, J=1e-3, Fc=0.0):
    # A hinge whose three stiffnesses are equal is linear.
    return HingeParams(K1=K, K2=K, K3=K, s1=-1.0, s2=1.0, C1=C, Fc=Fc, P=0.0, J=J)


def test_linear_steady_state_matches_frf():
    p = linear()
    fs, f = 20000.0, 40.0
    t = np.arange(int(3.0 * fs)) / fs
    M = 1.0 * np.sin(2 * np.pi * f * t)
    r = simulate_hinge(M, fs, p, oversample=2)
    w = 2 * np.pi * f
    H = 1.0 / (p.K1 - p.J * w ** 2 + 1j * p.C1 * w)
    tail = t > 2.0
    X = np.column_stack([np.sin(w * t[tail]), np.cos(w * t[tail])])
    a, b = np.linalg.lstsq(X, r.theta[tail], rcond=None)[0]
    # Semi-implicit Euler at 40 kHz: amplitude within 0.5 %.
    assert np.hypot(a, b) == pytest.approx(abs(H), rel=5e-3)
    assert np.arctan2(b, a) == pytest.approx(np.angle(H), abs=5e-3)


def test_free_decay_frequency():
    p = linear(C=0.0)
    fs = 20000.0
    r = simulate_hinge(np.zeros(int(fs)), fs, p, theta0=0.01, oversample=4)
    up = np.flatnonzero((r.theta[:-1] < 0) & (r.theta[1:] >= 0))
    f_meas = (len(up) - 1) / ((up[-1] - up[0]) / fs)
    assert f_meas == pytest.approx(np.sqrt(p.K1 / p.J) / (2 * np.pi), rel=1e-3)


def test_true_sticking_holds_when_drive_is_below_friction():
    p = paper_hinge()
    fs = 5000.0
    # A slow drive whose amplitude (plus the elastic moment at rest) never
    # exceeds Fc: the hinge must not move at all.
    t = np.arange(int(fs)) / fs
    # At theta = s1 the elastic moment is exactly P.
    M = p.P + 0.9 * p.Fc * np.sin(2 * np.pi * 2 * t)
    r = simulate_hinge(M, fs, p, theta0=p.s1)
    assert np.all(r.stuck)
    assert np.all(r.theta == p.s1) and np.all(r.theta_dot == 0.0)


def test_sticking_at_reversals_and_equation_of_motion_elsewhere():
    p = paper_hinge()
    fs = 5000.0
    t = np.arange(int(2 * fs)) / fs
    M = 1.0 * np.sin(2 * np.pi * 5 * t)
    r = simulate_hinge(M, fs, p)
    assert 0.05 < r.stuck.mean() < 0.6
    # Stuck samples: no motion at all (not a creeping smoothed sign).
    assert np.all(r.theta_dot[r.stuck] == 0.0)
    moving = ~r.stuck & (r.theta_dot != 0)
    res = M - p.J * r.theta_ddot - restoring_force(p, r.theta, r.theta_dot)
    # Eq. 1 holds at every moving sample except the few that hold an event.
    assert np.mean(np.abs(res[moving]) < 1e-9) > 0.99


def test_discrete_kinematics_are_consistent():
    """Integrating the simulated acceleration gives back velocity and position."""
    p = paper_hinge()
    fs, ov = 5000.0, 4
    t = np.arange(int(fs)) / fs
    r = simulate_hinge(3.0 * np.sin(2 * np.pi * 15 * t), fs, p, oversample=ov, internal=True)
    h = 1.0 / (fs * ov)
    v = np.concatenate([[0.0], np.cumsum(r.theta_ddot[:-1]) * h])
    assert np.max(np.abs(v - r.theta_dot)) < 1e-9
    x = np.concatenate([[0.0], np.cumsum(r.theta_dot[1:]) * h])
    assert np.max(np.abs(x - r.theta)) < 1e-12


def test_bad_parameters_refused():
    with pytest.raises(ValueError, match="s1 < s2"):
        HingeParams(K1=1, K2=1, K3=1, s1=0.1, s2=0.0, C1=0, Fc=0, P=0, J=1)
    with pytest.raises(ValueError, match="inertia"):
        simulate_hinge(np.zeros(10), 1000.0, linear(J=0.0))
