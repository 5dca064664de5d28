"""A plan kind is one module: its plan (keys, validation, segments) and the
procedure of its segments, registered by kind.  The kind here is defined
ONLY in this test module, and runs through rigctl's engine on the
simulated rig like a built-in one."""

import dataclasses
from dataclasses import dataclass, field

import pytest
from sim_runs import run_on_sim, segments_with_samples

from rigctl.level import SineLevelController, db, tone
from rigctl.plans import (
    PlanBase,
    PlanError,
    PlannedSegment,
    check_frequency,
    load_plan,
    plan_from_dict,
    plan_kind,
)
from rigctl.procedures import PROCEDURES, SegmentResult, procedure
from rigctl.procedures.sine import control_sine


@plan_kind
@dataclass(kw_only=True)
class ToneBurst(PlanBase):
    """At each level: level control at one frequency, then a recorded burst
    of a whole number of cycles."""

    kind = "tone-burst"
    frequency_hz: float = 30.0
    levels: list[float] = field(default_factory=list)
    cycles: int = 12

    def check_kind(self, source):
        check_frequency("frequency_hz", self.frequency_hz, self.sample_rate_hz, source)
        if self.cycles < 1:
            raise PlanError(f"cycles = {self.cycles!r}: expected a whole number >= 1", source)
        return self.frequency_hz

    def segments(self):
        return [PlannedSegment(i, "burst", self.frequency_hz, float(a), self.level_units, 0.0,
                               self.cycles / self.frequency_hz, self.rest_s)
                for i, a in enumerate(self.levels)]


@procedure("burst")
def run_burst(run, seg, n_segs):
    f, g = seg.frequency_hz, run.rig.generator
    ctl = SineLevelController(seg.level, run.max_drive_vpp, initial_vpp=0.05)
    run.drive_on(lambda a: g.configure_sine(f, a), ctl.propose())
    vpp, _ = control_sine(run, f, ctl)
    start = run.effective_counter()
    n = int(round(seg.duration_s * run.fs))
    run.writer.begin_segment(seg.index, "burst", frequency_hz=f, target_level=seg.level,
                             level_units=seg.level_units, sample=start)
    run.wait_counter(start + n)
    achieved = tone(run.ring.window(start, start + n, run.plan.control_channel), run.fs, f)[0]
    run.writer.end_segment(achieved_level=achieved, sample=start + n - 1)
    run.results.append(SegmentResult(seg.index, "burst", f, seg.level, achieved, vpp, start,
                                     start + n - 1))
    run.status_line(seg.index, n_segs, f"burst {f:g} Hz: achieved {achieved:.4g} {seg.level_units}")


def test_the_kind_is_registered_and_validated_like_a_built_in_one(tmp_path):
    assert PROCEDURES["burst"] is run_burst
    plan = plan_from_dict({"kind": "tone-burst", "levels": [10.0], "cycles": 6})
    assert isinstance(plan, ToneBurst) and plan.cycles == 6
    # a stepped sine's cycles replace its dwell_s; a kind without dwell_s gains none
    assert set(vars(plan)) == {f.name for f in dataclasses.fields(ToneBurst)}
    plan.validate(simulated=True)
    assert plan.control_channel == "force"            # the common keys work for it too
    with pytest.raises(PlanError, match=r"cycles = 0: expected a whole number >= 1"):
        plan_from_dict({"kind": "tone-burst", "levels": [10.0], "cycles": 0}).validate(
            simulated=True)
    with pytest.raises(PlanError, match=r"frequency_hz = 9000.0 Hz: expected 0 < f <= 4608 Hz"):
        plan_from_dict({"kind": "tone-burst", "levels": [10.0],
                        "frequency_hz": 9000.0}).validate(simulated=True)
    # the levels are checked against the limits as for every kind
    with pytest.raises(PlanError, match=r"levels\[1\] = 150 N: peak force 150 N exceeds"):
        plan_from_dict({"kind": "tone-burst", "levels": [10.0, 150.0]}).validate(simulated=True)
    # its keys are read by their annotation: a list where a number belongs is refused
    with pytest.raises(PlanError, match=r"cycles = \[3\]: expected a number"):
        plan_from_dict({"kind": "tone-burst", "levels": [10.0], "cycles": [3]})
    with pytest.raises(PlanError, match=r"unknown key 'dwell_s' for a tone-burst plan"):
        plan_from_dict({"kind": "tone-burst", "levels": [10.0], "dwell_s": 1.0})
    # a TOML file names it as it names a built-in kind
    path = tmp_path / "burst.toml"
    path.write_text('kind = "tone-burst"\nlevels = [12.0]\nfrequency_hz = 15.0\n')
    assert isinstance(load_plan(path, simulated=True), ToneBurst)
    with pytest.raises(PlanError, match=r"kind = 'tone-bust': expected one of .*tone-burst"):
        plan_from_dict({"kind": "tone-bust"})


def test_a_kind_defined_here_runs_through_the_engine_on_the_simulated_rig(tmp_path):
    plan = plan_from_dict({"kind": "tone-burst", "levels": [8.0, 20.0], "frequency_hz": 30.0,
                           "cycles": 15, "rest_s": 0.1})
    plan.validate(simulated=True)
    eng, lines = run_on_sim(plan, tmp_path / "RUN.h5")
    assert [r.kind for r in eng.results] == ["burst", "burst"]
    assert any("seg 2/2 burst 30 Hz: achieved" in s for s in lines)
    fs, segs = segments_with_samples(tmp_path / "RUN.h5", "burst", "force")
    assert [int(s["index"]) for s, _ in segs] == [0, 1]
    for (s, force), want in zip(segs, [8.0, 20.0]):
        # the level control reused from the sine kind holds the target within its 0.5 dB
        assert s["target_level"] == pytest.approx(want)
        assert abs(db(s["achieved_level"] / want)) <= 0.5
        # and the recorded burst is 15 whole cycles at that level (from the file itself)
        assert len(force) == round(15 * fs / 30.0)
        assert tone(force, fs, 30.0)[0] == pytest.approx(float(s["achieved_level"]), rel=1e-3)
