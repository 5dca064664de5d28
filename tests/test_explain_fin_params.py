"""``parameter_error`` on the coupled fin (identify.explain.fin_parameters):
before missing physics is searched, the fin model's own hinge parameters
are refitted. Recordings from identify.fin.concealed's true fin (1 s of
random tip force, 0.3 % noise), explained with the paper's fin (1 + 6
modes, Table 1's hinge) - the true fin's hinge differing where stated."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from identify.explain.fin_baseline import explain_fin
from identify.explain.fin_output import build, summary
from identify.explain.fin_parameters import PARAMS, hinge_sensitivities
from identify.fin.concealed import Drive, fin_recording
from identify.hinge import paper_hinge, restoring_force

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fixtures"))
from make_fin_recordings import CASES, spec  # noqa: E402

_cache: dict = {}


def _explained(key, true_spec, model_spec, effect="none", amount=0.0, level=30.0, seed=1):
    if key not in _cache:
        rec = fin_recording(true_spec, effect, amount, seed=seed, drive=Drive(duration_s=1.0, level_n=level))
        res = explain_fin(rec, model_spec)
        _cache[key] = (rec, res, build(res))
    return _cache[key]


def test_sensitivities_are_the_derivatives_of_eq3():
    """The eight columns' loads are ∂f_h/∂θ of Eq. 3 (central differences of
    identify.hinge.restoring_force, away from the break points and φ̇ = 0),
    Fc's zero where the hinge sticks."""
    h = paper_hinge()
    rng = np.random.default_rng(0)
    phi = rng.uniform(-0.03, 0.04, 400)
    phi = phi[(np.abs(phi - h.s1) > 1e-4) & (np.abs(phi - h.s2) > 1e-4)]
    dphi = rng.standard_normal(len(phi))
    kinds = np.zeros(len(phi), int)
    kinds[:10] = 3                                    # stuck
    S = hinge_sensitivities(h, phi, dphi, kinds)
    for i, k in enumerate(PARAMS):
        eps = 1e-7 * max(abs(getattr(h, k)), 1e-3)
        up = restoring_force(h.replace(**{k: getattr(h, k) + eps}), phi, dphi)
        dn = restoring_force(h.replace(**{k: getattr(h, k) - eps}), phi, dphi)
        fd = (up - dn) / (2 * eps)
        if k == "Fc":
            fd[:10] = 0.0
        np.testing.assert_allclose(S[:, i], fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)) + 1e-12)


def test_k2_low_is_a_parameter_error_naming_k2():
    """K2 8 % low in the true fin: parameter_error alone, K2 named and only
    K2, its change -8 % within 0.8 % (points) after the Gauss-Newton
    refinement (first order alone gives -7.2 %), the refitted fin simulated
    exactly back at the noise."""
    s = spec(6)
    _, res, d = _explained("K2", replace(s, hinge=s.hinge.replace(K2=0.92 * s.hinge.K2)), s)
    assert [f["physics"] for f in d["findings"]] == ["parameter_error"]
    p = d["findings"][0]["parameters"]
    assert p["off"] == ["K2"]
    assert p["changes"]["K2"]["relative"] == pytest.approx(-0.08, abs=0.008)
    assert "K2 is" in p["summary"] and "lower than the model's" in p["summary"]
    assert d["final"]["response_simulated"]
    assert d["final"]["response_nrmse"]["displacement"] < 0.1 * d["baseline"]["nrmse"]["displacement"]
    assert "1. parameter_error:" in summary(d, "k2")


def test_a_wider_gap_is_a_parameter_error_of_the_break_points():
    """s2 0.4 mrad higher, driven hard enough (90 N rms) that φ passes s2:
    parameter_error alone, the gap s2 - s1 0.4 mrad wider within 15 %.
    A common shift of s1 and s2 moves φ by a constant (the high-pass of the
    comparison removes it), so the gap is what the data resolve."""
    s = spec(6)
    _, res, d = _explained("s2", replace(s, hinge=s.hinge.replace(s2=s.hinge.s2 + 4e-4)), s, level=90.0)
    assert [f["physics"] for f in d["findings"]] == ["parameter_error"]
    p = d["findings"][0]["parameters"]
    assert p["off"] == ["gap"] or p["off"] == ["s2"]
    assert p["changes"]["gap"]["change"] == pytest.approx(4e-4, rel=0.15)
    assert "s2" in p["summary"]


def test_null_driven_past_s2_gives_nothing():
    s = spec(6)
    _, res, d = _explained("null90", s, s, level=90.0, seed=3)
    assert d["findings"] == [] and d["final"]["terms"] == []
    assert not res.trials[0][0].accepted


def test_truncated_mode_with_right_parameters_is_the_mode_not_a_parameter_error():
    amount, mb = CASES["truncated_mode"]
    _, res, d = _explained("mode", spec(mb), spec(mb), "truncated_mode", amount)
    assert [f["physics"] for f in d["findings"]] == ["unmodelled_mode"]
    pe = res.trials[0][0]
    assert pe.term == "parameter_error" and not pe.accepted


def test_a_hinge_line_spring_is_interface_stiffness_not_a_parameter_error():
    """A spring on φ is K1, K2, K3 alike (+P·s1): the refit explains it as
    well as the spring, so the simpler spring is reported and
    parameter_error is refused with that reason."""
    amount, mb = CASES["interface_stiffness"]
    _, res, d = _explained("spring", spec(mb), spec(mb), "interface_stiffness", amount)
    assert [f["physics"] for f in d["findings"]] == ["interface_stiffness"]
    why = [r["reason"] for r in d["rejected"] if r["physics"] == "parameter_error"]
    assert why and "one hinge-line spring" in why[0]


def test_k2_low_with_a_cubic_on_top_gives_both():
    """K2 8 % low and a concealed cubic (4e4 N·m/rad³): parameter_error
    naming K2, then cubic_stiffness on top, and no hinge-line spring (its
    column is in the parameters' span). In the gap k3·φ³ and K2 trade off,
    and the cubic's column is first order along the baseline trajectory
    (its size comes out low, as in tests/test_explain_fin.py): K2's change
    is found within half of its size (measured -4.9 %, k3 3.4e4)."""
    s = spec(6)
    _, res, d = _explained("K2cubic", replace(s, hinge=s.hinge.replace(K2=0.92 * s.hinge.K2)), s,
                           "cubic_stiffness", CASES["cubic_stiffness"][0])
    assert [f["physics"] for f in d["findings"]][:1] == ["parameter_error"]
    assert "cubic_stiffness" in [f["physics"] for f in d["findings"]]
    p = d["findings"][0]["parameters"]
    assert "K2" in p["off"]
    assert p["changes"]["K2"]["relative"] == pytest.approx(-0.08, abs=0.04)
    assert "interface_stiffness" not in [f["physics"] for f in d["findings"]]
    k3 = next(f for f in d["findings"] if f["physics"] == "cubic_stiffness")["parameters"]["k3"]
    assert k3 == pytest.approx(4e4, rel=0.4)
