"""identify batch --do map: the figures beside each run's JSON."""

import json

import pyarrow.parquet as pq

from campaign_runs import write_campaign
from identify.cli import main


def test_map_figures_beside_the_json(tmp_path):
    paths, bad = write_campaign(tmp_path / "runs", n=2, corrupt=1)
    out = tmp_path / "results"
    assert main(["batch", str(paths[0]), str(bad[0]), "--do", "map", "--out", str(out),
                 "--workers", "1"]) == 0
    t = pq.read_table(str(out / "campaign.parquet")).to_pydict()
    assert t["status"] == ["ok", "failed"] and "truncated" in t["reason"][1]
    res = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    ok = next(r for r in res if r["status"] == "ok")
    names = sorted(f.rsplit("/", 1)[-1] for f in ok["figures"])
    assert names == ["damping_section.png", "force_state_map.csv", "force_state_map.npz",
                     "force_state_map.png", "stiffness_section.png"]
    for f in ok["figures"]:
        assert (out / f).stat().st_size > 1000
    assert not list(out.rglob(".*.part"))


def test_bad_arguments_are_one_line(tmp_path, capsys):
    paths, _ = write_campaign(tmp_path / "runs", n=2, corrupt=0)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cases = [(["--scheduler", "localhost:8786"], "--scheduler"), (["--workers", "0"], "--workers"),
             (["--bootstrap", "-1"], "--bootstrap"), (["--fixed"], "--fixed")]
    for extra, named in cases:
        assert main(["batch", str(paths[0]), "--out", str(tmp_path / "o"), *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert named in err and "\n" not in err, err
    assert main(["batch", str(paths[0]), "--out", str(blocker / "o")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["trend", str(tmp_path)]) == 2
    assert "campaign.parquet" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
