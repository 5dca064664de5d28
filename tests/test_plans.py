"""Test plans: the built-in plans hold the paper's tests, and every plan is
validated entirely, each problem one line naming its key, before any drive."""

from __future__ import annotations

import argparse
import math

import pytest

from rigctl.plans import (BUILTIN, PlanError, Random, SteppedSine, Sweep, add_plan_arguments,
                          builtin_plan, load_plan, overrides_from_args, plan_from_dict)

ADDRESSES = """
[instruments]
generator = "TCPIP0::10.0.0.5::5025::SOCKET"
digitizer = "TCPIP0::10.0.0.6::5025::SOCKET"
amplifier = "/dev/ttyUSB0"
"""


def test_builtin_stepped_sine_is_the_papers_test():
    p = load_plan("stepped-sine", simulated=True)
    assert isinstance(p, SteppedSine)
    assert p.frequencies_hz == [5.0, 15.0, 30.0, 50.0]
    assert len(p.levels) == 8 and p.level_units == "N" and p.control_channel == "force"
    assert p.levels == sorted(p.levels)
    assert 7.5 <= p.levels[0] <= 8.5 and 55 <= p.levels[-1] <= 65
    moments = [a * p.arm_length_m for a in p.levels]         # 0.8 .. 6 N*m at a 0.1 m arm
    assert p.arm_length_m == 0.1
    assert moments[0] == pytest.approx(0.8, rel=0.02) and moments[-1] == pytest.approx(6.0, rel=0.02)
    segs = p.segments()
    assert len(segs) == 32 and {s.kind for s in segs} == {"sine"}
    assert [(s.frequency_hz, s.level) for s in segs[:2]] == [(5.0, p.levels[0]), (5.0, p.levels[1])]
    assert max(p.frequencies_hz) <= 0.45 * p.sample_rate_hz
    assert p.total_duration_s() == pytest.approx(32 * (p.settle_s + p.dwell_s + p.rest_s))


def test_builtin_sweep_and_random():
    s = load_plan("sweep", simulated=True)
    assert isinstance(s, Sweep) and s.direction == "up-down"
    assert (s.start_hz, s.stop_hz) == (20.0, 120.0) and s.octaves_per_minute > 0
    assert len(s.levels) >= 2
    segs = s.segments()
    assert len(segs) == 2 * len(s.levels)
    up, down = segs[0], segs[1]
    assert (up.frequency_hz, up.stop_hz) == (20.0, 120.0) and (down.frequency_hz, down.stop_hz) == (120.0, 20.0)
    assert up.duration_s == pytest.approx(60 * math.log2(6) / s.octaves_per_minute)
    r = load_plan("random", simulated=True)
    assert isinstance(r, Random) and r.band_hz == (10.0, 400.0)
    assert r.level_units == "m/s^2" and r.control_channel == "acceleration"
    # Table 4's input levels 3.1, 50.7, 266 rad/s^2 at the 0.1 m arm
    assert r.levels_rms == pytest.approx([0.31, 5.07, 26.6])
    assert [x.kind for x in r.segments()] == ["random"] * 3
    assert set(BUILTIN) == {"stepped-sine", "sweep", "random"}
    assert builtin_plan("random") is not builtin_plan("random")


