"""Laser displacement head driver (serial, Keyence-style ASCII commands).

Laser head protocol, version 1
------------------------------

9600 baud 8N1 by default.  A command is one line terminated by CR
(``\\r``); fields are separated by commas; each command gets exactly one
reply line terminated by CR.

=================  =========================  ==================================
command            reply                      meaning
=================  =========================  ==================================
``ID``             ``ID,<mfr>,<model>,<sn>,<fw>``  identification
``M0``             ``M0,<value>``             one measurement
``ST``             ``ST,<n>,<text>``          0 ``OK``, 1 ``OUT_OF_RANGE``, 2 ``ALARM``
``PR``             ``PR,<us>``                sampling period, µs
``PW,<us>``        ``PW``                     set sampling period (20, 50, 100,
                                              200, 500 or 1000 µs)
=================  =========================  ==================================

``<value>`` is the displacement in millimetres as ``±DDD.DDDD``; beyond
the far end of the range it reads ``+FFFFFFF``, before the near end
``-FFFFFFF``, and ``XXXXXXX`` when there is no valid measurement (alarm:
too little light, laser off).

Errors: ``ER,<command>,<nn>`` with ``00`` unknown command, ``20`` command too
long, ``21`` wrong parameter count or format, ``22`` parameter out of range.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Self

from .adapters import SerialAdapter
from .base import Identity, LineInstrument
from .errors import InstrumentError, ProtocolError
from .properties import Setting

PERIODS_US = (20, 50, 100, 200, 500, 1000)
STATUS = {0: "OK", 1: "OUT_OF_RANGE", 2: "ALARM"}
_ER = re.compile(r"^ER,([^,]*),(\d\d)$")
_VALUE = re.compile(r"^[+-]\d{3}\.\d{4}$")


@dataclass(frozen=True)
class LaserReading:
    displacement_m: float       # NaN unless status == "OK"
    status: str                 # "OK" | "OUT_OF_RANGE" | "ALARM"
    raw: str

    @property
    def ok(self) -> bool:
        return self.status == "OK"


class KeyenceStyleHead(LineInstrument):
    """What the Keyence-style heads share: CR-terminated lines at 9600 8N1 by
    default, and ``ER,<command>,<nn>`` error replies (codes in ``ERRORS``)."""

    NAME = "laser head"
    write_termination = "\r"
    ERRORS: dict[int, str] = {}

    @classmethod
    def open(cls, port: str, *, timeout_s: float = 1.0, baudrate: int = 9600,
             **kw) -> Self:
        return cls(SerialAdapter(port, baudrate=baudrate, timeout_s=timeout_s,
                                 read_termination=b"\r", **kw))

    def _check_reply(self, message: str, reply: str) -> None:
        m = _ER.match(reply)
        if m:
            code = int(m.group(2))
            raise InstrumentError(self.name, code, self.ERRORS.get(code, "error"), message)


class LaserHead(KeyenceStyleHead):
    NAME = "laser head"
    ERRORS = {0: "unknown command", 20: "command too long",
              21: "wrong parameter count or format", 22: "parameter out of range"}

    sampling_period_us = Setting("PW", "Sampling period", kind=int, unit="us",
                                 choices=PERIODS_US, set_template="{command},{value}",
                                 query="PR")

    # -- protocol hooks ------------------------------------------------------

    def _expect_ack(self, message: str, reply: str) -> None:
        if reply != message.split(",")[0].upper():
            self._stale = True
            raise ProtocolError(self.resource, f"expected ack to {message!r}", reply.encode())

    def _value_of(self, message: str, reply: str) -> str:
        key = message.split(",")[0].upper()
        if not reply.startswith(key + ","):
            self._stale = True
            raise ProtocolError(self.resource, f"unexpected reply to {message!r}", reply.encode())
        return reply[len(key) + 1:]

    # -- API --------------------------------------------------------------
    def identify(self) -> Identity:
        return Identity.parse(self._value_of("ID", self.transact("ID")))

    def measure(self) -> LaserReading:
        """One measurement (``M0``)."""
        value = self._value_of("M0", self.transact("M0"))
        if value in ("+FFFFFFF", "-FFFFFFF"):
            return LaserReading(math.nan, "OUT_OF_RANGE", value)
        if value == "XXXXXXX":
            return LaserReading(math.nan, "ALARM", value)
        if not _VALUE.match(value):
            self._stale = True
            raise ProtocolError(self.resource, "bad measurement value", value.encode())
        return LaserReading(float(value) * 1e-3, "OK", value)

    def status(self) -> str:
        """``"OK"``, ``"OUT_OF_RANGE"`` or ``"ALARM"`` (``ST``)."""
        value = self._value_of("ST", self.transact("ST"))
        parts = value.split(",")
        try:
            code = int(parts[0])
            if len(parts) != 2 or STATUS[code] != parts[1]:
                raise ValueError(value)
        except (ValueError, KeyError):
            self._stale = True
            raise ProtocolError(self.resource, "bad ST reply", value.encode()) from None
        return STATUS[code]
