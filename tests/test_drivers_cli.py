"""``rigctl sim``: serves the simulated instruments, prints resources, exits on Ctrl-C."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from rigctl.cli import build_parser, main
from rigctl.drivers import AsciiPowerAmplifier, FunctionGenerator


def _start(*args):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "rigctl.cli", "sim", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _read_resources(proc, n=4, timeout=60):
    """First n ``name: resource`` lines (a reader thread: no select on a buffered pipe)."""
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in iter(proc.stdout.readline, "")],
                     daemon=True).start()
    out = {}
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            if proc.poll() is not None:
                break
            continue
        name, _, res = line.strip().partition(": ")
        out[name] = res
    return out


def test_sim_serves_until_ctrl_c(tmp_path):
    cfg = tmp_path / "sim.toml"
    cfg.write_text('[amplifier]\ngain_v_per_v = 4.0\n[faults.laser]\nalarm = true\n')
    proc = _start("--config", str(cfg), "--fast")
    try:
        res = _read_resources(proc)
        assert set(res) == {"generator", "digitizer", "amplifier", "laser"}, (
            res, proc.poll(), proc.poll() is not None and proc.stderr.read())
        assert res["generator"].startswith("TCPIP0::127.0.0.1::") and res["laser"].startswith("/dev/pts/")
        with FunctionGenerator.open(res["generator"], timeout_s=2) as gen:
            assert gen.identify().model == "SIM-33500B"
        with AsciiPowerAmplifier.open(res["amplifier"], timeout_s=2) as amp:
            assert amp.gain == 4.0                    # the config file reached the physics
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in proc.stderr.read()


@pytest.mark.parametrize("text,needle", [
    ("[faults.generator]\nbogus = 1\n", "faults.generator.bogus"),
    ("sample_ratez = 1\n", "sample_ratez"),
    ("[sim]\nport = 1\n", "sim.port"),
    ("[faults.generator]\nno_reply_on = [\"NOPE?\"]\n", "NOPE?"),
])
def test_bad_config_is_one_line_and_exit_2(tmp_path, capsys, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["sim", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rigctl: ") and needle in err


def test_missing_config_file(tmp_path, capsys):
    assert main(["sim", "--config", str(tmp_path / "none.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_subcommands_are_registered():
    p = build_parser()
    args = p.parse_args(["sim", "--fast"])
    assert args.command == "sim" and args.fast and args.config is None
    with pytest.raises(SystemExit):
        p.parse_args([])
