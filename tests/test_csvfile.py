import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from identify.csvfile import labels_from_segments, read_csv, segments_from_labels, write_csv
from identify.errors import RecordingError
from identify.recording import Recording, Segment

FS = 2000.0


def synthetic(n=3000, dtype=np.float64, seed=1):
    """Force, displacement and acceleration with out-of-order segments and rests."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    x = 1e-3 * np.sin(2 * np.pi * 15 * t) + 1e-5 * rng.standard_normal(n)
    channels = {
        "force": (30 * np.sin(2 * np.pi * 15 * t + 0.3) + 0.1 * rng.standard_normal(n)).astype(dtype),
        "displacement": x.astype(dtype),
        "acceleration": (-(2 * np.pi * 15) ** 2 * x + 0.05 * rng.standard_normal(n)).astype(dtype),
    }
    segments = [Segment(7, "unknown", 0, 499), Segment(-1, "rest", 500, 699),
                Segment(2, "unknown", 700, 1499), Segment(-1, "rest", 1500, 1699),
                Segment(5, "unknown", 1700, n - 1)]
    return Recording(source="synthetic", sample_rate_hz=FS, channels=channels, segments=segments,
                     metadata={"operator": "bench A", "temperature_c": 21.5},
                     arm_length_m=0.1, start_time_s=0.25)


def seg_tuples(segs):
    return [(s.index, s.kind, s.first, s.last) for s in segs]


def test_round_trip_values_segments_metadata(tmp_path):
    rec = synthetic()
    path = tmp_path / "rec.csv"
    write_csv(rec, path)
    back = read_csv(path)
    assert back.sample_rate_hz == FS
    assert back.start_time_s == pytest.approx(0.25, abs=1e-12)
    assert back.arm_length_m == 0.1
    assert back.metadata == {"operator": "bench A", "temperature_c": 21.5}
    assert set(back.channels) == set(rec.channels)
    for q, x in rec.channels.items():
        np.testing.assert_allclose(back.channels[q], x, rtol=1e-8, atol=0)
    assert seg_tuples(back.segments) == seg_tuples(rec.segments)
    assert [s.index for s in back.segments if s.kind != "rest"] == [7, 2, 5]


def test_float32_data_round_trips_exactly(tmp_path):
    rec = synthetic(dtype=np.float32)
    write_csv(rec, tmp_path / "f32.csv")
    back = read_csv(tmp_path / "f32.csv")
    for q, x in rec.channels.items():
        assert np.array_equal(back.channels[q].astype(np.float32), x)


def test_samples_outside_any_segment_are_written_as_rest(tmp_path):
    rec = synthetic(n=100)
    rec.segments = [Segment(3, "sine", 10, 59, frequency_hz=15.0)]
    write_csv(rec, tmp_path / "s.csv")
    back = read_csv(tmp_path / "s.csv")
    assert seg_tuples(back.segments) == [(-1, "rest", 0, 9), (3, "unknown", 10, 59), (-1, "rest", 60, 99)]


def test_no_segment_column_means_no_segments(tmp_path):
    rec = synthetic(n=100)
    rec.segments = []
    write_csv(rec, tmp_path / "n.csv")
    assert "segment" not in (tmp_path / "n.csv").read_text().splitlines()[3]
    assert read_csv(tmp_path / "n.csv").segments == []


def _write(path, header, cols, fmt="%.12g", meta=()):
    lines = [f"# {m}" for m in meta] + [header]
    lines += [",".join(fmt % v for v in row) for row in zip(*cols)]
    path.write_text("\n".join(lines) + "\n")


def test_non_si_units_give_the_si_arrays(tmp_path):
    rec = synthetic(n=400)
    rec.segments = []
    si = tmp_path / "si.csv"
    write_csv(rec, si)
    t = rec.time()
    other = tmp_path / "other.csv"
    _write(other, "Time [ms], Force [kN], displacement [mm], acceleration [g]",
           [t * 1e3, rec.channels["force"] / 1e3, rec.channels["displacement"] * 1e3,
            rec.channels["acceleration"] / 9.80665], fmt="%.15g", meta=["arm_length_m: 0.1"])
    a, b = read_csv(si), read_csv(other)
    assert b.sample_rate_hz == pytest.approx(FS, rel=1e-9)
    assert b.start_time_s == pytest.approx(0.25, rel=1e-12)
    for q in a.channels:
        np.testing.assert_allclose(b.channels[q], a.channels[q], rtol=1e-8)


def test_angular_units_make_angular_channels(tmp_path):
    n = 50
    t = np.arange(n) / 100.0
    p = tmp_path / "ang.csv"
    _write(p, "time [s],moment [N·m],angle [deg],velocity [deg/s]",
           [t, np.sin(t), np.degrees(np.cos(t)), np.full(n, 180.0)])
    rec = read_csv(p)
    assert set(rec.channels) == {"moment", "angle", "angular_velocity"}
    np.testing.assert_allclose(rec.channels["angle"], np.cos(t), rtol=1e-11)
    np.testing.assert_allclose(rec.channels["angular_velocity"], np.pi)


def test_sample_rate_metadata_replaces_time_column(tmp_path):
    p = tmp_path / "rate.csv"
    _write(p, "force [N],displacement [m]", [np.arange(20.0), np.arange(20.0) ** 2],
           meta=["sample_rate_hz: 512", "start_time_s: 2.0", "rig: B"])
    rec = read_csv(p)
    assert rec.sample_rate_hz == 512.0 and rec.start_time_s == 2.0
    assert rec.metadata == {"rig": "B"}


def test_seven_decimal_times_at_high_rate_are_not_jitter(tmp_path):
    # 51.2 kHz written with 7 decimals: rounding moves steps by ~5 % of dt.
    n = 200
    t = np.arange(n) / 51200.0
    p = tmp_path / "fast.csv"
    _write(p, "time [s],force [N],displacement [m]", [t, np.sin(t * 1e3), np.cos(t * 1e3)], fmt="%.7f",
           meta=["sample_rate_hz: 51200"])
    assert read_csv(p).sample_rate_hz == 51200.0
    # ... but one dropped sample is still found.
    t2 = np.delete(t, 100)
    _write(p, "time [s],force [N],displacement [m]", [t2, t2, t2], fmt="%.7f")
    with pytest.raises(RecordingError, match=r"not uniform.*line 102"):
        read_csv(p)


def test_segment_labels_any_order_with_rests(tmp_path):
    labels = [7] * 5 + [-1] * 3 + [2] * 4 + [-1] * 2 + [5] * 6
    n = len(labels)
    p = tmp_path / "lab.csv"
    _write(p, "time [s],force [N],displacement [m],segment",
           [np.arange(n) / 10.0, np.ones(n), np.ones(n), labels], fmt="%.10g")
    segs = read_csv(p).segments
    assert seg_tuples(segs) == [(7, "unknown", 0, 4), (-1, "rest", 5, 7), (2, "unknown", 8, 11),
                                (-1, "rest", 12, 13), (5, "unknown", 14, 19)]


def expect_error(path, *words):
    with pytest.raises(RecordingError) as err:
        read_csv(path)
    msg = str(err.value)
    assert path.name in msg
    problem = err.value.problem  # the path itself may contain any word
    for w in words:
        assert w in problem, msg
    return msg


def test_bad_inputs(tmp_path):
    p = tmp_path / "bad.csv"
    n = 30
    t = np.arange(n) / 100.0
    one = np.ones(n)

    _write(p, "time [s],force [m],displacement [m]", [t, one, one])
    expect_error(p, "'force'", "'m'", "kN", "lbf")

    _write(p, "time [s],force,displacement [m]", [t, one, one])
    expect_error(p, "force", "no unit")

    _write(p, "time [s],pressure [Pa],displacement [m]", [t, one, one])
    expect_error(p, "unknown column", "pressure")

    t_back = t.copy()
    t_back[10] = t_back[9]
    _write(p, "time [s],force [N],displacement [m]", [t_back, one, one])
    expect_error(p, "not strictly increasing", "line 12")

    t_jit = t.copy()
    t_jit[20] += 0.002 * 0.01
    _write(p, "time [s],force [N],displacement [m]", [t_jit, one, one], fmt="%.12f")
    expect_error(p, "not uniform", "line 22")

    # Times written precisely: a rate 1e-5 off is refused.
    _write(p, "time [s],force [N],displacement [m]", [t, one, one], fmt="%.12f",
           meta=["sample_rate_hz: 100.001"])
    expect_error(p, "disagrees", "100.001")

    _write(p, "force [N],displacement [m]", [one, one])
    expect_error(p, "time column", "sample_rate_hz")

    labels = [1] * 10 + [-1] * 10 + [1] * 10
    _write(p, "time [s],force [N],displacement [m],segment", [t, one, one, labels])
    expect_error(p, "label 1", "line 2", "line 22")

    labels = [0] * 29 + [2.5]
    _write(p, "time [s],force [N],displacement [m],segment", [t, one, one, labels])
    expect_error(p, "2.5", "line 31")

    _write(p, "time [s],force [N],force [kN]", [t, one, one])
    expect_error(p, "more than one", "force")

    _write(p, "time [s],force [N],displacement [m]", [t, one, one])
    lines = p.read_text().splitlines()
    lines[5] = "0.04,abc,1"
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "line 6", "'abc'", "not a number")
    lines[5] = "0.04,1"
    p.write_text("\n".join(lines) + "\n")
    expect_error(p, "line 6", "expected 3 fields")

    p.write_text("# arm_length_m: 0.1\ntime [s],force [N],displacement [m]\n")
    expect_error(p, "header only")

    p.write_text("")
    expect_error(p, "empty")

    p.write_text("0.0,1.0,2.0\n0.1,1.0,2.0\n")
    expect_error(p, "line 1", "not a header")


def test_a_million_rows_read_fast(tmp_path):
    n = 10 ** 6
    rng = np.random.default_rng(0)
    rec = Recording(source="big", sample_rate_hz=51200.0,
                    channels={"force": rng.standard_normal(n).astype(np.float32),
                              "displacement": rng.standard_normal(n).astype(np.float32)},
                    segments=[Segment(0, "unknown", 0, n // 2 - 1), Segment(-1, "rest", n // 2, n - 1)])
    p = tmp_path / "big.csv"
    write_csv(rec, p)
    t0 = time.perf_counter()
    back = read_csv(p)
    elapsed = time.perf_counter() - t0
    assert back.n_samples == n and back.sample_rate_hz == 51200.0
    assert np.array_equal(back.channels["force"].astype(np.float32), rec.channels["force"])
    assert len(back.segments) == 2
    assert elapsed < 5.0, f"reading 1e6 rows took {elapsed:.1f} s"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-1, 9), st.integers(1, 5)), min_size=1, max_size=12))
def test_labels_to_segments_and_back(runs):
    # Distinct non-rest labels, runs of random lengths, rests anywhere.
    seen, labels = set(), []
    for label, length in runs:
        if label >= 0 and label in seen:
            label = -1
        if label >= 0:
            seen.add(label)
        labels += [label] * length
    segs = segments_from_labels(labels, "x.csv")
    assert segs[0].first == 0 and segs[-1].last == len(labels) - 1
    assert all(a.last + 1 == b.first for a, b in zip(segs, segs[1:]))
    assert all((s.kind == "rest") == (s.index == -1) for s in segs)
    assert labels_from_segments(segs, len(labels)).tolist() == labels
