"""One entry point for every recording format, and the checks all share."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import RecordingError
from .limits import ARM_LENGTH_M, SAMPLE_RATE_HZ, SIGNAL_PEAK, in_range
from .quality import clipped_fraction
from .recording import CHANNEL_UNITS, Recording

FORMATS = {".csv": "csv", ".txt": "csv", ".h5": "run", ".hdf5": "run", ".mat": "mat"}
MIN_SAMPLES = 16
#: Above this share of clipped samples a channel is refused; below, warned about.
MAX_CLIPPED = 0.02
MOTION = ("displacement", "angle", "velocity", "angular_velocity",
          "acceleration", "angular_acceleration")


def load_recording(path, *, channel_map=None, run=None, sample_rate_hz=None,
                   arm_length_m=None) -> Recording:
    """Read ``path`` by its extension and check it can be analysed.

    Every problem is a RecordingError naming the file: the CLI prints it on
    one line.
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "file not found")
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise RecordingError(path, f"unknown file type {path.suffix or '(no extension)'!r}; "
                                   f"accepted: {', '.join(FORMATS)}")
    if path.is_dir():
        raise RecordingError(path, "is a directory, not a recording")
    if path.stat().st_size == 0:
        raise RecordingError(path, "empty file")
    if sample_rate_hz is not None and not in_range(float(sample_rate_hz), SAMPLE_RATE_HZ):
        raise RecordingError(path, f"sample rate {sample_rate_hz!r} Hz must be finite and > 0 "
                                   f"(up to {SAMPLE_RATE_HZ[1]:g})")
    if arm_length_m is not None and not in_range(float(arm_length_m), ARM_LENGTH_M):
        raise RecordingError(path, f"arm length {arm_length_m!r} m (--arm-length) must be > 0: "
                                   f"from {ARM_LENGTH_M[0]:g} to {ARM_LENGTH_M[1]:g} m")
    if channel_map is not None and kind != "mat":
        raise RecordingError(path, "a channel map applies to .mat files only")
    if run is not None and kind != "run":
        raise RecordingError(path, "choosing a run applies to .h5/.hdf5 run files only")

    try:
        rec = _read(path, kind, channel_map, run, sample_rate_hz)
    except (OSError, RuntimeError) as exc:
        # The readers name what they can; this is the net for a file that
        # vanishes, cannot be read, or fails inside h5py or scipy.
        raise RecordingError(path, f"cannot read the file ({' '.join(str(exc).split())})") from None

    if arm_length_m is not None:
        rec.arm_length_m = float(arm_length_m)
    if rec.arm_length_m is not None and not in_range(rec.arm_length_m, ARM_LENGTH_M):
        raise RecordingError(path, f"arm length (arm_length_m) {rec.arm_length_m!r} m must be > 0: "
                                   f"from {ARM_LENGTH_M[0]:g} to {ARM_LENGTH_M[1]:g} m (NaN if unknown)")
    validate(rec, path)
    return rec


def _read(path, kind, channel_map, run, sample_rate_hz) -> Recording:
    if kind == "csv":
        from .csvfile import read_csv
        return read_csv(path, sample_rate_hz=sample_rate_hz)
    if kind == "mat":
        from .matfile import read_mat
        if not channel_map:
            raise RecordingError(path, "a .mat file needs a channel map, e.g. "
                                       "force=V1[N],displacement=V2[m]" + _mat_variables(path))
        return read_mat(path, channel_map, sample_rate_hz=sample_rate_hz)
    from .runfile import read_run
    rec = read_run(path, run=run)
    if sample_rate_hz is not None and abs(rec.sample_rate_hz - sample_rate_hz) > 1e-6 * rec.sample_rate_hz:
        raise RecordingError(path, f"sample rate disagrees: the run file says "
                                   f"{rec.sample_rate_hz:.9g} Hz, the argument {sample_rate_hz:.9g} Hz")
    return rec


