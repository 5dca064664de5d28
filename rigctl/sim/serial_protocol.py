"""Serial line protocols of the simulated amplifier and laser head.

Both are line based: the host sends one command line, the instrument sends
exactly one reply line (see :mod:`rigctl.drivers.amplifier` and
:mod:`rigctl.drivers.laser` for the protocol definitions, and
``docs/amplifier_protocol.md``).  The classes here are transport-free:
:class:`LineFramer` cuts a byte stream into lines, and
``handle_line(bytes) -> bytes`` turns one command line into one reply line.
``handle_line`` never raises – any input yields an ``ERR``/``ER`` reply – and
counts handler bugs in ``internal_errors``.
"""

from __future__ import annotations

import math
import re
import threading

from .faults import FaultPlan

OVERLONG = object()   # marker yielded by LineFramer for a line that was too long


class LineFramer:
    """Split a byte stream into lines at ``terminator``.

    A line longer than ``max_line`` is discarded up to its terminator and
    reported once as :data:`OVERLONG`.  ``ignore`` bytes (e.g. CR for an LF
    protocol) are dropped.
    """

    def __init__(self, terminator: bytes, max_line: int = 64, ignore: bytes = b""):
        self.terminator = terminator
        self.max_line = max_line
        self.ignore = ignore
        self._buf = bytearray()
        self._overlong = False

    def feed(self, data: bytes) -> list:
        out = []
        for b in data:
            c = bytes((b,))
            if c == self.terminator:
                if self._overlong:
                    out.append(OVERLONG)
                else:
                    out.append(bytes(self._buf))
                self._buf.clear()
                self._overlong = False
            elif c in self.ignore:
                continue
            elif not self._overlong:
                self._buf.append(b)
                if len(self._buf) > self.max_line:
                    self._overlong = True
                    self._buf.clear()
        return out


class LineProtocol:
    terminator = b"\n"
    ignore = b""
    max_line = 64

    def __init__(self):
        self.lock = threading.RLock()
        self.internal_errors = 0
        self.last_internal_error: BaseException | None = None
        self.faults: FaultPlan | None = None

    def framer(self) -> LineFramer:
        return LineFramer(self.terminator, self.max_line, self.ignore)

    def canonical(self, line: bytes | str) -> str | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def handle_line(self, line) -> bytes:
        with self.lock:
            try:
                if line is OVERLONG:
                    return self._overlong_reply()
                if isinstance(line, str):
                    line = line.encode("latin-1", "replace")
                return self._handle(bytes(line))
            except Exception as exc:
                self.internal_errors += 1
                self.last_internal_error = exc
                return self._internal_reply()

    def _handle(self, line: bytes) -> bytes:  # pragma: no cover - overridden
        raise NotImplementedError

    def _overlong_reply(self) -> bytes:  # pragma: no cover
        raise NotImplementedError

    def _internal_reply(self) -> bytes:  # pragma: no cover
        raise NotImplementedError


# ---------------------------------------------------------------------------
# amplifier
# ---------------------------------------------------------------------------

FAULT_NAMES = {None: "NONE", "over_current": "OVER_CURRENT",
               "over_temperature": "OVER_TEMPERATURE", "interlock_open": "INTERLOCK_OPEN"}