def test_toml_plan_and_base(tmp_path):
    f = tmp_path / "plan.toml"
    f.write_text("""
kind = "stepped-sine"
name = "quick"
frequencies_hz = [10, 20]
levels = [5, 10]
cycles = 20
settle_s = 0.2
sample_rate_hz = 5120
[limits]
force_n = 50
""" + ADDRESSES)
    p = load_plan(f)
    assert p.name == "quick" and p.frequencies_hz == [10.0, 20.0] and p.cycles == 20
    assert p.dwell_s is None and p.limits.force_n == 50.0 and p.limits.stroke_m == 0.010
    assert p.segments()[0].duration_s == pytest.approx(2.0)
    assert p.instruments.amplifier == "/dev/ttyUSB0"
    b = tmp_path / "base.toml"
    b.write_text('base = "stepped-sine"\nfrequencies_hz = [30]\ndwell_s = 1.0\n' + ADDRESSES)
    q = load_plan(b)
    assert q.frequencies_hz == [30.0] and len(q.levels) == 8 and q.dwell_s == 1.0
    # overrides on top of a file; a plan survives its to_dict / plan_from_dict round trip
    q2 = load_plan(b, {"levels": [8, 9], "cycles": 5, "limits.force_n": 80,
                       "instruments.laser": "/dev/ttyUSB1"})
    assert q2.levels == [8.0, 9.0] and q2.cycles == 5 and q2.dwell_s is None
    assert q2.limits.force_n == 80 and q2.instruments.laser == "/dev/ttyUSB1"
    assert plan_from_dict(q2.to_dict()) == q2
    assert q2.to_dict()["kind"] == "stepped-sine"


def test_command_line_overrides():
    ap = argparse.ArgumentParser()
    add_plan_arguments(ap)
    args = ap.parse_args(["--frequencies", "5,15", "--levels", "8, 20", "--dwell", "3",
                          "--sample-rate", "25600", "--instrument", "generator=TCPIP0::h::5025::SOCKET"])
    o = overrides_from_args(args)
    assert o == {"frequencies_hz": [5.0, 15.0], "levels": [8.0, 20.0], "dwell_s": 3.0,
                 "sample_rate_hz": 25600.0, "instruments.generator": "TCPIP0::h::5025::SOCKET"}
    p = load_plan("stepped-sine", o, simulated=True)
    assert p.frequencies_hz == [5.0, 15.0] and p.dwell_s == 3.0 and p.sample_rate_hz == 25600.0
    r = load_plan("random", overrides_from_args(ap.parse_args(["--levels", "1,2", "--duration", "5"])),
                  simulated=True)
    assert r.levels_rms == [1.0, 2.0] and r.duration_s == 5.0
    with pytest.raises(PlanError, match="NAME=ADDRESS"):
        overrides_from_args(ap.parse_args(["--instrument", "generator"]))


BAD = [
    # (plan, overrides, words the one-line message must contain)
    ("stepped-sine", {"frequencies_hz": [5, -1]}, ["frequencies_hz[1]", "-1", "0 < f"]),
    ("stepped-sine", {"frequencies_hz": [0]}, ["frequencies_hz[0]", "0 < f"]),
    ("stepped-sine", {"frequencies_hz": [5000]}, ["frequencies_hz[0]", "5000", "4608", "sample_rate_hz"]),
    ("stepped-sine", {"sample_rate_hz": 100}, ["frequencies_hz[3]", "50", "45 Hz"]),
    ("stepped-sine", {"frequencies_hz": []}, ["frequencies_hz", "empty"]),
    ("stepped-sine", {"levels": [8, 150]}, ["levels[1]", "150", "limits.force_n"]),
    ("stepped-sine", {"levels": [8, -2]}, ["levels[1]", "> 0"]),
    ("stepped-sine", {"levels": [10], "limits.force_n": 5}, ["levels[0]", "limits.force_n = 5"]),
    ("stepped-sine", {"level_units": "m/s^2", "levels": [20], "frequencies_hz": [5]},
     ["levels[0]", "5 Hz", "limits.stroke_m"]),
    ("stepped-sine", {"level_units": "m/s^2", "levels": [700], "frequencies_hz": [50]},
     ["levels[0]", "limits.peak_acceleration_m_s2"]),
    ("stepped-sine", {"level_units": "g"}, ["level_units", "'g'", "m/s^2"]),
    ("stepped-sine", {"control_channel": "displacement"}, ["control_channel", "'force'"]),
    ("stepped-sine", {"dwell_s": 0}, ["dwell_s", "> 0"]),
    ("stepped-sine", {"dwell_s": 1, "cycles": 3}, ["dwell_s", "cycles", "not both"]),
    ("stepped-sine", {"cycles": 2.5}, ["cycles", "whole number"]),
    ("stepped-sine", {"settle_s": -1}, ["settle_s", ">= 0"]),
    ("stepped-sine", {"levels": "loud"}, ["levels", "list of numbers"]),
    ("stepped-sine", {"bogus_key": 1}, ["bogus_key", "stepped-sine keys are"]),
    ("stepped-sine", {"duration_s": 3}, ["duration_s", "random key"]),
    ("stepped-sine", {"limits.voltage": 3}, ["limits.voltage", "[limits] keys are"]),
    ("stepped-sine", {"limits.stroke_m": 0}, ["limits.stroke_m", "> 0"]),
    ("stepped-sine", {"arm_length_m": -0.1}, ["arm_length_m", "> 0"]),
    ("sweep", {"start_hz": 200, "stop_hz": 100}, ["start_hz", "stop_hz"]),
    ("sweep", {"stop_hz": 1e5}, ["stop_hz", "0 < f"]),
    ("sweep", {"octaves_per_minute": 0}, ["octaves_per_minute", "0 < rate"]),
    ("sweep", {"direction": "sideways"}, ["direction", "up-down"]),
    ("random", {"band_hz": [400, 10]}, ["band_hz", "low < high"]),
    ("random", {"band_hz": [10]}, ["band_hz", "[low, high]"]),
    ("random", {"band_hz": [10, 6000]}, ["band_hz[1]", "6000"]),
    ("random", {"levels": [250]}, ["levels_rms[0]", "peak acceleration", "3 x RMS"]),
    ("random", {"duration_s": -5}, ["duration_s", "> 0"]),
]


