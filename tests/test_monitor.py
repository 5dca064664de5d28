"""``rigctl monitor``: a SWMR reader view of a run another process writes."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.commands import monitor as cmd_monitor
from rigctl.errors import UsageError
from rigctl.commands.monitor import RunView, _Thinned, minmax_decimate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_stream_kill import LineReader, spawn_writer  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def run_cmd(argv):
    p = argparse.ArgumentParser()
    cmd_monitor.add_arguments(p)
    try:
        return cmd_monitor.run(p.parse_args([str(a) for a in argv]))
    except UsageError as exc:
        print(f"rigctl: {exc}", file=sys.stderr)
        return 2


def test_minmax_decimation_keeps_extremes_and_bounds_points():
    rng = np.random.default_rng(0)
    n = 1_000_003
    t = np.arange(n) / 51200.0
    y = np.cumsum(rng.standard_normal(n))
    y[123_457] = y.max() + 50      # a one-sample spike must survive
    y[876_543] = y.min() - 50
    td, yd = minmax_decimate(t, y, 2000)
    assert td.size <= 2000 and td.size == yd.size
    assert yd.max() == y.max() and yd.min() == y.min()
    assert np.all(np.diff(td) >= 0)
    per = -(-n // 1000)                   # samples per bin
    assert td[0] < t[per] and td[-1] >= t[n - per]   # the ends of the trace are there
    t2, y2 = minmax_decimate(t[:500], y[:500], 2000)      # short: unchanged
    assert t2.size == 500


def test_thinned_map_stays_under_budget_and_covers_the_run():
    m = _Thinned(1000)
    start = 0
    for k in (3000, 10, 7777, 20000, 1):
        m.add(start, np.arange(start, start + k, dtype=float))
        start += k
    assert m.idx.size <= 1000
    assert m.stride & (m.stride - 1) == 0          # a power of two
    assert np.all(m.idx % m.stride == 0)
    np.testing.assert_array_equal(m.cols[0], m.idx)
    assert m.idx[0] == 0 and m.idx[-1] >= start - m.stride


def test_monitor_once_renders_a_run_being_written_by_another_process(tmp_path, capsys):
    p = tmp_path / "live.h5"
    fs = 10240.0
    stop = tmp_path / "stop"
    proc = spawn_writer(p, rate=fs, block=1024, seconds=60.0, extra=["--stop-file", stop])
    lines = LineReader(proc)
    try:
        lines.wait_puts(12)                       # > 1 s streamed, a few chunks flushed
        png = tmp_path / "frame.png"
        t0 = time.monotonic()
        assert run_cmd([p, "--once", png]) == 0
        assert time.monotonic() - t0 < 10
        out = capsys.readouterr().out
        assert "running" in out or "ending" in out
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000
        # the view follows the file: more samples and more map points later
        view = RunView(p, max_points=500, map_points=3000)
        try:
            view.poll()
            n1, last1 = view.n, view.map.idx[-1]
            time.sleep(1.0)
            view.poll()
            # More samples, and the map reaches further into them (its stride
            # may have doubled meanwhile, so the point count can drop).
            assert view.n > n1 and view.map.idx[-1] > last1
            assert view.map.idx.size <= 3000
            tr = view.traces()
            assert [x[0] for x in tr] == ["acceleration", "displacement", "force"]
            assert all(x[3].size <= 500 for x in tr)
            assert tr[1][2] == "mm"                   # displacement shown in mm
            x, v, f = view.map.cols
            # velocity derived from displacement (1.5 mm at 30 Hz -> 283 mm/s amplitude)
            assert np.max(np.abs(v)) == pytest.approx(2 * np.pi * 30 * 1.5e-3, rel=0.05)
        finally:
            view.close()
        stop.touch()                                  # end the run cleanly
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines.t.join(5)
    assert proc.returncode == 0, proc.stderr.read()
    done = lines.lines[-1].split()
    assert done[0] == "done" and done[2] == "complete", lines.lines[-1]
    assert run_cmd([p, "--once", tmp_path / "final.png"]) == 0
    assert f"{done[1]} samples, complete" in capsys.readouterr().out


def test_monitor_errors(tmp_path, capsys, monkeypatch):
    junk = tmp_path / "junk.h5"
    junk.write_text("nope")
    assert run_cmd([junk, "--once", tmp_path / "x.png", "--wait", "0"]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
    assert run_cmd([tmp_path / "missing.h5", "--once", tmp_path / "x.png", "--wait", "0.3"]) == 2
    assert "file not found" in capsys.readouterr().err
    from identify.recording import Recording
    from identify.runfile import write_run
    p = tmp_path / "run.h5"
    t = np.arange(1000) / 1000.0
    write_run(p, Recording("x", 1000.0, {"force": np.sin(t), "displacement": np.cos(t)}))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert run_cmd([p]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--once" in err
    assert run_cmd([p, "--once", tmp_path / "ok.png"]) == 0
    assert (tmp_path / "ok.png").read_bytes()[:8] == PNG
