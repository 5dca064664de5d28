import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from identify.errors import RecordingError
from identify.recording import Recording, Segment
from identify.runfile import (EVENT_DTYPE, SEGMENT_DTYPE, ChannelSpec, append_rows, append_samples,
                              create_run_group, event_row, finish_run, list_runs, read_run,
                              segment_row, write_run)

FS = 5000.0


def seg_keys(segments):
    """Segments as tuples, NaN made comparable."""
    return [tuple(None if isinstance(v, float) and np.isnan(v) else v for v in vars(s).values())
            for s in segments]


def synthetic(n=4000, dtype=np.float64):
    rng = np.random.default_rng(5)
    t = np.arange(n) / FS
    return Recording(
        source="synthetic", sample_rate_hz=FS,
        channels={"force": (20 * np.sin(2 * np.pi * 30 * t) + rng.standard_normal(n)).astype(dtype),
                  "displacement": (1e-3 * np.sin(2 * np.pi * 30 * t - 0.2)).astype(dtype),
                  "acceleration": rng.standard_normal(n).astype(dtype)},
        segments=[Segment(3, "sine", 0, 3 * n // 8 - 1, frequency_hz=30.0, target_level=20.0,
                          achieved_level=19.7, level_units="N"),
                  Segment(-1, "rest", 3 * n // 8, n // 2 - 1),
                  Segment(0, "random", n // 2, n - 1, target_level=0.5, achieved_level=0.49,
                          level_units="g_rms")],
        events=[{"time_s": 0.3, "sample": 1500, "kind": "segment_end", "message": "sine done"},
                {"time_s": 0.7, "sample": 3500, "kind": "warning", "message": "drive near limit ±5 V"}],
        arm_length_m=0.095, start_time_s=0.2,
        calibration={"force": {"sensitivity": 2.25, "sensitivity_units": "mV/N", "range": 2000.0,
                               "serial": "PCB-1234"}})


def test_round_trip(tmp_path):
    rec = synthetic()
    p = tmp_path / "run.h5"
    plan = {"segments": [{"kind": "sine", "frequency_hz": 30.0}]}
    write_run(p, rec, "bench_7", plan=plan, instruments={"shaker": "LDS V406"},
              sensors={"force": {"sensitivity": 2.25}}, operator="ana", host="rig-pc",
              start_time="2024-05-01T10:00:00Z", software_version="rigctl 0.1.0")
    back = read_run(p)
    assert back.complete is True
    assert back.sample_rate_hz == FS and back.arm_length_m == 0.095
    assert back.start_time_s == pytest.approx(0.2)
    for q, x in rec.channels.items():
        np.testing.assert_array_equal(back.channels[q], x)
    assert seg_keys(back.segments) == seg_keys(rec.segments)
    assert back.events == rec.events
    md = back.metadata
    assert md["plan"] == plan and md["instruments"] == {"shaker": "LDS V406"}
    assert md["sensors"] == {"force": {"sensitivity": 2.25}}
    assert (md["operator"], md["host"], md["start_time"], md["software_version"], md["run"]) == \
        ("ana", "rig-pc", "2024-05-01T10:00:00Z", "rigctl 0.1.0", "bench_7")
    cal = back.calibration["force"]
    assert (cal["sensitivity"], cal["sensitivity_units"], cal["range"], cal["serial"], cal["units"]) == \
        (2.25, "mV/N", 2000.0, "PCB-1234", "N")
    assert np.isnan(back.calibration["displacement"]["sensitivity"])
    # Reading and writing again keeps everything.
    write_run(tmp_path / "again.h5", back, "bench_7")
    again = read_run(tmp_path / "again.h5")
    assert seg_keys(again.segments) == seg_keys(rec.segments) and again.calibration["force"]["serial"] == "PCB-1234"
    assert again.metadata["plan"] == plan


def test_float32_channels_stay_float32_on_disk(tmp_path):
    rec = synthetic(dtype=np.float32)
    write_run(tmp_path / "f.h5", rec)
    with h5py.File(tmp_path / "f.h5") as f:
        d = f["runs/run001/channels/force"]
        assert d.dtype == np.float32
    back = read_run(tmp_path / "f.h5")
    assert np.array_equal(back.channels["force"].astype(np.float32), rec.channels["force"])


def test_layout_is_ready_for_swmr_streaming(tmp_path):
    write_run(tmp_path / "r.h5", synthetic())
    with h5py.File(tmp_path / "r.h5") as f:
        assert f.attrs["format"] == "finrig-run" and f.attrs["format_version"] == 1
        g = f["runs/run001"]
        for name in ("force", "displacement", "acceleration"):
            d = g["channels"][name]
            assert d.maxshape == (None,) and d.chunks == (4096,)
            assert d.compression == "lzf" and d.shuffle
        assert g["sample_counter"].dtype == np.uint64
        assert g["sample_counter"][0] == 1000 and g["sample_counter"].shape == (4000,)
        assert g["segments"].dtype == SEGMENT_DTYPE and g["segments"].maxshape == (None,)
        assert g["events"].dtype == EVENT_DTYPE and g["events"].maxshape == (None,)
        for dt in (SEGMENT_DTYPE, EVENT_DTYPE):
            assert all(h5py.check_vlen_dtype(dt[n]) is None for n in dt.names)


def _stream(path, lengths, *, counter=None):
    """A run written the way the rig does, stopped before finish_run."""
    with h5py.File(path, "w", libver="latest") as f:
        g = create_run_group(f, "crashed", [ChannelSpec("force", "force", "kN"),
                                            ChannelSpec("disp", "displacement", "mm", range=10.0)],
                             sample_rate_hz=FS, chunk_rows=256)
        f.swmr_mode = True
        append_samples(g, {"force": np.arange(lengths[0]) * 1e-3, "disp": np.arange(lengths[0]) * 1.0})
        append_rows(g["channels"]["force"], np.ones(lengths[1] - lengths[0]))
        append_rows(g["segments"], [segment_row(Segment(0, "sine", 10, -1, frequency_hz=5.0))])
        append_rows(g["events"], [event_row(0.01, 50, "start", "x" * 400)])
        if counter is not None:
            g["sample_counter"][counter] = 0  # a resized block that never got written
        f.flush()


def test_crashed_run_reads_as_incomplete_with_common_length(tmp_path):
    p = tmp_path / "crash.h5"
    _stream(p, (300, 420))
    with h5py.File(p) as f:
        assert "complete" not in f["runs/crashed"].attrs and "n_samples" not in f["runs/crashed"].attrs
        assert f["runs/crashed/channels/force"].shape == (420,)
    rec = read_run(p)
    assert rec.complete is False
    assert rec.n_samples == 300 and rec.channels["force"].size == rec.channels["displacement"].size
    np.testing.assert_allclose(rec.channels["force"], np.arange(300.0))          # kN -> N
    np.testing.assert_allclose(rec.channels["displacement"], np.arange(300) * 1e-3)  # mm -> m
    assert rec.calibration["displacement"]["channel"] == "disp"
    assert rec.calibration["displacement"]["range"] == 10.0
    # The segment open at the crash ends at the last sample kept.
    assert [(s.index, s.kind, s.first, s.last) for s in rec.segments] == [(0, "sine", 10, 299)]
    assert rec.events[0]["message"] == "x" * 256


def test_crashed_run_is_cut_at_a_sample_counter_break(tmp_path):
    p = tmp_path / "torn.h5"
    _stream(p, (300, 300), counter=slice(200, 300))
    rec = read_run(p)
    assert rec.complete is False and rec.n_samples == 200
    assert rec.metadata["truncated_at_sample"] == 200


def test_complete_run_with_a_counter_break_is_refused(tmp_path):
    p = tmp_path / "gap.h5"
    write_run(p, synthetic())
    with h5py.File(p, "r+") as f:
        f["runs/run001/sample_counter"][100] = 7
    with pytest.raises(RecordingError, match=r"gap\.h5.*sample_counter jumps.*sample 100.*dropped"):
        read_run(p)


def test_a_live_swmr_run_can_be_read_by_another_process(tmp_path):
    p = tmp_path / "live.h5"
    with h5py.File(p, "w", libver="latest") as f:
        g = create_run_group(f, "live", [ChannelSpec("force", "force", "N"),
                                         ChannelSpec("displacement", "displacement", "m")],
                             sample_rate_hz=FS, chunk_rows=512)
        f.swmr_mode = True
        for _ in range(3):
            append_samples(g, {"force": np.ones(512), "displacement": np.zeros(512)})
            f.flush()
        code = ("from identify.runfile import read_run; r = read_run(%r); "
                "print(r.n_samples, r.complete)" % str(p))
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert out.stdout.split() == ["1536", "False"], out.stderr
    with h5py.File(p, "r+") as f:
        finish_run(f["runs/live"], 1536)
    assert read_run(p).complete is True


def test_several_runs_need_a_choice(tmp_path):
    p = tmp_path / "two.h5"
    write_run(p, synthetic(), "run001")
    write_run(p, synthetic(n=100), "run002", complete=False)
    assert list_runs(p) == ["run001", "run002"]
    with pytest.raises(RecordingError, match=r"two\.h5: holds 2 runs, choose one: run001, run002"):
        read_run(p)
    second = read_run(p, run="run002")
    assert second.n_samples == 100 and second.complete is False
    with pytest.raises(RecordingError, match=r"two\.h5: no run 'run9'; runs: run001, run002"):
        read_run(p, run="run9")


def test_unanalysed_and_duplicate_quantity_channels(tmp_path):
    p = tmp_path / "extra.h5"
    with h5py.File(p, "w") as f:
        g = create_run_group(f, "r", [ChannelSpec("force", "force", "N"),
                                      ChannelSpec("acceleration", "acceleration", "g"),
                                      ChannelSpec("base_accel", "acceleration", "m/s^2"),
                                      ChannelSpec("drive", "voltage", "V")], sample_rate_hz=FS)
        append_samples(g, {"force": np.ones(20), "acceleration": np.ones(20),
                           "base_accel": np.zeros(20), "drive": np.zeros(20)})
        finish_run(g, 20)
    rec = read_run(p)
    assert set(rec.channels) == {"force", "acceleration"}
    np.testing.assert_allclose(rec.channels["acceleration"], 9.80665)
    assert rec.metadata["ignored_channels"] == ["base_accel", "drive"]
    with h5py.File(p, "r+") as f:
        f["runs/r/channels"].move("acceleration", "tip_accel")
    with pytest.raises(RecordingError, match=r"extra\.h5.*'base_accel', 'tip_accel'.*acceleration"):
        read_run(p)


def expect_error(path, *words):
    with pytest.raises(RecordingError) as err:
        read_run(path)
    msg = str(err.value)
    assert path.name in msg
    problem = err.value.problem  # the path itself may contain any word
    for w in words:
        assert w in problem, msg


def test_bad_files(tmp_path):
    p = tmp_path / "text.h5"
    p.write_text("time [s],force [N]\n0,1\n")
    expect_error(p, "not an HDF5 file")

    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["x"] = 1
    expect_error(p, "format", "not a finrig run file")

    def broken(edit):
        q = tmp_path / "broken.h5"
        q.unlink(missing_ok=True)
        write_run(q, synthetic(n=50))
        with h5py.File(q, "r+") as f:
            edit(f)
        return q

    expect_error(broken(lambda f: f.attrs.__setitem__("format_version", 2)), "format_version 2", "newer")
    expect_error(broken(lambda f: f.attrs.__delitem__("format_version")), "'format_version'")
    expect_error(broken(lambda f: f.__delitem__("runs")), "'/runs'")
    expect_error(broken(lambda f: f["runs"].__delitem__("run001")), "no runs")
    expect_error(broken(lambda f: f["runs/run001"].attrs.__delitem__("sample_rate_hz")),
                 "/runs/run001", "'sample_rate_hz'")
    expect_error(broken(lambda f: f["runs/run001"].__delitem__("channels")), "'/runs/run001/channels'")
    expect_error(broken(lambda f: f["runs/run001/channels/force"].attrs.__delitem__("units")),
                 "channels/force", "'units'")
    expect_error(broken(lambda f: f["runs/run001/channels/force"].attrs.__setitem__("units", "V")),
                 "channels/force", "'V'", "kN")
    expect_error(broken(lambda f: f["runs/run001"].attrs.__setitem__("n_samples", 80)),
                 "n_samples=80", "fewer")


def test_damaged_plan_json_keeps_the_data(tmp_path):
    p = tmp_path / "plan.h5"
    write_run(p, synthetic(n=50))
    with h5py.File(p, "r+") as f:
        f["runs/run001"].attrs["plan"] = "{not json"
    rec = read_run(p)
    assert rec.metadata["plan"] == "{not json" and rec.n_samples == 50
    assert json.loads(json.dumps(rec.metadata["instruments"])) == {}
