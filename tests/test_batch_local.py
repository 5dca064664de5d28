"""identify batch on a local Dask cluster, and identify trend on its table."""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from campaign_runs import K1_CHANGE, N_RUNS, k1_of, local_batch
from identify.cli import main


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    return local_batch(tmp_path_factory)


def _table(out):
    return pq.read_table(str(out / "campaign.parquet")).to_pydict()


def test_rows_and_failure_reasons(camp):
    t = _table(camp["out"])
    ok = {t["path"][i] for i in range(len(t["path"])) if t["status"][i] == "ok"}
    assert len(ok) == N_RUNS
    # A row per Table 1 row: one frequency, the average and all sine.
    for p in ok:
        assert sorted(r for r, q in zip(t["row"], t["path"]) if q == p) == ["30 Hz", "all sine", "average"]
    failed = {t["path"][i]: t["reason"][i] for i in range(len(t["path"])) if t["status"][i] == "failed"}
    assert sorted(failed) == sorted(str(b) for b in camp["bad"])
    reasons = {k.rsplit("/", 1)[-1]: v for k, v in failed.items()}
    assert "truncated" in reasons["zz_truncated.h5"]
    assert "no sine segment" in reasons["zz_no_sine.csv"]
    # Every parameter with its error and interval, and the provenance.
    i = t["row"].index("30 Hz")
    for col in ("K1", "K1_stderr", "K1_ci95_lo", "K1_ci95_hi", "gap", "J_stderr", "sha256",
                "date", "meta.hinge_build", "meta.temperature_c", "plan.specimen",
                "sensor.force.serial", "product_version", "options"):
        assert t[col][i] is not None, col
    assert t["K1_ci95_lo"][i] < t["K1"][i] < t["K1_ci95_hi"][i]
    assert json.loads(t["options"][i])["bootstrap"] == 10
    assert len(t["sha256"][i]) == 64
    # The CSV holds the same rows.
    lines = (camp["out"] / "campaign.csv").read_text().splitlines()
    assert len(lines) == 1 + len(t["path"])


def test_per_run_json_beside_table(camp):
    files = sorted((camp["out"] / "runs").glob("*.json"))
    assert len(files) == N_RUNS + 2
    d = json.loads(files[0].read_text())
    assert d["status"] in ("ok", "failed") and d["options_key"]


def test_trend_recovers_k1_drift(camp, tmp_path):
    plots = tmp_path / "plots"
    assert main(["trend", str(camp["out"]), "--plots", str(plots)]) == 0
    d = json.loads((camp["out"] / "trend.json").read_text())
    assert d["by"] == "date"
    k1 = d["parameters"]["K1"]
    truth = k1_of(N_RUNS - 1, N_RUNS) - k1_of(0, N_RUNS)
    assert truth == pytest.approx(K1_CHANGE * k1_of(0, N_RUNS))
    assert k1["change"] > 0
    assert abs(k1["change"] - truth) <= 0.2 * truth, (k1["change"], truth)
    assert k1["p_value"] < 1e-6
    assert "K1" in [f["parameter"] for f in d["findings"] if f["physics"] == "parameter_drift"]
    # The gap width did not change: whatever the test says about the fit's
    # own small K1-dependent bias of s1, the change found is far below 2 %.
    assert abs(d["parameters"]["gap"]["change_rel"]) < 0.02
    assert abs(d["parameters"]["K2"]["change_rel"]) < 0.02
    assert (plots / "trend_K1.png").stat().st_size > 10_000


def test_trend_step_between_hinge_builds(camp, tmp_path):
    out = tmp_path / "t.json"
    assert main(["trend", str(camp["out"]), "--by", "hinge_build", "--json", str(out)]) == 0
    k1 = json.loads(out.read_text())["parameters"]["K1"]
    # Build B is the second half of a linear rise: its mean is half the rise higher.
    truth = K1_CHANGE * k1_of(0, N_RUNS) * (N_RUNS / 2) / (N_RUNS - 1)
    assert k1["step_from"] == "A" and k1["step_to"] == "B"
    assert abs(k1["step"] - truth) <= 0.2 * truth
    assert k1["p_value"] < 1e-3


def test_trend_bad_key_is_one_line(camp, capsys):
    assert main(["trend", str(camp["out"]), "--by", "humidity"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "humidity" in err and "meta.hinge_build" in err


def test_resume_skips_exactly_the_finished_runs(camp, tmp_path, capsys):
    out = tmp_path / "results"
    shutil.copytree(camp["out"], out)
    runs = sorted((out / "runs").glob("*.json"))
    ok = [p for p in runs if json.loads(p.read_text())["status"] == "ok"]
    removed = ok[:3]
    for p in removed:
        p.unlink()
    kept = {p: p.stat().st_mtime_ns for p in ok[3:]}
    capsys.readouterr()
    assert main(["batch", str(camp["root"] / "runs"), "--out", str(out), "--workers", "2",
                 "--bootstrap", "10", "--resume"]) == 0
    said = capsys.readouterr().out
    # The 3 removed runs and the 2 failures (a failure is not a result) ran again.
    assert "24 ok, 2 failed, 21 skipped (already done); 5 ran" in said, said
    assert all(p.stat().st_mtime_ns == m for p, m in kept.items())
    assert all(p.exists() for p in removed)
    np.testing.assert_array_equal(_table(out)["K1"], _table(camp["out"])["K1"])


def test_bad_job_is_one_line(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "nothing*.h5"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothing*.h5" in err and "matches no recording" in err and "\n" not in err
    assert not (tmp_path / "o").exists()
