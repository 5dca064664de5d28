"""identify batch gives, to the last digit, what identify fit gives on each
file by itself (same bootstrap and seed)."""

import json

import pytest

from campaign_runs import BOOT, local_batch
from identify.batch.resume import result_path
from identify.batch.tasks import options_key, sha256_of
from identify.cli import main

PARAMS = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J", "nrmse")


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    return local_batch(tmp_path_factory)


def test_each_file_one_by_one(camp, tmp_path):
    out = camp["out"]
    keys = {json.loads(p.read_text())["options_key"] for p in (out / "runs").glob("*.json")}
    assert len(keys) == 1
    key = keys.pop()
    assert key == options_key("fit", {"channels": None, "sample_rate": None, "arm_length": None,
                                      "run": None, "figures": False, "bootstrap": int(BOOT), "seed": 0})
    for path in camp["paths"]:
        one = tmp_path / f"{path.stem}.json"
        assert main(["fit", str(path), "--bootstrap", BOOT, "--seed", "0", "--json", str(one)]) == 0
        alone = json.loads(one.read_text())
        batch = json.loads(result_path(out, sha256_of(path), key).read_text())["result"]
        for part in ("all_sine", "average"):
            for p in PARAMS:
                if p in alone[part]:
                    assert batch[part][p] == alone[part][p], (path.name, part, p)
        for a, b in zip(alone["per_frequency"], batch["per_frequency"], strict=True):
            assert {p: b[p] for p in PARAMS} == {p: a[p] for p in PARAMS}, path.name
            assert b["stderr"] == a["stderr"] and b["ci95"] == a["ci95"], path.name
