"""The simulated rig's physics, identified by identify's own fit: a stepped
sine through shaker, stinger and sensors gives back the configured hinge
within the Table 1 tolerances."""

import pytest

from identify.fit import fit_recording
from identify.hinge import TABLE1_AVERAGE
from rigctl.sim.config import RigConfig
from rigctl.sim.record import paper_stepped_sine_plan, simulate_recording
from tolerances import table1_errors


@pytest.fixture(scope="module")
def rig_report():
    rec = simulate_recording(RigConfig(sample_rate_hz=5120.0), paper_stepped_sine_plan(duration_s=1.0))
    return rec, fit_recording(rec, n_boot=0)


def test_rig_recording_identifies_configured_hinge(rig_report):
    rec, rep = rig_report
    assert len(rep.per_frequency) == 4
    bad = [f"{r.frequency_hz:.0f} Hz: {b}" for r in rep.per_frequency
           for b in table1_errors(r, TABLE1_AVERAGE)]
    assert not bad, "\n".join(bad)


def test_known_laser_latency_is_undone(rig_report):
    rec, rep = rig_report
    # The laser's documented 0.2 ms latency: left in, C1 comes out ~24 % high.
    assert rec.calibration["displacement"]["latency_s"] > 0
    from dataclasses import replace
    cal = {k: dict(v) for k, v in rec.calibration.items()}
    cal["displacement"]["latency_s"] = 0.0
    biased = fit_recording(replace(rec, calibration=cal), n_boot=0)
    c1 = TABLE1_AVERAGE["C1"]
    assert max(abs(r.params["C1"] / c1 - 1) for r in biased.per_frequency) > 0.15
    assert max(abs(r.params["C1"] / c1 - 1) for r in rep.per_frequency) < 0.05
