"""identify explain on concealed data: one recording per catalogue entry at a
size the raw signals and the baseline's NRMSE do not betray, null
recordings that must give no finding, and the paper's own discovery from a
linear baseline."""

import json
import subprocess
import sys

import numpy as np
import pytest

from identify.explain import explain
from identify.explain.output import build
from identify.hinge import paper_hinge
from identify.simulate import ExtraTerms
from identify.synthetic import SensorChain, make_stepped_sine

LEVELS = (0.8, 1.8, 3.4, 6.0)          # N*m: inside the gap to well outside
ORDER = np.random.default_rng(5).permutation(16)   # segments in random order
J = paper_hinge().J


def concealed(extra=None, *, noise=0.01, delays=None, fs=2500.0, seed=21):
    return make_stepped_sine(params=paper_hinge(), levels=LEVELS, sample_rate_hz=fs,
                             chain=SensorChain(noise_frac=noise, delays_s=delays or {}),
                             extra=extra, seed=seed, order=ORDER)


def findings(rec, **kw):
    res = explain(rec, **kw)
    d = build(res)
    return res, d, d["findings"]


# (case, recording kwargs, physics, parameter, truth, relative tolerance)
CASES = [
    ("cubic", dict(extra=ExtraTerms(k3=3000.0)), "cubic_stiffness", "k3", 3000.0, 0.30),
    ("quadratic", dict(extra=ExtraTerms(c2=0.002)), "quadratic_damping", "c2", 0.002, 0.30),
    ("hysteresis", dict(extra=ExtraTerms(hysteresis_moment=0.05, hysteresis_stiffness=25.0)),
     "hysteresis", "Fh", 0.05, 0.30),
    ("drift", dict(extra=ExtraTerms(stiffness_change=0.03)), "parameter_drift", "stiffness_change",
     0.03, 0.40),
    ("mode", dict(extra=ExtraTerms(mode_frequency_hz=250.0, mode_inertia=0.05 * J)),
     "unmodelled_mode", "frequency_hz", 250.0, 0.10),
    ("delay", dict(delays={"displacement": 2e-4}), "sensor_delay", "delay_s", 2e-4, 0.25),
]


@pytest.mark.parametrize("case,kw,physics,param,truth,tol", CASES, ids=[c[0] for c in CASES])
def test_concealed_effect_is_named_first_and_alone(case, kw, physics, param, truth, tol):
    rec = concealed(**kw)
    res, d, f = findings(rec)
    # Concealed: the baseline alone already fits to a few percent.
    assert d["baseline"]["nrmse"] < 0.08
    assert f, "nothing found"
    assert f[0]["physics"] == physics, [x["physics"] for x in f]
    assert len(f) == 1, [x["physics"] for x in f]
    got = f[0]["parameters"][param]
    assert got == pytest.approx(truth, rel=tol), (param, got)
    assert f[0]["heldout_nrmse_after"] < f[0]["heldout_nrmse_before"]
    if physics == "sensor_delay":
        assert f[0]["parameters"]["channel"] == "displacement"
    for key in ("evidence", "where", "nrmse_before", "nrmse_after"):
        assert key in f[0]
    assert set(f[0]["where"]) >= {"state", "segments", "time_s", "frequency_hz", "state_range"}


@pytest.mark.parametrize("noise,fs", [(0.005, 2500.0), (0.02, 2500.0), (0.01, 5000.0)])
def test_null_recordings_give_no_finding(noise, fs):
    _, d, f = findings(concealed(noise=noise, fs=fs, seed=31))
    assert f == [], [(x["physics"], x["heldout_gain"], x["t"]) for x in f]
    assert d["final"]["terms"] == d["baseline"]["terms"]


