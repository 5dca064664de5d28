"""Power amplifier driver and its ASCII protocol, over a real pseudo-terminal."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigctl.drivers import (AmplifierStatus, AsciiPowerAmplifier, FunctionGenerator,
                            InstrumentError, PowerAmplifier, SettingOutOfRange)
from rigctl.sim.config import ShakerConfig
from rigctl.sim.serial_protocol import OVERLONG, LineFramer

from sim_stub import StubPhysics, make_rig, shared_rig  # noqa: F401

#: Coil resistance of the simulated shaker (ShakerConfig default; the stub physics
#: draws voltage / 2 ohm too).
COIL_OHM = ShakerConfig().coil_resistance_ohm


@pytest.fixture
def amp(shared_rig):
    a = AsciiPowerAmplifier.open(shared_rig.resources()["amplifier"], timeout_s=0.5)
    yield a
    shared_rig.clear_faults()
    try:
        a.disable()
        if a.fault():
            a.reset_fault()
    finally:
        a.close()


def test_every_interface_operation_works_through_the_ascii_driver(amp):
    # What the engine and the safety code rely on: each operation of the
    # PowerAmplifier interface, through the ASCII driver, does its job on the
    # simulated amplifier. A new interface operation must be added here.
    assert isinstance(amp, PowerAmplifier)
    exercised = {"identify", "enable", "disable", "enabled", "gain", "current", "voltage", "status",
                 "fault", "reset_fault", "reconnect", "close"}
    assert set(PowerAmplifier.__abstractmethods__) == exercised
    assert amp.identify().model == "SIM-PA100"
    amp.gain = 3.0
    amp.enable()
    assert amp.enabled is True and amp.gain == 3.0
    assert amp.status() == AmplifierStatus(True, None) and amp.fault() is None
    amp.reset_fault()                         # no fault latched: output stays as it was
    assert amp.fault() is None
    amp.disable()
    assert amp.enabled is False and amp.current() == 0.0 and amp.voltage() == 0.0
    amp.reconnect()                           # same resource, a new session
    assert amp.identify().model == "SIM-PA100" and amp.enabled is False and amp.gain == 3.0


def test_identify_enable_gain_readback(amp, shared_rig):
    assert amp.identify().model == "SIM-PA100"
    amp.gain = 2.5
    assert amp.gain == 2.5
    amp.gain = 1.234
    assert amp.gain == 1.23                       # two decimals kept
    assert amp.status() == AmplifierStatus(False, None)
    amp.enable()
    assert amp.enabled is True and amp.status() == AmplifierStatus(True, None)
    st_ = shared_rig.physics.amplifier_state()
    assert st_["enabled"] and st_["gain"] == 1.23 if "gain" in st_ else True
    assert isinstance(amp.current(), float) and isinstance(amp.voltage(), float)
    amp.disable()
    assert amp.enabled is False
    assert amp.current() == 0.0 and amp.voltage() == 0.0


def test_current_and_voltage_follow_the_drive(amp, shared_rig):
    gen = FunctionGenerator.open(shared_rig.resources()["generator"])
    try:
        gen.reset()
        gen.waveform = "DC"
        gen.offset = 0.5
        gen.output = True
        amp.gain = 4
        amp.enable()
        from rigctl.drivers import Digitizer
        d = Digitizer.open(shared_rig.resources()["digitizer"])
        d.start()
        d.fetch(2048)                    # let simulated time pass (fast mode)
        d.abort()
        d.close()
        assert amp.voltage() == pytest.approx(2.0, abs=0.05)
        # The reading is the simulated amplifier's own current, and that is
        # Ohm's law through the coil once the armature has settled on the DC
        # drive (back-EMF only from what is left of its motion).
        i = amp.current()
        assert i == pytest.approx(shared_rig.physics.amplifier_state()["current_a"], abs=0.01)
        assert i == pytest.approx(amp.voltage() / COIL_OHM, rel=0.2)
    finally:
        gen.output = False
        gen.close()


def test_out_of_range_gain_refused_before_sending(amp, shared_rig):
    plan = shared_rig.plans["amplifier"]
    before = plan.messages
    for bad in (-0.1, 20.5, float("nan"), "high"):
        with pytest.raises(SettingOutOfRange, match="gain"):
            amp.gain = bad
    assert plan.messages == before


def test_injected_over_current_latches_and_reset_clears(amp, shared_rig):
    shared_rig.inject("amplifier", over_current_after_s=0.01)
    amp.enable()
    from rigctl.drivers import Digitizer
    d = Digitizer.open(shared_rig.resources()["digitizer"])
    d.start()
    d.fetch(2048)                       # 40 ms of simulated time
    d.abort()
    d.close()
    assert amp.status() == AmplifierStatus(False, "over_current")
    assert amp.fault() == "over_current"
    with pytest.raises(InstrumentError) as ei:
        amp.enable()
    assert ei.value.code == 4 and "OVER_CURRENT" in ei.value.message
    shared_rig.clear_faults()
    amp.reset_fault()
    assert amp.status() == AmplifierStatus(False, None)
    amp.enable()
    assert amp.enabled


def test_interlock_open_refuses_enable_and_reset(amp, shared_rig):
    shared_rig.inject("amplifier", interlock_open=True)
    with pytest.raises(InstrumentError) as ei:
        amp.enable()
    assert ei.value.code == 4
    assert amp.fault() == "interlock_open"
    with pytest.raises(InstrumentError, match="PERSISTS"):
        amp.reset_fault()
    shared_rig.clear_faults()
    amp.reset_fault()
    assert amp.fault() is None


def test_injected_error_reply(amp, shared_rig):
    shared_rig.inject("amplifier", error_on={"GAIN": 3})
    with pytest.raises(InstrumentError) as ei:
        amp.gain = 1.0
    assert ei.value.code == 3


# ---------------------------------------------------------------------------
# the protocol parser itself
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def proto():
    rig = make_rig(physics=StubPhysics())     # not started: the protocol object alone
    return rig.amplifier


@pytest.mark.parametrize("line,reply", [
    (b"*IDN?", b"IDN rigctl,SIM-PA100,SIM0003,1.0\n"), (b"gain 3", b"OK\n"),
    (b"GAIN?", b"GAIN 3.00\n"), (b"GAIN 21", b"ERR 3 OUT OF RANGE\n"),
    (b"GAIN x", b"ERR 2 SYNTAX\n"), (b"GAIN", b"ERR 2 SYNTAX\n"), (b"GAIN 1 2", b"ERR 2 SYNTAX\n"),
    (b"OUT MAYBE", b"ERR 2 SYNTAX\n"), (b"FOO", b"ERR 1 UNKNOWN COMMAND\n"),
    (b"", b"ERR 2 SYNTAX\n"), (b"OUT? 1", b"ERR 2 SYNTAX\n"), (b"\xff", b"ERR 2 SYNTAX\n"),
    (b"out 1", b"OK\n"), (b"OUT?", b"OUT ON\n"), (b"STAT?", b"STAT ON NONE\n"),
    (b"FAULT?", b"FAULT NONE\n"), (b"out off", b"OK\n"), (b"RESET", b"OK\n"),
    (OVERLONG, b"ERR 5 LINE TOO LONG\n"),
])
def test_protocol_replies(proto, line, reply):
    assert proto.handle_line(line) == reply


def test_framer():
    f = LineFramer(b"\n", max_line=8, ignore=b"\r")
    assert f.feed(b"AB\r\nC") == [b"AB"]
    assert f.feed(b"D\n") == [b"CD"]
    assert f.feed(b"0123456789ABC\nX\n") == [OVERLONG, b"X"]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(
    st.binary(max_size=80),
    st.builds(lambda c, a: (c + " " + a).encode(),
              st.sampled_from(["OUT", "GAIN", "CURR?", "VOLT?", "STAT?", "FAULT?", "RESET",
                               "*IDN?", "OUT?", "GAIN?", "gain", "x"]),
              st.text(alphabet="0123456789.-+eEONFOFX ", max_size=12))))
def test_fuzz_amplifier_protocol(proto, data):
    framer = proto.framer()
    lines = framer.feed(data + b"\n")
    assert lines
    for line in lines:
        reply = proto.handle_line(line)
        assert reply.endswith(b"\n") and reply.count(b"\n") == 1
        text = reply.decode("ascii")
        assert text == "OK\n" or text.startswith(("ERR ", "IDN ", "OUT ", "GAIN ", "CURR ",
                                                  "VOLT ", "STAT ", "FAULT "))
    assert proto.internal_errors == 0, proto.last_internal_error
