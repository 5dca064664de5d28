"""rigctl run of a random plan on the simulated rig: RmsLevelController
brings the band-passed RMS of the control channel to each target, and the
recorded segment's RMS, computed here from the file, holds it."""

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt
from sim_runs import run_on_sim, segments_with_samples

from rigctl.level import TOLERANCE_DB, RmsLevelController, db
from rigctl.plans import load_plan

#: Allowed error of the recorded segment's RMS [dB]: the controller's
#: ±0.5 dB, judged on a 1 s window whose RMS estimate scatters by about
#: 1/(2 sqrt(B T)) ~ 4 % (0.3 dB, more for the resonance's narrower band),
#: plus the recorded segment's own scatter: 3 sigma beyond the 0.5 dB.
RECORDED_TOL_DB = 1.5


def test_rms_level_controller_measures_the_band_passed_rms():
    fs = 4096.0
    t = np.arange(int(4 * fs)) / fs
    inband = np.sqrt(2) * np.sin(2 * np.pi * 50.0 * t)           # RMS 1
    outband = 3.0 * np.sin(2 * np.pi * 1500.0 * t) + 2.0          # removed by the band-pass
    ctl = RmsLevelController(1.0, 5.0, band_hz=(20.0, 200.0), fs=fs, initial_vpp=0.1)
    assert ctl.level_of(inband + outband) == pytest.approx(1.0, rel=0.01)
    assert ctl.tolerance_db == TOLERANCE_DB == 0.5


def test_random_segments_reach_their_rms_targets(tmp_path):
    plan = load_plan("random", {"levels": [3.0, 8.0], "band_hz": [20.0, 200.0],
                                "duration_s": 2.0, "rest_s": 0.1}, simulated=True)
    _, lines = run_on_sim(plan, tmp_path / "RUN.h5")
    fs, segs = segments_with_samples(tmp_path / "RUN.h5", "random", "acceleration")
    assert [float(s["target_level"]) for s, _ in segs] == [3.0, 8.0]
    sos = butter(2, [20.0 / (fs / 2), 200.0 / (fs / 2)], btype="band", output="sos")
    for s, acc in segs:
        target = float(s["target_level"])
        x = sosfiltfilt(sos, acc)
        got = float(np.sqrt(np.mean((x - x.mean()) ** 2)))
        assert len(acc) == round(2.0 * fs)
        assert got == pytest.approx(float(s["achieved_level"]), rel=1e-3)
        assert abs(db(got / target)) <= RECORDED_TOL_DB, (got, target)
    # the level control converged on each level: its last status line says within 0.5 dB
    for target in (3, 8):
        steps = [ln for ln in lines if f"level {target:g} m/s^2_rms: drive" in ln]
        assert steps, lines
        err_db = float(steps[-1].rsplit("(", 1)[1].split(" dB")[0])
        assert abs(err_db) <= TOLERANCE_DB
