"""Keysight Truevolt digitizing DMMs as the digitizer, end to end: pyvisa-py
over loopback sockets to simulated 34465As on the rig's physics, blocks
into a real run file.  REAL,32 and REAL,64, both byte orders, definite and
``#0`` indefinite blocks."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from identify.runfile import ChannelSpec
from rigctl.blocks import Block
from rigctl.drivers import FunctionGenerator, InstrumentError, SettingOutOfRange
from rigctl.drivers.keysight_daq import KeysightDaq
from rigctl.sim.rig import SimOptions, SimulatedRig
from rigctl.stream import RunWriter

FS = 51200.0 / 4
N = 1024
BLOCKS = 4
F_DRIVE = 100.0
VPP = 1.0


def _rig(indefinite: bool, memory: int = 2_000_000) -> SimulatedRig:
    return SimulatedRig(options=SimOptions(fast=True, keysight_daq=True,
                                           keysight_indefinite_blocks=indefinite,
                                           keysight_memory=memory))


def _record(dig: KeysightDaq, path) -> list:
    labels = list(dig.labels().values())
    specs = [ChannelSpec(name, "voltage", "V") for name in labels]
    w = RunWriter(path, specs, sample_rate_hz=FS, mode="w")
    w.start()
    blocks = []
    try:
        dig.start()
        for _ in range(BLOCKS):
            blk = dig.fetch(N)
            blocks.append(blk)
            w.put(Block.from_columns(blk.first_sample, blk.data, labels))
        dig.abort()
    finally:
        w.close()
    return blocks


@pytest.mark.parametrize("indefinite", [False, True], ids=["definite", "indefinite"])
@pytest.mark.parametrize("bits,swapped", [(32, True), (32, False), (64, True), (64, False)],
                         ids=["real32-swap", "real32-norm", "real64-swap", "real64-norm"])
def test_blocks_reach_the_run_file_continuous(tmp_path, bits, swapped, indefinite):
    with _rig(indefinite) as rig:
        gen = FunctionGenerator.open(rig.resources()["generator"])
        gen.reset()     # *RST, then OUTP:LOAD INF (the sim amplifier input is high impedance)
        gen.configure_sine(F_DRIVE, VPP)
        gen.output_on()
        dig = KeysightDaq.open(rig.resources()["keysight-daq"], real_bits=bits, swapped=swapped)
        try:
            dig.reset()
            dig.sample_rate = FS
            dig.points = 0
            blocks = _record(dig, tmp_path / "run.h5")
        finally:
            dig.close()
            gen.output_off()
            gen.close()
    assert [b.first_sample for b in blocks] == [k * N for k in range(BLOCKS)]
    assert [b.gap for b in blocks] == [None] + [0] * (BLOCKS - 1)
    assert not any(b.overrun for b in blocks)
    with h5py.File(tmp_path / "run.h5", "r", swmr=True) as f:
        g = f["runs/run001"]
        counter = g["sample_counter"][:]
        drive = g["channels/drive"][:]
    np.testing.assert_array_equal(counter, np.arange(BLOCKS * N))
    # the drive monitor reads the generator's sine (1 V/V): amplitude and
    # frequency against the commanded ones
    t = np.arange(drive.size) / FS
    basis = np.column_stack([np.sin(2 * np.pi * F_DRIVE * t), np.cos(2 * np.pi * F_DRIVE * t),
                             np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, drive.astype(np.float64), rcond=None)
    amp = float(np.hypot(coef[0], coef[1]))
    assert amp == pytest.approx(VPP / 2, rel=0.03)
    resid = drive - basis @ coef
    assert float(np.std(resid)) < 0.02 * amp
    # what the file holds is what the driver fetched, bit for bit (float32)
    np.testing.assert_array_equal(drive, np.concatenate([b.by_label()["drive"] for b in blocks]))


def test_overload_reading_is_flagged_and_clipped():
    with _rig(False) as rig:
        gen = FunctionGenerator.open(rig.resources()["generator"])
        gen.reset()     # *RST, then OUTP:LOAD INF (the sim amplifier input is high impedance)
        gen.configure_sine(F_DRIVE, 4.0)          # ±2 V on the drive monitor
        gen.output_on()
        dig = KeysightDaq.open(rig.resources()["keysight-daq"])
        try:
            dig.reset()
            dig.sample_rate = FS
            drive = [n for n, lab in dig.labels().items() if lab == "drive"][0]
            dig.channel(drive).configure(range=1.0)           # 1 V range, 120 % = 1.2 V
            assert dig.channel(drive).range == 1.0
            dig.start()
            blk = dig.fetch(N)
            dig.abort()
        finally:
            dig.close()
            gen.output_off()
            gen.close()
    assert blk.overload[drive] is True
    assert not any(v for ch, v in blk.overload.items() if ch != drive)
    col = blk.column(drive)
    assert np.all(np.isfinite(col)) and float(np.abs(col).max()) <= 1.0
    assert float(np.abs(col).max()) == 1.0        # clipped at the range, not 9.9E37


def test_overrun_is_reported_when_the_meter_memory_overflows():
    with _rig(False, memory=2048) as rig:
        dig = KeysightDaq.open(rig.resources()["keysight-daq"])
        try:
            dig.reset()
            dig.sample_rate = FS
            dig.start()
            first = dig.fetch(1024)
            assert not first.overrun
            rig.advance(3 * 4096 * 4)        # the meters fill 3 × 4096 readings: 2048 kept
            late = dig.fetch(1024)
            dig.abort()
        finally:
            dig.close()
    assert late.overrun


def test_bad_settings_refused_before_anything_is_sent():
    with _rig(False) as rig:
        dig = KeysightDaq.open(rig.resources()["keysight-daq"])
        try:
            with pytest.raises(SettingOutOfRange, match="IEPE"):
                dig.channel(1).configure(coupling="AC", iepe=True)
            with pytest.raises(SettingOutOfRange, match="coupling"):
                dig.channel(1).configure(coupling="AC")
            with pytest.raises(SettingOutOfRange, match="range"):
                dig.channel(1).configure(range=2000.0)
            with pytest.raises(SettingOutOfRange, match="sample rate"):
                dig.sample_rate = 1e6
            assert dig.channel(1).coupling == "DC" and dig.channel(1).iepe is False
        finally:
            dig.close()


def test_sample_rate_reads_back_what_the_meters_set():
    with _rig(False) as rig:
        dig = KeysightDaq.open(rig.resources()["keysight-daq"])
        try:
            dig.reset()
            dig.sample_rate = 12345.0          # the simulated meters' timer: k / 51.2 kHz
            assert dig.sample_rate == pytest.approx(12800.0)
            dig.start()
            assert dig.fetch(256).sample_rate == pytest.approx(12800.0)
            dig.abort()
        finally:
            dig.close()


def test_meter_error_is_raised_with_its_code():
    with _rig(False) as rig:
        dig = KeysightDaq.open(rig.resources()["keysight-daq"])
        try:
            m = dig.meters[0]
            m.write("FORM:DATA REAL,32")
            # nothing measured: DATA:REM? without WAIT cannot deliver
            m.write("DATA:REM? 10")
            payload = m.read_real_block(40)
            assert payload == b""
            assert m.next_error()[0] == -222
            with pytest.raises(InstrumentError):
                m.write_checked("SAMP:TIM 1e-9")
        finally:
            dig.close()


def test_a_stepped_sine_run_with_the_meters_as_the_rigs_digitizer(tmp_path):
    """The whole run (rig set-up, level control, watchdog, run file) on the
    DMMs: IEPE sensors behind a conditioner (DC, no IEPE current); the laser
    head is an LK-G, polled by the run's monitor."""
    from rigctl.commands.run import execute
    from rigctl.plans import load_plan
    from rigctl.rig_setup import Rig, sensors_from_sim_config
    from rigctl.rigfile import template_rig

    sim = SimulatedRig(options=SimOptions(fast=True, keysight_daq=True,
                                          laser_protocol="keyence-lkg"))
    sim.start()
    res = sim.resources()
    res["digitizer"] = res.pop("keysight-daq")
    sensors = sensors_from_sim_config(sim.config)
    for name in ("force", "acceleration"):
        sensors[name].coupling, sensors[name].iepe = "DC", False
    # the drivers chosen by registry name, as a rig file names them
    rig_file = template_rig()
    rig_file.instruments["digitizer"].driver = "keysight-daq"
    rig_file.instruments["laser"].driver = "keyence-lkg"
    rig = Rig(res, sensors=sensors, sim=sim, rig=rig_file)
    out = tmp_path / "RUN.h5"
    lines: list[str] = []
    plan = load_plan("stepped-sine", {"frequencies_hz": [30.0], "levels": [8.0], "dwell_s": 0.6,
                                      "settle_s": 0.1, "rest_s": 0.1}, simulated=True)
    try:
        status, _ = execute(rig, plan, out, printer=lines.append)
    finally:
        rig.close()
    assert status == 0, "\n".join(lines)
    assert any("digitizer: Keysight Technologies 5 x 34465A" in line for line in lines)
    assert any("laser: KEYENCE LK-G" in line for line in lines)
    assert sim.plans["laser"].messages >= 2          # M0 at connect, then M1 status polls
    with h5py.File(out, "r", swmr=True) as f:
        g = f["runs/run001"]
        counter = g["sample_counter"][:]
        force = g["channels/force"][:]
        segments = g["segments"][:]
        assert bool(g.attrs["complete"])
    assert counter.size > 0
    np.testing.assert_array_equal(np.diff(counter), 1)
    assert float(np.max(np.abs(force))) > 2.0          # the force was driven (N, SI)
    achieved = [float(x) for x in segments["achieved_level"] if np.isfinite(x)]
    assert achieved and achieved[-1] == pytest.approx(8.0, rel=0.1)
