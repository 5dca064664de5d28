"""A disk that fills during a run: exit 6, drive off, no crash, and the file
readable up to the last good flush.

Two ways to fill it: the writer's fault switch (``RIGCTL_FAULT_WRITE_LIMIT_BYTES``,
in process, watched through the simulated instruments themselves), and a real
small tmpfs mounted in a private mount namespace (``unshare -m``; skipped,
with the reason, where mounting is not allowed)."""

import hashlib
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from rigctl.commands.run import execute
from rigctl.plans import load_plan
from rigctl.rig_setup import Rig, sensors_from_sim_config
from rigctl.safety import EXIT_STREAM
from rigctl.sim.rig import SimOptions, SimulatedRig
from rigctl.stream import FAULT_ENV, RESERVE_ENV, RunWriter, StreamError

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
PLAN = {"frequencies_hz": [30.0], "levels": [8.0, 12.0], "dwell_s": 1.0, "settle_s": 0.2,
        "rest_s": 0.2}
CLI_PLAN = ["--frequencies", "30", "--levels", "8,12", "--dwell", "1", "--settle", "0.2",
            "--rest", "0.2"]


class Watcher(threading.Thread):
    """Polls the simulated generator's and amplifier's own state every 0.5 ms."""

    def __init__(self, sim):
        super().__init__(daemon=True)
        self.sim, self.stop, self.on = sim, threading.Event(), []

    def run(self):
        while not self.stop.is_set():
            self.on.append(bool(self.sim.generator.output))
            time.sleep(0.0005)


def _consistent_rows(path, *, plain):
    """Rows proved by a continuous counter; every channel holds them, finite."""
    with (h5py.File(path, "r") if plain else h5py.File(path, "r", swmr=True)) as f:
        g = f["runs/run001"]
        c = g["sample_counter"][()]
        m = c.size
        np.testing.assert_array_equal(c, np.arange(m, dtype=np.uint64))
        for name, d in g["channels"].items():
            assert d.shape[0] >= m, name
            assert np.all(np.isfinite(d[:m])), name
        if m > 8192:
            assert np.ptp(g["channels/force"][:m]) > 5     # real drive data were kept
        return m, dict(g.attrs), [e["kind"].decode() for e in g["events"][()]]


def test_fault_switch_mid_run_exit_6_drive_off_file_kept(tmp_path, monkeypatch):
    # About 2.6 s of the 5-channel run (28 bytes a row) get in before the "disk" fills.
    monkeypatch.setenv(FAULT_ENV, str(28 * 26624))
    sim = SimulatedRig(fast=True, options=SimOptions())
    sim.start()
    rig = Rig(sim.resources(), sensors=sensors_from_sim_config(sim.config), sim=sim)
    plan = load_plan("stepped-sine", dict(PLAN), simulated=True)
    out = tmp_path / "RUN.h5"
    w = Watcher(sim)
    w.start()
    lines = []
    try:
        status, eng = execute(rig, plan, out, printer=lines.append)
        time.sleep(0.01)
    finally:
        w.stop.set()
        w.join()
        amp_enabled = bool(sim.amplifier.enabled)
        rig.close()
    assert status == EXIT_STREAM == 6
    trip = eng.shutdown.trip
    assert trip.kind == "stream" and "no space left on device" in trip.message
    assert "\n" not in trip.message and len(trip.message) < 300
    assert any(w.on) and not w.on[-1], "the generator should have driven, then be off"
    assert amp_enabled is False
    m, attrs, kinds = _consistent_rows(out, plain=True)
    assert "complete" not in attrs or not attrs["complete"]
    kept = int(re.search(r"keeps the (\d+) samples", trip.message).group(1))
    assert m == kept and 16384 <= m <= 26624
    assert not (tmp_path / "RUN.h5.lock").exists()


def test_writer_stops_at_the_first_write_error(tmp_path):
    from identify.runfile import ChannelSpec
    from rigctl.blocks import Block

    errors = []
    w = RunWriter(tmp_path / "w.h5", [ChannelSpec("x", "force", "N")], sample_rate_hz=1000.0,
                  chunk_rows=256, fail_after_bytes=12 * 1024, on_error=errors.append)
    w.start()
    with pytest.raises(StreamError, match="no space left on device"):
        for k in range(100):
            w.put(Block(256 * k, {"x": np.full(256, k, dtype=np.float32)}, {}, time.time()))
            time.sleep(0.002)
    s = w.close(complete=True, raise_on_error=False)
    assert s.status == "error" and len(errors) == 1
    assert "keeps the 1024 samples (1.02 s)" in errors[0]
    with h5py.File(tmp_path / "w.h5", "r") as f:
        g = f["runs/run001"]
        assert g["sample_counter"].shape == (1024,) and "complete" not in g.attrs
        np.testing.assert_array_equal(g["channels/x"][()], np.repeat(np.arange(4), 256))


