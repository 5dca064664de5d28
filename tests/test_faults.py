"""Injected faults produce the drivers' clear exceptions, never a hang past the timeout."""

import socket
import time

import pytest

from rigctl.drivers import (AsciiPowerAmplifier, ConnectionLost, Digitizer, FunctionGenerator,
                            InstrumentError, InstrumentTimeout, LaserHead, ProtocolError, RigError)
from rigctl.drivers.adapters import SerialAdapter, VisaAdapter
from rigctl.sim.faults import FaultConfigError, FaultPlan, InstrumentFaults, parse_faults
from rigctl.sim.rig import SimConfigError, load_sim_config

from sim_stub import make_rig

TIMEOUT = 0.25
MARGIN = 0.6        # what a fault may add to the timeout (resync drain, error query)

DRIVERS = {
    "generator": (FunctionGenerator, lambda d: d.frequency, "FREQ?"),
    "digitizer": (Digitizer, lambda d: d.sample_rate, "ACQ:SRAT?"),
    "amplifier": (AsciiPowerAmplifier, lambda d: d.gain, "GAIN?"),
    "laser": (LaserHead, lambda d: d.sampling_period_us, "PR"),
}
NAMES = list(DRIVERS)


@pytest.fixture(scope="module")
def frig():
    r = make_rig(fast=True).start()
    yield r
    r.stop()
    assert r.internal_errors() == 0


@pytest.fixture
def driver(frig, request):
    name = request.param
    cls, _, _ = DRIVERS[name]
    d = cls.open(frig.resources()[name], timeout_s=TIMEOUT)
    d.identify()              # a round trip: the connect-time *CLS is processed before faults
    yield name, d
    frig.clear_faults()
    d.close()


def _timed(fn):
    t0 = time.monotonic()
    try:
        fn()
    except RigError as exc:
        return exc, time.monotonic() - t0
    return None, time.monotonic() - t0


def _reconnect(frig, name, d):
    # serial instruments come back on a new /dev/pts/N after a hang-up
    d.reconnect(frig.resources()[name])


@pytest.mark.parametrize("driver", NAMES, indirect=True)
def test_no_reply_is_a_timeout_within_the_timeout(frig, driver):
    name, d = driver
    _, read, cmd = DRIVERS[name]
    good = read(d)
    frig.inject(name, no_reply_on=[cmd])
    exc, dt = _timed(lambda: read(d))
    assert isinstance(exc, InstrumentTimeout), exc
    assert TIMEOUT * 0.9 <= dt < TIMEOUT + MARGIN
    frig.clear_faults(name)
    assert read(d) == good                        # resynchronised, no stale reply


@pytest.mark.parametrize("driver", NAMES, indirect=True)
def test_hang_after_n_messages(frig, driver):
    name, d = driver
    _, read, _ = DRIVERS[name]
    frig.inject(name, no_reply_after=2)
    read(d)
    read(d)
    exc, dt = _timed(lambda: read(d))
    assert isinstance(exc, InstrumentTimeout) and dt < TIMEOUT + MARGIN
    exc, dt = _timed(lambda: read(d))
    assert isinstance(exc, InstrumentTimeout) and dt < TIMEOUT + MARGIN   # still hung
    frig.clear_faults(name)
    read(d)


@pytest.mark.parametrize("driver", NAMES, indirect=True)
def test_dropped_connection_is_connection_lost_then_reconnect(frig, driver):
    name, d = driver
    _, read, cmd = DRIVERS[name]
    good = read(d)
    frig.inject(name, drop_on=[cmd])
    exc, dt = _timed(lambda: read(d))
    assert isinstance(exc, ConnectionLost), exc
    assert dt < TIMEOUT + MARGIN
    frig.clear_faults(name)
    exc, dt = _timed(lambda: read(d))             # the line stays dead: no hang either
    assert isinstance(exc, ConnectionLost) and dt < TIMEOUT + MARGIN
    _reconnect(frig, name, d)
    assert read(d) == good


def test_orderly_close_is_also_connection_lost(frig):
    d = FunctionGenerator.open(frig.resources()["generator"], timeout_s=TIMEOUT)
    try:
        frig.inject("generator", drop_on=["FREQ?"], drop_mode="close")
        exc, dt = _timed(lambda: d.frequency)
        assert isinstance(exc, ConnectionLost) and dt < TIMEOUT + MARGIN
        frig.clear_faults()
        d.reconnect()
        assert d.frequency > 0
    finally:
        frig.clear_faults()
        d.close()


