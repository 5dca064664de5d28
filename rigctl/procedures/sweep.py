"""Segment kind ``sweep``: a logarithmic sine sweep at one level (sweep plans).

The level is first brought to the target at the start frequency, as for a
dwell; then the frequency steps once per block along the sweep law while
:class:`~rigctl.level.SweepTracker` corrects the drive (a warning event
when it clips at the drive limit).
"""

from __future__ import annotations

from ..level import SineLevelController, SweepTracker, tone, whole_cycles
from ..plans import PlannedSegment
from .base import RunContext, SegmentResult, procedure
from .sine import control_sine

__all__ = ["run_sweep"]


@procedure("sweep")
def run_sweep(run: RunContext, seg: PlannedSegment, n_segs: int) -> None:
    g = run.rig.generator
    f0, f1, T = seg.frequency_hz, seg.stop_hz, seg.duration_s
    target, control, units = seg.level, run.plan.control_channel, seg.level_units
    ctl = SineLevelController(target, run.max_drive_vpp, initial_vpp=0.05)
    run.drive_on(lambda a: g.configure_sine(f0, a), ctl.propose())
    vpp, _ = control_sine(run, f0, ctl)
    tracker = SweepTracker(target, run.max_drive_vpp, initial_vpp=vpp)
    start = run.effective_counter()
    n_total = int(round(T * run.fs))
    run.writer.begin_segment(seg.index, "sweep", frequency_hz=f0, target_level=target,
                             level_units=units, sample=start)
    run.status_line(seg.index, n_segs, f"sweep {f0:g} -> {f1:g} Hz in {T:.1f} s at "
                                       f"{target:g} {units} (drive {vpp:.4g} Vpp)")
    tick = run.block
    c = start
    clipped_once = False
    last_print = start
    while c < start + n_total:
        # The step takes effect where the stream will be when it lands
        # (effective_counter), which may be ahead of the block last waited
        # for: scheduling by that sample keeps the drive on the sweep's
        # law instead of lagging it by the acquisition's lead.
        t = min(max(c, run.effective_counter()) - start, n_total) / run.fs
        f = f0 * (f1 / f0) ** (t / T)
        run.gen(lambda: setattr(g, "frequency", f))
        c_next = c + tick
        run.wait_counter(c_next)
        n_win = whole_cycles(max(tick, int(2 * run.fs / f)) + 1, run.fs, f, 1)
        x = run.ring.window(c_next - n_win, c_next, control)
        if x is not None and c_next - n_win >= start:
            level, _ = tone(x, run.fs, f)
            new = tracker.update(level)
            if abs(new - run.drive_vpp) > 1e-4:
                run.set_amplitude(new)
            if tracker.clipping and not clipped_once:
                clipped_once = True
                run.event("warning", f"segment {seg.index}: drive at its limit "
                                     f"{run.max_drive_vpp:g} Vpp near {f:.1f} Hz; level "
                                     f"{level:.4g} {units} below target")
        if c_next - last_print >= 2.0 * run.fs:
            last_print = c_next
            run.status_line(seg.index, n_segs, f"sweep at {f:7.2f} Hz: level "
                            f"{tracker.level:.4g} {units} (target {target:g}), drive "
                            f"{run.drive_vpp:.4g} Vpp")
        c = c_next
    run.writer.end_segment(achieved_level=tracker.level, sample=start + n_total - 1)
    run.results.append(SegmentResult(seg.index, "sweep", f0, target, tracker.level,
                                     run.drive_vpp, start, start + n_total - 1))
    run.event("segment_end", f"segment {seg.index}: sweep {f0:g} -> {f1:g} Hz done")
