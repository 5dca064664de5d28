"""safety.ramp: the one amplitude ramp of rigctl run, the shutdown and rigctl check."""

import pytest

from rigctl.safety import MIN_AMPLITUDE_VPP, ramp


def _ramp(a0, a1, steps, **kw):
    seen = []

    def pause():
        seen.append("pause")
    ramp(lambda v: seen.append(v), a0, a1, steps, pause, **kw)
    return seen


def test_ramp_up_from_zero_steps_evenly_and_pauses_after_each_step():
    seen = _ramp(0.0, 0.3, 10)
    amps = [v for v in seen if v != "pause"]
    assert amps == pytest.approx([max(MIN_AMPLITUDE_VPP, 0.03 * k) for k in range(1, 11)])
    assert seen[1::2] == ["pause"] * 10          # set, pause, set, pause ...


def test_ramp_ends_on_its_target_and_may_skip_the_last_pause():
    seen = _ramp(2.0, 0.5, 3, pause_after_last=False)
    assert [v for v in seen if v != "pause"] == pytest.approx([1.5, 1.0, 0.5])
    assert seen.count("pause") == 2 and seen[-1] == pytest.approx(0.5)


def test_shutdown_law_stops_one_step_short_of_zero():
    # the shutdown ramps a0 down to a0/8 in 7 steps; output off is the 8th step
    a0 = 4.0
    amps = [v for v in _ramp(a0, a0 / 8, 7) if v != "pause"]
    assert amps == pytest.approx([a0 * (1 - k / 8) for k in range(1, 8)])


def test_ramp_never_commands_less_than_the_generator_minimum():
    amps = [v for v in _ramp(0.004, 0.0, 4) if v != "pause"]
    assert min(amps) == MIN_AMPLITUDE_VPP and amps[0] == pytest.approx(0.003)
