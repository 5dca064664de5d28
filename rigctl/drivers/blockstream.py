"""What every digitizer backend shares: the block stream and the channel bank.

Every backend (the rigctl SCPI digitizer, the Keysight digitizing DMMs,
NI-DAQmx) hands the acquisition loop the same thing: a sequence of
:class:`~rigctl.drivers.digitizer.DataBlock` (volts at the inputs, one
column per enabled input in ascending input order) whose ``first_sample``
counts samples from the trigger, with ``gap`` the samples missing before
the block, per-input overload flags and the OVERRUN flag.

* :class:`StreamCounter` – continuity bookkeeping (``gap``, labels) for a
  block whose counter comes from the instrument;
* :func:`assemble_block` – a block from a backend's raw columns, with the
  counter kept here (for instruments that do not count), over-range
  readings flagged and clipped;
* :class:`ChannelBank` – the digitizer interface :class:`rigctl.rig_setup.Rig`
  and the engine use (``sample_rate``, ``points``, ``trigger_source``,
  ``block_size``, ``labels()``, ``channel(n).configure(...)``, ``start``,
  ``fetch``, ``abort``), for backends whose inputs are configured by the
  driver rather than by instrument commands per input.  A backend
  implements five hooks (``_apply``, ``_begin``, ``_read``, ``_halt``,
  ``_close``).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .base import Identity
from .digitizer import MAX_BLOCK, DataBlock, StreamCounter, stream_blocks
from .errors import ProtocolError, SettingOutOfRange

#: default input-range steps (±V) a bank coerces a requested range up to
RANGES_V = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


def assemble_block(first_sample: int, columns: np.ndarray, channels, *, ranges_v=None,
                   overload=None, sample_rate: float = 0.0, overrun: bool = False,
                   end: bool = False, trigger_time_s: float = 0.0) -> DataBlock:
    """A :class:`DataBlock` from an (n, C) array of volts.

    ``ranges_v`` (one per column): samples beyond the range, or not finite
    (a meter's ``9.9E37`` overload reading), flag that input's overload and
    are clipped to the range, so no sentinel value reaches the run file.
    ``overload``: further inputs (channel numbers) the backend reports as
    overloaded in this block.
    """
    x = np.array(columns, dtype=np.float64, copy=True)
    if x.ndim != 2 or x.shape[1] != len(channels):
        raise ValueError(f"columns of shape {x.shape} do not match {len(channels)} channels")
    channels = tuple(int(c) for c in channels)
    flags = {c: False for c in channels}
    for c in overload or ():
        if int(c) in flags:
            flags[int(c)] = True
    if ranges_v is not None:
        rng = np.asarray(ranges_v, dtype=np.float64)
        bad = ~np.isfinite(x) | (np.abs(x) > rng)
        if bad.any():
            for j in np.flatnonzero(bad.any(axis=0)):
                flags[channels[j]] = True
            # NaN readings carry no sign: 0 is the least wrong value
            x = np.where(np.isnan(x), 0.0, x)
            x = np.clip(x, -rng, rng)
    return DataBlock(first_sample=int(first_sample), data=x.astype(np.float32), channels=channels,
                     overload=flags, sample_rate=float(sample_rate),
                     trigger_time_s=float(trigger_time_s), overrun=bool(overrun), end=bool(end))


@dataclass
class InputConfig:
    """One input of a :class:`ChannelBank` as the driver holds it."""

    label: str
    enabled: bool = True
    range: float = 10.0
    coupling: str = "DC"
    iepe: bool = False
    sensitivity: float = 1.0
    unit: str = "V"
    #: IEPE excitation current [A] used when ``iepe`` is on
    excitation_a: float = 0.002
    #: sensitivity read from the sensor's TEDS (V per unit), if any
    teds_sensitivity: float | None = None


class BankChannel:
    """``dig.channel(n)`` of a :class:`ChannelBank`: the same attribute names
    as :class:`~rigctl.drivers.digitizer.DigitizerChannel`, validated against
    what the backend supports, applied when the acquisition starts."""

    _NAMES = ("enabled", "range", "coupling", "iepe", "sensitivity", "unit", "label")

    def __init__(self, bank: "ChannelBank", number: int):
        object.__setattr__(self, "bank", bank)
        object.__setattr__(self, "number", int(number))

    @property
    def cfg(self) -> InputConfig:
        return self.bank.inputs[self.number - 1]

    def __getattr__(self, name):
        if name in BankChannel._NAMES:
            return getattr(self.bank.inputs[self.number - 1], name)
        raise AttributeError(name)

    def __setattr__(self, name, value):
        if name not in BankChannel._NAMES or name == "label":
            raise AttributeError(f"{name} cannot be set on a digitizer input")
        self.configure(**{name: value})

    def configure(self, *, enabled=None, range=None, coupling=None, iepe=None,
                  sensitivity=None, unit=None) -> None:
        """Set several settings; all are validated before any is kept."""
        self.bank._configure(self.number, dict(enabled=enabled, range=range, coupling=coupling,
                                               iepe=iepe, sensitivity=sensitivity, unit=unit))

    def __repr__(self):
        return f"BankChannel({self.number}, {self.cfg.label!r})"


def parse_labelled_resource(resource: str, sep: str = ";") -> list[tuple[str | None, str]]:
    """``"force=ADDR;drive=ADDR2"`` → ``[("force", "ADDR"), ("drive", "ADDR2")]``
    (an entry without ``label=`` gives ``None`` for its label)."""
    out: list[tuple[str | None, str]] = []
    for part in str(resource).split(sep):
        part = part.strip()
        if not part:
            continue
        label, eq, addr = part.partition("=")
        if eq and "::" not in label:
            out.append((label.strip() or None, addr.strip()))
        else:
            out.append((None, part))
    if not out:
        raise ValueError(f"no input in digitizer address {resource!r}")
    return out


class ChannelBank:
    """Digitizer interface over a backend that is configured in the driver.

    Subclasses set :attr:`inputs` (one :class:`InputConfig` per input),
    :attr:`resource`, :attr:`RATE_LIMITS` and implement

    ``_apply(rate)``       configure the hardware for the enabled inputs,
                           return the sample rate actually set;
    ``_begin()``           start the acquisition (trigger included);
    ``_read(n)``           wait for ``n`` samples of every enabled input →
                           ``(columns (n, C) volts, overloaded channel
                           numbers, overrun)``;
    ``_halt()``            stop the acquisition;
    ``_close()``           release the hardware.
    """

    NAME = "digitizer"
    RATE_LIMITS = (10.0, 204800.0)
    RANGES_V: tuple[float, ...] = RANGES_V
    COUPLINGS: tuple[str, ...] = ("AC", "DC")
    IEPE_SUPPORTED = True
    #: extra seconds allowed on top of a block's duration when fetching
    FETCH_MARGIN_S = 2.0

    def __init__(self, inputs: list[InputConfig], resource: str, *, timeout_s: float = 2.0):
        self.inputs = list(inputs)
        self._resource = resource
        self.timeout_s = float(timeout_s)
        self._lock = threading.RLock()
        self._rate = 51200.0
        self._rate_set: float | None = None
        self._points = 0
        self._trigger_source = "IMM"
        self._block = 4096
        self._running = False
        self._acq: list[int] = []
        self._next = 0
        self._counter = StreamCounter()
        self.name = self.NAME

    # -- identity and life cycle -----------------------------------------------
    @property
    def resource(self) -> str:
        return self._resource

    def identify(self) -> Identity:  # pragma: no cover - overridden
        return Identity("?", type(self).__name__, "?", "?")

    def reset(self) -> None:
        """Stop any acquisition and forget settings made since opening."""
        with self._lock:
            self.abort()
            self._rate_set = None
            self._points = 0
            self._trigger_source = "IMM"

    def errors(self) -> list[tuple[int, str]]:
        return []

    def close(self) -> None:
        with self._lock:
            try:
                self.abort()
            finally:
                self._close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- settings ---------------------------------------------------------------
    @property
    def sample_rate(self) -> float:
        return float(self._rate_set if self._rate_set is not None else self._rate)

    @sample_rate.setter
    def sample_rate(self, value: float) -> None:
        lo, hi = self.RATE_LIMITS
        v = float(value)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise SettingOutOfRange(f"{self.name} sample rate", v, f"[{lo:g}, {hi:g}]", "Hz")
        self._rate = v
        self._rate_set = self._coerce_rate(v)

    def _coerce_rate(self, value: float) -> float:
        return value

    @property
    def points(self) -> int:
        return self._points

    @points.setter
    def points(self, value: int) -> None:
        if int(value) != value or value < 0:
            raise SettingOutOfRange(f"{self.name} points", value, "an integer >= 0 (0: continuous)")
        self._points = int(value)

    @property
    def trigger_source(self) -> str:
        return self._trigger_source

    @trigger_source.setter
    def trigger_source(self, value: str) -> None:
        v = str(value).upper()
        v = {"IMMEDIATE": "IMM"}.get(v, v)
        if v not in ("IMM", "BUS"):
            raise SettingOutOfRange(f"{self.name} trigger source", value, "IMM or BUS")
        self._trigger_source = v

    @property
    def block_size(self) -> int:
        return self._block

    @block_size.setter
    def block_size(self, value: int) -> None:
        if int(value) != value or not 1 <= value <= MAX_BLOCK:
            raise SettingOutOfRange(f"{self.name} block size", value, f"1..{MAX_BLOCK}")
        self._block = int(value)

    @property
    def channel_count(self) -> int:
        return len(self.inputs)

    def channel(self, number: int) -> BankChannel:
        number = int(number)
        if not 1 <= number <= len(self.inputs):
            raise ValueError(f"channel {number} out of range 1..{len(self.inputs)}")
        return BankChannel(self, number)

    @property
    def channels(self) -> list[BankChannel]:
        return [self.channel(i) for i in range(1, len(self.inputs) + 1)]

    def labels(self) -> dict[int, str]:
        return {i + 1: c.label for i, c in enumerate(self.inputs)}

    def _configure(self, number: int, new: dict) -> None:
        cfg = self.inputs[number - 1]
        todo = {k: v for k, v in new.items() if v is not None}
        where = f"{self.name} input {number} ({cfg.label})"
        if "range" in todo:
            r = float(todo["range"])
            steps = [x for x in self.RANGES_V if x >= r * (1 - 1e-9)]
            if not (r > 0 and steps):
                raise SettingOutOfRange(f"{where} range", r, f"(0, {self.RANGES_V[-1]:g}]", "V")
            todo["range"] = steps[0]
        iepe = bool(todo.get("iepe", cfg.iepe))
        if iepe and not self.IEPE_SUPPORTED:
            raise SettingOutOfRange(f"{where} IEPE", True, "false only: this digitizer has no IEPE "
                                    "excitation; power the sensor from a signal conditioner")
        if "coupling" in todo:
            c = str(todo["coupling"]).upper()
            if c not in self.COUPLINGS:
                raise SettingOutOfRange(f"{where} coupling", todo["coupling"], ", ".join(self.COUPLINGS))
            todo["coupling"] = c
        if "sensitivity" in todo and not 1e-9 <= float(todo["sensitivity"]) <= 1e3:
            raise SettingOutOfRange(f"{where} sensitivity", todo["sensitivity"], "[1e-9, 1e3]", "V/EU")
        coupling = todo.get("coupling", cfg.coupling)
        if iepe and coupling != "AC":
            raise SettingOutOfRange(f"{where} IEPE", True, "only with AC coupling")
        with self._lock:
            if self._running and ("enabled" in todo or "coupling" in todo or "iepe" in todo
                                  or "range" in todo):
                raise SettingOutOfRange(f"{where}", todo, "no input changes while acquiring")
            for k, v in todo.items():
                setattr(cfg, k, v if k != "sensitivity" else float(v))

    # -- acquisition -------------------------------------------------------------
    def initiate(self) -> None:
        with self._lock:
            self._acq = [i + 1 for i, c in enumerate(self.inputs) if c.enabled]
            if not self._acq:
                raise SettingOutOfRange(f"{self.name} inputs", "none enabled", "at least one enabled")
            self._rate_set = self._apply(self.sample_rate)
            self._next = 0
            self._counter.restart()
            self._begin()
            self._running = True

    def trigger(self) -> None:
        """The backends trigger in ``_begin``; kept for the Digitizer interface."""

    def start(self, *, trigger: bool = True) -> None:
        self.initiate()

    def abort(self) -> None:
        with self._lock:
            if self._running:
                self._running = False
                self._halt()

    def fetch(self, n: int | None = None) -> DataBlock:
        """The next ``n`` samples (default :attr:`block_size`) of every enabled input."""
        n = self._block if n is None else int(n)
        if not 1 <= n <= MAX_BLOCK:
            raise SettingOutOfRange(f"{self.name} block", n, f"1..{MAX_BLOCK}", "samples")
        with self._lock:
            if not self._running:
                raise ProtocolError(self.resource, "fetch without a running acquisition")
            if self._points:
                n = min(n, self._points - self._next)
            cols, over, overrun = self._read(n)
            ranges = [self.inputs[c - 1].range for c in self._acq]
            end = bool(self._points) and self._next + cols.shape[0] >= self._points
            blk = assemble_block(self._next, cols, self._acq, ranges_v=ranges, overload=over,
                                 sample_rate=self.sample_rate, overrun=overrun, end=end)
            self._next = blk.next_sample
            if end:
                self.abort()
            return self._counter.place(blk, self.labels())

    def stream(self, n: int | None = None, max_blocks: int | None = None):
        """Yield blocks until the END flag (finite acquisition) or ``max_blocks``."""
        return stream_blocks(self.fetch, n, max_blocks)

    # -- backend hooks -------------------------------------------------------------
    def _apply(self, rate: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _begin(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _read(self, n: int):  # pragma: no cover - abstract
        raise NotImplementedError

    def _halt(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
