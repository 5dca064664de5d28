"""Offline recordings from the simulated rig (no servers, no files).

``simulate_recording(config, plan)`` drives ``RigPhysics`` through a list of
sine segments the way a stepped-sine run does (rest, settle, record, rest,
...), converts the digitized volts back to SI through the nominal
sensitivities, and returns an ``identify.recording.Recording`` with its
segments marked. ``paper_stepped_sine_plan()`` is the paper's test: 5, 15,
30 and 50 Hz at eight levels each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from identify.recording import Recording, Segment

from .config import CHANNELS, RigConfig
from .physics import RigPhysics
from .sensors import filter_group_delay_s

#: Channels a recording carries, mapped to the ``Recording`` quantity names.
RECORDED = {"force": "force", "displacement": "displacement", "acceleration": "acceleration"}

#: Generator amplitude span [Vpp] per paper frequency, lowest and highest of
#: eight geometrically spaced levels, for the default rig. Chosen by
#: simulation so every frequency runs from inside the free play to well
#: outside it on both sides:
#:
#: ====  ============  ====================  =========================
#: Hz    Vpp span      lowest level           highest level
#: ====  ============  ====================  =========================
#: 5     0.17 - 1.75   |M| ~0.5 N*m, theta    |M| ~6 N*m, theta
#:                     -0.006..0.003 rad      -0.020..+0.029 rad
#: 15    0.17 - 1.75   in the gap             -0.020..+0.029 rad
#: 30    0.20 - 2.00   in the gap             -0.018..+0.027 rad
#: 50    0.25 - 3.00   in the gap             -0.021..+0.029 rad
#: ====  ============  ====================  =========================
#:
#: (free play: s1 = -0.0048, s2 = +0.0194 rad; the preload P < 0 parks the
#: fin near s1, so the lowest levels touch s1 at most.)
PAPER_LEVELS_VPP = {5.0: (0.17, 1.75), 15.0: (0.17, 1.75), 30.0: (0.20, 2.00), 50.0: (0.25, 3.00)}


@dataclass(frozen=True)
class SineStep:
    """One stepped-sine segment: generator frequency, amplitude and the
    recorded (steady) duration."""

    frequency_hz: float
    amplitude_vpp: float
    duration_s: float
    offset_v: float = 0.0


def paper_stepped_sine_plan(duration_s: float = 1.0, n_levels: int = 8,
                            frequencies_hz=(5.0, 15.0, 30.0, 50.0)) -> list[SineStep]:
    """The paper's stepped-sine test: each frequency at ``n_levels``
    geometrically spaced generator amplitudes (see ``PAPER_LEVELS_VPP``),
    lowest level first. ``duration_s`` is the recorded part of each step."""
    plan = []
    for f in frequencies_hz:
        lo, hi = PAPER_LEVELS_VPP[float(f)]
        for vpp in np.geomspace(lo, hi, n_levels):
            plan.append(SineStep(float(f), float(round(vpp, 4)), float(duration_s)))
    return plan


def _as_step(seg) -> SineStep:
    if isinstance(seg, SineStep):
        return seg
    if isinstance(seg, dict):
        return SineStep(**seg)
    return SineStep(*seg)


def simulate_recording(config: RigConfig | None, plan_segments, rest_s: float = 0.2, settle_s: float = 0.5,
                       whole_periods: bool = True, block_samples: int = 8192, with_truth: bool = False):
    """Run the rig offline through ``plan_segments`` and return a ``Recording``.

    Timeline: rest (output off) then, per segment, settle (drive on, not
    marked) -> recorded steady part (kind "sine") -> rest (kind "rest").
    With ``whole_periods`` the steady part is rounded to a whole number of
    drive periods (to the nearest sample). The amplifier is enabled at the
    configured gain for the run.

    ``plan_segments``: SineStep, (frequency_hz, amplitude_vpp, duration_s[,
    offset_v]) tuples or dicts. With ``with_truth`` returns (recording, truth)
    where truth holds the SI truth channels of the whole run.
    """
    cfg = config if config is not None else RigConfig()
    steps = [_as_step(s) for s in plan_segments]
    ph = RigPhysics(cfg)
    fs = ph.fs
    ph.set_amplifier(True, cfg.amplifier.gain_v_per_v)
    chunks: dict[str, list] = {ch: [] for ch in CHANNELS}
    truth_chunks: dict[str, list] = {}
    segments: list[Segment] = []
    events: list[dict] = []
    n_total = 0

    def run(n: int):
        nonlocal n_total
        left = n
        while left > 0:
            k = min(block_samples, left)
            out = ph.advance(k, with_truth=with_truth)
            for ch in CHANNELS:
                chunks[ch].append(out[ch])
            if with_truth:
                for key in ("theta", "theta_dot", "theta_ddot", "moment", "force_n", "stuck",
                            "generator_v", "coil_current_a"):
                    truth_chunks.setdefault(key, []).append(out[key])
            for ch, over in ph.last_overload.items():
                if over:
                    events.append(dict(sample=n_total, kind="overload", channel=ch))
            if ph.laser_alarm:
                events.append(dict(sample=n_total, kind="laser_out_of_range"))
            fault = ph.amplifier_state()["fault"]
            if fault and not any(e.get("kind") == "amplifier_trip" for e in events):
                events.append(dict(sample=n_total, kind="amplifier_trip", fault=fault))
            n_total += k
            left -= k

    def rest(n: int):
        ph.set_drive("SIN", 1.0, 0.0, 0.0, output_on=False)
        first = n_total
        run(n)
        segments.append(Segment(index=len(segments), kind="rest", first=first, last=n_total - 1))

    n_rest = int(round(rest_s * fs))
    if n_rest:
        rest(n_rest)
    for step in steps:
        ph.set_drive("SIN", step.frequency_hz, step.amplitude_vpp, step.offset_v, output_on=True)
        run(int(round(settle_s * fs)))
        if whole_periods and step.frequency_hz > 0:
            periods = max(1, int(round(step.duration_s * step.frequency_hz)))
            n_rec = int(round(periods * fs / step.frequency_hz))
        else:
            n_rec = int(round(step.duration_s * fs))
        first = n_total
        run(n_rec)
        segments.append(Segment(index=len(segments), kind="sine", first=first, last=n_total - 1,
                                frequency_hz=step.frequency_hz, target_level=step.amplitude_vpp,
                                level_units="Vpp"))
        if n_rest:
            rest(n_rest)

    volts = {ch: np.concatenate(chunks[ch]) if chunks[ch] else np.zeros(0) for ch in CHANNELS}
    # Achieved level: the digitized drive's peak-to-peak over the steady part.
    for seg in segments:
        if seg.kind == "sine":
            d = volts["drive"][seg.slice()]
            seg.achieved_level = float(d.max() - d.min()) / cfg.sensors.drive.sensitivity
    sensors = ph.sensors
    channels = {name: sensors.to_si(ch, volts[ch]) for ch, name in RECORDED.items()}
    calibration = {}
    clipped = {}
    bits = cfg.digitizer.bits
    for ch, name in RECORDED.items():
        s = cfg.sensors.get(ch)
        rng_v = sensors.ranges[CHANNELS.index(ch)]
        calibration[name] = dict(sensitivity_v_per_unit=s.sensitivity, unit=s.unit, range_v=float(rng_v),
                                 noise_v_rms=s.noise_v_rms, offset_v=s.offset_v, latency_s=s.latency_s,
                                 bits=bits)
        lsb = 2.0 * rng_v / 2.0 ** bits
        v = volts[ch]
        frac = float(np.mean(np.abs(v) >= rng_v - 1.5 * lsb)) if v.size else 0.0
        if frac > 0:
            clipped[name] = frac
    metadata = dict(
        simulated=True,
        generator="rigctl.sim.record.simulate_recording",
        rig_config=cfg.to_dict(),
        plan=[dict(frequency_hz=s.frequency_hz, amplitude_vpp=s.amplitude_vpp, duration_s=s.duration_s,
                   offset_v=s.offset_v) for s in steps],
        rest_s=rest_s, settle_s=settle_s,
        hinge_truth=cfg.hinge.as_dict(),
        inertia_kg_m2=cfg.hinge.J,
        anti_alias_delay_s=filter_group_delay_s(cfg),
        amplifier=ph.amplifier_state(),
        event_counts=dict(ph.event_counts),
    )
    rec = Recording(source="simulated rig", sample_rate_hz=fs, channels=channels, segments=segments,
                    events=events, metadata=metadata, arm_length_m=cfg.arm_length_m,
                    calibration=calibration, clipped=clipped)
    if with_truth:
        truth = {k: np.concatenate(v) for k, v in truth_chunks.items()}
        return rec, truth
    return rec
