"""The project's HDF5 run file (layout in docs/runfile.md).

Everything a run needs is created by :func:`create_run_group` before any
sample arrives, so a streaming writer can switch to SWMR and from then on
only append (:func:`append_samples`, :func:`append_rows`) and flush.  Only a
clean end writes ``n_samples`` and ``complete`` (:func:`finish_run`); a
reader of a crashed file trusts what the datasets hold.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import RecordingError
from .recording import CHANNEL_UNITS, Recording, Segment
from .units import COLUMN_NAMES, conversion

FORMAT = "finrig-run"
FORMAT_VERSION = 1
DEFAULT_CHUNK_ROWS = 4096  # the flush unit: a partly filled lzf chunk is rewritten on each flush

SEGMENT_DTYPE = np.dtype([
    ("index", "<i4"), ("kind", "S8"), ("frequency_hz", "<f8"), ("target_level", "<f8"),
    ("achieved_level", "<f8"), ("level_units", "S16"), ("first_sample", "<i8"),
    ("last_sample", "<i8"),
])
EVENT_DTYPE = np.dtype([("time_s", "<f8"), ("sample", "<i8"), ("kind", "S32"), ("message", "S256")])


@dataclass
class ChannelSpec:
    """One acquired channel as the run file describes it."""

    name: str                  # dataset name under channels/
    quantity: str              # force, displacement, acceleration, ... (or e.g. "voltage": kept, not analysed)
    units: str                 # of the stored numbers, e.g. "mm"; readers convert to SI
    dtype: str = "f4"
    sensitivity: float = math.nan
    sensitivity_units: str = ""  # e.g. "mV/N"
    range: float = math.nan      # +- full scale, in ``units``
    attrs: dict = field(default_factory=dict)  # further calibration attributes


# ---------------------------------------------------------------- writing blocks

def _text(value, size):
    """UTF-8 bytes cut to ``size`` without splitting a character."""
    raw = str(value).encode("utf-8")[:size]
    return raw.decode("utf-8", errors="ignore").encode("utf-8")


def _json(value):
    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        return str(o)
    return json.dumps({} if value is None else value, default=default)


def utc_now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def create_run_group(h5file, name, channel_specs, *, sample_rate_hz, start_time=None,
                     software_version=None, plan=None, instruments=None, sensors=None,
                     arm_length_m=None, operator="", host="", chunk_rows=DEFAULT_CHUNK_ROWS,
                     sample_counter=True):
    """Create ``/runs/<name>`` with every dataset and attribute a run will need.

    Channel datasets start empty, resizable, chunked by ``chunk_rows`` and
    compressed with lzf+shuffle; the tables start empty.  Returns the group.
    """
    root = h5file
    if "format" in root.attrs and attr_text(root.attrs["format"]) != FORMAT:
        raise ValueError(f"{h5file.filename} is a {attr_text(root.attrs['format'])!r} file, not {FORMAT}")
    root.attrs["format"] = FORMAT
    root.attrs["format_version"] = np.int64(FORMAT_VERSION)
    runs = root.require_group("runs")
    if name in runs:
        raise ValueError(f"run {name!r} already exists in {h5file.filename}")
    g = runs.create_group(name)
    g.attrs["start_time"] = start_time or utc_now_iso()
    g.attrs["software_version"] = software_version or f"finrig {__version__}"
    g.attrs["plan"] = _json(plan)
    g.attrs["instruments"] = _json(instruments)
    g.attrs["sensors"] = _json(sensors)
    g.attrs["arm_length_m"] = float("nan") if arm_length_m is None else float(arm_length_m)
    g.attrs["operator"] = str(operator)
    g.attrs["host"] = str(host)
    g.attrs["sample_rate_hz"] = float(sample_rate_hz)
    ch = g.create_group("channels")
    for spec in channel_specs:
        d = ch.create_dataset(spec.name, shape=(0,), maxshape=(None,), dtype=spec.dtype,
                              chunks=(chunk_rows,), compression="lzf", shuffle=True)
        d.attrs["quantity"] = spec.quantity
        d.attrs["units"] = spec.units
        d.attrs["sensitivity"] = float(spec.sensitivity)
        d.attrs["sensitivity_units"] = spec.sensitivity_units
        d.attrs["range"] = float(spec.range)
        for key, value in spec.attrs.items():
            d.attrs[key] = value
    if sample_counter:
        # Monotonic counts compress to almost nothing with shuffle+lzf.
        g.create_dataset("sample_counter", shape=(0,), maxshape=(None,), dtype="<u8",
                         chunks=(chunk_rows,), compression="lzf", shuffle=True)
    g.create_dataset("segments", shape=(0,), maxshape=(None,), dtype=SEGMENT_DTYPE, chunks=(256,))
    g.create_dataset("events", shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE, chunks=(64,))
    return g


def append_rows(dataset, rows):
    """Append rows to a resizable 1-D dataset; returns the new length.

    ``rows`` is an array, or for a compound table a structured array or a
    list of tuples (field order) or dicts (missing fields get NaN, -1 or "").
    Text longer than its field is cut, not refused in the middle of a run.
    """
    dt = dataset.dtype
    if dt.names is None:
        arr = np.asarray(rows, dtype=dt).reshape(-1)
    elif isinstance(rows, np.ndarray):
        arr = rows.astype(dt).reshape(-1)
    else:
        def cell(value, name):
            if dt[name].kind != "S":
                return value
            if isinstance(value, bytes):
                value = value.decode("utf-8", errors="ignore")
            return _text(value, dt[name].itemsize)
        arr = np.array([tuple(cell(r.get(n, _default(dt[n])) if isinstance(r, dict) else r[k], n)
                              for k, n in enumerate(dt.names)) for r in rows], dtype=dt)
    old = dataset.shape[0]
    dataset.resize((old + arr.size,))
    dataset[old:] = arr
    return old + arr.size


def _default(dt):
    return "" if dt.kind == "S" else (math.nan if dt.kind == "f" else -1)


def append_samples(run_group, samples: dict, counter_start=None):
    """Append one block: every channel in ``samples``, then the sample counter.

    The counter goes last so that a counter row implies its samples were
    written; a reader of a crashed file cuts at the first counter break.
    """
    n = None
    for name, block in samples.items():
        block = np.asarray(block).reshape(-1)
        if n is not None and block.size != n:
            raise ValueError(f"block for {name!r} has {block.size} samples, others {n}")
        n = block.size
        append_rows(run_group["channels"][name], block)
    if "sample_counter" in run_group and n:
        counter = run_group["sample_counter"]
        if counter_start is None:
            counter_start = int(counter[-1]) + 1 if counter.shape[0] else 0
        append_rows(counter, np.arange(counter_start, counter_start + n, dtype=np.uint64))
    return n or 0


def segment_record(index, kind, first, last=-1, *, frequency_hz=math.nan, target_level=math.nan,
                   achieved_level=math.nan, level_units="") -> np.void:
    """One segments-table row as a record of :data:`SEGMENT_DTYPE` (text cut
    to its field); an open segment has ``last = -1``.  Write it with
    :func:`append_rows`, or over a row: ``table[i] = record``."""
    rows = np.array([(int(index), _text(kind, 8), float(frequency_hz), float(target_level),
                      float(achieved_level), _text(level_units, 16), int(first), int(last))],
                    dtype=SEGMENT_DTYPE)
    return rows[0]


def segment_row(seg: Segment) -> np.void:
    """The segments-table row of a Segment."""
    return segment_record(seg.index, seg.kind, seg.first, seg.last, frequency_hz=seg.frequency_hz,
                          target_level=seg.target_level, achieved_level=seg.achieved_level,
                          level_units=seg.level_units)


def event_row(time_s, sample, kind, message) -> tuple:
    """One events-table row (field order of :data:`EVENT_DTYPE`, text cut)."""
    return (float(time_s), int(sample), _text(kind, 32), _text(message, 256))


def finish_run(run_group, n_samples, complete=True):
    """Mark a clean end.  Under SWMR attributes cannot be added: close the
    SWMR file and reopen it with mode "r+" before calling this."""
    run_group.attrs["n_samples"] = np.int64(n_samples)
    run_group.attrs["complete"] = bool(complete)


def write_run(path, rec: Recording, run_name="run001", *, plan=None, instruments=None,
              sensors=None, operator="", host="", start_time=None, software_version=None,
              complete=True):
    """Write a whole recording as one run (added to ``path`` if it exists)."""
    import h5py

    unknown = [q for q in rec.channels if q not in CHANNEL_UNITS]
    if unknown:
        raise ValueError(f"cannot write channels {unknown}: not one of {list(CHANNEL_UNITS)}")
    specs = []
    for q, x in rec.channels.items():
        cal = {k: v for k, v in rec.calibration.get(q, {}).items()
               if k not in ("units", "quantity", "channel")}
        specs.append(ChannelSpec(
            name=q, quantity=q, units=CHANNEL_UNITS[q],
            dtype="f4" if np.asarray(x).dtype == np.float32 else "f8",
            sensitivity=float(cal.pop("sensitivity", math.nan)),
            sensitivity_units=str(cal.pop("sensitivity_units", "")),
            range=float(cal.pop("range", math.nan)), attrs=cal))
    md = rec.metadata
    with h5py.File(path, "a") as f:
        g = create_run_group(
            f, run_name, specs, sample_rate_hz=rec.sample_rate_hz,
            start_time=start_time or md.get("start_time"),
            software_version=software_version or md.get("software_version"),
            plan=plan if plan is not None else md.get("plan"),
            instruments=instruments if instruments is not None else md.get("instruments"),
            sensors=sensors if sensors is not None else md.get("sensors"),
            arm_length_m=rec.arm_length_m, operator=operator, host=host)
        first = int(round(rec.start_time_s * rec.sample_rate_hz))
        append_samples(g, {q: rec.channels[q] for q in rec.channels}, counter_start=max(first, 0))
        if rec.segments:
            append_rows(g["segments"], [segment_row(s) for s in rec.segments])
        if rec.events:
            append_rows(g["events"], [event_row(e.get("time_s", math.nan), e.get("sample", -1),
                                                e.get("kind", ""), e.get("message", ""))
                                      for e in rec.events])
        if complete:
            finish_run(g, rec.n_samples)


# ---------------------------------------------------------------- reading
#
# A run file comes from a writer that may have crashed, from another tool or
# from a damaged disk, so every member is checked for what it must be before
# it is used, and a failure of h5py or numpy on damaged bytes is turned into
# one line naming the member (:class:`Reading`).

def attr_text(value):
    """An HDF5 attribute as text, whatever byte form h5py returns it in."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray) and value.dtype.kind == "S":
        return value.tobytes().decode("utf-8", errors="replace")
    return str(value)


