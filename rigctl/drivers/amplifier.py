"""Shaker power amplifier drivers.

The Python interface every amplifier driver offers is :class:`PowerAmplifier`;
another amplifier model is another subclass with the same methods, so
acquisition and safety code never see the wire protocol.

:class:`AsciiPowerAmplifier` speaks the rig's serial protocol, documented
here and in ``docs/amplifier_protocol.md``:

Amplifier ASCII protocol, version 1
-----------------------------------

Line settings: 115200 baud, 8 data bits, no parity, 1 stop bit, no flow
control.  ASCII only.

Framing: a command is one line terminated by LF (``\\n``); a CR before the LF
is ignored.  Commands are case-insensitive; fields are separated by one or
more spaces; a line holds at most 64 characters before the terminator.  The
amplifier answers **every** command with exactly **one** line terminated by
LF, one of::

    OK                         command accepted
    <KEY> <value>              reply to a query (KEY repeats the query name)
    ERR <code> <text>          command refused

Commands:

==============  ==========================  ====================================
command         reply                       meaning
==============  ==========================  ====================================
``*IDN?``       ``IDN <mfr>,<model>,<sn>,<fw>``  identification
``OUT ON``      ``OK``                      enable the output stage (``OUT 1``)
``OUT OFF``     ``OK``                      disable the output stage (``OUT 0``)
``OUT?``        ``OUT ON`` / ``OUT OFF``    output stage state
``GAIN <g>``    ``OK``                      voltage gain, 0.00 … 20.00 V/V
``GAIN?``       ``GAIN 2.50``               gain (two decimals)
``CURR?``       ``CURR +1.234``             output current, A
``VOLT?``       ``VOLT +12.34``             output voltage, V
``FAULT?``      ``FAULT <fault>``           latched fault, see below
``STAT?``       ``STAT <ON|OFF> <fault>``   output state and latched fault
``RESET``       ``OK``                      clear a latched fault
==============  ==========================  ====================================

``<fault>`` is one of ``NONE``, ``OVER_CURRENT``, ``OVER_TEMPERATURE``,
``INTERLOCK_OPEN``.  A fault switches the output stage off and latches; while
latched, ``OUT ON`` is refused with ``ERR 4``.  ``RESET`` clears the latch if
the cause is gone (``ERR 4`` if it persists, e.g. the interlock is still
open); the output stays off until ``OUT ON``.  At power-up the output is off
and the gain is the stored default (10.00 on the rig).

Error codes: ``1`` unknown command, ``2`` syntax error (missing, extra or
malformed argument, non-ASCII byte), ``3`` value out of range, ``4`` refused
because of a fault, ``5`` line too long.
"""

from __future__ import annotations

import abc
import re
from dataclasses import dataclass

from .adapters import SerialAdapter
from .base import Identity, LineInstrument
from .errors import InstrumentError, ProtocolError
from .properties import Setting

FAULTS = ("over_current", "over_temperature", "interlock_open")

_ERR = re.compile(r"^ERR (\d+) ?(.*)$")


@dataclass(frozen=True)
class AmplifierStatus:
    enabled: bool
    fault: str | None          # None | "over_current" | "over_temperature" | "interlock_open"

    @property
    def ok(self) -> bool:
        return self.fault is None


class PowerAmplifier(abc.ABC):
    """Interface of a shaker power amplifier driver."""

    @abc.abstractmethod
    def identify(self) -> Identity: ...

    @abc.abstractmethod
    def enable(self) -> None:
        """Switch the output stage on (InstrumentError if a fault is latched)."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Switch the output stage off."""

    @property
    @abc.abstractmethod
    def enabled(self) -> bool: ...

    @property
    @abc.abstractmethod
    def gain(self) -> float: ...

    @abc.abstractmethod
    def current(self) -> float:
        """Output current, A."""

    @abc.abstractmethod
    def voltage(self) -> float:
        """Output voltage, V."""

    @abc.abstractmethod
    def status(self) -> AmplifierStatus: ...

    @abc.abstractmethod
    def fault(self) -> str | None: ...

    @abc.abstractmethod
    def reset_fault(self) -> None: ...

    @abc.abstractmethod
    def reconnect(self, resource: str | None = None) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...


def _parse_fault(text: str) -> str | None:
    t = text.strip().upper()
    if t == "NONE":
        return None
    if t.lower() in FAULTS:
        return t.lower()
    raise ValueError(text)