_AMP_COMMANDS = ("*IDN?", "OUT", "OUT?", "GAIN", "GAIN?", "CURR?", "VOLT?", "FAULT?",
                 "STAT?", "RESET")
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class AmplifierProtocol(LineProtocol):
    """The amplifier of :mod:`rigctl.drivers.amplifier` on top of ``RigPhysics``.

    ``rig`` provides ``lock`` (guards the physics), ``physics`` and
    ``time_s``.
    """

    terminator = b"\n"
    ignore = b"\r"
    max_line = 64
    IDN = "rigctl,SIM-PA100,SIM0003,1.0"
    MAX_GAIN = 20.0

    def __init__(self, rig):
        super().__init__()
        self.rig = rig
        self.gain = 0.0
        self.enabled = False
        self.latched: str | None = None     # injected fault, latched
        self._on_since: float | None = None

    # -- helpers -----------------------------------------------------------
    def canonical(self, line) -> str | None:
        if isinstance(line, bytes):
            line = line.decode("latin-1")
        parts = line.strip().split()
        if not parts:
            return None
        c = parts[0].upper()
        return c if c in _AMP_COMMANDS else None

    def _reply(self, text: str) -> bytes:
        return text.encode("ascii") + b"\n"

    def _err(self, code: int, text: str) -> bytes:
        return self._reply(f"ERR {code} {text}")

    def _overlong_reply(self) -> bytes:
        return self._err(5, "LINE TOO LONG")

    def _internal_reply(self) -> bytes:
        return self._err(2, "INTERNAL ERROR")

    def _interlock_open(self) -> bool:
        return bool(self.faults and self.faults.faults.interlock_open)

    def sync_interlock(self) -> None:
        """Tell the physics about an injected open interlock (if it models one)."""
        set_interlock = getattr(self.rig.physics, "set_interlock", None)
        if set_interlock is None:
            return
        closed = not self._interlock_open()
        with self.rig.lock:
            if self.rig.physics.amplifier_state().get("interlock_closed", True) != closed:
                set_interlock(closed)

    def _physics_state(self) -> dict:
        with self.rig.lock:
            return dict(self.rig.physics.amplifier_state())

    def fault(self) -> str | None:
        """The fault the amplifier reports now (injected latch, physics, interlock)."""
        self.check_timers()
        if self.latched:
            return self.latched
        st = self._physics_state()
        if st.get("fault"):
            return st["fault"]
        if self._interlock_open():
            return "interlock_open"
        return None

    def output_on(self) -> bool:
        if self.fault() is not None:
            return False
        return bool(self._physics_state().get("enabled", self.enabled))

    def _apply(self) -> None:
        with self.rig.lock:
            self.rig.physics.set_amplifier(bool(self.enabled), float(self.gain))
        note = getattr(self.rig, "note_drive_state", None)
        if note is not None:
            note()

    def trip(self, fault: str) -> None:
        """Latch a fault and switch the output off (fault injection)."""
        with self.lock:
            self.latched = fault
            self.enabled = False
            self._on_since = None
            self._apply()

    def check_timers(self) -> None:
        """Injected over-current / over-temperature after N s of output on."""
        if self.faults is None or self._on_since is None or self.latched:
            return
        f = self.faults.faults
        on_for = self.rig.time_s - self._on_since
        if f.over_current_after_s is not None and on_for >= f.over_current_after_s:
            self.trip("over_current")
        elif f.over_temperature_after_s is not None and on_for >= f.over_temperature_after_s:
            self.trip("over_temperature")

    # -- protocol ------------------------------------------------------------
    def _handle(self, line: bytes) -> bytes:
        if any(b > 0x7E or b < 0x20 and b != 0x09 for b in line):
            return self._err(2, "SYNTAX")
        parts = line.decode("ascii").strip().split()
        if not parts:
            return self._err(2, "SYNTAX")
        cmd, args = parts[0].upper(), parts[1:]
        if cmd not in _AMP_COMMANDS:
            return self._err(1, "UNKNOWN COMMAND")
        self.sync_interlock()
        if self.faults is not None:
            code = self.faults.injected_error(cmd)
            if code:
                return self._err(code, "INJECTED FAULT")
        query = cmd.endswith("?")
        if query or cmd == "RESET":
            if args:
                return self._err(2, "SYNTAX")
        elif len(args) != 1:
            return self._err(2, "SYNTAX")
        if cmd == "*IDN?":
            return self._reply(f"IDN {self.IDN}")
        if cmd == "OUT?":
            return self._reply("OUT ON" if self.output_on() else "OUT OFF")
        if cmd == "OUT":
            a = args[0].upper()
            if a not in ("ON", "OFF", "1", "0"):
                return self._err(2, "SYNTAX")
            on = a in ("ON", "1")
            if on:
                f = self.fault()
                if f is not None:
                    return self._err(4, f"FAULT LATCHED {FAULT_NAMES[f]}")
                self.enabled = True
                self._on_since = self.rig.time_s
            else:
                self.enabled = False
                self._on_since = None
            self._apply()
            return self._reply("OK")
        if cmd == "GAIN?":
            return self._reply(f"GAIN {self.gain:.2f}")
        if cmd == "GAIN":
            if not _NUMBER.match(args[0]):
                return self._err(2, "SYNTAX")
            g = float(args[0])
            if not (math.isfinite(g) and 0.0 <= g <= self.MAX_GAIN):
                return self._err(3, "OUT OF RANGE")
            self.gain = round(g, 2)
            self._apply()
            return self._reply("OK")
        if cmd == "CURR?":
            st = self._physics_state()
            i = float(st.get("current_a", 0.0)) if self.output_on() else 0.0
            return self._reply(f"CURR {i:+.3f}")
        if cmd == "VOLT?":
            st = self._physics_state()
            v = float(st.get("voltage_v", 0.0)) if self.output_on() else 0.0
            return self._reply(f"VOLT {v:+.2f}")
        if cmd == "FAULT?":
            return self._reply(f"FAULT {FAULT_NAMES.get(self.fault(), 'NONE')}")
        if cmd == "STAT?":
            f = self.fault()
            return self._reply(f"STAT {'ON' if self.output_on() else 'OFF'} "
                               f"{FAULT_NAMES.get(f, 'NONE')}")
        if cmd == "RESET":
            if self._interlock_open():
                return self._err(4, "FAULT PERSISTS INTERLOCK_OPEN")
            self.latched = None
            self.enabled = False
            self._on_since = None
            with self.rig.lock:
                self.rig.physics.reset_amplifier_fault()
                self.rig.physics.set_amplifier(False, float(self.gain))
            note = getattr(self.rig, "note_drive_state", None)
            if note is not None:
                note()
            st = self._physics_state()
            if st.get("fault"):
                return self._err(4, f"FAULT PERSISTS {FAULT_NAMES.get(st['fault'], 'NONE')}")
            return self._reply("OK")
        return self._err(1, "UNKNOWN COMMAND")  # pragma: no cover


