"""One run-file API (identify.runfile.open_run and the row builders) for
every reader and writer: ``rigctl info``, ``export``, ``monitor`` and
``identify`` refuse a file alike, and the streaming writer's segment rows
are the ones :func:`identify.runfile.segment_record` builds."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from identify import cli as identify_cli
from identify.errors import RecordingError
from identify.runfile import (FORMAT_VERSION, SEGMENT_DTYPE, ChannelSpec, open_run, read_run,
                              segment_record, segment_rows)
from rigctl import cli as rigctl_cli
from rigctl.blocks import Block
from rigctl.stream import RunWriter

from malformed import good_run


def _status_and_err(main, argv, capsys):
    status = main([str(a) for a in argv])
    return status, capsys.readouterr().err.strip().splitlines()


def _future(path):
    good_run(path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = np.int64(FORMAT_VERSION + 1)
    return path


def test_future_format_version_same_line_and_status_everywhere(tmp_path, capsys):
    p = _future(tmp_path / "future.h5")
    expected = f"{p}: format_version {FORMAT_VERSION + 1} is newer than this reader ({FORMAT_VERSION})"
    status, err = _status_and_err(identify_cli.main, ["fit", p, "--bootstrap", "0"], capsys)
    assert (status, err) == (2, [f"identify: error: {expected}"])
    for argv in (["info", p], ["info", p, "--json"], ["export", p, "--csv", tmp_path / "o.csv"],
                 ["monitor", p, "--once", tmp_path / "o.png", "--wait", "0"]):
        status, err = _status_and_err(rigctl_cli.main, argv, capsys)
        assert (status, err) == (2, [f"rigctl: {expected}"]), argv
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.png").exists()


def test_open_run_chooses_and_closes(tmp_path):
    p = good_run(tmp_path / "one.h5")
    with open_run(p) as opened:
        assert (opened.name, opened.names, opened.where) == ("run001", ["run001"], "/runs/run001")
        assert opened.group.name == "/runs/run001"
        f = opened.file
    assert not f  # closed: h5py files are falsy once closed
    with pytest.raises(RecordingError, match=r"no run 'nope'; runs: run001"):
        open_run(p, "nope")
    with pytest.raises(RecordingError, match="file not found"):
        open_run(tmp_path / "missing.h5")


def test_segment_record_cuts_text_and_marks_open_segments():
    r = segment_record(3, "sine-and-more", 100, frequency_hz=5.0, level_units="m/s^2 " + "é" * 10)
    assert r.dtype == SEGMENT_DTYPE
    assert r["kind"] == b"sine-and"                 # cut to the 8-byte field
    assert r["last_sample"] == -1 and r["first_sample"] == 100
    units = r["level_units"].decode("utf-8")        # cut on a character boundary
    assert units.startswith("m/s^2 ") and len(r["level_units"]) <= 16
    assert math.isnan(r["achieved_level"]) and r["frequency_hz"] == 5.0


def test_streamed_segments_read_back_with_the_shared_reader(tmp_path):
    p = tmp_path / "s.h5"
    fs = 1000.0
    with RunWriter(p, [ChannelSpec("force", "force", "N")], sample_rate_hz=fs) as w:
        w.begin_segment(0, "sine", frequency_hz=5.0, target_level=2.0, level_units="N")
        w.put(Block(first_sample=0, data={"force": np.sin(np.arange(500) / 10)}, t_wall=0.0))
        w.end_segment(achieved_level=1.9)
        w.begin_segment(1, "sweep-long-kind", frequency_hz=7.0, level_units="N")
        w.put(Block(first_sample=500, data={"force": np.zeros(300)}, t_wall=0.5))
        w.end_segment(achieved_level=0.5, sample=699)
    with open_run(p) as opened:
        rows = segment_rows(opened.group, p, opened.where)
    assert [(r["index"], r["kind"], r["first_sample"], r["last_sample"]) for r in rows] == \
        [(0, "sine", 0, 499), (1, "sweep-lo", 500, 699)]
    assert rows[0]["achieved_level"] == pytest.approx(1.9) and rows[0]["target_level"] == 2.0
    assert math.isnan(rows[1]["target_level"])
    rec = read_run(p)
    assert [(s.first, s.last) for s in rec.segments] == [(0, 499), (500, 699)]
