import h5py
import numpy as np
import pytest
import scipy.io

from identify.csvfile import write_csv
from identify.errors import RecordingError
from identify.load import load_recording
from identify.matfile import mat_channel_map, write_mat
from identify.quality import clipped_fraction
from identify.recording import Recording, Segment
from identify.runfile import write_run

FS = 1000.0


def synthetic(n=2000, clip=None, seed=2):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    force = 10 * np.sin(2 * np.pi * 9 * t) + 0.05 * rng.standard_normal(n)
    if clip is not None:
        force = np.clip(force, -clip, clip)
    return Recording(source="synthetic", sample_rate_hz=FS,
                     channels={"force": force,
                               "displacement": 1e-3 * np.sin(2 * np.pi * 9 * t - 0.4)
                               + 1e-6 * rng.standard_normal(n)},
                     segments=[Segment(1, "unknown", 0, 999), Segment(-1, "rest", 1000, n - 1)],
                     arm_length_m=0.1)


def expect_error(path, *words, **kw):
    with pytest.raises(RecordingError) as err:
        load_recording(path, **kw)
    msg = str(err.value)
    assert path.name in msg
    problem = err.value.problem  # the path itself may contain any word, msg
    for w in words:
        assert w in problem, msg
    assert "\n" not in msg
    return msg


def csv(path, text):
    path.write_text(text)
    return path


def rows(header, cols, meta=("sample_rate_hz: 1000",)):
    lines = [f"# {m}" for m in meta] + [header] + [",".join(repr(float(v)) for v in r) for r in zip(*cols)]
    return "\n".join(lines) + "\n"


def test_the_same_recording_loads_from_every_format(tmp_path):
    rec = synthetic()
    write_csv(rec, tmp_path / "r.csv")
    write_mat(rec, tmp_path / "r.mat")
    write_run(tmp_path / "r.h5", rec)
    a = load_recording(tmp_path / "r.csv")
    b = load_recording(tmp_path / "r.mat", channel_map=mat_channel_map(rec))
    c = load_recording(tmp_path / "r.h5")
    for other in (b, c):
        assert other.sample_rate_hz == a.sample_rate_hz and other.arm_length_m == 0.1
        assert [(s.first, s.last, s.kind) for s in other.segments] == [(s.first, s.last, s.kind) for s in a.segments]
        for q in a.channels:
            np.testing.assert_allclose(other.channels[q], a.channels[q], rtol=1e-8)
    assert a.clipped == {} and b.clipped == {} and c.clipped == {}


def test_missing_empty_and_unknown_files(tmp_path):
    expect_error(tmp_path / "nowhere.csv", "not found")
    expect_error(csv(tmp_path / "empty.csv", ""), "empty")
    expect_error(csv(tmp_path / "blank.csv", "\n\n"), "empty")
    expect_error(csv(tmp_path / "meta.csv", "# arm_length_m: 0.1\n"), "only metadata")
    expect_error(csv(tmp_path / "head.csv", "time [s],force [N],displacement [m]\n"), "header only")
    expect_error(csv(tmp_path / "rec.xlsx", "x"), "unknown file type", ".csv", ".h5", ".mat")
    expect_error(csv(tmp_path / "fake.h5", "time [s],force [N]\n0,1\n"), "not an HDF5 file")
    expect_error(csv(tmp_path / "fake.mat", "time [s],force [N]\n0,1\n"), "force=V1[N]")
    with pytest.raises(RecordingError, match=r"fake2\.mat: not a readable MAT file"):
        load_recording(csv(tmp_path / "fake2.mat", "time [s],force [N]\n0,1\n"), channel_map="force=V1[N]")


def test_missing_channels(tmp_path):
    n = 40
    t = np.arange(n) / FS
    s = np.sin(t * 300)
    expect_error(csv(tmp_path / "noforce.csv", rows("time [s],displacement [m]", [t, s])),
                 "needs a force or moment column")
    expect_error(csv(tmp_path / "nomotion.csv", rows("time [s],force [N]", [t, s])),
                 "no motion channel", "displacement/angle", "velocity/angular_velocity",
                 "acceleration/angular_acceleration")
    # moment and an angle are enough
    rec = load_recording(csv(tmp_path / "rot.csv", rows("time [s],moment [N*m],angle [mrad]", [t, s, s])))
    assert set(rec.channels) == {"moment", "angle"}


def test_non_finite_values_name_channel_and_sample(tmp_path):
    n = 40
    t = np.arange(n) / FS
    x = np.sin(t * 300)
    bad = x.copy()
    bad[17] = np.nan
    msg = expect_error(csv(tmp_path / "nan.csv", rows("time [s],force [N],displacement [m]", [t, x, bad])),
                       "'displacement'", "NaN", "sample 17")
    bad[17] = np.inf
    expect_error(csv(tmp_path / "inf.csv", rows("time [s],force [N],displacement [m]", [t, bad, x])),
                 "'force'", "infinite", "sample 17")
    assert "force" not in msg.split("'displacement'")[0].split(":")[-1]


