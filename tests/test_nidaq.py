"""The NI-DAQmx backend against a STAND-IN at the nidaqmx API boundary.

NI-DAQmx cannot run here: these tests install tests/nidaqmx_standin.py as
``nidaqmx`` (marked ``nidaqmx_standin``).  The stand-in has the real API's
signatures and refuses arguments it does not take; its bench feeds known
sines, so values are checked against truth."""

from __future__ import annotations

import inspect

import h5py
import nidaqmx_standin as S
import numpy as np
import pytest

from identify.runfile import ChannelSpec
from rigctl.blocks import Block
from rigctl.drivers import InstrumentError, SettingOutOfRange
from rigctl.stream import RunWriter

pytestmark = pytest.mark.nidaqmx_standin

DEV = "cDAQ1Mod1"
ADDR = (f"force={DEV}/ai0;displacement={DEV}/ai1;acceleration={DEV}/ai2;drive={DEV}/ai3")
FS = 25600.0
N = 2048
TEDS_MV_PER_G = 10.2


@pytest.fixture
def bench():
    b = S.Bench(device=DEV, signals={
        f"{DEV}/ai0": S.Signal(amplitude_v=0.2, frequency_hz=40.0, iepe_sensor=True),
        f"{DEV}/ai1": S.Signal(amplitude_v=1.5, frequency_hz=40.0, offset_v=0.3),
        f"{DEV}/ai2": S.Signal(amplitude_v=0.8, frequency_hz=40.0, iepe_sensor=True,
                               teds=dict(mfg_id=43, model=352, serial=123456,
                                         sensitivity=TEDS_MV_PER_G,
                                         sensitivity_units=S.AccelSensitivityUnits.MILLIVOLTS_PER_G)),
        f"{DEV}/ai3": S.Signal(amplitude_v=2.0, frequency_hz=40.0),
    })
    saved = S.install(b)
    try:
        yield b
    finally:
        S.uninstall(saved)


def _open():
    from rigctl.drivers.nidaq import NiDaq
    return NiDaq.open(ADDR)


def _configure(dig):
    dig.reset()
    dig.sample_rate = FS
    dig.points = 0
    labels = dig.labels()
    for n, label in labels.items():
        ch = dig.channel(n)
        if label in ("force", "acceleration"):
            ch.configure(enabled=True, coupling="AC", iepe=True, range=5.0)
        else:
            ch.configure(enabled=True, coupling="DC", iepe=False, range=5.0)


def _amplitude(x, f, fs):
    t = np.arange(x.size) / fs
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, x.astype(np.float64), rcond=None)
    return float(np.hypot(coef[0], coef[1])), float(coef[2])


def test_task_setup_uses_the_documented_calls(bench):
    dig = _open()
    _configure(dig)
    dig.start()
    dig.fetch(N)
    dig.close()
    # the acquisition task's channels (a throw-away task asks the rate first)
    adds = [a for a in bench.calls_named("add_ai_voltage_chan") if a["name_to_assign_to_channel"]]
    assert [a["physical_channel"] for a in adds] == [f"{DEV}/ai{i}" for i in range(4)]
    assert [a["name_to_assign_to_channel"] for a in adds] == ["force", "displacement",
                                                              "acceleration", "drive"]
    assert all(a["min_val"] == -5.0 and a["max_val"] == 5.0 for a in adds)
    assert all(a["terminal_config"] is S.TerminalConfiguration.PSEUDO_DIFF for a in adds)
    coupling = {a["channel"]: a["value"] for a in bench.calls_named("ai_coupling")}
    assert coupling == {"force": S.Coupling.AC, "displacement": S.Coupling.DC,
                        "acceleration": S.Coupling.AC, "drive": S.Coupling.DC}
    excit = {a["channel"]: a["value"] for a in bench.calls_named("ai_excit_src")}
    assert excit["force"] is S.ExcitationSource.INTERNAL
    assert excit["drive"] is S.ExcitationSource.NONE
    current = {a["channel"]: a["value"] for a in bench.calls_named("ai_excit_val")}
    assert current == {"force": 0.002, "acceleration": 0.002}
    timing = bench.calls_named("cfg_samp_clk_timing")[-1]
    assert timing["rate"] == FS and timing["sample_mode"] is S.AcquisitionType.CONTINUOUS
    assert timing["samps_per_chan"] >= 10 * FS
    (read,) = bench.calls_named("read_many_sample")
    assert read["shape"] == (4, N) and read["n"] == N
    names = [n for n, _ in bench.calls]
    assert names.index("start") < names.index("read_many_sample") < names.index("stop")
    assert names[-1] == "close"
    assert bench.resets == 1


def test_blocks_are_volts_with_a_continuous_counter_into_the_run_file(bench, tmp_path):
    dig = _open()
    _configure(dig)
    labels = list(dig.labels().values())
    w = RunWriter(tmp_path / "ni.h5", [ChannelSpec(x, "voltage", "V") for x in labels],
                  sample_rate_hz=FS, mode="w")
    w.start()
    dig.start()
    blocks = [dig.fetch(N) for _ in range(3)]
    for b in blocks:
        w.put(Block.from_columns(b.first_sample, b.data, labels))
    dig.close()
    w.close()
    assert [b.first_sample for b in blocks] == [0, N, 2 * N]
    assert [b.gap for b in blocks] == [None, 0, 0]
    with h5py.File(tmp_path / "ni.h5", "r", swmr=True) as f:
        counter = f["runs/run001/sample_counter"][:]
        ch = {x: f[f"runs/run001/channels/{x}"][:] for x in labels}
    np.testing.assert_array_equal(counter, np.arange(3 * N))
    amp, mean = _amplitude(ch["drive"], 40.0, FS)
    assert amp == pytest.approx(2.0, rel=1e-4) and abs(mean) < 1e-4
    amp, mean = _amplitude(ch["displacement"], 40.0, FS)       # DC coupled: offset kept
    assert amp == pytest.approx(1.5, rel=1e-4) and mean == pytest.approx(0.3, abs=1e-4)
    amp, _ = _amplitude(ch["force"], 40.0, FS)                 # IEPE powered: it reads
    assert amp == pytest.approx(0.2, rel=1e-4)
    assert not any(any(b.overload.values()) for b in blocks)


