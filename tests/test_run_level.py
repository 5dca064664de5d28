"""Level control and signal conditioning of rigctl run, without instruments."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from rigctl.acquisition import Conditioner
from rigctl.level import LevelNotReachable, SineLevelController, SweepTracker, tone
from rigctl.rig_setup import DEFAULT_SENSORS


def test_tone_is_a_whole_cycle_lock_in():
    fs, f = 10240.0, 37.3
    t = np.arange(int(0.5 * fs)) / fs
    x = 2.5 * np.sin(2 * np.pi * f * t + 0.3) + 0.7 + 0.2 * np.sin(2 * np.pi * 3 * f * t)
    a, ph = tone(x, fs, f)
    assert a == pytest.approx(2.5, rel=2e-3)
    assert math.isnan(tone(x[:100], fs, f)[0])          # less than one cycle


def _plant(v):
    """A stiffening, friction-like level(drive) law with a jump near 2 V."""
    return 8.0 * v ** 1.3 + (6.0 if v > 2.0 else 0.0)


@pytest.mark.parametrize("target", [3.0, 10.0, 25.0, 40.0])
def test_sine_level_converges_within_half_a_db(target):
    ctl = SineLevelController(target, 10.0, initial_vpp=0.05)
    for _ in range(12):
        v = ctl.propose()
        if ctl.update(v, _plant(v)):
            break
    assert abs(20 * math.log10(_plant(ctl.drive) / target)) <= 0.5
    assert ctl.iterations <= 8


def test_level_beyond_the_drive_limit_is_reported():
    ctl = SineLevelController(100.0, 2.0, initial_vpp=0.1)
    with pytest.raises(LevelNotReachable, match="drive limit"):
        for _ in range(12):
            v = ctl.propose()
            assert v <= 2.0
            ctl.update(v, _plant(v))


def test_sweep_tracker_follows_and_stays_inside_the_limit():
    tr = SweepTracker(10.0, 1.5, initial_vpp=0.5)
    gain = 10.0
    for k in range(400):
        gain = 10.0 if k < 200 else 4.0        # the plant's gain falls (a resonance passed)
        tr.update(gain * tr.drive)
        assert tr.drive <= 1.5
    assert tr.clipping and tr.drive == pytest.approx(1.5)
    tr2 = SweepTracker(10.0, 5.0, initial_vpp=0.5)
    for _ in range(200):
        tr2.update(4.0 * tr2.drive)
    assert tr2.drive == pytest.approx(2.5, rel=0.01) and not tr2.clipping


def test_conditioner_undoes_ac_coupling_and_laser_latency():
    fs = 10240.0
    labels = ["force", "displacement"]
    cond = Conditioner(labels, DEFAULT_SENSORS, fs, 0.5)
    n = int(2 * fs)
    t = np.arange(n) / fs
    f = 5.0
    force = 10.0 * np.sin(2 * np.pi * f * t) + 3.0 * (t > 0.5)      # a DC step too
    disp = 1e-3 * np.sin(2 * np.pi * f * t)
    lat = DEFAULT_SENSORS["displacement"].latency_s
    a = 1.0 / (1.0 + 2 * math.pi * 0.5 / fs)
    force_v = lfilter([a, -a], [1, -a], force * DEFAULT_SENSORS["force"].sensitivity)
    disp_v = 1e-3 * np.sin(2 * np.pi * f * (t - lat)) * DEFAULT_SENSORS["displacement"].sensitivity
    volts = np.column_stack([force_v, disp_v])
    out, first = [], None
    for k in range(0, n, 256):
        c, x = cond.push(k, volts[k:k + 256])
        first = c if first is None else first
        out.append(x)
    c, x = cond.push(n, np.zeros((0, 2)), final=True)
    out.append(x)
    y = np.vstack(out)
    assert first == 0 and len(y) == n
    assert np.max(np.abs(y[:, 0] - force)) < 1e-6 * 10     # AC coupling undone, DC step kept
    assert np.max(np.abs(y[5:-5, 1] - disp[5:-5])) < 1e-3 * disp.max()   # latency removed
