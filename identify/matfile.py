"""MATLAB recordings, read through a channel map given on the command line.

A MAT file names its variables as its author liked (``V1``, ``qm``, ...), so
the user says what each one is::

    force=V1[N],displacement=V2[m]
    time=t[s],force=vir*35.15[N],displacement=qm[m]

Each entry is ``quantity=VAR[unit]`` with an optional scale ``VAR*k``
(``si = VAR * k * unit factor``); ``segment=VAR`` gives per-sample segment
labels (-1 for rest).  ``VAR`` may be a struct field, ``data.force``.
Version 7.3 files are HDF5 and are read with h5py.

Scalars named ``sample_rate_hz`` and ``arm_length_m`` in the file are used
when present (``write_mat`` writes them); the sample rate otherwise comes
from a ``time=`` entry or the ``sample_rate_hz`` argument, and every source
given must agree.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .csvfile import (
    check_rate_agreement,
    labels_from_segments,
    segments_from_labels,
    uniform_time_base,
)
from .errors import RecordingError
from .recording import CHANNEL_UNITS, Recording
from .units import COLUMN_NAMES, conversion

_ENTRY = re.compile(
    r"^\s*(?P<q>[A-Za-z_]+)\s*=\s*(?P<var>[A-Za-z]\w*(?:\.[A-Za-z]\w*)*)\s*"
    r"(?:\*\s*(?P<scale>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))?\s*"
    r"(?:\[(?P<unit>[^\]]*)\])?\s*$")
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


@dataclass(frozen=True)
class MapEntry:
    column: str       # as written: force, time, velocity, segment, ...
    variable: str
    scale: float
    unit: str | None


def parse_channel_map(text: str, source="channel map") -> list[MapEntry]:
    """Entries of ``quantity=VAR*scale[unit],...``; errors name the entry."""
    entries: list[MapEntry] = []
    for raw in text.split(","):
        if not raw.strip():
            continue
        m = _ENTRY.match(raw)
        if not m:
            raise RecordingError(source, f"channel map entry {raw.strip()!r} is not "
                                         f"quantity=VAR[unit] (e.g. force=V1*35.15[N])")
        column = m["q"].lower()
        if column != "segment" and column not in COLUMN_NAMES:
            raise RecordingError(source, f"channel map entry {raw.strip()!r}: unknown quantity "
                                         f"{m['q']!r}; use {', '.join(COLUMN_NAMES)} or segment")
        if column != "segment" and m["unit"] is None:
            raise RecordingError(source, f"channel map entry {raw.strip()!r} needs a unit in "
                                         f"brackets, e.g. {column}={m['var']}[...]")
        if any(e.column == column for e in entries):
            raise RecordingError(source, f"channel map gives {column!r} twice")
        entries.append(MapEntry(column, m["var"], float(m["scale"] or 1.0), m["unit"]))
    if not entries:
        raise RecordingError(source, "channel map is empty; e.g. force=V1[N],displacement=V2[m]")
    return entries


def mat_channel_map(rec: Recording) -> str:
    """The channel map that reads back a file written by :func:`write_mat`."""
    parts = ["time=time[s]"] + [f"{q}={q}[{CHANNEL_UNITS[q]}]" for q in CHANNEL_UNITS
                                if q in rec.channels]
    if rec.segments:
        parts.append("segment=segment")
    return ",".join(parts)


# ---------------------------------------------------------------- file access

def _is_hdf5(path) -> bool:
    # v7.3 files carry a 512-byte MATLAB header, then the HDF5 superblock.
    with open(path, "rb") as f:
        head = f.read(520)
    return head[:8] == _HDF5_SIGNATURE or head[512:520] == _HDF5_SIGNATURE


def _load_v5(path):
    import scipy.io

    try:
        return scipy.io.loadmat(str(path), simplify_cells=True)
    except Exception as exc:  # scipy raises several types for damaged files
        raise RecordingError(path, f"not a readable MAT file ({exc})") from None


def _names_v5(d, prefix=""):
    names = []
    for key, value in d.items():
        if key.startswith("__"):
            continue
        names.append(prefix + key)
        if isinstance(value, dict):
            names.extend(_names_v5(value, prefix + key + "."))
    return names


def _get_v5(d, variable):
    value = d
    for part in variable.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


class _V73:
    """Just enough of an HDF5-based MAT file: numeric variables and struct fields."""

    def __init__(self, path):
        import h5py

        self.path = path
        try:
            self.f = h5py.File(path, "r")
        except (OSError, RuntimeError) as exc:  # RuntimeError: cut inside the superblock
            raise RecordingError(path, f"not a readable MAT v7.3 (HDF5) file ({exc})") from None

    def names(self):
        import h5py

        out = []

        def visit(name, obj):
            if not name.startswith("#") and isinstance(obj, (h5py.Dataset, h5py.Group)):
                out.append(name.replace("/", "."))
        self.f.visititems(visit)
        return out

    def get(self, variable):
        import h5py

        obj = self.f.get(variable.replace(".", "/"))
        if obj is None or not isinstance(obj, h5py.Dataset):
            return None
        cls = obj.attrs.get("MATLAB_class", b"double")
        cls = cls.decode() if isinstance(cls, bytes) else str(cls)
        if obj.dtype.names is not None and set(obj.dtype.names) == {"real", "imag"}:
            raise RecordingError(self.path, f"variable {variable!r} is complex; expected real numbers")
        if cls in ("char", "cell", "struct", "function_handle") or obj.dtype.kind not in "fiub":
            raise RecordingError(self.path, f"variable {variable!r} is a MATLAB {cls}, not numbers")
        if obj.attrs.get("MATLAB_empty", 0):
            return np.zeros(0)
        # MATLAB writes column-major: an N-by-1 vector arrives as (1, N); fine once flattened.
        try:
            return obj[()]
        except (OSError, RuntimeError) as exc:  # a corrupt chunk
            raise RecordingError(self.path, f"cannot read variable {variable!r} "
                                            f"({' '.join(str(exc).split())}); the file is damaged") from None

    def close(self):
        self.f.close()


def _vector(value, variable, path):
    if isinstance(value, (dict, list, str)):
        raise RecordingError(path, f"variable {variable!r} is a {type(value).__name__}, not numbers")
    arr = np.asarray(value)
    if arr.dtype.kind == "c":
        raise RecordingError(path, f"variable {variable!r} is complex")
    if arr.dtype.kind not in "fiub":
        raise RecordingError(path, f"variable {variable!r} holds {arr.dtype} values, not numbers")
    if sum(d > 1 for d in arr.shape) > 1:
        raise RecordingError(path, f"variable {variable!r} is a {'x'.join(map(str, arr.shape))} "
                                   f"array; a channel must be a row or column vector")
    return arr.astype(np.float64).ravel()


def _scalar(value):
    if value is None or isinstance(value, (dict, list, str)):
        return None
    arr = np.asarray(value)
    if arr.size != 1 or arr.dtype.kind not in "fiu":
        return None
    return float(arr.ravel()[0])


# ---------------------------------------------------------------- reading

def read_mat(path, channel_map: str, sample_rate_hz=None) -> Recording:
    path = Path(path)
    entries = parse_channel_map(channel_map, path)
    if _is_hdf5(path):
        store = _V73(path)
        names, get = store.names, store.get
    else:
        store = None
        d = _load_v5(path)
        names, get = (lambda: _names_v5(d)), (lambda v: _get_v5(d, v))
    try:
        values = {}
        for e in entries:
            value = get(e.variable)
            if value is None:
                raise RecordingError(path, f"no variable {e.variable!r} (for {e.column}); the file "
                                           f"holds {', '.join(names()) or 'no variables'}")
            values[e.column] = _vector(value, e.variable, path)
        file_rate = _scalar(get("sample_rate_hz"))
        file_arm = _scalar(get("arm_length_m"))
    finally:
        if store is not None:
            store.close()

    lengths = {f"{e.column}={e.variable}": values[e.column].size for e in entries}
    if len(set(lengths.values())) > 1:
        listing = ", ".join(f"{k} ({n})" for k, n in lengths.items())
        raise RecordingError(path, f"channels of unequal length: {listing}")
    if not next(iter(lengths.values())):
        raise RecordingError(path, f"variables are empty: no samples ({', '.join(lengths)})")

    channels, segments, time = {}, [], None
    for e in entries:
        x = values[e.column]
        if e.column == "segment":
            segments = segments_from_labels(x * e.scale, path)
            continue
        assert e.unit is not None  # parse_channel_map demands one on every non-segment entry
        conv = conversion(e.column, e.unit, path)
        si = x * (e.scale * conv.factor)
        if conv.quantity == "time":
            time = si
        elif conv.quantity in channels:
            raise RecordingError(path, f"channel map gives {conv.quantity!r} twice")
        else:
            channels[conv.quantity] = si

    stated = [(v, w) for v, w in ((sample_rate_hz, "the sample_rate_hz argument"),
                                  (file_rate, "the file's sample_rate_hz variable")) if v is not None]
    for v, w in stated:
        if not v > 0:
            raise RecordingError(path, f"{w} is {v!r}; a sample rate must be > 0")
    start = 0.0
    if time is not None:
        rate, start = uniform_time_base(time, path)
        for v, w in stated:
            check_rate_agreement(rate, v, path, w)
        if stated:
            rate = stated[0][0]
    elif stated:
        rate = stated[0][0]
        for v, w in stated[1:]:
            if abs(v - rate) > 1e-6 * rate:
                raise RecordingError(path, f"sample rate disagrees: {stated[0][1]} says {rate:.9g} Hz, "
                                           f"{w} says {v:.9g} Hz")
    else:
        raise RecordingError(path, "no sample rate: add time=VAR[s] to the channel map or give "
                                   "sample_rate_hz")
    arm = None if file_arm is None or math.isnan(file_arm) else file_arm
    return Recording(source=str(path), sample_rate_hz=float(rate), channels=channels,
                     segments=segments, metadata={"channel_map": channel_map},
                     arm_length_m=arm, start_time_s=float(start))


# ---------------------------------------------------------------- writing

def write_mat(rec: Recording, path) -> None:
    """Write ``rec`` as a MAT v5 file of SI column vectors named by quantity.

    Variables: ``time`` [s], one per channel (``force``, ``displacement``,
    ...), ``segment`` (labels, -1 for rest, when there are segments),
    ``sample_rate_hz`` and ``arm_length_m`` (NaN when unknown).  Read it back
    with ``mat_channel_map(rec)``.
    """
    import scipy.io

    unknown = [q for q in rec.channels if q not in CHANNEL_UNITS]
    if unknown:
        raise ValueError(f"cannot write channels {unknown}: not one of {list(CHANNEL_UNITS)}")
    out = {"time": rec.time(), "sample_rate_hz": float(rec.sample_rate_hz),
           "arm_length_m": float("nan") if rec.arm_length_m is None else float(rec.arm_length_m)}
    for q, x in rec.channels.items():
        out[q] = np.asarray(x, dtype=np.float64)
    if rec.segments:
        out["segment"] = labels_from_segments(rec.segments, rec.n_samples).astype(np.int32)
    scipy.io.savemat(str(path), out, oned_as="column", do_compression=True)
