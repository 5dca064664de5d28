"""CSV recordings: ``# key: value`` metadata lines, a header of ``name [unit]``
columns, then one row per sample.

::

    # arm_length_m: 0.1
    # sample_rate_hz: 51200
    time [s],force [N],displacement [m],acceleration [m/s^2],segment
    0.0000000000,3.027996e-01,-2.097137e-04,1.459421e+00,0

The helpers for time bases and segment labels live here too because the MAT
reader follows the same conventions.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np

from .errors import RecordingError
from .limits import MAX_SEGMENT_INDEX
from .recording import CHANNEL_UNITS, Recording, Segment
from .units import COLUMN_NAMES, conversion

#: Relative step-to-step deviation from the median step that a time base may have.
TIME_JITTER = 1e-3
#: Relative disagreement allowed between a time column and a stated sample rate.
RATE_AGREEMENT = 1e-6
REST_LABEL = -1

_FIELD = re.compile(r"^\s*([A-Za-z_][A-Za-z_ ]*?)\s*(?:\[([^\]]*)\])?\s*$")


# ---------------------------------------------------------------- shared helpers

def uniform_time_base(t, source, *, where=None, resolution=0.0):
    """(sample rate, first time) of a strictly increasing, uniform time vector.

    ``resolution`` is how finely the times were written down (1e-7 for seven
    decimals): rounding moves each step by up to that much, which is not
    jitter.  ``where(i)`` names sample ``i`` in messages (a line number).
    """
    where = where or (lambda i: f"sample {i}")
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        raise RecordingError(source, "needs at least two time samples to find the sample rate")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(source, f"time is not finite ({t[i]}) at {where(i)}")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(
            source, f"time is not strictly increasing at {where(i)} ({float(t[i - 1])!r} -> {float(t[i])!r} s)")
    step = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - step) > TIME_JITTER * step + resolution)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(
            source,
            f"time base is not uniform: the step to {where(i)} is {dt[i - 1]:.6g} s, the median "
            f"step is {step:.6g} s (jitter above {TIME_JITTER:g} of a step, or a gap)")
    # The span gives a far better rate than one rounded step does.
    return (t.size - 1) / (t[-1] - t[0]), float(t[0])


def check_rate_agreement(rate_from_time, stated, source, what, span_s=None, resolution=0.0):
    """Raise unless two sample rates agree (within rounding of the times)."""
    tol = RATE_AGREEMENT
    if span_s and resolution:
        tol += 1.01 * resolution / span_s
    if abs(rate_from_time - stated) > tol * abs(stated):
        raise RecordingError(
            source, f"sample rate disagrees: the time column gives {rate_from_time:.9g} Hz, "
                    f"{what} says {stated:.9g} Hz")


def segments_from_labels(labels, source, *, where=None) -> list[Segment]:
    """One Segment per contiguous run of equal label; -1 marks rest."""
    where = where or (lambda i: f"sample {i}")
    labels = np.asarray(labels, dtype=float)
    if labels.size == 0:
        return []
    ok = (np.isfinite(labels) & (labels == np.round(labels)) & (labels >= REST_LABEL)
          & (labels <= MAX_SEGMENT_INDEX))
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise RecordingError(
            source, f"segment label {labels[i]:.9g} at {where(i)} is not an integer from -1 to "
                    f"{MAX_SEGMENT_INDEX}")
    labels = labels.astype(np.int64)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(labels)) + 1))
    ends = np.concatenate((starts[1:] - 1, [labels.size - 1]))
    segments: list[Segment] = []
    seen: dict[int, int] = {}
    for first, last in zip(starts.tolist(), ends.tolist()):
        label = int(labels[first])
        if label == REST_LABEL:
            segments.append(Segment(index=REST_LABEL, kind="rest", first=first, last=last))
            continue
        if label in seen:
            # An index names one excitation; two runs of it mean a mislabelled file.
            raise RecordingError(
                source, f"segment label {label} occurs in two separate runs "
                        f"(from {where(seen[label])} and from {where(first)})")
        seen[label] = first
        segments.append(Segment(index=label, kind="unknown", first=first, last=last))
    return segments


def labels_from_segments(segments, n_samples) -> np.ndarray:
    """Per-sample labels: the segment index, -1 for rest and for unsegmented samples."""
    labels = np.full(n_samples, REST_LABEL, dtype=np.int64)
    for seg in segments:
        if seg.kind != "rest":
            labels[seg.first:seg.last + 1] = seg.index
    return labels


def _number_or_text(value: str):
    try:
        return float(value)
    except ValueError:
        return value


# ---------------------------------------------------------------- reading

def _parse_header(line, path, lineno):
    columns = []  # (column name, Conversion or None for segment)
    try:
        float(line.split(",")[0])
    except ValueError:
        pass
    else:
        raise RecordingError(path, f"line {lineno} holds numbers, not a header; the first line "
                                   f"after the metadata must name the columns, e.g. "
                                   f"'time [s],force [N],displacement [m]'")
    for raw in line.split(","):
        m = _FIELD.match(raw)
        if not m:
            raise RecordingError(path, f"line {lineno}: header field {raw.strip()!r} is not 'name [unit]'")
        name = m.group(1).strip().lower().replace(" ", "_")
        unit = m.group(2)
        if name == "segment":
            columns.append(("segment", None))
            continue
        if name not in COLUMN_NAMES:
            raise RecordingError(
                path, f"line {lineno}: unknown column {raw.strip()!r}; header columns are "
                      f"{', '.join(COLUMN_NAMES)}, segment, each with its unit in brackets")
        if unit is None:
            raise RecordingError(path, f"line {lineno}: column {name!r} has no unit in brackets, "
                                       f"e.g. '{name} [{_si_unit(name)}]'")
        columns.append((name, conversion(name, unit, path)))
    names = [c.quantity if c else n for n, c in columns]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise RecordingError(path, f"line {lineno}: more than one column gives {', '.join(dupes)}")
    return columns


def _si_unit(column):
    return "s" if column == "time" else CHANNEL_UNITS.get(column, "?")


def _data_line_numbers(path, first_line):
    """File line number of every data row (only needed for messages)."""
    lines = []
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if lineno >= first_line and s and not s.startswith("#"):
                lines.append(lineno)
    return lines


def _find_bad_line(path, first_line, columns):
    """Name the first row np.loadtxt choked on: slow, for the message only."""
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.split("#", 1)[0].strip()
            if lineno < first_line or not s:
                continue
            fields = s.split(",")
            if len(fields) != len(columns):
                return f"line {lineno}: expected {len(columns)} fields, found {len(fields)}"
            for (name, _), value in zip(columns, fields):
                try:
                    float(value)
                except ValueError:
                    return f"line {lineno}, column {name!r}: {value.strip()!r} is not a number"
    return None


def _time_resolution(path, column):
    """How finely the time column is written, from the file's last lines.

    Trailing zeros may be dropped on any one line, so the finest of the last
    twenty lines stands for the column.
    """
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 8192))
        tail = f.read().decode("utf-8", errors="replace").splitlines()
    if size > 8192:
        tail = tail[1:]  # starts mid-line: its first field is not the time
    tail = tail[-20:]
    best = math.inf
    for line in tail:
        fields = line.split(",")
        if line.lstrip().startswith("#") or len(fields) <= column:
            continue
        text = fields[column].strip().lower()
        mantissa, _, exponent = text.partition("e")
        decimals = len(mantissa.partition(".")[2])
        try:
            res = 10.0 ** (int(exponent or 0) - decimals)
        except ValueError:
            continue
        best = min(best, res)
    return 0.0 if best is math.inf else best


def read_csv(path, *, sample_rate_hz=None) -> Recording:
    """Read a CSV recording; ``sample_rate_hz`` stands in for a missing time column."""
    path = Path(path)
    metadata = {}
    header = None
    comments = 0
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                comments += 1
                key, colon, value = s[1:].partition(":")
                if colon and key.strip():
                    metadata[key.strip()] = _number_or_text(value.strip())
                continue
            header = s
            break
        if header is None:
            raise RecordingError(path, "only metadata lines: no header and no data" if comments
                                 else "empty file: no header and no data")
        columns = _parse_header(header, path, lineno)
        first_data_line = lineno + 1
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data" is handled below
                data = np.loadtxt(f, delimiter=",", comments="#", ndmin=2, dtype=np.float64)
        except ValueError as exc:
            problem = _find_bad_line(path, first_data_line, columns)
            raise RecordingError(path, problem or f"cannot parse the data rows ({exc})") from None
    if data.size == 0:
        raise RecordingError(path, "header only: no data rows")
    if data.shape[1] != len(columns):
        raise RecordingError(path, f"header has {len(columns)} columns, the rows have {data.shape[1]}")

    line_cache: list[str] = []

    def where(i):
        if not line_cache:
            line_cache.extend(_data_line_numbers(path, first_data_line))
        return f"line {line_cache[i]}" if i < len(line_cache) else f"row {i}"

    channels, segments, time_col = {}, [], None
    for k, (name, conv) in enumerate(columns):
        if name == "segment":
            segments = segments_from_labels(data[:, k], path, where=where)
        elif conv.quantity == "time":
            time_col = k
        else:
            col = data[:, k]
            channels[conv.quantity] = col * conv.factor if conv.factor != 1.0 else col.copy()

    stated = metadata.pop("sample_rate_hz", None)
    if stated is not None and (not isinstance(stated, float) or not stated > 0):
        raise RecordingError(path, f"metadata sample_rate_hz {stated!r} is not a positive number")
    start = metadata.pop("start_time_s", 0.0)
    if time_col is not None:
        conv = columns[time_col][1]
        t = data[:, time_col] * conv.factor
        # A rounding allowance of half a step still catches every dropped sample.
        res = min(_time_resolution(path, time_col) * conv.factor,
                  0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0)
        rate, start = uniform_time_base(t, path, where=where, resolution=res)
        span = t[-1] - t[0]
        for given, what in ((stated, "metadata sample_rate_hz"), (sample_rate_hz, "the sample_rate_hz argument")):
            if given is not None:
                check_rate_agreement(rate, given, path, what, span, res)
                rate = given  # a stated rate is exact, the column only rounded
    elif stated is not None:
        rate = stated
        if sample_rate_hz is not None:
            check_rate_agreement(stated, sample_rate_hz, path, "the sample_rate_hz argument")
    elif sample_rate_hz is not None:
        rate = float(sample_rate_hz)
    else:
        raise RecordingError(path, "needs a time column or a '# sample_rate_hz: ...' metadata line")
    if not isinstance(start, float) or not math.isfinite(start):
        raise RecordingError(path, f"metadata start_time_s {start!r} is not a finite number")

    complete = metadata.pop("complete", "true")
    if str(complete).lower() not in ("true", "false"):
        raise RecordingError(path, f"metadata complete {complete!r} must be true or false")
    arm = metadata.pop("arm_length_m", None)
    if isinstance(arm, float) and math.isnan(arm):
        arm = None
    if arm is not None and not isinstance(arm, float):
        raise RecordingError(path, f"metadata arm_length_m {arm!r} is not a number")
    return Recording(source=str(path), sample_rate_hz=float(rate), channels=channels,
                     segments=segments, metadata=metadata, arm_length_m=arm,
                     start_time_s=float(start), complete=str(complete).lower() == "true")


# ---------------------------------------------------------------- writing

def _ordered(rec):
    known = [q for q in CHANNEL_UNITS if q in rec.channels]
    unknown = [q for q in rec.channels if q not in CHANNEL_UNITS]
    if unknown:
        raise ValueError(f"cannot write channels {unknown}: not one of {list(CHANNEL_UNITS)}")
    return known


def _clean(text):
    return " ".join(str(text).split())


def write_csv(rec: Recording, path) -> None:
    """Write ``rec`` in SI with its metadata; readable by :func:`read_csv`.

    Values are written with 9 significant digits (exact for float32 data,
    1e-9 relative for float64); time with enough decimals for its step.
    """
    names = _ordered(rec)
    n = rec.n_samples
    cols = [rec.time()] + [np.asarray(rec.channels[q], dtype=np.float64) for q in names]
    decimals = max(7, math.ceil(math.log10(rec.sample_rate_hz)) + 5)
    fmts = [f"%.{decimals}f"] + ["%.9g"] * len(names)
    header = ["time [s]"] + [f"{q} [{CHANNEL_UNITS[q]}]" for q in names]
    if rec.segments:
        cols.append(labels_from_segments(rec.segments, n))
        fmts.append("%d")
        header.append("segment")
    lines = [f"# sample_rate_hz: {rec.sample_rate_hz!r}"]
    if rec.arm_length_m is not None:
        lines.append(f"# arm_length_m: {float(rec.arm_length_m)!r}")
    if not rec.complete:
        lines.append("# complete: false")  # an incomplete run stays marked so in its copies
    for key, value in rec.metadata.items():
        if key in ("sample_rate_hz", "arm_length_m", "start_time_s", "complete"):
            continue
        if isinstance(value, (str, int, float, np.floating, np.integer)) and not isinstance(value, bool):
            lines.append(f"# {_clean(key).replace(':', '_')}: {_clean(value)}")
    lines.append(",".join(header))
    block_fmt = ",".join(fmts) + "\n"
    data = np.column_stack(cols).astype(np.float64)  # labels stay exact as floats
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(lines) + "\n")
        # One % per block of rows is ~1.5x faster than np.savetxt's one per row.
        block = 10000
        for i in range(0, n, block):
            part = data[i:i + block]
            f.write((block_fmt * len(part)) % tuple(part.ravel().tolist()))
