"""The Table 1 test: the fit recovers the per-frequency hinge of the paper
from a simulated stepped-sine recording, whatever the file format and with
a displacement-only or acceleration-only sensor set."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import subset
from identify.csvfile import write_csv
from identify.fit import fit_recording
from identify.hinge import PARAMETER_NAMES
from identify.load import load_recording
from identify.matfile import mat_channel_map, write_mat
from identify.runfile import write_run
from tolerances import check_report

N_BOOT = 8


@pytest.fixture(scope="module")
def full_report(paper_recording):
    return fit_recording(paper_recording, n_boot=N_BOOT)


def test_full_sensor_set_recovers_table1(full_report):
    check_report(full_report)
    assert full_report.derived == ["velocity"]
    assert all(r.nrmse < 0.03 for r in full_report.per_frequency)


def test_average_row_is_mean_of_frequency_rows(full_report):
    for k in PARAMETER_NAMES:
        assert full_report.average[k] == pytest.approx(
            np.mean([r.params[k] for r in full_report.per_frequency]))


def test_every_row_has_stderr_and_interval(full_report):
    for r in full_report.per_frequency + [full_report.all_sine]:
        for k in PARAMETER_NAMES:
            assert r.stderr[k] > 0
            lo, hi = r.ci95[k]
            assert lo <= hi


def test_displacement_only(paper_recording):
    rec = subset(paper_recording, {"force", "displacement"})
    rep = fit_recording(rec, n_boot=0)
    check_report(rep)
    assert set(rep.derived) == {"velocity", "acceleration"}
    assert any("derived" in w for w in rep.warnings)


def test_acceleration_only_fixes_everything_but_absolute_position(paper_recording):
    rec = subset(paper_recording, {"force", "acceleration"})
    rep = fit_recording(rec, n_boot=0)
    check_report(rep, absolute_position=False)
    assert not rep.position_absolute
    assert any("relative" in w and "s2 - s1" in w for w in rep.warnings)


@pytest.mark.parametrize("fmt", ["csv", "h5", "mat"])
def test_same_result_from_every_format(paper_recording, full_report, tmp_path, fmt):
    path = tmp_path / f"rec.{fmt}"
    cmap = None
    if fmt == "csv":
        write_csv(paper_recording, path)
    elif fmt == "h5":
        write_run(path, paper_recording)
    else:
        write_mat(paper_recording, path)
        cmap = mat_channel_map(paper_recording)
    rec = load_recording(path, channel_map=cmap)
    rep = fit_recording(rec, n_boot=0)
    check_report(rep)
    for a, b in zip(rep.per_frequency, full_report.per_frequency):
        for k in ("K1", "K2", "K3", "Fc", "C1"):
            assert a.params[k] == pytest.approx(b.params[k], rel=2e-3), (fmt, k)


def test_units_mm_kN_g_match_si(paper_recording, tmp_path):
    """The same recording written in mm, kN and g gives the same hinge."""
    si = tmp_path / "si.csv"
    odd = tmp_path / "odd.csv"
    write_csv(paper_recording, si)
    lines = si.read_text().splitlines()
    hdr_i = next(i for i, l in enumerate(lines) if not l.startswith("#"))
    cols = lines[hdr_i].split(",")
    scale = {"force [N]": ("force [kN]", 1e-3), "displacement [m]": ("displacement [mm]", 1e3),
             "acceleration [m/s^2]": ("acceleration [g]", 1 / 9.80665)}
    factors = [scale.get(c, (c, 1.0))[1] for c in cols]
    out = lines[:hdr_i] + [",".join(scale.get(c, (c, 1.0))[0] for c in cols)]
    data = np.loadtxt(si, delimiter=",", comments="#", skiprows=hdr_i + 1)
    data = data * np.array(factors)
    body = "\n".join(",".join(f"{v:.10g}" if j != len(cols) - 1 else str(int(v)) for j, v in enumerate(row))
                     for row in data)
    odd.write_text("\n".join(out) + "\n" + body + "\n")
    a = fit_recording(load_recording(si), n_boot=0)
    b = fit_recording(load_recording(odd), n_boot=0)
    for ra, rb in zip(a.per_frequency, b.per_frequency):
        for k in PARAMETER_NAMES:
            assert rb.params[k] == pytest.approx(ra.params[k], rel=1e-4, abs=1e-9), k


def test_translational_units_without_arm_length(paper_recording):
    from dataclasses import replace
    rec = replace(paper_recording, arm_length_m=None)
    rep = fit_recording(rec, n_boot=0)
    assert not rep.rotational and rep.units["K1"] == "N/m" and rep.units["Fc"] == "N"
    L = paper_recording.arm_length_m
    rot = fit_recording(paper_recording, n_boot=0)
    # Tip stiffness K/L^2, tip friction Fc/L, tip gap s*L.
    r, t = rot.per_frequency[2].params, rep.per_frequency[2].params
    assert t["K3"] == pytest.approx(r["K3"] / L ** 2, rel=1e-3)
    assert t["Fc"] == pytest.approx(r["Fc"] / L, rel=1e-3)
    assert t["s2"] == pytest.approx(r["s2"] * L, rel=1e-3)


def test_cli_fit_writes_table_and_json(paper_recording, tmp_path):
    path = tmp_path / "rec.h5"
    write_run(path, paper_recording)
    out = tmp_path / "fit.json"
    p = subprocess.run([sys.executable, "-m", "identify", "fit", str(path), "--json", str(out),
                        "--bootstrap", "4"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "Average" in p.stdout and "K1, N*m/rad" in p.stdout
    d = json.loads(out.read_text())
    assert d["units"]["K1"] == "N*m/rad" and d["units"]["J"] == "kg*m^2"
    assert d["derived_channels"] == ["velocity"]
    assert [round(r["frequency_hz"]) for r in d["per_frequency"]] == [5, 15, 30, 50]
    for key in ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J", "nrmse", "stderr", "segments"):
        assert key in d["per_frequency"][0]
    assert set(d["average"]) >= set(PARAMETER_NAMES)
    assert set(d["all_sine"]) >= set(PARAMETER_NAMES)
