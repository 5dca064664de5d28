"""rigctl check --record-transcripts: a session recorded at the (simulated) rig
replays through the drivers with no instrument at all (issue 14)."""

import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.commands import check as cmd_check
from rigctl.drivers import TranscriptMismatch
from rigctl.drivers.transcript import load_transcript
from rigctl.plans import load_plan
from rigctl.rig_setup import Rig
from rigctl.rigfile import TEMPLATE, parse_rig_file
from rigctl.safety import Shutdown

RIGCTL = str(Path(sys.executable).parent / "rigctl")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("transcripts")
    rig = d / "rig.toml"
    rig.write_text(TEMPLATE)
    out = d / "sessions"
    r = subprocess.run([RIGCTL, "check", "--sim", "--fast", "--rig", str(rig),
                        "--record-transcripts", str(out)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    return rig, out


def _replay_check(rig_path, sessions, drive_vpp=0.3):
    rig = Rig.replaying(sessions, rig=parse_rig_file(rig_path))
    rep = cmd_check._Report(out=lambda line: None)
    try:
        cmd_check._check(rig, load_plan("stepped-sine", {}, simulated=True), 30.0, drive_vpp,
                         rep)
        Shutdown(rig).make_safe()      # what rigctl check does at its end
    finally:
        rig.close()
    return rig, rep


def test_every_instrument_session_is_recorded_as_json_lines(recorded):
    _, sessions = recorded
    for role in ("generator", "digitizer", "amplifier", "laser"):
        header, records = load_transcript(sessions / f"{role}.jsonl")
        assert header["role"] == role and header["driver"]
        assert records[0]["dir"] == "write"          # the identity query: from connect on
        assert records[-1] == {**records[-1], "dir": "event", "event": "close"}
    _, gen = load_transcript(sessions / "generator.jsonl")
    writes = "".join(r.get("latin1", "") for r in gen if r["dir"] == "write")
    assert "OUTP:LOAD INF" in writes and "VOLT:UNIT VPP" in writes


def test_the_recorded_check_replays_through_the_drivers_without_instruments(recorded):
    rig_path, sessions = recorded
    rig, rep = _replay_check(rig_path, sessions)
    assert rep.failures == []
    assert set(rig.adapters) == {"generator", "digitizer", "amplifier", "laser"}
    for adapter in rig.adapters.values():
        adapter.assert_complete()          # every exchange was replayed, none left over


def test_a_check_that_differs_from_the_recording_fails(recorded):
    rig_path, sessions = recorded
    with pytest.raises(TranscriptMismatch):
        rig, rep = _replay_check(rig_path, sessions, drive_vpp=0.2)
        # _check catches nothing: a deviation surfaces at the first different command
