from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from identify.errors import RecordingError
from identify.matfile import mat_channel_map, parse_channel_map, read_mat, write_mat
from identify.recording import Recording, Segment

FS = 1000.0
DATASETS = Path("/work/shared/datasets")


def synthetic(n=2000):
    rng = np.random.default_rng(3)
    t = np.arange(n) / FS
    return Recording(
        source="synthetic", sample_rate_hz=FS,
        channels={"force": np.sin(2 * np.pi * 7 * t) + 0.01 * rng.standard_normal(n),
                  "displacement": 1e-3 * np.cos(2 * np.pi * 7 * t),
                  "angular_velocity": 0.1 * rng.standard_normal(n)},
        segments=[Segment(4, "unknown", 0, 799), Segment(-1, "rest", 800, 999),
                  Segment(1, "unknown", 1000, n - 1)],
        arm_length_m=0.12, start_time_s=1.5)


def test_round_trip_through_write_mat(tmp_path):
    rec = synthetic()
    p = tmp_path / "rec.mat"
    write_mat(rec, p)
    cmap = mat_channel_map(rec)
    assert cmap == ("time=time[s],force=force[N],displacement=displacement[m],"
                    "angular_velocity=angular_velocity[rad/s],segment=segment")
    back = read_mat(p, cmap)
    assert back.sample_rate_hz == FS and back.arm_length_m == 0.12
    assert back.start_time_s == pytest.approx(1.5, abs=1e-12)
    for q, x in rec.channels.items():
        np.testing.assert_array_equal(back.channels[q], x)
    assert [(s.index, s.kind, s.first, s.last) for s in back.segments] == \
        [(s.index, s.kind, s.first, s.last) for s in rec.segments]
    # Without time= the file's sample_rate_hz scalar is used.
    assert read_mat(p, "force=force[N],displacement=displacement[m]").sample_rate_hz == FS


def test_scale_units_and_vector_orientation(tmp_path):
    n = 100
    vir = np.linspace(-1, 1, n)
    qm = np.linspace(0, 5, n)
    p = tmp_path / "emps_like.mat"
    scipy.io.savemat(p, {"t": (np.arange(n) / 1000.0 * 1e3)[:, None],  # ms, column
                         "vir": vir[None, :],                          # row vector
                         "qm": qm})
    rec = read_mat(p, "time=t[ms], force=vir*35.15[N], displacement=qm[mm]")
    assert rec.sample_rate_hz == pytest.approx(1000.0, rel=1e-12)
    np.testing.assert_allclose(rec.channels["force"], 35.15 * vir, rtol=1e-15)
    np.testing.assert_allclose(rec.channels["displacement"], qm * 1e-3, rtol=1e-15)
    rec = read_mat(p, "force=vir*2e1[kN],acceleration=qm[g]", sample_rate_hz=250.0)
    np.testing.assert_allclose(rec.channels["force"], 2e4 * vir)
    np.testing.assert_allclose(rec.channels["acceleration"], 9.80665 * qm)
    assert rec.sample_rate_hz == 250.0


def test_struct_fields(tmp_path):
    p = tmp_path / "s.mat"
    scipy.io.savemat(p, {"data": {"f": np.arange(20.0), "x": np.ones(20)}})
    rec = read_mat(p, "force=data.f[N],displacement=data.x[m]", sample_rate_hz=10.0)
    np.testing.assert_array_equal(rec.channels["force"], np.arange(20.0))


