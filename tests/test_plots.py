"""Figures of a fit (Fig. 5 and the overview) for a small simulated test."""

import struct

import numpy as np
import pytest

from identify import plots
from identify.fit import fit_recording
from identify.hinge import paper_hinge
from identify.synthetic import make_stepped_sine


@pytest.fixture(scope="module")
def rec():
    return make_stepped_sine(params=paper_hinge(), frequencies_hz=(15.0, 30.0),
                             levels=(1.0, 2.5, 5.0))


@pytest.fixture(scope="module")
def report(rec):
    return fit_recording(rec, n_boot=4)


@pytest.fixture(scope="module")
def written(rec, report, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    return out, plots.fit_figures(rec, report, out)


def png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


def test_one_figure_per_frequency_plus_overview(written, report):
    out, paths = written
    assert len(report.per_frequency) == 2
    assert [p.name for p in paths] == ["fit_15Hz.png", "fit_30Hz.png", "fit_overview.png"]
    for p in paths:
        w, h = png_size(p)
        assert 1000 <= w <= 4000 and 700 <= h <= 4000, (p.name, w, h)
        assert p.stat().st_size > 50_000, p.name       # drawn, not blank
    assert not list(out.glob("*.part"))


def test_frequency_labels():
    assert plots.freq_label(29.99997) == "30"
    assert plots.freq_label(12.5) == "12.5"
    assert plots.freq_label(5.000004) == "5"


def test_shown_curves_are_measured_and_model_of_the_row(rec, report):
    # What the figures draw: f = M - J*qdd with the row's J, and Eq. 3 of
    # the row's parameters at the same states; they agree on the strongest level.
    S = plots._Segments(rec, report)
    for row in report.per_frequency:
        segs = S.representative(row)
        assert len(segs) == 3
        levels = [S.level(s) for s in segs]
        assert levels == sorted(levels) and levels[-1] > 3 * levels[0]
        t, q, qd, f, model = S.states(row, segs[-1], S.window(row, segs[-1]))
        n_expect = round(plots.N_CYCLES * rec.sample_rate_hz / row.frequency_hz)
        assert abs(len(t) - n_expect) <= 1
        hd = S.hd
        sl = S.window(row, segs[-1])
        np.testing.assert_allclose(f, hd.load[sl] - row.params["J"] * hd.qdd[sl])
        assert S.nrmse(row, segs[-1]) < 0.05


def test_overview_without_bootstrap(rec, tmp_path):
    report = fit_recording(rec, n_boot=0)          # no standard errors to draw
    S = plots._Segments(rec, report)
    p = plots._overview_figure(S, tmp_path / "fit_overview.png")
    assert png_size(p)[0] > 1000 and p.stat().st_size > 50_000
