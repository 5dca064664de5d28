"""rigctl check: passes on the healthy simulated rig, fails with the reason
when a sensor is broken."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")


def _check(tmp_path, config_text=None, *extra):
    args = [RIGCTL, "check", "--sim", "--fast", *extra]
    if config_text is not None:
        cfg = tmp_path / "sim.toml"
        cfg.write_text(config_text)
        args += ["--sim-config", str(cfg)]
    return subprocess.run(args, capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_check_passes_on_the_healthy_rig(tmp_path):
    r = _check(tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    for name in ("generator", "digitizer", "amplifier", "laser"):
        assert f"ok    {name} identity: rigctl SIM-" in out
    assert "ok    generator error queue: empty" in out
    assert "ok    digitizer error queue: empty" in out
    for l in ("force", "displacement", "acceleration", "drive", "current"):
        assert f"ok    {l} at rest" in out
    assert "loop check at 30 Hz" in out
    assert "ok    loop acceleration/displacement" in out
    assert "ok    loop force/displacement" in out
    assert "FAIL" not in out and "check passed" in out


@pytest.mark.parametrize("config, reason", [
    ('[faults.digitizer]\noverload = ["force"]\n', "force at rest: overloaded"),
    # the laser input needs a supply it does not get: it reads 0 V (disconnected)
    ('[sim]\niepe_sensors = ["force", "acceleration", "displacement"]\n',
     "displacement at rest: no signal"),
    # an accelerometer mounted upside down (the calibration sheet says +1.02 mV/(m/s^2))
    ('[sensors.acceleration]\nsensitivity = -1.0197e-3\n', "loop acceleration/displacement"),
    ('[faults.amplifier]\ninterlock_open = true\n', "amplifier"),
    ('[faults.laser]\nalarm = true\n', "laser head status"),
])
def test_check_fails_with_the_reason(tmp_path, config, reason):
    r = _check(tmp_path, config)
    assert r.returncode == 4, r.stdout + r.stderr
    assert "check FAILED" in r.stdout
    assert reason in r.stdout, r.stdout


def test_check_reports_pending_instrument_errors(tmp_path):
    r = _check(tmp_path, '[faults.generator]\nerror_on = {"*IDN?" = -350}\n')
    assert r.returncode == 4, r.stdout + r.stderr
    assert "FAIL  generator error queue: pending: -350" in r.stdout


def test_check_bad_plan_is_usage_error(tmp_path):
    r = subprocess.run([RIGCTL, "check", "--plan", "nosuch"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown plan" in r.stderr