def _attr_value(value):
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


class Reading:
    """Context that names the member being read: any unexpected exception
    inside (h5py on a corrupt chunk, numpy on a strange type) becomes a
    RecordingError naming the file and that member."""

    def __init__(self, path, member="/"):
        self.path = Path(path)
        self.member = member

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None or issubclass(et, RecordingError) or not issubclass(et, Exception):
            return False
        reason = " ".join(f"{type(ev).__name__}: {ev}".split())
        raise RecordingError(self.path, f"cannot read member '{self.member}' ({reason}); "
                                        f"the file is damaged") from None


def _describe_value(value) -> str:
    if isinstance(value, (str, bytes)):
        return f"the text {attr_text(value)!r}"
    arr = np.asarray(value)
    if arr.ndim and arr.size != 1:
        return f"an array of shape {arr.shape}"
    return repr(arr.reshape(()).item() if arr.dtype.kind != "V" else arr)


def _number_attr(attrs, key, path, where, *, integer=False):
    """A numeric attribute (None if absent); refuses text, arrays and bools."""
    if key not in attrs:
        return None
    value = attrs[key]
    arr = np.asarray(value) if not isinstance(value, (str, bytes)) else None
    expected = "an integer" if integer else "a number"
    if arr is None or arr.size != 1 or arr.dtype.kind not in "iuf":
        raise RecordingError(path, f"{where} attribute {key!r} is {_describe_value(value)}, "
                                   f"expected {expected}")
    v = arr.reshape(()).item()
    if integer:
        if isinstance(v, float) and not (math.isfinite(v) and v == int(v)):
            raise RecordingError(path, f"{where} attribute {key!r} is {v!r}, expected an integer")
        return int(v)
    return float(v)


