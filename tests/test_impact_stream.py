"""An impact run's FRFs are streamed into the run file point by point
(identify.modal.frf_points, RunWriter.write_result): a SWMR reader sees a
point as soon as it is done, and ``kill -9`` keeps every finished point —
equal to what the run computed from its own records — while the points not
finished stay marked as not measured (NaN, ``done = 0``), never zeros.

The kill test runs the real ``rigctl run`` of an impact plan on the simulated
modal rig in real time (3 points, 2 hits each, about 15 s)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import tomllib

from identify.modal.frf_io import read_runfile
from identify.modal.frf_points import (
    FrfLayoutError,
    FrfPointSpec,
    check_frf_point,
    create_frf_points,
    frequency_axis,
    read_frf_points,
    write_frf_point,
)
from identify.modal.impact import estimate_frf
from identify.runfile import ChannelSpec
from rigctl.cli import main as rigctl_main
from rigctl.plans import plan_from_dict
from rigctl.procedures.impact import ImpactPlan
from rigctl.stream import RunWriter, StreamError

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")
EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "plans" / "impact-plate.toml"
POINTS = ["p001", "p003", "p017"]


def plan_file(tmp_path, **keys):
    d = tomllib.loads(EXAMPLE.read_text())
    d.update(points=[1, 3, 17], averages=2, prompt="none")
    d.update(keys)
    lines = [f"{k} = {json.dumps(v)}" for k, v in d.items() if not isinstance(v, dict)]
    lines.append("[limits]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in d["limits"].items()]
    p = tmp_path / "plan.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def run_group(f):
    (name,) = list(f["runs"])
    return f["runs"][name]


def reprocessed(g):
    """H1 of every done point, recomputed from the run file's own raw channels
    at the records the point says it averaged (the run's processing)."""
    plan = plan_from_dict(json.loads(g.attrs["plan"]), "the run's plan")
    fs = float(g.attrs["sample_rate_hz"])
    s = plan.settings(fs, np.inf)
    counter = g["sample_counter"][()]
    force = g["channels"]["force"][()].astype(float)
    vel = g["channels"]["velocity"][()].astype(float)
    out = {}
    for p in read_frf_points(g["frf"], "frf"):
        rows = np.searchsorted(counter, p.records)
        assert np.array_equal(counter[rows], p.records)
        fr = np.array([force[r:r + s.n_record] for r in rows])
        vr = np.array([vel[r:r + s.n_record] for r in rows])
        est = estimate_frf(fr, vr, s, "v", plan.quantity)
        band = est.frequency_hz <= plan.frf_max_hz
        assert np.array_equal(est.frequency_hz[band], p.frequency_hz)
        out[p.name] = est.H1[band]
    return out


def assert_points(g, done):
    """``done`` points hold their run's FRF; the others are marked, all NaN."""
    pts = {p.name: p for p in read_frf_points(g["frf"], "frf", include_undone=True)}
    assert sorted(pts) == POINTS
    assert sorted(n for n, p in pts.items() if p.done) == sorted(done)
    again = reprocessed(g)
    assert sorted(again) == sorted(done)
    for name in done:
        p = pts[name]
        assert p.averages == 2 and p.records.size == 2
        assert np.all(np.isfinite(p.H1)) and np.all(np.isfinite(p.coherence))
        # the stored channels are float32: the same numbers to float32 precision
        scale = np.max(np.abs(p.H1))
        assert np.max(np.abs(p.H1 - again[name])) < 1e-6 * scale, name
    for name in set(POINTS) - set(done):
        h = g["frf"][name]
        assert int(h["done"][()]) == 0
        assert np.all(np.isnan(h["H1"][()])) and np.all(np.isnan(h["coherence"][()]))


def rigctl_json(*args):
    r = subprocess.run([RIGCTL, *args, "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """``rigctl run`` killed (SIGKILL) while on point 2; what a SWMR reader saw then."""
    tmp = tmp_path_factory.mktemp("killed")
    out = tmp / "RUN.h5"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([RIGCTL, "run", str(plan_file(tmp)), "--sim", "--yes", "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(line.rstrip() for line in proc.stdout),
                     daemon=True).start()
    seen = {}
    try:
        t_end = time.monotonic() + 120
        while not any("point p003:" in line for line in lines):
            assert proc.poll() is None, "\n".join(lines) + proc.stderr.read()
            assert time.monotonic() < t_end, "\n".join(lines)
            time.sleep(0.02)
        # the run is on point 2 now: a reader opening the live file sees point 1
        while True:
            with h5py.File(out, "r", swmr=True) as f:
                done = {p.name for p in read_frf_points(run_group(f)["frf"], "frf")}
                if done:
                    seen["done"] = done
                    seen["H1"] = {p.name: p.H1 for p in read_frf_points(run_group(f)["frf"], "frf")}
                    break
            assert proc.poll() is None and time.monotonic() < t_end, "\n".join(lines)
            time.sleep(0.05)
        seen["info"] = rigctl_json("info", str(out))
        seen["still_on_point_2"] = (proc.poll() is None
                                    and not any("p003: 2 averages" in line for line in lines))
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    seen["lines"] = list(lines)
    return out, seen


def test_a_swmr_reader_sees_point_1_while_the_run_is_on_point_2(killed_run):
    out, seen = killed_run
    assert seen["still_on_point_2"], "\n".join(seen["lines"])
    assert seen["done"] == {"p001"}
    assert np.all(np.isfinite(seen["H1"]["p001"]))
    info = seen["info"]
    assert info["state"] == "open-or-crashed"
    assert list(info["frf"]) == ["p001"] and info["frf"]["p001"]["averages"] == 2
    assert info["frf_not_measured"] == ["p003", "p017"]


def test_kill_9_keeps_the_finished_points_and_recover_marks_the_rest(killed_run, tmp_path):
    out, seen = killed_run
    with h5py.File(out, "r", swmr=True) as f:
        g = run_group(f)
        assert "complete" not in g.attrs
        assert_points(g, ["p001"])
        # what the reader saw during the run is what the file keeps
        assert np.array_equal(read_frf_points(g["frf"], "frf")[0].H1, seen["H1"]["p001"])
    r = subprocess.run([RIGCTL, "recover", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "FRFs of 1 of 3 points kept" in r.stdout
    with h5py.File(out, "r") as f:          # a plain open, after recover
        g = run_group(f)
        assert g.attrs["complete"] == np.False_
        assert_points(g, ["p001"])
    info = rigctl_json("info", str(out))
    assert list(info["frf"]) == ["p001"] and info["frf_not_measured"] == ["p003", "p017"]
    text = subprocess.run([RIGCTL, "info", str(out)], capture_output=True, text=True,
                          timeout=120).stdout
    assert "FRF points (1 of 3 measured; not measured: p003 p017):" in text
    assert "p001  response node 1 component 3, reference node 9 component 3: mobility, " \
           "2 averages" in text
    (fr,) = read_runfile(out)            # what `identify update` reads
    assert fr.response == (1, 3) and fr.reference == (9, 3)


def test_a_complete_run_streams_exactly_what_it_computed(tmp_path, capsys, monkeypatch):
    computed = {}
    original = ImpactPlan.finish_run_file

    def capture(self, path, engine):
        computed.update(engine.memory["impact"])
        return original(self, path, engine)
    monkeypatch.setattr(ImpactPlan, "finish_run_file", capture)
    out = tmp_path / "run.h5"
    assert rigctl_main(["run", str(plan_file(tmp_path)), "--sim", "--fast", "--yes",
                        "--out", str(out)]) == 0
    assert "# wrote the FRFs of 3 points into" in capsys.readouterr().out
    assert sorted(computed) == POINTS
    with h5py.File(out, "r") as f:
        g = run_group(f)
        assert g.attrs["complete"] == np.True_
        assert g["frf"].attrs["layout"] == 2
        assert_points(g, POINTS)
        for p in read_frf_points(g["frf"], "frf"):
            want = computed[p.name]
            for key in ("frequency_hz", "H1", "H2", "coherence"):
                assert np.array_equal(getattr(p, key), want[key]), (p.name, key)
            assert p.rejected == want["rejected"] and p.window == want["window"]
    # rigctl export --frf: the same FRFs as UFF 58 and the CSV table, read back by identify
    from identify.modal.frf_io import read_csv, read_uff
    uff, csv = tmp_path / "frf.uff", tmp_path / "frf.csv"
    assert rigctl_main(["export", str(out), "--frf", "--uff", str(uff), "--csv", str(csv)]) == 0
    text = capsys.readouterr().out
    assert f"wrote {uff}: 3 FRF point(s), mobility, as UFF datasets 58 (function type 4)" in text
    want = {fr.response: fr for fr in read_runfile(out)}
    for got in (read_uff(uff), read_csv(csv)):
        assert sorted(fr.response for fr in got) == sorted(want)
        for fr in got:
            w = want[fr.response]
            assert fr.reference == (9, 3) and fr.quantity == "mobility"
            assert np.allclose(fr.freq_hz, w.freq_hz, rtol=1e-9, atol=0)
            # UFF's ASCII format keeps about 12 digits; the CSV 17
            assert np.max(np.abs(fr.H - w.H)) < 1e-9 * np.max(np.abs(w.H))


def test_export_frf_of_a_run_without_frfs_is_one_line(tmp_path, capsys):
    from rigctl.blocks import Block
    path = tmp_path / "shaker.h5"
    w = RunWriter(path, [ChannelSpec("force", "force", "N")], sample_rate_hz=1000.0)
    w.start()
    w.put(Block(0, {"force": np.zeros(100, np.float32)}, t_wall=time.time()))
    w.close()
    assert rigctl_main(["export", str(path), "--frf", "--uff", str(tmp_path / "o.uff")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"rigctl: {path}: no run with impact results (/runs/<name>/frf)", err
    assert not (tmp_path / "o.uff").exists()
    assert rigctl_main(["export", str(path), "--frf", "--uff", str(tmp_path / "o.uff"),
                        "--binary"]) == 2
    assert "--binary and --channels apply to time data" in capsys.readouterr().err


# -- the layout and the writer's result queue, without a rig -----------------------

SPEC = FrfPointSpec("p005", (5, 3), (9, 3), "mobility", "force 0.0075 of the record, response none")


def _writer(path, **kw):
    f = frequency_axis(1000.0, 1000, 100.0)
    return RunWriter(path, [ChannelSpec("force", "force", "N")], sample_rate_hz=1000.0,
                     prepare=lambda g: create_frf_points(g, [SPEC], f, 3), **kw), f


def test_a_result_is_on_disk_for_a_reader_before_the_run_ends(tmp_path):
    from rigctl.blocks import Block

    path = tmp_path / "r.h5"
    w, f = _writer(path)
    w.start()
    w.put(Block(0, {"force": np.zeros(500)}, t_wall=time.time()))
    with h5py.File(path, "r", swmr=True) as h:
        (p,) = read_frf_points(run_group(h)["frf"], "frf", include_undone=True)
        assert not p.done and np.all(np.isnan(p.H1))
    H = (1 + 2j) / (1 + 1j * f)
    w.write_result(lambda g: write_frf_point(g, "p005", H1=H, H2=2 * H, coherence=np.ones(f.size),
                                             records=[10, 2010], rejected=1,
                                             reasons=["double hit: é" * 400]), "FRF of p005")
    t_end = time.monotonic() + 10
    while True:
        with h5py.File(path, "r", swmr=True) as h:
            pts = read_frf_points(run_group(h)["frf"], "frf")
        if pts or time.monotonic() > t_end:
            break
        time.sleep(0.02)
    (p,) = pts
    assert np.array_equal(p.H1, H) and np.array_equal(p.H2, 2 * H)
    assert p.averages == 2 and list(p.records) == [10, 2010] and p.rejected == 1
    # cut to the slot at a character boundary, never refused
    assert p.rejections.startswith("double hit: é") and len(p.rejections.encode()) <= 2048
    w.close()


def test_a_result_that_does_not_fit_is_an_error_of_the_run_not_a_crash(tmp_path):
    path = tmp_path / "r.h5"
    w, f = _writer(path)
    w.start()
    w.write_result(lambda g: write_frf_point(g, "p005", H1=np.zeros(3), H2=np.zeros(3),
                                             coherence=np.zeros(3), records=[1], rejected=0,
                                             reasons=[]), "FRF of p005")
    with pytest.raises(StreamError, match="FRF of p005 not written"):
        w.close()
    with h5py.File(path, "r") as h:
        (p,) = read_frf_points(run_group(h)["frf"], "frf", include_undone=True)
        assert not p.done          # nothing vouches for what may have been written


def test_check_frf_point_refuses_another_axis_or_length():
    f = frequency_axis(12800.0, 25600, 1000.0)
    assert f.size == 2000 and f[0] == 0.5 and f[-1] == 1000.0
    check_frf_point(f, f, f * 0j, f * 0j, f)
    with pytest.raises(ValueError, match="not the planned one"):
        check_frf_point(f[:-1], f, f[:-1], f[:-1], f[:-1])
    with pytest.raises(ValueError, match="H2 has shape"):
        check_frf_point(f, f, f * 0j, f[:5], f)


def test_a_streamed_point_without_its_done_flag_is_refused_with_its_name(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as h:
        g = h.create_group("runs/r")
        create_frf_points(g, [SPEC], frequency_axis(1000.0, 1000, 100.0), 1)
        del g["frf/p005/done"]
        with pytest.raises(FrfLayoutError, match=r"frf/p005: missing 'done'"):
            read_frf_points(g["frf"], "frf")


_WRITER = """
import sys, h5py, numpy as np
from identify.modal.frf_points import FrfPointSpec, create_frf_points, frequency_axis, write_frf_point
f = h5py.File(sys.argv[1], "w", libver="latest")
g = f.create_group("runs/r")
ax = frequency_axis(1000.0, 1000, 100.0)
create_frf_points(g, [FrfPointSpec(n, (k, 3), (9, 3), "mobility", "") for k, n in ((1, "p001"), (2, "p002"))],
                  ax, 1)
f.swmr_mode = True
f.flush()
print("ready", flush=True)
for k, n in ((1, "p001"), (2, "p002")):
    sys.stdin.readline()
    write_frf_point(g, n, H1=ax * k, H2=ax, coherence=ax * 0 + 1, records=[k], rejected=0, reasons=[])
    f.flush()
    print("written", flush=True)
sys.stdin.readline()
f.close()
"""


def test_a_reader_that_keeps_the_file_open_sees_each_point_as_it_is_written(tmp_path):
    """As `rigctl monitor` would: one SWMR open, the points re-read (refreshed)
    after each write of another process."""
    path = tmp_path / "lv.h5"
    script = tmp_path / "w.py"
    script.write_text(_WRITER)
    p = subprocess.Popen([sys.executable, str(script), str(path)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        ax = frequency_axis(1000.0, 1000, 100.0)
        with h5py.File(path, "r", swmr=True) as f:
            g = f["runs/r/frf"]
            assert read_frf_points(g, "frf") == []
            for k, name in ((1, "p001"), (2, "p002")):
                p.stdin.write("\n")
                p.stdin.flush()
                assert p.stdout.readline().strip() == "written"
                pts = read_frf_points(g, "frf")
                assert [q.name for q in pts][-1] == name and len(pts) == k
                assert np.array_equal(pts[-1].H1, ax * k)
        p.stdin.write("\n")
        p.stdin.flush()
        assert p.wait(30) == 0
    finally:
        if p.poll() is None:
            p.kill()
