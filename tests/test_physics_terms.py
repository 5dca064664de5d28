"""A physics term defined only here, outside the product, found by
``identify explain`` through the same registration a user's package makes;
and the entry-point loader reading a term from an installed distribution."""

import textwrap

import numpy as np
import pytest

from identify.explain import Model, explain
from identify.explain.output import build, summary
from identify.explain.response import Setup
from identify.physics import (
    ENTRY_POINT_GROUP,
    Term,
    Terms,
    load_entry_points,
    lookup,
    register,
    registered,
    unregister,
)
from identify.physics.baseline import HINGE, INERTIA, PRELOAD
from tests.test_explain import concealed

#: Detent pitch [rad]: the fin's rotation passes about five teeth.
PITCH = 0.01
#: Detent moment amplitude [N*m]: below the cubic case's 0.08 N*m, so the
#: raw signals and the baseline's NRMSE do not betray it.
DETENT_MOMENT = 0.05


class Detent(Term):
    """A sinusoidal detent of known tooth pitch: moment Md*sin(2*pi*q/pitch)."""
    name = "detent"
    pointwise = True
    units = {"Md": "{f}", "pitch": "{q}"}

    def columns(self, p, nl, ctx, k, name):
        return {"Md": np.sin(2 * np.pi * p.q / PITCH)}

    def elastic(self, coef, nl, q):
        w = 2 * np.pi / PITCH
        return coef["Md"] * np.sin(w * q), coef["Md"] * w * np.cos(w * q)

    def parameters(self, name, model, rotational):
        return {"Md": model.coef["Md"], "pitch": PITCH}

    def evidence(self, text, params):
        return text + f" Its teeth are {1e3 * PITCH:g} mrad apart."

    def simulate(self, name, model, sim):
        Md = model.coef["Md"]
        sim.extra.moments += (lambda x, v: Md * np.sin(2 * np.pi * x / PITCH),)
        return True


DETENT = Detent()


@pytest.fixture
def detent():
    register(DETENT)
    yield DETENT
    unregister(DETENT.name)


def _detent_recording():
    """The concealed-effect recording with the detent switched on the way
    the term itself tells the simulator (Term.simulate)."""
    sim = Setup(hinge={})
    assert DETENT.simulate("detent", Model(["detent"], coef={"Md": DETENT_MOMENT}), sim)
    return concealed(extra=sim.extra)


def test_user_term_is_found_on_a_recording_that_holds_it(detent):
    res = explain(_detent_recording())
    d = build(res)
    names = [f["physics"] for f in d["findings"]]
    assert names == ["detent"], names
    f = d["findings"][0]
    assert f["parameters"]["Md"] == pytest.approx(DETENT_MOMENT, rel=0.2)
    assert f["parameters"]["pitch"] == PITCH
    # Its units and its name reach the terminal as the built-in terms' do.
    text = summary(d, "detent.h5")
    assert "1. detent: Adding detent lowers" in text
    assert "Md = " in text and " N·m" in text.split("Md = ")[1].split(";")[0]
    assert "detent" in d["final"]["terms"]
    assert f["evidence"].endswith(". Its teeth are 10 mrad apart.")


def test_user_term_is_not_reported_without_it(detent):
    d = build(explain(concealed(seed=31)))
    assert d["findings"] == [], [f["physics"] for f in d["findings"]]
    # It was a candidate all the same.
    assert "detent" not in d["final"]["terms"]


def test_unregistered_term_is_not_a_candidate():
    assert "detent" not in registered().names
    with pytest.raises(KeyError):
        lookup("detent")


def test_terms_compose_with_plus():
    both = INERTIA + PRELOAD
    assert isinstance(both, Terms)
    assert both.names == ("inertia", "preload")
    # Adding a term already present keeps one copy, in first place.
    assert (both + INERTIA + DETENT).names == ("inertia", "preload", "detent")
    assert HINGE.names == ("inertia", "preload", "viscous_damping", "coulomb_friction", "freeplay")


def test_register_refuses_what_is_not_a_term():
    with pytest.raises(TypeError, match="not a physics term"):
        register(object())


def _dist(tmp_path, module, body, target):
    """A distribution installed in tmp_path: its module and a dist-info
    with an ``identify.physics`` entry point (as pip would write it)."""
    (tmp_path / f"{module}.py").write_text(textwrap.dedent(body))
    info = tmp_path / f"{module}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{target}\n")


def test_entry_point_loader_registers_a_term_from_an_installed_dist(tmp_path, monkeypatch):
    _dist(tmp_path, "quintic_plugin", """
        import numpy as np
        from identify.physics import Term

        class Quintic(Term):
            name = "quintic_stiffness_ep"
            pointwise = True

            def columns(self, p, nl, ctx, k, name):
                return {"k5": p.q ** 5}

        QUINTIC = Quintic()
        """, "quintic = quintic_plugin:QUINTIC")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert load_entry_points() == ["quintic_stiffness_ep"]
        t = lookup("quintic_stiffness_ep")
        assert type(t).__module__ == "quintic_plugin"
        assert t.pointwise and t.candidates(set(), ()) == [("quintic_stiffness_ep", None)]
        assert "quintic_stiffness_ep" in registered().names
    finally:
        unregister("quintic_stiffness_ep")


def test_broken_entry_point_is_reported_and_skipped(tmp_path, monkeypatch, capsys):
    _dist(tmp_path, "broken_plugin", "X = 1\n", "broken = broken_plugin:MISSING")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = registered().names
    assert load_entry_points() == []
    err = capsys.readouterr().err
    assert "physics entry point broken = broken_plugin:MISSING not loaded" in err
    assert registered().names == before


def test_baseline_given_as_a_composition():
    d = build(explain(concealed(seed=31), baseline=HINGE))
    assert d["baseline"]["terms"] == ["inertia", "preload", "viscous_damping", "coulomb_friction",
                                      "freeplay"]
    assert d["findings"] == []


def test_a_new_builtin_term_is_one_new_module(tmp_path, monkeypatch):
    """A module dropped into identify/physics/ is found with no edit
    elsewhere (here a folder added to the package's path)."""
    import sys

    import identify.physics as physics
    from identify.physics.registry import discover
    (tmp_path / "zz_backlash.py").write_text(textwrap.dedent("""
        from identify.physics import Term

        class Backlash(Term):
            name = "backlash_spring"
            pointwise = True

            def columns(self, p, nl, ctx, k, name):
                return {"kb": p.q * abs(p.q)}

        BACKLASH = Backlash()
        """))
    monkeypatch.setattr(physics, "__path__", [*physics.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "identify.physics.zz_backlash", raising=False)
    found = discover((physics.__path__, "identify.physics"), known=registered())
    assert [t.name for t in found] == ["backlash_spring"]