def _bool_attr(attrs, key, path, where):
    if key not in attrs:
        return None
    value = attrs[key]
    arr = np.asarray(value) if not isinstance(value, (str, bytes)) else None
    if arr is not None and arr.size == 1 and arr.dtype.kind in "biu" and arr.reshape(()).item() in (0, 1):
        return bool(arr.reshape(()).item())
    raise RecordingError(path, f"{where} attribute {key!r} is {_describe_value(value)}, "
                               f"expected true or false")


def _kind_of(obj) -> str:
    import h5py
    if isinstance(obj, h5py.Group):
        return "group"
    if isinstance(obj, h5py.Dataset):
        return "dataset"
    return type(obj).__name__


def get_member(parent, name, path, member, want):
    """``parent[name]`` checked to be a ``want`` ("group" or "dataset");
    None if absent.  A link to nothing is an error, not an absence."""
    import h5py

    link = parent.get(name, getlink=True)
    if link is None:
        return None
    try:
        obj = parent.get(name)
    except (KeyError, OSError, RuntimeError):
        obj = None
    if obj is None:
        target = getattr(link, "path", None)
        if isinstance(link, h5py.ExternalLink):
            target = f"{link.filename}:{link.path}"
        raise RecordingError(path, f"member '{member}' is a link to '{target}', which does not exist")
    if _kind_of(obj) != want:
        raise RecordingError(path, f"member '{member}' is a {_kind_of(obj)}, expected a {want}")
    return obj


