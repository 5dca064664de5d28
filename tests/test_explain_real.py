"""identify explain on real recordings from other labs (../shared/datasets):
they carry real noise, offsets and drifts that no simulator here makes."""

from pathlib import Path

import pytest

from identify.explain import explain
from identify.explain.output import build
from identify.load import load_recording

# Beside the project (../shared/datasets), or beside a worktree of it.
_HERE = Path(__file__).resolve()
DATA = next((d / "shared" / "datasets" for d in _HERE.parents[2:4]
             if (d / "shared" / "datasets").exists()), _HERE.parents[2] / "shared" / "datasets")


def need(path):
    if not path.exists():
        pytest.skip(f"{path} is absent (real datasets are not shipped with the project)")
    return path


def silverbox():
    from dataclasses import replace
    rec = load_recording(need(DATA / "silverbox" / "SNLS80mV.mat"),
                         channel_map="force=V1[N],displacement=V2[m]", sample_rate_hz=1e7 / 2 ** 14)
    # The first 25 000 samples of the customary estimation part (0-based,
    # half-open [40650, 105712)), for time: the whole part gives the same.
    sl = slice(40650, 65650)
    return replace(rec, channels={k: v[sl] for k, v in rec.channels.items()}, segments=[])


def test_silverbox_missing_physics_is_cubic_stiffness_alone():
    """A Duffing circuit: from a linear model the missing physics is the
    cubic spring and nothing else; what else lowers the error a little is
    reported as rejected with its reason (form error, unphysical
    parameters), never as a finding."""
    d = build(explain(silverbox(), baseline="linear"))
    f = d["findings"]
    assert [x["physics"] for x in f] == ["cubic_stiffness"], [(x["physics"], x["heldout_gain"]) for x in f]
    assert f[0]["parameters"]["k3"] > 0  # a hardening spring
    assert f[0]["heldout_nrmse_after"] < 0.5 * f[0]["heldout_nrmse_before"]
    assert all(r["reason"] for r in d["rejected"])


def test_emps_missing_physics_is_coulomb_friction_near_published_value():
    """A linear axis with friction: Coulomb friction, plus at most a
    sensor_delay between force and position - the force is the control
    voltage of a 1 kHz sampled loop, applied through the drive's zero-order
    hold, so the measured position lags the recorded force by a fraction of
    a sample (the documentation's closed loop at 1 kHz). Nothing the
    documentation does not support: no stiffness of any kind, no free play
    (its fit needs K1 < 0), no preload beyond the model's offset."""
    path = need(DATA / "emps" / "DATA_EMPS.mat")
    rec = load_recording(path, channel_map="time=t[s],force=vir*35.15[N],displacement=qm[m]")
    d = build(explain(rec, baseline="linear"))
    f = d["findings"]
    names = [x["physics"] for x in f]
    assert names[0] == "coulomb_friction", names
    assert set(names) <= {"coulomb_friction", "sensor_delay"}, [(x["physics"], x["heldout_gain"]) for x in f]
    # Janot, Gautier & Brunot report Fc = 20.4 N by inverse-model least squares.
    assert f[0]["parameters"]["Fc"] == pytest.approx(20.4, rel=0.10)
    assert f[0]["heldout_nrmse_after"] < f[0]["heldout_nrmse_before"]
    for x in f:
        if x["physics"] == "sensor_delay":
            assert 0 < x["parameters"]["delay_s"] < 1e-3    # under one sample period
    fp = [r for r in d["rejected"] if r["physics"] == "freeplay"]
    assert all("negative stiffness" in r["reason"] or "gap" in r["reason"] for r in fp)
