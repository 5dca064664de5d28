"""Bad input of every kind ends with exit 2 and one line naming the file,
the member or key and what was expected: malformed run files for
``rigctl info``/``export`` and ``identify``, numbers out of range, model
files, output paths.  Commands run in-process (``main(argv)``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from identify import cli as identify_cli
from identify.csvfile import write_csv
from identify.hinge import HingeParams, paper_hinge
from identify.runfile import write_run
from rigctl import cli as rigctl_cli

from malformed import ALL_CASES, good_run, make_case, tiny_recording


def run_main(main, argv, capsys):
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


def identify(argv, capsys):
    return run_main(identify_cli.main, argv, capsys)


def rigctl(argv, capsys):
    return run_main(rigctl_cli.main, argv, capsys)


def assert_one_line(status, err, *words):
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w.lower() in lines[0].lower(), (w, lines[0])
    assert "Traceback" not in err and "internal error" not in err


def leftovers(folder: Path):
    return sorted(p.name for p in folder.rglob("*") if ".part" in p.name or ".tmp" in p.name)


# ---------------------------------------------------------------- malformed run files

@pytest.mark.parametrize("case", ALL_CASES)
def test_malformed_run_file_info_export_fit(tmp_path, capsys, case):
    path = tmp_path / "bad.h5"
    words = make_case(case, path)
    out = tmp_path / "out"
    out.mkdir()
    commands = {
        "export": ["export", path, "--csv", out / "r.csv", "--uff", out / "r.uff"],
        "fit": ["fit", path, "--bootstrap", "0", "--json", out / "fit.json"],
    }
    if case != "corrupt compressed chunk":  # info reads no samples: it describes the layout
        commands["info"] = ["info", path, "--json"]
    for name, argv in commands.items():
        status, _, err = (identify if name == "fit" else rigctl)(argv, capsys)
        assert_one_line(status, err, "bad.h5", *words)
    assert list(out.iterdir()) == []


def test_corrupt_chunk_is_described_by_info_and_refused_by_readers(tmp_path, capsys):
    path = tmp_path / "bad.h5"
    make_case("corrupt compressed chunk", path)
    status, out, _ = rigctl(["info", path], capsys)
    assert status == 0 and "force" in out
    for argv in (["map", path, "--out", tmp_path / "m"], ["explain", path]):
        status, _, err = identify(argv, capsys)
        assert_one_line(status, err, "/runs/run001/channels/force", "damaged")


@pytest.mark.parametrize("case", ["rate as text", "2-D channel", "dangling soft link",
                                  "truncated to its signature", "segments missing a field"])
def test_malformed_run_file_map_explain(tmp_path, capsys, case):
    path = tmp_path / "bad.h5"
    words = make_case(case, path)
    for argv in (["map", path, "--out", tmp_path / "m"], ["explain", path, "--json", tmp_path / "e.json"]):
        status, _, err = identify(argv, capsys)
        assert_one_line(status, err, "bad.h5", *words)
    assert not (tmp_path / "m").exists() and not (tmp_path / "e.json").exists()


def test_messages_say_what_was_expected(tmp_path, capsys):
    cases = {"rate as array": "expected a number", "scalar channel": "expected a 1-D array",
             "complex channel": "imaginary part", "runs as dataset": "expected a group",
             "segment index 1e20": "1e+20", "n_samples negative": ">= 0",
             "dangling soft link": "/nowhere/force", "format_version as text": "expected an integer"}
    for case, phrase in cases.items():
        path = tmp_path / f"{case.replace(' ', '_')}.h5"
        make_case(case, path)
        status, _, err = rigctl(["info", path], capsys)
        assert_one_line(status, err, phrase)
    # -5 consistent samples was once reported; now the count is refused.
    path = tmp_path / "n.h5"
    make_case("n_samples negative", path)
    status, out, err = rigctl(["export", path, "--csv", tmp_path / "n.csv"], capsys)
    assert_one_line(status, err, "n_samples", "-5")


# ---------------------------------------------------------------- numbers out of range

def _run_with(tmp_path, edit=None, **kw):
    path = good_run(tmp_path / "r.h5", **kw)
    if edit:
        with h5py.File(path, "r+") as f:
            edit(f["runs/run001"])
    return path


@pytest.mark.parametrize("value", [math.inf, 1e308, -0.1, 0.0])
def test_arm_length_out_of_range(tmp_path, capsys, value):
    path = tmp_path / "r.csv"
    write_csv(tiny_recording(), path)
    for cmd in (["fit", path, "--bootstrap", "0"], ["map", path, "--out", tmp_path / "m"]):
        status, _, err = identify(cmd + ["--arm-length", value], capsys)
        assert_one_line(status, err, "arm length", "r.csv")
        assert "too short" not in err


def test_arm_length_in_file_out_of_range(tmp_path, capsys):
    path = tmp_path / "r.csv"
    text_rec = tiny_recording()
    text_rec.arm_length_m = 1e308
    write_csv(text_rec, path)
    status, _, err = identify(["map", path, "--out", tmp_path / "m"], capsys)
    assert_one_line(status, err, "arm length", "1e+308")


@pytest.mark.parametrize("scale,word", [(1e308, "large"), (1e-300, "small")])
def test_signal_magnitude(tmp_path, capsys, scale, word):
    rec = tiny_recording()
    if scale > 1:
        rec.channels["force"][100] = scale          # one corrupt sample
    else:
        rec.channels = {k: v * scale for k, v in rec.channels.items()}
    path = tmp_path / "r.h5"
    write_run(path, rec)
    for argv in (["fit", path, "--bootstrap", "0"], ["explain", path], ["map", path, "--out", tmp_path / "m"]):
        status, _, err = identify(argv, capsys)
        assert_one_line(status, err, "r.h5", word)


def test_int16_channel_is_read(tmp_path, capsys):
    rec = tiny_recording()
    path = tmp_path / "r.h5"
    write_run(path, rec)
    with h5py.File(path, "r+") as f:
        ch = f["runs/run001/channels"]
        x = ch["force"][()]
        attrs = dict(ch["force"].attrs)
        del ch["force"]
        d = ch.create_dataset("force", data=np.round(x * 1000).astype(np.int16))
        d.attrs.update(attrs)
        d.attrs["units"] = "mN"
    for argv in (["fit", path, "--bootstrap", "0"], ["explain", path]):
        status, out, err = identify(argv, capsys)
        assert status in (0, 2), err
        assert "internal error" not in err and len(err.strip().splitlines()) <= 1


def _nyquist_csv(tmp_path):
    """A CSV recording forced at the Nyquist frequency (nothing to fit)."""
    from identify.recording import Recording
    fs, n = 2000.0, 1200
    t = np.arange(n) / fs
    rng = np.random.default_rng(0)
    rec = Recording("x", fs, {"force": np.cos(np.pi * fs * t + 0.3) + 0.01 * rng.standard_normal(n),
                              "displacement": 1e-3 * np.cos(np.pi * fs * t) + 1e-6 * rng.standard_normal(n)},
                    arm_length_m=0.1)
    path = tmp_path / "nyq.csv"
    write_csv(rec, path)
    return path


def test_nyquist_forcing(tmp_path, capsys):
    path = _nyquist_csv(tmp_path)
    status, _, err = identify(["fit", path, "--bootstrap", "0"], capsys)
    assert_one_line(status, err, "nyq.csv")
    for argv in (["map", path, "--out", tmp_path / "m"], ["explain", path]):
        status, _, err = identify(argv, capsys)
        assert status in (0, 2) and "internal error" not in err, err


@pytest.mark.parametrize("argv,word", [(["--seed", "-5"], "--seed"), (["--bootstrap", "-1"], "--bootstrap")])
def test_fit_options_out_of_range(tmp_path, capsys, argv, word):
    path = tmp_path / "r.csv"
    write_csv(tiny_recording(), path)
    status, _, err = identify(["fit", path] + argv, capsys)
    assert_one_line(status, err, word)


def test_segment_label_too_large_for_an_integer(tmp_path, capsys):
    path = tmp_path / "r.csv"
    write_csv(tiny_recording(), path)
    lines = path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("time"))
    lines[k + 5] = ",".join(lines[k + 5].split(",")[:-1] + ["1e20"])
    path.write_text("\n".join(lines) + "\n")
    status, _, err = identify(["fit", path, "--bootstrap", "0"], capsys)
    assert_one_line(status, err, "segment label", "1e+20")
    assert "-9223372036854775808" not in err


def test_complex_channel_is_refused_not_cut(tmp_path, capsys):
    path = tmp_path / "c.h5"
    make_case("complex channel", path)
    status, _, err = identify(["fit", path], capsys)
    assert_one_line(status, err, "complex")


# ---------------------------------------------------------------- model files

def _small_stepped_sine():
    from identify.synthetic import SensorChain, make_stepped_sine
    return make_stepped_sine(params=paper_hinge(), frequencies_hz=(10.0, 30.0), levels=(0.8, 3.4),
                             sample_rate_hz=2500.0, chain=SensorChain(noise_frac=0.01),
                             min_duration_s=0.5, settle_s=0.1, rest_s=0.1, seed=3)


@pytest.fixture(scope="module")
def small_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("small") / "small.csv"
    write_csv(_small_stepped_sine(), path)
    return path


def _hinge_model(**kw):
    p = dict(paper_hinge().as_dict())
    p.update(kw)
    return {"model": "hinge_eq3", "parameters": p}


@pytest.mark.parametrize("model,words", [
    (_hinge_model(s1=0.02, s2=-0.005), ["s1 < s2"]),
    (_hinge_model(K1=float("nan")), ["K1", "finite"]),
    (_hinge_model(C1="x"), ["C1", "number"]),
    (_hinge_model(J=None), ["J", "number"]),
    ({"terms": ["inertia", "freeplay"], "parameters": {"J": 1e-4},
      "nonlinear_parameters": {"freeplay": [0.02, -0.01]}}, ["freeplay", "s1 < s2"]),
])
def test_bad_model_files(tmp_path, capsys, small_csv, model, words):
    m = tmp_path / "m.json"
    m.write_text(json.dumps(model))  # NaN is written as the JSON extension NaN
    for extra in ([], ["--fixed"]):
        status, _, err = identify(["explain", small_csv, "--baseline", m] + extra, capsys)
        assert_one_line(status, err, "m.json", *words)


def test_own_model_files_are_accepted(tmp_path, capsys, small_csv):
    status, _, err = identify(["fit", small_csv, "--bootstrap", "0", "--model-out", tmp_path / "m.json"],
                              capsys)
    assert status == 0, err
    status, _, err = identify(["explain", small_csv, "--json", tmp_path / "e.json"], capsys)
    assert status == 0, err
    for m, extra in ((tmp_path / "m.json", []), (tmp_path / "e.json", ["--fixed"])):
        status, _, err = identify(["explain", small_csv, "--baseline", m] + extra, capsys)
        assert status == 0, err


# ---------------------------------------------------------------- friction estimated below 0

def test_negative_friction_estimate_is_reported_not_raised():
    from identify.fit import fit_recording
    from identify.hinge import restoring_force
    from identify.recording import Recording, Segment

    # A hinge without friction, noisy force: seed 3 gives a slightly negative Fc estimate.
    fs, n, f = 2000.0, 2400, 20.0
    p = paper_hinge().replace(Fc=0.0)
    t = np.arange(n) / fs
    x = 0.03 * np.sin(2 * np.pi * f * t)
    q = x / 0.1
    qd = np.gradient(q, 1 / fs)
    qdd = np.gradient(qd, 1 / fs)
    F = (p.J * qdd + restoring_force(p, q, qd)) / 0.1
    estimates = []
    for seed in range(3, 7):
        rng = np.random.default_rng(seed)
        noisy = F + 0.01 * rng.standard_normal(n) + 2.0 * np.random.default_rng(seed + 10).standard_normal(n)
        rec = Recording("x", fs, {"force": noisy, "displacement": x,
                                  "acceleration": np.gradient(np.gradient(x, 1 / fs), 1 / fs)},
                        segments=[Segment(0, "sine", 0, n - 1, frequency_hz=f)], arm_length_m=0.1)
        rep = fit_recording(rec, n_boot=5, seed=seed)
        fc = rep.per_frequency[0].params["Fc"]
        estimates.append(fc)
        if fc < 0:
            assert any("below 0" in w for w in rep.warnings)
            assert rep.per_frequency[0].hinge().Fc == 0.0
    assert min(estimates) < 0 < max(estimates)  # noise scatters the estimate around the true 0
    assert all(abs(e) < 0.1 for e in estimates)  # N*m: small against the paper's 0.2


def test_hinge_params_from_fit_clips_only_friction():
    d = dict(paper_hinge().as_dict(), Fc=-0.004)
    assert HingeParams.from_fit(d).Fc == 0.0
    with pytest.raises(ValueError):
        HingeParams.from_dict(d)
    with pytest.raises(ValueError, match="s1 < s2"):
        HingeParams.from_fit(dict(d, s1=0.1, s2=0.0))


# ---------------------------------------------------------------- incomplete runs

def _crashed_run(tmp_path):
    path = tmp_path / "crashed.h5"
    write_run(path, tiny_recording(n=1600), complete=False)
    return path


def test_every_reader_warns_about_an_incomplete_run(tmp_path, capsys):
    path = _crashed_run(tmp_path)
    status, out, err = identify(["fit", path, "--bootstrap", "0", "--json", tmp_path / "f.json"], capsys)
    assert status == 0, err
    assert "INCOMPLETE" in out
    d = json.loads((tmp_path / "f.json").read_text())
    assert d["complete"] is False and any("INCOMPLETE" in w for w in d["warnings"])

    status, out, err = identify(["map", path, "--out", tmp_path / "m"], capsys)
    assert status == 0, err
    assert "INCOMPLETE" in out

    status, out, err = identify(["explain", path, "--json", tmp_path / "e.json"], capsys)
    if status == 0:
        d = json.loads((tmp_path / "e.json").read_text())
        assert d["complete"] is False and any("INCOMPLETE" in w for w in d["warnings"])
        assert "INCOMPLETE" in out
    else:
        assert_one_line(status, err, "crashed.h5")

    status, out, err = rigctl(["export", path, "--csv", tmp_path / "x.csv"], capsys)
    assert status == 0, err
    assert "INCOMPLETE" in out and f"rigctl recover {path}" in out
    # The CSV copy stays marked incomplete, and identify warns about it too.
    assert "# complete: false" in (tmp_path / "x.csv").read_text()
    status, out, err = identify(["fit", tmp_path / "x.csv", "--bootstrap", "0"], capsys)
    assert status == 0 and "INCOMPLETE" in out, err

    status, out, err = rigctl(["info", path], capsys)
    assert status == 0 and f"rigctl recover {path}" in out
    status, out, err = rigctl(["info", path, "--json"], capsys)
    d = json.loads(out)
    assert d["state"] == "open-or-crashed" and "rigctl recover" in d["hint"]


def test_complete_run_has_no_warning(tmp_path, capsys):
    path = good_run(tmp_path / "ok.h5")
    status, out, err = rigctl(["export", path, "--csv", tmp_path / "x.csv"], capsys)
    assert status == 0 and "warning" not in out
    status, out, err = rigctl(["info", path, "--json"], capsys)
    assert "hint" not in json.loads(out)


@pytest.mark.parametrize("case", ALL_CASES)
def test_malformed_run_file_monitor_once(tmp_path, capsys, case):
    path = tmp_path / "bad.h5"
    words = make_case(case, path)
    status, _, err = rigctl(["monitor", path, "--once", tmp_path / "frame.png"], capsys)
    assert_one_line(status, err, "bad.h5", *words)
    assert not (tmp_path / "frame.png").exists() and leftovers(tmp_path) == []


# ---------------------------------------------------------------- MAT files

def test_damaged_and_complex_mat_files(tmp_path, capsys):
    import scipy.io

    from test_matfile import _v73

    n = 400
    t = np.arange(n) / 200.0
    good = {"t": t[:, None], "F": np.sin(2 * np.pi * 5 * t)[:, None],
            "x": np.cos(2 * np.pi * 5 * t)[:, None]}
    cmap = "time=t[s],force=F[N],displacement=x[m]"
    p = tmp_path / "v73.mat"
    _v73(p, good)
    for size in (520, 1024, p.stat().st_size // 2):
        cut = tmp_path / f"cut{size}.mat"
        cut.write_bytes(p.read_bytes()[:size])
        status, _, err = identify(["fit", cut, "--channels", cmap], capsys)
        assert_one_line(status, err, cut.name)
    c = tmp_path / "c73.mat"
    _v73(c, good)
    with h5py.File(c, "r+") as f:  # MATLAB stores a complex double as a (real, imag) compound
        z = np.zeros((1, n), [("real", "<f8"), ("imag", "<f8")])
        z["real"] = good["F"].T
        del f["F"]
        f.create_dataset("F", data=z).attrs["MATLAB_class"] = np.bytes_(b"double")
    status, _, err = identify(["fit", c, "--channels", cmap], capsys)
    assert_one_line(status, err, "c73.mat", "'F'", "complex")
    v5 = tmp_path / "c5.mat"
    scipy.io.savemat(v5, {"t": t, "F": good["F"][:, 0] + 1j, "x": good["x"][:, 0]})
    status, _, err = identify(["fit", v5, "--channels", cmap], capsys)
    assert_one_line(status, err, "c5.mat", "complex")


def test_no_runtime_warning_lines_before_the_message(tmp_path):
    """Forcing at the Nyquist frequency makes numpy warn deep in the
    analysis; a real process must still print only its one line."""
    path = _nyquist_csv(tmp_path)
    for argv, status in ((["fit", path, "--bootstrap", "0"], 2), (["explain", path], None)):
        p = subprocess.run([sys.executable, "-W", "always", "-m", "identify", *map(str, argv)],
                           capture_output=True, text=True, timeout=120)
        assert "Warning" not in p.stderr, p.stderr
        if status == 2 or p.returncode == 2:
            assert_one_line(p.returncode, p.stderr, "nyq.csv")
        else:
            assert p.returncode == 0 and p.stderr == "", p.stderr