def check_samples(d, path, member, *, what="samples", kinds="iuf"):
    """A channel or counter must be a 1-D array of real numbers."""
    if d.ndim != 1:
        shape = "a scalar" if d.ndim == 0 else f"a {d.ndim}-D array of shape {d.shape}"
        raise RecordingError(path, f"member '{member}' is {shape}, expected a 1-D array of {what}")
    kind = d.dtype.kind
    if kind == "c":
        raise RecordingError(path, f"member '{member}' holds complex values ({d.dtype}), expected "
                                   f"real {what} (the imaginary part would be lost)")
    if kind not in kinds:
        name = "compound" if d.dtype.names else str(d.dtype)
        expected = "integers" if kinds == "iu" else "real numbers"
        raise RecordingError(path, f"member '{member}' holds {name} values, expected {what} as {expected}")


def open_run_file(path, *, retry_s=0.0, locking=None):
    """The run file opened as a SWMR reader; RecordingError if it is not
    readable HDF5.  ``retry_s``: how long to wait for a writer that holds
    the file locked for a moment (while it writes its end mark).
    ``locking=False`` opens without a file lock (a live viewer must never
    stand between a writer and its end mark); None: h5py's default."""
    import time

    import h5py

    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "file not found")
    if path.is_dir():
        raise RecordingError(path, "is a directory, not a run file")
    try:
        signature = h5py.is_hdf5(str(path))
    except OSError as exc:
        raise RecordingError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if not signature:
        with open(path, "rb") as fh:
            head = fh.read(16)
        raise RecordingError(path, f"not an HDF5 file (no HDF5 signature; it starts {head!r})")
    deadline = time.monotonic() + retry_s
    while True:
        try:
            # swmr=True lets a run being written be read; it is harmless on a closed file.
            return h5py.File(path, "r", swmr=True, locking=locking)
        except (OSError, RuntimeError) as exc:
            text = " ".join(str(exc).split())
            # "unable to lock file" / "file locking", not "sblock->base_addr" of a truncated file
            if re.search(r"\block", text, re.IGNORECASE) and time.monotonic() < deadline:
                time.sleep(0.05)
                continue
            raise RecordingError(path, f"cannot open the HDF5 file ({text}); the file is "
                                       f"truncated or damaged") from None


def runs_group(f, path):
    """``/runs`` after checking the root attributes say this is a run file."""
    fmt = f.attrs.get("format")
    if fmt is None:
        raise RecordingError(path, f"missing root attribute 'format' (expected {FORMAT!r}): "
                                   f"not a finrig run file")
    if attr_text(fmt) != FORMAT:
        raise RecordingError(path, f"root attribute 'format' is {attr_text(fmt)!r}, expected {FORMAT!r}")
    version = _number_attr(f.attrs, "format_version", path, "root", integer=True)
    if version is None:
        raise RecordingError(path, "missing root attribute 'format_version'")
    if version > FORMAT_VERSION:
        raise RecordingError(path, f"format_version {version} is newer than this reader "
                                   f"({FORMAT_VERSION})")
    if version < 1:
        raise RecordingError(path, f"root attribute 'format_version' is {version}, expected 1 to "
                                   f"{FORMAT_VERSION}")
    runs = get_member(f, "runs", path, "/runs", "group")
    if runs is None:
        raise RecordingError(path, "missing group '/runs'")
    return runs


