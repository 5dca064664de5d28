"""Laser heads with their real command sets – Keyence LK-G and Polytec OFV-3001 –
against the simulated rig's heads, over real pseudo-terminals."""

from __future__ import annotations

import math
import re

import pytest

from rigctl.drivers import (
    AsciiPowerAmplifier,
    FunctionGenerator,
    InstrumentError,
    InstrumentTimeout,
    SettingOutOfRange,
)
from rigctl.drivers.keyence_lkg import KeyenceLkg, format_value, parse_value
from rigctl.drivers.polytec_ofv import PolytecOfv
from rigctl.sim.rig import SimConfigError, SimOptions, SimulatedRig, load_sim_config

FS = 51200


def _driven(rig, vpp=0.4, freq=20.0):
    """Drive the shaker (generator + amplifier on) and let 0.2 s pass."""
    res = rig.resources()
    gen = FunctionGenerator.open(res["generator"])
    amp = AsciiPowerAmplifier.open(res["amplifier"])
    gen.configure_sine(freq, vpp)
    gen.output_on()
    amp.enable()
    rig.advance(int(0.2 * FS))
    return gen, amp


@pytest.fixture(params=[4, 2], ids=["4-decimals", "2-decimals"])
def lkg(request):
    rig = SimulatedRig(options=SimOptions(fast=True, laser_protocol="keyence-lkg",
                                          laser_decimals=request.param))
    rig.start()
    head = KeyenceLkg.open(rig.resources()["laser"], timeout_s=1.0)
    yield rig, head, request.param
    head.close()
    rig.stop()


