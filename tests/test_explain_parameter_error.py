"""identify explain --baseline MODEL.json --fixed: a simulation with wrong
numbers is told from missing physics. Refitting the model's own parameters
comes first (parameter_error, naming which are off and by how much), then
physics is searched on top."""

import json
import re

import pytest

from identify.explain import explain, model_from_file
from identify.explain.output import build
from identify.hinge import paper_hinge
from identify.simulate import ExtraTerms
from tests.test_explain import concealed

H = paper_hinge()


def fixed_model(tmp_path, **changes):
    p = {k: getattr(H, k) for k in ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J")}
    p.update(changes)
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"model": "hinge_eq3", "parameters": p}))
    return model_from_file(path, fixed=True)


def run(rec, model):
    d = build(explain(rec, baseline=model))
    return d, [f["physics"] for f in d["findings"]]


def test_wrong_numbers_give_parameter_error_and_no_physics(tmp_path):
    # The model's K2 is 8 % too high and its s2 0.4 mrad too low.
    model = fixed_model(tmp_path, K2=1.08 * H.K2, s2=H.s2 - 4e-4)
    d, names = run(concealed(seed=61), model)
    assert names == ["parameter_error"], names
    pe = d["findings"][0]["parameters"]
    assert set(pe["off"]) == {"K2", "s2"}, pe["off"]
    ch = pe["changes"]
    assert ch["K2"]["refit"] == pytest.approx(H.K2, rel=0.03)
    assert ch["s2"]["refit"] - ch["s2"]["model"] == pytest.approx(4e-4, abs=1.5e-4)
    # Either change may come first ("K2 is 7.5 % lower than the model's, s2
    # 0.39 mrad higher" or the other way round).
    assert re.search(r"K2 (is )?[\d.]+ % lower", pe["summary"]), pe["summary"]
    assert re.search(r"s2 (is )?[\d.]+ mrad higher", pe["summary"]), pe["summary"]
    assert "than the model's" in pe["summary"]
    assert "K2" in d["findings"][0]["evidence"]


def test_wrong_numbers_and_a_concealed_cubic_give_both(tmp_path):
    model = fixed_model(tmp_path, K2=1.08 * H.K2, s2=H.s2 - 4e-4)
    d, names = run(concealed(extra=ExtraTerms(k3=3000.0), seed=62), model)
    assert sorted(names) == ["cubic_stiffness", "parameter_error"], names
    k3 = next(f for f in d["findings"] if f["physics"] == "cubic_stiffness")["parameters"]["k3"]
    assert k3 == pytest.approx(3000.0, rel=0.3)


def test_right_numbers_give_no_physics(tmp_path):
    """The simulator's own numbers: no physics. The inertia the recording
    chain shows is about 2 % below the simulator's J (anti-alias filtering
    of the acceleration and the integrator's own error, the known J bias),
    which the inertia-dominated in-gap mode makes visible: if anything is
    named it is J alone, by less than 3 %."""
    d, names = run(concealed(seed=63), fixed_model(tmp_path))
    assert set(names) <= {"parameter_error"}, names
    if names:
        pe = d["findings"][0]["parameters"]
        assert pe["off"] == ["J"], pe["off"]
        assert abs(pe["changes"]["J"]["relative"]) < 0.03