def test_linear_baseline_discovers_freeplay_and_friction():
    """The paper's discovery by eye from Fig. 4, made from the data."""
    _, d, f = findings(concealed(seed=41), baseline="linear")
    names = [x["physics"] for x in f]
    assert set(names[:2]) == {"freeplay", "coulomb_friction"}, names
    fp = next(x for x in f if x["physics"] == "freeplay")["parameters"]
    h = paper_hinge()
    gap = h.s2 - h.s1
    assert abs(fp["s1"] - h.s1) < 0.05 * gap and abs(fp["s2"] - h.s2) < 0.05 * gap
    fc = next(x for x in f if x["physics"] == "coulomb_friction")["parameters"]["Fc"]
    assert fc == pytest.approx(h.Fc, rel=0.15)
    # The linear model's offset turns out to be the hinge's preload.
    assert names[2:] == ["preload"], names
    assert f[2]["parameters"]["P"] == pytest.approx(h.P, abs=0.1 * h.Fc)


def test_cli_explain_json(tmp_path):
    from identify.csvfile import write_csv
    path = tmp_path / "r.csv"
    write_csv(concealed(extra=ExtraTerms(c2=0.004)), path)
    out = tmp_path / "e.json"
    p = subprocess.run([sys.executable, "-m", "identify", "explain", str(path), "--json", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "quadratic_damping" in p.stdout
    d = json.loads(out.read_text())
    assert set(d) >= {"baseline", "findings", "final"}
    assert set(d["baseline"]) >= {"terms", "nrmse", "nrmse_heldout"}
    assert set(d["final"]) >= {"terms", "parameters", "nrmse", "nrmse_heldout",
                               "response_nrmse_baseline", "response_nrmse_final"}
    assert d["findings"][0]["physics"] == "quadratic_damping"


def test_cli_explain_bad_model_file(tmp_path):
    from identify.csvfile import write_csv
    path = tmp_path / "r.csv"
    write_csv(concealed(), path)
    bad = tmp_path / "m.json"
    bad.write_text('{"model": "hinge_eq3", "parameters": {"K1": 1}}')
    p = subprocess.run([sys.executable, "-m", "identify", "explain", str(path), "--baseline", str(bad)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "m.json" in p.stderr and "K2" in p.stderr
    assert "Traceback" not in p.stderr


def test_table1_trend_is_evidence_not_a_claim():
    """The paper's own observation: per-frequency fits with C1 falling with
    frequency (Table 1). The trend is reported with its per-frequency values;
    it names hysteresis only when a hysteresis term passes the held-out rule
    in explain's final model (issue 9: a significant trend of an estimate is
    not evidence by itself)."""
    from identify.trends import frequency_trends
    rec = make_stepped_sine(params=paper_hinge, levels=LEVELS, sample_rate_hz=2500.0,
                            chain=SensorChain(noise_frac=0.01), seed=51, order=ORDER)
    bare = frequency_trends(rec, n_boot=10)
    assert bare["exponent"] == pytest.approx(-0.39, abs=0.08)
    assert bare["significant"] and bare["indicates"] is None
    assert "no physics named" in bare["evidence"] and "hysteresis" not in bare["evidence"]
    per = bare["per_frequency"]
    assert per["frequency_hz"] == pytest.approx([5, 15, 30, 50], rel=0.01)
    assert per["C1"] == pytest.approx([0.211, 0.131, 0.102, 0.086], rel=0.2)
    res = explain(rec)
    tr = frequency_trends(rec, result=res, n_boot=10)
    if "hysteresis" in res.final.terms:
        assert tr["indicates"] == "hysteresis" and "passes the held-out rule" in tr["evidence"]
    else:
        assert tr["indicates"] is None and "no physics named" in tr["evidence"]


def test_no_trend_on_a_single_hinge():
    from identify.trends import frequency_trends
    rec = concealed(seed=52)
    tr = frequency_trends(rec, result=explain(rec), n_boot=10)
    assert tr["indicates"] is None
    assert "indicates" not in tr["evidence"] and "hysteresis" not in tr["evidence"]
