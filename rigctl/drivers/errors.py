"""Exceptions raised by the instrument drivers.

Every failure that acquisition code may want to act on derives from
:class:`RigError`:

``ConnectionLost``
    The transport is gone (socket reset or closed by the peer, serial device
    unplugged, resource cannot be opened).  Call ``driver.reconnect()``.
``InstrumentTimeout``
    The instrument did not answer within the driver's timeout.  The driver
    resynchronises (drains its input) before the next command.
``InstrumentError``
    The instrument refused a command: carries the instrument's own error
    code and message (SCPI error queue, or the serial protocol's ``ERR`` reply).
``ProtocolError``
    A reply arrived but cannot be understood (garbled bytes, bad block
    header, checksum mismatch).
``SettingOutOfRange``
    A setting was refused by the driver *before* anything was sent.  It is
    also a :class:`ValueError`.
``TranscriptMismatch``
    A :class:`~rigctl.drivers.transcript.ReplayAdapter` saw the driver deviate
    from the recorded transcript.
"""

from __future__ import annotations


class RigError(Exception):
    """Base class of every error raised by the rig drivers."""


class ConnectionLost(RigError):
    """The connection to an instrument is gone; ``reconnect()`` may restore it."""

    def __init__(self, resource: str, detail: str = ""):
        self.resource = resource
        self.detail = detail
        msg = f"connection to {resource} lost"
        if detail:
            msg += f": {detail}"
        super().__init__(msg)


class InstrumentTimeout(RigError, TimeoutError):
    """No (complete) reply within the timeout."""

    def __init__(self, resource: str, timeout_s: float, command: str | None = None,
                 partial: bytes = b""):
        self.resource = resource
        self.timeout_s = timeout_s
        self.command = command
        self.partial = partial
        msg = f"{resource}: no reply within {timeout_s:g} s"
        if command:
            msg += f" to {command!r}"
        if partial:
            msg += f" (got {len(partial)} bytes of an incomplete reply)"
        super().__init__(msg)


class InstrumentError(RigError):
    """The instrument reported an error (its own code and message)."""

    def __init__(self, instrument: str, code: int, message: str,
                 command: str | None = None, others: list[tuple[int, str]] | None = None):
        self.instrument = instrument
        self.code = int(code)
        self.message = message
        self.command = command
        #: further errors that were in the queue after the first one
        self.others = list(others or [])
        msg = f"{instrument}: error {self.code}, {message!r}"
        if command:
            msg += f" after {command!r}"
        if self.others:
            msg += " (+ " + "; ".join(f"{c}, {m!r}" for c, m in self.others) + ")"
        super().__init__(msg)


class ProtocolError(RigError):
    """A reply that cannot be parsed (garbled, truncated, bad checksum)."""

    def __init__(self, resource: str, detail: str, data: bytes = b""):
        self.resource = resource
        self.detail = detail
        self.data = data
        msg = f"{resource}: {detail}"
        if data:
            msg += f" (reply {data[:60]!r}{'...' if len(data) > 60 else ''})"
        super().__init__(msg)


class SettingOutOfRange(RigError, ValueError):
    """A setting value refused by the driver before anything was sent."""

    def __init__(self, setting: str, value, allowed: str, unit: str = ""):
        self.setting = setting
        self.value = value
        self.allowed = allowed
        self.unit = unit
        u = f" {unit}" if unit else ""
        super().__init__(f"{setting} = {value!r}{u} refused: allowed {allowed}")


class TranscriptMismatch(RigError, AssertionError):
    """The driver did something other than what the transcript recorded."""

    def __init__(self, index: int, expected: str, got: str):
        self.index = index
        self.expected = expected
        self.got = got
        super().__init__(f"transcript record {index}: expected {expected}, got {got}")
