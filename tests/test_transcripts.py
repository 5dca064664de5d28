"""Recorded transcripts: replay every driver's session; any deviation fails."""

import importlib.util
import json
from pathlib import Path

import pytest

from rigctl.drivers import LaserHead, TranscriptMismatch
from rigctl.drivers.errors import ConnectionLost, InstrumentTimeout
from rigctl.drivers.transcript import ReplayAdapter, decode_bytes, encode_bytes, load_transcript

from sim_stub import make_rig

ROOT = Path(__file__).resolve().parents[1]
TRANSCRIPTS = ROOT / "fixtures" / "transcripts"


def _load_make_transcripts():
    spec = importlib.util.spec_from_file_location("make_transcripts",
                                                  ROOT / "fixtures" / "make_transcripts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


mt = _load_make_transcripts()
NAMES = list(mt.SESSIONS)


def replay(name):
    cls, session = mt.SESSIONS[name]
    adapter = ReplayAdapter(TRANSCRIPTS / f"{name}.jsonl")
    drv = cls(adapter)
    return adapter, drv, session


@pytest.mark.parametrize("name", NAMES)
def test_fixture_files_are_small_valid_transcripts(name):
    path = TRANSCRIPTS / f"{name}.jsonl"
    assert path.stat().st_size < 16_000
    header, records = load_transcript(path)
    assert header["format"] == "rigctl-transcript" and header["version"] == 1
    assert header["session"] == name
    assert records[0] == {**records[0], "dir": "event", "event": "open"}
    ts = [r["t"] for r in records]
    assert ts == sorted(ts)
    assert {r["dir"] for r in records} <= {"write", "read", "event"}


@pytest.mark.parametrize("name", NAMES)
def test_replay_each_driver_session(name):
    adapter, drv, session = replay(name)
    result = session(drv, None)
    drv.close()
    adapter.assert_complete()
    if name == "generator":
        assert result["sine"] == ("SIN", 20.0, 1.0, 0.0)
        assert result["sweep"] == (True, "LOG", 5.0, 50.0, 10.0)
        assert result["conflict"] == -221 and result["timeout"] is True
        assert result["errors"] == []
    elif name == "digitizer":
        assert result["conflict"] == -221 and result["deadlock"] == -214
        assert result["blocks"] == [(0, 32, (1, 2, 3), None), (32, 32, (1, 2, 3), 0),
                                    (64, 32, (1, 2, 3), 0)]
        assert result["ch1"][:2] == ("AC", True)
    elif name == "amplifier":
        assert result["refused"] == 4 and result["fault"] == "interlock_open"
        assert result["status_on"].enabled and not result["status_off"].enabled
    else:
        assert result["period"] == 200 and result["status"] == "OK"


class DeviantGenerator:
    """The generator session, but with one different value."""

    @staticmethod
    def run(drv):
        drv.identify()
        drv.reset()
        drv.configure_sine(21.0, 1.0, 0.0)       # recorded: 20 Hz


def test_a_different_write_fails():
    adapter, drv, _ = replay("generator")
    with pytest.raises(TranscriptMismatch) as ei:
        DeviantGenerator.run(drv)
    assert "FREQ 21" in str(ei.value) and "FREQ 20" in str(ei.value)


def test_reading_where_a_write_was_recorded_fails():
    adapter = ReplayAdapter(TRANSCRIPTS / "laser.jsonl")
    adapter.open()
    with pytest.raises(TranscriptMismatch, match="expected write"):
        adapter.read_line()


def test_stopping_early_or_going_on_fails():
    adapter, drv, _ = replay("amplifier")
    drv.identify()
    with pytest.raises(TranscriptMismatch):
        adapter.assert_complete()
    adapter2, drv2, session = replay("amplifier")
    session(drv2, None)
    with pytest.raises(TranscriptMismatch, match=r"got write b.\*IDN"):
        drv2.identify()


def test_missing_command_is_detected():
    adapter, drv, _ = replay("laser")
    drv.identify()
    with pytest.raises(TranscriptMismatch):
        drv.measure()                    # the session set the sampling period first


def test_recorded_timeout_and_connection_loss_replay_as_exceptions():
    recs = [{"dir": "event", "event": "open"},
            {"dir": "write", "latin1": "*IDN?\n"},
            {"dir": "read", "op": "line", "latin1": "", "error": "timeout"},
            {"dir": "write", "latin1": "X\n", "error": "connection_lost", "message": "reset"}]
    a = ReplayAdapter("mem", records=recs)
    a.open()
    a.write(b"*IDN?\n")
    with pytest.raises(InstrumentTimeout):
        a.read_line()
    with pytest.raises(ConnectionLost):
        a.write(b"X\n")
    a.assert_complete()


def test_bytes_encoding():
    assert encode_bytes(b"FREQ 1\n") == {"latin1": "FREQ 1\n"}
    enc = encode_bytes(b"#\x00\xff\n")
    assert "base64" in enc and decode_bytes(enc) == b"#\x00\xff\n"


def test_record_then_replay_round_trip(tmp_path):
    """Recording against the simulator, then replaying without it."""
    rig = make_rig(fast=True).start()
    try:
        res = rig.resources()
        for name in NAMES:
            out = mt.record(name, res[name], tmp_path / f"{name}.jsonl", rig)
            assert out
    finally:
        rig.stop()
    for name in NAMES:
        cls, session = mt.SESSIONS[name]
        adapter = ReplayAdapter(tmp_path / f"{name}.jsonl")
        drv = cls(adapter)
        session(drv, None)
        drv.close()
        adapter.assert_complete()
    lines = (tmp_path / "digitizer.jsonl").read_text().splitlines()
    assert any('"base64"' in ln for ln in lines)                 # binary block data
    assert all(json.loads(ln) for ln in lines)


def test_a_transcript_from_elsewhere_with_extra_keys_replays(tmp_path):
    """The format carries no simulator specifics: a real-rig file replays the same way."""
    path = tmp_path / "real.jsonl"
    rows = [
        {"format": "rigctl-transcript", "version": 1, "dir": "meta", "adapter": "SerialAdapter",
         "resource": "/dev/ttyUSB0", "read_termination": "\r", "operator": "lab", "rig": "B2"},
        {"i": 1, "t": 0.0, "dir": "event", "event": "open"},
        {"i": 2, "t": 0.01, "dir": "write", "latin1": "ID\r"},
        {"i": 3, "t": 0.02, "dir": "read", "op": "line", "latin1": "ID,ACME,LK-X,42,3.1\r",
         "note": "extra keys are ignored"},
        {"i": 4, "t": 0.03, "dir": "write", "latin1": "M0\r"},
        {"i": 5, "t": 0.04, "dir": "read", "op": "line", "latin1": "M0,-002.5000\r"},
    ]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    a = ReplayAdapter(path)
    las = LaserHead(a)
    assert las.identify().manufacturer == "ACME"
    assert las.measure().displacement_m == pytest.approx(-2.5e-3)
    a.assert_complete()


def test_not_a_transcript_is_refused(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"dir": "meta", "format": "other"}\n')
    with pytest.raises(ValueError):
        load_transcript(p)
    p.write_text("not json\n")
    with pytest.raises(ValueError):
        load_transcript(p)
