"""rigctl check: it reads the generator's power-on state, and it holds every
abort limit during its loop check, on every
channel: also the AC-coupled force and acceleration, which reach the
watchdog through the run's own conversion (the inverse of the AC coupling).

The healthy simulated rig's loop check (30 Hz, 0.3 Vpp) gives about 3.9 N
of force and 12.6 m/s^2 of acceleration; a limit below either must fail the
check, one above must not."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rigctl.acquisition import Conditioner, limit_view
from rigctl.drivers.digitizer import DataBlock
from rigctl.rig_setup import AC_CORNER_HZ, DEFAULT_SENSORS

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")


def _check_with_limits(tmp_path, **limits):
    plan = tmp_path / "plan.toml"
    plan.write_text('base = "stepped-sine"\nlevels = [1.0]\n[limits]\n'
                    + "".join(f"{k} = {v}\n" for k, v in limits.items()))
    return subprocess.run([RIGCTL, "check", "--sim", "--fast", "--plan", str(plan)],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))


@pytest.mark.parametrize("limits, what", [
    ({"force_n": 3.0}, "force"),
    ({"peak_acceleration_m_s2": 9.0}, "peak acceleration"),
])
def test_loop_check_fails_on_an_ac_coupled_limit(tmp_path, limits, what):
    r = _check_with_limits(tmp_path, **limits)
    assert r.returncode == 4, r.stdout + r.stderr
    line = [l for l in r.stdout.splitlines() if l.startswith("FAIL  loop check:")]
    assert line and f"abort limit broken: {what}" in line[0], r.stdout
    key = next(iter(limits))
    assert f"limits.{key} = {limits[key]:g}" in line[0]


def test_loop_check_passes_with_the_limits_above_the_response(tmp_path):
    r = _check_with_limits(tmp_path, force_n=8.0, peak_acceleration_m_s2=30.0)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "check passed" in r.stdout


def test_limit_view_gives_the_true_level_of_an_ac_coupled_input():
    # a 5 N, 2 Hz force seen through the digitizer's 0.5 Hz AC coupling reads
    # low and shifted; the view the watchdog gets is the force itself
    from scipy.signal import lfilter
    fs, n = 1024.0, 4096
    labels = ["force", "drive"]
    sens = {l: DEFAULT_SENSORS[l] for l in labels}
    t = np.arange(n) / fs
    force = 5.0 * np.sin(2 * np.pi * 2.0 * t)
    a = 1.0 / (1.0 + 2 * np.pi * AC_CORNER_HZ / fs)
    volts_f = lfilter([a, -a], [1.0, -a], force * sens["force"].sensitivity)
    raw = np.column_stack([volts_f, np.zeros(n)]).astype(np.float32)
    cond = Conditioner(labels, sens, fs, AC_CORNER_HZ)
    peaks = []
    for k in range(0, n, 256):
        blk = DataBlock(k, raw[k:k + 256], (1, 2), {1: False, 2: False}, fs)
        data, ovl, _, _ = limit_view(labels, sens, cond, blk)
        peaks.append(np.max(np.abs(data["force"])))
        assert set(data) == set(labels) and ovl == {"force": False, "drive": False}
    assert max(peaks) == pytest.approx(5.0, rel=2e-3)
    # what a plain volts / sensitivity view saw, once settled: 3 % low
    dc_view = np.max(np.abs(volts_f[n // 2:] / sens["force"].sensitivity))
    assert dc_view == pytest.approx(5.0 * 2.0 / np.hypot(2.0, AC_CORNER_HZ), rel=5e-3)


def test_check_reads_the_generator_power_on_state(tmp_path):
    ok = subprocess.run([RIGCTL, "check", "--sim", "--fast"], capture_output=True, text=True,
                        timeout=120)
    assert "ok    generator power-on state: output off after *RST" in ok.stdout, ok.stdout
    cfg = tmp_path / "sim.toml"
    cfg.write_text("[faults.generator]\noutput_on_at_reset = true\n")
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--sim-config", str(cfg)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 4, r.stdout + r.stderr
    assert "FAIL  generator power-on state: output ON after *RST" in r.stdout, r.stdout