def test_iepe_off_reads_nothing_and_iepe_needs_ac(bench):
    dig = _open()
    _configure(dig)
    force = [n for n, lab in dig.labels().items() if lab == "force"][0]
    dig.channel(force).configure(iepe=False)
    dig.start()
    blk = dig.fetch(N)
    dig.close()
    assert float(np.abs(blk.column(force)).max()) == 0.0
    dig = _open()
    with pytest.raises(SettingOutOfRange, match="AC"):
        dig.channel(force).configure(coupling="DC", iepe=True)
    dig.close()


def test_overload_reported_per_channel(bench):
    bench.signals[f"{DEV}/ai3"].amplitude_v = 7.0          # beyond the NI 9234's ±5 V
    dig = _open()
    _configure(dig)
    dig.start()
    blk = dig.fetch(N)
    dig.close()
    drive = [n for n, lab in dig.labels().items() if lab == "drive"][0]
    assert blk.overload[drive] is True
    assert [c for c, v in blk.overload.items() if v] == [drive]
    assert float(np.abs(blk.column(drive)).max()) == pytest.approx(5.0)
    # DAQmx's rule: the list is read only after overloaded_chans_exist said so
    names = [n for n, _ in bench.calls]
    assert names.index("overloaded_chans_exist") < names.index("overloaded_chans")


def test_overrun_is_reported_as_an_error_naming_it(bench):
    bench.overrun_on_read = 2
    dig = _open()
    _configure(dig)
    dig.start()
    dig.fetch(N)
    with pytest.raises(InstrumentError) as ei:
        dig.fetch(N)
    dig.close()
    assert ei.value.code == -200279 and "overrun" in str(ei.value)


def test_teds_sensitivity_read_where_present(bench):
    dig = _open()
    acc = [n for n, lab in dig.labels().items() if lab == "acceleration"][0]
    assert set(dig.teds_info) == {acc}
    info = dig.teds_info[acc]
    assert info["serial"] == 123456 and info["model"] == 352
    assert info["sensitivity"] == pytest.approx(TEDS_MV_PER_G * 1e-3 / 9.80665, rel=1e-12)
    assert dig.channel(acc).cfg.teds_sensitivity == pytest.approx(info["sensitivity"])
    dig.close()


def test_identity_and_rate_coercion(bench):
    dig = _open()
    idn = dig.identify()
    assert idn.manufacturer == "National Instruments" and idn.model == "NI 9234"
    assert idn.serial == "1A2B3C4D"
    _configure(dig)
    dig.sample_rate = 20000.0          # the 9234 runs at 51.2 kS/s / n: up to 25.6 kS/s
    assert dig.sample_rate == pytest.approx(25600.0)   # known before the acquisition starts
    dig.start()
    blk = dig.fetch(256)
    dig.close()
    assert dig.sample_rate == pytest.approx(25600.0) and blk.sample_rate == pytest.approx(25600.0)


def test_range_beyond_the_device_is_refused_before_any_call(bench):
    dig = _open()
    n_calls = len(bench.calls)
    with pytest.raises(SettingOutOfRange, match="range"):
        dig.channel(1).configure(range=10.0)
    assert len(bench.calls) == n_calls
    dig.close()


def test_the_standin_refuses_arguments_the_real_api_does_not_take(bench):
    """The stand-in is only worth something if it is strict: check that it is."""
    t = S.Task()
    with pytest.raises(TypeError):
        t.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0", range=5.0)
    with pytest.raises(TypeError):
        t.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0", terminal_config="PSEUDO_DIFF")
    with pytest.raises(TypeError):
        t.timing.cfg_samp_clk_timing(FS, mode=S.AcquisitionType.CONTINUOUS)
    ch = t.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0")
    with pytest.raises(AttributeError):
        ch.ai_iepe = True
    with pytest.raises(TypeError):
        ch.ai_coupling = "AC"
    reader = S.AnalogMultiChannelReader(t.in_stream)
    t.timing.cfg_samp_clk_timing(FS, sample_mode=S.AcquisitionType.CONTINUOUS, samps_per_chan=100)
    t.start()
    with pytest.raises(S.DaqError):
        reader.read_many_sample(np.zeros((10, 1)), number_of_samples_per_channel=10)
    with pytest.raises(TypeError):
        reader.read_many_sample(np.zeros((1, 10)), samples=10)
    # signatures as documented
    params = list(inspect.signature(S.AIChannelCollection.add_ai_voltage_chan).parameters)
    assert params == ["self", "physical_channel", "name_to_assign_to_channel", "terminal_config",
                      "min_val", "max_val", "units", "custom_scale_name"]
    t.close()


def test_missing_nidaqmx_is_a_clear_error(monkeypatch):
    import sys

    from rigctl.drivers import ConnectionLost
    from rigctl.drivers.nidaq import NiDaq
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(ConnectionLost, match="nidaqmx package is not installed"):
        NiDaq.open(ADDR)