def choose_run(f, path, run=None, *, hint="choose one"):
    """(run group, run name, all names) of the run asked for, or of the only one."""
    runs = runs_group(f, path)
    names = sorted(runs)
    if not names:
        raise RecordingError(path, "no runs under '/runs'")
    if run is None:
        if len(names) > 1:
            raise RecordingError(path, f"holds {len(names)} runs, {hint}: {', '.join(names)}")
        run = names[0]
    if run not in names:
        raise RecordingError(path, f"no run {run!r}; runs: {', '.join(names)}")
    g = get_member(runs, run, path, f"/runs/{run}", "group")
    return g, run, names


def list_runs(path) -> list[str]:
    with open_run_file(path) as f, Reading(path):
        return sorted(runs_group(f, path))


@dataclass
class OpenRun:
    """One run of a run file opened for reading (:func:`open_run`); the
    file stays open until :meth:`close` or the end of a ``with`` block."""

    file: Any                  # h5py.File
    group: Any                 # h5py.Group /runs/<name>
    name: str
    names: list[str]           # every run of the file
    path: Path

    @property
    def where(self) -> str:
        return f"/runs/{self.name}"

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> "OpenRun":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_run(path, run=None, *, retry_s=0.0, locking=None, hint="choose one") -> OpenRun:
    """Open a run file as a SWMR reader, check its root format and version
    and choose ``run`` (or the only one): every reader's way in.  Raises
    RecordingError with one line naming the file and what was expected;
    ``hint`` ends the line for a file of several runs and no ``run``."""
    path = Path(path)
    f = open_run_file(path, retry_s=retry_s, locking=locking)
    try:
        with Reading(path):
            g, name, names = choose_run(f, path, run, hint=hint)
    except BaseException:
        f.close()
        raise
    return OpenRun(file=f, group=g, name=name, names=names, path=path)


@dataclass
class RunHeader:
    """The run group's attributes a reader relies on, checked."""

    sample_rate_hz: float
    complete: bool
    n_samples: int | None          # None: no end mark
    arm_length_m: float | None     # None: unknown


def run_header(g, path, where) -> RunHeader:
    from .limits import ARM_LENGTH_M, SAMPLE_RATE_HZ, in_range

    rate = _number_attr(g.attrs, "sample_rate_hz", path, where)
    if rate is None:
        raise RecordingError(path, f"{where} lacks attribute 'sample_rate_hz'")
    if not in_range(rate, SAMPLE_RATE_HZ):
        raise RecordingError(path, f"{where} attribute 'sample_rate_hz' is {rate!r}, expected a "
                                   f"finite rate > 0 Hz (up to {SAMPLE_RATE_HZ[1]:g})")
    n = _number_attr(g.attrs, "n_samples", path, where, integer=True)
    if n is not None and n < 0:
        raise RecordingError(path, f"{where} attribute 'n_samples' is {n}, expected a count >= 0")
    complete = _bool_attr(g.attrs, "complete", path, where)
    arm = _number_attr(g.attrs, "arm_length_m", path, where)
    if arm is not None and math.isnan(arm):
        arm = None  # unknown
    if arm is not None and not in_range(arm, ARM_LENGTH_M):
        raise RecordingError(path, f"{where} attribute 'arm_length_m' is {arm!r}, expected a length "
                                   f"between {ARM_LENGTH_M[0]:g} and {ARM_LENGTH_M[1]:g} m (NaN if unknown)")
    return RunHeader(sample_rate_hz=rate, complete=bool(complete), n_samples=n, arm_length_m=arm)


def _table(g, name, path, where, dtype):
    """A compound table (segments, events) checked for every field readers use."""
    member = f"{where}/{name}"
    d = get_member(g, name, path, member, "dataset")
    if d is None:
        return None
    if d.ndim != 1 or d.dtype.names is None:
        shape = "a scalar" if d.ndim == 0 else f"of shape {d.shape}"
        if d.dtype.names is None:
            raise RecordingError(path, f"member '{member}' holds {d.dtype} values, expected a table "
                                       f"with fields {', '.join(dtype.names)}")
        raise RecordingError(path, f"member '{member}' is {shape}, expected a 1-D table")
    missing = [n for n in dtype.names if n not in d.dtype.names]
    if missing:
        raise RecordingError(path, f"member '{member}' lacks field(s) {', '.join(missing)} "
                                   f"(expected {', '.join(dtype.names)})")
    for n in dtype.names:
        want, have = dtype[n].kind, d.dtype[n].kind
        if (want == "S") != (have in "SUO") or (want != "S" and have not in "iuf"):
            raise RecordingError(path, f"member '{member}' field {n!r} holds {d.dtype[n]} values, "
                                       f"expected {'text' if want == 'S' else 'numbers'}")
    return d[()]


