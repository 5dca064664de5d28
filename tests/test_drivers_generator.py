"""FunctionGenerator driver against the simulated 33500B over a real TCP socket."""

import pytest

from rigctl.drivers import FunctionGenerator, InstrumentError, SettingOutOfRange

from sim_stub import shared_rig  # noqa: F401  (fixture)


@pytest.fixture
def gen(shared_rig):
    g = FunctionGenerator.open(shared_rig.resources()["generator"], timeout_s=1.0)
    g.reset()
    yield g
    shared_rig.clear_faults()
    g.close()


def test_identify_reset_opc(gen):
    idn = gen.identify()
    assert (idn.manufacturer, idn.model) == ("rigctl", "SIM-33500B")
    gen.frequency = 77
    raw = FunctionGenerator(gen.adapter, load=None, connect=False)   # *RST alone
    raw.reset()
    assert raw.frequency == 1000.0 and raw.amplitude == 0.1 and raw.output is False
    assert raw.load == 50.0                            # a 33500B after *RST
    gen.reset()
    # the driver's reset then tells the load (default INF): the same output voltage is
    # now called 0.2 Vpp, as a 33500B rescales it; Vpp explicitly, autoranging on
    assert gen.load == float("inf") and gen.amplitude == pytest.approx(0.2)
    assert gen.voltage_unit == "VPP" and gen.range_auto is True and gen.output is False
    gen.wait_complete()
    assert gen.errors() == []
    gen.write("BOGUS")
    gen.clear_status()                    # *CLS empties the error queue
    assert gen.errors() == []


def test_every_setting_round_trips(gen, shared_rig):
    gen.waveform = "SQUARE"
    assert gen.waveform == "SQU"
    gen.waveform = "sin"
    gen.frequency = 12.5
    gen.amplitude = 2.0
    gen.offset = -1.0
    gen.noise_bandwidth = 5000
    gen.sweep_spacing = "LOG"
    gen.sweep_start = 5
    gen.sweep_stop = 50
    gen.sweep_time = 20
    gen.burst_cycles = 7
    assert (gen.frequency, gen.amplitude, gen.offset) == (12.5, 2.0, -1.0)
    assert gen.noise_bandwidth == 5000
    assert (gen.sweep_spacing, gen.sweep_start, gen.sweep_stop, gen.sweep_time) == ("LOG", 5, 50, 20)
    assert gen.burst_cycles == 7
    gen.output = True
    assert gen.output is True
    sim = shared_rig.generator
    assert (sim.func, sim.freq, sim.ampl, sim.offs, sim.output) == ("SIN", 12.5, 2.0, -1.0, True)
    d = sim.drive_settings()
    assert d["output_on"] and d["frequency_hz"] == 12.5 and d["sweep"] is None
    gen.sweep_enabled = True
    assert gen.sweep_enabled is True
    assert sim.drive_settings()["sweep"] == dict(start_hz=5, stop_hz=50, time_s=20, spacing="LOG")
    gen.sweep_enabled = False
    gen.burst_enabled = True
    assert gen.burst_enabled is True
    gen.burst_enabled = False
    gen.output = False
    assert gen.state()["output"] is False


def test_configure_helpers(gen, shared_rig):
    gen.configure_sine(40.0, 3.0, 0.5)
    assert (gen.waveform, gen.frequency, gen.amplitude, gen.offset) == ("SIN", 40.0, 3.0, 0.5)
    gen.configure_sweep(5, 50, 10, "LOG", amplitude_vpp=1.0)
    assert gen.sweep_enabled and gen.sweep_spacing == "LOG" and gen.amplitude == 1.0
    gen.configure_burst(3)
    assert gen.burst_enabled and gen.burst_cycles == 3 and gen.sweep_enabled is False
    gen.configure_noise(1000, 0.4)
    assert gen.waveform == "NOIS" and gen.burst_enabled is False
    assert shared_rig.generator.drive_settings()["noise_bandwidth_hz"] == 1000
    gen.output_on()
    assert gen.output
    gen.output_off()
    assert not gen.output


def test_configure_burst_during_sweep_raises(gen):
    gen.configure_sweep(5, 50, 10)
    with pytest.raises(InstrumentError) as ei:
        gen.burst_enabled = True
    assert ei.value.code == -221 and "exclusive" in ei.value.message


@pytest.mark.parametrize("attr,value", [
    ("frequency", 0.0), ("frequency", 30e6), ("amplitude", 0.0005), ("amplitude", 10.5),
    ("offset", 5.5), ("sweep_time", 0.0001), ("burst_cycles", 0), ("waveform", "TRI"),
    ("sweep_spacing", "CUBIC"), ("noise_bandwidth", 1e9),
])
def test_out_of_range_never_reaches_the_instrument(gen, shared_rig, attr, value):
    plan = shared_rig.plans["generator"]
    before = plan.messages
    with pytest.raises(SettingOutOfRange) as ei:
        setattr(gen, attr, value)
    assert plan.messages == before
    assert attr in str(ei.value) and "allowed" in str(ei.value)
    with pytest.raises(ValueError):
        gen.configure_sine(value if attr == "frequency" else 10.0,
                           value if attr == "amplitude" else 1.0,
                           value if attr == "offset" else 0.0) if attr in (
            "frequency", "amplitude", "offset") else setattr(gen, attr, value)
    assert plan.messages == before


def test_instrument_refusal_raises_instrument_error_with_code(gen):
    gen.load = 50                     # |offset| + amplitude/2 <= 5 V is the 50 ohm limit (10 V into INF)
    gen.amplitude = 2.0
    with pytest.raises(InstrumentError) as ei:
        gen.offset = 4.5              # 4.5 + 1.0 > 5 V
    e = ei.value
    assert e.code == -221 and "Settings conflict" in e.message and e.command == "VOLT:OFFS 4.5"
    assert gen.offset == 0.0          # refused, not applied
    assert gen.errors() == []         # the queue was drained by the driver
    with pytest.raises(InstrumentError):
        gen.write_checked("FREQ:BOGUS 3")


def test_raw_errors_are_collected(gen):
    gen.write("BOGUS;FREQ 1e12")
    errs = gen.errors()
    assert [c for c, _ in errs] == [-113, -222]
    with pytest.raises(InstrumentError) as ei:
        gen.write("BOGUS")
        gen.write("NOPE")
        gen.check_errors()
    assert ei.value.code == -113 and len(ei.value.others) == 1
