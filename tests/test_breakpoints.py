"""The profiled break-point problem: its prefix-sum normal equations equal a
direct least-squares solve, and its global search finds planted break points
from no starting guess."""

import numpy as np
import pytest

from identify.breakpoints import BreakpointProblem
from identify.hinge import HingeParams, restoring_force, stiffness_basis


def planted(rng, n=20000, noise=0.0, **kw):
    p = HingeParams(**{**dict(K1=400.0, K2=60.0, K3=420.0, s1=-0.005, s2=0.019, C1=0.13,
                              Fc=0.2, P=-0.1, J=4e-4), **kw})
    q = rng.uniform(-0.02, 0.03, n)
    qd = rng.normal(0, 1.0, n)
    qdd = rng.normal(0, 500.0, n)
    load = p.J * qdd + restoring_force(p, q, qd) + noise * rng.normal(size=n)
    return p, q, qd, qdd, load


def test_prefix_sums_equal_direct_solve(rng):
    p, q, qd, qdd, load = planted(rng, noise=0.05)
    prob = BreakpointProblem(q, qd, qdd, load)
    for s1, s2 in [(-0.01, 0.0), (-0.004, 0.02), (0.005, 0.025)]:
        sol = prob.solve(s1, s2)
        a, b, c = stiffness_basis(q, s1, s2)
        X = np.column_stack([qdd, np.ones_like(q), qd, np.sign(qd), a, b, c])
        theta, *_ = np.linalg.lstsq(X, load, rcond=None)
        r = load - X @ theta
        np.testing.assert_allclose(sol.theta, theta, rtol=1e-6, atol=1e-9)
        assert sol.cost == pytest.approx(r @ r, rel=1e-6)


def test_weights_match_repeated_rows(rng):
    p, q, qd, qdd, load = planted(rng, n=3000, noise=0.05)
    w = rng.integers(0, 3, len(q)).astype(float)
    rep = np.repeat(np.arange(len(q)), w.astype(int))
    a = BreakpointProblem(q, qd, qdd, load, weights=w, min_count=1).solve(-0.004, 0.02)
    b = BreakpointProblem(q[rep], qd[rep], qdd[rep], load[rep], min_count=1).solve(-0.004, 0.02)
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-8)


@pytest.mark.parametrize("s1,s2", [(-0.005, 0.019), (-0.015, -0.002), (0.01, 0.025)])
def test_global_search_finds_planted_break_points(rng, s1, s2):
    p, q, qd, qdd, load = planted(rng, noise=0.01, s1=s1, s2=s2)
    sol = BreakpointProblem(q, qd, qdd, load).search()
    gap = s2 - s1
    assert abs(sol.s1 - s1) < 0.01 * gap and abs(sol.s2 - s2) < 0.01 * gap
    d = sol.as_dict()
    for k in ("K1", "K2", "K3", "C1", "Fc", "P", "J"):
        assert d[k] == pytest.approx(getattr(p, k), rel=0.02, abs=0.005), k


def test_bias_compensation_removes_regressor_noise_attenuation(rng):
    p, q, qd, qdd, load = planted(rng, n=40000, noise=0.0)
    s_a = 500.0  # acceleration regressor noise as large as its signal
    qdd_noisy = qdd + rng.normal(0, s_a, len(q))
    plain = BreakpointProblem(q, qd, qdd_noisy, load).solve(p.s1, p.s2).as_dict()["J"]
    comp = BreakpointProblem(q, qd, qdd_noisy, load,
                             noise={"qdd": np.full(len(q), s_a ** 2)}).solve(p.s1, p.s2).as_dict()["J"]
    assert plain < 0.7 * p.J  # attenuated towards zero
    assert comp == pytest.approx(p.J, rel=0.05)


def test_no_pair_with_enough_samples_is_an_error(rng):
    q = np.full(100, 0.01)
    with pytest.raises(ValueError, match="three stiffness regions"):
        BreakpointProblem(q, np.ones(100), np.zeros(100), np.zeros(100)).search()
