"""Findings must be physics: a Duffing oscillator (no gap, no friction)
from a linear baseline gives cubic_stiffness alone; what else lowers the
error is reported as rejected with its reason, never as a finding."""

import numpy as np

from identify.explain import MIN_DELAY_SAMPLES, explain
from identify.explain.output import build
from identify.hinge import HingeParams, paper_hinge
from identify.simulate import ExtraTerms
from identify.synthetic import SensorChain, make_stepped_sine


def test_duffing_gives_cubic_alone_and_no_gap():
    K = 300.0
    h = HingeParams(K1=K, K2=K, K3=K, s1=-0.01, s2=0.01, C1=0.1, Fc=0.0, P=0.0, J=paper_hinge().J)
    rec = make_stepped_sine(params=h, frequencies_hz=(5.0, 15.0, 30.0), levels=(1.0, 2.5, 5.0),
                            sample_rate_hz=2500.0, min_duration_s=0.6, extra=ExtraTerms(k3=2e5),
                            chain=SensorChain(noise_frac=0.01), seed=8,
                            order=np.random.default_rng(8).permutation(9))
    d = build(explain(rec, baseline="linear"))
    names = [f["physics"] for f in d["findings"]]
    assert names == ["cubic_stiffness"], [(f["physics"], f["heldout_gain"]) for f in d["findings"]]
    assert d["findings"][0]["parameters"]["k3"] > 0
    for r in d["rejected"]:
        assert r["reason"], r
        if r["physics"] == "freeplay":
            assert "gap" in r["reason"] or "negative stiffness" in r["reason"]
        if r["physics"] == "sensor_delay":
            assert "ms" in r["reason"]
    assert MIN_DELAY_SAMPLES > 0
