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
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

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


def segment_row(seg: Segment) -> tuple:
    """A segments-table row; an open segment is written with last = -1."""
    return (seg.index, _text(seg.kind, 8), seg.frequency_hz, seg.target_level,
            seg.achieved_level, _text(seg.level_units, 16), seg.first, seg.last)


def event_row(time_s, sample, kind, message) -> tuple:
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


def _open(path):
    import h5py

    path = Path(path)
    if not h5py.is_hdf5(str(path)):
        with open(path, "rb") as fh:
            head = fh.read(16)
        raise RecordingError(path, f"not an HDF5 file (no HDF5 signature; it starts {head!r})")
    try:
        # swmr=True lets a run being written be read; it is harmless on a closed file.
        return h5py.File(path, "r", swmr=True)
    except OSError as exc:
        raise RecordingError(path, f"cannot open the HDF5 file ({exc}); if a writer crashed "
                                   f"outside SWMR mode, 'h5clear -s' may recover it") from None


def _runs_group(f, path):
    fmt = f.attrs.get("format")
    if fmt is None:
        raise RecordingError(path, f"missing root attribute 'format' (expected {FORMAT!r}): "
                                   f"not a finrig run file")
    if attr_text(fmt) != FORMAT:
        raise RecordingError(path, f"root attribute 'format' is {attr_text(fmt)!r}, expected {FORMAT!r}")
    version = f.attrs.get("format_version")
    if version is None:
        raise RecordingError(path, "missing root attribute 'format_version'")
    if int(version) > FORMAT_VERSION:
        raise RecordingError(path, f"format_version {int(version)} is newer than this reader "
                                   f"({FORMAT_VERSION})")
    if "runs" not in f:
        raise RecordingError(path, "missing group '/runs'")
    return f["runs"]


def list_runs(path) -> list[str]:
    with _open(path) as f:
        return sorted(_runs_group(f, path))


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
    import h5py

    path = Path(path)
    with _open(path) as f:
        runs = _runs_group(f, path)
        names = sorted(runs)
        if not names:
            raise RecordingError(path, "no runs under '/runs'")
        if run is None:
            if len(names) > 1:
                raise RecordingError(path, f"holds {len(names)} runs, choose one: {', '.join(names)}")
            run = names[0]
        if run not in runs:
            raise RecordingError(path, f"no run {run!r}; runs: {', '.join(names)}")
        g = runs[run]
        where = f"/runs/{run}"
        if "sample_rate_hz" not in g.attrs:
            raise RecordingError(path, f"{where} lacks attribute 'sample_rate_hz'")
        rate = float(g.attrs["sample_rate_hz"])
        if not rate > 0:
            raise RecordingError(path, f"{where} attribute 'sample_rate_hz' is {rate!r}, must be > 0")
        if "channels" not in g or not isinstance(g["channels"], h5py.Group):
            raise RecordingError(path, f"missing group '{where}/channels'")
        complete = bool(g.attrs.get("complete", False))

        candidates, ignored = {}, []
        for dname, d in g["channels"].items():
            if not isinstance(d, h5py.Dataset):
                continue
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
        counter = g.get("sample_counter")
        if counter is not None:
            lengths["sample_counter"] = counter.shape[0]
        n = min(lengths.values())
        if "n_samples" in g.attrs:
            declared = int(g.attrs["n_samples"])
            if complete and n < declared:
                short = ", ".join(f"{k} ({v})" for k, v in lengths.items() if v < declared)
                raise RecordingError(path, f"{where} says n_samples={declared} but {short} hold fewer")
            n = min(n, declared)
        metadata = {"run": run}
        start = 0.0
        if counter is not None and n:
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
            x = np.asarray(d[:n], dtype=np.float64)
            channels[q] = x * conv.factor if conv.factor != 1.0 else x
            cal = {k: _attr_value(v) for k, v in d.attrs.items()}
            cal["channel"] = dname
            calibration[q] = cal

        segments = []
        if "segments" in g:
            for row in g["segments"][()]:
                first, last = int(row["first_sample"]), int(row["last_sample"])
                if first >= n:
                    continue  # began after the last sample kept
                if last < first or last >= n:
                    if complete and last >= n:
                        raise RecordingError(path, f"{where}/segments: segment {int(row['index'])} "
                                                   f"ends at sample {last}, past the last ({n - 1})")
                    last = n - 1  # open when the run stopped
                segments.append(Segment(
                    index=int(row["index"]), kind=attr_text(row["kind"]), first=first, last=last,
                    frequency_hz=float(row["frequency_hz"]), target_level=float(row["target_level"]),
                    achieved_level=float(row["achieved_level"]),
                    level_units=attr_text(row["level_units"])))
        events = []
        if "events" in g:
            for row in g["events"][()]:
                events.append({"time_s": float(row["time_s"]), "sample": int(row["sample"]),
                               "kind": attr_text(row["kind"]), "message": attr_text(row["message"])})

        for key in ("start_time", "software_version", "operator", "host"):
            if key in g.attrs:
                metadata[key] = attr_text(g.attrs[key])
        for key in ("plan", "instruments", "sensors"):
            value = _json_attr(g.attrs, key)
            if value is not None:
                metadata[key] = value
        if ignored:
            metadata["ignored_channels"] = sorted(ignored)
        arm = float(g.attrs.get("arm_length_m", math.nan))
    return Recording(source=str(path), sample_rate_hz=rate, channels=channels, segments=segments,
                     events=events, metadata=metadata, arm_length_m=None if math.isnan(arm) else arm,
                     start_time_s=start, calibration=calibration, complete=complete)
