"""The force sensor's AC coupling (an IEPE sensor's first-order high-pass,
undeclared) is part of every explain baseline: fitted with it, reported
with it, never a finding. Without it a coupled force hides a cubic
stiffness (the form-error calibration's three missed cubics all had one)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

import identify.physics.coupling as coupling
from identify.explain import explain
from identify.explain.output import build, summary
from identify.simulate import ExtraTerms
from tests.test_explain import concealed


def coupled(rec, corner_hz):
    """The recording as a force sensor with a first-order high-pass at
    ``corner_hz``, read from rest, would have given it."""
    b, a = signal.butter(1, corner_hz, btype="highpass", fs=rec.sample_rate_hz)
    return replace(rec, channels={**rec.channels, "force": signal.lfilter(b, a, rec.channels["force"])})


@pytest.fixture(scope="module")
def cubic_coupled():
    return coupled(concealed(extra=ExtraTerms(k3=3000.0), seed=23), 0.03)


def test_coupled_force_does_not_hide_a_cubic(cubic_coupled):
    d = build(explain(cubic_coupled))
    assert [f["physics"] for f in d["findings"]] == ["cubic_stiffness"], d["findings"]
    assert d["findings"][0]["parameters"]["k3"] == pytest.approx(3000.0, rel=0.3)
    (c,) = d["baseline"]["chain"]
    assert c["channel"] == "force"
    assert c["corner_hz"] == pytest.approx(0.03, rel=0.05)


def test_without_the_coupling_the_same_recording_loses_the_cubic(cubic_coupled, monkeypatch):
    """What the coupling term is for: taken out, the baseline's misfit
    doubles and the cubic is no longer found."""
    with_it = build(explain(cubic_coupled))
    monkeypatch.setattr(coupling, "COUPLED", {})
    without = build(explain(cubic_coupled))
    assert without["baseline"]["chain"] == []
    assert without["findings"] == []
    assert with_it["baseline"]["nrmse"] < 0.6 * without["baseline"]["nrmse"]


def test_null_with_a_coupled_force_names_nothing_and_reports_the_corner():
    d = build(explain(coupled(concealed(seed=23), 0.1)))
    assert d["findings"] == []
    (c,) = d["baseline"]["chain"]
    assert c["corner_hz"] == pytest.approx(0.1, rel=0.03)
    # The chain is the recording's: a model written from this JSON does not carry it.
    assert "wc_force" not in d["final"]["parameters"] and "wc_force" not in d["baseline"]["parameters"]
    assert "ac_coupling" not in " ".join(d["final"]["terms"] + d["baseline"]["terms"])
    assert "force AC coupling corner 0.0" in summary(d, "rec")


def test_an_uncoupled_force_gives_a_corner_near_zero():
    d = build(explain(concealed(seed=23)))
    (c,) = d["baseline"]["chain"]
    assert abs(c["corner_hz"]) < 0.002, c
    assert np.isfinite(d["baseline"]["nrmse"])
    # noise around zero, of either sign, is no corner to print; a real one is
    for noise in (-4.2e-7, 4.2e-7):
        c["corner_hz"] = noise
        text = summary(d, "rec")
        assert "force AC coupling none" in text and "AC coupling corner" not in text
    c["corner_hz"] = 0.02
    assert "force AC coupling corner 0.02 Hz" in summary(d, "rec")
