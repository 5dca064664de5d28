"""Keyence LK-G series laser displacement sensor (controller LK-G3001 / LK-G5001) over RS-232C.

From the *LK-G Series User's Manual* (LK-G-M-NO5-E), chapter 5 "RS-232C":

* "Outline of the command format" (p. 5-5): a command is one line ended by
  CR; the reply repeats the main command as its header; upper or lower
  case; confirm each reply before sending the next command.  An error reply
  is ``ER,<main command>,<nn>`` with ``00`` command error, ``01`` status
  error, ``20`` command length error, ``21`` parameter count error,
  ``22`` invalid parameter error, ``88`` timeout error, ``99`` other errors.
* "Measurement value format" (p. 5-6): a sign (``+``/``-``) and seven
  characters, right aligned with leading zeros – digits and, where the
  head's display settings put one, a decimal point (``+01.2345``,
  ``-00.0120``, ``+1234.56``, ``-00001.2``).  The number of decimals is the
  controller's setting: the driver reads whatever comes.  Beyond the
  range: ``+FFFFFFF`` / ``-FFFFFFF``; no valid measurement (the display
  shows ``-------``: alarm, too little light): ``XXXXXXXX``.
* Measured value output: ``M0`` → ``M0,<OUT1>,<OUT2>`` (every output);
  ``M1`` → ``M1,<OUT1>``; ``M2`` → ``M2,<OUT2>``.  Values are in the
  controller's display unit, millimetres for the LK-G heads.

9600 baud 8N1 is the controller's default (its RS-232C settings also
allow 19200 … 115200).  The LK-G has no identification command over
RS-232C: :meth:`KeyenceLkg.identify` checks that the controller answers
``M0`` and names the series.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .base import Identity
from .errors import ProtocolError
from .laser import KeyenceStyleHead, LaserReading

ERRORS = {0: "command error", 1: "status error", 20: "command length error",
          21: "parameter count error", 22: "invalid parameter error", 88: "timeout error",
          99: "other error"}
_VALUE = re.compile(r"^[+-](?=[0-9.]{7}$)\d*\.?\d*$")
OVER_POSITIVE = "+FFFFFFF"
OVER_NEGATIVE = "-FFFFFFF"
INVALID = "XXXXXXXX"


def parse_value(text: str) -> tuple[float, str]:
    """One measurement value → (millimetres or NaN, status)."""
    if text in (OVER_POSITIVE, OVER_NEGATIVE):
        return math.nan, "OUT_OF_RANGE"
    if text == INVALID:
        return math.nan, "ALARM"
    if not _VALUE.match(text) or text.count(".") > 1 or not any(c.isdigit() for c in text):
        raise ValueError(text)
    return float(text), "OK"


def format_value(mm: float, decimals: int) -> str:
    """The controller's text for ``mm`` at ``decimals`` (``±FFFFFFF`` if it does not fit)."""
    if not math.isfinite(mm):
        return INVALID
    digits = 7 - (1 if decimals > 0 else 0)
    body = f"{abs(mm):0{7}.{decimals}f}" if decimals > 0 else f"{abs(mm):07.0f}"
    if len(body) > 7 or sum(c.isdigit() for c in body) > digits:
        return OVER_POSITIVE if mm > 0 else OVER_NEGATIVE
    sign = "-" if mm < 0 and float(body) != 0 else "+"
    return sign + body


@dataclass(frozen=True)
class LkgOutputs:
    out1: LaserReading
    out2: LaserReading


class KeyenceLkg(KeyenceStyleHead):
    """LK-G controller: the laser-head interface (``measure``, ``status``,
    ``identify``) of :class:`~rigctl.drivers.laser.LaserHead`, with the
    LK-G's own commands."""

    NAME = "laser head (Keyence LK-G)"
    #: the OUT that carries the rig's displacement
    OUT = 1

    ERRORS = ERRORS

    def _fields(self, command: str, count: int) -> list[str]:
        reply = self.transact(command)
        parts = reply.split(",")
        if parts[0].upper() != command.upper() or len(parts) != count + 1:
            self._stale = True
            raise ProtocolError(self.resource, f"unexpected reply to {command!r}", reply.encode())
        return parts[1:]

    def _reading(self, text: str) -> LaserReading:
        try:
            mm, status = parse_value(text)
        except ValueError:
            self._stale = True
            raise ProtocolError(self.resource, "bad measurement value", text.encode()) from None
        return LaserReading(mm * 1e-3 if status == "OK" else math.nan, status, text)

    # -- API --------------------------------------------------------------
    def measure_all(self) -> LkgOutputs:
        """``M0``: OUT1 and OUT2."""
        a, b = self._fields("M0", 2)
        return LkgOutputs(self._reading(a), self._reading(b))

    def measure(self, out: int | None = None) -> LaserReading:
        """``M1`` or ``M2``: one output (default :attr:`OUT`)."""
        out = self.OUT if out is None else int(out)
        if out not in (1, 2):
            raise ValueError(f"LK-G output {out}: expected 1 or 2")
        (value,) = self._fields(f"M{out}", 1)
        return self._reading(value)

    def status(self) -> str:
        """``"OK"``, ``"OUT_OF_RANGE"`` or ``"ALARM"`` of the displacement output."""
        return self.measure().status

    def identify(self) -> Identity:
        self.measure_all()
        return Identity("KEYENCE", "LK-G", "", "")


__all__ = ["KeyenceLkg", "LkgOutputs", "parse_value", "format_value"]
