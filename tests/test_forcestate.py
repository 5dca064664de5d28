"""The force-state map (Fig. 4) of a simulated recording of a known hinge."""

import struct
from dataclasses import replace

import numpy as np
import pytest

from identify import forcestate as fs
from identify.errors import RecordingError
from identify.hinge import PAPER_INERTIA, paper_hinge
from identify.synthetic import make_stepped_sine

TRUTH = paper_hinge()


@pytest.fixture(scope="module")
def rec():
    return make_stepped_sine(params=TRUTH, frequencies_hz=(30.0,), levels=(1.0, 2.5, 5.0))


@pytest.fixture(scope="module")
def samples(rec):
    return fs.collect(rec)


@pytest.fixture(scope="module")
def written(rec, tmp_path_factory):
    out = tmp_path_factory.mktemp("map")
    return out, fs.write_map(rec, out)


def png_size(path):
    """(width, height) from the PNG header; fails unless the file is a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


# -- restoring force and J ---------------------------------------------------

def test_inertia_estimate_within_5_percent(samples):
    assert samples.fit.J_estimated
    assert abs(samples.J / PAPER_INERTIA - 1) < 0.05, samples.J


def test_restoring_samples_cover_the_excitation_segments(rec):
    q, qd, f, data, J = fs.restoring_samples(rec)
    n_exc = sum(s.n_samples for s in data.segments if s.kind != "rest")
    assert len(q) == len(qd) == len(f) == n_exc
    assert abs(J / PAPER_INERTIA - 1) < 0.05
    # f is Eq. 2 on the record's states
    sel = np.concatenate([np.arange(s.first, s.last + 1) for s in data.segments if s.kind != "rest"])
    np.testing.assert_allclose(f, data.load[sel] - J * data.qdd[sel])


def test_given_inertia_is_used(rec):
    r = fs.restoring_samples(rec, J=2 * PAPER_INERTIA)
    assert r.J == 2 * PAPER_INERTIA


def test_frequency_filter(rec):
    s = fs.collect(rec, frequency_hz=30.5)   # within 3 %
    assert len(s.q) > 0 and np.all(np.abs(s.frequency_hz - 30.0) < 0.1)
    with pytest.raises(RecordingError, match="50 Hz"):
        fs.collect(rec, frequency_hz=50.0)


def test_gap_found_on_the_elastic_curve(samples):
    lo, hi = samples.fit.gap()
    width = TRUTH.s2 - TRUTH.s1
    assert abs(lo - TRUTH.s1) < 0.1 * width and abs(hi - TRUTH.s2) < 0.1 * width


# -- the gridded map -----------------------------------------------------------

def test_zero_rate_row_has_slope_k3_in_the_k3_region(samples):
    g = fs.grid_map(samples.q, samples.qd, samples.f, n=(41, 41))
    j0 = g.zero_rate_index()
    assert g.theta_dot_edges[j0] < 0 < g.theta_dot_edges[j0 + 1]
    th, f = g.theta_mean[:, j0], g.f_mean[:, j0]
    m = np.isfinite(f) & (th > TRUTH.s2 + 0.001)
    assert m.sum() >= 2
    slope = np.polyfit(th[m], f[m], 1)[0]
    assert abs(slope / TRUTH.K3 - 1) < 0.05, slope


def test_grid_counts_and_empty_bins(samples):
    g = fs.grid_map(samples.q, samples.qd, samples.f, n=(41, 31), fill="none")
    assert g.shape == (41, 31) and g.count.sum() == len(samples.q)
    assert np.all(np.isnan(g.f_mean[g.count == 0]))
    assert np.all(np.isfinite(g.f_mean[g.count > 0]))
    assert len(g.theta) == 41 and len(g.theta_dot) == 31


def test_fill_interpolates_holes_but_never_beyond_the_hull():
    # A ring of samples on f = 2*q + v: "holes" leaves the big middle empty,
    # "hull" fills it exactly (the law is linear), and the corners outside
    # the ring's hull stay empty either way.
    t = np.linspace(0, 2 * np.pi, 20000)
    q, v = np.cos(t), np.sin(t)
    f = 2 * q + v
    ranges = dict(theta_range=(-1.5, 1.5), theta_dot_range=(-1.5, 1.5))
    holes = fs.grid_map(q, v, f, n=(31, 31), fill="holes", max_hole=1, **ranges)
    hull = fs.grid_map(q, v, f, n=(31, 31), fill="hull", **ranges)
    c = 15
    assert np.isnan(holes.f_filled[c, c]) and np.isfinite(hull.f_filled[c, c])
    T, V = np.meshgrid(hull.theta, hull.theta_dot, indexing="ij")
    inner = np.hypot(T, V) < 0.8
    np.testing.assert_allclose(hull.f_filled[inner], 2 * T[inner] + V[inner], atol=0.05)
    outside = np.hypot(T, V) > 1.1
    assert np.all(np.isnan(hull.f_filled[outside])) and np.all(np.isnan(holes.f_filled[outside]))
    assert np.all(hull.count[hull.filled] == 0)


# -- sections -----------------------------------------------------------------

def test_stiffness_section_branches_are_two_fc_apart(samples):
    sec = fs.stiffness_section(samples)
    assert sec.positive.any() and sec.negative.any()
    assert np.all(samples.qd[sec.positive] > 0) and np.all(samples.qd[sec.negative] < 0)
    assert abs(sec.gap / (2 * TRUTH.Fc) - 1) < 0.2, sec.gap
    assert abs(sec.branch_gap() / (2 * TRUTH.Fc) - 1) < 0.2, sec.branch_gap()


def test_damping_section_in_the_gap(samples):
    sec = fs.damping_section(samples)
    assert TRUTH.s1 < sec.theta_c < TRUTH.s2
    assert np.all(np.abs(samples.q[sec.in_band] - sec.theta_c) <= sec.half_width)
    assert abs(sec.slope / TRUTH.C1 - 1) < 0.1, sec.slope
    assert abs(sec.jump / (2 * TRUTH.Fc) - 1) < 0.2, sec.jump


# -- files --------------------------------------------------------------------

def test_write_map_writes_every_file(written):
    out, paths = written
    assert [p.name for p in paths] == ["force_state_map.png", "stiffness_section.png",
                                       "damping_section.png", "force_state_map.csv",
                                       "force_state_map.npz"]
    for p in paths:
        assert p.exists() and p.stat().st_size > 1000, p
    for p in paths[:3]:
        w, h = png_size(p)
        assert 800 <= w <= 4000 and 500 <= h <= 3000, (p.name, w, h)
        assert p.stat().st_size > 30_000, p.name      # not a blank canvas
    assert not list(out.glob("*.part"))


def test_csv_header_units_and_rows(written, rec):
    out, _ = written
    lines = (out / "force_state_map.csv").read_text().splitlines()
    meta = [ln for ln in lines if ln.startswith("#")]
    units = [ln for ln in meta if ln.startswith("# units:")]
    assert units == ["# units: theta=rad, theta_dot=rad/s, f_mean=N*m, count=samples"]
    body = [ln for ln in lines if not ln.startswith("#")]
    assert body[0] == "theta,theta_dot,f_mean,count"
    rows = np.array([[float(x) for x in ln.split(",")] for ln in body[1:]])
    assert rows.shape == (41 * 41, 4)
    n_exc = sum(s.n_samples for s in rec.segments if s.kind != "rest")
    assert rows[:, 3].sum() == n_exc
    assert np.all(np.isnan(rows[rows[:, 3] == 0, 2])) and np.all(np.isfinite(rows[rows[:, 3] > 0, 2]))


def test_npz_matches_csv(written):
    out, _ = written
    d = np.load(out / "force_state_map.npz")
    assert d["f_mean"].shape == d["count"].shape == (41, 41)
    assert len(d["theta_edges"]) == 42 and abs(float(d["J"]) / PAPER_INERTIA - 1) < 0.05
    assert "theta=rad" in list(d["units"])


def test_translational_units_without_arm(rec, tmp_path):
    tr = replace(rec, arm_length_m=None)      # tip force [N] and displacement [m]
    s = fs.collect(tr)
    assert not s.rotational
    assert abs(s.J / (PAPER_INERTIA / 0.1 ** 2) - 1) < 0.05
    g = fs.grid_map(s.q, s.qd, s.f)
    path = fs.write_csv(s, g, tmp_path / "m.csv")
    assert "# units: theta=m, theta_dot=m/s, f_mean=N, count=samples" in path.read_text()
    lab = fs.axis_labels(False)
    assert "[m]" in lab["theta"] and "[m/s]" in lab["theta_dot"] and "[N]" in lab["f"]
