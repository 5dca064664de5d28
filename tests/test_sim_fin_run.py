"""``rigctl run --sim --sim-config`` with ``[sim] structure = "fin"``: the run
file's force -> acceleration FRF carries the coupled fin's modes at the
reduced model's frequencies, and the hinge mode's frequency rises with level.

Each run goes through the whole instrument path (SCPI generator and
digitizer on TCP, amplifier and laser on pseudo-terminals, level control,
conditioning, HDF5), --fast."""

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.signal import csd, welch

from identify.fin.model import build_model
from identify.hinge import paper_hinge

RIGCTL = str(Path(sys.executable).parent / "rigctl")
K2 = paper_hinge().K2
LINEAR_TOML = f"""[sim]
structure = "fin"
[hinge]
K1 = {K2!r}
K3 = {K2!r}
Fc = 0.0
P = 0.0
C1 = 0.02
"""


@pytest.fixture(scope="module")
def model():
    return build_model()


def _run(tmp_path, name, sim_toml, *args):
    cfg = tmp_path / f"{name}.sim.toml"
    cfg.write_text(sim_toml)
    out = tmp_path / f"{name}.h5"
    r = subprocess.run([RIGCTL, "run", *args, "--sim", "--fast", "--sim-config", str(cfg),
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def _segments(path, kind):
    """(fs, [(segment row, force, acceleration)]) of the segments of ``kind``."""
    with h5py.File(path, "r") as f:
        g = f["runs/run001"]
        assert bool(g.attrs["complete"])
        rows = [s for s in g["segments"][:] if s["kind"].decode() == kind]
        ch = {c: g["channels"][c][:].astype(np.float64) for c in ("force", "acceleration")}
        counter = g["sample_counter"][:].astype(np.int64)
        fs = float(g.attrs["sample_rate_hz"])
    out = []
    for s in rows:
        i0 = int(np.searchsorted(counter, int(s["first_sample"])))
        i1 = int(np.searchsorted(counter, int(s["last_sample"]))) + 1
        out.append((s, ch["force"][i0:i1], ch["acceleration"][i0:i1]))
    return fs, out


def h1(F, A, fs):
    """H1 = G_FA / G_FF, 1 Hz lines."""
    f, Gff = welch(F, fs, nperseg=int(fs))
    _, Gfa = csd(F, A, fs, nperseg=int(fs))
    return f, Gfa / Gff


def one_mode_hz(f, H, lo, hi):
    """Natural frequency of a one-mode fit of the accelerance on [lo, hi]:
    the dynamic stiffness -w^2/H = k - m w^2 + i c w, least squares on its real part."""
    b = (f >= lo) & (f <= hi)
    w = 2 * np.pi * f[b]
    D = -w ** 2 / H[b]
    k, m = np.linalg.lstsq(np.column_stack([np.ones(w.size), -w ** 2]), D.real, rcond=None)[0]
    return float(np.sqrt(k / m) / (2 * np.pi))


def test_random_run_shows_the_fin_modes_at_the_model_frequencies(tmp_path, model):
    """Linear hinge K2, 2 N rms 10-1500 Hz: the H1 peaks of the first three
    modes within 1 % plus half a line (1 Hz lines), a one-mode fit of the first within 1 %."""
    out = _run(tmp_path, "wide", LINEAR_TOML, "random", "--levels", "2", "--level-units", "N",
               "--band", "10,1500", "--duration", "6", "--rest", "0.1")
    fs, segs = _segments(out, "random")
    (_, F, A), = segs
    f, H = h1(F, A, fs)
    fm = model.frequencies_hz(K2, 3)
    for fk in fm:
        b = (f >= 0.8 * fk) & (f <= 1.2 * fk)
        peak = f[b][np.argmax(np.abs(H[b]))]
        # 1 % of the mode plus half a 1 Hz line: the peak can only sit on a line
        assert abs(peak - fk) < 0.01 * fk + 0.5 * (f[1] - f[0]), (peak, fk)
    assert abs(one_mode_hz(f, H, 30, 120) / fm[0] - 1) < 0.01


def accelerance(m, k_hinge, c1, f_hz):
    w = 2 * np.pi * f_hz
    C = m.C + c1 * np.outer(m.e, m.e)
    return -w * w * (m.b_tip @ np.linalg.solve(m.K(k_hinge) - w * w * m.M + 1j * w * C, m.b_tip))


def _phasor(y, f_hz, fs):
    t = np.arange(y.size) / fs
    Aq = np.column_stack([np.cos(2 * np.pi * f_hz * t), np.sin(2 * np.pi * f_hz * t), np.ones_like(t)])
    c = np.linalg.lstsq(Aq, y, rcond=None)[0]
    return c[0] - 1j * c[1]


def test_stepped_sine_run_measures_the_models_accelerance(tmp_path, model):
    """Linear hinge K2, 1 N dwells below, at and above the first mode: the
    recorded force -> acceleration ratio within 2 % and 2 degrees of the
    reduced model's tip accelerance."""
    freqs = (50.0, 61.3, 75.0)
    out = _run(tmp_path, "ss", LINEAR_TOML, "stepped-sine", "--frequencies", ",".join(map(str, freqs)),
               "--levels", "1", "--dwell", "0.5", "--settle", "0.3", "--rest", "0.1")
    fs, segs = _segments(out, "sine")
    assert len(segs) == 3
    for s, F, A in segs:
        fz = float(s["frequency_hz"])
        H = _phasor(A, fz, fs) / _phasor(F, fz, fs)
        ref = accelerance(model, K2, 0.02, fz)
        assert abs(abs(H) / abs(ref) - 1) < 0.02, (fz, H, ref)
        assert abs(np.angle(H / ref, deg=True)) < 2.0, (fz, H, ref)


def test_hinge_mode_frequency_rises_with_level(tmp_path, model):
    """The paper's hinge (Table 1, friction off so the lowest level is not
    stuck): random 10-400 Hz at 1, 4 and 16 N rms; the one-mode frequency
    starts near the in-gap K2 value and rises monotonically towards K1/K3."""
    plan = tmp_path / "rnd.toml"
    plan.write_text('kind = "random"\nlevel_units = "N"\nband_hz = [10.0, 400.0]\n'
                    'levels_rms = [1.0, 4.0, 16.0]\nduration_s = 4.0\nrest_s = 0.2\n'
                    '[limits]\npeak_acceleration_m_s2 = 5000.0\nforce_n = 200.0\n')
    out = _run(tmp_path, "lev", '[sim]\nstructure = "fin"\n[hinge]\nFc = 0.0\n', str(plan))
    fs, segs = _segments(out, "random")
    fn = [one_mode_hz(*h1(F, A, fs), 30, 200) for _, F, A in segs]
    f_k2 = model.frequencies_hz(K2)[0]
    f_k1 = model.frequencies_hz(paper_hinge().K1)[0]
    assert abs(fn[0] / f_k2 - 1) < 0.05, fn
    assert fn[0] < fn[1] < fn[2] < f_k1, fn
    # each step up is well beyond the fit's scatter (a few Hz)
    assert min(np.diff(fn)) > 5.0, fn


def test_a_broken_limit_on_the_fin_rig_stops_the_drive(tmp_path):
    """The rig's safety is the same on the fin: 10 N at the first mode puts
    ~1000 m/s^2 on the tip, past a 50 m/s^2 acceleration limit; the run
    stops (exit 3), the drive goes off and the run file says incomplete."""
    plan = tmp_path / "ss.toml"
    plan.write_text('kind = "stepped-sine"\nlevel_units = "N"\nfrequencies_hz = [61.3]\nlevels = [10.0]\n'
                    'dwell_s = 1.0\nsettle_s = 0.2\n[limits]\npeak_acceleration_m_s2 = 50.0\n')
    cfg = tmp_path / "fin.sim.toml"
    cfg.write_text(LINEAR_TOML)
    out = tmp_path / "stop.h5"
    r = subprocess.run([RIGCTL, "run", str(plan), "--sim", "--fast", "--sim-config", str(cfg),
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stdout + r.stderr
    text = r.stdout + r.stderr
    assert "peak acceleration" in text and "generator output off" in text and "amplifier disabled" in text
    with h5py.File(out, "r") as f:
        assert not bool(f["runs/run001"].attrs["complete"])
