"""Drivers by name: a driver defined only in a test module, registered through the
``rigctl.drivers`` entry point group, is used by Rig.connect and by rigctl check."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.drivers.registry import DriverError, drivers, load_driver
from rigctl.rig_setup import Rig
from rigctl.rigfile import TEMPLATE, RigFileError, parse_rig_text
from rigctl.sim.rig import SimulatedRig

HERE = Path(__file__).resolve().parent
RIGCTL = str(Path(sys.executable).parent / "rigctl")

ENTRY_POINTS = """[rigctl.drivers]
stub-generator = rigfile_stub_driver:StubGenerator
laser-only = rigfile_stub_driver:LaserOnly
broken = rigfile_stub_driver:DoesNotExist
manual = rigfile_stub_driver:StubGenerator
"""


@pytest.fixture
def dist(tmp_path, monkeypatch):
    """A distribution on sys.path that declares the stub drivers (what pip
    install of a user's package with [project.entry-points."rigctl.drivers"] leaves)."""
    info = tmp_path / "site" / "stubdrivers-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: stubdrivers\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.syspath_prepend(str(info.parent))
    return info.parent


def _rig(driver):
    return parse_rig_text(TEMPLATE.replace('driver = "keysight-33500b"', f'driver = "{driver}"'))


def test_an_entry_point_driver_is_listed_and_a_built_in_name_is_not_replaced(dist):
    d = drivers()
    assert d["stub-generator"].target == "rigfile_stub_driver:StubGenerator"
    assert d["stub-generator"].origin == "stubdrivers"
    assert d["manual"].origin == "built-in"
    with pytest.raises(DriverError, match="cannot be loaded"):
        load_driver("broken", "generator")
    with pytest.raises(DriverError, match="is a laser driver, not a generator driver"):
        load_driver("laser-only", "generator")


def test_rig_connect_uses_the_entry_point_driver(dist):
    import rigfile_stub_driver as stub
    rig_file = _rig("stub-generator")
    with SimulatedRig(fast=True) as sim:
        rig = Rig(sim.resources(), rig=rig_file)
        try:
            assert rig.connect() == []
            assert isinstance(rig.generator, stub.StubGenerator) and stub.StubGenerator.opened
            assert rig.identities["generator"]["model"] == "STUB-GEN"
            assert rig.identities["generator"]["driver"] == "stub-generator"
        finally:
            rig.close()
        rig = Rig(sim.resources(), rig=_rig("laser-only"))
        try:
            problems = rig.connect()
        finally:
            rig.close()
        assert any("generator: cannot connect" in p and "is a laser driver" in p
                   for p in problems), problems


def test_rigctl_check_uses_the_entry_point_driver(dist, tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text(TEMPLATE.replace('driver = "keysight-33500b"', 'driver = "stub-generator"'))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(dist), str(HERE)]))
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(rig)],
                       capture_output=True, text=True, timeout=180, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ok    generator identity: stubco STUB-GEN" in r.stdout
    # without the package the name is unknown: a usage error naming the key
    env.pop("PYTHONPATH")
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(rig)],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and f"{rig}: generator.driver: expected a generator driver" \
        in r.stderr, r.stderr


def test_an_unknown_driver_name_is_a_rig_file_error():
    with pytest.raises(RigFileError, match="generator.driver: expected a generator driver: "
                                           "keysight-33500b"):
        _rig("stub-generator")


def test_the_visa_library_is_chosen_per_instrument():
    text = TEMPLATE.replace('visa_library = "@py"\nload', 'visa_library = "/nonexistent/libvisa.so"\nload')
    text = text.replace('driver = "rigctl-laser"', 'driver = "rigctl-laser"\nvisa_library = "@ivi"')
    with SimulatedRig(fast=True) as sim:
        rig = Rig(sim.resources(), rig=parse_rig_text(text))
        try:
            problems = rig.connect()
        finally:
            rig.close()
    # the generator asked for its own library (which is not there); the digitizer
    # kept pyvisa-py and connected; a serial driver cannot use a VISA library
    assert any(p.startswith("generator: cannot connect") and "/nonexistent/libvisa.so" in p
               for p in problems), problems
    assert any(p.startswith("laser: cannot connect") and "is not a VISA driver" in p
               for p in problems), problems
    assert rig.identities["digitizer"]["model"] == "SIM-DAQ5"
