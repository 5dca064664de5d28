"""identify explain on the Bouc-Wen hysteretic benchmark (Noel & Schoukens
2016), rebuilt from its published equations by fixtures/make_boucwen.py:
from a linear baseline the only missing physics is hysteresis, and its loop
is Bouc-Wen's, not Dahl's."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fixtures"))
import make_boucwen  # noqa: E402

from identify.explain import explain  # noqa: E402
from identify.explain.output import build  # noqa: E402
from identify.explain.response import response_nrmse  # noqa: E402


@pytest.fixture(scope="module")
def multisine_run():
    rec = make_boucwen.recording("multisine", periods=2, seed=3)
    res = explain(rec, baseline="linear")
    return rec, res, build(res)


@pytest.fixture(scope="module")
def multisine(multisine_run):
    return multisine_run[2]


def test_boucwen_multisine_gives_hysteresis_alone(multisine):
    f = multisine["findings"]
    assert [x["physics"] for x in f] == ["hysteresis"], [(x["physics"], x["heldout_gain"]) for x in f]
    # No sensor coupling here: the coupling column's fitted corner (4.3 Hz,
    # a history integral taking part of the hysteresis) is no sensor's at a
    # 5 Hz drive, and the term is left out.
    assert multisine["baseline"]["chain"] == []
    p = f[0]["parameters"]
    assert p["form"] == "bouc_wen"
    # The published alpha = 5e4 N/m, beta*gamma = 800 1/m, beta*delta = -1100 1/m.
    assert p["alpha"] == pytest.approx(5e4, rel=0.15)
    assert p["beta_gamma"] == pytest.approx(800.0, rel=0.2)
    assert p["beta_delta"] == pytest.approx(-1100.0, rel=0.2)
    assert p["n"] == 1.0
    assert f[0]["heldout_nrmse_after"] < 0.5 * f[0]["heldout_nrmse_before"]


def test_boucwen_form_is_chosen_over_dahl_by_heldout_evidence(multisine):
    assert "Bouc-Wen" in multisine["findings"][0]["parameters"]["model"]
    # No other physics is a finding: what else improved is reported as rejected, with a reason.
    for r in multisine["rejected"]:
        assert r["physics"] != "hysteresis" and r["reason"]


def test_boucwen_sweep_gives_hysteresis_alone():
    rec = make_boucwen.recording("sweep", sweep_s=12.0, seed=4)
    f = build(explain(rec, baseline="linear"))["findings"]
    assert [x["physics"] for x in f] == ["hysteresis"], [(x["physics"], x["heldout_gain"]) for x in f]
    assert f[0]["parameters"]["form"] == "bouc_wen"
    # Located from the residual: the improvement lies around the resonance
    # (35.6 Hz), which the 5-150 Hz sweep over 12 s passes at about 2.5 s.
    w = f[0]["where"]
    assert w["frequency_basis"] == "sweep instantaneous frequency"
    assert all(b > a for a, b in w["time_spans_s"])
    # (a swept resonance responds most just after the sweep passes it)
    assert any(lo <= 40.0 and hi >= 33.0 for lo, hi in w["span_frequencies_hz"]), w
    assert any(a <= 2.6 <= b + 0.5 for a, b in w["time_spans_s"]), w["time_spans_s"]
    assert w["time_s"][1] - w["time_s"][0] < 6.0


def test_final_boucwen_model_is_simulated_and_its_response_beats_the_baseline(multisine_run):
    """The found Bouc-Wen element is simulated (identify.simulate steps it
    along the path): the recorded force through the final model gives the
    recorded displacement much better than through the linear baseline."""
    rec, res, d = multisine_run
    assert d["findings"][0]["parameters"]["form"] == "bouc_wen"
    base = response_nrmse(rec, res.baseline)
    final = response_nrmse(rec, res.final)
    assert base is not None and final is not None
    # Measured 0.30 -> 0.21 (a lightly damped resonance: the fitted J, 5 %
    # low, moves it).
    assert final < 0.8 * base, (base, final)
    # The benchmark's own parameters in the same model give its response
    # back (measured 0.048): what is left above is parameter error, not
    # the simulation of the element.
    true = res.final.copy()
    true.coef.update(J=2.0, C1=10.0, K=5e4, kh=5e4)
    true.nl["hysteresis"] = {"form": "bouc_wen", "a": 800.0, "d": -1100.0, "n": 1.0}
    assert response_nrmse(rec, true) < 0.08
