"""From a recording to hinge states: rotation q, rate qd, angular
acceleration qdd and applied moment, all on one time base and through one
filter, with the channels the file lacks derived consistently.

With an arm length L, tip quantities become hinge quantities (q = x/L,
moment = F*L) and the fit is in the paper's rotational units; without one,
the same is done in translational units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import spectral
from .errors import RecordingError
from .recording import Recording, Segment
from .segments import classify, detect_segments


@dataclass
class HingeData:
    source: str
    fs: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    load: np.ndarray
    rotational: bool
    derived: list[str]
    #: Std of the white noise left on each state after conditioning.
    noise: dict[str, float]
    #: False when position came from integrated acceleration: its offset in
    #: each segment is unknown.
    position_absolute: bool
    segments: list[Segment]
    band_hz: float
    warnings: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.q)


_ROT = {"force": "moment", "displacement": "angle", "velocity": "angular_velocity",
        "acceleration": "angular_acceleration"}


def hinge_channels(rec: Recording) -> tuple[dict[str, np.ndarray], bool]:
    """The recording's channels in one coordinate system, rotational if
    possible (tip to hinge with the arm length, documented sensor latencies
    undone), keyed moment/angle/angular_velocity/angular_acceleration, and
    whether they are rotational. One fit computes these once and hands them
    to every step that needs them."""
    ch = rec.channels
    L = rec.arm_length_m
    has_rot = any(k in ch for k in _ROT.values())
    has_tr = any(k in ch for k in _ROT)
    if L is None and has_rot and has_tr:
        raise RecordingError(rec.source, "mixes tip (N, m) and hinge (N*m, rad) channels but gives "
                             "no arm_length_m to convert between them")
    rotational = L is not None or (has_rot and not has_tr)
    out = {}
    for tr, rot in _ROT.items():
        name = rot if rot in ch else tr
        if name not in ch or (not rotational and name == rot):
            continue
        x = _undo_latency(rec, name, np.asarray(ch[name], float))
        if rotational and name == tr and L is not None:  # rotational from tip channels: L given
            x = x * (L if tr == "force" else 1.0 / L)  # theta = x/L, M = F*L
        out[rot] = x
    return out, rotational


def _undo_latency(rec, name, x):
    """A sensor's documented latency (calibration ``latency_s``, e.g. a laser
    head's processing delay) is undone before the channels are combined: a
    known lag left in would look like negative damping."""
    lat = float(rec.calibration.get(name, {}).get("latency_s", 0.0) or 0.0)
    if lat <= 0 or not np.isfinite(lat):
        return x
    return spectral.advance(x, lat * rec.sample_rate_hz)


def classify_segments(rec: Recording, load: np.ndarray | None = None, *,
                      workers: int = 1, min_parallel: int = 200_000) -> list[Segment]:
    """The recording's segments (or ones found in the signal), each sine
    segment with its excitation frequency measured from the data
    (``workers`` > 1: segments classified in that many processes on long
    records; the result is the same)."""
    fs = rec.sample_rate_hz
    if load is None:
        ch, _ = hinge_channels(rec)
        if "moment" not in ch:
            raise RecordingError(rec.source, "needs a force or moment column")
        load = ch["moment"]
    segs = rec.segments or detect_segments(load, fs)
    todo = [s for s in segs if s.kind != "rest" and s.n_samples >= 16]
    if workers > 1 and len(todo) > 1 and sum(s.n_samples for s in todo) >= min_parallel:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(todo)), mp_context=mp.get_context("fork")) as pool:
            found = dict(zip((id(s) for s in todo),
                             pool.map(classify, [load[s.slice()] for s in todo], [fs] * len(todo),
                                      chunksize=max(1, len(todo) // (4 * workers)))))
    else:
        found = {id(s): classify(load[s.slice()], fs) for s in todo}
    out = []
    for s0 in segs:
        s = Segment(**vars(s0))
        if id(s0) in found:
            kind, f0 = found[id(s0)]
            if s.kind in ("unknown", ""):
                s.kind = kind
            if s.kind == "sine":
                s.frequency_hz = f0
        out.append(s)
    return out


def hinge_data(rec: Recording, *, band_hz: float | None = None, highpass_hz: float | None = None,
               segments: list[Segment] | None = None, derived_noise_target=(0.03, 0.10),
               min_band_hz: float | None = None) -> HingeData:
    """Condition a recording into hinge states.

    Position and rate come from whichever of displacement, velocity and
    acceleration exist: when both position and acceleration are there, the
    rate is the complementary fusion of differentiated position (low band)
    and integrated acceleration (high band), crossed over where their noise
    floors are equal. That keeps noise off the rate near velocity reversals,
    where it would bias the friction estimate.
    """
    ch, rotational = hinge_channels(rec)
    fs = rec.sample_rate_hz
    if "moment" not in ch:
        raise RecordingError(rec.source, "needs a force or moment column")
    load = ch["moment"]
    x, v, a = ch.get("angle"), ch.get("angular_velocity"), ch.get("angular_acceleration")
    if x is None and v is None and a is None:
        raise RecordingError(rec.source, "needs at least one of displacement, velocity, acceleration")
    if segments is None:
        segments = classify_segments(rec, load)
    sines = [s for s in segments if s.kind == "sine"]
    f_lo = min((s.frequency_hz for s in sines), default=None)
    if f_lo is None:
        f_lo = 1.0
    min_band = min_band_hz or 4 * f_lo
    names = {"angle": "displacement", "angular_velocity": "velocity",
             "angular_acceleration": "acceleration"}
    if rotational and rec.arm_length_m is None:
        names = {k: k for k in names}

    sig = {k: spectral.noise_floor(val) for k, val in
           (("angle", x), ("angular_velocity", v), ("angular_acceleration", a), ("moment", load))
           if val is not None}
    # Band the recording resolves: below the anti-alias filter of any
    # digitizer (taken as 0.4*fs when the file does not say) and, for
    # derived channels, where differentiation noise is still small.
    band = min(band_hz or 0.4 * fs, 0.4 * fs)
    derived = []
    hp = highpass_hz or 0.5 * f_lo  # drift removal for integrated channels
    if x is not None and a is not None:
        wc = np.sqrt(max(sig["angular_acceleration"], 1e-300) / max(sig["angle"], 1e-300))
        fc = float(np.clip(wc / (2 * np.pi), 0.5 * f_lo, 0.25 * fs))
        q = spectral.fuse_position(x, a, fs, crossover_hz=fc, lowpass_hz=band)
        if v is not None:
            qd = spectral.apply(v, fs, lowpass_hz=band)
        else:
            qd = spectral.fuse_rate(x, a, fs, crossover_hz=fc, lowpass_hz=band)
            derived.append(names["angular_velocity"])
        qdd = spectral.apply(a, fs, lowpass_hz=band)
        noise_fn = lambda nx, na: (spectral.fuse_position(nx, na, fs, crossover_hz=fc, lowpass_hz=band),
                                   spectral.fuse_rate(nx, na, fs, crossover_hz=fc, lowpass_hz=band),
                                   spectral.apply(na, fs, lowpass_hz=band))
        absolute = True
    elif x is not None:
        # Twice-differentiated position: the band shrinks until the derived
        # acceleration's noise is a small share of its signal.
        sel = np.zeros(len(x), dtype=bool)
        for sg in (sines or segments):
            sel[sg.slice()] = True
        band = _band_for_derivative(x, fs, sig["angle"], band, min_band=min_band,
                                    targets=derived_noise_target, sel=sel)
        q = spectral.apply(x, fs, lowpass_hz=band)
        qd = spectral.apply(v, fs, lowpass_hz=band) if v is not None else spectral.apply(x, fs, lowpass_hz=band, derivative=1)
        qdd = spectral.apply(x, fs, lowpass_hz=band, derivative=2)
        derived += ([] if v is not None else [names["angular_velocity"]]) + [names["angular_acceleration"]]
        noise_fn = lambda nx, na: (spectral.apply(nx, fs, lowpass_hz=band),
                                   spectral.apply(nx, fs, lowpass_hz=band, derivative=1),
                                   spectral.apply(nx, fs, lowpass_hz=band, derivative=2))
        absolute = True
    elif v is not None:
        q = spectral.apply(v, fs, lowpass_hz=band, highpass_hz=hp, derivative=-1)
        qd = spectral.apply(v, fs, lowpass_hz=band)
        qdd = spectral.apply(v, fs, lowpass_hz=band, derivative=1) if a is None else spectral.apply(a, fs, lowpass_hz=band)
        derived += [names["angle"]] + ([names["angular_acceleration"]] if a is None else [])
        noise_fn = None
        absolute = False
    else:
        q = spectral.apply(a, fs, lowpass_hz=band, highpass_hz=hp, derivative=-2)
        qd = spectral.apply(a, fs, lowpass_hz=band, highpass_hz=hp, derivative=-1)
        qdd = spectral.apply(a, fs, lowpass_hz=band)
        derived += [names["angle"], names["angular_velocity"]]
        noise_fn = lambda nx, na: (spectral.apply(na, fs, lowpass_hz=band, highpass_hz=hp, derivative=-2),
                                   spectral.apply(na, fs, lowpass_hz=band, highpass_hz=hp, derivative=-1),
                                   spectral.apply(na, fs, lowpass_hz=band))
        absolute = False
    load_f = spectral.apply(load, fs, lowpass_hz=band)
    noise = _propagate_noise(noise_fn, sig, len(load), fs, band)
    return HingeData(source=rec.source, fs=fs, q=q, qd=qd, qdd=qdd, load=load_f,
                     rotational=rotational, derived=derived, noise=noise,
                     position_absolute=absolute, segments=segments, band_hz=band)


def _band_for_derivative(x, fs, sigma, band, *, min_band, targets, sel):
    """Highest low-pass edge at which the first and second derivatives of
    white noise of std ``sigma`` stay below ``targets`` of the derivatives'
    RMS (velocity near reversals matters most, so its target is tighter)."""
    f = np.linspace(0, fs / 2, 4097)
    while band > min_band:
        ok = True
        for order, target in zip((1, 2), targets):
            d = spectral.apply(x, fs, lowpass_hz=band, derivative=order)
            gain = spectral.band_gain(f, band) ** 2 * (2 * np.pi * f) ** (2 * order)
            noise = sigma * np.sqrt(np.trapezoid(gain, f) / (fs / 2))
            ok &= noise <= target * np.sqrt(np.mean(d[sel] ** 2))
        if ok:
            return band
        band = max(band * 0.85, min_band)
    return band


def _propagate_noise(fn, sig, n, fs, band):
    """Std of the noise each conditioned state carries, by running white noise
    of each channel's measured floor through the same linear operations."""
    rng = np.random.default_rng(12345)
    m = min(n, 1 << 16)
    out = {"moment": sig.get("moment", 0.0) * np.sqrt(min(1.0, 2 * band / fs))}
    if fn is None:
        out.update(q=0.0, qd=0.0, qdd=0.0)
        return out
    nx = rng.normal(0, sig.get("angle", 0.0), m)
    na = rng.normal(0, sig.get("angular_acceleration", 0.0), m)
    q, qd, qdd = fn(nx, na)
    trim = m // 10
    out.update(q=float(np.std(q[trim:-trim])), qd=float(np.std(qd[trim:-trim])),
               qdd=float(np.std(qdd[trim:-trim])))
    return out
