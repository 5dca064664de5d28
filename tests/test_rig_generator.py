"""Generator correctness: output load, Vpp unit, amplitude range held (issue 14).

Against the simulated 33500B over a real socket: a 50 ohm source into the
amplifier's high-impedance input, as on the bench.
"""

import io
import math
import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.drivers import FunctionGenerator
from rigctl.drivers.transcript import RecordingAdapter
from rigctl.rigfile import TEMPLATE
from rigctl.sim.config import RigConfig
from rigctl.sim.rig import SimulatedRig

RIGCTL = str(Path(sys.executable).parent / "rigctl")


def _delivered_vpp(sim):
    return sim.generator.drive_settings()["amplitude_vpp"]


@pytest.mark.parametrize("load, input_ohm, factor", [
    ("INF", math.inf, 1.0),     # told the truth: the programmed Vpp arrives
    (50, math.inf, 2.0),        # told 50 ohm, drives high impedance: twice
    (50, 50.0, 1.0),            # a terminated input
    ("INF", 50.0, 0.5),
])
def test_the_simulated_33500b_delivers_what_a_50_ohm_source_gives(load, input_ohm, factor):
    cfg = RigConfig.from_dict({"amplifier": {"input_impedance_ohm": input_ohm}})
    with SimulatedRig(cfg, fast=True) as sim:
        gen = FunctionGenerator.open(sim.resources()["generator"], load=load)
        try:
            gen.reset()
            gen.configure_sine(30.0, 0.4)
            assert gen.amplitude == pytest.approx(0.4)
            assert _delivered_vpp(sim) == pytest.approx(0.4 * factor, rel=1e-9)
            assert gen.errors() == []
        finally:
            gen.close()


def test_load_unit_and_autorange_are_answered_like_a_33500b():
    with SimulatedRig(fast=True) as sim:
        raw = FunctionGenerator.open(sim.resources()["generator"], load=None)
        try:
            raw.write("*RST")
            raw.wait_complete()
            assert raw.query("OUTP:LOAD?") == "+5.00000000000000E+01"     # *RST: 50 ohm
            assert raw.query("VOLT:UNIT?") == "VPP"
            assert raw.query("VOLT:RANG:AUTO?") == "1"
            assert raw.query("VOLT? MAX") == "+1.00000000000000E+01"      # 10 Vpp into 50
            raw.write_checked("VOLT 2")
            raw.write_checked("OUTP:LOAD INF")
            assert raw.query("OUTP:LOAD?") == "+9.90000000000000E+37"
            # the output voltage stays, its name doubles; the limit follows the load
            assert float(raw.query("VOLT?")) == pytest.approx(4.0)
            assert raw.query("VOLT? MAX") == "+2.00000000000000E+01"
            assert raw.load == math.inf
            raw.write_checked("VOLT:RANG:AUTO OFF")
            assert raw.range_auto is False
            raw.write_checked("VOLT:RANG:AUTO ONCE")             # autorange once, then held
            assert raw.range_auto is False
            raw.write_checked("OUTP:LOAD 50")
            assert raw.load == 50.0 and float(raw.query("VOLT?")) == pytest.approx(2.0)
            for bad, code in (("OUTP:LOAD 0.5", -222), ("OUTP:LOAD 20000", -222),
                              ("VOLT:UNIT DBM", -221), ("VOLT:RANG:AUTO MAYBE", -224)):
                raw.write(bad)
                assert [c for c, _ in raw.errors()] == [code], bad
        finally:
            raw.close()


def test_the_driver_sets_load_and_unit_after_reset_and_holds_the_range():
    with SimulatedRig(fast=True) as sim:
        gen = FunctionGenerator.open(sim.resources()["generator"], load=50)
        log = io.StringIO()
        gen.adapter = RecordingAdapter(gen.adapter, log)
        try:
            gen.reset()
            gen.configure_sine(30.0, 0.01)       # the engine's start: the smallest amplitude
            assert sim.generator.range_auto is False
            gen.amplitude = 0.2                  # ramp up: a new maximum autoranges once
            gen.amplitude = 0.1                  # down: the range stays
            gen.amplitude = 0.15
            gen.configure_noise(500.0, 0.3)      # a new waveform picks its range again
            assert sim.generator.range_auto is False and gen.errors() == []
        finally:
            gen.close()
        writes = [line for line in log.getvalue().splitlines() if '"write"' in line]
        sent = [w.split('"latin1": "')[1].split(";:SYST:ERR?")[0] for w in writes
                if "SYST:ERR?" in w and not w.split('"latin1": "')[1].startswith("SYST")]
        assert sent[:3] == ["OUTP:LOAD 50.0", "VOLT:UNIT VPP", "VOLT:RANG:AUTO ON"]
        volts = [s for s in sent[3:] if s.startswith(("VOLT ", "VOLT:RANG"))]
        assert volts == [
            "VOLT 0.01;:VOLT:RANG:AUTO OFF",
            "VOLT:RANG:AUTO ON;:VOLT 0.2;:VOLT:RANG:AUTO OFF",
            "VOLT 0.1",
            "VOLT 0.15",
            "VOLT:RANG:AUTO ON",
            "VOLT 0.3;:VOLT:RANG:AUTO OFF",
        ]


def _rig_file(tmp_path, load):
    p = tmp_path / f"rig-{load}.toml"
    p.write_text(TEMPLATE.replace('load = "INF"', f"load = {load}"))
    return p


def test_the_loop_check_passes_with_inf_and_names_the_load_with_50_ohm(tmp_path):
    """The issue's check: a 33500B into high impedance, the loop check's drive monitor."""
    ok = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig",
                         str(_rig_file(tmp_path, '"INF"'))],
                        capture_output=True, text=True, timeout=180)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "ok    loop drive monitor: 0.15 V peak for 0.15 V commanded" in ok.stdout
    rig50 = _rig_file(tmp_path, 50)
    bad = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(rig50)],
                         capture_output=True, text=True, timeout=180)
    assert bad.returncode == 4, bad.stdout + bad.stderr
    line = next(s for s in bad.stdout.splitlines() if s.startswith("FAIL  loop drive monitor"))
    assert "0.3 V peak for 0.15 V commanded" in line
    assert "told its load is 50 ohm but drives a high-impedance input" in line
    assert f'set generator.load = "INF" in {rig50}' in line
    assert "check FAILED (1 problem(s))" in bad.stdout
