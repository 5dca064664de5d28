"""Bad input: one line on stderr naming the file and the problem, exit
status 2, never a traceback, never an output file."""

import json
import subprocess
import sys

import numpy as np
import pytest

from identify.csvfile import write_csv
from identify.hinge import paper_hinge
from identify.synthetic import make_stepped_sine

HEADER = "time [s],force [N],displacement [m],acceleration [m/s^2]"


def run_identify(*args):
    return subprocess.run([sys.executable, "-m", "identify", *map(str, args)],
                          capture_output=True, text=True)


def good_rows(n=400, fs=2000.0, f=20.0):
    t = np.arange(n) / fs
    x = 1e-3 * np.sin(2 * np.pi * f * t)
    return t, 5 * np.sin(2 * np.pi * f * t + 0.3), x, -(2 * np.pi * f) ** 2 * x


def csv_text(t, F, x, a, header=HEADER):
    rows = "\n".join(f"{ti:.6f},{Fi:.6e},{xi:.6e},{ai:.6e}" for ti, Fi, xi, ai in zip(t, F, x, a))
    return f"# arm_length_m: 0.1\n{header}\n{rows}\n"


def bad_files(tmp_path):
    t, F, x, a = good_rows()
    cases = {}
    cases["empty"] = ("empty.csv", "", "empty")
    cases["header only"] = ("header.csv", f"{HEADER}\n", "no data")
    cases["unknown column"] = ("col.csv", csv_text(t, F, x, a, HEADER.replace("force", "pressure")), "pressure")
    cases["unknown unit"] = ("unit.csv", csv_text(t, F, x, a, HEADER.replace("[N]", "[furlong]")), "furlong")
    cases["missing force"] = ("noforce.csv", "time [s],displacement [m]\n" + "\n".join(
        f"{ti},{xi}" for ti, xi in zip(t, x)) + "\n", "force")
    Fn = F.copy()
    Fn[37] = np.nan
    cases["nan"] = ("nan.csv", csv_text(t, Fn, x, a), "NaN")
    Fi = F.copy()
    Fi[12] = np.inf
    cases["inf"] = ("inf.csv", csv_text(t, Fi, x, a), "inf")
    tb = t.copy()
    tb[50] = tb[48]
    cases["time not increasing"] = ("time.csv", csv_text(tb, F, x, a), "increasing")
    ts, Fs, xs, as_ = (v[:60] for v in good_rows(f=5.0))  # 60 samples at 2 kHz: 0.15 of a 5 Hz cycle
    cases["too short"] = ("short.csv", csv_text(ts, Fs, xs, as_), "cycle")
    Fc = np.clip(F, -3.0, 3.0)
    cases["clipped"] = ("clip.csv", csv_text(t, Fc, x, a), "clipped")
    cases["not hdf5"] = ("fake.h5", "this is not an HDF5 file\n", "HDF5")
    out = {}
    for key, (name, text, word) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        out[key] = (p, word)
    return out


@pytest.mark.parametrize("case", ["empty", "header only", "unknown column", "unknown unit",
                                  "missing force", "nan", "inf", "time not increasing",
                                  "too short", "clipped", "not hdf5"])
@pytest.mark.parametrize("command", ["fit", "map"])
def test_bad_input_is_one_line_exit_2(tmp_path, case, command):
    path, word = bad_files(tmp_path)[case]
    args = [command, path] + (["--json", tmp_path / "out.json"] if command == "fit" else
                              ["--out", tmp_path / "map"])
    p = run_identify(*args)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    err = p.stderr.strip()
    assert "Traceback" not in p.stderr
    assert len(err.splitlines()) == 1, err
    assert path.name in err, err
    assert word.lower() in err.lower(), err
    assert not (tmp_path / "out.json").exists()


def test_missing_file(tmp_path):
    p = run_identify("fit", tmp_path / "nope.csv")
    assert p.returncode == 2 and "nope.csv" in p.stderr and "not found" in p.stderr


def test_clipped_and_derived_channels_warn_in_table_and_json(tmp_path):
    rec = make_stepped_sine(params=paper_hinge(), frequencies_hz=(30.0,), levels=(1.5, 3.0, 5.0),
                            sample_rate_hz=4000.0, seed=3)
    # Clip a few peaks of the force (well under the refusal threshold).
    F = rec.channels["force"]
    lim = np.sort(np.abs(F))[-int(0.004 * len(F))]
    rec.channels["force"] = np.clip(F, -lim, lim)
    path = tmp_path / "r.csv"
    write_csv(rec, path)
    out = tmp_path / "r.json"
    p = run_identify("fit", path, "--json", out, "--bootstrap", "0")
    assert p.returncode == 0, p.stderr
    assert "warning: channel 'force' is clipped" in p.stdout
    assert "warning: derived channels: velocity" in p.stdout
    d = json.loads(out.read_text())
    assert any("clipped" in w for w in d["warnings"])
    assert d["derived_channels"] == ["velocity"]