def test_unequal_lengths_and_too_few_samples(tmp_path):
    p = tmp_path / "uneq.mat"
    scipy.io.savemat(p, {"F": np.ones(100), "X": np.ones(99)})
    expect_error(p, "unequal length", "force=F (100)", "displacement=X (99)",
                 channel_map="force=F[N],displacement=X[m]", sample_rate_hz=100.0)
    n = 15
    t = np.arange(n) / FS
    expect_error(csv(tmp_path / "short.csv", rows("time [s],force [N],displacement [m]",
                                                 [t, np.sin(t * 99), np.cos(t * 99)])),
                 "too few samples", "15", "16")
    n = 16
    t = np.arange(n) / FS
    assert load_recording(csv(tmp_path / "ok.csv", rows("time [s],force [N],displacement [m]",
                                                       [t, np.sin(t * 99), np.cos(t * 99)]))).n_samples == 16


def test_constant_channel_is_a_dead_sensor(tmp_path):
    n = 40
    t = np.arange(n) / FS
    expect_error(csv(tmp_path / "dead.csv", rows("time [s],force [N],displacement [m]",
                                                [t, np.sin(t * 300), np.zeros(n)])),
                 "'displacement'", "constant")


def test_clipping(tmp_path):
    clean = synthetic()
    assert clipped_fraction(clean.channels["force"]) == 0.0

    heavy = synthetic(clip=9.0)   # 90 % of the peak
    expected = 1 - 2 * np.arcsin(0.9) / np.pi
    assert clipped_fraction(heavy.channels["force"]) == pytest.approx(expected, abs=0.02)
    write_csv(heavy, tmp_path / "clipped.csv")
    msg = expect_error(tmp_path / "clipped.csv", "channel 'force' is clipped", "% of samples sit at the ADC limits")
    assert f"{100 * clipped_fraction(heavy.channels['force']):.1f} %" in msg

    light = synthetic()
    f = light.channels["force"]
    f[100:105] = f.max()          # one short flat top: 0.25 % of samples
    write_csv(light, tmp_path / "light.csv")
    rec = load_recording(tmp_path / "light.csv")
    assert rec.clipped == {"force": pytest.approx(5 / f.size)}


def test_flat_tops_shorter_than_three_are_not_clipping():
    x = np.sin(np.linspace(0, 20, 1000))
    x[10:12] = 2.0
    assert clipped_fraction(x) == 0.0
    x[10:13] = 2.0
    assert clipped_fraction(x) == pytest.approx(3 / 1000)
    y = np.r_[np.full(4, -1.0), x]
    assert clipped_fraction(y) == pytest.approx(7 / 1004)


def test_arm_length(tmp_path):
    rec = synthetic()
    write_csv(rec, tmp_path / "arm.csv")
    assert load_recording(tmp_path / "arm.csv").arm_length_m == 0.1
    assert load_recording(tmp_path / "arm.csv", arm_length_m=0.25).arm_length_m == 0.25
    expect_error(tmp_path / "arm.csv", "arm length", "> 0", arm_length_m=0.0)
    expect_error(tmp_path / "arm.csv", "arm length", arm_length_m=-1.0)
    text = (tmp_path / "arm.csv").read_text().replace("arm_length_m: 0.1", "arm_length_m: -0.1")
    expect_error(csv(tmp_path / "negarm.csv", text), "arm length")


def test_options_that_do_not_apply(tmp_path):
    rec = synthetic()
    write_csv(rec, tmp_path / "o.csv")
    write_run(tmp_path / "o.h5", rec)
    expect_error(tmp_path / "o.csv", "channel map", channel_map="force=V1[N]")
    expect_error(tmp_path / "o.csv", "run", run="run001")
    expect_error(tmp_path / "o.csv", "disagrees", sample_rate_hz=999.0)
    expect_error(tmp_path / "o.h5", "disagrees", sample_rate_hz=999.0)
    assert load_recording(tmp_path / "o.h5", run="run001").n_samples == 2000


def test_crashed_run_file_loads_as_incomplete(tmp_path):
    rec = synthetic()
    p = tmp_path / "crash.h5"
    write_run(p, rec, complete=False)
    with h5py.File(p, "r+") as f:
        d = f["runs/run001/channels/force"]
        d.resize((1500,))
    loaded = load_recording(p)
    assert loaded.complete is False and loaded.n_samples == 1500
    assert loaded.segments[-1].last == 1499
