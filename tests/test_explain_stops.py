"""Stops that engage over a width (a real hinge's commonest departure from
Eq. 3's kinks) are a nuisance of every baseline with free play: fitted with
it, reported in ``baseline.form``, never a finding. Recordings from the
independent form-error simulator (identify.formsim), whose smooth stops
blend the stiffness over a width the engine's models do not share."""

import numpy as np
import pytest

from identify import formsim as F
from identify.explain import explain
from identify.explain.output import build, summary
from identify.hinge import paper_hinge
from identify.synthetic import PAPER_FREQUENCIES_HZ

LEVELS = (0.8, 1.8, 3.4, 6.0)
H0 = paper_hinge()
GAP = H0.s2 - H0.s1


def recording(stop_share, k3=0.0, seed=5):
    h = F.FormHinge.from_params(H0, stop_width=stop_share * GAP)
    d = F.stepped_sine(PAPER_FREQUENCIES_HZ, LEVELS, order=np.random.default_rng(seed).permutation(16),
                       min_duration_s=0.5, settle_s=0.2, rest_s=0.1)
    return F.simulate(h, d, sample_rate_hz=5000.0, chain=F.FormChain(noise_frac=0.01),
                      concealed=F.Concealed(k3=k3), seed=seed, rtol=1e-6)


@pytest.fixture(scope="module")
def smooth_null():
    return build(explain(recording(0.2)))


def test_smooth_stops_name_nothing_and_are_reported_with_the_baseline(smooth_null):
    d = smooth_null
    assert d["findings"] == [], d["findings"]
    (f,) = d["baseline"]["form"]
    assert f["term"] == "stop_engagement"
    # Blended over 20 % of the gap (+-10 %), between the two roundings:
    # measured 1.13 of the step over +-5 % and 0.13 over +-20 % (a kink
    # gives 0.006 and -0.001; +-20 % gives 0.63 and 0.64).
    assert f["rounded_over_5pct_of_gap"] > 0.7
    assert 0.9 < f["rounded_over_5pct_of_gap"] + f["rounded_over_20pct_of_gap"] < 1.6
    # The form is the baseline's, never the model's: a model written from
    # the JSON does not carry it.
    assert not any(k.startswith("stop_round") for k in d["final"]["parameters"])
    assert "stop_engagement" not in d["final"]["terms"] + d["baseline"]["terms"]
    assert "stops (fitted with the baseline)" in summary(d, "rec")


def test_kinked_stops_leave_the_rounding_near_zero():
    (f,) = build(explain(recording(0.0)))["baseline"]["form"]
    assert abs(f["rounded_over_20pct_of_gap"]) < 0.05
    assert abs(f["rounded_over_5pct_of_gap"]) < 0.1


def test_a_cubic_is_still_named_on_smooth_stops():
    d = build(explain(recording(0.2, k3=6000.0)))
    assert [x["physics"] for x in d["findings"]][:1] == ["cubic_stiffness"], d["findings"]
    # Found low (4120 measured): near the stops the rounding and the cubic
    # share the shape, and a smooth stop is what the baseline takes first.
    assert d["findings"][0]["parameters"]["k3"] == pytest.approx(6000.0, rel=0.4)


def test_a_linear_baseline_has_no_stops_to_round():
    from identify.explain.search import form_terms
    from identify.explain.search import Model
    assert form_terms(Model(["inertia", "linear_stiffness", "viscous_damping"])) == []
    assert form_terms(Model(["inertia", "freeplay", "viscous_damping"])) == ["stop_engagement"]