def test_drop_after_n_messages_once(frig):
    d = AsciiPowerAmplifier.open(frig.resources()["amplifier"], timeout_s=TIMEOUT)
    try:
        frig.inject("amplifier", drop_after=3)
        for _ in range(3):
            d.gain
        with pytest.raises(ConnectionLost):
            d.gain
        d.reconnect(frig.resources()["amplifier"])
        for _ in range(5):                        # once only
            d.gain
    finally:
        frig.clear_faults()
        d.close()


@pytest.mark.parametrize("driver", NAMES, indirect=True)
def test_garbled_reply_is_a_protocol_error(frig, driver):
    name, d = driver
    _, read, cmd = DRIVERS[name]
    good = read(d)
    frig.inject(name, garble_on=[cmd])
    exc, dt = _timed(lambda: read(d))
    assert isinstance(exc, ProtocolError), exc
    assert dt < TIMEOUT + MARGIN
    frig.clear_faults(name)
    assert read(d) == good


@pytest.mark.parametrize("driver", NAMES, indirect=True)
def test_instrument_error_carries_code_and_message(frig, driver):
    name, d = driver
    cls, read, cmd = DRIVERS[name]
    setter = {"generator": ("FREQ", lambda: setattr(d, "frequency", 10.0), -222),
              "digitizer": ("ACQ:SRAT", lambda: setattr(d, "sample_rate", 25600), -200),
              "amplifier": ("GAIN", lambda: setattr(d, "gain", 2.0), 3),
              "laser": ("PW", lambda: setattr(d, "sampling_period_us", 50), 22)}[name]
    frig.inject(name, error_on={setter[0]: setter[2]})
    exc, dt = _timed(setter[1])
    assert isinstance(exc, InstrumentError), exc
    assert exc.code == setter[2] and exc.message and dt < TIMEOUT + MARGIN
    frig.clear_faults(name)
    setter[1]()


@pytest.mark.parametrize("driver", ["generator", "digitizer"], indirect=True)
def test_garbage_sent_to_a_scpi_instrument_lands_in_its_error_queue(frig, driver):
    name, d = driver
    d.adapter.write(b"\x01\xfe garbage \x7f;FREQ\n")
    with pytest.raises(InstrumentError) as ei:
        d.check_errors()
    assert ei.value.code == -101
    assert d.errors() == []
    assert d.identify().manufacturer == "rigctl"


def test_garbage_sent_to_serial_instruments_gets_an_error_reply(frig):
    amp = AsciiPowerAmplifier.open(frig.resources()["amplifier"], timeout_s=TIMEOUT)
    las = LaserHead.open(frig.resources()["laser"], timeout_s=TIMEOUT)
    try:
        with pytest.raises(InstrumentError) as ei:
            amp.transact("\x7fGAIN")
        assert ei.value.code == 2
        amp.adapter.write(b"\xff\xfe\n")
        assert amp.read() == "ERR 2 SYNTAX"
        with pytest.raises(InstrumentError) as ei:
            las.transact("QQ")
        assert ei.value.code == 0
        assert amp.gain >= 0 and las.sampling_period_us > 0
    finally:
        amp.close()
        las.close()


def test_digitizer_connection_dropped_mid_stream_resumes_without_loss(frig):
    d = Digitizer.open(frig.resources()["digitizer"], timeout_s=TIMEOUT)
    try:
        d.reset()
        d.start()
        frig.inject("digitizer", drop_after=5)
        got, lost = [], None
        for _ in range(12):
            try:
                got.append(d.fetch(2048))
            except ConnectionLost as exc:
                lost = exc
                d.reconnect()
        assert lost is not None
        assert [b.first_sample for b in got] == [2048 * i for i in range(len(got))]
        assert all(b.gap in (None, 0) for b in got)
    finally:
        frig.clear_faults()
        d.abort()
        d.close()