def test_lkg_value_in_the_heads_format_matches_the_physics(lkg):
    rig, head, decimals = lkg
    gen, amp = _driven(rig)
    seen = []
    for _ in range(5):
        rig.advance(FS // 97)
        truth = rig.physics.laser_reading()["displacement_m"]
        r = head.measure()
        assert r.status == "OK"
        # sign + seven characters, the decimals the head is set to
        assert re.fullmatch(r"[+-]\d{%d}\.\d{%d}" % (6 - decimals, decimals), r.raw), r.raw
        step_m = 10.0 ** -decimals * 1e-3
        assert abs(r.displacement_m - truth) <= step_m / 2 + 2e-6   # rounding + head noise
        seen.append(r.displacement_m)
    assert max(seen) - min(seen) > 10 * 10.0 ** -decimals * 1e-3    # it moved: not a constant
    amp.disable()
    gen.output_off()
    amp.close()
    gen.close()


def test_lkg_m0_answers_every_output(lkg):
    rig, head, _ = lkg
    both = head.measure_all()
    assert both.out1.status == "OK" and math.isfinite(both.out1.displacement_m)
    assert (both.out2.status, both.out2.raw) == ("ALARM", "XXXXXXXX")      # no head on OUT2
    assert head.measure(2).status == "ALARM"
    reply = head.transact("M0")
    assert re.fullmatch(r"M0,[+-][0-9.]{7},XXXXXXXX", reply)


def test_lkg_error_replies(lkg):
    rig, head, _ = lkg
    with pytest.raises(InstrumentError) as ei:
        head.transact("ID")                       # not an LK-G command: command error
    assert ei.value.code == 0 and "command error" in str(ei.value)
    with pytest.raises(InstrumentError) as ei:
        head.transact("M1,3")                     # M1 takes no parameter
    assert ei.value.code == 21
    with pytest.raises(InstrumentError) as ei:
        head.transact("M" * 40)                   # longer than a command can be
    assert ei.value.code == 20
    rig.inject("laser", error_on={"M1": 1})
    with pytest.raises(InstrumentError) as ei:
        head.measure()
    assert ei.value.code == 1 and "status error" in str(ei.value)
    rig.clear_faults()
    assert head.measure().ok


def test_lkg_out_of_range_and_alarm(lkg):
    rig, head, _ = lkg
    rig.inject("laser", out_of_range=True)
    r = head.measure()
    assert r.status == "OUT_OF_RANGE" and math.isnan(r.displacement_m)
    assert r.raw in ("+FFFFFFF", "-FFFFFFF")
    assert head.status() == "OUT_OF_RANGE"
    rig.clear_faults()
    rig.inject("laser", alarm=True)
    r = head.measure()
    assert (r.status, r.raw) == ("ALARM", "XXXXXXXX") and math.isnan(r.displacement_m)
    rig.clear_faults()
    assert head.status() == "OK"


def test_lkg_value_format_both_ways():
    assert parse_value("+01.2345") == (1.2345, "OK")
    assert parse_value("-00.0120") == (-0.012, "OK")
    assert parse_value("+1234.56") == (1234.56, "OK")
    assert parse_value("-00001.2") == (-1.2, "OK")
    assert parse_value("+0001234") == (1234.0, "OK")
    for over in ("+FFFFFFF", "-FFFFFFF"):
        v, s = parse_value(over)
        assert math.isnan(v) and s == "OUT_OF_RANGE"
    for bad in ("+1.2345", "+01.23456", "01.23456", "+01.2.45", "+0x.1234", "+......."):
        with pytest.raises(ValueError):
            parse_value(bad)
    assert format_value(1.2345, 4) == "+01.2345"
    assert format_value(-1.2, 1) == "-00001.2"
    assert format_value(1234.56, 2) == "+1234.56"
    assert format_value(12345.6, 2) == "+FFFFFFF"       # does not fit the seven characters
    assert format_value(-123.45, 4) == "-FFFFFFF"
    assert format_value(-0.00001, 4) == "+00.0000"      # rounds to zero: no negative zero
    assert format_value(math.nan, 4) == "XXXXXXXX"


def test_sim_config_chooses_the_protocol(tmp_path):
    p = tmp_path / "sim.toml"
    p.write_text('[sim]\nlaser_protocol = "polytec-ofv"\n')
    assert load_sim_config(p).sim.laser_protocol == "polytec-ofv"
    p.write_text('[sim]\nlaser_protocol = "keyence-lk"\n')
    with pytest.raises(SimConfigError, match="laser_protocol.*keyence-lkg"):
        load_sim_config(p)
    p.write_text('[sim]\nlaser_decimals = 9\n')
    with pytest.raises(SimConfigError, match="laser_decimals"):
        load_sim_config(p)


@pytest.fixture
def ofv():
    rig = SimulatedRig(options=SimOptions(fast=True, laser_protocol="polytec-ofv"))
    rig.start()
    head = PolytecOfv.open(rig.resources()["laser"], timeout_s=0.5)
    yield rig, head
    head.close()
    rig.stop()


def test_ofv_velocity_range_setting_and_query(ofv):
    rig, head = ofv
    assert head.range_number == 2 and head.scale_mm_s_per_v == 25.0     # the initial setting
    for n, scale in ((1, 5.0), (3, 125.0), (4, 1000.0), (5, 1.0)):
        head.range_number = n
        assert head.range_number == n and head.scale_mm_s_per_v == scale
    assert head.select_scale(125.0) == 3
    # OVD-02 ranges: no such decoder here, the controller ignores the setting
    with pytest.raises(InstrumentError, match="ignored.*OVD-02"):
        head.range_number = 7
    assert head.range_number == 3
    with pytest.raises(SettingOutOfRange):
        head.range_number = 10
    with pytest.raises(SettingOutOfRange, match="mm/s/V"):
        head.select_scale(3.0)
    assert head.identify().model == "OFV-3001 with OVD-01"


def test_ofv_overrange_follows_the_velocity(ofv):
    rig, head = ofv
    assert head.status() == "OK"                         # at rest
    gen, amp = _driven(rig, vpp=1.0, freq=40.0)
    head.range_number = 5                                # 1 mm/s per V: 10 mm/s full scale
    peaks = []
    for _ in range(20):
        rig.advance(FS // 333)
        v = abs(rig.physics.state["theta_dot"] * rig.config.arm_length_m)
        expect = v * 1e3 / 1.0 > 10.0
        assert head.overrange() is expect
        peaks.append(v)
    assert max(peaks) * 1e3 > 10.0, "the drive must exceed 10 mm/s for this test to mean anything"
    head.range_number = 4                                # 1000 mm/s per V
    assert head.status() == "OK"
    rig.inject("laser", out_of_range=True)
    assert head.status() == "OUT_OF_RANGE"
    rig.clear_faults()
    amp.disable()
    gen.output_off()
    amp.close()
    gen.close()


def test_ofv_invalid_input_gets_no_answer(ofv):
    rig, head = ofv
    head.write("FOO?")
    head.timeout_s = 0.2
    with pytest.raises(InstrumentTimeout):
        head.read()
    head.timeout_s = 0.5
    assert head.range_number == 2                        # and the session goes on
