"""Fault injection for the simulated instruments, set by configuration.

Faults are given per instrument in the ``[faults.<instrument>]`` tables of the
simulator's config file (``rigctl sim --config FILE``) or at run time with
``SimulatedRig.inject(instrument, **keys)``.  ``<instrument>`` is one of
``generator``, ``digitizer``, ``amplifier``, ``laser``.

Keys every instrument accepts (a "message" is one line received: one SCPI
program message, which may hold several ``;``-separated commands, or one
serial command; commands are named as the instrument's canonical short form,
e.g. ``"FREQ?"``, ``"SYST:ERR?"``, ``"FETC?"`` for SCPI – any spelling the
instrument accepts is normalised – or the first word of a serial command,
``"OUT"``, ``"GAIN?"``, ``"M0"``):

=====================  ====================================================
``no_reply_on``        list of commands: a message containing one is
                       swallowed – not executed, no reply (client timeout)
``no_reply_after``     int N: every message after the first N is swallowed
                       (the instrument hangs) …
``no_reply_count``     … for this many messages (0 = for ever)
``no_reply_scope``     ``"instrument"`` (default: the whole instrument
                       hangs, every connection) or ``"connection"``
                       (only connections open when the fault was set hang;
                       a new connection is answered: a LAN stack stuck on
                       one socket; a serial line is one connection)
``drop_on``            list of commands: the connection is dropped when one
                       arrives (every time)
``drop_after``         int N: the connection is dropped when message N+1
                       arrives (once)
``drop_mode``          ``"reset"`` (TCP RST, default) or ``"close"`` (FIN);
                       serial instruments always hang up the pseudo-terminal
                       and reappear on a new ``/dev/pts/N``
``garble_on``          list of commands whose replies are garbled (every
                       byte but the terminator gets its top bit set; a
                       binary block keeps its framing but its data bytes
                       are corrupted, so the CRC fails)
``garble_after``       int N: the reply to message N+1 is garbled (once)
``error_on``           table command → error code: the command is refused
                       with that code (SCPI: pushed to the error queue;
                       serial: the protocol's error reply)
=====================  ====================================================

Instrument-specific keys:

==============  ===========================  =================================
instrument      key                          effect
==============  ===========================  =================================
generator       ``output_on_at_reset``       bool: the generator's power-on
                                             and ``*RST`` state is output ON
amplifier       ``over_current_after_s``     over-current trip after this many
                                             simulated seconds with output on
amplifier       ``over_temperature_after_s`` same, over-temperature
amplifier       ``interlock_open``           bool: interlock open (OUT ON and
                                             RESET refused with ERR 4)
digitizer       ``overload``                 list of channel numbers or
                                             signal names flagged overloaded
digitizer       ``overload_after_s``         from this simulated time on
                                             (default 0)
laser           ``out_of_range``             bool: readings ``+FFFFFFF``
laser           ``alarm``                    bool: readings ``XXXXXXX``
==============  ===========================  =================================

Unknown keys or wrong types raise :class:`FaultConfigError` naming them.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, fields
from typing import Any, Callable

INSTRUMENTS = ("generator", "digitizer", "amplifier", "laser")


class FaultConfigError(ValueError):
    """A fault configuration key or value that cannot be used."""


@dataclass
class InstrumentFaults:
    no_reply_on: list = field(default_factory=list)
    no_reply_after: int | None = None
    no_reply_count: int = 0
    no_reply_scope: str = "instrument"
    drop_on: list = field(default_factory=list)
    drop_after: int | None = None
    drop_mode: str = "reset"
    garble_on: list = field(default_factory=list)
    garble_after: int | None = None
    error_on: dict = field(default_factory=dict)
    # generator
    output_on_at_reset: bool = False
    # amplifier
    over_current_after_s: float | None = None
    over_temperature_after_s: float | None = None
    interlock_open: bool = False
    # digitizer
    overload: list = field(default_factory=list)
    overload_after_s: float = 0.0
    # laser
    out_of_range: bool = False
    alarm: bool = False


GENERIC_KEYS = ("no_reply_on", "no_reply_after", "no_reply_count", "no_reply_scope", "drop_on", "drop_after",
                "drop_mode", "garble_on", "garble_after", "error_on")
SPECIFIC_KEYS = {
    "generator": ("output_on_at_reset",),
    "digitizer": ("overload", "overload_after_s"),
    "amplifier": ("over_current_after_s", "over_temperature_after_s", "interlock_open"),
    "laser": ("out_of_range", "alarm"),
}
_TYPES = {f.name: f.type for f in fields(InstrumentFaults)}


def _check_type(where: str, key: str, value):
    kind = _TYPES[key]
    if key in ("no_reply_on", "drop_on", "garble_on"):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise FaultConfigError(f"{where}.{key} must be a list of command names, got {value!r}")
        return list(value)
    if key == "overload":
        if not isinstance(value, list) or not all(
                isinstance(v, (str, int)) and not isinstance(v, bool) for v in value):
            raise FaultConfigError(f"{where}.{key} must be a list of channel numbers or names")
        return list(value)
    if key == "error_on":
        if not isinstance(value, dict) or not all(
                isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool)
                for k, v in value.items()):
            raise FaultConfigError(f"{where}.{key} must be a table of command = error code")
        return dict(value)
    if key == "no_reply_scope":
        if value not in ("instrument", "connection"):
            raise FaultConfigError(f"{where}.{key} must be \"instrument\" or \"connection\", "
                                   f"got {value!r}")
        return value
    if key == "drop_mode":
        if value not in ("reset", "close"):
            raise FaultConfigError(f"{where}.{key} must be \"reset\" or \"close\", got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise FaultConfigError(f"{where}.{key} must be true or false, got {value!r}")
        return value
    if "int" in kind:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise FaultConfigError(f"{where}.{key} must be a non-negative integer, got {value!r}")
        return value
    if "float" in kind:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise FaultConfigError(f"{where}.{key} must be a non-negative number, got {value!r}")
        return float(value)
    return value  # pragma: no cover


def parse_faults(table: dict | None, where: str = "faults") -> dict[str, InstrumentFaults]:
    """Validate a ``[faults]`` table into one :class:`InstrumentFaults` per instrument."""
    out = {name: InstrumentFaults() for name in INSTRUMENTS}
    if not table:
        return out
    if not isinstance(table, dict):
        raise FaultConfigError(f"[{where}] must be a table")
    for inst, keys in table.items():
        if inst not in INSTRUMENTS:
            raise FaultConfigError(f"unknown key '{where}.{inst}'; expected one of "
                                   + ", ".join(INSTRUMENTS))
        out[inst] = faults_for(inst, keys, f"{where}.{inst}")
    return out


def faults_for(instrument: str, keys: dict, where: str | None = None,
               base: InstrumentFaults | None = None) -> InstrumentFaults:
    where = where or f"faults.{instrument}"
    if not isinstance(keys, dict):
        raise FaultConfigError(f"[{where}] must be a table")
    allowed = GENERIC_KEYS + SPECIFIC_KEYS[instrument]
    f = base or InstrumentFaults()
    for key, value in keys.items():
        if key not in allowed:
            raise FaultConfigError(f"unknown key '{where}.{key}'; expected one of "
                                   + ", ".join(allowed))
        setattr(f, key, _check_type(where, key, value))
    return f


@dataclass
class Action:
    no_reply: bool = False
    drop: bool = False
    garble: bool = False


class FaultPlan:
    """Run-time state of one instrument's faults (thread-safe).

    ``normalize`` maps a configured command name to the instrument's
    canonical form (None if the instrument has no such command).
    """

    def __init__(self, instrument: str, faults: InstrumentFaults | None = None,
                 normalize: Callable[[str], str | None] | None = None):
        self.instrument = instrument
        self._normalize = normalize or (lambda s: s.strip().upper())
        self._lock = threading.Lock()
        self.messages = 0
        self.swallowed = 0
        self.drops = 0
        self.connections = 0
        self.configure(faults or InstrumentFaults())

    def _names(self, items) -> set[str]:
        out = set()
        for item in items:
            c = self._normalize(item)
            if c is None:
                raise FaultConfigError(
                    f"faults.{self.instrument}: {item!r} is not a command of the {self.instrument}")
            out.add(c)
        return out

    def configure(self, faults: InstrumentFaults) -> None:
        no_reply_on = self._names(faults.no_reply_on)
        drop_on = self._names(faults.drop_on)
        garble_on = self._names(faults.garble_on)
        error_on = {}
        for k, v in faults.error_on.items():
            (name,) = self._names([k])
            error_on[name] = int(v)
        with self._lock:
            self.faults = faults
            self.no_reply_on = no_reply_on
            self.drop_on = drop_on
            self.garble_on = garble_on
            self.error_on = error_on
            self._drop_done = False
            self._garble_done = False
            self._base = self.messages   # "after N" counts from (re)configuration
            self._conn_base = self.connections   # newer connections: not hung (scope)

    def update(self, **keys) -> None:
        self.configure(faults_for(self.instrument, keys, base=_copy(self.faults)))

    def clear(self) -> None:
        self.configure(InstrumentFaults())

    def new_connection(self) -> int:
        """Number a new connection (for ``no_reply_scope = "connection"``)."""
        with self._lock:
            self.connections += 1
            return self.connections

    def on_message(self, commands: list[str], connection: int | None = None) -> Action:
        """Decide what happens to a message whose canonical commands are given
        (``connection``: the number :meth:`new_connection` gave)."""
        f = self.faults
        with self._lock:
            self.messages += 1
            n = self.messages - self._base
            act = Action()
            names = set(commands)
            if names & self.drop_on:
                act.drop = True
            if f.drop_after is not None and n > f.drop_after and not self._drop_done:
                self._drop_done = True
                act.drop = True
            if act.drop:
                self.drops += 1
                return act
            if names & self.no_reply_on:
                act.no_reply = True
            newer = (f.no_reply_scope == "connection" and connection is not None
                     and connection > self._conn_base)
            if f.no_reply_after is not None and n > f.no_reply_after and not newer:
                if f.no_reply_count == 0 or n <= f.no_reply_after + f.no_reply_count:
                    act.no_reply = True
            if act.no_reply:
                self.swallowed += 1
                return act
            if names & self.garble_on:
                act.garble = True
            if f.garble_after is not None and n > f.garble_after and not self._garble_done:
                self._garble_done = True
                act.garble = True
            return act

    def injected_error(self, command: str) -> int | None:
        return self.error_on.get(command)


def _copy(f: InstrumentFaults) -> InstrumentFaults:
    """A copy whose list and dict values are the copy's own."""
    values: dict[str, Any] = {}
    for fl in fields(f):
        v = getattr(f, fl.name)
        values[fl.name] = list(v) if isinstance(v, list) else dict(v) if isinstance(v, dict) else v
    return InstrumentFaults(**values)


def garble_line(reply: bytes, terminator: bytes) -> bytes:
    """Set the top bit of every byte but the terminator."""
    body = reply[: -len(terminator)] if terminator and reply.endswith(terminator) else reply
    tail = reply[len(body):]
    return bytes(b | 0x80 for b in body) + tail


def garble_reply(reply: bytes, terminator: bytes = b"\n") -> bytes:
    """Garble a reply; a binary block keeps its framing but loses its data."""
    if reply.startswith(b"#") and len(reply) > 2 and reply[1:2].isdigit():
        nd = int(reply[1:2])
        start = 2 + nd
        try:
            length = int(reply[2:start])
        except ValueError:
            return garble_line(reply, terminator)
        if length > 0:
            buf = bytearray(reply)
            mid = start + length // 2
            for i in range(mid, min(mid + 8, start + length)):
                buf[i] ^= 0x5A
            return bytes(buf)
        return reply
    return garble_line(reply, terminator)
