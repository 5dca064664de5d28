"""Sensor and digitizer models of the simulated rig against their configuration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from rigctl.sim import RigConfig, RigPhysics
from rigctl.sim.config import CHANNELS
from rigctl.sim.record import SineStep, simulate_recording
from rigctl.sim.sensors import DelayLine, SensorChain, anti_alias_filter, filter_group_delay_s

FS = 51200


def chain(overrides=None):
    cfg = RigConfig.from_dict(overrides or {})
    return cfg, SensorChain(cfg, np.random.default_rng(1))


def si_block(n, **values):
    return {ch: np.asarray(values.get(ch, np.zeros(n)), dtype=float) for ch in CHANNELS}


def test_noise_floor_is_the_configured_rms_at_the_digitizer_output():
    ph = RigPhysics()                       # amplifier off, fin at rest: only noise
    out = ph.advance(4 * FS)
    for ch in CHANNELS:
        want = getattr(ph.config.sensors, ch).noise_v_rms
        got = np.std(out[ch][200:])
        if want == 0:
            assert got == 0.0
        else:
            assert got == pytest.approx(want, rel=0.05), ch
    # White: the spectrum is flat within the pass band (no shaping by the physics).
    f, pxx = signal.welch(out["acceleration"], FS, nperseg=4096)
    band = (f > 100) & (f < 0.35 * FS)
    assert pxx[band].max() / pxx[band].min() < 3.0


def test_quantisation_is_24_bit_over_the_range():
    cfg, sc = chain({"sensors": {"force": {"noise_v_rms": 0.0, "range_v": 2.0}}})
    t = np.arange(8192) / FS
    out = sc.process(si_block(t.size, force=10.0 * np.sin(2 * np.pi * 37 * t)))["force"]
    lsb = 2 * 2.0 / 2 ** 24
    codes = out / lsb
    assert np.allclose(codes, np.round(codes), atol=1e-6)
    assert 2000 < np.unique(codes).size        # fine steps, not a coarse converter
    ideal = signal.lfilter(*anti_alias_filter(cfg), 0.0225 * 10.0 * np.sin(2 * np.pi * 37 * t))
    assert np.abs(out - ideal)[100:].max() <= 0.5 * lsb * 1.0001


def test_range_clips_and_sets_overload_per_channel():
    ph = RigPhysics(RigConfig.from_dict({"sensors": {"force": {"range_v": 0.05}}}))
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 30.0, 1.0)
    out = ph.advance(FS // 5, with_truth=True)
    assert ph.last_overload["force"] and not ph.last_overload["acceleration"]
    assert np.abs(out["force"]).max() <= 0.05 * 1.001          # clipped (the FIR may ring by a hair)
    assert np.abs(out["force"]).max() > 0.049
    assert (0.0225 * np.abs(out["force_n"])).max() > 0.05
    assert ph.overload_latched["force"]
    ph.set_drive("SIN", 30.0, 1.0, output_on=False)
    ph.advance(FS // 5)
    ph.advance(FS // 10)
    assert not ph.last_overload["force"] and ph.overload_latched["force"]
    ph.clear_overload()
    assert not ph.overload_latched["force"]
    rec = simulate_recording(RigConfig.from_dict({"sensors": {"force": {"range_v": 0.05}}}),
                             [SineStep(30.0, 1.0, 0.1)], rest_s=0.01, settle_s=0.05)
    assert rec.clipped.get("force", 0) > 0.01
    assert any(e["kind"] == "overload" and e["channel"] == "force" for e in rec.events)


def test_laser_out_of_range_alarms_and_holds():
    cfg = RigConfig.from_dict({"sensors": {"displacement": {"measuring_range": 1.0e-3, "noise_v_rms": 0.0}}})
    ph = RigPhysics(cfg)
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 5.0, 1.5)                  # tip moves about -2..+3 mm
    ph.advance(FS // 10)
    saw_alarm = False
    flats = 0
    for _ in range(10):
        out = ph.advance(FS // 40, with_truth=True)
        x = 0.1 * out["theta"]
        if ph.laser_alarm:
            saw_alarm = True
        reading = ph.laser_reading()
        late_x = x[-1 - int(0.2e-3 * FS)]
        if abs(late_x) > 1.05e-3:
            assert reading["status"] == "OUT_OF_RANGE" and reading["alarm"]
            assert abs(reading["displacement_m"]) <= 1.0e-3 + 1e-8
        elif abs(late_x) < 0.95e-3:
            assert reading["status"] == "OK"
        v = out["displacement"][100:]
        flats += int(np.sum(np.diff(v) == 0.0))
    assert saw_alarm and flats > 1000                # held value: exactly flat stretches
    # "limit" mode clamps instead of holding.
    cfg = RigConfig.from_dict({"sensors": {"displacement": {"measuring_range": 1.0e-3, "noise_v_rms": 0.0,
                                                            "out_of_range": "limit"}}})
    _, sc = chain(cfg.to_dict())
    x = np.linspace(-3e-3, 3e-3, 4000)
    v = sc.process(si_block(x.size, displacement=x))["displacement"]
    assert np.abs(v).max() == pytest.approx(1.0, abs=2e-3)      # 1 V/mm at the 1 mm limit


def test_laser_reading_resolution_and_value():
    ph = RigPhysics()
    ph.set_amplifier(True, 10.0)
    ph.set_drive("SIN", 5.0, 1.0)
    out = ph.advance(FS // 7, with_truth=True)
    r = ph.laser_reading()
    res = ph.config.sensors.displacement.readout_resolution
    assert r["displacement_m"] / res == pytest.approx(round(r["displacement_m"] / res), abs=1e-6)
    delayed = 0.1 * out["theta"][-1 - int(round(0.2e-3 * FS))]
    assert r["displacement_m"] == pytest.approx(delayed, abs=2e-6)
    assert r["status"] == "OK" and r["in_range"]


def test_laser_latency_and_common_filter_delay():
    cfg, sc = chain({"sensors": {ch: {"noise_v_rms": 0.0} for ch in CHANNELS}})
    n = 16384
    t = np.arange(n) / FS
    x = np.sin(2 * np.pi * 200 * t)
    out = sc.process(si_block(n, force=x / 0.0225, displacement=x / 1000.0, current=x / 0.1))

    def phase(y):
        return np.angle(np.sum(y[4096:] * np.exp(-2j * np.pi * 200 * t[4096:])))

    w = 2 * np.pi * 200
    gd = filter_group_delay_s(cfg)
    assert gd == pytest.approx(32 / FS)                 # linear-phase FIR: (65-1)/2 samples
    # Force and current see only the common filter delay; the laser adds its 0.2 ms.
    assert phase(out["force"]) == pytest.approx(phase(x) - w * gd, abs=1e-3)
    assert phase(out["current"]) == pytest.approx(phase(out["force"]), abs=1e-6)
    assert phase(out["displacement"]) == pytest.approx(phase(out["force"]) - w * 0.2e-3, abs=1e-3)


def test_delay_line_fractional_and_block_independent():
    t = np.arange(3000)
    y = np.sin(2 * np.pi * t / 200.0)
    d = DelayLine(7.3)
    whole = d.process(y)
    d2 = DelayLine(7.3)
    parts = np.concatenate([d2.process(y[:1]), d2.process(y[1:1234]), d2.process(y[1234:])])
    assert np.allclose(whole, parts, atol=1e-15)
    assert np.abs(whole[20:] - np.sin(2 * np.pi * (t[20:] - 7.3) / 200.0)).max() < 2e-4


def test_butterworth_option_and_input_range_change():
    cfg, sc = chain({"digitizer": {"filter": "butterworth"}})
    b, a = anti_alias_filter(cfg)
    w, h = signal.freqz(b, a, worN=[1000.0, 0.45 * FS], fs=FS)
    assert abs(h[0]) == pytest.approx(1.0, abs=1e-3) and abs(h[1]) == pytest.approx(2 ** -0.5, rel=1e-3)
    ph = RigPhysics()
    ph.set_input_range("acceleration", 0.5)
    assert ph.sensors.ranges[CHANNELS.index("acceleration")] == 0.5
    with pytest.raises(ValueError, match="elliptic"):
        RigConfig.from_dict({"digitizer": {"filter": "elliptic"}})
