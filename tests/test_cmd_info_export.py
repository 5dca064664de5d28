"""``rigctl info`` and ``rigctl export`` on streamed run files."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pytest

from identify.csvfile import read_csv
from identify.runfile import ChannelSpec, read_run, write_run
from rigctl.commands import export as cmd_export, info as cmd_info
from rigctl.blocks import Block
from rigctl.errors import UsageError
from rigctl.stream import RunWriter

FS = 2560.0


def run_cmd(module, argv):
    """What ``rigctl <cmd> argv`` does: the exit status (UsageError -> one line, 2)."""
    import sys

    p = argparse.ArgumentParser()
    module.add_arguments(p)
    try:
        return module.run(p.parse_args([str(a) for a in argv]))
    except UsageError as exc:
        print(f"rigctl: {exc}", file=sys.stderr)
        return 2


def make_run(path, n_blocks=5, n=512, complete=True):
    specs = [ChannelSpec("force", "force", "N", sensitivity=22.5, sensitivity_units="mV/N"),
             ChannelSpec("displacement", "displacement", "mm"),
             ChannelSpec("acceleration", "acceleration", "g"),
             ChannelSpec("drive", "voltage", "V")]
    w = RunWriter(path, specs, sample_rate_hz=FS, mode="w", plan={"kind": "stepped-sine", "name": "t"},
                  arm_length_m=0.1, operator="ana", host="rig", start_time="2024-05-01T10:00:00Z")
    w.start()
    rng = np.random.default_rng(1)
    data = {k: rng.standard_normal(n_blocks * n).astype(np.float32) for k in
            ("force", "displacement", "acceleration", "drive")}
    w.begin_segment(0, "sine", frequency_hz=30.0, target_level=20.0, level_units="N")
    for b in range(n_blocks):
        w.put(Block(b * n, {k: v[b * n:(b + 1) * n] for k, v in data.items()}, {}, time.time()))
        if b == 2:
            w.end_segment(achieved_level=19.0)
            w.event("warning", "half way")
            w.begin_segment(1, "sine", frequency_hz=50.0, target_level=10.0, level_units="N")
    w.end_segment(achieved_level=9.5)
    w.close(complete=complete)
    return data


def test_info_json(tmp_path, capsys):
    p = tmp_path / "run.h5"
    make_run(p)
    assert run_cmd(cmd_info, [p, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("channels", "segments", "events", "complete", "sample_rate_hz", "n_samples", "state",
                "metadata", "sample_counter"):
        assert key in d
    assert d["complete"] is True and d["state"] == "complete"
    assert d["channels"]["force"] == {"samples": 2560, "units": "N", "quantity": "force",
                                      "sample_rate_hz": FS, "dtype": "float32", "sensitivity": 22.5,
                                      "sensitivity_units": "mV/N", "range": None}
    assert d["channels"]["acceleration"]["units"] == "g"
    assert d["channels"]["drive"]["quantity"] == "voltage"
    assert d["n_samples"] == 2560 and d["duration_s"] == pytest.approx(1.0)
    assert d["sample_counter"] == {"samples": 2560, "first": 0, "last": 2559, "breaks": []}
    assert [(s["index"], s["first_sample"], s["last_sample"], s["open"]) for s in d["segments"]] == \
        [(0, 0, 1535, False), (1, 1536, 2559, False)]
    assert d["segments"][0]["achieved_level"] == 19.0 and d["segments"][1]["frequency_hz"] == 50.0
    assert [e["kind"] for e in d["events"]] == ["start", "warning", "end"]
    assert d["metadata"]["plan"]["kind"] == "stepped-sine" and d["metadata"]["operator"] == "ana"
    assert d["metadata"]["software_version"].startswith("rigctl ")


def test_info_summary_and_incomplete(tmp_path, capsys):
    p = tmp_path / "run.h5"
    make_run(p, complete=False)
    assert run_cmd(cmd_info, [p]) == 0
    out = capsys.readouterr().out
    assert "INCOMPLETE" in out and "2560 consistent samples" in out
    for word in ("force", "[mm]", "30 Hz", "warning", "half way", "2560 Hz", "by ana"):
        assert word in out, word
    d = cmd_info.describe(p)
    assert d["complete"] is False and d["state"] == "closed-incomplete"


def test_info_bad_inputs_are_one_line_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    other = tmp_path / "other.h5"
    import h5py
    with h5py.File(other, "w") as f:
        f["x"] = 1
    two = tmp_path / "two.h5"
    rec = read_run(make_run_file(tmp_path / "one.h5"))
    write_run(two, rec, "a")
    write_run(two, rec, "b")
    for argv, words in [([junk], "not an HDF5 file"), ([tmp_path / "nope.h5"], "file not found"),
                        ([other], "not a finrig run file"), ([two], "choose one with --run: a, b"),
                        ([two, "--run", "c"], "no run 'c'")]:
        assert run_cmd(cmd_info, argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("rigctl: ") and words in err, err
    assert run_cmd(cmd_info, [two, "--run", "b", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run"] == "b"


def make_run_file(path):
    make_run(path)
    return path


@pytest.mark.parametrize("binary", [False, True])
def test_export_uff_values_units_and_spacing(tmp_path, capsys, binary):
    import pyuff

    p = tmp_path / "run.h5"
    data = make_run(p)
    out = tmp_path / "out.uff"
    assert run_cmd(cmd_export, [p, "--uff", out] + (["--binary"] if binary else [])) == 0
    assert "4 UFF dataset(s)" in capsys.readouterr().out
    rec = read_run(p)
    sets = pyuff.UFF(str(out)).read_sets()
    assert [s["type"] for s in sets] == [58] * 4
    by = {s["id1"].split()[0]: s for s in sets}
    assert set(by) == {"force", "displacement", "acceleration", "drive"}
    for s in sets:
        assert s["func_type"] == 1                      # time response
        assert s["abscissa_spacing"] == 1               # even
        assert s["abscissa_spec_data_type"] == 17       # time
        assert s["abscissa_axis_units_lab"].strip() == "s"
        assert s["num_pts"] == rec.n_samples
        assert s["abscissa_inc"] == pytest.approx(1 / FS, rel=5e-6)   # E13.5 in the header
        assert f"sample_rate_hz={FS!r}" in s["id4"]                    # the exact rate
        assert s["x"][0] == pytest.approx(rec.start_time_s)
    np.testing.assert_allclose(by["force"]["data"], rec.channels["force"], rtol=1e-11)
    np.testing.assert_allclose(by["displacement"]["data"], rec.channels["displacement"], rtol=1e-11)
    np.testing.assert_allclose(by["displacement"]["data"], data["displacement"].astype(float) * 1e-3, rtol=1e-11)
    np.testing.assert_allclose(by["acceleration"]["data"], data["acceleration"].astype(float) * 9.80665, rtol=1e-11)
    np.testing.assert_allclose(by["drive"]["data"], data["drive"], rtol=1e-11)   # not analysed: as stored
    units = {k: s["ordinate_axis_units_lab"].strip() for k, s in by.items()}
    assert units == {"force": "N", "displacement": "m", "acceleration": "m/s^2", "drive": "V"}
    spec = {k: s["ordinate_spec_data_type"] for k, s in by.items()}
    assert spec == {"force": 13, "displacement": 8, "acceleration": 12, "drive": 1}
    assert by["displacement"]["ordinate_len_unit_exp"] == 1 and by["force"]["ordinate_force_unit_exp"] == 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.uff", "run.h5"]   # no temp left


def test_export_csv_and_channel_choice(tmp_path, capsys):
    p = tmp_path / "run.h5"
    make_run(p)
    out = tmp_path / "out.csv"
    assert run_cmd(cmd_export, [p, "--csv", out, "--uff", tmp_path / "f.uff", "--channels", "force"]) == 0
    rec, back = read_run(p), read_csv(out)
    assert back.n_samples == rec.n_samples and back.sample_rate_hz == pytest.approx(FS)
    for q in ("force", "displacement", "acceleration"):
        np.testing.assert_allclose(back.channels[q], rec.channels[q], rtol=1e-8)
    assert [(s.first, s.last) for s in back.segments] == [(s.first, s.last) for s in rec.segments]
    assert back.arm_length_m == 0.1
    import pyuff
    u = pyuff.UFF(str(tmp_path / "f.uff"))
    assert u.get_n_sets() == 1 and u.read_sets(0)["id1"].startswith("force")


def test_export_errors(tmp_path, capsys):
    p = tmp_path / "run.h5"
    make_run(p)
    cases = [([p], "give --uff"), ([p, "--uff", tmp_path / "no" / "x.uff"], "does not exist"),
             ([tmp_path / "nope.h5", "--csv", tmp_path / "x.csv"], "file not found"),
             ([p, "--uff", tmp_path / "x.uff", "--channels", "torque"], "no channel 'torque'"),
             ([p, "--csv", tmp_path / "x.csv", "--channels", "force"], "--uff only")]
    for argv, words in cases:
        assert run_cmd(cmd_export, argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["run.h5"]


def test_info_lists_the_frf_points_of_an_impact_run(tmp_path, capsys):
    """The FRF points an impact run wrote (written here by the impact kind's own
    writer) appear in `rigctl info` and its JSON; a run without them has no key."""
    from rigctl.procedures.impact import write_frfs

    p = tmp_path / "run.h5"
    make_run(p)
    assert "frf" not in cmd_info.describe(p)
    fr = np.linspace(0.5, 1000.0, 2000)
    h = 1.0 / (1.0 + 1j * fr)
    point = dict(response_node=17, response_component=3, reference_node=9,
                 reference_component=3, averages=3, rejected=1, quantity="mobility",
                 window="force", reasons=["double hit"], frequency_hz=fr, H1=h, H2=h,
                 coherence=np.ones_like(fr))
    assert write_frfs(p, "run001", {"p017": point, "p009": dict(point, response_node=9)}) == 2
    d = cmd_info.describe(p)
    assert d["frf"]["p017"] == {"response_node": 17, "response_component": 3,
                                "reference_node": 9, "reference_component": 3,
                                "quantity": "mobility", "averages": 3, "rejected": 1,
                                "lines": 2000, "frequency_hz": [0.5, 1000.0]}
    assert run_cmd(cmd_info, [p]) == 0
    out = capsys.readouterr().out
    assert "FRF points (2):" in out
    assert ("p017  response node 17 component 3, reference node 9 component 3: mobility, "
            "3 averages, 1 rejected, 2000 lines 0.5..1000 Hz") in out