def incomplete_warning(rec: Recording) -> str | None:
    """What a reader says about a run that did not finish (None if it did)."""
    if rec.complete:
        return None
    run = rec.metadata.get("run")
    what = f"run {run!r}" if run else "the run"
    if rec.metadata.get("state") == "closed-incomplete":
        why = "the writer closed it without an end of plan (aborted, or ended with errors)"
    else:
        why = ("it has no end mark (still being written, or the writer died; "
               "'rigctl recover' makes it a closed file)")
    cut = rec.metadata.get("truncated_at_sample")
    tail = f", cut at a sample-counter break at sample {cut}" if cut is not None else ""
    return (f"{what} is INCOMPLETE: {why}; results use its {rec.n_samples} consistent "
            f"samples ({rec.duration_s:.3g} s){tail}")


def _mat_variables(path):
    try:
        import scipy.io
        names = [name for name, _, _ in scipy.io.whosmat(str(path))]
    except Exception:  # v7.3 or damaged: the reader will say more
        return ""
    return f"; variables in the file: {', '.join(names)}"


def validate(rec: Recording, source) -> None:
    """The checks every recording must pass; also fills ``rec.clipped``."""
    ch = rec.channels
    if not ch:
        raise RecordingError(source, "holds no channels")
    if "force" not in ch and "moment" not in ch:
        raise RecordingError(source, f"needs a force or moment column (has {', '.join(ch)})")
    if not any(q in ch for q in MOTION):
        raise RecordingError(source, f"no motion channel: needs at least one of displacement/angle, "
                                     f"velocity/angular_velocity, acceleration/angular_acceleration "
                                     f"(has {', '.join(ch)})")
    lengths = {q: np.asarray(x).size for q, x in ch.items()}
    if len(set(lengths.values())) > 1:
        raise RecordingError(source, "channels of unequal length: "
                             + ", ".join(f"{q} ({n})" for q, n in lengths.items()))
    n = next(iter(lengths.values()))
    if n == 0:
        raise RecordingError(source, "no samples")
    for q, x in ch.items():
        if np.iscomplexobj(x):
            raise RecordingError(source, f"channel {q!r} holds complex values; expected real samples")
        bad = ~np.isfinite(np.asarray(x, dtype=np.float64))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = "NaN" if math.isnan(float(x[i])) else "infinite value"
            raise RecordingError(source, f"channel {q!r} has a {what} at sample {i} "
                                         f"({int(bad.sum())} non-finite samples)")
    if n < MIN_SAMPLES:
        raise RecordingError(source, f"too few samples: {n}, needs at least {MIN_SAMPLES}")
    if not in_range(rec.sample_rate_hz, SAMPLE_RATE_HZ):
        raise RecordingError(source, f"sample rate {rec.sample_rate_hz!r} Hz must be finite and > 0 "
                                     f"(up to {SAMPLE_RATE_HZ[1]:g})")
    for seg in rec.segments:
        if not 0 <= seg.first <= seg.last < n:
            raise RecordingError(source, f"segment {seg.index} spans samples {seg.first}..{seg.last}, "
                                         f"outside 0..{n - 1}")
    for q, x in ch.items():
        lo, hi = float(np.min(x)), float(np.max(x))
        if lo == hi:  # a dead sensor, not an ADC limit
            raise RecordingError(source, f"channel {q!r} is constant (every sample is {lo:.6g}): no signal")
        peak = max(abs(lo), abs(hi))
        if not in_range(peak, SIGNAL_PEAK):
            i = int(np.argmax(np.abs(x)))
            raise RecordingError(
                source, f"channel {q!r} peaks at {x[i]:.6g} {CHANNEL_UNITS.get(q, '')} (sample {i}): outside "
                        f"{SIGNAL_PEAK[0]:g} .. {SIGNAL_PEAK[1]:g}, no measured signal is that "
                        f"{'large' if peak > 1 else 'small'} (a corrupt sample or a wrong unit)")
        frac = clipped_fraction(x)
        if frac > MAX_CLIPPED:
            raise RecordingError(
                source, f"channel {q!r} is clipped: {100 * frac:.1f} % of samples sit at the ADC "
                        f"limits ({lo:.6g} .. {hi:.6g}); reduce the level or widen the range")
        if frac > 0:
            rec.clipped[q] = frac
