"""identify.simulate with a Bouc-Wen or Iwan element (the forms explain
finds): against the Bouc-Wen benchmark's own RK4 integrator, and the
equation of motion the simulated samples must satisfy."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fixtures"))
import make_boucwen as bw  # noqa: E402

from identify import hysteresis as hy  # noqa: E402
from identify.hinge import HingeParams  # noqa: E402
from identify.simulate import ExtraTerms, simulate_hinge  # noqa: E402

P = bw.PARAMS
# The benchmark's linear part as a hinge without free play (K on both sides of s1 = 0).
LINEAR = HingeParams(K1=P["k"], K2=P["k"], K3=P["k"], s1=0.0, s2=1.0, C1=P["c"], Fc=0.0, P=0.0, J=P["m"])
# z' = alpha*y' - beta*(gamma*|y'|*z + delta*y'*|z|) with z = alpha*w:
# dw/dy = 1 - |w|*(beta*gamma*sign(y'*w) + beta*delta), moment alpha*w.
BW = {"form": "bouc_wen", "a": P["beta"] * P["gamma"], "d": P["beta"] * P["delta"], "n": 1.0}


def _nrmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.std(b))


def test_boucwen_element_matches_the_benchmark_integrator():
    u = bw.multisine(1, seed=3)                 # 15 kHz, one 10.9 s period
    y_ref, _, _ = bw.integrate(u)
    fs = 3000.0
    ex = ExtraTerms(hysteresis_form=BW, hysteresis_gain=P["alpha"])
    r = simulate_hinge(u[::5], fs, LINEAR, oversample=1, extra=ex)
    lin = simulate_hinge(u[::5], fs, LINEAR, oversample=1)
    # Semi-implicit Euler at 3 kHz against RK4 at 15 kHz: within 2 %; the
    # element matters (without it the response is far off).
    assert _nrmse(r.theta, y_ref[::5]) < 0.02
    assert _nrmse(lin.theta, y_ref[::5]) > 0.5


@pytest.mark.parametrize("form", [
    dict(BW),
    {"form": "bouc_wen", "a": 600.0, "d": -300.0, "n": 2.0},
    {"form": "iwan", "r_max": 2e-3, "chi": 0.0, "radii": tuple(np.geomspace(1e-6, 4e-3, 32))},
], ids=["bouc_wen_n1", "bouc_wen_n2", "iwan"])
def test_simulated_samples_satisfy_the_equation_of_motion_with_the_element(form):
    """J*theta'' + C1*theta' + K*theta + kh*state(theta path) = M at every
    internal step, the state run along the simulated path by explain's own
    law (identify.hysteresis.state), so the simulated element is the fitted one."""
    fs, n = 2000.0, 4000
    t = np.arange(n) / fs
    m = 60.0 * np.sin(2 * np.pi * 20.0 * t) * np.minimum(t / 0.5, 1.0)
    kh = 2e4
    r = simulate_hinge(m, fs, LINEAR, oversample=4, extra=ExtraTerms(hysteresis_form=form, hysteresis_gain=kh),
                       internal=True)
    # The simulator steps the element after each position update: the moment
    # at step i uses the state at the position of step i.
    z = hy.state(r.theta, r.theta_dot, form)
    resid = r.moment - (LINEAR.J * r.theta_ddot + LINEAR.C1 * r.theta_dot + P["k"] * r.theta + kh * z)
    # Steps in which the velocity reverses are split by the simulator's
    # friction logic (stop at the reversal, restart): Eq. 1 holds elsewhere.
    v = r.theta_dot
    rev = np.zeros(len(v), bool)
    rev[:-1] = np.sign(v[1:]) != np.sign(v[:-1])
    assert rev.mean() < 0.01
    assert np.max(np.abs(resid[~rev])) < 1e-9 * np.max(np.abs(r.moment))
    # ...and the element is not negligible in it.
    assert np.std(kh * z) > 0.1 * np.std(r.moment)