class AsciiPowerAmplifier(LineInstrument, PowerAmplifier):
    """Amplifier speaking the ASCII protocol above over a serial port."""

    NAME = "power amplifier"
    write_termination = "\n"

    enabled = Setting("OUT", "Output stage on/off", kind=bool)
    gain = Setting("GAIN", "Voltage gain", unit="V/V", minimum=0.0, maximum=20.0,
                   fmt=lambda v: f"{v:.2f}")
    output_current = Setting("CURR", "Output current", unit="A", readonly=True)
    output_voltage = Setting("VOLT", "Output voltage", unit="V", readonly=True)
    latched_fault = Setting("FAULT", "Latched fault", kind=str, readonly=True,
                            parse=_parse_fault)

    @classmethod
    def open(cls, port: str, *, timeout_s: float = 1.0, baudrate: int = 115200,
             **kw) -> "AsciiPowerAmplifier":
        return cls(SerialAdapter(port, baudrate=baudrate, timeout_s=timeout_s,
                                 read_termination=b"\n", **kw))

    # -- protocol hooks ----------------------------------------------------
    def _check_reply(self, message: str, reply: str) -> None:
        m = _ERR.match(reply)
        if m:
            raise InstrumentError(self.name, int(m.group(1)), m.group(2), message)
        if reply.startswith("ERR"):
            self._stale = True
            raise ProtocolError(self.resource, "malformed error reply", reply.encode())

    def _expect_ack(self, message: str, reply: str) -> None:
        if reply != "OK":
            self._stale = True
            raise ProtocolError(self.resource, f"expected OK to {message!r}", reply.encode())

    def _value_of(self, message: str, reply: str) -> str:
        key = message.split()[0].rstrip("?").upper()
        parts = reply.split(None, 1)
        if len(parts) != 2 or parts[0] != key:
            self._stale = True
            raise ProtocolError(self.resource, f"unexpected reply to {message!r}", reply.encode())
        return parts[1]

    # -- PowerAmplifier interface ---------------------------------------------
    def identify(self) -> Identity:
        return Identity.parse(self._value_of("IDN?", self.transact("*IDN?")))

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def current(self) -> float:
        return self.output_current

    def voltage(self) -> float:
        return self.output_voltage

    def fault(self) -> str | None:
        return self.latched_fault

    def status(self) -> AmplifierStatus:
        text = self._value_of("STAT?", self.transact("STAT?"))
        parts = text.split()
        try:
            if len(parts) != 2 or parts[0] not in ("ON", "OFF"):
                raise ValueError(text)
            return AmplifierStatus(parts[0] == "ON", _parse_fault(parts[1]))
        except ValueError:
            self._stale = True
            raise ProtocolError(self.resource, "bad STAT? reply", text.encode()) from None

    def reset_fault(self) -> None:
        self._expect_ack("RESET", self.transact("RESET"))


class ManualAmplifier(PowerAmplifier):
    """An amplifier without remote control (``driver = "manual"`` in the rig file).

    The operator sets the gain on the front panel and confirms it
    (:meth:`confirm`; ``rigctl --yes`` skips the question and the run file
    says so) and leaves the output stage on.  The driver answers the
    :class:`PowerAmplifier` interface so that the code above it is the same:
    ``enable`` does nothing (the stage is on), ``status`` reports no fault
    (nothing can be read), ``current``/``voltage`` are NaN, ``gain`` is the
    rig file's.  Every shutdown relies on the generator: :meth:`disable`
    returns once the generator's output is confirmed off (by any connection
    to it, :func:`rigctl.drivers.generator.wait_output_off`) and, if nobody
    else switches it off within :attr:`OFF_WAIT_S`, switches it off itself;
    it raises if the output cannot be confirmed off, so a shutdown never
    records a manual amplifier as "disabled" while the drive may be on.
    """

    NAME = "manual amplifier"
    ROLE = "amplifier"
    #: the shutdown step this driver's disable() is recorded as: it disables
    #: nothing, it confirms that the generator's output is off
    DISABLE_STEP = "manual amplifier: generator output confirmed off"
    TRANSPORT = "none"
    #: how long disable() waits for the generator's output off before doing it
    OFF_WAIT_S = 3.0

    def __init__(self, gain_v_per_v: float = float("nan"), *, model: str = "",
                 serial: str = "", generator=None):
        self._gain = float(gain_v_per_v)
        self.model = model
        self.serial = serial
        self.generator = generator
        self.resource = "manual"
        self.confirmed: str = "not asked"

    @classmethod
    def open(cls, address: str = "", *, timeout_s: float = 1.0, gain_v_per_v: float = float("nan"),
             model: str = "", serial: str = "", generator=None, **kw) -> "ManualAmplifier":
        return cls(gain_v_per_v, model=model, serial=serial, generator=generator)

    def attach_generator(self, generator) -> None:
        self.generator = generator

    def confirm(self, ask, *, assume_yes: bool = False) -> bool:
        """Ask the operator (``ask(prompt) -> bool``) to set the gain and switch the
        output stage on; ``assume_yes``: do not ask (recorded as not confirmed)."""
        if assume_yes:
            self.confirmed = "not asked (--yes)"
            return True
        ok = bool(ask(f"manual amplifier {self.model or ''}".rstrip()
                      + f": set its gain to {self._gain:g} V/V, switch its output stage on, "
                        f"and type yes: "))
        self.confirmed = "confirmed by the operator" if ok else "refused by the operator"
        return ok

    def describe(self) -> dict:
        return {"control": "manual (no remote control)", "gain_v_per_v": self._gain,
                "gain_confirmation": self.confirmed,
                "shutdown": "generator output off only (the amplifier cannot be disabled remotely)"}

    # -- PowerAmplifier interface ---------------------------------------------
    def identify(self) -> Identity:
        return Identity("manual", self.model or "amplifier", self.serial or "-",
                        "no remote control")

    def enable(self) -> None:
        """Nothing to do: the operator switched the stage on."""

    def disable(self) -> None:
        from .errors import RigError
        from .generator import wait_output_off

        gen = self.generator
        if gen is None:
            raise RigError("manual amplifier: no remote control, and no generator to "
                           "switch off instead")
        if wait_output_off(gen.resource, self.OFF_WAIT_S):
            return
        gen.output_off()      # nobody else did (a shutdown that told only the amplifier)

    @property
    def enabled(self) -> bool:
        return True

    @property
    def gain(self) -> float:
        return self._gain

    def current(self) -> float:
        return float("nan")

    def voltage(self) -> float:
        return float("nan")

    def status(self) -> AmplifierStatus:
        return AmplifierStatus(True, None)

    def fault(self) -> str | None:
        return None

    def reset_fault(self) -> None:
        pass

    def reconnect(self, resource: str | None = None) -> None:
        pass

    def close(self) -> None:
        pass
