"""``identify explain REC --baseline FIN.toml``: the recording against the
coupled nonlinear fin (issue 13). Recordings are simulated here
(identify.fin.concealed, the cases of fixtures/make_fin_recordings.py):
a 2 s random tip force of 30 N rms (10 Hz–3 kHz) on the fin with Table 1's
hinge (free play, friction, preload), 0.3 % sensor noise on every channel,
one concealed effect each."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from identify.errors import RecordingError
from identify.explain.fin_baseline import explain_fin
from identify.explain.fin_output import build, summary
from identify.fin.concealed import Drive, fin_recording, simulate_true
from identify.fin.finfile import read_fin_model, write_fin_model
from identify.fin.model import build_model
from identify.fin.newmark import simulate
from identify.fin.sampling import decimate, interpolate, steps_for
from identify.fin.tangent import branches, respond
from identify.hinge import paper_hinge

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "fixtures"))
from make_fin_recordings import CASES, spec  # noqa: E402

_results: dict = {}


#: Record length of the checks (the fixture script writes 2 s records).
DURATION_S = 1.0


def _explained(effect, seed=1):
    key = (effect, seed)
    if key not in _results:
        amount, mb = CASES[effect]
        s = spec(mb)
        rec = fin_recording(s, effect, amount, seed=seed, drive=Drive(duration_s=DURATION_S))
        res = explain_fin(rec, s)
        _results[key] = (rec, res, build(res))
    return _results[key]


def _heldout_total(d):
    return sum(d.values())


# --- the fin model file ------------------------------------------------------

def test_fin_model_file_inline_and_by_reference(tmp_path):
    write_fin_model(spec(3), tmp_path / "a.toml")
    s = read_fin_model(tmp_path / "a.toml")
    assert (s.modes_a, s.modes_b, s.fixed, s.zeta) == (1, 3, True, 0.005)
    assert s.hinge.K2 == pytest.approx(61.22) and s.hinge.Fc == pytest.approx(0.2)
    (tmp_path / "h.json").write_text(json.dumps({"model": "hinge_eq3", "parameters": dict(
        K1=300.0, K2=50.0, K3=400.0, s1=-0.004, s2=0.01, C1=0.1, Fc=0.1, P=0.0, J=4e-4)}))
    (tmp_path / "b.toml").write_text('[fin]\nmodes_b = 4\nfixed = true\nthick_b = 0.009\n[hinge]\nmodel = "h.json"\n')
    s = read_fin_model(tmp_path / "b.toml")
    assert s.modes_b == 4 and s.hinge.K2 == 50.0 and s.geometry.thick_b == 0.009
    assert s.modes_a == 1 and s.zeta == 0.005          # defaults


@pytest.mark.parametrize("text, msg", [
    ("[fin]\nmodes_b = 0\n[hinge]\nmodel='x.json'\n", "modes_b is 0, expected a whole number >= 1"),
    ("[fin]\nmode_b = 3\n[hinge]\nmodel='x.json'\n", "unknown key 'mode_b'"),
    ("[fin]\n[hinge]\nK1=1\nK2=1\nK3=1\ns1=0\ns2=1\nC1=0\nFc=0\n", "[hinge] lacks P"),
    ("[fin]\n[hinge]\nK1=1\nK2=1\nK3=1\ns1=1\ns2=0\nC1=0\nFc=0\nP=0\n", "s1 = 1.0 is not below s2 = 0.0"),
    ("[fin]\n[hinge]\nK1=-1\nK2=1\nK3=1\ns1=0\ns2=1\nC1=0\nFc=0\nP=0\n", "[hinge] K1 is -1, expected > 0"),
    ("[fin]\nzeta = 'a'\n[hinge]\nmodel='x.json'\n", "[fin] zeta is 'a', expected a finite number"),
    ("[fin]\n[hinge]\nmodel='missing.json'\n", "not found"),
    ("[fin\n", "not a TOML fin model file"),
    ("[hinge]\nmodel='x.json'\n", "needs a [fin] table"),
])
def test_fin_model_file_bad_input_is_one_clear_error(tmp_path, text, msg):
    p = tmp_path / "f.toml"
    p.write_text(text)
    with pytest.raises(RecordingError) as e:
        read_fin_model(p)
    assert msg in str(e.value) and str(p) in str(e.value)


def test_cli_bad_fin_model_is_one_line_exit_2(tmp_path):
    rec = fin_recording(spec(6), "none", 0.0, seed=5, drive=_short())
    from identify.csvfile import write_csv
    write_csv(rec, tmp_path / "r.csv")
    (tmp_path / "f.toml").write_text("[fin]\nmodes_a = -1\n[hinge]\nmodel='h.json'\n")
    p = subprocess.run([sys.executable, "-m", "identify", "explain", str(tmp_path / "r.csv"), "--baseline",
                        str(tmp_path / "f.toml"), "--json", str(tmp_path / "o.json")],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "modes_a is -1" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o.json").exists()


def test_a_recording_without_the_fin_channels_is_refused():
    rec = fin_recording(spec(6), "none", 0.0, seed=5, drive=_short())
    rec = replace(rec, channels={k: v for k, v in rec.channels.items() if k != "acceleration"})
    with pytest.raises(RecordingError, match="lacks acceleration"):
        explain_fin(rec, spec(6))


def _short():
    return Drive(duration_s=0.2)


# --- the simulation the engine stands on ---------------------------------------

def test_tangent_model_is_the_derivative_of_the_simulation():
    """On a linear hinge the tangent-linear response to a hinge-line spring
    equals the finite difference of two simulations within 0.1 %."""
    m = build_model()
    hp = paper_hinge().replace(K1=61.22, K3=61.22, Fc=0.0)
    h, n = 5e-5, 4000
    F = np.sin(2 * np.pi * 80 * h * np.arange(n + 1)) * 10 + np.sin(2 * np.pi * 1200 * h * np.arange(n + 1)) * 5
    r = simulate(m, hp, lambda t: F, h, n, locate_events=False)
    dk = 1e-4 * hp.K2
    r2 = simulate(replace(m, Ks=m.Ks + dk * np.outer(m.e, m.e)), hp, lambda t: F, h, n, locate_events=False)
    d, a = respond(m, hp, h, branches(hp, r.phi, r.dphi), m.e, -r.phi)
    for fd, tl in ((r2.y[:, 0] - r.y[:, 0], d[:, 0, 0] * dk), (r2.ydd[:, 0] - r.ydd[:, 0], a[:, 0, 0] * dk)):
        assert np.linalg.norm(fd - tl) / np.linalg.norm(fd) < 1e-3


def test_true_fin_simulator_without_an_effect_is_the_fin_simulation():
    """The fixtures' own step loop reproduces identify.fin.newmark on the
    nonlinear hinge (same steps, no events) to 1e-9."""
    m = build_model()
    hp = paper_hinge()
    fs, n = 10000.0, 2000
    F = 30 * np.sin(2 * np.pi * 70 * np.arange(n) / fs)
    S = 4
    y, a, phi = simulate_true(m, hp, F, fs, S)
    Fs = interpolate(F, S)
    r = simulate(m, hp, lambda t: Fs, 1 / (S * fs), S * (n - 1), locate_events=False)
    assert np.max(np.abs(y - decimate(r.y[:, 0], S))) < 1e-9 * np.max(np.abs(y))
    assert np.max(np.abs(a - decimate(r.ydd[:, 0], S))) < 1e-9 * np.max(np.abs(a))


# --- the checks of issue 13 ------------------------------------------------------

def _missing_mode_hz():
    """The truncated-mode case's missing mode as the recording shows it: the
    true fin's mode with no partner within 3 % in the reduced model, at the
    frequency average-acceleration Newmark gives it (steps_for(10 kHz) steps
    per 100 µs sample)."""
    k2 = paper_hinge().K2
    true = build_model(1, 6).frequencies_hz(k2)
    red = build_model(1, 2).frequencies_hz(k2)
    miss = [f for f in true if f < 4000 and np.min(np.abs(red - f)) > 0.03 * f]
    assert len(miss) == 1
    h = 1e-4 / steps_for(1e4)
    return 2 / h * np.arctan(2 * np.pi * miss[0] * h / 2) / (2 * np.pi)


EXPECT = {
    "interface_stiffness": ("interface_stiffness", "k_interface", 0.03 * 61.22, 0.10),
    "nonproportional_damping": ("nonproportional_damping", "c_damper", 0.8, 0.15),
    # first order through a hinge with friction: the cubic's size is found within 40 %
    "cubic_stiffness": ("cubic_stiffness", "k3", 4e4, 0.4),
    "sensor_delay": ("sensor_delay", "tau", 3e-5, 0.05),
    "truncated_mode": ("unmodelled_mode", "frequency_hz", None, 0.03),
}


@pytest.mark.parametrize("effect", list(EXPECT))
def test_concealed_effect_is_named_first_and_alone(effect):
    rec, res, d = _explained(effect)
    name, key, truth, tol = EXPECT[effect]
    # the concealed effect is 1-4 % of the recorded displacement
    clean = fin_recording(spec(CASES[effect][1]), "none", 0.0, seed=1, drive=Drive(duration_s=DURATION_S))
    size = np.std(rec.channels["displacement"] - clean.channels["displacement"]) / np.std(clean.channels["displacement"])
    assert 0.01 <= size <= 0.04
    assert [f["physics"] for f in d["findings"]] == [name]
    f = d["findings"][0]
    assert f["heldout_gain"] >= 0.2 and f["p_value"] <= 0.01
    assert _heldout_total(d["final"]["nrmse_heldout"]) < 0.8 * _heldout_total(d["baseline"]["nrmse_heldout"])
    truth = _missing_mode_hz() if truth is None else truth
    assert f["parameters"][key] == pytest.approx(truth, rel=tol)
    if effect == "nonproportional_damping":
        from identify.fin.geometry import build_fin
        assert f["parameters"]["node"] == int(build_fin().tip_b[-1])      # B's tip corner
    if effect == "sensor_delay":
        assert f["parameters"]["channel"] == "displacement"
    assert f["where"]["time_spans_s"] and f["where"]["frequency_range_hz"]
    text = summary(d, rec.source)
    assert f"1. {name}:" in text and "held-out NRMSE" in text


def test_where_puts_a_truncated_mode_at_its_frequency():
    _, _, d = _explained("truncated_mode")
    w = d["findings"][0]["where"]
    fm = _missing_mode_hz()
    assert w["frequency_range_hz"][0] <= fm <= w["frequency_range_hz"][1]
    assert w["frequency_peak_hz"] == pytest.approx(fm, rel=0.03)
    assert w["channel_share"]["acceleration"] > 0.5


def test_final_model_simulated_reproduces_the_recording_better():
    """The interface spring carried into the fin simulation itself (no
    linearisation) lowers the response NRMSE on the displacement."""
    _, _, d = _explained("interface_stiffness")
    fin = d["final"]
    assert fin["response_simulated"]
    assert fin["response_nrmse"]["displacement"] < 0.5 * d["baseline"]["nrmse"]["displacement"]


@pytest.mark.parametrize("seed", [2, pytest.param(3, marks=pytest.mark.slow), pytest.param(4, marks=pytest.mark.slow)])
def test_null_recordings_give_no_finding(seed):
    _, _, d = _explained("none", seed)
    assert d["findings"] == []
    assert d["final"]["terms"] == []


def test_cli_explain_against_the_fin(tmp_path):
    from identify.cli import main
    from identify.csvfile import write_csv
    amount, mb = CASES["sensor_delay"]
    write_fin_model(spec(mb), tmp_path / "fin.toml")
    write_csv(fin_recording(spec(mb), "sensor_delay", amount, seed=1, source="d", drive=Drive(duration_s=DURATION_S)),
              tmp_path / "d.csv")
    rc = main(["explain", str(tmp_path / "d.csv"), "--baseline", str(tmp_path / "fin.toml"),
               "--json", str(tmp_path / "o.json"), "--plots", str(tmp_path / "rep")])
    assert rc == 0
    d = json.loads((tmp_path / "o.json").read_text())
    assert [f["physics"] for f in d["findings"]] == ["sensor_delay"]
    assert d["baseline"]["modes_b"] == mb and d["baseline"]["reduced_dof"] == 41
    assert (tmp_path / "rep" / "fin_residuals.png").stat().st_size > 10_000


@pytest.mark.slow
def test_verify_writes_a_fin_model_explain_reads(tmp_path):
    from identify.cli import main
    rc = main(["verify", "--out", str(tmp_path / "v"), "--only", "linear", "--modes-b", "3",
               "--model-out", str(tmp_path / "fin.toml")])
    assert rc == 0
    s = read_fin_model(tmp_path / "fin.toml")
    assert (s.modes_a, s.modes_b, s.fixed) == (1, 3, True)
    assert s.hinge.K1 == pytest.approx(paper_hinge().K1) and s.hinge.P == pytest.approx(paper_hinge().P)


def test_a_users_fin_term_joins_the_fin_search():
    """A registered FinTerm (here a second hinge-line spring under another
    name) is tried by the fin search like the built-in entries."""
    from identify.physics import register, unregister
    from identify.physics.structural import FinTerm

    class MySpring(FinTerm):
        name = "my_spring"
        fin_units = {"k_mine": "N·m/rad"}

        def fin_loads(self, fc):
            return {None: (fc.model.e, -fc.phi)}

    register(MySpring())
    try:
        amount, mb = CASES["interface_stiffness"]
        rec = fin_recording(spec(mb), "interface_stiffness", amount, seed=1, drive=Drive(duration_s=DURATION_S))
        res = explain_fin(rec, spec(mb))
    finally:
        unregister("my_spring")
    # same first-order gain (the built-in spring can also be refined by
    # re-simulation, explain.fin_refine; the user's term has no fin_simulate)
    # (the first physics round: round 0 is parameter_error's, explain.fin_parameters)
    rnd = next(r for r in res.trials if any(t.term == "my_spring" for t in r))
    first = {t.term: getattr(t, "refined", {}).get("first_order_gain", t.gain) for t in rnd}
    assert first["my_spring"] == pytest.approx(first["interface_stiffness"], rel=1e-6)
    assert [t.term for t in res.steps] == ["interface_stiffness"]


def test_a_large_hinge_line_spring_is_refined_by_re_simulation():
    """A spring of 25 % of K2 (the in-gap hinge mode moves ~12 %): the
    first-order estimate along the baseline trajectory is far off (it was
    11.3 for 15.3 N·m/rad); the Gauss–Newton refinement by re-simulation
    (explain.fin_refine) takes it to the truth within 2 % and the re-simulated
    final model reproduces the recording near its noise."""
    s = spec(6)
    rec = fin_recording(s, "interface_stiffness", 0.25, seed=1, drive=Drive(duration_s=DURATION_S))
    res = explain_fin(rec, s)
    d = build(res)
    assert [f["physics"] for f in d["findings"]] == ["interface_stiffness"]
    f = d["findings"][0]
    truth = 0.25 * s.hinge.K2
    assert f["parameters"]["k_interface"] == pytest.approx(truth, rel=0.02)
    assert 2 <= f["refinement_iterations"] <= 6
    first = next(t for t in res.trials[0] if t.term == "interface_stiffness")
    k1 = first.refined["first_order_coef"][("interface_stiffness", "k_interface")]
    assert abs(k1 - truth) > 0.1 * truth          # first order alone would not do
    assert f["heldout_gain"] >= 0.5 and f["p_value"] <= 0.01
    fin = d["final"]
    assert fin["response_simulated"]
    assert fin["response_nrmse"]["displacement"] < 0.05 * d["baseline"]["nrmse"]["displacement"]
