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

RIGS = {
    "null": '[sim]\nstructure = "fin"\n',
    "iface": '[sim]\nstructure = "fin"\n[fin.interface_stiffness]\nenabled = true\n'
             f'stiffness_nm_per_rad = {0.03 * K2!r}\n',
}

_cache: dict = {}


def _explained(tmp_path_factory, name):
    if name not in _cache:
        d = tmp_path_factory.mktemp(f"finrig_{name}")
        (d / "sim.toml").write_text(RIGS[name])
        (d / "fin.toml").write_text(FIN_TOML)
        r = subprocess.run([str(BIN / "rigctl"), "run", "random", "--sim", "--fast", "--sim-config", "sim.toml",
                            "--duration", "2", "--band", "10,400", "--out", "rec.h5"],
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
