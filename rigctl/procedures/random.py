"""Segment kind ``random``: band-limited random drive at one RMS level (random plans).

:class:`~rigctl.level.RmsLevelController` iterates the drive on the RMS of
the control channel band-passed to the excitation band, measured over at
least 1 s and 20 periods of the band's low edge after 0.2 s of settling;
the recorded segment then stores the band-passed RMS achieved over it.
"""

from __future__ import annotations

import math

from ..level import RmsLevelController
from ..plans import PlannedSegment
from .base import RunContext, SegmentResult, procedure

__all__ = ["run_random"]


@procedure("random")
def run_random(run: RunContext, seg: PlannedSegment, n_segs: int) -> None:
    g = run.rig.generator
    assert seg.band_hz is not None       # PlannedSegment of kind "random" always has one
    lo, hi = seg.band_hz
    target, control, units = seg.level, run.plan.control_channel, seg.level_units
    ctl = RmsLevelController(target, run.max_drive_vpp, band_hz=(lo, hi), fs=run.fs,
                             initial_vpp=0.1, max_iterations=12)
    run.drive_on(lambda a: g.configure_noise(hi, a), ctl.propose())
    n_meas = int(max(1.0 * run.fs, 20 * run.fs / lo))
    while True:
        vpp = run.ramp_to(ctl.propose())
        c = run.effective_counter() + int(0.2 * run.fs)
        run.wait_counter(c + n_meas)
        level = ctl.level_of(run.ring.window(c, c + n_meas, control))
        ok = ctl.update(vpp, level)
        run.status_line(seg.index, n_segs, f"random {lo:g}-{hi:g} Hz level {target:g} {units}:"
                        f" drive {vpp:.4g} Vpp -> {level:.4g} ({ctl.error_db(level):+.2f} dB)")
        if ok:
            break
    start = run.effective_counter()
    n = int(round(seg.duration_s * run.fs))
    run.writer.begin_segment(seg.index, "random", target_level=target, level_units=units,
                             sample=start)
    run.wait_counter(start + n)
    x = run.ring.window(start, start + n, control)
    achieved = ctl.level_of(x) if x is not None else math.nan
    run.writer.end_segment(achieved_level=achieved, sample=start + n - 1)
    run.results.append(SegmentResult(seg.index, "random", math.nan, target, achieved, vpp,
                                     start, start + n - 1))
    run.status_line(seg.index, n_segs, f"random {seg.duration_s:g} s: achieved {achieved:.4g} "
                                       f"{units} (target {target:g})")