def test_a_failed_writer_met_first_by_the_plan_is_still_exit_6(tmp_path):
    # The writer's callback trips from a thread of its own, so the plan's next
    # segment mark (the rest after a segment, begin_segment) can meet the
    # failed writer first (seen once in CI: exit 1, "internal: StreamError").
    # Here the plan meets it first, always: the first segment drives, then
    # its rest raises what a failed writer raises, the drive still on.
    msg = f"writing {tmp_path / 'RUN.h5'} failed: no space left on device; the file keeps ..."

    def rest_meets_failed_writer(seg, n_segs):
        raise StreamError(msg)

    sim = SimulatedRig(fast=True, options=SimOptions())
    sim.start()
    rig = Rig(sim.resources(), sensors=sensors_from_sim_config(sim.config), sim=sim)
    w = Watcher(sim)
    w.start()
    try:
        status, eng = execute(rig, load_plan("stepped-sine", dict(PLAN), simulated=True),
                              tmp_path / "RUN.h5", printer=lambda s: None,
                              engine_hook=lambda e: setattr(e, "_rest", rest_meets_failed_writer))
    finally:
        w.stop.set()
        w.join()
        amp_enabled = bool(sim.amplifier.enabled)
        rig.close()
    assert status == EXIT_STREAM
    assert eng.shutdown.trip.kind == "stream" and eng.shutdown.trip.message == msg
    assert any(w.on) and not w.on[-1], "the generator should have driven, then be off"
    assert amp_enabled is False


# ---------------------------------------------------------------- a real small file system

# A private mount namespace; without root, inside a user namespace of our own.
UNSHARE = ["unshare", "-m"] if hasattr(os, "geteuid") and os.geteuid() == 0 else ["unshare", "-r", "-m"]


def _can_mount():
    if shutil.which("unshare") is None or not sys.platform.startswith("linux"):
        return "no unshare(1)"
    r = subprocess.run([*UNSHARE, "sh", "-c",
                        "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && umount $d"],
                       capture_output=True, text=True)
    return None if r.returncode == 0 else f"cannot mount a tmpfs here: {r.stderr.strip()[:100]}"


NO_MOUNT = _can_mount()
needs_tmpfs = pytest.mark.skipif(NO_MOUNT is not None, reason=str(NO_MOUNT))


def _in_tmpfs(tmp_path, size, command, *, env=None, prepare="", keep=("RUN.h5",)):
    """Run ``command`` (a list) with a tmpfs of ``size`` mounted at MNT (a private
    mount namespace); afterwards the files named in ``keep`` are copied out.
    Returns (CompletedProcess, {name: copied path or None}, listing of MNT)."""
    mnt = tmp_path / "mnt"
    saved = tmp_path / "saved"
    mnt.mkdir()
    saved.mkdir()
    script = (f'mount -t tmpfs -o size={size} tmpfs "$MNT" || exit 99\n{prepare}\n'
              '"$@"; rc=$?\nls -a "$MNT" > "$SAVED/listing"\n'
              'for f in ' + " ".join(keep) + '; do [ -e "$MNT/$f" ] && cp "$MNT/$f" "$SAVED/$f"; done\n'
              'exit $rc\n')
    e = dict(os.environ, PYTHONUNBUFFERED="1", MNT=str(mnt), SAVED=str(saved), **(env or {}))
    r = subprocess.run([*UNSHARE, "sh", "-c", script, "sh", *command], capture_output=True,
                       text=True, env=e, timeout=120)
    assert r.returncode != 99, r.stderr
    listing = sorted(set((saved / "listing").read_text().split()) - {".", ".."})
    return r, {k: (saved / k if (saved / k).exists() else None) for k in keep}, listing


def _run_cmd(mnt_file="RUN.h5", *extra):
    return [RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--out", f"$MNT/{mnt_file}", *CLI_PLAN,
            *extra]


def _sh(cmd):
    # "$MNT" is expanded by the shell inside the namespace
    return ["sh", "-c", " ".join(f'"{c}"' if "$MNT" in c else c for c in cmd)]


