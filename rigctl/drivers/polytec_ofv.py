"""Polytec OFV-3001 laser Doppler vibrometer controller over RS-232 (the paper's vibrometer).

The velocity itself reaches the rig as the controller's analog output, on a
digitizer input; over RS-232 the controller sets and reports its velocity
measurement range and says when the full scale was exceeded.  From the
*OFV-3001 User Manual*, Appendix E "Interface Operation RS-232 and
IEEE-488 / GPIB", E.2.4 "Measurement Range Setting and Query":

* every transmission, both ways, ends with LF;
* ``VELO?`` → the range number set, ``1`` … ``9``;
* ``VELO<n>`` selects range ``n`` – no answer; **invalid settings are
  ignored** (e.g. a range of a decoder that is not installed), so the
  driver reads ``VELO?`` back and raises when the controller kept another;
* ``OVR`` → ``0`` (no overrange) or ``1`` (the full scale range has been
  exceeded).

Range numbers, mm/s per volt of the analog output (velocity decoders
OVD-01: 1–5, OVD-02: 6–9)::

    1: 5    2: 25   3: 125   4: 1000   5: 1      (OVD-01)
    6: 5    7: 25   8: 125   9: 1000             (OVD-02)

(``ECHOON`` makes the controller answer every command with the command;
this driver does not use it.)
"""

from __future__ import annotations

from .adapters import SerialAdapter
from .base import Identity, LineInstrument
from .errors import InstrumentError, ProtocolError, SettingOutOfRange

#: range number → (decoder, mm/s per V)
RANGES = {1: ("OVD-01", 5.0), 2: ("OVD-01", 25.0), 3: ("OVD-01", 125.0), 4: ("OVD-01", 1000.0),
          5: ("OVD-01", 1.0), 6: ("OVD-02", 5.0), 7: ("OVD-02", 25.0), 8: ("OVD-02", 125.0),
          9: ("OVD-02", 1000.0)}


class PolytecOfv(LineInstrument):
    """OFV-3001 controller: ``status()`` (``"OK"`` / ``"OUT_OF_RANGE"`` from
    ``OVR``), ``identify()`` and the velocity range (module docstring)."""

    NAME = "vibrometer (Polytec OFV-3001)"
    write_termination = "\n"

    @classmethod
    def open(cls, port: str, *, timeout_s: float = 1.0, baudrate: int = 9600,
             **kw) -> "PolytecOfv":
        return cls(SerialAdapter(port, baudrate=baudrate, timeout_s=timeout_s,
                                 read_termination=b"\n", **kw))

    def _answer(self, command: str, allowed: set[str]) -> str:
        reply = self.transact(command).strip()
        if reply not in allowed:
            self._stale = True
            raise ProtocolError(self.resource, f"unexpected reply to {command!r}", reply.encode())
        return reply

    @property
    def range_number(self) -> int:
        """``VELO?``"""
        return int(self._answer("VELO?", {str(n) for n in RANGES}))

    @range_number.setter
    def range_number(self, value: int) -> None:
        if value not in RANGES:
            raise SettingOutOfRange("range_number", value, "1..9")
        with self._lock:
            self.write(f"VELO{int(value)}")
            now = self.range_number
        if now != value:
            raise InstrumentError(self.name, 0, f"range {value} ignored by the controller (it kept "
                                  f"range {now}: is decoder {RANGES[value][0]} installed?)",
                                  f"VELO{value}")

    @property
    def scale_mm_s_per_v(self) -> float:
        """Velocity per volt of the analog output for the range set."""
        return RANGES[self.range_number][1]

    def select_scale(self, mm_s_per_v: float, decoder: str | None = None) -> int:
        """Set the range of that scale (on ``decoder``, or the first that has it)."""
        for n, (dec, scale) in RANGES.items():
            if scale == float(mm_s_per_v) and (decoder is None or dec == decoder):
                self.range_number = n
                return n
        raise SettingOutOfRange("scale_mm_s_per_v", mm_s_per_v,
                                ", ".join(sorted({f"{s:g}" for _, s in RANGES.values()})), "mm/s/V")

    def overrange(self) -> bool:
        """``OVR``: the full scale range has been exceeded."""
        return self._answer("OVR", {"0", "1"}) == "1"

    def status(self) -> str:
        return "OUT_OF_RANGE" if self.overrange() else "OK"

    def identify(self) -> Identity:
        decoder = RANGES[self.range_number][0]
        return Identity("Polytec", f"OFV-3001 with {decoder}", "", "")


__all__ = ["PolytecOfv", "RANGES"]
