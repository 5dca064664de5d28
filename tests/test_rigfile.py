"""The rig file: template, strict parsing, sensitivity units, the driver registry."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.drivers.registry import BUILTIN, DEFAULT_DRIVERS, DriverError, drivers, load_driver
from rigctl.rig_setup import DEFAULT_SENSORS
from rigctl.rigfile import TEMPLATE, RigFileError, parse_rig_file, parse_rig_text, sensitivity_in_si

RIGCTL = str(Path(sys.executable).parent / "rigctl")


def _edit(old, new, text=TEMPLATE):
    assert old in text, old
    return text.replace(old, new, 1)


def test_template_parses_and_is_the_built_in_calibration_table():
    rig = parse_rig_text(TEMPLATE, "t.toml")
    assert rig.arm_length_m == 0.1
    assert set(rig.instruments) == {"generator", "digitizer", "amplifier", "laser"}
    assert math.isinf(rig.instruments["generator"].load_ohm)
    assert rig.instruments["generator"].visa_library == "@py"
    assert set(rig.sensors) == {"force", "displacement", "acceleration", "drive", "current"}
    # the table that rig_setup used to hold, value for value
    want = {"force": (0.0225, "AC", True, 5.0, 0.0, 0.05),
            "displacement": (1000.0, "DC", False, 10.0, 0.2e-3, 20e-6),
            "acceleration": (1.0197e-3, "AC", True, 5.0, 0.0, 0.5),
            "drive": (1.0, "DC", False, 10.0, 0.0, 0.01),
            "current": (0.1, "DC", False, 10.0, 0.0, 0.05)}
    for label, (s, coup, iepe, rng, lat, noise) in want.items():
        c = rig.sensors[label]
        assert (c.sensitivity, c.coupling, c.iepe, c.range_v, c.latency_s, c.noise_limit) == \
            (s, coup, iepe, rng, lat, noise), label
        assert DEFAULT_SENSORS[label] == c
    assert [rig.sensors[n].channel for n in want] == [1, 2, 3, 4, 5]
    acc = rig.sensors["acceleration"]
    assert acc.model and acc.serial and acc.calibration_date == "2024-01-15"
    assert acc.iepe_current_ma == 4.0


def test_rig_template_command_writes_a_file_that_parses(tmp_path):
    out = tmp_path / "rig.toml"
    r = subprocess.run([RIGCTL, "rig-template", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert parse_rig_file(out).sensors == parse_rig_text(TEMPLATE).sensors
    r = subprocess.run([RIGCTL, "rig-template", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "exists" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([RIGCTL, "rig-template"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout == TEMPLATE


@pytest.mark.parametrize("old, new, message", [
    ("arm_length_m = 0.1 ", "arm_lenght_m = 0.1 ", "unknown key arm_lenght_m"),
    ("arm_length_m = 0.1 ", "arm_length_m = -0.1 ", "arm_length_m: expected a number > 0"),
    ("arm_length_m = 0.1 ", "arm_length_m = \"0.1\" ", "arm_length_m: expected a number"),
    ("channel = 1\n", "channel = \"1\"\n", "sensors.force.channel: expected an integer"),
    ("channel = 2\n", "channel = 1\n", "sensors.displacement.channel: expected an input no other"),
    ('sensitivity_unit = "mV/N"', 'sensitivity_unit = "mV/g"',
     "sensors.force.sensitivity_unit: expected volts per unit of force"),
    ('sensitivity_unit = "V/mm"', 'sensitivity_unit = "pC/mm"',
     "sensors.displacement.sensitivity_unit"),
    ("sensitivity = 22.5\n", "sensitivity = 0\n", "sensors.force.sensitivity: expected a non-zero"),
    ("calibration_date = 2024-01-15\niepe", "calibration_date = \"15.1.2024\"\niepe",
     "calibration_date: expected a date YYYY-MM-DD"),
    ("[sensors.current]", "[sensors.strain]", "unknown sensor [sensors.strain]"),
    ("noise_limit = 0.05\n", "noise_limit = 0.05\ngain = 2\n", "unknown key sensors.force.gain"),
    ("iepe_current_ma = 4.0\ncoupling = \"AC\"", "iepe_current_ma = 4.0\ncoupling = \"DC\"",
     "sensors.force.coupling: expected \"AC\" for an IEPE sensor"),
    ('load = "INF"', 'load = 75000', "generator.load: expected \"INF\" or a load in ohm"),
    ('load = "INF"', 'load = "high"', "generator.load"),
    ('driver = "keysight-33500b"', 'driver = "keysight-33600"', "generator.driver: expected a "
                                                                "generator driver"),
    ('driver = "rigctl-laser"', 'driver = "keysight-33500b"', "laser.driver: expected a laser"),
    ('driver = "rigctl-amplifier"      #', 'driver = "manual"      #',
     "amplifier.gain_v_per_v is missing"),
    ("[limits]\n", "[limits]\nstroke_mm = 3\n", "unknown key limits.stroke_mm"),
    ("force_n = 100.0 ", "force_n = 0 ", "limits.force_n: expected a number > 0"),
    ("[generator]\n", "[generatr]\n", "unknown key generatr; expected one of"),
    ('[digitizer]\ndriver = "rigctl-digitizer"\naddress', '[digitizer.x]\ndriver = 1\naddress',
     "unknown key digitizer.x"),
    ("arm_length_m = 0.1 ", "", "arm_length_m is missing"),
    ("visa_library = \"@py\"\nload", "visa_library = 1\nload", "generator.visa_library: "
                                                              "expected a string"),
])
def test_a_bad_rig_file_is_one_line_naming_file_and_key(old, new, message):
    with pytest.raises(RigFileError) as ei:
        parse_rig_text(_edit(old, new), "bench.toml")
    text = str(ei.value)
    assert text.startswith("bench.toml: ") and message in text and "\n" not in text, text


def test_bad_rig_file_on_the_command_line_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text(_edit('sensitivity_unit = "mV/N"', 'sensitivity_unit = "mV/g"'))
    for cmd in (["check", "--sim", "--fast"], ["run", "stepped-sine", "--sim", "--fast",
                                                "--out", str(tmp_path / "r.h5")], ["sim"]):
        r = subprocess.run([RIGCTL, *cmd, "--rig", str(bad)], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
        assert f"{bad}: sensors.force.sensitivity_unit" in r.stderr
    assert not (tmp_path / "r.h5").exists()
    r = subprocess.run([RIGCTL, "check", "--rig", str(tmp_path / "none.toml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot read the rig file" in r.stderr


@pytest.mark.parametrize("value, unit, si, want", [
    (10.0, "mV/g", "m/s^2", 10e-3 / 9.80665),
    (1.0197, "mV/(m/s^2)", "m/s^2", 1.0197e-3),
    (100.0, "mV/g", "m/s^2", 0.1 / 9.80665),
    (22.5, "mV/N", "N", 0.0225),
    (2.25, "V/kN", "N", 2.25e-3),
    (1.0, "V/mm", "m", 1000.0),
    (8.0, "mV/um", "m", 8000.0),
    (100.0, "mV/A", "A", 0.1),
])
def test_sensitivity_units_convert_to_volts_per_si_unit(value, unit, si, want):
    assert sensitivity_in_si(value, unit, si) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("unit, si", [("mV/N", "m/s^2"), ("mV", "N"), ("pC/N", "N"),
                                      ("mV/inch", "m")])
def test_a_unit_of_another_quantity_is_refused(unit, si):
    with pytest.raises(ValueError):
        sensitivity_in_si(1.0, unit, si)


def test_manual_amplifier_entry():
    text = _edit('driver = "rigctl-amplifier"      # or "manual": no remote control (then '
                 'gain_v_per_v,\naddress = "/dev/ttyUSB0"',
                 'driver = "manual"\ngain_v_per_v = 12.5\nmodel = "B&K 2719"\n#')
    rig = parse_rig_text(text)
    amp = rig.instruments["amplifier"]
    assert rig.manual_amplifier and amp.gain_v_per_v == 12.5 and amp.model == "B&K 2719"
    with pytest.raises(RigFileError, match="amplifier.address: expected none"):
        parse_rig_text(text.replace('gain_v_per_v = 12.5', 'gain_v_per_v = 12.5\n'
                                                           'address = "/dev/ttyS0"'))


def test_the_built_in_drivers_load_and_every_role_has_a_default():
    assert set(DEFAULT_DRIVERS.values()) <= set(BUILTIN)
    for name, (role, _, _) in BUILTIN.items():
        cls, info = load_driver(name, role)
        assert callable(cls.open) and info.role == role and info.origin == "built-in"
    with pytest.raises(DriverError, match="not a generator driver"):
        load_driver("rigctl-laser", "generator")
    with pytest.raises(DriverError, match="unknown driver 'nope'"):
        load_driver("nope")
    assert set(BUILTIN) <= set(drivers())


def _args(**kw):
    from argparse import Namespace
    base = dict(rig=None, sim=False, fast=False, sim_config=None, instrument=None,
                record_transcripts=None, yes=False, plan="stepped-sine", config=None)
    base.update(kw)
    return Namespace(**base)


def test_the_rig_file_sets_arm_length_limits_and_addresses(tmp_path):
    from rigctl.errors import UsageError
    from rigctl.plans import load_plan
    from rigctl.rig_setup import rig_from_args

    p = tmp_path / "rig.toml"
    p.write_text(_edit("arm_length_m = 0.1 ", "arm_length_m = 0.12 ",
                       _edit("force_n = 100.0 ", "force_n = 70.0 ")))
    plan = load_plan("stepped-sine", {"limits.force_n": 80.0}, simulated=True)
    args = _args(rig=str(p), instrument=["generator=TCPIP0::10.0.0.9::5025::SOCKET"])
    rig = rig_from_args(args, plan)
    assert plan.arm_length_m == 0.12
    assert plan.limits.force_n == 70.0                     # min(rig 70, plan 80)
    assert plan.limits.stroke_m == 0.010
    assert rig.resources["generator"] == "TCPIP0::10.0.0.9::5025::SOCKET"   # --instrument wins
    assert rig.resources["digitizer"] == "TCPIP0::192.168.0.11::5025::SOCKET"
    assert rig.sensors["force"].model == "PCB 208C03"
    # a plan level above the rig's force limit is refused before anything is driven
    strict = tmp_path / "strict.toml"
    strict.write_text(_edit("force_n = 100.0 ", "force_n = 20.0 "))
    with pytest.raises(UsageError, match="limits.force_n = 20"):
        rig_from_args(_args(rig=str(strict)), load_plan("stepped-sine", {}, simulated=True))
    # without an address for a required instrument: a usage error naming the key
    noaddr = tmp_path / "noaddr.toml"
    noaddr.write_text(_edit('address = "TCPIP0::192.168.0.11::5025::SOCKET"\n', ""))
    with pytest.raises(UsageError, match=r"noaddr.toml: digitizer.address is not set"):
        rig_from_args(_args(rig=str(noaddr)), load_plan("stepped-sine", {}, simulated=True))


def test_the_simulated_rig_follows_the_rig_file_and_its_own_config_wins(tmp_path):
    from rigctl.rig_setup import sim_data_from_args
    from rigctl.sim.rig import load_sim_config

    p = tmp_path / "rig.toml"
    p.write_text(_edit("arm_length_m = 0.1 ", "arm_length_m = 0.15 ",
                       _edit("sensitivity = 1.0197\nsensitivity_unit = \"mV/(m/s^2)\"",
                             "sensitivity = 50\nsensitivity_unit = \"mV/g\"")))
    cfg = load_sim_config(None, data=sim_data_from_args(_args(rig=str(p))))
    assert cfg.rig.arm_length_m == 0.15
    assert cfg.rig.sensors.acceleration.sensitivity == pytest.approx(0.05 / 9.80665)
    assert cfg.rig.sensors.displacement.latency_s == 0.2e-3
    own = tmp_path / "sim.toml"
    own.write_text("arm_length_m = 0.2\n[sensors.acceleration]\nsensitivity = -1e-3\n")
    cfg = load_sim_config(str(own), data=sim_data_from_args(_args(rig=str(p), config=str(own))))
    assert cfg.rig.arm_length_m == 0.2 and cfg.rig.sensors.acceleration.sensitivity == -1e-3
    assert cfg.rig.sensors.force.sensitivity == 0.0225        # still the rig file's
