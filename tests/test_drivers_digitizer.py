"""Digitizer driver and block streaming against the simulated digitizer over TCP."""

import time

import numpy as np
import pytest

from rigctl.drivers import Digitizer, InstrumentError, ProtocolError, SettingOutOfRange
from rigctl.drivers.digitizer import HEADER_SIZE, pack_block, unpack_block

from sim_stub import make_rig, shared_rig  # noqa: F401


@pytest.fixture
def dig(shared_rig):
    d = Digitizer.open(shared_rig.resources()["digitizer"], timeout_s=1.0)
    d.reset()
    yield d
    shared_rig.clear_faults()
    d.abort()
    d.close()


def test_block_format_round_trip_and_crc():
    data = np.arange(12, dtype=np.float32).reshape(4, 3)
    payload = pack_block(1000, data, (1, 2, 5), overload_channels=(5,), sample_rate=51200.0,
                         trigger_time_s=1.5, overrun=True, end=False)
    assert payload[:4] == b"RGD1" and len(payload) == HEADER_SIZE + 4 * 12 + 4
    b = unpack_block(payload)
    assert b.first_sample == 1000 and b.channels == (1, 2, 5) and b.n_samples == 4
    assert b.overload == {1: False, 2: False, 5: True} and b.overrun and not b.end
    assert b.sample_rate == 51200.0 and b.trigger_time_s == 1.5
    np.testing.assert_array_equal(b.data, data)
    np.testing.assert_array_equal(b.column(5), data[:, 2])
    bad = bytearray(payload)
    bad[HEADER_SIZE + 5] ^= 1
    with pytest.raises(ProtocolError, match="CRC"):
        unpack_block(bytes(bad))
    with pytest.raises(ProtocolError):
        unpack_block(payload[:-8])
    with pytest.raises(ProtocolError):
        unpack_block(b"XXXX" + payload[4:])


def test_identify_channels_and_labels(dig):
    assert dig.identify().model == "SIM-DAQ5"
    assert dig.channel_count == 5
    assert dig.labels() == {1: "force", 2: "displacement", 3: "acceleration", 4: "drive",
                            5: "current"}
    assert [c.enabled for c in dig.channels] == [True, True, True, False, False]


def test_channel_settings_round_trip(dig, shared_rig):
    ch = dig.channel(3)
    ch.coupling = "AC"
    ch.iepe = True
    ch.range = 0.7              # coerced up to the next input range
    ch.sensitivity = 0.0102
    ch.unit = "m/s^2"
    ch.enabled = True
    assert (ch.coupling, ch.iepe, ch.range, ch.sensitivity, ch.unit, ch.enabled) == (
        "AC", True, 1.0, 0.0102, "m/s^2", True)
    assert ch.label == "acceleration"
    with pytest.raises(InstrumentError) as ei:
        ch.coupling = "DC"      # IEPE needs AC
    assert ei.value.code == -221
    ch.configure(iepe=False, coupling="DC")   # ordered so that each step is legal
    assert (ch.iepe, ch.coupling) == (False, "DC")
    with pytest.raises(InstrumentError):
        ch.iepe = True          # still DC
    with pytest.raises(SettingOutOfRange):
        ch.range = 20
    with pytest.raises(SettingOutOfRange):
        ch.coupling = "GND"
    with pytest.raises(InstrumentError) as ei:
        dig.channel(9).range = 1.0
    assert ei.value.code == -114


def test_acquisition_settings(dig):
    dig.sample_rate = 25600
    assert dig.sample_rate == 25600
    dig.sample_rate = 20000      # coerced to 51200/3
    assert dig.sample_rate == pytest.approx(51200 / 3)
    dig.sample_rate = 51200
    dig.points = 1000
    dig.block_size = 256
    dig.trigger_source = "BUS"
    assert (dig.points, dig.block_size, dig.trigger_source) == (1000, 256, "BUS")
    with pytest.raises(InstrumentError) as ei:
        dig.sample_rate = 102400
    assert ei.value.code == -222
    with pytest.raises(SettingOutOfRange):
        dig.block_size = 100000
    with pytest.raises(SettingOutOfRange):
        dig.fetch(0)


def test_armed_then_triggered_start(dig):
    dig.trigger_source = "BUS"
    dig.initiate()
    assert dig.acquisition_state == "WAIT"
    with pytest.raises(InstrumentError) as ei:
        dig.fetch(64)
    assert ei.value.code == -214
    with pytest.raises(InstrumentError) as ei:
        dig.initiate()
    assert ei.value.code == -213
    with pytest.raises(InstrumentError):
        dig.channel(4).enabled = True        # not while armed
    dig.trigger()
    assert dig.acquisition_state == "RUN"
    b = dig.fetch(64)
    assert b.first_sample == 0 and b.n_samples == 64 and b.gap is None
    assert list(b.by_label()) == ["force", "displacement", "acceleration"]
    assert b.overload_by_label() == {"force": False, "displacement": False, "acceleration": False}
    b2 = dig.fetch(64)
    assert b2.first_sample == 64 and b2.gap == 0
    dig.abort()
    assert dig.acquisition_state == "IDLE"
    with pytest.raises(InstrumentError) as ei:
        dig.trigger()
    assert ei.value.code == -211


def test_nothing_acquired_is_230(dig):
    with pytest.raises(InstrumentError) as ei:
        dig.fetch(10)
    assert ei.value.code == -230