# ---------------------------------------------------------------------------
# laser head
# ---------------------------------------------------------------------------

PERIODS_US = (20, 50, 100, 200, 500, 1000)
_LASER_COMMANDS = ("ID", "M0", "ST", "PR", "PW")


class LaserProtocol(LineProtocol):
    """The laser head of :mod:`rigctl.drivers.laser` on top of ``RigPhysics``."""

    terminator = b"\r"
    ignore = b"\n"
    max_line = 32
    IDN = "rigctl,SIM-LDS10,SIM0004,1.0"

    def __init__(self, rig):
        super().__init__()
        self.rig = rig
        self.period_us = 100

    def canonical(self, line) -> str | None:
        if isinstance(line, bytes):
            line = line.decode("latin-1")
        c = line.strip().split(",")[0].upper()
        return c if c in _LASER_COMMANDS else None

    def _reply(self, text: str) -> bytes:
        return text.encode("ascii") + b"\r"

    def _er(self, cmd: str, code: int) -> bytes:
        cmd = cmd if cmd.isascii() and cmd.isalnum() and len(cmd) <= 4 else "??"
        return self._reply(f"ER,{cmd},{code:02d}")

    def _overlong_reply(self) -> bytes:
        return self._er("??", 20)

    def _internal_reply(self) -> bytes:
        return self._er("??", 0)

    def reading(self) -> tuple[str, float]:
        """(status, displacement_m) now, with injected faults applied."""
        f = self.faults.faults if self.faults is not None else None
        if f is not None and f.alarm:
            return "ALARM", math.nan
        with self.rig.lock:
            r = dict(self.rig.physics.laser_reading())
        x = float(r.get("displacement_m", math.nan))
        status = str(r.get("status", "OK")).upper()
        if f is not None and f.out_of_range:
            return "OUT_OF_RANGE", x if math.isfinite(x) else math.inf
        if status == "OK" and not math.isfinite(x):
            status = "ALARM"
        if status not in ("OK", "OUT_OF_RANGE"):
            status = "ALARM"
        return status, x

    def _parse(self, line: bytes, commands) -> tuple[str, list[str]] | bytes:
        """``(command, arguments)`` of a ``CMD,arg,...`` line, or the ``ER``
        reply for a bad byte, an unknown command or an injected error."""
        if any(b > 0x7E or b < 0x20 for b in line):
            return self._er("??", 0)
        fields_ = line.decode("ascii").strip().split(",")
        cmd, args = fields_[0].strip().upper(), [a.strip() for a in fields_[1:]]
        if cmd not in commands:
            return self._er(cmd, 0)
        if self.faults is not None:
            code = self.faults.injected_error(cmd)
            if code:
                return self._er(cmd, code)
        return cmd, args

    def _handle(self, line: bytes) -> bytes:
        parsed = self._parse(line, _LASER_COMMANDS)
        if isinstance(parsed, bytes):
            return parsed
        cmd, args = parsed
        if cmd == "PW":
            if len(args) != 1 or not args[0].isdigit():
                return self._er(cmd, 21)
            v = int(args[0])
            if v not in PERIODS_US:
                return self._er(cmd, 22)
            self.period_us = v
            return self._reply("PW")
        if args:
            return self._er(cmd, 21)
        if cmd == "ID":
            return self._reply(f"ID,{self.IDN}")
        if cmd == "PR":
            return self._reply(f"PR,{self.period_us}")
        status, x = self.reading()
        if cmd == "ST":
            code = {"OK": 0, "OUT_OF_RANGE": 1, "ALARM": 2}[status]
            return self._reply(f"ST,{code},{status}")
        # M0
        if status == "ALARM":
            return self._reply("M0,XXXXXXX")
        mm = x * 1e3
        if status == "OUT_OF_RANGE" or not math.isfinite(mm) or abs(mm) >= 999.99995:
            return self._reply("M0,-FFFFFFF" if (math.isfinite(mm) and mm < 0) else "M0,+FFFFFFF")
        return self._reply(f"M0,{mm:+09.4f}")
