"""Segment kind ``sine``: a dwell at one frequency and level (stepped-sine plans).

Level control by :class:`~rigctl.level.SineLevelController` (each level
starts from the previous level's gain at that frequency), then a settling
time at level and a recorded dwell of whole cycles whose achieved level is
stored with the segment.
"""

from __future__ import annotations

import math
from typing import Callable

from ..level import SineLevelController, db, tone, whole_cycles
from ..plans import PlannedSegment
from .base import RunContext, SegmentResult, procedure

__all__ = ["run_sine", "control_sine", "measure_tone"]

#: run.memory key: frequency -> control level per Vpp found by the last level there
GAIN_KEY = "sine.gain_per_vpp"


def measure_tone(run: RunContext, f: float, n_meas: int, settle_n: int, channel: str) -> float:
    """Amplitude at ``f`` of ``channel`` over ``n_meas`` samples after ``settle_n``."""
    c = run.effective_counter() + settle_n
    run.wait_counter(c + n_meas)
    x = run.ring.window(c, c + n_meas, channel)
    return tone(x, run.fs, f)[0]


def control_sine(run: RunContext, f: float, ctl: SineLevelController,
                 on_step: Callable[[float, float, bool], None] | None = None) -> tuple[float, float]:
    """Iterate ``ctl`` at ``f`` until the level is within tolerance: measure
    over whole cycles (at least 0.1 s and 2 cycles) after 3 cycles or 0.1 s
    of settling.  Returns (drive Vpp, level); LevelNotReachable propagates."""
    per = run.fs / f
    n_meas = whole_cycles(int(max(0.1 * run.fs, 2 * per)) + int(per), run.fs, f, 2)
    settle_n = int(max(0.1 * run.fs, 3 * per))
    while True:
        vpp = run.ramp_to(ctl.propose())
        level = measure_tone(run, f, n_meas, settle_n, run.plan.control_channel)
        ok = ctl.update(vpp, level)
        if on_step is not None:
            on_step(vpp, level, ok)
        if ok:
            return vpp, level


@procedure("sine")
def run_sine(run: RunContext, seg: PlannedSegment, n_segs: int) -> None:
    g = run.rig.generator
    f, target, control = seg.frequency_hz, seg.level, run.plan.control_channel
    units = seg.level_units
    per = run.fs / f
    gain_guess: dict[float, float] = run.memory.setdefault(GAIN_KEY, {})
    gpv = gain_guess.get(f)
    init = (target / gpv) if gpv else 0.05
    ctl = SineLevelController(target, run.max_drive_vpp, initial_vpp=init)
    run.drive_on(lambda a: g.configure_sine(f, a), ctl.propose())
    run.event("drive", f"segment {seg.index}: sine {f:g} Hz, target {target:g} {units}")

    def step(vpp: float, level: float, ok: bool) -> None:
        run.status_line(seg.index, n_segs,
                        f"sine {f:g} Hz level {target:g} {units}: drive {vpp:.4g} Vpp -> "
                        f"{level:.4g} {units} ({ctl.error_db(level):+.2f} dB)"
                        + (" ok" if ok else ""))
        if level > 0:
            gain_guess[f] = level / vpp

    vpp, level = control_sine(run, f, ctl, step)
    run.event("level", f"segment {seg.index}: {level:.4g} {units} at {vpp:.4g} Vpp "
                       f"({ctl.error_db(level):+.2f} dB) after {ctl.iterations} step(s)")
    # settle at level, then the recorded dwell of whole cycles
    settle = int(round(seg.settle_s * run.fs))
    n_dwell = int(round(max(1, round(seg.duration_s * f)) * per))
    start = max(run.effective_counter(), (run.ring.end or 0)) + settle
    run.writer.begin_segment(seg.index, "sine", frequency_hz=f, target_level=target,
                             level_units=units, sample=start)
    run.status_line(seg.index, n_segs, f"sine {f:g} Hz recording a {n_dwell / run.fs:.3g} s "
                                       f"dwell after {seg.settle_s:g} s settling")
    run.wait_counter(start + n_dwell)
    m0 = start + n_dwell - whole_cycles(min(n_dwell, run.ring.cap // 2), run.fs, f, 1)
    x = run.ring.window(m0, start + n_dwell, control)
    achieved = tone(x, run.fs, f)[0] if x is not None else math.nan
    d = run.ring.window(m0, start + n_dwell, "drive") if "drive" in run.labels else None
    drive_pk = tone(d, run.fs, f)[0] if d is not None else math.nan
    run.writer.end_segment(achieved_level=achieved, sample=start + n_dwell - 1)
    err = db(achieved / target) if achieved > 0 else -math.inf
    run.event("segment_end", f"segment {seg.index}: sine {f:g} Hz, drive {vpp:.4g} Vpp "
                             f"({drive_pk:.4g} V peak measured), achieved {achieved:.4g} "
                             f"{units} ({err:+.2f} dB)")
    if abs(err) > ctl.tolerance_db:
        run.event("warning", f"segment {seg.index}: dwell level {err:+.2f} dB off target")
    run.results.append(SegmentResult(seg.index, "sine", f, target, achieved, vpp, start,
                                     start + n_dwell - 1))
    run.status_line(seg.index, n_segs,
                    f"sine {f:g} Hz dwell {n_dwell / run.fs:.3g} s: target {target:g} {units}, "
                    f"achieved {achieved:.4g} {units} ({err:+.2f} dB), drive {vpp:.4g} Vpp")
