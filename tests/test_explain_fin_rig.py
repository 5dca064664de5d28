"""``identify explain REC --baseline FIN.toml`` on the simulated rig's own
fin recordings: ``rigctl run random --sim --fast`` with ``[sim] structure =
"fin"`` (the whole instrument path: generator, amplifier, shaker, stinger,
sensors, digitizer, conditioning, HDF5), 2 s per level at the plan's three
levels. The fin model given to explain is the rig's own fin (1 + 6 modes,
Table 1's hinge); the recordings differ from it only by what the rig
conceals (here: nothing, or a hinge-line spring of 3 % of K2)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from identify.hinge import paper_hinge

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
K2 = paper_hinge().K2
#: the rig's non-modal damper [N·s/m] at B's trailing tip corner
DAMPER_C = 1.5

FIN_TOML = """[fin]
modes_a = 1
modes_b = 6
fixed = true
zeta = 0.005
[hinge]
K1 = 373.67
K2 = 61.22
K3 = 424.09
s1 = -0.0048
s2 = 0.0194
C1 = 0.132
Fc = 0.2
P = -0.108
"""

#: rig name -> (sim config, modes of B in the explain model, random band [Hz])
RIGS = {
    "null": ('[sim]\nstructure = "fin"\n', 6, "10,400"),
    "iface": ('[sim]\nstructure = "fin"\n[fin.interface_stiffness]\nenabled = true\n'
              f'stiffness_nm_per_rad = {0.03 * K2!r}\n', 6, "10,400"),
    # 25 % of K2: the in-gap hinge mode moves ~12 %; first order named it cubic_stiffness
    "iface25": ('[sim]\nstructure = "fin"\n[fin.interface_stiffness]\nenabled = true\n'
                f'stiffness_nm_per_rad = {0.25 * K2!r}\n', 6, "10,400"),
    "damper": ('[sim]\nstructure = "fin"\n[fin.nonproportional_damping]\nenabled = true\n'
               f'damping_n_s_per_m = {DAMPER_C!r}\nlocation = "tip_trailing"\n', 6, "10,400"),
}

_cache: dict = {}


def _explained(tmp_path_factory, name):
    if name not in _cache:
        sim, modes_b, band = RIGS[name]
        d = tmp_path_factory.mktemp(f"finrig_{name}")
        (d / "sim.toml").write_text(sim)
        (d / "fin.toml").write_text(FIN_TOML.replace("modes_b = 6", f"modes_b = {modes_b}"))
        r = subprocess.run([str(BIN / "rigctl"), "run", "random", "--sim", "--fast", "--sim-config", "sim.toml",
                            "--duration", "2", "--band", band, "--out", "rec.h5"],
                           cwd=d, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        r = subprocess.run([str(BIN / "identify"), "explain", "rec.h5", "--baseline", "fin.toml",
                            "--json", "out.json"], cwd=d, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        _cache[name] = json.loads((d / "out.json").read_text())
    return _cache[name]


def test_null_rig_recording_agrees_with_its_own_model_and_names_nothing(tmp_path_factory):
    """The rig running exactly the model's fin: no finding, and the baseline
    misfit near the noise (it was 1 % / 12 % displacement / acceleration
    while the rig stepped once per sample)."""
    d = _explained(tmp_path_factory, "null")
    assert d["findings"] == [], [f["physics"] for f in d["findings"]]
    nr = d["baseline"]["nrmse"]
    assert nr["displacement"] < 0.01 and nr["acceleration"] < 0.03, nr


def test_interface_stiffness_of_3_percent_is_named_first_and_alone(tmp_path_factory):
    d = _explained(tmp_path_factory, "iface")
    names = [f["physics"] for f in d["findings"]]
    assert names == ["interface_stiffness"], names
    k = d["findings"][0]["parameters"]["k_interface"]
    assert abs(k - 0.03 * K2) < 0.25 * 0.03 * K2, k


def _size_ok(d):
    """The concealed effect is 1-4 % of the recorded displacement: the
    baseline misfit there (the null's is 0.4 %, noise and the rig's own
    sampling) is in that range."""
    nr = d["baseline"]["nrmse"]["displacement"]
    assert 0.01 <= nr <= 0.045, nr


def test_a_large_hinge_line_spring_is_named_interface_stiffness_after_refinement(tmp_path_factory):
    """25 % of K2: first-order columns along the baseline trajectory named it
    cubic_stiffness (k_interface's first-order estimate was 7.9 for 15.3);
    the Gauss-Newton refinement by re-simulation names it alone, within 10 %."""
    d = _explained(tmp_path_factory, "iface25")
    names = [f["physics"] for f in d["findings"]]
    assert names == ["interface_stiffness"], names
    f = d["findings"][0]
    assert f["parameters"]["k_interface"] == pytest.approx(0.25 * K2, rel=0.10)
    assert f["refinement_iterations"] >= 2
    assert f["heldout_gain"] >= 0.3 and f["p_value"] <= 0.01
    assert d["final"]["response_simulated"]
    assert d["final"]["response_nrmse"]["displacement"] < 0.2 * d["baseline"]["nrmse"]["displacement"]


def test_a_non_modal_damper_is_named_with_its_size(tmp_path_factory):
    d = _explained(tmp_path_factory, "damper")
    _size_ok(d)
    names = [f["physics"] for f in d["findings"]]
    assert names == ["nonproportional_damping"], names
    f = d["findings"][0]
    assert f["parameters"]["c_damper"] == pytest.approx(DAMPER_C, rel=0.15)
    assert f["heldout_gain"] >= 0.2 and f["p_value"] <= 0.01


def test_a_non_modal_damper_is_placed_at_its_node(tmp_path_factory):
    """The node is chosen at first order along the baseline's trajectory
    (the leading tip corner, 1023) and searched again at the refined model
    (the trailing one, where the rig has it)."""
    d = _explained(tmp_path_factory, "damper")
    from identify.fin.geometry import build_fin
    assert d["findings"][0]["parameters"]["node"] == int(build_fin().tip_b[-1])   # the rig's tip_trailing corner

