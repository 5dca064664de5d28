"""Declarative instrument settings: one place per command.

A :class:`Setting` is a Python descriptor that knows, for one instrument
setting, the command that sets it, the query that reads it back, how to
format and parse the value, its unit and its allowed range or choices – in
the spirit of PyMeasure's ``Instrument.control`` but without depending on
PyMeasure::

    class FunctionGenerator(ScpiInstrument):
        frequency = Setting("FREQ", "Output frequency", unit="Hz",
                            minimum=1e-6, maximum=20e6)

    gen.frequency = 1e3          # validated, then "FREQ 1000" is sent
    gen.frequency                # "FREQ?" is sent and the reply parsed
    gen.frequency = 1e9          # SettingOutOfRange (a ValueError) – nothing sent

The owner object provides the transport through three hooks:

``_format_command(template) -> str``     (optional; e.g. fills ``{ch}``)
``_write_setting(setting, message)``     (send; check the instrument's errors)
``_query_setting(setting, message) -> str``  (send a query, return the value text)

so the same descriptor serves SCPI instruments, per-channel sub-objects and
line-based serial protocols.  ``type(inst).settings()`` lists them all.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from .errors import ProtocolError, SettingOutOfRange

_TRUE = {"1", "ON", "TRUE", "YES"}
_FALSE = {"0", "OFF", "FALSE", "NO"}


def _fmt_number(value: float) -> str:
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(float(value))


class Setting:
    """Descriptor for one instrument setting (see module docstring).

    Parameters
    ----------
    command:
        Command header, e.g. ``"FREQ"`` or ``"CHAN{ch}:RANG"``.
    doc:
        One-line description (becomes the descriptor's docstring).
    kind:
        ``float``, ``int``, ``bool`` or ``str``.
    unit:
        Unit shown in error messages and documentation (``"Hz"``, ``"Vpp"``).
    minimum, maximum:
        Inclusive numeric range; ``None`` for open.
    choices:
        Allowed values (strings are compared case-insensitively and sent in
        the canonical spelling given here).
    aliases:
        Extra spellings accepted from the user *and* in replies, mapped to a
        canonical choice (``{"SINUSOID": "SIN"}``).
    set_template:
        How a set message is built; default ``"{command} {value}"``.
    query:
        Query message; default ``command + "?"``.
    fmt:
        Callable turning a validated value into its text; defaults per kind.
    parse:
        Callable turning the reply text into a value; defaults per kind.
    bool_words:
        Texts sent for True/False (default ``("ON", "OFF")``).
    readonly / writeonly:
        Refuse setting / reading.
    """

    def __init__(self, command: str, doc: str = "", *, kind: type = float, unit: str = "",
                 minimum: float | None = None, maximum: float | None = None,
                 choices: Iterable | None = None, aliases: dict | None = None,
                 set_template: str | None = None, query: str | None = None,
                 fmt: Callable[[Any], str] | None = None,
                 parse: Callable[[str], Any] | None = None,
                 bool_words: tuple[str, str] = ("ON", "OFF"),
                 readonly: bool = False, writeonly: bool = False):
        if kind not in (float, int, bool, str):
            raise TypeError("kind must be float, int, bool or str")
        self.command = command
        self.doc = doc
        self.__doc__ = doc
        self.kind = kind
        self.unit = unit
        self.minimum = minimum
        self.maximum = maximum
        self.choices = tuple(choices) if choices is not None else None
        if self.choices is not None and kind is str:
            self.choices = tuple(str(c).upper() for c in self.choices)
        self.aliases = {str(k).upper(): str(v).upper() for k, v in (aliases or {}).items()}
        self.set_template = set_template or "{command} {value}"
        self.query = query if query is not None else command + "?"
        self._fmt = fmt
        self._parse = parse
        self.bool_words = bool_words
        self.readonly = readonly
        self.writeonly = writeonly
        self.name = "?"
        self.owner_name = "?"

    # -- descriptor protocol -------------------------------------------------
    def __set_name__(self, owner, name):
        self.name = name
        self.owner_name = owner.__name__

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        return self.get(obj)

    def __set__(self, obj, value):
        self.set(obj, value)

    # -- description -----------------------------------------------------
    @property
    def qualname(self) -> str:
        return f"{self.owner_name}.{self.name}"

    def allowed(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.choices is not None:
            return "one of " + ", ".join(str(c) for c in self.choices + tuple(
                a for a in self.aliases if a not in self.choices))
        if self.kind is bool:
            return "True or False"
        if self.kind is str:
            return "ASCII text without quotes, ';' or line breaks"
        lo = "-inf" if self.minimum is None else f"{self.minimum:g}"
        hi = "inf" if self.maximum is None else f"{self.maximum:g}"
        return f"[{lo}, {hi}]{u}"

    def describe(self) -> dict:
        return {"name": self.name, "command": self.command, "query": self.query,
                "unit": self.unit, "allowed": self.allowed(), "doc": self.doc,
                "readonly": self.readonly}

    # -- validation and formatting ------------------------------------------
    def _refuse(self, value):
        return SettingOutOfRange(self.qualname, value, self.allowed(), self.unit)

    def validate(self, value):
        """Return the canonical value or raise :class:`SettingOutOfRange`."""
        if self.kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, (int,)) and value in (0, 1):
                return bool(value)
            if isinstance(value, str) and value.strip().upper() in _TRUE | _FALSE:
                return value.strip().upper() in _TRUE
            raise self._refuse(value)
        if self.kind is str:
            if not isinstance(value, str):
                raise self._refuse(value)
            v = value.strip()
            if self.choices is not None or self.aliases:
                v = self.aliases.get(v.upper(), v.upper())
                if self.choices is not None and v not in self.choices:
                    raise self._refuse(value)
            elif any(c in v for c in '"\n\r;') or not v.isascii():
                raise self._refuse(value)
            return v
        # numbers
        if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
            raise self._refuse(value)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise self._refuse(value) from None
        if not math.isfinite(v):
            raise self._refuse(value)
        if self.kind is int:
            if not v.is_integer():
                raise self._refuse(value)
            v = int(v)
        if self.choices is not None:
            if not any(abs(v - c) <= 1e-12 * max(1.0, abs(c)) for c in self.choices):
                raise self._refuse(value)
        if self.minimum is not None and v < self.minimum:
            raise self._refuse(value)
        if self.maximum is not None and v > self.maximum:
            raise self._refuse(value)
        return v

    def format(self, value) -> str:
        if self._fmt is not None:
            return self._fmt(value)
        if self.kind is bool:
            return self.bool_words[0] if value else self.bool_words[1]
        if self.kind is str:
            return value
        if self.kind is int:
            return str(int(value))
        return _fmt_number(value)

    def parse(self, text: str, resource: str = "?"):
        """Turn the reply text into a value (ProtocolError if it is not one)."""
        t = text.strip()
        try:
            if self._parse is not None:
                return self._parse(t)
            if self.kind is bool:
                u = t.upper()
                if u in _TRUE:
                    return True
                if u in _FALSE:
                    return False
                raise ValueError(t)
            if self.kind is str:
                u = t.strip('"')
                if self.choices is None and not self.aliases:
                    return u
                u = self.aliases.get(u.upper(), u.upper())
                if self.choices is not None and u not in self.choices:
                    raise ValueError(t)
                return u
            v = float(t)
            if self.kind is int:
                if not v.is_integer():
                    raise ValueError(t)
                return int(v)
            return v
        except (ValueError, TypeError, OverflowError):
            raise ProtocolError(resource, f"cannot parse {self.qualname} from reply",
                                text.encode("utf-8", "replace")) from None

    # -- transport ---------------------------------------------------------
    @staticmethod
    def _command_for(obj, template: str) -> str:
        f = getattr(obj, "_format_command", None)
        return f(template) if f is not None else template

    def set_message(self, obj, value) -> str:
        command = self._command_for(obj, self.command)
        return self.set_template.format(command=command, value=self.format(value))

    def query_message(self, obj) -> str:
        return self._command_for(obj, self.query)

    def set(self, obj, value) -> None:
        if self.readonly:
            raise AttributeError(f"{self.qualname} is read-only")
        v = self.validate(value)
        obj._write_setting(self, self.set_message(obj, v))

    def get(self, obj):
        if self.writeonly:
            raise AttributeError(f"{self.qualname} is write-only")
        text = obj._query_setting(self, self.query_message(obj))
        return self.parse(text, getattr(obj, "resource", "?"))


def Measurement(query: str, doc: str = "", **kw) -> Setting:
    """A read-only :class:`Setting` (a value the instrument measures)."""
    return Setting(query.rstrip("?"), doc, query=query, readonly=True, **kw)


def settings_of(cls) -> dict[str, Setting]:
    """All :class:`Setting` descriptors of a class, base classes included."""
    out: dict[str, Setting] = {}
    for klass in reversed(cls.__mro__):
        for name, attr in vars(klass).items():
            if isinstance(attr, Setting):
                out[name] = attr
    return out
