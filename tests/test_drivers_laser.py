"""Laser head driver and its serial protocol, over a real pseudo-terminal."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigctl.drivers import InstrumentError, LaserHead, SettingOutOfRange

from sim_stub import StubPhysics, make_rig, shared_rig  # noqa: F401


@pytest.fixture
def laser(shared_rig):
    las = LaserHead.open(shared_rig.resources()["laser"], timeout_s=0.5)
    yield las
    shared_rig.clear_faults()
    las.close()


def test_identify_measure_status(laser, shared_rig):
    assert laser.identify().model == "SIM-LDS10"
    r = laser.measure()
    assert r.ok and r.status == "OK" and math.isfinite(r.displacement_m)
    expect = shared_rig.physics.laser_reading()["displacement_m"]
    assert abs(r.displacement_m - expect) < 1e-5        # same reading, up to head noise
    assert laser.status() == "OK"


def test_sampling_period(laser, shared_rig):
    for p in (20, 50, 1000, 100):
        laser.sampling_period_us = p
        assert laser.sampling_period_us == p
    before = shared_rig.plans["laser"].messages
    with pytest.raises(SettingOutOfRange, match="sampling_period_us"):
        laser.sampling_period_us = 30
    assert shared_rig.plans["laser"].messages == before


def test_out_of_range_and_alarm(laser, shared_rig):
    shared_rig.inject("laser", out_of_range=True)
    r = laser.measure()
    assert r.status == "OUT_OF_RANGE" and math.isnan(r.displacement_m) and "FFFFFFF" in r.raw
    assert laser.status() == "OUT_OF_RANGE"
    shared_rig.clear_faults()
    shared_rig.inject("laser", alarm=True)
    r = laser.measure()
    assert (r.status, r.raw) == ("ALARM", "XXXXXXX")
    assert laser.status() == "ALARM"
    shared_rig.clear_faults()
    assert laser.measure().ok


def test_error_reply_is_instrument_error(laser, shared_rig):
    shared_rig.inject("laser", error_on={"M0": 22})
    with pytest.raises(InstrumentError) as ei:
        laser.measure()
    assert ei.value.code == 22


@pytest.fixture(scope="module")
def proto():
    return make_rig(physics=StubPhysics()).laser


@pytest.mark.parametrize("line,reply", [
    (b"ID", b"ID,rigctl,SIM-LDS10,SIM0004,1.0\r"), (b"PR", b"PR,100\r"), (b"PW,50", b"PW\r"),
    (b"PR", b"PR,50\r"), (b"PW,51", b"ER,PW,22\r"), (b"PW,x", b"ER,PW,21\r"), (b"PW", b"ER,PW,21\r"),
    (b"M0,1", b"ER,M0,21\r"), (b"ZZ", b"ER,ZZ,00\r"), (b"", b"ER,??,00\r"), (b"\x80", b"ER,??,00\r"),
    (b"M0", b"M0,+000.0000\r"), (b"ST", b"ST,0,OK\r"),
])
def test_protocol_replies(proto, line, reply):
    assert proto.handle_line(line) == reply


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=60),
                      st.builds(lambda c, a: (c + "," + a).encode(),
                                st.sampled_from(["M0", "ST", "PR", "PW", "ID", "m0", "Q"]),
                                st.text(alphabet="0123456789,-. x", max_size=8))))
def test_fuzz_laser_protocol(proto, data):
    for line in proto.framer().feed(data + b"\r"):
        reply = proto.handle_line(line)
        assert reply.endswith(b"\r") and reply.count(b"\r") == 1
        assert reply.decode("ascii").split(",")[0] in ("ID", "M0", "ST", "PR", "PW", "ER")
    assert proto.internal_errors == 0, proto.last_internal_error
