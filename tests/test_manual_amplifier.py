"""amplifier = "manual": the operator sets and confirms the gain; every shutdown is
the generator's output off; the check and the run file say so (issue 14)."""

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import pytest

from rigctl.drivers import ManualAmplifier, RigError
from rigctl.rig_setup import Rig
from rigctl.rigfile import TEMPLATE, parse_rig_text
from rigctl.safety import Shutdown
from rigctl.sim.rig import SimulatedRig

RIGCTL = str(Path(sys.executable).parent / "rigctl")
MANUAL = TEMPLATE.replace(
    'driver = "rigctl-amplifier"      # or "manual": no remote control (then gain_v_per_v,\n'
    'address = "/dev/ttyUSB0"         #',
    'driver = "manual"\ngain_v_per_v = 10.0\nmodel = "B&K 2719"\nserial = "A-123"\n#')


@pytest.fixture
def manual_rig(tmp_path):
    assert 'driver = "manual"' in MANUAL
    p = tmp_path / "manual.toml"
    p.write_text(MANUAL)
    return p


def test_check_asks_for_the_gain_and_says_shutdown_is_the_generators(manual_rig):
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(manual_rig)],
                       input="yes\n", capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "set its gain to 10 V/V" in r.stdout
    line = next(s for s in r.stdout.splitlines() if "amplifier identity" in s)
    assert "manual B&K 2719 s/n A-123" in line and "confirmed by the operator" in line
    assert "every shutdown is the generator's output off" in line
    assert "check passed" in r.stdout          # the simulated amplifier was switched on by hand
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(manual_rig)],
                       input="no\n", capture_output=True, text=True, timeout=180)
    assert r.returncode == 4, r.stdout + r.stderr
    assert "the operator did not confirm the manual amplifier's gain" in r.stdout


def test_a_run_with_yes_records_that_the_gain_was_not_confirmed(manual_rig, tmp_path):
    out = tmp_path / "run.h5"
    r = subprocess.run([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--rig", str(manual_rig),
                        "--yes", "--out", str(out), "--frequencies", "30", "--levels", "5",
                        "--dwell", "0.2", "--settle", "0.1", "--rest", "0.1"],
                       capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stdout + r.stderr
    with h5py.File(out, "r") as f:
        g = f["runs"][list(f["runs"])[0]]
        amp = json.loads(g.attrs["instruments"])["amplifier"]
        events = [(e["kind"].decode(), e["message"].decode()) for e in g["events"][:]]
    assert amp["control"] == "manual (no remote control)"
    assert amp["gain_confirmation"] == "not asked (--yes)"
    assert amp["shutdown"].startswith("generator output off only")
    assert amp["gain_v_per_v"] == 10.0
    assert any(k == "output_off" and "within" in m for k, m in events), events
    # the shutdown names what happened: the generator off, no amplifier disabled
    steps = [m for k, m in events if k == "shutdown_step"]
    assert any(m.startswith("generator output off") for m in steps), steps
    assert any(m.startswith(ManualAmplifier.DISABLE_STEP) for m in steps), steps
    assert not any("amplifier disabled" in m for m in steps), steps


def test_disable_returns_when_the_generator_output_is_off():
    with SimulatedRig(fast=True) as sim:
        rig = Rig(sim.resources(), rig=parse_rig_text(MANUAL), assume_yes=True)
        try:
            assert rig.connect() == []
            amp, gen = rig.amplifier, rig.generator
            assert isinstance(amp, ManualAmplifier) and amp.generator is gen
            gen.reset()
            gen.configure_sine(30.0, 0.1)
            gen.output_on()
            done = []
            th = threading.Thread(target=lambda: (amp.disable(), done.append(time.monotonic())))
            th.start()
            time.sleep(0.2)
            assert not done and sim.generator.output       # waits: the drive is still on
            t_off = time.monotonic()
            gen.output_off()
            th.join(2)
            assert done and done[0] >= t_off and not sim.generator.output
            # a shutdown: both steps done, the drive off, nothing failed
            gen.output_on()
            sh = Shutdown(rig)
            sh.make_safe()
            assert not sim.generator.output and sh.failed_steps() == []
            # nobody else switches the generator off: disable() does it itself
            gen.output_on()
            amp.OFF_WAIT_S = 0.1
            amp.disable()
            assert not sim.generator.output
        finally:
            rig.close()
    with pytest.raises(RigError, match="no remote control"):
        ManualAmplifier(10.0).disable()


def test_rigctl_sim_with_a_manual_amplifier_serves_its_stage_switched_on(manual_rig):
    """`rigctl sim --rig` with a manual amplifier: the operator's part is done
    (stage on, the sheet's gain), as run/check --sim do, so a rigctl on another
    terminal drives the shaker."""
    import signal

    from rigctl.drivers import AsciiPowerAmplifier

    p = subprocess.Popen([RIGCTL, "sim", "--fast", "--rig", str(manual_rig)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        res = {}
        while len(res) < 4:
            line = p.stdout.readline()
            assert line, p.stderr.read()
            name, _, value = line.strip().partition(": ")
            res[name] = value
        amp = AsciiPowerAmplifier.open(res["amplifier"])
        try:
            st = amp.status()
            assert st.enabled and st.ok
            assert amp.gain == pytest.approx(10.0)
        finally:
            amp.close()
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(20)
    assert p.returncode == 0
