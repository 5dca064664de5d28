"""A small SCPI parser with a real error queue, for the simulated instruments.

What it implements (IEEE 488.2 / SCPI-99, the parts instruments use):

* program messages of units separated by ``;``; a unit is a header, then
  optional whitespace-separated parameters separated by ``,``;
* short and long mnemonic forms (``FREQ`` = ``FREQuency``), case-insensitive,
  optional nodes (``[SOURce#]:FREQuency:[CW]``), numeric suffixes
  (``CHANnel#``), common commands (``*IDN?``), queries (``?``);
* the compound-header path rule: after ``SWE:STAT ON`` a following ``TIME 2``
  means ``SWE:TIME 2``; a leading ``:`` goes back to the root;
* parameters: numbers with SI multipliers and units (``1.5 KHZ``,
  ``200mVPP``, ``MIN``/``MAX``/``DEF``), booleans (``ON``/``OFF``/``1``/``0``),
  character data matched against mnemonics, quoted strings;
* replies of several queries in one message joined with ``;``; binary block
  replies (``#<n><len><bytes>``) pass through as bytes;
* an error queue (default 20 entries) that overflows into −350 as SCPI says;
  ``SYSTem:ERRor[:NEXT]?``, ``*CLS``, ``*OPC?``, ``*ESR?``, ``*STB?`` are built in.

Errors produced by the parser: −101 invalid character, −102 syntax error,
−104 data type error, −108 parameter not allowed, −109 missing parameter,
−112 program mnemonic too long, −113 undefined header, −114 header suffix
out of range, −120 numeric data error, −131 invalid suffix, −138 suffix not
allowed, −150 string data error, −224 illegal parameter value, −350 queue
overflow, −363 input buffer overrun.  Command handlers raise
:class:`ScpiError` for execution errors (−211, −213, −214, −221, −222, −230…).

:meth:`ScpiDevice.handle_message` never raises: whatever the input, it
returns a reply or leaves an entry in the error queue (or both), unless the
input was a valid command that needs no reply.  An exception inside a
handler is reported as −300 *Device-specific error* and counted in
:attr:`ScpiDevice.internal_errors`.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

ERROR_TEXT = {
    0: "No error",
    -100: "Command error",
    -101: "Invalid character",
    -102: "Syntax error",
    -103: "Invalid separator",
    -104: "Data type error",
    -108: "Parameter not allowed",
    -109: "Missing parameter",
    -112: "Program mnemonic too long",
    -113: "Undefined header",
    -114: "Header suffix out of range",
    -120: "Numeric data error",
    -121: "Invalid character in number",
    -131: "Invalid suffix",
    -138: "Suffix not allowed",
    -150: "String data error",
    -200: "Execution error",
    -211: "Trigger ignored",
    -213: "Init ignored",
    -214: "Trigger deadlock",
    -221: "Settings conflict",
    -222: "Data out of range",
    -224: "Illegal parameter value",
    -230: "Data corrupt or stale",
    -300: "Device-specific error",
    -350: "Queue overflow",
    -363: "Input buffer overrun",
}

MAX_MNEMONIC = 12

_MULT = {"EX": 1e18, "PE": 1e15, "T": 1e12, "G": 1e9, "MA": 1e6, "K": 1e3, "": 1.0,
         "M": 1e-3, "U": 1e-6, "N": 1e-9, "P": 1e-12, "F": 1e-15}
_NUM = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)$")
_HEADER = re.compile(r"^(\*[A-Za-z]+\??|:?[A-Za-z][A-Za-z0-9_]*(?::[A-Za-z][A-Za-z0-9_]*)*\??)$")
_NODE = re.compile(r"^([A-Za-z_*][A-Za-z_]*?)(\d*)$")


class ScpiError(Exception):
    """Raised by handlers: pushes ``code`` (with optional detail) to the error queue."""

    def __init__(self, code: int, detail: str = ""):
        self.code = int(code)
        self.detail = detail
        super().__init__(f"{code}: {detail}")


def error_text(code: int, detail: str = "") -> str:
    base = ERROR_TEXT.get(code, "Error")
    text = f"{base}; {detail}" if detail else base
    return text.replace('"', "'")[:120]


class ErrorQueue:
    """SCPI error/event queue: FIFO, overflow replaces the newest entry by −350."""

    def __init__(self, size: int = 20):
        self.size = int(size)
        self._q: list[tuple[int, str]] = []
        self._lock = threading.Lock()
        self.total = 0  # errors ever pushed (for tests)

    def push(self, code: int, detail: str = "") -> None:
        with self._lock:
            self.total += 1
            entry = (int(code), error_text(code, detail))
            if len(self._q) < self.size:
                self._q.append(entry)
            else:
                self._q[-1] = (-350, ERROR_TEXT[-350])

    def pop(self) -> tuple[int, str]:
        with self._lock:
            if self._q:
                return self._q.pop(0)
            return 0, ERROR_TEXT[0]

    def clear(self) -> None:
        with self._lock:
            self._q.clear()

    def __len__(self) -> int:
        with self._lock:
            return len(self._q)

    def entries(self) -> list[tuple[int, str]]:
        with self._lock:
            return list(self._q)


def format_error(entry: tuple[int, str]) -> str:
    code, text = entry
    return f'{code:+d},"{text}"'


def format_real(value: float) -> str:
    """Keysight-style NR3 reply, e.g. ``+1.00000000000000E+03``."""
    return f"{float(value):+.14E}"


def block(payload: bytes) -> bytes:
    """IEEE 488.2 definite-length block ``#<n><len><payload>``."""
    n = str(len(payload))
    if len(n) > 9:
        raise ValueError("block too long")
    return b"#" + str(len(n)).encode() + n.encode() + payload


