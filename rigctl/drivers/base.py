"""Driver base classes: transactions, error checking, reconnect.

:class:`Instrument` owns one :class:`~rigctl.drivers.adapters.Adapter` and
serialises transactions on it with a lock.  After a timeout it drains its
input before the next command, so a late reply cannot be taken for the
answer to a later query.

:class:`ScpiInstrument` adds IEEE 488.2 / SCPI conventions: ``*IDN?``,
``*RST``, ``*CLS``, ``*OPC?``, the ``SYST:ERR?`` queue (read after every
setting that can fail; a non-zero entry raises
:class:`~rigctl.drivers.errors.InstrumentError` with the instrument's code and
message) and IEEE 488.2 definite-length binary blocks.

:class:`LineInstrument` is the base of line-based serial protocols where each
command gets exactly one reply line and errors come back in that line.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass

from .adapters import Adapter
from .errors import ConnectionLost, InstrumentError, InstrumentTimeout, ProtocolError, RigError
from .properties import Setting, settings_of

_ERR_RE = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$', re.S)


@dataclass(frozen=True)
class Identity:
    manufacturer: str
    model: str
    serial: str
    firmware: str

    @classmethod
    def parse(cls, text: str) -> "Identity":
        parts = [p.strip() for p in text.split(",")]
        parts += [""] * (4 - len(parts))
        return cls(parts[0], parts[1], parts[2], ",".join(parts[3:]).strip(","))


class Instrument:
    """Common driver behaviour (see module docstring)."""

    #: human name used in error messages
    NAME = "instrument"
    write_termination = "\n"
    encoding = "ascii"

    def __init__(self, adapter: Adapter, *, name: str | None = None, connect: bool = True):
        self.adapter = adapter
        self.name = name or self.NAME
        self._lock = threading.RLock()
        self._stale = False
        if connect:
            if not adapter.is_open:
                adapter.open()
            self._on_connect()

    # -- construction helpers ------------------------------------------
    @classmethod
    def settings(cls) -> dict[str, Setting]:
        """The declarative settings of this driver, by attribute name."""
        return settings_of(cls)

    @property
    def resource(self) -> str:
        return self.adapter.resource

    @property
    def stale(self) -> bool:
        """The last transaction timed out or was garbled (the next one
        resynchronises first): a shutdown does not wait on this connection."""
        return self._stale

    @property
    def timeout_s(self) -> float:
        return self.adapter.timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        self.adapter.timeout_s = value

    # -- life cycle -------------------------------------------------------
    def _on_connect(self) -> None:
        """Bring a fresh connection into a known state (hook)."""

    def reconnect(self, resource: str | None = None) -> None:
        """Close and reopen the transport (optionally at a new resource)."""
        with self._lock:
            self.adapter.close()
            if resource is not None:
                self.adapter.resource = str(resource)
            self.adapter.open()
            self._stale = False
            self._on_connect()

    def close(self) -> None:
        with self._lock:
            self.adapter.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"{type(self).__name__}({self.adapter!r})"

    # -- raw I/O ------------------------------------------------------------
    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except InstrumentTimeout:
            self._stale = True
            raise
        except ProtocolError:
            self._stale = True
            raise

    def _resync(self) -> None:
        if self._stale:
            self._stale = False
            self.adapter.clear()

    def write(self, message: str) -> None:
        """Send one message (the write terminator is appended)."""
        with self._lock:
            self._resync()
            data = (message + self.write_termination).encode(self.encoding)
            self._guard(self.adapter.write, data)

    def read(self) -> str:
        """Read one reply line, without its terminator."""
        with self._lock:
            raw = self._guard(self.adapter.read_line)
            return self._decode(raw)

    def _decode(self, raw: bytes) -> str:
        term = self.adapter.read_termination
        body = raw[: -len(term)] if term and raw.endswith(term) else raw
        try:
            text = body.decode("ascii")
        except UnicodeDecodeError:
            self._stale = True
            raise ProtocolError(self.resource, "garbled reply (non-ASCII bytes)", raw) from None
        if any(ord(c) < 32 and c not in "\t\r" for c in text):
            self._stale = True
            raise ProtocolError(self.resource, "garbled reply (control characters)", raw)
        return text.rstrip("\r")

    def query(self, message: str) -> str:
        """Send a message and read one reply line."""
        with self._lock:
            self.write(message)
            try:
                return self.read()
            except InstrumentTimeout as exc:
                raise InstrumentTimeout(self.resource, self.timeout_s, message,
                                        exc.partial) from None

    # -- settings hooks (see properties.py) -------------------------------
    def _write_setting(self, setting: Setting, message: str) -> None:
        raise NotImplementedError

    def _query_setting(self, setting: Setting, message: str) -> str:
        raise NotImplementedError


class Channel:
    """A per-channel view: ``{ch}`` in setting commands becomes the number."""

    def __init__(self, parent: Instrument, number: int):
        self.parent = parent
        self.number = int(number)

    @property
    def resource(self) -> str:
        return self.parent.resource

    @classmethod
    def settings(cls) -> dict[str, Setting]:
        return settings_of(cls)

    def _format_command(self, template: str) -> str:
        return template.replace("{ch}", str(self.number))

    def _write_setting(self, setting: Setting, message: str) -> None:
        self.parent._write_setting(setting, message)

    def _query_setting(self, setting: Setting, message: str) -> str:
        return self.parent._query_setting(setting, message)

    def __repr__(self):
        return f"{type(self).__name__}({self.number})"


class ScpiInstrument(Instrument):
    """IEEE 488.2 / SCPI instrument (see module docstring)."""

    #: most error-queue entries read after one command before giving up
    MAX_ERRORS = 32
    #: timeout of the SYST:ERR? asked after a query timed out
    ERROR_PROBE_TIMEOUT_S = 0.1

    def _on_connect(self) -> None:
        self.write("*CLS")

    # -- error queue ------------------------------------------------------
    def _parse_error(self, text: str) -> tuple[int, str]:
        m = _ERR_RE.match(text)
        if not m:
            self._stale = True
            raise ProtocolError(self.resource, "bad SYST:ERR? reply", text.encode("latin-1", "replace"))
        return int(m.group(1)), m.group(2)

    def next_error(self) -> tuple[int, str]:
        """Pop one entry of the error queue; ``(0, "No error")`` when empty."""
        return self._parse_error(self.query("SYST:ERR?"))

    def errors(self) -> list[tuple[int, str]]:
        """Drain the error queue and return its entries (oldest first)."""
        out = []
        with self._lock:
            for _ in range(self.MAX_ERRORS):
                code, msg = self.next_error()
                if code == 0:
                    break
                out.append((code, msg))
        return out

    def _raise_errors(self, first: tuple[int, str], command: str | None) -> None:
        rest = self.errors()
        raise InstrumentError(self.name, first[0], first[1], command, rest)

    def check_errors(self, command: str | None = None) -> None:
        """Raise :class:`InstrumentError` if the error queue is not empty."""
        with self._lock:
            first = self.next_error()
            if first[0] != 0:
                self._raise_errors(first, command)

    def write_checked(self, message: str) -> None:
        """Send a command and read the error queue in the same message."""
        with self._lock:
            reply = self.query(f"{message};:SYST:ERR?")
            first = self._parse_error(reply)
            if first[0] != 0:
                self._raise_errors(first, message)

    def query_checked(self, message: str) -> str:
        """A query whose failure is reported by the error queue."""
        with self._lock:
            try:
                reply = self.query(message)
            except InstrumentTimeout as exc:
                # the instrument may have refused the query: ask it why, briefly
                old = self.adapter.timeout_s
                try:
                    self.adapter.timeout_s = min(old, self.ERROR_PROBE_TIMEOUT_S)
                    first = self.next_error()
                except RigError:
                    raise exc from None
                finally:
                    self.adapter.timeout_s = old
                if first[0] != 0:
                    self._raise_errors(first, message)
                raise
            return reply

    # -- settings hooks --------------------------------------------------
    def _write_setting(self, setting: Setting, message: str) -> None:
        self.write_checked(message)

    def _query_setting(self, setting: Setting, message: str) -> str:
        return self.query_checked(message)

    # -- common commands ------------------------------------------------
    def identify(self) -> Identity:
        """``*IDN?``"""
        return Identity.parse(self.query("*IDN?"))

    def reset(self) -> None:
        """``*RST`` and wait for completion (``*OPC?``)."""
        with self._lock:
            self.write("*RST")
            self.wait_complete()
            self.check_errors("*RST")

    def clear_status(self) -> None:
        """``*CLS``: empty the error queue and the status registers."""
        self.write("*CLS")

    def wait_complete(self) -> None:
        """``*OPC?``: block until pending operations are complete."""
        reply = self.query("*OPC?")
        if reply.strip() not in ("1", "+1"):
            self._stale = True
            raise ProtocolError(self.resource, "bad *OPC? reply", reply.encode("latin-1", "replace"))

    # -- binary blocks ------------------------------------------------------
    def read_block(self, indefinite_bytes: int | None = None) -> bytes:
        """Read one IEEE 488.2 definite-length block ``#<n><len><bytes>`` + terminator;
        with ``indefinite_bytes``, an indefinite ``#0`` block of that many bytes
        is taken too (IEEE 488.2 7.7.6.2: ``#0`` data ends at the terminator)."""
        with self._lock:
            head = self._guard(self.adapter.read_exact, 2)
            if head == b"#0" and indefinite_bytes is not None:
                payload = self._guard(self.adapter.read_exact, indefinite_bytes)
                term = self._guard(self.adapter.read_line)
                if term.strip(b"\r\n") != b"":
                    self._stale = True
                    raise ProtocolError(self.resource, "indefinite block longer than asked for",
                                        term[:16])
                return payload
            if head[:1] != b"#" or not head[1:2].isdigit() or head[1:2] == b"0":
                self._stale = True
                raise ProtocolError(self.resource, "expected a definite-length block", head)
            ndig = int(head[1:2])
            digits = self._guard(self.adapter.read_exact, ndig)
            if not digits.isdigit():
                self._stale = True
                raise ProtocolError(self.resource, "bad block length", head + digits)
            payload = self._guard(self.adapter.read_exact, int(digits))
            term = self._guard(self.adapter.read_line)
            if term.strip(b"\r\n") != b"":
                self._stale = True
                raise ProtocolError(self.resource, "junk after binary block", term[:16])
            return payload

    def query_block(self, message: str) -> bytes:
        with self._lock:
            self.write(message)
            try:
                return self.read_block()
            except InstrumentTimeout as exc:
                raise InstrumentTimeout(self.resource, self.timeout_s, message,
                                        exc.partial) from None


class LineInstrument(Instrument):
    """One command line → exactly one reply line (serial ASCII protocols)."""

    def transact(self, message: str) -> str:
        """Send ``message`` and return the checked reply line."""
        with self._lock:
            reply = self.query(message)
            self._check_reply(message, reply)
            return reply

    def _check_reply(self, message: str, reply: str) -> None:
        """Raise :class:`InstrumentError` for an error reply (hook)."""

    def _write_setting(self, setting: Setting, message: str) -> None:
        self._expect_ack(message, self.transact(message))

    def _expect_ack(self, message: str, reply: str) -> None:
        raise NotImplementedError

    def _query_setting(self, setting: Setting, message: str) -> str:
        return self._value_of(message, self.transact(message))

    def _value_of(self, message: str, reply: str) -> str:
        raise NotImplementedError


__all__ = ["Identity", "Instrument", "ScpiInstrument", "LineInstrument", "Channel",
           "ConnectionLost", "InstrumentError", "InstrumentTimeout", "ProtocolError"]
