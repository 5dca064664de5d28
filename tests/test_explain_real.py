"""identify explain on real recordings from other labs (../shared/datasets):
they carry real noise, offsets and drifts that no simulator here makes."""

from pathlib import Path

import pytest

from identify.explain import explain
from identify.explain_output import build
from identify.load import load_recording

# Beside the project (../shared/datasets), or beside a worktree of it.
_HERE = Path(__file__).resolve()
DATA = next((d / "shared" / "datasets" for d in _HERE.parents[2:4]
             if (d / "shared" / "datasets").exists()), _HERE.parents[2] / "shared" / "datasets")


def need(path):
    if not path.exists():
        pytest.skip(f"{path} is absent (real datasets are not shipped with the project)")
    return path


def test_silverbox_missing_physics_is_cubic_stiffness():
    path = need(DATA / "silverbox" / "SNLS80mV.mat")
    rec = load_recording(path, channel_map="force=V1[N],displacement=V2[m]",
                         sample_rate_hz=1e7 / 2 ** 14)
    d = build(explain(rec, baseline="linear", max_terms=2))
    f = d["findings"]
    assert f and f[0]["physics"] == "cubic_stiffness", [x["physics"] for x in f]
    assert f[0]["parameters"]["k3"] > 0  # a hardening spring
    assert f[0]["heldout_nrmse_after"] < 0.7 * f[0]["heldout_nrmse_before"]


def test_emps_missing_physics_is_coulomb_friction_near_published_value():
    path = need(DATA / "emps" / "DATA_EMPS.mat")
    rec = load_recording(path, channel_map="time=t[s],force=vir*35.15[N],displacement=qm[m]")
    d = build(explain(rec, baseline="linear", max_terms=1))
    f = d["findings"]
    assert f and f[0]["physics"] == "coulomb_friction", [x["physics"] for x in f]
    # Janot, Gautier & Brunot report Fc = 20.4 N by inverse-model least squares.
    assert f[0]["parameters"]["Fc"] == pytest.approx(20.4, rel=0.10)
    assert f[0]["heldout_nrmse_after"] < f[0]["heldout_nrmse_before"]
