"""The FRF part of a run file: ``/runs/<run>/frf/<point>`` (docs/runfile.md,
"FRF results of an impact test").  Only numpy here (h5py objects are passed
in): ``rigctl`` imports this in every impact run and ``rigctl info``.

Two layouts are read:

* **streamed** (``frf`` group attribute ``layout = 2``, written since the FRFs
  are streamed per point): the run's samples are written in HDF5's SWMR mode,
  which can write into existing datasets but cannot create groups, datasets
  or attributes.  So every *planned* point's group, its static attributes
  and fixed-shape datasets are created before the stream starts
  (:func:`create_frf_points`): ``frequency_hz`` (the axis, known from the
  record length and sample rate), ``H1``, ``H2``, ``coherence`` filled with
  NaN, ``records`` (the acquisition counter of the first sample of each
  averaged record, −1 until known: the raw hits can be cut from the
  channels again to reprocess them), and the scalar datasets ``averages``,
  ``rejected``, ``rejections`` and ``done`` (0).  When a point is done its numbers are written, the file
  is flushed, and only then ``done`` is set to 1 (:func:`write_frf_point`):
  ``done = 1`` on disk implies its numbers are on disk, even after a kill.
  A point with ``done = 0`` was not measured (the run stopped first, or no
  hit was accepted): readers skip it.
* **closed** (no ``layout`` attribute; files written before the change): a
  group only for each measured point, ``averages``/``rejected``/
  ``rejections`` as attributes, no ``done``.

Every dataset is contiguous and created *with* its data, so its file space
is allocated before SWMR starts: a later write changes raw data only, never
the file's metadata.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LAYOUT", "REJECTIONS_BYTES", "FrfPointSpec", "FrfPoint", "FrfLayoutError",
           "frequency_axis", "create_frf_points", "check_frf_point", "write_frf_point",
           "read_frf_points"]

#: ``frf`` group attribute ``layout`` of the streamed layout.
LAYOUT = 2
#: Room for a point's rejection reasons (UTF-8, cut at a character boundary).
REJECTIONS_BYTES = 2048
_STATIC = ("response_node", "response_component", "reference_node", "reference_component")


class FrfLayoutError(ValueError):
    """An FRF point of a run file is not as docs/runfile.md says (message names the member)."""


@dataclass
class FrfPointSpec:
    """A planned point: what is known before the first hit."""
    name: str                          # "p017"
    response: tuple[int, int]          # (node id, component 1–6)
    reference: tuple[int, int]
    quantity: str                      # receptance | mobility | accelerance
    window: str                        # the windows, as text


@dataclass
class FrfPoint:
    """A point as read from a run file."""
    name: str
    response: tuple[int, int]
    reference: tuple[int, int]
    quantity: str
    window: str
    frequency_hz: np.ndarray
    H1: np.ndarray
    H2: np.ndarray | None
    coherence: np.ndarray | None
    averages: int
    rejected: int
    rejections: str
    records: np.ndarray                # first counter of each averaged record (streamed layout)
    done: bool                         # False: planned but not measured (streamed layout only)


def frequency_axis(fs: float, n_record: int, f_max_hz: float) -> np.ndarray:
    """The lines an impact record gives: rfft lines of ``n_record`` samples at
    ``fs`` (pyFRF's own axis), without 0 Hz, up to ``f_max_hz``."""
    f = np.fft.rfftfreq(int(n_record), 1.0 / fs)[1:]
    return f[f <= f_max_hz]


def _cut(text: str, n: int) -> bytes:
    b = text.encode("utf-8")
    if len(b) <= n:
        return b
    return b[:n].decode("utf-8", "ignore").encode("utf-8")


def create_frf_points(run_group, points: list[FrfPointSpec], frequency_hz, averages: int) -> None:
    """Create ``frf/<point>`` for every planned point (before SWMR starts);
    ``averages``: the most records a point averages."""
    f = np.asarray(frequency_hz, dtype=np.float64)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"frequency axis of shape {f.shape}: expected at least one line")
    if averages < 1:
        raise ValueError(f"averages = {averages}: expected >= 1")
    g = run_group.create_group("frf")
    g.attrs["layout"] = np.int64(LAYOUT)
    nan = np.full(f.shape, np.nan)
    cnan = np.full(f.shape, complex(np.nan, np.nan))
    for p in points:
        h = g.create_group(p.name)
        for key, value in zip(_STATIC, (*p.response, *p.reference)):
            h.attrs[key] = np.int64(value)
        h.attrs["quantity"] = p.quantity
        h.attrs["window"] = p.window
        h.create_dataset("frequency_hz", data=f)
        h.create_dataset("H1", data=cnan)
        h.create_dataset("H2", data=cnan)
        h.create_dataset("coherence", data=nan)
        h.create_dataset("records", data=np.full(int(averages), -1, dtype=np.int64))
        h.create_dataset("averages", data=np.int32(0))
        h.create_dataset("rejected", data=np.int32(0))
        h.create_dataset("rejections", data=np.bytes_(b""), dtype=f"S{REJECTIONS_BYTES}")
        h.create_dataset("done", data=np.int8(0))