def _int_cell(value, path, member, field, row):
    v = float(value) if np.asarray(value).dtype.kind == "f" else int(value)
    if isinstance(v, float):
        if not (math.isfinite(v) and v == round(v) and abs(v) < 2 ** 62):
            raise RecordingError(path, f"member '{member}' row {row}: field {field!r} is {v!r}, "
                                       f"expected an integer")
        v = int(v)
    return v


def segment_rows(g, path, where) -> list[dict]:
    """The segments table as dicts of Python values; [] if there is none."""
    from .limits import MAX_SEGMENT_INDEX

    rows = _table(g, "segments", path, where, SEGMENT_DTYPE)
    member = f"{where}/segments"
    out = []
    for k, row in enumerate([] if rows is None else rows):
        s = {n: _int_cell(row[n], path, member, n, k) for n in ("index", "first_sample", "last_sample")}
        if not -1 <= s["index"] <= MAX_SEGMENT_INDEX:
            raise RecordingError(path, f"member '{member}' row {k}: index {s['index']} is outside "
                                       f"-1..{MAX_SEGMENT_INDEX}")
        if s["first_sample"] < 0:
            raise RecordingError(path, f"member '{member}' row {k}: first_sample {s['first_sample']} "
                                       f"is negative")
        for n in ("frequency_hz", "target_level", "achieved_level"):
            s[n] = float(row[n])
        s["kind"] = attr_text(row["kind"])
        s["level_units"] = attr_text(row["level_units"])
        out.append(s)
    return out


def event_rows(g, path, where) -> list[dict]:
    rows = _table(g, "events", path, where, EVENT_DTYPE)
    member = f"{where}/events"
    return [{"time_s": float(row["time_s"]), "sample": _int_cell(row["sample"], path, member, "sample", k),
             "kind": attr_text(row["kind"]), "message": attr_text(row["message"])}
            for k, row in enumerate([] if rows is None else rows)]


def channel_datasets(g, path, where) -> dict:
    """name -> dataset of every channel under ``<where>/channels``, each
    checked to be a 1-D array of real numbers (subgroups are skipped)."""
    ch = get_member(g, "channels", path, f"{where}/channels", "group")
    if ch is None:
        raise RecordingError(path, f"missing group '{where}/channels'")
    out = {}
    for name in ch:
        member = f"{where}/channels/{name}"
        link = ch.get(name, getlink=True)
        obj = ch.get(name)
        if obj is None:
            get_member(ch, name, path, member, "dataset")  # raises: a link to nothing
        if _kind_of(obj) != "dataset":
            continue  # a group is not a channel: room for later extensions
        del link
        check_samples(obj, path, member)
        out[name] = obj
    return out


def counter_dataset(g, path, where):
    d = get_member(g, "sample_counter", path, f"{where}/sample_counter", "dataset")
    if d is not None:
        check_samples(d, path, f"{where}/sample_counter", what="sample counts", kinds="iu")
    return d


def _json_attr(attrs, key):
    if key not in attrs:
        return None
    text = attr_text(attrs[key])
    try:
        return json.loads(text)
    except ValueError:
        return text  # a damaged plan should not hide the data