# ---------------------------------------------------------------------------
# header patterns
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Node:
    short: str
    long: str
    optional: bool
    suffix: bool

    def matches(self, mnemonic: str, digits: str) -> bool:
        if digits and not self.suffix:
            return False
        return mnemonic in (self.short, self.long)


def _compile(pattern: str) -> tuple[_Node, ...]:
    nodes = []
    for part in pattern.split(":"):
        optional = part.startswith("[") and part.endswith("]")
        if optional:
            part = part[1:-1]
        suffix = part.endswith("#")
        if suffix:
            part = part[:-1]
        short = "".join(c for c in part if c.isupper() or c.isdigit() or c == "*")
        nodes.append(_Node(short, part.upper(), optional, suffix))
    return tuple(nodes)


@dataclass
class Command:
    pattern: str
    nodes: tuple
    setter: Callable | None
    getter: Callable | None

    @property
    def canonical(self) -> str:
        return ":".join(n.short for n in self.nodes if not n.optional)


@dataclass
class Param:
    text: str
    quoted: bool = False


@dataclass
class Context:
    """What a handler gets: parameters, header suffixes, helpers."""

    device: "ScpiDevice"
    command: Command
    params: list[Param]
    suffixes: list[int | None]
    query: bool
    header: str = ""
    replies: list = field(default_factory=list)

    # -- parameter helpers ---------------------------------------------------
    def count(self, minimum: int, maximum: int | None = None) -> None:
        maximum = minimum if maximum is None else maximum
        if len(self.params) < minimum:
            raise ScpiError(-109, self.header)
        if len(self.params) > maximum:
            raise ScpiError(-108, self.header)

    def suffix(self, i: int = 0, lo: int = 1, hi: int = 1) -> int:
        s = self.suffixes[i] if i < len(self.suffixes) else None
        v = 1 if s is None else s
        if not lo <= v <= hi:
            raise ScpiError(-114, f"{self.header}: suffix {v} not in {lo}..{hi}")
        return v

    def number(self, i: int, unit: str | None = None, *, special: dict | None = None,
               units: Sequence[str] = ()) -> float:
        """Numeric parameter ``i``; ``special`` maps MIN/MAX/DEF to values."""
        p = self.params[i]
        if p.quoted:
            raise ScpiError(-104, f"{self.header}: number expected")
        text = p.text.strip()
        up = text.upper()
        if special:
            for key in ("MINIMUM", "MAXIMUM", "DEFAULT"):
                if up in (key[:3], key) and key[:3] in special:
                    return special[key[:3]]
        m = _NUM.match(text)
        if not m:
            if text[:1].isdigit() or text[:1] in "+-.":
                raise ScpiError(-120, f"{self.header}: {text[:20]!r}")
            raise ScpiError(-104, f"{self.header}: number expected")
        value = float(m.group(1))
        suffix = m.group(2).upper()
        if suffix:
            allowed = ([unit] if unit else []) + list(units)
            if not allowed:
                raise ScpiError(-138, f"{self.header}: {suffix}")
            for u in sorted(allowed, key=len, reverse=True):
                if suffix.endswith(u):
                    prefix = suffix[: -len(u)]
                    if u == "HZ" and prefix == "M":
                        prefix = "MA"          # SCPI: MHZ is megahertz
                    if prefix in _MULT:
                        value *= _MULT[prefix]
                        break
            else:
                raise ScpiError(-131, f"{self.header}: {suffix}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ScpiError(-120, f"{self.header}: {text[:20]!r}")
        return value

    def integer(self, i: int, *, special: dict | None = None) -> int:
        v = self.number(i, special=special)
        if abs(v) > 2**62:
            raise ScpiError(-222, f"{self.header}: {v:g}")
        return int(round(v))

    def integer_in(self, i: int, lo: int, hi: int, default: int | None = None,
                   what: str = "") -> int:
        """An integer in ``[lo, hi]`` (``MIN``/``MAX``/``DEF`` accepted), else −222."""
        special = {"MIN": lo, "MAX": hi}
        if default is not None:
            special["DEF"] = default
        v = self.integer(i, special=special)
        if not lo <= v <= hi:
            raise ScpiError(-222, f"{what or self.header} {v} not in {lo}..{hi}")
        return v

    def boolean(self, i: int) -> bool:
        p = self.params[i]
        up = p.text.strip().upper()
        if not p.quoted:
            if up == "ON":
                return True
            if up == "OFF":
                return False
            m = _NUM.match(up)
            if m and not m.group(2):
                v = float(m.group(1))
                if v == v and abs(v) != float("inf"):
                    return round(v) != 0
        raise ScpiError(-224, f"{self.header}: {p.text[:20]!r} is not ON|OFF|1|0")

    def choice(self, i: int, choices: Iterable[str]) -> str:
        """Character data matched against mnemonics; returns the short form."""
        p = self.params[i]
        up = p.text.strip().upper()
        if not p.quoted:
            for c in choices:
                short = "".join(ch for ch in c if ch.isupper() or ch.isdigit())
                if up in (short, c.upper()):
                    return short
        raise ScpiError(-224, f"{self.header}: {p.text[:20]!r}")

    def string(self, i: int, max_len: int = 64) -> str:
        p = self.params[i]
        if not p.quoted:
            raise ScpiError(-104, f"{self.header}: quoted string expected")
        if len(p.text) > max_len:
            raise ScpiError(-150, f"{self.header}: longer than {max_len}")
        return p.text


# ---------------------------------------------------------------------------
# lexing
# ---------------------------------------------------------------------------

def _split_units(text: str) -> list[str]:
    """Split a program message at ``;`` outside quotes (ScpiError on open quote)."""
    units, cur, quote = [], [], None
    i = 0
    while i < len(text):
        c = text[i]
        if quote:
            cur.append(c)
            if c == quote:
                if i + 1 < len(text) and text[i + 1] == quote:
                    cur.append(quote)
                    i += 1
                else:
                    quote = None
        elif c in "\"'":
            quote = c
            cur.append(c)
        elif c == ";":
            units.append("".join(cur))
            cur = []
        else:
            cur.append(c)
        i += 1
    if quote:
        raise ScpiError(-150, "unterminated string")
    units.append("".join(cur))
    return units


def _split_params(text: str, header: str) -> list[Param]:
    params: list[Param] = []
    cur: list[str] = []
    quote: str | None = None
    was_quoted = False
    i = 0

    def close():
        raw = "".join(cur).strip()
        if was_quoted:
            return Param(raw, True)
        if not raw:
            raise ScpiError(-102, f"{header}: empty parameter")
        if any(ch.isspace() for ch in raw) and not _NUM.match(raw):
            raise ScpiError(-102, f"{header}: {raw[:20]!r}")
        return Param(raw, False)

    while i < len(text):
        c = text[i]
        if quote:
            if c == quote:
                if i + 1 < len(text) and text[i + 1] == quote:
                    cur.append(quote)
                    i += 1
                else:
                    quote = None
            else:
                cur.append(c)
        elif c in "\"'":
            if "".join(cur).strip() or was_quoted:
                raise ScpiError(-102, f"{header}: misplaced quote")
            cur = []
            quote = c
            was_quoted = True
        elif c == ",":
            params.append(close())
            cur, was_quoted = [], False
        else:
            if was_quoted and not c.isspace():
                raise ScpiError(-102, f"{header}: text after string")
            cur.append(c)
        i += 1
    if quote:
        raise ScpiError(-150, f"{header}: unterminated string")
    params.append(close())
    return params


# ---------------------------------------------------------------------------
# the device
# ---------------------------------------------------------------------------

class ScpiDevice:
    """Command table + error queue + status; subclasses register commands.

    ``add(pattern, set=fn, query=fn)`` registers a header; handlers take a
    :class:`Context` and return the reply (str or bytes) for queries.
    """

    IDN = "rigctl,SIM,0,1.0"
    #: Longest program message accepted (bytes); longer ones give −363.
    MAX_MESSAGE = 4096

    def __init__(self, idn: str | None = None, *, queue_size: int = 20):
        self.idn = idn or self.IDN
        self.errors = ErrorQueue(queue_size)
        self._commands: list[Command] = []
        self._cache: dict = {}
        self.lock = threading.RLock()
        self.esr = 0
        self.internal_errors = 0
        self.last_internal_error: BaseException | None = None
        #: optional hook: canonical header -> error code to inject (fault injection)
        self.inject_error: Callable[[str], int | None] | None = None
        self.add("*IDN?", query=self._noarg(lambda: self.idn))
        self.add("*RST", set=self._noarg(self._reset))
        self.add("*CLS", set=self._noarg(self._cls))
        self.add("*OPC", set=self._noarg(self._opc), query=self._noarg(self._opc_query))
        self.add("*WAI", set=self._noarg(lambda: None))
        self.add("*ESR?", query=self._noarg(self._esr))
        self.add("*STB?", query=self._noarg(
            lambda: str((4 if len(self.errors) else 0) | (32 if self.esr else 0))))
        self.add("SYSTem:ERRor:[NEXT]", query=self._noarg(lambda: format_error(self.errors.pop())))
        self.add("SYSTem:ERRor:COUNt", query=self._noarg(lambda: str(len(self.errors))))
        self.add("SYSTem:VERSion", query=self._noarg(lambda: "1999.0"))

    @staticmethod
    def _noarg(fn):
        def handler(c: "Context"):
            c.count(0)
            return fn()
        return handler

    # -- registration -------------------------------------------------------
    def add(self, pattern: str, *, set: Callable | None = None,
            query: Callable | None = None) -> None:
        if pattern.endswith("?"):
            pattern, query, set = pattern[:-1], query, None
        self._commands.append(Command(pattern, _compile(pattern), set, query))
        self._cache.clear()

    # -- built-ins -------------------------------------------------------
    def reset(self) -> None:
        """Instrument-specific *RST (override)."""

    def _reset(self):
        self.reset()

    def _cls(self):
        self.errors.clear()
        self.esr = 0

    def _opc(self):
        self.esr |= 1

    def _opc_query(self):
        return "1"

    def _esr(self):
        v = self.esr | (0x20 if len(self.errors) else 0)
        self.esr = 0
        return str(v)

    def push_error(self, code: int, detail: str = "") -> None:
        self.errors.push(code, detail)
        # command errors set CME (bit 5), execution errors EXE (bit 4)
        if -199 <= code <= -100:
            self.esr |= 0x20
        elif -299 <= code <= -200:
            self.esr |= 0x10
        elif code < 0:
            self.esr |= 0x08

    # -- header matching -------------------------------------------------
    def _match(self, nodes: list[tuple[str, str]]):
        key = tuple(nodes)
        if key in self._cache:
            return self._cache[key]
        found = None
        for cmd in self._commands:
            sfx = self._match_nodes(cmd.nodes, 0, nodes, 0, [])
            if sfx is not None:
                found = (cmd, sfx)
                break
        if len(self._cache) < 4096:
            self._cache[key] = found
        return found

    def _match_nodes(self, pat, pi, nodes, ni, sfx):
        if pi == len(pat):
            return list(sfx) if ni == len(nodes) else None
        p = pat[pi]
        if ni < len(nodes):
            mnem, digits = nodes[ni]
            if p.matches(mnem, digits):
                out = self._match_nodes(pat, pi + 1, nodes, ni + 1,
                                        sfx + ([int(digits) if digits else None] if p.suffix else []))
                if out is not None:
                    return out
        if p.optional:
            return self._match_nodes(pat, pi + 1, nodes, ni,
                                     sfx + ([None] if p.suffix else []))
        return None

    @staticmethod
    def _nodes_of(header: str) -> list[tuple[str, str]]:
        out = []
        for part in header.split(":"):
            m = _NODE.match(part)
            if not m:
                raise ScpiError(-102, f"bad header node {part[:20]!r}")
            mnem, digits = m.group(1).upper(), m.group(2)
            if len(mnem) > MAX_MNEMONIC:
                raise ScpiError(-112, part[:20])
            if digits and len(digits) > 9:
                raise ScpiError(-114, part[:20])
            out.append((mnem, digits))
        return out

    def canonical(self, header_text: str) -> str | None:
        """Canonical short name (``FREQ?``, ``SYST:ERR?``) of a header, or None."""
        h = header_text.strip().lstrip(":")
        query = h.endswith("?")
        h = h.rstrip("?")
        try:
            found = self._match(self._nodes_of(h)) if h else None
        except ScpiError:
            return None
        if not found:
            return None
        return found[0].canonical + ("?" if query else "")

    def canonical_headers(self, message: bytes | str) -> list[str]:
        """Canonical names of the units of a message (unknown ones skipped)."""
        if isinstance(message, bytes):
            message = message.decode("latin-1")
        try:
            units = _split_units(message)
        except ScpiError:
            return []
        out: list[str] = []
        path: list = []
        for u in units:
            u = u.strip()
            if not u:
                continue
            try:
                cmd, _sfx, path, query, _h, _r = self._resolve(u, path)
            except ScpiError:
                continue
            out.append(cmd.canonical + ("?" if query else ""))
        return out

    def _resolve(self, unit: str, path: list):
        """Header lookup with the SCPI path rule -> (cmd, suffixes, new_path, query, header, rest)."""
        parts = unit.split(None, 1)
        header = parts[0]
        rest = parts[1] if len(parts) > 1 else ""
        if not _HEADER.match(header):
            if not all(c.isalnum() or c in ":*?_" for c in header):
                raise ScpiError(-101, f"in header {header[:20]!r}")
            raise ScpiError(-102, f"header {header[:20]!r}")
        query = header.endswith("?")
        h = header.rstrip("?")
        common = h.startswith("*")
        absolute = h.startswith(":")
        nodes = self._nodes_of(h.lstrip(":"))
        found = None
        used_path: list = []
        if not common and not absolute and path:
            found = self._match(path + nodes)
            used_path = path
        if found is None:
            found = self._match(nodes)
            used_path = []
        if found is None:
            raise ScpiError(-113, header[:30])
        cmd, sfx = found
        new_path = path if common else (used_path + nodes)[:-1]
        return cmd, sfx, new_path, query, header, rest

    # -- execution -------------------------------------------------------------
    def handle_message(self, message: bytes | str) -> bytes | None:
        """Execute one program message; return the reply (with LF) or None."""
        with self.lock:
            try:
                return self._handle(message)
            except Exception as exc:  # never let the server thread die
                self.internal_errors += 1
                self.last_internal_error = exc
                self.push_error(-300, f"internal: {type(exc).__name__}")
                return None

    def _handle(self, message) -> bytes | None:
        if isinstance(message, str):
            message = message.encode("latin-1", "replace")
        message = bytes(message).rstrip(b"\r\n")
        if len(message) > self.MAX_MESSAGE:
            self.push_error(-363, f"message of {len(message)} bytes")
            return None
        if any(b > 0x7E or (b < 0x20 and b not in (0x09, 0x0D, 0x0A)) for b in message):
            self.push_error(-101, "non-ASCII or control byte")
            return None
        text = message.decode("ascii")
        try:
            units = _split_units(text)
        except ScpiError as e:
            self.push_error(e.code, e.detail)
            return None
        replies: list = []
        state: dict[str, list] = {"path": []}
        for unit in units:
            unit = unit.strip()
            if not unit:
                continue
            try:
                self._execute(unit, state, replies)
            except ScpiError as e:
                self.push_error(e.code, e.detail)
        if not replies:
            return None
        if any(isinstance(r, bytes) for r in replies):
            out = b";".join(r if isinstance(r, bytes) else r.encode("ascii") for r in replies)
        else:
            out = ";".join(replies).encode("ascii")
        return out + b"\n"

    def _execute(self, unit: str, state: dict, replies: list) -> None:
        cmd, sfx, state["path"], query, header, rest = self._resolve(unit, state["path"])
        params = _split_params(rest, header) if rest.strip() else []
        ctx = Context(self, cmd, params, sfx, query, header=header)
        if self.inject_error is not None:
            code = self.inject_error(cmd.canonical + ("?" if query else ""))
            if code:
                raise ScpiError(code, "injected fault")
        if query:
            if cmd.getter is None:
                raise ScpiError(-113, f"{header[:30]}: no query form")
            reply = cmd.getter(ctx)
            if reply is not None:
                replies.append(reply)
        else:
            if cmd.setter is None:
                raise ScpiError(-113, f"{header[:30]}: query only")
            cmd.setter(ctx)


class Acquiring:
    """For simulated instruments that acquire: ``ABORt`` of a ``WAIT``/``RUN``
    acquisition (``state``) under the instrument's ``cond``."""

    cond: threading.Condition
    state: str

    def _abort(self, c: Context):
        c.count(0)
        with self.cond:
            if self.state in ("WAIT", "RUN"):
                self.state = "IDLE"
            self.cond.notify_all()