def test_finite_acquisition_ends_with_end_flag(dig):
    dig.points = 1000
    dig.start()
    blocks = list(dig.stream(300))
    assert [b.n_samples for b in blocks] == [300, 300, 300, 100]
    assert blocks[-1].end and not any(b.end for b in blocks[:-1])
    assert dig.acquisition_state == "DONE"
    assert all(b.gap == 0 for b in blocks[1:])


def test_full_rate_three_channels_several_seconds_no_sample_lost(dig, shared_rig):
    """51.2 kS/s x 3 channels for 3 s of simulated time, counter continuous."""
    from rigctl.drivers import AsciiPowerAmplifier, FunctionGenerator
    res = shared_rig.resources()
    gen = FunctionGenerator.open(res["generator"])
    amp = AsciiPowerAmplifier.open(res["amplifier"])
    gen.reset()
    gen.configure_sine(30.0, 0.5)          # drive the fin for real during the stream
    gen.output = True
    amp.gain = 10
    amp.enable()
    dig.sample_rate = 51200
    for n in (1, 3):
        dig.channel(n).configure(coupling="AC", iepe=True)
    assert [c.number for c in dig.channels if c.enabled] == [1, 2, 3]
    dig.start()
    n_blocks = 3 * 51200 // 4096 + 1
    total, expected = 0, 0
    t0 = time.monotonic()
    for b in dig.stream(4096, max_blocks=n_blocks):
        assert b.first_sample == expected
        assert b.gap in (None, 0) and not b.overrun
        assert b.data.shape == (4096, 3) and b.data.dtype == np.float32
        assert b.sample_rate == 51200.0 and b.channels == (1, 2, 3)
        expected = b.next_sample
        total += b.n_samples
    assert total >= 3 * 51200
    assert time.monotonic() - t0 < 15
    assert shared_rig.digitizer.dropped == 0
    assert np.ptp(b.column(2)) > 0          # the laser channel saw motion
    amp.disable()
    gen.output = False
    amp.close()
    gen.close()


def test_decimated_rate():
    rig = make_rig(fast=True).start()
    try:
        d = Digitizer.open(rig.resources()["digitizer"], timeout_s=1.0)
        d.sample_rate = 12800
        d.start()
        blocks = [d.fetch(1280) for _ in range(5)]
        assert all(b.sample_rate == 12800 for b in blocks)
        assert blocks[-1].next_sample == 6400
        assert rig.sample_index >= 6400 * 4      # the physics ran 4x as many samples
        d.close()
    finally:
        rig.stop()


def test_real_time_fetch_blocks_until_the_samples_exist():
    rig = make_rig(fast=False).start()
    try:
        d = Digitizer.open(rig.resources()["digitizer"], timeout_s=1.0)
        d.start()
        t0 = time.monotonic()
        blocks = [d.fetch(5120) for _ in range(4)]     # 0.4 s of data
        elapsed = time.monotonic() - t0
        assert 0.3 < elapsed < 5.0
        assert [b.first_sample for b in blocks] == [0, 5120, 10240, 15360]
        assert all(b.gap in (None, 0) for b in blocks)
        d.close()
    finally:
        rig.stop()


def test_buffer_overrun_shows_as_a_gap_and_overrun_flag():
    rig = make_rig(fast=False, digitizer_buffer_samples=65536).start()
    try:
        d = Digitizer.open(rig.resources()["digitizer"], timeout_s=1.0)
        d.start()
        first = d.fetch(1000)
        deadline = time.monotonic() + 6      # > 1.3 s: more samples arrive than it holds
        while rig.digitizer.dropped == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        blocks = [d.fetch(65536)]
        blocks.append(d.fetch(1000))
        gaps = [b.gap for b in blocks]
        assert first.gap is None
        assert any(g and g > 0 for g in gaps), gaps
        assert any(b.overrun for b in blocks)
        assert rig.digitizer.dropped > 0
        d.close()
    finally:
        rig.stop()


def test_overload_flags_from_range_and_injection(dig, shared_rig):
    shared_rig.inject("digitizer", overload=["displacement"])
    dig.start()
    b = dig.fetch(256)
    assert b.overload == {1: False, 2: True, 3: False}
    dig.abort()
    shared_rig.clear_faults()
    dig.start()
    assert dig.fetch(256).overload == {1: False, 2: False, 3: False}


def test_iepe_off_sensor_reads_zero_and_drive_channel_sees_the_generator(dig, shared_rig):
    from rigctl.drivers import FunctionGenerator
    gen = FunctionGenerator.open(shared_rig.resources()["generator"])
    try:
        gen.reset()
        gen.configure_sine(100.0, 2.0)
        gen.output = True
        for ch in dig.channels:
            ch.enabled = True
        dig.start()
        dig.fetch(4096)
        b = dig.fetch(4096)
        drive = b.column(4)
        assert 0.9 < float(np.max(drive)) <= 1.01        # 2 Vpp sine
        assert np.all(b.column(1) == 0) and np.all(b.column(3) == 0)   # IEPE off
        assert not b.overload[4]
        dig.abort()
        dig.channel(4).range = 0.1                        # 1 V peak on a 0.1 V range
        dig.start()
        b = dig.fetch(4096)
        assert b.overload[4] and not b.overload[2]
        assert float(np.max(np.abs(b.column(4)))) <= 0.1 + 1e-6   # clipped at the range
    finally:
        gen.output = False
        gen.close()
