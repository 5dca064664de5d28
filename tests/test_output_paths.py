"""Output paths that cannot be written: exit 2, one line naming the path,
and nothing left behind (no temporary file, no half file).  identify and
rigctl export share one atomic-write helper (identify.atomic)."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from identify.atomic import write_text_atomic
from identify.csvfile import write_csv
from identify.errors import RecordingError

from malformed import good_run, tiny_recording
from test_bad_input import assert_one_line, identify, rigctl


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("in")
    write_csv(tiny_recording(), d / "r.csv")
    good_run(d / "r.h5")
    return d


def commands(inputs, target):
    """(runner, argv) writing one output file at ``target``."""
    return [
        (identify, ["fit", inputs / "r.csv", "--bootstrap", "0", "--json", target]),
        (identify, ["fit", inputs / "r.csv", "--bootstrap", "0", "--model-out", target]),
        (identify, ["explain", inputs / "r.h5", "--json", target]),
        (rigctl, ["export", inputs / "r.h5", "--csv", target]),
        (rigctl, ["export", inputs / "r.h5", "--uff", target]),
    ]


def folder_commands(inputs, target):
    return [
        (identify, ["map", inputs / "r.csv", "--out", target]),
        (identify, ["fit", inputs / "r.csv", "--bootstrap", "0", "--plots", target]),
    ]


def no_leftovers(folder: Path):
    return [p.name for p in folder.rglob("*") if ".part" in p.name or ".tmp" in p.name]


def test_directory_as_output_file(tmp_path, capsys, inputs):
    target = tmp_path / "adir"
    target.mkdir()
    for run, argv in commands(inputs, target):
        status, _, err = run(argv, capsys)
        if argv[0] == "explain" and status == 2 and "usable samples" in err:
            continue  # the tiny run is too short for explain: refused before any output
        assert_one_line(status, err, "adir", "directory")
    assert list(target.iterdir()) == [] and no_leftovers(tmp_path) == []


def test_path_under_a_regular_file(tmp_path, capsys, inputs):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    for target in (blocker / "out.json", blocker / "sub" / "out.json"):
        for run, argv in commands(inputs, target):
            status, _, err = run(argv, capsys)
            assert_one_line(status, err, "afile")
    for run, argv in folder_commands(inputs, blocker):
        status, _, err = run(argv, capsys)
        assert_one_line(status, err, "afile", "is a file")
    assert blocker.read_text() == "x" and no_leftovers(tmp_path) == []


def _read_only_folder(tmp_path):
    """A folder nothing can be written into, or None where this cannot be arranged."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() != 0:
        d.chmod(0o555)
        return d
    # root ignores permissions: a read-only tmpfs instead, where mounting is allowed.
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=16k", "tmpfs", str(d)],
                       capture_output=True)
    return d if r.returncode == 0 else None


def test_read_only_folder(tmp_path, capsys, inputs):
    d = _read_only_folder(tmp_path)
    if d is None:
        pytest.skip("cannot make a read-only folder here (root without mount)")
    try:
        for run, argv in commands(inputs, d / "out.x") + folder_commands(inputs, d / "figs"):
            status, _, err = run(argv, capsys)
            if argv[0] == "explain" and "usable samples" in err:
                continue
            assert_one_line(status, err, str(d))
        assert list(d.iterdir()) == []
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(d)], capture_output=True)
        else:
            d.chmod(0o755)


def _limit_file_size(limit):
    def pre():
        # A write past the limit fails with EFBIG, as on a full disk, instead of killing the process.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


@pytest.mark.parametrize("limit,argv", [
    (1000, ["identify", "fit", "{in}/r.csv", "--bootstrap", "0", "--json", "{out}/f.json"]),
    (4096, ["identify", "map", "{in}/r.csv", "--out", "{out}/map"]),
    (4096, ["rigctl", "export", "{in}/r.h5", "--csv", "{out}/r.csv"]),
    (4096, ["rigctl", "export", "{in}/r.h5", "--uff", "{out}/r.uff"]),
])
def test_full_disk(tmp_path, inputs, limit, argv):
    out = tmp_path / "out"
    out.mkdir()
    argv = [a.format(**{"in": inputs, "out": out}) for a in argv]
    exe = Path(sys.executable).parent / argv[0]
    p = subprocess.run([str(exe)] + argv[1:], preexec_fn=_limit_file_size(limit), capture_output=True,
                       text=True, timeout=120)
    assert_one_line(p.returncode, p.stderr, "cannot write")
    assert no_leftovers(out) == []
    written = [f for f in out.rglob("*") if f.is_file()]
    assert all(f.stat().st_size <= limit for f in written)
    assert not any(f.name in ("f.json", "r.csv", "r.uff") for f in written)


def test_helper_removes_its_temporary_file(tmp_path):
    target = tmp_path / "x.txt"

    def fail(tmp):
        Path(tmp).write_text("half")
        raise OSError(28, "No space left on device")

    from identify.atomic import write_atomic
    with pytest.raises(RecordingError, match="No space left on device"):
        write_atomic(target, fail)
    assert list(tmp_path.iterdir()) == []
    write_text_atomic(target, "whole")
    assert target.read_text() == "whole" and [p.name for p in tmp_path.iterdir()] == ["x.txt"]
