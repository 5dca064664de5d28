"""Sensors from the rig file: another accelerometer gives correctly scaled SI data,
and the run file names the sensor (issue 14)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from rigctl.rigfile import TEMPLATE

RIGCTL = str(Path(sys.executable).parent / "rigctl")
F_HZ = 30.0

# a 100 mV/g accelerometer instead of the template's 1.0197 mV/(m/s^2) one
ACCEL = '''[sensors.acceleration]
channel = 3
model = "Dytran 3055D3"
serial = "DY-4711"
sensitivity = 100.0
sensitivity_unit = "mV/g"
calibration_date = 2025-03-02
iepe_current_ma = 2.0
range_v = 5.0
noise_limit = 0.5
'''


def _rig_text():
    start = TEMPLATE.index("[sensors.acceleration]")
    end = TEMPLATE.index("[sensors.drive]")
    return TEMPLATE[:start] + ACCEL + "\n" + TEMPLATE[end:]


def _run(tmp_path, name, hardware_v_per_m_s2):
    rig = tmp_path / "rig.toml"
    rig.write_text(_rig_text())
    # the simulated accelerometer's true sensitivity, given independently in SI
    sim = tmp_path / f"{name}.sim.toml"
    sim.write_text(f"[sensors.acceleration]\nsensitivity = {hardware_v_per_m_s2!r}\n")
    out = tmp_path / f"{name}.h5"
    r = subprocess.run([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--rig", str(rig),
                        "--sim-config", str(sim), "--out", str(out), "--frequencies", str(F_HZ),
                        "--levels", "10", "--dwell", "0.3", "--settle", "0.1", "--rest", "0.1"],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def _tone(x, fs):
    t = np.arange(len(x)) / fs
    a = np.column_stack([np.cos(2 * np.pi * F_HZ * t), np.sin(2 * np.pi * F_HZ * t),
                         np.ones_like(t)])
    c, *_ = np.linalg.lstsq(a, x, rcond=None)
    return complex(c[0], -c[1])


def _accel_over_displacement(path):
    """(acceleration / displacement at F_HZ in SI) / -(2 pi f)^2, and the run group."""
    with h5py.File(path, "r") as f:
        g = f["runs"][list(f["runs"])[0]]
        fs = float(g.attrs["sample_rate_hz"])
        seg = next(s for s in g["segments"][:] if s["kind"] == b"sine")
        sl = slice(int(seg["first_sample"]), int(seg["last_sample"]) + 1)
        acc = g["channels"]["acceleration"][sl].astype(float)
        disp = g["channels"]["displacement"][sl].astype(float)
        meta = {k: json.loads(g.attrs[k]) for k in ("sensors", "instruments")}
        meta["acc_attrs"] = dict(g["channels"]["acceleration"].attrs)
    r = _tone(acc, fs) / _tone(disp, fs) / -(2 * math.pi * F_HZ) ** 2
    return r, meta


def test_another_accelerometer_from_the_rig_file_gives_si_data_and_is_named(tmp_path):
    true = 100e-3 / 9.80665                 # 100 mV/g, what the sheet says
    r, meta = _accel_over_displacement(_run(tmp_path, "right", true))
    # acceleration = -(2 pi f)^2 displacement: the sheet's mV/g became V/(m/s^2)
    assert abs(abs(r) - 1.0) < 0.03 and abs(np.angle(r)) < math.radians(5), r
    sens = meta["sensors"]["acceleration"]
    assert (sens["model"], sens["serial"], sens["calibration_date"]) == \
        ("Dytran 3055D3", "DY-4711", "2025-03-02")
    assert sens["sheet_sensitivity"] == "100 mV/g" and sens["iepe_current_ma"] == 2.0
    assert sens["sensitivity"] == pytest.approx(true, rel=1e-12) and sens["channel"] == 3
    assert meta["acc_attrs"]["sensitivity"] == pytest.approx(true, rel=1e-12)
    rig = meta["instruments"]["rig"]
    assert rig["sensors"]["acceleration"]["serial"] == "DY-4711"
    assert 'serial = "DY-4711"' in rig["text"]
    assert rig["instruments"]["generator"]["load_ohm"] == "INF"


def test_a_sheet_that_does_not_match_the_sensor_scales_the_data_wrongly(tmp_path):
    # the bench's accelerometer is the old 10 mV/g one, the rig file says 100 mV/g:
    # the recorded acceleration is ten times too small (the comparison above can fail)
    r, _ = _accel_over_displacement(_run(tmp_path, "wrong", 10e-3 / 9.80665))
    assert abs(abs(r) - 0.1) < 0.01, r
