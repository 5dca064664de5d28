"""Sine sweeps up and down at two force levels on the simulated rig (the
paper's Fig. 2): the tracked level holds, the resonance moves with level,
and the up and down responses differ."""

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

BIN = Path(sys.executable).parent
RIGCTL = str(BIN / "rigctl")

PLAN = """base = "sweep"
start_hz = 35.0
stop_hz = 100.0
octaves_per_minute = 10.0
levels = [6.0, 12.0]
direction = "up-down"
rest_s = 0.3
[limits]
peak_acceleration_m_s2 = 1500.0
"""


def _tone(x, f, fs):
    t = np.arange(len(x)) / fs
    return 2.0 / len(x) * np.dot(x - x.mean(), np.exp(-2j * np.pi * f * t))


def _curves(path):
    """Per sweep segment: (level, direction, freq[], |X/F|[], |F|[]) over 0.1 s windows,
    the frequency measured from the recorded drive's zero crossings."""
    out = []
    with h5py.File(path, "r", swmr=True) as f:
        g = f["runs/run001"]
        fs = float(g.attrs["sample_rate_hz"])
        segs = g["segments"][:]
        for s in segs[segs["kind"] == b"sweep"]:
            sl = slice(int(s["first_sample"]), int(s["last_sample"]) + 1)
            d, F, x = (g["channels"][k][sl].astype(float) for k in ("drive", "force", "displacement"))
            w = int(0.1 * fs)
            rows = []
            for k in range(0, len(d) - w, w):
                dd = d[k:k + w]
                z = np.flatnonzero((dd[:-1] < 0) & (dd[1:] >= 0))
                if len(z) < 3:
                    continue
                f0 = (len(z) - 1) * fs / (z[-1] - z[0])
                q = slice(k + z[0], k + z[-1])
                fz = _tone(F[q], f0, fs)
                rows.append((f0, abs(_tone(x[q], f0, fs) / fz), abs(fz)))
            r = np.array(rows)
            direction = "up" if r[-1, 0] > r[0, 0] else "down"
            order = np.argsort(r[:, 0])
            out.append((float(s["target_level"]), direction, r[order, 0], r[order, 1], r[order, 2]))
    return out


def _peak(freq, h):
    # smoothed over 5 windows, then the frequency of the maximum
    hs = np.convolve(h, np.ones(5) / 5, mode="same")
    return float(freq[2:-2][np.argmax(hs[2:-2])])


def test_sweep_up_down_two_levels_resonance_moves_with_level(tmp_path):
    plan = tmp_path / "fig2.toml"
    plan.write_text(PLAN)
    out = tmp_path / "SWEEP.h5"
    # real time, not --fast: with --fast the digitizer's thread advances the
    # physics as fast as it can, so how far it runs ahead of the level
    # controller's commands depends on the machine, and on a fast idle one the
    # control lagged through the resonance (level 9.5 N for a 6 N target)
    r = subprocess.run([RIGCTL, "run", str(plan), "--sim", "--out", str(out)],
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    assert "sweep at" in r.stdout            # status lines during the sweep
    curves = _curves(out)
    assert [(c[0], c[1]) for c in curves] == [(6.0, "up"), (6.0, "down"), (12.0, "up"),
                                              (12.0, "down")]
    peaks = {}
    for level, direction, freq, h, famp in curves:
        assert freq[0] < 38 and freq[-1] > 97                   # the whole band was swept
        err_db = 20 * np.log10(famp / level)
        assert np.mean(np.abs(err_db) <= 1.0) >= 0.9             # the tracked level held
        peaks[level, direction] = _peak(freq, h)
    # the resonance moves with level (here up: the larger motion reaches the
    # stiff sides of the free play)
    for direction in ("up", "down"):
        assert peaks[12.0, direction] - peaks[6.0, direction] > 8.0, peaks
    # up and down give different responses at the same frequency.  On the
    # simulated fin (in-gap damping ratio ~0.4, friction) there is no jump:
    # the difference is small (2-3 % at the lower level, where friction and
    # the preload matter most; < 1 % at the higher) and the peaks agree
    # within a few Hz -- not the pronounced hysteresis of the paper's Fig. 2.
    diffs = {}
    for level in (6.0, 12.0):
        (_, _, fu, hu, _), (_, _, fd, hd, _) = [c for c in curves if c[0] == level]
        grid = np.linspace(40, 95, 56)
        diffs[level] = float(np.max(np.abs(np.interp(grid, fu, hu) / np.interp(grid, fd, hd) - 1)))
        assert abs(peaks[level, "up"] - peaks[level, "down"]) < 5.0
    assert diffs[6.0] > 0.01, diffs
    print("receptance peaks [Hz]:", peaks, "largest up/down difference:", diffs)