def _one_line(stderr):
    lines = [l for l in stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("rigctl: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


@needs_tmpfs
def test_real_disk_full_mid_run_without_reserve_exit_6_no_crash(tmp_path):
    # No reserve: HDF5 itself meets ENOSPC (this crashed the interpreter before).
    r, files, listing = _in_tmpfs(tmp_path, "600k", _sh(_run_cmd()), env={RESERVE_ENV: "0"})
    assert r.returncode == 6, (r.returncode, r.stderr[-2000:])
    line = _one_line(r.stderr)
    assert "no space left on device" in line
    assert "generator output off" in r.stdout and "amplifier disabled" in r.stdout
    assert listing == ["RUN.h5"]                       # no lock or temporary file left
    m, attrs, kinds = _consistent_rows(files["RUN.h5"], plain=False)
    kept = int(re.search(r"keeps the (\d+) samples", line).group(1))
    assert m == kept > 8192
    assert "complete" not in attrs


@needs_tmpfs
def test_real_disk_filling_stops_in_the_reserve_and_closes_cleanly(tmp_path):
    r, files, listing = _in_tmpfs(tmp_path, "1600k", _sh(_run_cmd()))
    assert r.returncode == 6, r.stderr[-2000:]
    line = _one_line(r.stderr)
    assert "disk full" in line and "recording stopped after" in line
    m, attrs, kinds = _consistent_rows(files["RUN.h5"], plain=True)   # a normal, closed file
    assert attrs["complete"] == False and attrs["n_samples"] == m > 8192  # noqa: E712
    assert "disk_full" in kinds and "output_off" in kinds and kinds[-1] == "end"
    assert listing == ["RUN.h5"]


@needs_tmpfs
@pytest.mark.parametrize("size,env", [("900k", {}), ("4k", {RESERVE_ENV: "0"})])
def test_full_disk_at_creation_leaves_nothing_exit_2(tmp_path, size, env):
    r, files, listing = _in_tmpfs(tmp_path, size, _sh(_run_cmd()), env=env)
    assert r.returncode == 2, r.stderr[-2000:]
    line = _one_line(r.stderr)
    assert "disk full" in line or "no space left on device" in line
    assert listing == [] and files["RUN.h5"] is None


@needs_tmpfs
def test_overwrite_on_a_full_disk_keeps_the_old_file(tmp_path):
    # The old run takes most of the space; the new one cannot start: the old stays as it was.
    prepare = 'head -c 307200 /dev/urandom > "$MNT/RUN.h5"; sha1sum "$MNT/RUN.h5" > "$SAVED/before"'
    r, files, listing = _in_tmpfs(tmp_path, "320k", _sh(_run_cmd("RUN.h5", "--overwrite")),
                                  env={RESERVE_ENV: "0"}, prepare=prepare)
    assert r.returncode == 2, r.stderr[-2000:]
    _one_line(r.stderr)
    before = (tmp_path / "saved" / "before").read_text().split()[0]
    assert hashlib.sha1(files["RUN.h5"].read_bytes()).hexdigest() == before
    assert listing == ["RUN.h5"]


@needs_tmpfs
@pytest.mark.parametrize("env,text", [({}, "not enough free space to recover it"),
                                      ({RESERVE_ENV: "0"}, "no space left on device")])
def test_recover_on_a_full_disk_exit_2_original_unchanged(tmp_path, env, text):
    # A crash-left run fills most of a small disk; its copy cannot be written.
    src = tmp_path / "crashed.h5"
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "test_stream_kill.py"),
                             str(src), "--seconds", "60", "--rate", "10240"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for line in proc.stdout:
            if line.startswith("put ") and int(line.split()[1]) >= 40960:
                break
        time.sleep(0.6)            # past a flush
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    size = src.stat().st_size
    digest = hashlib.sha1(src.read_bytes()).hexdigest()
    prepare = f'cp "{src}" "$MNT/RUN.h5"'
    r, files, listing = _in_tmpfs(tmp_path, f"{(size // 4096 + 4) * 4}k",
                                  ["sh", "-c", f'"{RIGCTL}" recover "$MNT/RUN.h5"'],
                                  prepare=prepare, env=env)
    assert r.returncode == 2, (r.returncode, r.stderr)
    line = _one_line(r.stderr)
    assert text in line and "the original is unchanged" in line
    assert hashlib.sha1(files["RUN.h5"].read_bytes()).hexdigest() == digest
    assert listing == ["RUN.h5"]
