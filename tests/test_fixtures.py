"""The bundled recordings are what their script makes, and they fit."""

import subprocess
import sys
from pathlib import Path

from identify.fit import fit_recording
from identify.load import load_recording
from tolerances import check_report

ROOT = Path(__file__).resolve().parents[1]


def test_bundled_recordings_reproduce_from_their_script():
    p = subprocess.run([sys.executable, str(ROOT / "fixtures" / "make_recordings.py"), "--check"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "fixtures reproduce" in p.stdout


def test_bundled_run_file_recovers_table1():
    rec = load_recording(ROOT / "fixtures" / "recordings" / "paper_stepped_sine.h5")
    assert rec.complete and rec.arm_length_m == 0.1
    check_report(fit_recording(rec, n_boot=0))
