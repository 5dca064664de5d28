"""rigctl run, end to end as a subprocess: stepped sine on the simulated rig,
streamed into a run file that identify fit turns back into Table 1."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
IDENTIFY = str(BIN / "identify")

# Table 1, average row (the simulated hinge)
TRUE = dict(K1=373.67, K2=61.22, K3=424.09, s1=-0.0048, s2=0.0194, C1=0.132, Fc=0.200, P=-0.108)


def _run(args, timeout=300, cwd=None):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)


def _fit(path, tmp_path):
    out = tmp_path / "fit.json"
    r = _run([IDENTIFY, "fit", str(path), "--bootstrap", "0", "--json", str(out)])
    assert r.returncode == 0, r.stderr
    return json.loads(out.read_text())["average"]


def _check_table1(avg, *, k13=0.03, k2=0.05, s=0.03, fc=0.10, c1=0.20, p=0.10):
    gap = TRUE["s2"] - TRUE["s1"]
    assert avg["K1"] == pytest.approx(TRUE["K1"], rel=k13)
    assert avg["K3"] == pytest.approx(TRUE["K3"], rel=k13)
    assert avg["K2"] == pytest.approx(TRUE["K2"], rel=k2)
    assert abs(avg["s1"] - TRUE["s1"]) < s * gap
    assert abs(avg["s2"] - TRUE["s2"]) < s * gap
    assert avg["Fc"] == pytest.approx(TRUE["Fc"], rel=fc)
    assert avg["C1"] == pytest.approx(TRUE["C1"], rel=c1)
    assert abs(avg["P"] - TRUE["P"]) < p * TRUE["Fc"]


def _segments(path):
    with h5py.File(path, "r", swmr=True) as f:
        g = f["runs/run001"]
        return g["segments"][:], g["events"][:], bool(g.attrs.get("complete", False)), \
            {k: g["channels"][k].shape[0] for k in g["channels"]}


def test_short_stepped_sine_run_streams_levels_and_fits_table1(tmp_path):
    out = tmp_path / "RUN.h5"
    r = _run([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--out", str(out),
              "--frequencies", "5,30", "--levels", "8,25.3,60", "--dwell", "0.6",
              "--settle", "0.2", "--rest", "0.1"])
    assert r.returncode == 0, r.stdout + r.stderr
    # one status line per step: segment, frequency, level target/achieved, time
    lines = [l for l in r.stdout.splitlines() if l.startswith("[")]
    dwell_lines = [l for l in lines if "dwell" in l and "achieved" in l]
    assert len(dwell_lines) == 6
    assert all("target" in l and "achieved" in l and " s] seg " in l for l in dwell_lines)
    segs, events, complete, lengths = _segments(out)
    assert complete
    assert len(set(lengths.values())) == 1
    sines = segs[segs["kind"] == b"sine"]
    assert len(sines) == 6
    assert sorted(set(sines["frequency_hz"])) == [5.0, 30.0]
    for row in sines:
        err_db = 20 * math.log10(row["achieved_level"] / row["target_level"])
        assert abs(err_db) <= 0.5, row
        assert row["level_units"] == b"N"
        assert row["last_sample"] > row["first_sample"]
    kinds = {e["kind"] for e in events}
    assert {b"start", b"level", b"segment_end", b"output_off", b"end"} <= kinds
    # the drive is recorded: its amplitude in each dwell is what the events say
    with h5py.File(out, "r", swmr=True) as f:
        d = f["runs/run001/channels/drive"]
        row = sines[0]
        x = d[row["first_sample"]:row["last_sample"] + 1]
        assert 0.01 < np.ptp(x) < 10
    _check_table1(_fit(out, tmp_path))


@pytest.mark.slow
def test_paper_stepped_sine_full_plan_fits_table1(tmp_path):
    out = tmp_path / "RUN.h5"
    r = _run([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--out", str(out)], timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    segs, _, complete, _ = _segments(out)
    assert complete and (segs["kind"] == b"sine").sum() == 32
    _check_table1(_fit(out, tmp_path))


def test_bad_plan_exits_2_before_any_drive(tmp_path):
    out = tmp_path / "RUN.h5"
    r = _run([RIGCTL, "run", "stepped-sine", "--sim", "--fast", "--out", str(out),
              "--levels", "500"])
    assert r.returncode == 2
    assert "force_n" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_level_not_reachable_within_drive_limit_exits_5(tmp_path):
    plan = tmp_path / "weak.toml"
    plan.write_text('base = "stepped-sine"\nfrequencies_hz = [30]\nlevels = [60]\n'
                    'dwell_s = 0.3\nsettle_s = 0.1\n[limits]\ndrive_voltage_v = 0.2\n')
    out = tmp_path / "RUN.h5"
    r = _run([RIGCTL, "run", str(plan), "--sim", "--fast", "--out", str(out)])
    assert r.returncode == 5, r.stdout + r.stderr
    assert "not reachable" in r.stderr
    segs, events, complete, _ = _segments(out)
    assert not complete
    assert b"level" in {e["kind"] for e in events if b"not reachable" in e["message"]}