def test_garbled_block_is_detected_and_the_gap_is_reported(frig):
    d = Digitizer.open(frig.resources()["digitizer"], timeout_s=TIMEOUT)
    try:
        d.reset()
        d.start()
        d.fetch(1024)
        frig.inject("digitizer", garble_on=["FETC?"])
        with pytest.raises(ProtocolError, match="CRC"):
            d.fetch(1024)
        frig.clear_faults()
        b = d.fetch(1024)
        assert b.gap == 1024 and b.first_sample == 2048     # the garbled block is missing
    finally:
        frig.clear_faults()
        d.abort()
        d.close()


def test_sensor_overload_and_amplifier_over_current_from_config():
    rig = make_rig(fast=True, faults={
        "digitizer": {"overload": [3], "overload_after_s": 0.05},
        "amplifier": {"over_current_after_s": 0.02}}).start()
    try:
        res = rig.resources()
        d = Digitizer.open(res["digitizer"])
        a = AsciiPowerAmplifier.open(res["amplifier"])
        a.enable()
        d.start()
        flags = [d.fetch(1024).overload[3] for _ in range(5)]   # 20 ms per block
        assert flags[0] is False and flags[-1] is True
        assert a.status().fault == "over_current"
        d.close()
        a.close()
    finally:
        rig.stop()


def test_cannot_open_is_connection_lost():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                    # nothing listens there now
    t0 = time.monotonic()
    with pytest.raises(ConnectionLost):
        VisaAdapter(f"TCPIP0::127.0.0.1::{port}::SOCKET", timeout_s=TIMEOUT, open_timeout_s=0.5)
    assert time.monotonic() - t0 < 2
    with pytest.raises(ConnectionLost):
        SerialAdapter("/dev/pts/does-not-exist", timeout_s=TIMEOUT)


def test_fault_config_validation():
    f = parse_faults({"generator": {"no_reply_on": ["FREQ?"], "drop_after": 3},
                      "amplifier": {"interlock_open": True}})
    assert f["generator"].drop_after == 3 and f["amplifier"].interlock_open
    bad = [({"gen": {}}, "faults.gen"),
           ({"generator": {"bogus": 1}}, "faults.generator.bogus"),
           ({"generator": {"interlock_open": True}}, "faults.generator.interlock_open"),
           ({"generator": {"drop_after": -1}}, "drop_after"),
           ({"generator": {"drop_after": "3"}}, "drop_after"),
           ({"generator": {"no_reply_on": "FREQ?"}}, "no_reply_on"),
           ({"generator": {"error_on": {"FREQ": "x"}}}, "error_on"),
           ({"generator": {"drop_mode": "explode"}}, "drop_mode"),
           ({"amplifier": {"over_current_after_s": True}}, "over_current_after_s")]
    for table, needle in bad:
        with pytest.raises(FaultConfigError, match=needle.replace(".", r"\.")):
            parse_faults(table)
    with pytest.raises(FaultConfigError, match="not a command"):
        FaultPlan("generator", InstrumentFaults(no_reply_on=["FOO?"]),
                  normalize=lambda s: None)


def test_fault_plan_counts_and_actions():
    p = FaultPlan("x", InstrumentFaults(no_reply_after=2, no_reply_count=2, garble_after=0))
    acts = [p.on_message(["A"]) for _ in range(6)]
    assert [a.garble for a in acts] == [True, False, False, False, False, False]
    assert [a.no_reply for a in acts] == [False, False, True, True, False, False]


def test_sim_config_file(tmp_path):
    p = tmp_path / "sim.toml"
    p.write_text('seed = 3\n[sim]\nfast = true\n[faults.laser]\nalarm = true\n'
                 '[faults.generator]\nerror_on = { "FREQ" = -222 }\n')
    cfg = load_sim_config(p)
    assert cfg.sim.fast and cfg.faults["laser"].alarm and cfg.rig.seed == 3
    assert cfg.faults["generator"].error_on == {"FREQ": -222}
    for text, needle in [("[sim]\nfats = true\n", "sim.fats"),
                         ("[faults.laser]\nalarms = true\n", "faults.laser.alarms"),
                         ("seeed = 1\n", "seeed"), ("[sim\n", "not valid TOML"),
                         ("[sim]\niepe_sensors = [\"nose\"]\n", "nose")]:
        p.write_text(text)
        with pytest.raises(SimConfigError, match=needle) as ei:
            load_sim_config(p)
        assert "\n" not in str(ei.value) and str(p) in str(ei.value)