def check_frf_point(frequency_hz, planned_hz, H1, H2, coherence) -> None:
    """Refuse (ValueError) an estimate that does not fit the planned slots:
    called before the point is queued, so the writer never meets it."""
    f, p = np.asarray(frequency_hz), np.asarray(planned_hz)
    if f.shape != p.shape or not np.array_equal(f, p):
        raise ValueError(f"the estimate's frequency axis ({f.size} lines) is not the planned "
                         f"one ({p.size} lines, {p[0]:g}–{p[-1]:g} Hz)")
    for name, x in (("H1", H1), ("H2", H2), ("coherence", coherence)):
        if np.shape(x) != p.shape:
            raise ValueError(f"{name} has shape {np.shape(x)}, expected {p.shape}")


def write_frf_point(run_group, name: str, *, H1, H2, coherence, records, rejected: int,
                    reasons: list[str]) -> None:
    """Fill point ``name``'s slots, flush, then set ``done`` (the SWMR writer's thread).
    ``records``: first acquisition counter of each averaged record."""
    h = run_group["frf"][name]
    first = np.asarray(records, dtype=np.int64)
    slots = h["records"]
    if first.ndim != 1 or not 1 <= first.size <= slots.shape[0]:
        raise ValueError(f"{first.size} records for {slots.shape[0]} slots")
    row = np.full(slots.shape, -1, dtype=np.int64)
    row[:first.size] = first
    slots[...] = row
    h["H1"][...] = np.asarray(H1, np.complex128)
    h["H2"][...] = np.asarray(H2, np.complex128)
    h["coherence"][...] = np.asarray(coherence, np.float64)
    h["averages"][()] = np.int32(first.size)
    h["rejected"][()] = np.int32(rejected)
    h["rejections"][()] = np.bytes_(_cut("; ".join(reasons), REJECTIONS_BYTES))
    # the numbers reach the file before the flag that vouches for them
    run_group.file.flush()
    h["done"][()] = np.int8(1)


def _text(v) -> str:
    if isinstance(v, bytes | np.bytes_):
        return bytes(v).decode("utf-8", "replace")
    return str(v)


def _scalar(h, key, default):
    """A value that is a dataset (streamed layout) or an attribute (closed
    layout; optional there, as it always was for readers)."""
    if key in h and not hasattr(h[key], "keys"):
        return h[key][()]
    return h.attrs.get(key, default)


def _records(h) -> np.ndarray:
    if "records" not in h:
        return np.zeros(0, np.int64)
    r = np.asarray(h["records"][()], dtype=np.int64).reshape(-1)
    return r[r >= 0]


def read_frf_points(frf_group, where: str, *, include_undone: bool = False) -> list[FrfPoint]:
    """The points of an ``frf`` group (either layout), in name order; points
    not done are left out unless ``include_undone``.  Raises
    :class:`FrfLayoutError` naming the member that is missing or wrong."""
    streamed = "layout" in frf_group.attrs
    out = []
    for name in sorted(frf_group.keys()):
        h = frf_group[name]
        w = f"{where}/{name}"
        if not hasattr(h, "keys"):
            raise FrfLayoutError(f"{w}: expected a group of one FRF point")
        for ds in ("frequency_hz", "H1"):
            if ds not in h:
                raise FrfLayoutError(f"{w}: missing {ds!r}")
        for ds in h.values():
            refresh = getattr(ds, "refresh", None)
            if refresh is not None:
                refresh()   # a reader of a file still written (SWMR) sees the last flush
        a = h.attrs
        try:
            resp = (int(a["response_node"]), int(a["response_component"]))
            ref = (int(a["reference_node"]), int(a["reference_component"]))
        except KeyError as e:
            raise FrfLayoutError(f"{w}: missing {e}") from None
        except (TypeError, ValueError):
            raise FrfLayoutError(f"{w}: response/reference node and component attributes: "
                                 "expected whole numbers") from None
        if streamed:
            if "done" not in h:
                raise FrfLayoutError(f"{w}: missing 'done' (the frf group says layout "
                                     f"{_text(frf_group.attrs['layout'])})")
            done = bool(int(h["done"][()]) == 1)
        else:
            done = True
        if not done and not include_undone:
            continue
        f = np.asarray(h["frequency_hz"][()], dtype=float)
        H1 = np.asarray(h["H1"][()])
        if H1.shape != f.shape:
            raise FrfLayoutError(f"{w}/H1: {H1.shape[0] if H1.ndim else 0} lines, "
                                 f"frequency_hz has {f.size}")
        H2 = np.asarray(h["H2"][()]) if "H2" in h else None
        coh = np.asarray(h["coherence"][()], dtype=float) if "coherence" in h else None
        out.append(FrfPoint(
            name=name, response=resp, reference=ref, quantity=_text(a.get("quantity", "mobility")),
            window=_text(a.get("window", "")), frequency_hz=f, H1=H1, H2=H2, coherence=coh,
            averages=int(_scalar(h, "averages", 0)) if done else 0,
            rejected=int(_scalar(h, "rejected", 0)) if done else 0,
            rejections=_text(_scalar(h, "rejections", "")) if done else "",
            records=_records(h) if done else np.zeros(0, np.int64), done=done))
    return out