@pytest.mark.parametrize("name,overrides,words", BAD)
def test_each_plan_error_is_one_line_naming_the_key(name, overrides, words):
    with pytest.raises(PlanError) as ei:
        load_plan(name, overrides, simulated=True)
    msg = str(ei.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_instrument_addresses_required_unless_simulated(tmp_path):
    with pytest.raises(PlanError, match="instruments.generator is not set"):
        load_plan("stepped-sine")
    o = {"instruments.generator": "TCPIP0::a::5025::SOCKET", "instruments.digitizer": "TCPIP0::b::5025::SOCKET"}
    with pytest.raises(PlanError, match="instruments.amplifier is not set"):
        load_plan("stepped-sine", o)
    o["instruments.amplifier"] = "/dev/ttyUSB0"
    assert load_plan("stepped-sine", o).instruments.laser == ""   # the laser head is optional


@pytest.mark.parametrize("text,words", [
    ('kind = "stepped-sine"\nfrequencies_hz = [5]\nlevels = [1]\nlevel = 3\n', ["'level'", "plan.toml"]),
    ('kind = "shake"\n', ["kind = 'shake'", "stepped-sine"]),
    ('frequencies_hz = [5]\n', ["missing key 'kind'"]),
    ('kind = "sweep"\nlevels = [1]\n[limits]\nforce = 3\n', ["limits.force", "[limits] keys"]),
    ('kind = "random"\nlevels_rms = [1]\nband_hz = "wide"\n', ["band_hz", "list of numbers"]),
    ('kind = "stepped-sine"\nfrequencies_hz = [5\n', ["not valid TOML"]),
    ('base = "stepped"\n', ["base = 'stepped'"]),
    ('kind = "random"\nbase = "sweep"\n', ["contradicts"]),
    ('kind = "stepped-sine"\nfrequencies_hz = [5]\nlevels = [1]\nlimits = 3\n', ["limits", "table"]),
])
def test_toml_errors_are_one_line(tmp_path, text, words):
    f = tmp_path / "plan.toml"
    f.write_text(text + ADDRESSES)
    with pytest.raises(PlanError) as ei:
        load_plan(f)
    msg = str(ei.value)
    assert "\n" not in msg.strip()
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_unknown_plan_name_and_missing_file(tmp_path):
    with pytest.raises(PlanError, match="unknown plan 'stepped'.*stepped-sine, sweep, random"):
        load_plan("stepped")
    with pytest.raises(PlanError, match="plan file not found"):
        load_plan(tmp_path / "nope.toml")
