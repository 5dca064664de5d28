"""rigctl.stream.RunWriter: blocks in, a consistent run file out; gaps and
overflows are recorded and raised, never spliced or dropped silently."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from identify.runfile import ChannelSpec, read_run
from rigctl.blocks import Block
from rigctl.stream import Overflow, RunWriter, StreamError, default_chunk_rows

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_stream_kill import LineReader, expected, spawn_writer  # noqa: E402

FS = 5120.0
NAMES = ("force", "displacement", "acceleration")


def specs():
    return [ChannelSpec("force", "force", "N", sensitivity=22.5, sensitivity_units="mV/N", range=200.0,
                        attrs={"serial": "PCB-4711"}),
            ChannelSpec("displacement", "displacement", "mm", sensitivity=1000.0,
                        sensitivity_units="mV/mm"),
            ChannelSpec("acceleration", "acceleration", "m/s^2"),
            ChannelSpec("drive", "voltage", "V")]


def block(c, n, fs=FS, overload=None):
    idx = np.arange(c, c + n)
    data = {name: expected(name, idx, fs) for name in NAMES}
    data["drive"] = (0.5 * np.sin(2 * np.pi * 30 * idx / fs)).astype(np.float32)
    return Block(c, data, overload or {}, time.time())


def writer(path, **kw):
    kw.setdefault("sample_rate_hz", FS)
    kw.setdefault("mode", "w")
    return RunWriter(path, specs(), **kw)


def test_round_trip_values_counters_segments_events_metadata(tmp_path):
    p = tmp_path / "run.h5"
    plan = {"kind": "stepped-sine", "frequencies_hz": [30.0], "levels": [20.0]}
    w = writer(p, plan=plan, instruments={"generator": "ACME,FG1,123,1.0"},
               sensors={"force": {"sensitivity": 22.5}}, operator="ana", host="rig-pc",
               arm_length_m=0.1, start_time="2024-05-01T10:00:00Z", chunk_rows=1024)
    w.start()
    w.begin_segment(0, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    c = 0
    sizes = [700, 1300, 1024, 1, 2999, 500]          # not aligned with the chunks
    for k, n in enumerate(sizes):
        w.put(block(c, n, overload={"force": k == 2}))
        c += n
        if k == 2:
            w.end_segment(achieved_level=19.6)
            w.event("warning", "drive near limit ±5 V")
            w.begin_segment(-1, "rest")
    w.end_segment()
    s = w.close(complete=True)
    assert s.status == "complete" and s.samples == c and not s.errors
    assert s.overload_blocks == {"force": 1}

    rec = read_run(p)
    assert rec.complete and rec.n_samples == c
    idx = np.arange(c)
    np.testing.assert_array_equal(rec.channels["force"], expected("force", idx, FS).astype(float))
    np.testing.assert_allclose(rec.channels["displacement"],
                               expected("displacement", idx, FS).astype(float) * 1e-3, rtol=1e-15)
    boundary = sum(sizes[:3])
    seg = rec.segments
    assert [(x.index, x.kind, x.first, x.last) for x in seg] == [(0, "sine", 0, boundary - 1),
                                                                 (-1, "rest", boundary, c - 1)]
    assert seg[0].frequency_hz == 30.0 and seg[0].target_level == 20.0
    assert seg[0].achieved_level == pytest.approx(19.6) and seg[0].level_units == "N"
    kinds = [e["kind"] for e in rec.events]
    assert kinds == ["start", "overload", "warning", "end"]
    warn = rec.events[2]
    assert warn["sample"] == boundary and warn["message"] == "drive near limit ±5 V"
    assert rec.events[1]["sample"] == sizes[0] + sizes[1]
    assert rec.events[-1]["message"] == "complete"
    assert all(e["time_s"] >= 0 for e in rec.events)
    md = rec.metadata
    assert md["plan"] == plan and md["instruments"] == {"generator": "ACME,FG1,123,1.0"}
    assert md["sensors"] == {"force": {"sensitivity": 22.5}}
    assert md["operator"] == "ana" and md["host"] == "rig-pc"
    assert md["software_version"].startswith("rigctl ")
    assert md["start_time"] == "2024-05-01T10:00:00Z"
    assert rec.arm_length_m == 0.1
    assert rec.calibration["force"]["serial"] == "PCB-4711"
    assert rec.calibration["force"]["sensitivity_units"] == "mV/N"
    assert md["ignored_channels"] == ["drive"]
    with h5py.File(p, "r") as f:                      # a clean end opens without swmr too
        g = f["runs/run001"]
        np.testing.assert_array_equal(g["sample_counter"][()], idx.astype(np.uint64))
        np.testing.assert_array_equal(g["channels/drive"][()], block(0, c).data["drive"])
        assert g["channels/force"].chunks == (1024,)
        assert g["channels/force"].compression == "lzf" and g["channels/force"].shuffle
        assert int(g.attrs["n_samples"]) == c and bool(g.attrs["complete"])


def test_chunk_is_the_flush_unit_and_pending_rows_are_flushed_within_half_a_second(tmp_path):
    assert default_chunk_rows(51200) == 16384 and default_chunk_rows(10240) == 4096
    assert default_chunk_rows(51200) / 51200 <= 0.5
    p = tmp_path / "slow.h5"
    w = writer(p, chunk_rows=4096)
    w.start()
    w.put(block(0, 100))                   # far below a chunk
    deadline = time.monotonic() + 0.5 + 0.4
    while w.samples_written < 100 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert w.samples_written == 100        # written and flushed by the 0.5 s deadline
    w.put(block(100, 8092))                # completes two chunks: written at once
    t = time.monotonic()
    while w.samples_written < 8192 and time.monotonic() - t < 0.3:
        time.sleep(0.005)
    assert w.samples_written == 8192
    w.close()
    assert read_run(p).n_samples == 8192


def test_gap_is_an_event_and_an_error_not_a_splice(tmp_path):
    p = tmp_path / "gap.h5"
    seen = []
    w = writer(p, on_error=seen.append)
    w.start()
    w.put(block(0, 1000))
    w.put(block(1000, 1000))
    w.put(block(2500, 1000))               # 500 samples missing
    w.put(block(3500, 1000))
    assert w.error is None or "gap" in w.error
    with pytest.raises(StreamError, match="500 samples missing") as ei:
        w.close(complete=True)
    assert ei.value.summary.status == "error"
    assert seen and "500 samples missing" in seen[0]
    with h5py.File(p, "r") as f:
        g = f["runs/run001"]
        assert bool(g.attrs["complete"]) is False          # error status, not complete
        counter = g["sample_counter"][()]
        # every sample kept, with its true counter: the jump is visible
        np.testing.assert_array_equal(counter, np.r_[np.arange(2000), np.arange(2500, 4500)])
        f_ = g["channels/force"][()]
        np.testing.assert_array_equal(f_, expected("force", counter.astype(np.int64), FS))
        ev = g["events"][()]
        gaps = [e for e in ev if e["kind"] == b"gap"]
        assert len(gaps) == 1 and gaps[0]["sample"] == 2000
        assert b"1999 to 2500" in gaps[0]["message"]
        assert ev[-1]["kind"] == b"end" and ev[-1]["message"].startswith(b"error")
    rec = read_run(p)                       # the reader cuts at the break
    assert rec.complete is False and rec.n_samples == 2000
    assert rec.metadata["truncated_at_sample"] == 2000


def test_overlap_is_a_gap_too(tmp_path):
    p = tmp_path / "overlap.h5"
    w = writer(p)
    w.start()
    w.put(block(0, 1000))
    w.put(block(900, 1000))
    with pytest.raises(StreamError, match="100 samples repeated"):
        w.close()


def test_first_block_must_start_where_expected(tmp_path):
    w = writer(tmp_path / "late.h5")        # first_sample=0 by default
    w.start()
    w.put(block(4096, 100))
    with pytest.raises(StreamError, match="4096 samples missing"):
        w.close()
    w = writer(tmp_path / "any.h5", first_sample=None)
    w.start()
    w.begin_segment(0, "sine", frequency_hz=30.0)   # before any block: at its start
    w.put(block(4096, 100))
    w.event("note", "at counter 4150", sample=4150)
    w.end_segment()
    assert w.close().status == "complete"
    rec = read_run(tmp_path / "any.h5")
    assert rec.start_time_s == 4096 / FS
    assert (rec.segments[0].first, rec.segments[0].last) == (0, 99)
    assert rec.events[1]["sample"] == 54


class SlowWriter(RunWriter):
    """A writer that cannot keep up (a slow disk)."""

    def _handle_block(self, block):
        time.sleep(0.15)
        super()._handle_block(block)


def test_overflow_raises_records_an_event_and_never_drops_silently(tmp_path):
    p = tmp_path / "overflow.h5"
    w = SlowWriter(p, specs(), sample_rate_hz=FS, mode="w", queue_blocks=2, put_timeout_s=0.02)
    w.start()
    accepted, refused = [], []
    c = 0
    for _ in range(12):
        b = block(c, 256)
        try:
            w.put(b)
            accepted.append(c)
        except Overflow as exc:
            assert f"from sample {c}" in str(exc)
            refused.append(c)
        c += 256
    assert refused, "the slow writer never overflowed"
    with pytest.raises(StreamError, match="overflow"):
        w.close()
    with h5py.File(p, "r") as f:
        g = f["runs/run001"]
        counter = g["sample_counter"][()].astype(np.int64)
        # exactly the accepted blocks are in the file, with their counters
        np.testing.assert_array_equal(counter, np.concatenate([np.arange(a, a + 256) for a in accepted]))
        np.testing.assert_array_equal(g["channels/acceleration"][()], expected("acceleration", counter, FS))
        ev = g["events"][()]
        lost = [e for e in ev if e["kind"] == b"overflow"]
        assert len(lost) == len(refused)
        for e, r in zip(lost, refused):     # each refused block is named in the file
            assert f"from sample {r} ".encode() in e["message"]
        assert bool(g.attrs["complete"]) is False


def test_block_checks_and_life_cycle(tmp_path):
    w = writer(tmp_path / "bad.h5")
    with pytest.raises(RuntimeError, match="start"):
        w.put(block(0, 10))
    w.start()
    b = block(0, 10)
    del b.data["drive"]
    with pytest.raises(ValueError, match="missing \\['drive'\\]"):
        w.put(b)
    b = block(0, 10)
    b.data["force"] = b.data["force"][:5]
    with pytest.raises(ValueError, match="samples, others"):
        w.put(b)
    with pytest.raises(RuntimeError, match="no segment is open"):
        w.end_segment()
    w.begin_segment(0, "sine")
    with pytest.raises(RuntimeError, match="still open"):
        w.begin_segment(1, "sine")
    w.put(block(0, 10))
    s = w.close(complete=False)                  # aborted: closed, not complete
    assert s.status == "aborted"
    rec = read_run(tmp_path / "bad.h5")
    assert rec.complete is False and rec.n_samples == 10
    assert rec.segments[0].last == 9             # the open segment was closed at the end
    assert rec.events[-1]["message"] == "aborted"
    with pytest.raises(StreamError, match="cannot create"):
        RunWriter(tmp_path / "bad.h5", specs(), sample_rate_hz=FS).start()   # "w-": exists


def test_context_manager_marks_an_exception_as_incomplete(tmp_path):
    p = tmp_path / "cm.h5"
    with pytest.raises(KeyError):
        with writer(p) as w:
            w.put(block(0, 100))
            raise KeyError("acquisition failed")
    rec = read_run(p)
    assert rec.complete is False and rec.n_samples == 100


def test_swmr_reader_sees_growing_data_while_another_process_writes(tmp_path):
    """A reader process (here: this one) follows the file with refresh();
    it holds the file open the whole time, and the writer can still mark the
    end (the r+ reopen does not wait for the reader forever)."""
    p = tmp_path / "live.h5"
    fs = 10240.0
    stop = tmp_path / "stop"
    proc = spawn_writer(p, rate=fs, block=1024, seconds=60, extra=["--stop-file", stop])
    lines = LineReader(proc)
    try:
        lines.wait_puts(1)
        deadline = time.time() + 10
        while True:
            try:
                f = h5py.File(p, "r", swmr=True)
                break
            except OSError:
                assert time.time() < deadline
                time.sleep(0.05)
        seen = []
        with f:
            g = f["runs/run001"]
            c, d = g["sample_counter"], g["channels/force"]
            t_end = time.time() + 15
            while proc.poll() is None and time.time() < t_end:
                c.refresh()
                d.refresh()
                n = min(c.shape[0], d.shape[0])
                if n and (not seen or n > seen[-1]):
                    seen.append(n)
                    cc = c[:n].astype(np.int64)
                    np.testing.assert_array_equal(cc, np.arange(n))
                    np.testing.assert_array_equal(d[:n], expected("force", cc, fs))
                if len(seen) >= 4 and n >= 1.2 * fs:
                    stop.touch()          # the writer ends the run while we hold the file
                time.sleep(0.1)
            proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines.t.join(5)
    assert proc.returncode == 0, proc.stderr.read()
    assert len(seen) >= 4 and seen == sorted(seen), seen
    total = int(lines.lines[-1].split()[1])
    rec = read_run(p)
    assert rec.complete and rec.n_samples == total >= seen[-1]
    assert [s.index for s in rec.segments] == list(range(len(rec.segments)))
    assert len(rec.segments) >= 3 and rec.segments[1].first == int(0.5 * fs)


def test_summary_json_is_plain(tmp_path):
    w = writer(tmp_path / "s.h5")
    w.start()
    w.put(block(0, 10))
    s = w.close()
    # Plain JSON: it round-trips to the same values, every field a JSON type.
    assert json.loads(json.dumps(vars(s))) == vars(s)
    assert s.first_counter == 0 and s.blocks == 1 and s.samples == 10
    assert s.status == "complete" and s.errors == [] and s.path == str(tmp_path / "s.h5")
