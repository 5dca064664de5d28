"""Simulated shaker recordings with a known hinge, for tests, fixtures and
benchmarks: the stepped-sine test of the paper measured through a sensor
chain (anti-alias filter, noise floor, 24-bit ADC), written as an ordinary
:class:`~identify.recording.Recording`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from .hinge import paper_hinge
from .recording import Recording, Segment
from .simulate import ExtraTerms, simulate_hinge

#: The paper's test: four excitation frequencies [Hz] x eight levels.
PAPER_FREQUENCIES_HZ = (5.0, 15.0, 30.0, 50.0)
#: Moment amplitudes [N*m] from inside the free-play gap to well outside it
#: on both sides (the gap ends at about -0.1 and +1.4 N*m of elastic moment).
PAPER_LEVELS_NM = tuple(np.round(np.geomspace(0.8, 6.0, 8), 3))


@dataclass
class SensorChain:
    """What stands between the physics and the samples in the file.

    noise_frac: white noise std as a fraction of each channel's RMS.
    noise_reference: "segment" takes that RMS per recorded segment (the
        signal-to-noise ratio a test engineer gets by ranging each channel
        for each dwell; rests get the floor of the quietest segment);
        "record" takes it over the whole recording (one fixed floor, so
        small levels and, for acceleration, low frequencies are noisier).
    aa_cutoff_frac: anti-alias cutoff as a fraction of the output sample rate,
        a linear-phase FIR applied to every channel alike (as a sigma-delta
        digitizer does).
    adc_bits / range_margin: quantisation over a range of range_margin times
        the channel's peak.
    delays_s: per-channel lag [s] (e.g. laser latency); positive lags.
    """

    noise_frac: float = 0.01
    noise_reference: str = "segment"
    aa_cutoff_frac: float = 0.45
    adc_bits: int = 24
    range_margin: float = 1.25
    delays_s: dict = field(default_factory=dict)


def stepped_sine_moment(frequencies_hz, levels, sample_rate_hz, *, cycles=None,
                        min_duration_s=1.0, settle_s=0.3, rest_s=0.2, order=None,
                        min_cycles=8, settle_cycles=3):
    """The drive of a stepped-sine test: per (frequency, level) a settle part
    (at least ``settle_s`` and ``settle_cycles``: a hinge with friction walks
    to its steady mean position over a few cycles), a recorded part of whole
    cycles and a rest of zero moment.

    Returns (moment, labels, plan) where labels holds the segment index per
    sample (-1 outside recorded parts) and plan lists
    (index, frequency, level, first, last).
    """
    fs = float(sample_rate_hz)
    combos = [(f, a) for f in frequencies_hz for a in levels]
    idx = list(range(len(combos)))
    if order is not None:
        idx = list(order)
    parts, labels, plan = [], [], []
    n0 = 0
    for k in idx:
        f, a = combos[k]
        n_cyc = cycles if cycles is not None else max(min_cycles, int(np.ceil(min_duration_s * f)))
        n_settle = int(round(max(settle_s, settle_cycles / f) * fs))
        n_rec = int(round(n_cyc / f * fs))
        n_rest = int(round(rest_s * fs))
        t = np.arange(n_settle + n_rec) / fs
        parts.append(a * np.sin(2 * np.pi * f * t))
        parts.append(np.zeros(n_rest))
        lab = np.full(n_settle + n_rec + n_rest, -1, dtype=int)
        lab[n_settle:n_settle + n_rec] = k
        labels.append(lab)
        plan.append((k, f, a, n0 + n_settle, n0 + n_settle + n_rec - 1))
        n0 += n_settle + n_rec + n_rest
    return np.concatenate(parts), np.concatenate(labels), plan


def _fir_aa(x, cutoff_frac, oversample):
    """Zero-phase (linear phase with its delay removed) anti-alias FIR."""
    if oversample == 1:
        return x
    numtaps = 16 * oversample + 1
    taps = signal.firwin(numtaps, cutoff_frac / oversample * 2.0)
    return np.convolve(x, taps, mode="same")


def make_stepped_sine(
    *,
    params=None,
    frequencies_hz=PAPER_FREQUENCIES_HZ,
    levels=PAPER_LEVELS_NM,
    sample_rate_hz: float = 5000.0,
    arm_length_m: float | None = 0.1,
    chain: SensorChain | None = None,
    channels=("force", "displacement", "acceleration"),
    seed: int = 0,
    oversample: int = 4,
    extra: ExtraTerms | None = None,
    order=None,
    min_duration_s: float = 1.0,
    settle_s: float = 0.3,
    rest_s: float = 0.2,
    source: str = "<simulated>",
) -> Recording:
    """A simulated stepped-sine recording.

    ``params`` is a :class:`HingeParams` used for every frequency, a callable
    ``frequency_hz -> HingeParams`` (e.g. :func:`identify.hinge.paper_hinge`
    for the per-frequency rows of Table 1), or None for Table 1's average.
    With ``arm_length_m`` the channels are tip force, displacement and
    acceleration; with None they are moment, angle and angular acceleration.
    """
    chain = chain or SensorChain()
    fs = float(sample_rate_hz)
    if params is None:
        params = paper_hinge()
    param_of = params if callable(params) else (lambda f: params)
    moment, labels, plan = stepped_sine_moment(
        frequencies_hz, levels, fs, min_duration_s=min_duration_s,
        settle_s=settle_s, rest_s=rest_s, order=order)

    # Simulate piece by piece so each frequency has its own hinge values, with
    # the state carried across so that nothing jumps between segments.
    theta = np.empty(0)
    omega = np.empty(0)
    alpha = np.empty(0)
    mom_int = np.empty(0)
    starts = [0] + [p[4] + int(round(rest_s * fs)) + 1 for p in plan[:-1]]
    ends = starts[1:] + [len(moment)]
    th0 = om0 = 0.0
    pieces = []
    ex_all = extra
    if extra is not None and extra.stiffness_change and not extra.drift_duration_s:
        # A drift runs over the whole recording, not over each simulated piece.
        ex_all = dataclasses.replace(extra, drift_duration_s=len(moment) / fs)
    for (k, f, a, first, last), s0, s1 in zip(plan, starts, ends):
        # Carry the final internal sample over as the next piece's start.
        seg_m = moment[s0:s1 + 1] if s1 < len(moment) else moment[s0:s1]
        r = simulate_hinge(seg_m, fs, param_of(f), oversample=oversample,
                           theta0=th0, theta_dot0=om0, extra=ex_all, internal=True, t0_s=s0 / fs)
        n_keep = (s1 - s0) * oversample if s1 < len(moment) else len(r.theta)
        pieces.append((r.theta[:n_keep], r.theta_dot[:n_keep], r.theta_ddot[:n_keep], r.moment[:n_keep]))
        if n_keep < len(r.theta):
            th0, om0 = r.theta[n_keep], r.theta_dot[n_keep]
    theta = np.concatenate([p[0] for p in pieces])
    omega = np.concatenate([p[1] for p in pieces])
    alpha = np.concatenate([p[2] for p in pieces])
    mom_int = np.concatenate([p[3] for p in pieces])

    L = arm_length_m
    truth = {
        "moment": mom_int, "angle": theta, "angular_velocity": omega,
        "angular_acceleration": alpha,
    }
    if L is not None:
        truth = {"force": mom_int / L, "displacement": theta * L,
                 "velocity": omega * L, "acceleration": alpha * L}
    rng = np.random.default_rng(seed)
    out = {}
    for name in channels:
        name = _map_name(name, L is not None)
        x = _fir_aa(truth[name], chain.aa_cutoff_frac, oversample)[::oversample]
        x = x[:len(moment)]
        d = chain.delays_s.get(name, 0.0)
        if d:
            n = np.arange(len(x))
            x = np.interp(n - d * fs, n, x)
        x = x + rng.normal(0.0, 1.0, len(x)) * _noise_std(x, labels, chain)
        rng_v = chain.range_margin * np.max(np.abs(x))
        lsb = 2 * rng_v / 2 ** chain.adc_bits
        out[name] = np.clip(np.round(x / lsb) * lsb, -rng_v, rng_v)

    segments = []
    n_tot = len(moment)
    for k, f, a, first, last in sorted(plan, key=lambda p: p[3]):
        segments.append(Segment(index=k, kind="sine", first=first, last=last,
                                frequency_hz=f, target_level=a, achieved_level=a,
                                level_units="N*m"))
    # Rests: the stretches of zero drive after each recorded part (settling
    # parts are driven, so they belong to no segment).
    rests = []
    n_rest = int(round(rest_s * fs))
    for s in segments:
        if n_rest and s.last + 1 < n_tot:
            rests.append(Segment(index=-1, kind="rest", first=s.last + 1,
                                 last=min(s.last + n_rest, n_tot - 1)))
    segs = sorted(segments + rests, key=lambda s: s.first)
    meta = {"generator": "identify.synthetic.make_stepped_sine", "seed": seed,
            "noise_frac": chain.noise_frac, "sample_rate_hz": fs}
    return Recording(source=source, sample_rate_hz=fs, channels=out, segments=segs,
                     metadata=meta, arm_length_m=L)


def _noise_std(x, labels, chain):
    """Per-sample noise std for one channel (see SensorChain.noise_reference)."""
    if chain.noise_reference == "record":
        return chain.noise_frac * np.sqrt(np.mean(x ** 2))
    if chain.noise_reference != "segment":
        raise ValueError(f"noise_reference must be 'segment' or 'record', got {chain.noise_reference!r}")
    std = np.empty(len(x))
    floor = np.inf
    for k in np.unique(labels[labels >= 0]):
        m = labels == k
        std[m] = chain.noise_frac * np.sqrt(np.mean(x[m] ** 2))
        floor = min(floor, std[m][0])
    std[labels < 0] = floor
    return std


def _map_name(name, translational):
    rot = {"force": "moment", "displacement": "angle", "velocity": "angular_velocity",
           "acceleration": "angular_acceleration"}
    if translational:
        return {v: k for k, v in rot.items()}.get(name, name)
    return rot.get(name, name)
