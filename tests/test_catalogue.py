"""The states' filters and the search's profiled cost against their plain
definitions: the fast forms must give the same numbers."""

import numpy as np
import pytest

from identify.catalogue import Piece
from identify.explain.search import Model, design, fit, prepare, profiled_cost, solve
from identify.spectral import band_gain
from tests.test_explain import concealed


def _raw_piece(n=4000, fs=2000.0, edge=60.0, seed=0):
    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(size=n)) * 1e-4
    qd = np.gradient(q) * fs
    return Piece(q=q, qd=qd, qdd=np.gradient(qd) * fs, load=rng.normal(size=n), rate_hz=fs,
                 periodic=False, edge_hz=edge, time_s=0.0, segment=0, keep=np.ones(n, bool))


def _mirror_filter(x, fs, H):
    """The definition: x and its mirror image through H, first half kept."""
    n = len(x)
    X = np.fft.rfft(np.concatenate([x, x[::-1]]))
    return np.fft.irfft(X * H(np.fft.rfftfreq(2 * n, 1.0 / fs)), 2 * n)[:n]


@pytest.mark.parametrize("n", [4000, 4001])
def test_in_band_of_a_raw_piece_is_the_mirror_extension_filtered(n):
    p = _raw_piece(n=n)
    for x in (np.sign(p.qd), p.q ** 3, p.qd * np.abs(p.qd)):
        want = _mirror_filter(x, p.rate_hz, lambda f: band_gain(f, p.edge_hz))
        got = p.in_band(x)
        assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
        # The band really filters: a sign's jumps are smoothed.
        assert np.max(np.abs(np.diff(got))) < 0.5 * np.max(np.abs(np.diff(x)))
    # Columns of a 2-D array alike.
    Z = np.column_stack([np.sign(p.qd), p.q ** 3])
    got = p.in_band(Z)
    for j in range(2):
        want = _mirror_filter(Z[:, j], p.rate_hz, lambda f: band_gain(f, p.edge_hz))
        assert np.max(np.abs(got[:, j] - want)) <= 1e-12 * np.max(np.abs(want))


def test_filtering_a_state_twice_gives_the_same_as_once():
    """The spectrum of a piece's own state is kept (a mode's frequency grid
    filters it once per grid point): later calls match a fresh piece."""
    p = _raw_piece()
    H1 = lambda f: 1.0 / (1.0 + 1j * f / 40.0)  # noqa: E731
    H2 = lambda f: 1j * f                        # noqa: E731
    first = p.filt(p.qdd, H1)
    assert p.filt(p.qdd, H2) == pytest.approx(_mirror_filter(p.qdd, p.rate_hz, H2), rel=1e-12, abs=1e-9)
    assert np.array_equal(p.filt(p.qdd, H1), first)
    fresh = _raw_piece()
    assert np.array_equal(first, fresh.filt(fresh.qdd, H1))
    # A temporary (not a state of the piece) is not kept.
    p.filt(p.qdd * 2.0, H1)
    assert len(p._spectra) == 1


def test_profiled_cost_is_the_refitted_cost():
    pr = prepare(concealed(seed=31))
    m = fit(pr, Model(["inertia", "preload", "viscous_damping", "coulomb_friction", "freeplay"]))
    w = np.ones(len(pr.y))
    cost = profiled_cost(pr, m, "freeplay")
    s1, s2 = m.nl["freeplay"]
    for z in ((s1, s2), (s1 * 1.3, s2 * 0.9), (s1 - 0.002, s2 + 0.003)):
        mm = m.copy()
        mm.nl["freeplay"] = z
        X, _ = design(pr, mm)
        r = pr.y - X @ solve(X, pr.y, None)
        assert cost(z) == pytest.approx(float(r @ (w * r)), rel=1e-9)
    # The fitted break points are the cheapest of these.
    assert cost((s1, s2)) < min(cost((s1 * 1.3, s2 * 0.9)), cost((s1 - 0.002, s2 + 0.003)))
