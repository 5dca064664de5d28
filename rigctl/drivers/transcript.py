"""Record and replay the bytes a driver exchanges with an instrument.

:class:`RecordingAdapter` wraps any :class:`~rigctl.drivers.adapters.Adapter`
(real or simulated instrument alike) and appends every exchange to a JSON
lines file; :class:`ReplayAdapter` plays such a file back to a driver with no
instrument at all, and raises :class:`~rigctl.drivers.errors.TranscriptMismatch`
as soon as the driver writes anything other than what was recorded (or reads
when a write was recorded, opens when a read was recorded, ...).

Transcript format (``rigctl-transcript`` version 1)
---------------------------------------------------

UTF-8 text, one JSON object per line.  The first line is a header::

    {"format": "rigctl-transcript", "version": 1, "dir": "meta",
     "adapter": "VisaAdapter", "kind": "visa", "resource": "TCPIP0::...",
     "read_termination": "\\n", "created": "2025-01-01T12:00:00+00:00", ...}

followed by one record per operation, in order::

    {"i": 1, "t": 0.000412, "dir": "event", "event": "open"}
    {"i": 2, "t": 0.000530, "dir": "write", "latin1": "*IDN?\\n"}
    {"i": 3, "t": 0.000801, "dir": "read", "op": "line", "latin1": "rigctl,...\\n"}
    {"i": 4, "t": 0.091000, "dir": "read", "op": "exact", "n": 2, "latin1": "#6"}
    {"i": 5, "t": 0.091100, "dir": "read", "op": "exact", "n": 1236, "base64": "UkdEMTAA..."}
    {"i": 6, "t": 2.000000, "dir": "read", "op": "line", "latin1": "", "error": "timeout"}
    {"i": 7, "t": 2.001000, "dir": "event", "event": "clear"}

* ``t``: seconds since the recording started (``time.monotonic``).
* ``dir``: ``write`` (host → instrument), ``read`` (instrument → host),
  ``event`` (``open``, ``close``, ``clear``) or ``meta``.
* bytes are given either as ``latin1`` (when every byte is printable ASCII,
  TAB, CR or LF) or as ``base64``.
* ``op``: ``line`` (read up to the terminator) or ``exact`` (``n`` bytes).
* ``error``: the operation failed: ``timeout`` (InstrumentTimeout; the bytes
  are the partial data) or ``connection_lost`` (ConnectionLost), with an
  optional ``message``.

Unknown keys are ignored on replay, so transcripts taken at the real rig
(with extra metadata) replay the same way.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import threading
import time
from pathlib import Path
from typing import IO, Iterable

from .adapters import Adapter
from .errors import ConnectionLost, InstrumentTimeout, TranscriptMismatch

FORMAT = "rigctl-transcript"
VERSION = 1
_TEXT_BYTES = frozenset(range(0x20, 0x7F)) | {0x09, 0x0A, 0x0D}


def encode_bytes(data: bytes) -> dict:
    if all(b in _TEXT_BYTES for b in data):
        return {"latin1": data.decode("latin-1")}
    return {"base64": base64.b64encode(data).decode("ascii")}


def decode_bytes(rec: dict) -> bytes:
    if "latin1" in rec:
        return rec["latin1"].encode("latin-1")
    if "base64" in rec:
        return base64.b64decode(rec["base64"])
    return b""


def _show(data: bytes, limit: int = 80) -> str:
    s = repr(data[:limit])
    return s + ("..." if len(data) > limit else "")


def load_transcript(path) -> tuple[dict, list[dict]]:
    """Return (header, records) of a transcript file."""
    header: dict = {}
    records: list[dict] = []
    with open(path, "r", encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{lineno}: not JSON: {exc}") from None
            if rec.get("dir") == "meta":
                if rec.get("format") != FORMAT:
                    raise ValueError(f"{path}:{lineno}: not a {FORMAT} file")
                if int(rec.get("version", 0)) > VERSION:
                    raise ValueError(f"{path}:{lineno}: transcript version {rec['version']} "
                                     f"is newer than {VERSION}")
                header = rec
                continue
            records.append(rec)
    return header, records


class RecordingAdapter(Adapter):
    """Wrap an adapter and record every exchange (see module docstring).

    ``sink`` is a path (the file is created/truncated) or an open text file.
    Extra keyword ``meta`` entries go into the header line.
    """

    kind = "recording"

    def __init__(self, inner: Adapter, sink, **meta):
        super().__init__(inner.resource, timeout_s=inner.timeout_s,
                         read_termination=inner.read_termination)
        self.inner = inner
        self._own = not hasattr(sink, "write")
        self._fh: IO[str] = open(sink, "w", encoding="utf-8") if self._own else sink
        self._t0 = time.monotonic()
        self._i = 0
        self._lock = threading.Lock()
        head = {"format": FORMAT, "version": VERSION, "dir": "meta"}
        head.update(inner.describe())
        head["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        head.update(meta)
        self._emit(head, numbered=False)

    # -- recording ---------------------------------------------------------
    def _emit(self, rec: dict, numbered: bool = True) -> None:
        with self._lock:
            if numbered:
                self._i += 1
                rec = {"i": self._i, "t": round(time.monotonic() - self._t0, 6), **rec}
            self._fh.write(json.dumps(rec, separators=(", ", ": ")) + "\n")
            self._fh.flush()

    def _failed(self, rec: dict, exc: Exception) -> None:
        if isinstance(exc, InstrumentTimeout):
            rec.update(encode_bytes(exc.partial))
            rec["error"] = "timeout"
        else:
            rec["error"] = "connection_lost"
            rec["message"] = str(getattr(exc, "detail", exc))
        self._emit(rec)

    def _apply_timeout(self) -> None:
        self.inner.timeout_s = self._timeout_s

    @property
    def timeout_s(self) -> float:
        return self.inner.timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        self._timeout_s = float(value)
        self.inner.timeout_s = value

    @property
    def resource(self):
        return self.inner.resource

    @resource.setter
    def resource(self, value):
        if hasattr(self, "inner"):
            self.inner.resource = value

    def describe(self) -> dict:
        return self.inner.describe()

    # -- adapter interface -----------------------------------------------
    def open(self) -> None:
        try:
            self.inner.open()
        except ConnectionLost as exc:
            self._failed({"dir": "event", "event": "open"}, exc)
            raise
        self._emit({"dir": "event", "event": "open"})

    def close(self) -> None:
        self.inner.close()
        self._emit({"dir": "event", "event": "close"})

    def finish(self) -> None:
        """Close the transcript file (not the inner adapter)."""
        if self._own and not self._fh.closed:
            self._fh.close()

    @property
    def is_open(self) -> bool:
        return self.inner.is_open

    def write(self, data: bytes) -> None:
        rec = {"dir": "write", **encode_bytes(bytes(data))}
        try:
            self.inner.write(data)
        except (InstrumentTimeout, ConnectionLost) as exc:
            rec.pop("latin1", None)
            rec.pop("base64", None)
            rec.update(encode_bytes(bytes(data)))
            rec["error"] = "timeout" if isinstance(exc, InstrumentTimeout) else "connection_lost"
            rec["message"] = str(getattr(exc, "detail", exc))
            self._emit(rec)
            raise
        self._emit(rec)

    def read_line(self) -> bytes:
        try:
            data = self.inner.read_line()
        except (InstrumentTimeout, ConnectionLost) as exc:
            self._failed({"dir": "read", "op": "line"}, exc)
            raise
        self._emit({"dir": "read", "op": "line", **encode_bytes(data)})
        return data

    def read_exact(self, n: int) -> bytes:
        try:
            data = self.inner.read_exact(n)
        except (InstrumentTimeout, ConnectionLost) as exc:
            self._failed({"dir": "read", "op": "exact", "n": int(n)}, exc)
            raise
        self._emit({"dir": "read", "op": "exact", "n": int(n), **encode_bytes(data)})
        return data

    def clear(self) -> None:
        try:
            self.inner.clear()
        except ConnectionLost as exc:
            self._failed({"dir": "event", "event": "clear"}, exc)
            raise
        self._emit({"dir": "event", "event": "clear"})


class ReplayAdapter(Adapter):
    """Play a transcript back to a driver (see module docstring).

    The adapter starts *closed* if the transcript begins with an ``open``
    event, so that constructing a driver consumes it.  Call
    :meth:`assert_complete` at the end to check that nothing was left out.
    """

    kind = "replay"

    def __init__(self, source, *, records: Iterable[dict] | None = None):
        if records is None:
            header, recs = load_transcript(source)
        else:
            header, recs = {}, list(records)
        self.header = header
        self.records = recs
        self.pos = 0
        resource = header.get("resource", str(source))
        term = header.get("read_termination", "\n").encode("latin-1")
        super().__init__(resource, timeout_s=1.0, read_termination=term)
        first = recs[0] if recs else {}
        self._open = not (first.get("dir") == "event" and first.get("event") == "open")
        self.path = str(source)

    # -- helpers -----------------------------------------------------------
    def _describe(self, rec: dict | None) -> str:
        if rec is None:
            return "end of transcript"
        d = rec.get("dir")
        if d == "write":
            return f"write {_show(decode_bytes(rec))}"
        if d == "read":
            if rec.get("op") == "exact":
                return f"read of {rec.get('n')} bytes"
            return "read of a line"
        if d == "event":
            return f"{rec.get('event')} event"
        return f"record {rec!r}"

    def _next(self, want: str) -> dict:
        rec = self.records[self.pos] if self.pos < len(self.records) else None
        if rec is None:
            raise TranscriptMismatch(self.pos + 1, "end of transcript", want)
        self.pos += 1
        return rec

    def _mismatch(self, rec, got: str):
        return TranscriptMismatch(self.pos, self._describe(rec), got)

    def _raise_recorded_error(self, rec: dict, data: bytes = b"") -> None:
        err = rec.get("error")
        if err == "timeout":
            raise InstrumentTimeout(self.resource, self.timeout_s, None, partial=data)
        if err == "connection_lost":
            raise ConnectionLost(self.resource, rec.get("message", "recorded"))

    def _event(self, name: str) -> None:
        rec = self._next(f"{name} event")
        if rec.get("dir") != "event" or rec.get("event") != name:
            raise self._mismatch(rec, f"{name} event")
        self._raise_recorded_error(rec)

    # -- adapter interface -----------------------------------------------
    def open(self) -> None:
        self._event("open")
        self._open = True

    def close(self) -> None:
        """Consume a recorded close event if it is next (closing is never a deviation)."""
        if self.pos < len(self.records):
            rec = self.records[self.pos]
            if rec.get("dir") == "event" and rec.get("event") == "close":
                self.pos += 1
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def _apply_timeout(self) -> None:
        pass

    def write(self, data: bytes) -> None:
        data = bytes(data)
        rec = self._next(f"write {_show(data)}")
        if rec.get("dir") != "write":
            raise self._mismatch(rec, f"write {_show(data)}")
        expected = decode_bytes(rec)
        if expected != data:
            raise self._mismatch(rec, f"write {_show(data)}")
        self._raise_recorded_error(rec)

    def read_line(self) -> bytes:
        rec = self._next("read of a line")
        if rec.get("dir") != "read" or rec.get("op", "line") != "line":
            raise self._mismatch(rec, "read of a line")
        data = decode_bytes(rec)
        self._raise_recorded_error(rec, data)
        return data

    def read_exact(self, n: int) -> bytes:
        rec = self._next(f"read of {n} bytes")
        if rec.get("dir") != "read" or rec.get("op") != "exact" or int(rec.get("n", -1)) != n:
            raise self._mismatch(rec, f"read of {n} bytes")
        data = decode_bytes(rec)
        self._raise_recorded_error(rec, data)
        return data

    def clear(self) -> None:
        self._event("clear")

    # -- checks --------------------------------------------------------------
    @property
    def remaining(self) -> int:
        return len(self.records) - self.pos

    def assert_complete(self) -> None:
        """Raise TranscriptMismatch if records were not consumed."""
        rest = [r for r in self.records[self.pos:]
                if not (r.get("dir") == "event" and r.get("event") == "close")]
        if rest:
            raise TranscriptMismatch(self.pos + 1, self._describe(rest[0]),
                                     "end of the driver's session")


def record_to(path: os.PathLike | str, inner: Adapter, **meta) -> RecordingAdapter:
    """Convenience: ``RecordingAdapter(inner, path, **meta)`` (creates parent dirs)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return RecordingAdapter(inner, path, **meta)