def _v73(path, variables):
    """A MATLAB v7.3 file: 512-byte header, then HDF5 with column-major arrays."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            d = f.create_dataset(name, data=np.asarray(value, dtype=float).T)
            d.attrs["MATLAB_class"] = np.bytes_(b"double")
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 .")


def test_v73_hdf5_mat_files(tmp_path):
    p = tmp_path / "v73.mat"
    n = 64
    _v73(p, {"t": (np.arange(n) / 200.0)[:, None], "F": np.arange(n)[:, None] * 1.0,
             "X": np.sin(np.arange(n))[None, :], "M": np.ones((n, 2))})
    rec = read_mat(p, "time=t[s],force=F[N],displacement=X[um]")
    assert rec.sample_rate_hz == pytest.approx(200.0, rel=1e-12)
    np.testing.assert_array_equal(rec.channels["force"], np.arange(n))
    np.testing.assert_allclose(rec.channels["displacement"], 1e-6 * np.sin(np.arange(n)))
    with pytest.raises(RecordingError, match=r"v73\.mat.*'M' is a 2x64 array"):
        read_mat(p, "time=t[s],force=M[N]")
    msg = expect_error(p, "time=t[s],force=V9[N]", "no variable 'V9'")
    assert msg.endswith("the file holds F, M, X, t")


def expect_error(path, cmap, *words, **kw):
    with pytest.raises(RecordingError) as err:
        read_mat(path, cmap, **kw)
    msg = str(err.value)
    assert Path(path).name in msg
    problem = err.value.problem  # the path itself may contain any word
    for w in words:
        assert w in problem, msg
    return msg


def test_bad_inputs(tmp_path):
    p = tmp_path / "bad.mat"
    n = 50
    scipy.io.savemat(p, {"V1": np.ones(n), "V2": np.zeros((1, n)), "V3": np.ones(n - 1),
                         "A": np.ones((n, 3)), "name": "text", "t": np.arange(n) / 10.0,
                         "tj": np.r_[0.0, 0.1, 0.25, np.arange(3, n) / 10.0]})
    expect_error(p, "force=V9[N],displacement=V2[m]", "no variable 'V9'", "V1", "V2", "V3", "A", "name")
    expect_error(p, "force=A[N],displacement=V2[m]", "'A'", "50x3", "vector")
    expect_error(p, "force=name[N],displacement=V2[m]", "'name'", "not numbers")
    expect_error(p, "force=V1[N],displacement=V3[m]", "unequal length", "force=V1 (50)", "displacement=V3 (49)")
    expect_error(p, "force=V1[N],displacement=V2[m]", "no sample rate", "time=")
    expect_error(p, "force=V1[V],displacement=V2[m]", "'force'", "'V'", "kN")
    expect_error(p, "force=V1,displacement=V2[m]", "force=V1", "unit")
    expect_error(p, "force:V1[N]", "force:V1", "quantity=VAR[unit]")
    expect_error(p, "pressure=V1[Pa]", "unknown quantity", "pressure")
    expect_error(p, "force=V1[N],force=V2[N]", "twice")
    expect_error(p, "time=t[s],force=V1[N],displacement=V2[m]", "disagrees", sample_rate_hz=11.0)
    expect_error(p, "time=tj[s],force=V1[N],displacement=V2[m]", "not uniform", "sample 2")
    expect_error(p, "", "empty")


def test_parse_channel_map():
    e = parse_channel_map("time=t[s], force=vir*35.15[N] ,displacement=qm[m],segment=seg")
    assert [(x.column, x.variable, x.scale, x.unit) for x in e] == [
        ("time", "t", 1.0, "s"), ("force", "vir", 35.15, "N"), ("displacement", "qm", 1.0, "m"),
        ("segment", "seg", 1.0, None)]


@pytest.mark.skipif(not (DATASETS / "emps" / "DATA_EMPS.mat").exists(), reason="shared datasets absent")
def test_real_emps_and_silverbox_files():
    emps = read_mat(DATASETS / "emps" / "DATA_EMPS.mat", "time=t[s],force=vir*35.15[N],displacement=qm[m]")
    raw = scipy.io.loadmat(DATASETS / "emps" / "DATA_EMPS.mat")
    assert emps.n_samples == 24841
    assert emps.sample_rate_hz == pytest.approx(1000.0, rel=1e-6)
    np.testing.assert_allclose(emps.channels["force"], 35.15 * raw["vir"].ravel())
    sb = read_mat(DATASETS / "silverbox" / "SNLS80mV.mat", "force=V1[N],displacement=V2[m]",
                  sample_rate_hz=1e7 / 2 ** 14)
    assert sb.n_samples == 131072 and set(sb.channels) == {"force", "displacement"}
