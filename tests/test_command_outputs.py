"""The structural commands write through identify.atomic: an unusable
output path is one line and exit 2, a good one is written whole, with no
temporary file left beside it."""

from __future__ import annotations

import json

from identify.cli import main


def _leftovers(folder):
    return sorted(p.name for p in folder.rglob("*") if ".part" in p.name)


def test_plate_example_and_synth_outputs_are_atomic(tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    assert main(["plate-example", "--write-toml", str(blocker / "x.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"identify: error: {blocker / 'x.toml'}: {blocker} is a file, not a folder"]

    toml = tmp_path / "asm" / "plate.toml"          # folders are created
    out = tmp_path / "out" / "deep" / "synth.json"
    assert main(["plate-example", "--write-toml", str(toml)]) == 0
    assert main(["synth", str(toml), "--json", str(out)]) == 0
    capsys.readouterr()
    js = json.loads(out.read_text())
    # The example's first mode (Table 2, ours: 22.77 Hz; the paper's 22.62 Hz).
    assert abs(js["frequencies_hz"][0] - 22.77) < 0.05
    assert _leftovers(tmp_path) == []
