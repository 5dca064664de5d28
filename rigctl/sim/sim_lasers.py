"""Simulated laser instruments speaking real command sets, on the rig's physics.

* :class:`LkgProtocol` – a Keyence LK-G controller (:mod:`rigctl.drivers.keyence_lkg`):
  ``M0``/``M1``/``M2``, ``ER,<cmd>,<nn>``, values with the configured
  number of decimals, ``±FFFFFFF`` beyond the range, ``XXXXXXXX`` on alarm.
  OUT1 is the head on the fin; OUT2 has no head (``XXXXXXXX``).
* :class:`OfvProtocol` – a Polytec OFV-3001 controller
  (:mod:`rigctl.drivers.polytec_ofv`) with an OVD-01 velocity decoder:
  ``VELO?``, ``VELO<n>`` (ranges of a decoder not installed are ignored, as
  the manual says), ``OVR``; the velocity is the fin's at the arm length,
  overrange when it exceeds 10 V of analog output at the range's scale.

The rig's ``[sim] laser_protocol`` chooses ``"rigctl"`` (the original
:class:`~rigctl.sim.serial_protocol.LaserProtocol`), ``"keyence-lkg"`` or
``"polytec-ofv"``; fault keys ``out_of_range``, ``alarm`` and ``error_on``
work as for the original head.
"""

from __future__ import annotations

import math

from ..drivers.keyence_lkg import INVALID, OVER_NEGATIVE, OVER_POSITIVE, format_value
from ..drivers.polytec_ofv import RANGES
from .serial_protocol import LaserProtocol

LKG_COMMANDS = ("M0", "M1", "M2")
OFV_COMMANDS = ("VELO?", "VELO", "OVR", "ECHOON", "ECHOOFF")
#: full scale of the OFV-3001's analog velocity output [V]
OFV_FULL_SCALE_V = 10.0


class LkgProtocol(LaserProtocol):
    max_line = 32

    def __init__(self, rig, decimals: int = 4):
        super().__init__(rig)
        if not 0 <= int(decimals) <= 6:
            raise ValueError("LK-G decimals must be 0..6")
        self.decimals = int(decimals)

    def canonical(self, line) -> str | None:
        if isinstance(line, bytes):
            line = line.decode("latin-1")
        c = line.strip().split(",")[0].upper()
        return c if c in LKG_COMMANDS else None

    def out1(self) -> str:
        status, x = self.reading()
        if status == "ALARM":
            return INVALID
        if status == "OUT_OF_RANGE" or not math.isfinite(x):
            return OVER_NEGATIVE if (math.isfinite(x) and x < 0) else OVER_POSITIVE
        return format_value(x * 1e3, self.decimals)

    def _handle(self, line: bytes) -> bytes:
        parsed = self._parse(line, LKG_COMMANDS)
        if isinstance(parsed, bytes):
            return parsed
        cmd, args = parsed
        if args:
            return self._er(cmd, 21)
        if cmd == "M0":
            return self._reply(f"M0,{self.out1()},{INVALID}")
        if cmd == "M1":
            return self._reply(f"M1,{self.out1()}")
        return self._reply(f"M2,{INVALID}")


class OfvProtocol(LaserProtocol):
    terminator = b"\n"
    ignore = b"\r"
    max_line = 32
    #: decoders installed
    DECODERS = ("OVD-01",)

    def __init__(self, rig):
        super().__init__(rig)
        self.range_number = 2
        self.echo = False

    def canonical(self, line) -> str | None:
        if isinstance(line, bytes):
            line = line.decode("latin-1")
        c = line.strip().upper()
        if c.startswith("VELO") and c != "VELO?":
            return "VELO"
        return c if c in OFV_COMMANDS else None

    def _reply(self, text: str) -> bytes:
        return text.encode("ascii") + b"\n"

    def _overlong_reply(self) -> bytes:
        return b""

    def _internal_reply(self) -> bytes:
        return b""

    def velocity_m_s(self) -> float:
        state = getattr(self.rig.physics, "state", None)
        arm = float(getattr(self.rig.config, "arm_length_m", 0.1))
        if not isinstance(state, dict):
            return 0.0
        if "tip_velocity_m_s" in state:          # a structure with its own tip point (the fin)
            return float(state["tip_velocity_m_s"])
        return float(state.get("theta_dot", 0.0)) * arm

    def overrange(self) -> bool:
        f = self.faults.faults if self.faults is not None else None
        if f is not None and (f.out_of_range or f.alarm):
            return True
        with self.rig.lock:
            v = self.velocity_m_s()
        return abs(v * 1e3) / RANGES[self.range_number][1] > OFV_FULL_SCALE_V

    def _handle(self, line: bytes) -> bytes:
        if any(b > 0x7E or b < 0x20 for b in line):
            return b""
        text = line.decode("ascii").strip().upper()
        name = self.canonical(text)
        if name is None:
            return b""                         # the manual: invalid input is ignored
        if self.faults is not None and self.faults.injected_error(name):
            return b""                         # no error replies exist: the command is lost
        echo = (lambda s: self._reply(s)) if self.echo else (lambda s: b"")
        if name == "VELO?":
            n = str(self.range_number)
            return self._reply(f"VELO{n}" if self.echo else n)
        if name == "OVR":
            v = "1" if self.overrange() else "0"
            return self._reply(f"OVR{v}" if self.echo else v)
        if name in ("ECHOON", "ECHOOFF"):
            self.echo = name == "ECHOON"
            return echo(name)
        arg = text[4:]
        if arg == "":
            self.range_number = 2              # the initialization setting
            return echo("VELO")
        if arg.isdigit() and int(arg) in RANGES and RANGES[int(arg)][0] in self.DECODERS:
            self.range_number = int(arg)
            return echo(f"VELO{arg}")
        return b""                             # invalid settings are ignored
