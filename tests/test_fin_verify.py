"""Verification runs of the coupled fin: Fig. 17 and Fig. 2 patterns, the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from identify.fin.model import build_model
from identify.fin.verify import random_levels, stepped_sweep
from identify.hinge import paper_hinge


@pytest.fixture(scope="module")
def fixed():
    return build_model(fixed=True)


def test_fig17_first_frequency_rises_from_k2_towards_k1_k3(fixed):
    # no friction: at the lowest level the hinge stays in its gap (K2)
    hp = paper_hinge().replace(Fc=0.0, J=0.0)
    f_k = {k: fixed.frequencies_hz(getattr(hp, k), 1)[0] for k in ("K1", "K2", "K3")}
    r = random_levels(fixed, hp, [0.1, 10.0, 100.0, 1000.0], duration=3.0, nperseg=2048)
    F = np.array([x["first_frequency_hz"] for x in r["levels"]])
    U = np.array([x["uncertainty_hz"] for x in r["levels"]])
    assert F[0] == pytest.approx(f_k["K2"], abs=2 * U[0] + 1.0)
    assert np.all(np.diff(F) >= -(U[1:] + U[:-1]))          # monotone within its uncertainty
    assert F[-1] > F[0] + 0.7 * (min(f_k["K1"], f_k["K3"]) - F[0])
    assert F[-1] <= max(f_k["K1"], f_k["K3"]) + 2 * U[-1]


def test_fig2_jump_at_mid_level_not_at_low_level(fixed):
    hp = paper_hinge().replace(Fc=0.0, C1=0.01, J=0.0)
    fr = np.geomspace(50.0, 160.0, 14)
    low = stepped_sweep(fixed, hp, 0.05, fr, hold_cycles=30, measure_cycles=6)
    mid = stepped_sweep(fixed, hp, 3.0, fr, hold_cycles=20, measure_cycles=6)
    # what is left between the branches at a low level is the unsettled transient of each step
    assert not low["jump"] and low["max_up_down_ratio"] < 1.1
    assert mid["jump"] and mid["jump_separation_percent"] >= 5.0
    assert mid["peak_up_hz"] > mid["peak_down_hz"]
    # the identified hinge damping (C1 = 0.132) is too high for a jump at the same level
    damped = stepped_sweep(fixed, hp.replace(C1=0.132), 3.0, fr, hold_cycles=12, measure_cycles=4)
    assert not damped["jump"]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "identify", *args], capture_output=True, text=True)


def test_verify_cli_writes_the_report(tmp_path):
    # the hinge as `identify fit --model-out` writes it
    f = tmp_path / "m.json"
    f.write_text(json.dumps({"model": "hinge_eq3", "units": {}, "parameters": paper_hinge().as_dict()}))
    out = tmp_path / "rep"
    p = _run("verify", "--out", str(out), "--hinge", str(f), "--only", "linear,sine40", "--quick",
             "--json", str(tmp_path / "v.json"))
    assert p.returncode == 0, p.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["modes"] == {"A": 1, "B": 6}
    assert rep["hinge"]["K2"] == paper_hinge().K2
    assert rep["linear"]["fixed"]["K2"]["reduced_hz"][0] == pytest.approx(61.4, rel=0.03)
    assert all(rep["linear"]["fixed"][k]["mac_diagonal_ok"] for k in ("K1", "K2", "K3"))
    # free–free: the paper's 1 mode of A misses A's bending; the converged reduction does not
    conv = rep["linear"]["free_converged"]
    assert all(conv[k]["mac_diagonal_ok"] for k in ("K1", "K2", "K3"))
    assert all(max(abs(e) for e in conv[k]["reduction_error_percent"]) <= 1.0 for k in ("K1", "K2", "K3"))
    assert conv["K1"]["modes"]["A"] > 1 and conv["K1"]["modes"]["B"] == 6
    assert rep["linear"]["free"]["K1"]["modes"] == {"A": 1, "B": 6}
    assert "free_converged" in p.stdout
    assert 0 < rep["sine40"]["nrmse"] < 0.2
    for f in rep["figures"]:
        assert (out / f).stat().st_size > 10_000
    assert json.loads((tmp_path / "v.json").read_text())["reduced_size"] == rep["reduced_size"]
    assert "Table 4" in p.stdout and "154.8" in p.stdout


@pytest.mark.parametrize("args, msg", [
    (["--hinge", "nope.json"], "not found"),
    (["--only", "linear,banana"], "banana"),
    (["--levels", "1,x"], "--levels"),
    (["--modes-b", "0"], "--modes-b"),
])
def test_verify_bad_input_is_one_line_exit_2(tmp_path, args, msg):
    out = tmp_path / "rep"
    p = _run("verify", "--out", str(out), *args)
    assert p.returncode == 2
    assert msg in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_verify_rejects_a_bad_model_file(tmp_path):
    f = tmp_path / "m.json"
    f.write_text(json.dumps({"model": "hinge_eq3", "units": {}, "parameters": {**paper_hinge().as_dict(), "s1": 0.03}}))
    p = _run("verify", "--out", str(tmp_path / "r"), "--hinge", str(f), "--only", "linear")
    assert p.returncode == 2 and "s1 < s2" in p.stderr and str(f) in p.stderr
    f.write_text(json.dumps({"model": "hinge_eq3", "parameters": {"K1": 1.0}}))
    p = _run("verify", "--out", str(tmp_path / "r"), "--hinge", str(f))
    assert p.returncode == 2 and "K2" in p.stderr
    assert not (tmp_path / "r").exists()


def test_converged_free_reduction_matches_the_full_model():
    from identify.fin.model import full_modes
    from identify.fin.verify import converged_free
    from identify.structure.mac import mac
    hp = paper_hinge().replace(J=0.0)
    m = converged_free(1, 6, hp)
    # the smallest such reduction: one mode of A fewer is not within 1 %
    worse = build_model(m.modes_a - 1, 6, fixed=False)
    fr_w, ff_w = worse.frequencies_hz(hp.K1, 6), full_modes(worse, hp.K1, 6)[0]
    assert np.max(np.abs(fr_w / ff_w - 1)) > 0.01
    fr, V = m.frequencies_hz(hp.K1, 6, shapes=True)
    ff, U, rows = full_modes(m, hp.K1, 6)
    assert np.max(np.abs(fr / ff - 1)) <= 0.01
    assert np.all(np.diag(mac(m.T[rows] @ V, U)) >= 0.9)
    with pytest.raises(ValueError, match="not within"):
        converged_free(1, 6, hp, max_modes_a=1)
