"""``rigctl check --plan IMPACT``: the modal set-up's check (rigctl.commands.check_modal)
on the simulated modal rig, through the same drivers as the shaker rig: it
passes on the healthy set-up and fails, with the reason, for a double hit, an
overload, a soft hammer tip, a noisy LDV and no hit at all."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomllib

from rigctl.commands.check_modal import force_drop_db

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "plans" / "impact-plate.toml"


def _plan(tmp_path, **keys):
    d = tomllib.loads(EXAMPLE.read_text())
    d.update(keys)
    lines = [f"{k} = {json.dumps(v)}" for k, v in d.items() if not isinstance(v, dict)]
    lines.append("[limits]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in d["limits"].items()]
    p = tmp_path / "plan.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def _check(tmp_path, sim_config=None, plan="impact"):
    args = [RIGCTL, "check", "--sim", "--fast", "--plan", str(plan)]
    if sim_config is not None:
        cfg = tmp_path / "modal.toml"
        cfg.write_text(sim_config)
        args += ["--sim-config", str(cfg)]
    return subprocess.run(args, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_check_passes_on_the_healthy_modal_set_up(tmp_path):
    r = _check(tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    for name in ("generator", "digitizer", "amplifier", "laser"):
        assert f"ok    {name} identity: rigctl SIM-" in out
    assert "ok    force at rest:" in out and "ok    velocity at rest:" in out
    assert ("hit check: hit once at node 9 component 3, the LDV at node 1 component 3 "
            "(point p001)") in out
    assert "ok    hammer hit: peak" in out and "ok    hit accepted" in out
    assert "ok    velocity response: peak" in out
    # a 1 ms half-sine (0.1 kg on a 1e6 N/m tip): |F(1 kHz)| / |F(0)| = 1/3, -9.5 dB
    assert "ok    force spectrum: falls 9.5 dB up to frf_max_hz = 1000 Hz" in out
    assert "FAIL" not in out and "loop check" not in out
    assert out.rstrip().endswith("check passed: the rig is ready")


@pytest.mark.parametrize("config, line", [
    ("[hammer]\ndouble_hits = [0]\n", "FAIL  hit accepted: double hit: a second impact"),
    ("[hammer]\noverload_hits = [0]\n", "FAIL  hit accepted: force overload: peak 21"),
    ("[hammer]\ntip_stiffness_n_m = 10000.0\n",
     "FAIL  force spectrum: falls "),
    ("[ldv]\nnoise_m_s = 0.01\n", "FAIL  velocity at rest: noise "),
])
def test_check_fails_with_the_reason(tmp_path, config, line):
    r = _check(tmp_path, config)
    assert r.returncode == 4, r.stdout + r.stderr
    assert line in r.stdout, r.stdout
    assert "check FAILED (1 problem(s))" in r.stdout, r.stdout
    if "tip_stiffness" in config:
        assert "use a harder hammer tip or lower frf_max_hz" in r.stdout
    if "ldv" in config:
        assert "skipping the hit check: the rig failed the checks above" in r.stdout


def test_no_hit_through_the_trigger_fails_after_the_timeout(tmp_path):
    plan = _plan(tmp_path, trigger_n=100.0, hit_timeout_s=3.0)
    r = _check(tmp_path, plan=plan)
    assert r.returncode == 4, r.stdout + r.stderr
    assert "FAIL  hammer hit: no hit through the trigger level 100 N within 3 s" in r.stdout


def test_force_drop_of_a_half_sine_is_its_analytic_spectrum():
    fs, T = 51200.0, 1e-3
    t = np.arange(int(2 * fs)) / fs
    f = np.where(t < T, np.sin(np.pi * t / T), 0.0)
    # |F(f)| ∝ |cos(pi f T)| / |1 - (2 f T)^2|: lowest line up to 1 kHz is 1 kHz, 1/3
    assert abs(force_drop_db(f, fs, 1000.0) - 20 * np.log10(3.0)) < 0.05
    assert force_drop_db(f, fs, 100.0) < 0.5