def read_run(path, run=None) -> Recording:
    """One run of a run file as a Recording in SI."""
    path = Path(path)
    with open_run(path, run) as opened, Reading(path) as reading:
        g, run, where = opened.group, opened.name, opened.where
        reading.member = where
        head = run_header(g, path, where)
        rate, complete = head.sample_rate_hz, head.complete

        candidates: dict[str, list[tuple]] = {}
        ignored: list[str] = []
        for dname, d in channel_datasets(g, path, where).items():
            for key in ("quantity", "units"):
                if key not in d.attrs:
                    raise RecordingError(path, f"channel '{where}/channels/{dname}' lacks attribute {key!r}")
            quantity = attr_text(d.attrs["quantity"]).strip().lower()
            if quantity not in COLUMN_NAMES or quantity == "time":
                ignored.append(dname)  # drive, monitor, voltage ...: not analysed
                continue
            try:
                conv = conversion(quantity, attr_text(d.attrs["units"]), path)
            except RecordingError as exc:
                raise RecordingError(path, f"channel '{where}/channels/{dname}': {exc.problem}") from None
            candidates.setdefault(conv.quantity, []).append((dname, d, conv))
        # Two channels of one quantity (a base and a tip accelerometer): the
        # one named after the quantity is analysed.
        chosen = {}
        for q, cands in candidates.items():
            named = [c for c in cands if c[0] == q]
            if len(cands) > 1 and not named:
                raise RecordingError(path, f"channels {', '.join(repr(c[0]) for c in cands)} all give "
                                           f"{q!r}; name the one to analyse {q!r}")
            chosen[q] = named[0] if named else cands[0]
            ignored.extend(c[0] for c in cands if c is not chosen[q])
        if not chosen:
            raise RecordingError(path, f"'{where}/channels' holds no force, moment or motion channel")

        lengths = {dname: d.shape[0] for dname, d, _ in chosen.values()}
        counter = counter_dataset(g, path, where)
        if counter is not None:
            lengths["sample_counter"] = counter.shape[0]
        n = min(lengths.values())
        if head.n_samples is not None:
            declared = head.n_samples
            if complete and n < declared:
                short = ", ".join(f"{k} ({v})" for k, v in lengths.items() if v < declared)
                raise RecordingError(path, f"{where} says n_samples={declared} but {short} hold fewer")
            n = min(n, declared)
        metadata = {"run": run, "state": "complete" if complete else
                    ("closed-incomplete" if head.n_samples is not None else "open-or-crashed")}
        start = 0.0
        if counter is not None and n:
            reading.member = f"{where}/sample_counter"
            c = counter[:n].astype(np.int64)
            breaks = np.flatnonzero(np.diff(c) != 1)
            if breaks.size:
                i = int(breaks[0]) + 1
                if complete:
                    raise RecordingError(path, f"{where}/sample_counter jumps from {c[i - 1]} to {c[i]} "
                                               f"at sample {i}: samples were dropped")
                # A crash can leave resized but unwritten rows: keep the consistent part.
                metadata["truncated_at_sample"] = i
                n = i
            start = float(c[0]) / rate
        if n == 0:
            raise RecordingError(path, f"run {run!r} holds no samples")

        channels, calibration = {}, {}
        for q, (dname, d, conv) in chosen.items():
            reading.member = f"{where}/channels/{dname}"
            x = np.asarray(d[:n], dtype=np.float64)
            channels[q] = x * conv.factor if conv.factor != 1.0 else x
            cal = {k: _attr_value(v) for k, v in d.attrs.items()}
            cal["channel"] = dname
            calibration[q] = cal

        reading.member = f"{where}/segments"
        segments = []
        for row in segment_rows(g, path, where):
            first, last = row["first_sample"], row["last_sample"]
            if first >= n:
                continue  # began after the last sample kept
            if last < first or last >= n:
                if complete and last >= n:
                    raise RecordingError(path, f"{where}/segments: segment {row['index']} "
                                               f"ends at sample {last}, past the last ({n - 1})")
                last = n - 1  # open when the run stopped
            segments.append(Segment(
                index=row["index"], kind=row["kind"], first=first, last=last,
                frequency_hz=row["frequency_hz"], target_level=row["target_level"],
                achieved_level=row["achieved_level"], level_units=row["level_units"]))
        reading.member = f"{where}/events"
        events = event_rows(g, path, where)

        reading.member = where
        for key in ("start_time", "software_version", "operator", "host"):
            if key in g.attrs:
                metadata[key] = attr_text(g.attrs[key])
        for key in ("plan", "instruments", "sensors"):
            value = _json_attr(g.attrs, key)
            if value is not None:
                metadata[key] = value
        if ignored:
            metadata["ignored_channels"] = sorted(ignored)
        arm = math.nan if head.arm_length_m is None else head.arm_length_m
    return Recording(source=str(path), sample_rate_hz=rate, channels=channels, segments=segments,
                     events=events, metadata=metadata, arm_length_m=None if math.isnan(arm) else arm,
                     start_time_s=start, calibration=calibration, complete=complete)
