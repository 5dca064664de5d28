"""``identify explain --report``: the four figures and summary.md, on small
simulated recordings (two frequencies x four levels at 2.5 kHz)."""

import struct

import numpy as np
import pytest

from identify.conditioning import hinge_channels
from identify.explain import report as rp
from identify.explain import search as ex
from identify.explain.output import build
from identify.explain.response import response_nrmse
from identify.explain.search import Model, explain
from identify.hinge import paper_hinge
from identify.simulate import ExtraTerms
from identify.synthetic import SensorChain, make_stepped_sine

FIGURES = ["residual_map.png", "residual_time.png", "residual_spectrum.png", "response.png"]
NO_FINDING = "No missing physics: the recording holds nothing the baseline cannot explain"


def small(extra=None, chain=None, seed=4):
    return make_stepped_sine(params=paper_hinge(), frequencies_hz=(15.0, 30.0), levels=(1.0, 2.0, 3.5, 5.0),
                             sample_rate_hz=2500.0, min_duration_s=0.6, seed=seed, extra=extra,
                             chain=chain or SensorChain(noise_frac=0.01))


def report(rec, out, baseline="hinge"):
    res = explain(rec, baseline=baseline)
    d = build(res, response={"response_nrmse_baseline": response_nrmse(rec, res.baseline),
                             "response_nrmse_final": response_nrmse(rec, res.final)})
    paths = rp.write_report(rec, res, d, out)
    return res, d, paths


def png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    return struct.unpack(">II", head[16:24])


def check_files(out, paths, min_bytes=40_000):
    assert [p.name for p in paths] == FIGURES + ["summary.md"]
    for p in paths:
        assert p.parent == out and p.exists()
    for p in paths[:-1]:
        w, h = png_size(p)
        assert 1000 <= w <= 4000 and 350 <= h <= 4000, (p.name, w, h)
    # Drawn figures, not blank ones (the response figure may be a message).
    for p in paths[:3]:
        assert p.stat().st_size > min_bytes, p.name
    assert not list(out.glob("*.part"))


@pytest.fixture(scope="module")
def cubic(tmp_path_factory):
    out = tmp_path_factory.mktemp("cubic")
    return (out,) + report(small(ExtraTerms(k3=20000.0)), out)


@pytest.fixture(scope="module")
def null(tmp_path_factory):
    out = tmp_path_factory.mktemp("null")
    return (out,) + report(small(), out)


def test_finding_report_files(cubic):
    out, res, d, paths = cubic
    check_files(out, paths)
    # What response.png draws is a simulation: each model (baseline and the
    # one with the found term), driven by the recorded moment over the
    # strongest segment, gives back the recorded rotation to within a few
    # times the 1 % sensor noise (a blank or message figure has no such curve).
    rec = small(ExtraTerms(k3=20000.0))
    ch, _ = hinge_channels(rec)
    seg = max((s for s in rec.segments if s.kind != "rest"), key=lambda s: np.std(ch["moment"][s.slice()]))
    first, last = seg.first, seg.last
    ref = ch["angle"]
    q_range = (float(ref.min()), float(ref.max()))
    err = {}
    for name, model in (("baseline", res.baseline), ("final", res.final)):
        sim, why = rp._simulate(rec, model, ch["moment"], ref, "angle", first, last, q_range)
        assert why is None and sim is not None and len(sim) == seg.n_samples, why
        rec_seg = ref[first:last + 1]
        err[name] = float(np.sqrt(np.mean((sim - rec_seg) ** 2)) / np.std(rec_seg))
    assert max(err.values()) < 0.05, err


def test_finding_summary_names_physics_and_parameter(cubic):
    out, res, d, paths = cubic
    assert [f["physics"] for f in d["findings"]] == ["cubic_stiffness"]
    text = (out / "summary.md").read_text()
    first = text.split("\n## ")[0]
    assert "cubic_stiffness" in first                       # the verdict comes first
    k3 = d["findings"][0]["parameters"]["k3"]
    assert f"k3 = {k3:.4g} N·m/rad³" in text
    assert "| 1 | cubic_stiffness |" in text                # the findings table
    assert "## Decision rule" in text and "## Baseline" in text
    for name in FIGURES:
        assert f"]({name})" in text                         # embedded by relative link


def test_null_report_says_no_missing_physics(null):
    out, res, d, paths = null
    assert d["findings"] == []
    check_files(out, paths)
    text = (out / "summary.md").read_text()
    assert NO_FINDING in text.split("\n## ")[0]
    assert "Best candidates that did not pass" in text


def test_linear_baseline_names_freeplay(tmp_path):
    res, d, paths = report(small(), tmp_path, baseline="linear")
    check_files(tmp_path, paths)
    text = (tmp_path / "summary.md").read_text()
    assert "freeplay" in text.split("\n## ")[0]
    assert "| 1 | freeplay |" in text
    assert "s1 = " in text and "K2 = " in text


def test_model_without_inertia_is_reported_not_simulated(tmp_path):
    rec = small()
    res = explain(rec, baseline=Model(["preload", "viscous_damping", "coulomb_friction", "freeplay"]))
    d = build(res, response={"response_nrmse_baseline": response_nrmse(rec, res.baseline),
                             "response_nrmse_final": response_nrmse(rec, res.final)})
    rp.write_report(rec, res, d, tmp_path)
    assert (tmp_path / "response.png").exists()
    png_size(tmp_path / "response.png")
    out, why = rp._simulate(rec, res.baseline, rec.channels["force"], rec.channels["displacement"],
                            "angle", 0, 100, (-0.02, 0.02))
    assert out is None and "inertia" in why
    assert "n/a" in (tmp_path / "summary.md").read_text()


def test_full_piece_residual_matches_the_engine_at_kept_samples():
    # Including the sensor_delay column, rebuilt on every sample of each piece.
    rec = small(chain=SensorChain(noise_frac=0.01, delays_s={"displacement": 3e-4}))
    res = explain(rec)
    assert [t.term for t, _, _ in res.steps] == ["sensor_delay:displacement"]
    M = rp._Models(res)
    pr = res.prepared
    for key in ("before", "after"):
        kept = np.concatenate([r[p.keep] for p, r in zip(pr.ctx.pieces, M.full[key])])
        assert np.allclose(kept, M.r[key], rtol=0, atol=1e-9 * np.std(M.r[key]))
    ex._update_context(pr, res.final)
    assert np.allclose(M.r["after"], ex.residual(pr, res.final))


def test_units_follow_recording_time_and_segments(cubic):
    out, res, d, paths = cubic
    M = rp._Models(res)
    rows = [u for u in M.units if u is not None]
    assert len(rows) == res.prepared.n_units == 8
    assert sorted(round(u["f"]) for u in rows) == [15] * 4 + [30] * 4
    assert all(0 < u["t"] < 20 for u in rows)
    levels = sorted(u["level"] for u in rows if round(u["f"]) == 15)
    assert levels == pytest.approx([1.0, 2.0, 3.5, 5.0], rel=0.1)


def test_group_frequencies():
    f = rp._group_frequencies(np.array([14.9994, 15.0006, 30.0, np.nan, 29.99]))
    assert f[0] == f[1] == pytest.approx(15.0)
    assert f[2] == f[4] and np.isnan(f[3])
