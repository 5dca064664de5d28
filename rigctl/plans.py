"""Test plans: what to excite, at which levels, for how long, within which limits.

A plan is of one kind, each a dataclass subclassing :class:`PlanBase` and
registered by :func:`plan_kind`: built in are :class:`SteppedSine`,
:class:`Sweep`, :class:`Random`; a module of :mod:`rigctl.procedures` may
register another kind together with the procedure of its segments (see
"Adding a plan kind" in the README).  :func:`load_plan` makes one from a
built-in name (``stepped-sine``, ``sweep``, ``random``) or a TOML file,
applies overrides (from command-line options) and validates it ENTIRELY
before anything drives the shaker: every problem is a :class:`PlanError`
whose message is one line naming the key, the value and what was expected.

TOML schema
-----------
Top-level keys (all optional unless marked)::

    kind = "stepped-sine"        # required unless `base` is given:
                                 # "stepped-sine" | "sweep" | "random"
    base = "stepped-sine"        # start from a built-in plan; the keys below replace its values
    name = "fin hinge 5-50 Hz"   # free text
    description = ""
    sample_rate_hz = 10240.0     # > 0; every excitation frequency must be <= 0.45 x this
    arm_length_m = 0.1           # force sensor to hinge axis [m], > 0
    level_units = "N"            # "N" (tip force amplitude) or "m/s^2" (tip acceleration)
    control_channel = "force"    # "force" for N, "acceleration" for m/s^2 (default follows level_units)
    rest_s = 0.5                 # zero drive after each segment [s], >= 0

    # kind = "stepped-sine": a dwell at every frequency x level
    frequencies_hz = [5, 15, 30, 50]            # each 0 < f <= 0.45 sample_rate_hz
    levels = [8, 10.67, 14.23, 18.97, 25.3, 33.74, 44.99, 60]  # amplitudes (peak), > 0
    dwell_s = 2.0                # recorded time per dwell [s], > 0 ...
    cycles = 20                  # ... or whole cycles per dwell (give one of dwell_s, cycles)
    settle_s = 0.5               # time at level before the recorded dwell [s], >= 0
    order = "frequency"          # "frequency" (all levels of one frequency, then the next) | "level"

    # kind = "sweep": logarithmic sine sweep at each level
    start_hz = 20.0              # 0 < start_hz < stop_hz <= 0.45 sample_rate_hz
    stop_hz = 120.0
    octaves_per_minute = 2.0     # sweep rate, 0 < rate <= 60
    levels = [10, 20, 40]        # amplitudes (peak), > 0
    direction = "up-down"        # "up" | "down" | "up-down" (up, then down again)

    # kind = "random": band-limited random at each RMS level
    band_hz = [10, 400]          # 0 < low < high <= 0.45 sample_rate_hz
    levels_rms = [0.31, 5.07, 26.6]  # RMS levels in level_units, > 0
    duration_s = 20.0            # per level [s], > 0

    [limits]                     # abort limits the run checks; levels are checked against them now
    peak_acceleration_m_s2 = 600.0   # tip acceleration
    stroke_m = 0.010                 # +- tip displacement
    force_n = 100.0                  # tip force
    drive_voltage_v = 10.0           # generator output amplitude
    amplifier_current_a = 10.0       # amplifier output current (peak)

    [instruments]                # resource addresses; required unless the run is simulated
    generator = "TCPIP0::192.168.0.10::5025::SOCKET"   # VISA (function generator)
    digitizer = "TCPIP0::192.168.0.11::5025::SOCKET"   # VISA (digitizer)
    amplifier = "/dev/ttyUSB0"                         # serial port (power amplifier)
    laser = "/dev/ttyUSB1"                             # serial port (laser head); optional

Checks against the limits (before any drive): a force level above
``force_n``; an acceleration level above ``peak_acceleration_m_s2`` (random:
3 x RMS, the drive's crest factor); the displacement an acceleration level
implies at the lowest frequency (sine: A/(2 pi f)^2; random: 3 x the RMS
displacement of a flat acceleration spectrum over the band) beyond
``stroke_m``.  Force-controlled levels say nothing about displacement before
the run: the run's limit monitor catches that.

Overrides (:func:`load_plan`'s ``overrides``, e.g. from ``--frequencies``)
use the same key names; dotted keys reach tables (``limits.force_n``,
``instruments.generator``); ``levels`` also sets ``levels_rms`` of a
random plan; ``None`` values are ignored.  Setting ``cycles`` clears
``dwell_s`` and the other way round (giving both at once is an error).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, TypeVar

import tomllib

__all__ = ["PlanError", "Limits", "Instruments", "PlanBase", "SteppedSine", "Sweep", "Random",
           "Plan", "PlannedSegment", "BUILTIN", "builtin_names", "KINDS", "plan_kind", "plan_kinds",
           "builtin_plan", "load_plan", "plan_from_dict", "add_plan_arguments",
           "overrides_from_args", "LEVEL_UNITS", "NYQUIST_FRACTION", "RANDOM_CREST_FACTOR",
           "check_frequency", "check_positive"]

#: Highest excitation frequency as a fraction of the sample rate (the digitizer's pass band).
NYQUIST_FRACTION = 0.45
#: Peak / RMS assumed for random drive when checking levels against peak limits.
RANDOM_CREST_FACTOR = 3.0
LEVEL_UNITS = {"N": "force", "m/s^2": "acceleration"}
_UNIT_ALIASES = {"n": "N", "m/s^2": "m/s^2", "m/s2": "m/s^2", "m/s²": "m/s^2", "m s^-2": "m/s^2"}
MAX_SAMPLE_RATE_HZ = 1.0e6


class PlanError(ValueError):
    """A plan that must not be run; the message is one line naming the key."""

    def __init__(self, message: str, source: str | None = None):
        self.source = source
        super().__init__(f"{source}: {message}" if source else message)


@dataclass
class Limits:
    """Abort limits of a run (SI units)."""

    peak_acceleration_m_s2: float = 600.0   # the 50 Hz top level reaches ~30 g
    stroke_m: float = 0.010                 # laser range and shaker stroke, +- at the tip
    force_n: float = 100.0                  # force link / shaker rating
    drive_voltage_v: float = 10.0           # generator output amplitude
    amplifier_current_a: float = 10.0       # amplifier current limit (peak)


@dataclass
class Instruments:
    """Where the instruments are (VISA resource names, serial ports)."""

    generator: str = ""
    digitizer: str = ""
    amplifier: str = ""
    laser: str = ""

    REQUIRED = ("generator", "digitizer", "amplifier")


@dataclass(kw_only=True)
class PlanBase:
    """What every plan kind has; a kind adds its keys (dataclass fields: their
    annotation, ``str``, ``float``, ``int``, ``list[float]``, ``tuple[float,
    float]``, optionally ``| None``, says how a TOML value is read) and
    implements :meth:`segments` and :meth:`check_kind`."""

    name: str = ""
    description: str = ""
    sample_rate_hz: float = 10240.0
    arm_length_m: float = 0.1
    level_units: str = "N"
    control_channel: str = ""
    rest_s: float = 0.5
    limits: Limits = field(default_factory=Limits)
    instruments: Instruments = field(default_factory=Instruments)

    #: the ``kind`` of the TOML file; the registry key
    kind: ClassVar[str] = ""
    #: the key holding the levels (``--levels`` sets it), checked against the limits
    levels_key: ClassVar[str] = "levels"

    def to_dict(self) -> dict:
        """JSON-able dict with ``kind`` first; :func:`plan_from_dict` reads it back."""
        d = {"kind": self.kind}
        d.update(dataclasses.asdict(self))
        return d

    def validate(self, *, simulated: bool = False, source: str | None = None) -> "PlanBase":
        _validate(self, simulated=simulated, source=source)
        return self

    def segments(self) -> list["PlannedSegment"]:
        raise NotImplementedError

    def check_kind(self, source: str | None) -> float:
        """Check this kind's own keys (raise :class:`PlanError` naming the key);
        return the lowest excitation frequency [Hz] the levels are checked at."""
        raise NotImplementedError

    def level_peak(self, level: float) -> tuple[float, str]:
        """(peak of the control channel at ``level``, how that was reckoned)."""
        return level, f"{level:g}"

    def displacement_peak(self, level: float, f_low: float) -> tuple[float, str]:
        """(peak displacement an acceleration ``level`` implies, what it is)."""
        return level / (2 * math.pi * f_low) ** 2, "displacement amplitude"

    def total_duration_s(self) -> float:
        """Planned drive time, settling and rests included [s]."""
        return sum(s.settle_s + s.duration_s + s.rest_s for s in self.segments())


P = TypeVar("P", bound=type[PlanBase])

#: plan kind -> its class (see :func:`plan_kind`, :func:`plan_kinds`)
KINDS: dict[str, type[PlanBase]] = {}


def plan_kind(cls: P) -> P:
    """Class decorator: register a plan kind under ``cls.kind``."""
    if not cls.kind:
        raise ValueError(f"{cls.__name__}.kind is empty")
    have = KINDS.get(cls.kind)
    if have is not None and have is not cls and have.__qualname__ != cls.__qualname__:
        raise ValueError(f"plan kind {cls.kind!r} is already {have.__module__}.{have.__name__}")
    KINDS[cls.kind] = cls
    return cls


def plan_kinds() -> dict[str, type[PlanBase]]:
    """Every plan kind: the built-in ones and those the modules of
    :mod:`rigctl.procedures` register (imported here by name: a plug-in
    scan, so that a new kind is one new file there)."""
    importlib.import_module("rigctl.procedures")
    return KINDS


@plan_kind
@dataclass(kw_only=True)
class SteppedSine(PlanBase):
    """Sine dwells at every frequency x level (the paper's test, section II)."""

    frequencies_hz: list[float] = field(default_factory=list)
    levels: list[float] = field(default_factory=list)
    dwell_s: float | None = 2.0
    cycles: int | None = None
    settle_s: float = 0.5
    order: str = "frequency"

    kind = "stepped-sine"

    def dwell_for(self, frequency_hz: float) -> float:
        if self.cycles:
            return self.cycles / frequency_hz
        assert self.dwell_s is not None       # validated: exactly one of the two
        return float(self.dwell_s)

    def check_kind(self, source):
        fs = self.sample_rate_hz
        if not self.frequencies_hz:
            raise PlanError("frequencies_hz is empty: expected at least one frequency", source)
        for i, f in enumerate(self.frequencies_hz):
            check_frequency(f"frequencies_hz[{i}]", f, fs, source)
        if (self.dwell_s is None) == (self.cycles is None):
            raise PlanError(f"give exactly one of dwell_s and cycles (dwell_s = {self.dwell_s!r}, "
                            f"cycles = {self.cycles!r})", source)
        if self.dwell_s is not None:
            check_positive("dwell_s", self.dwell_s, source=source)
        elif self.cycles is not None and self.cycles < 1:
            raise PlanError(f"cycles = {self.cycles!r}: expected a whole number >= 1", source)
        check_positive("settle_s", self.settle_s, allow_zero=True, source=source)
        if self.order not in ("frequency", "level"):
            raise PlanError(f"order = {self.order!r}: expected 'frequency' or 'level'", source)
        return min(self.frequencies_hz)

    def segments(self):
        if self.order == "level":
            combos = [(f, a) for a in self.levels for f in self.frequencies_hz]
        else:
            combos = [(f, a) for f in self.frequencies_hz for a in self.levels]
        return [PlannedSegment(i, "sine", float(f), float(a), self.level_units, self.settle_s,
                               self.dwell_for(f), self.rest_s)
                for i, (f, a) in enumerate(combos)]


@plan_kind
@dataclass(kw_only=True)
class Sweep(PlanBase):
    """Logarithmic sine sweeps at several levels (the paper's Fig. 2)."""

    start_hz: float = 20.0
    stop_hz: float = 120.0
    octaves_per_minute: float = 2.0
    levels: list[float] = field(default_factory=list)
    direction: str = "up-down"

    kind = "sweep"

    def sweep_s(self) -> float:
        """Time of one sweep in one direction [s]."""
        return 60.0 * math.log2(self.stop_hz / self.start_hz) / self.octaves_per_minute

    def check_kind(self, source):
        fs = self.sample_rate_hz
        check_frequency("start_hz", self.start_hz, fs, source)
        check_frequency("stop_hz", self.stop_hz, fs, source)
        if not self.start_hz < self.stop_hz:
            raise PlanError(f"start_hz = {self.start_hz!r} must be below stop_hz = "
                            f"{self.stop_hz!r} (direction sets up or down)", source)
        r = self.octaves_per_minute
        if not (math.isfinite(r) and 0 < r <= 60):
            raise PlanError(f"octaves_per_minute = {r!r}: expected 0 < rate <= 60", source)
        if self.direction not in ("up", "down", "up-down"):
            raise PlanError(f"direction = {self.direction!r}: expected 'up', 'down' or "
                            f"'up-down'", source)
        return self.start_hz

    def segments(self):
        out: list[PlannedSegment] = []
        dirs = {"up": ["up"], "down": ["down"], "up-down": ["up", "down"]}[self.direction]
        for a in self.levels:
            for d in dirs:
                f0, f1 = (self.start_hz, self.stop_hz) if d == "up" else (self.stop_hz, self.start_hz)
                out.append(PlannedSegment(len(out), "sweep", float(f0), float(a), self.level_units,
                                          0.0, self.sweep_s(), self.rest_s, stop_hz=float(f1)))
        return out


@plan_kind
@dataclass(kw_only=True)
class Random(PlanBase):
    """Band-limited random excitation at several RMS levels (the paper's Table 4)."""

    band_hz: tuple[float, float] = (10.0, 400.0)
    levels_rms: list[float] = field(default_factory=list)
    duration_s: float = 20.0

    kind = "random"
    levels_key = "levels_rms"

    def check_kind(self, source):
        fs = self.sample_rate_hz
        lo, hi = self.band_hz
        check_frequency("band_hz[0]", lo, fs, source)
        check_frequency("band_hz[1]", hi, fs, source)
        if not lo < hi:
            raise PlanError(f"band_hz = [{lo!r}, {hi!r}]: expected low < high", source)
        check_positive("duration_s", self.duration_s, source=source)
        return lo

    def level_peak(self, level):
        peak = level * RANDOM_CREST_FACTOR
        return peak, f"{RANDOM_CREST_FACTOR:g} x RMS = {peak:g}"

    def displacement_peak(self, level, f_low):
        lo, hi = self.band_hz
        # Flat acceleration spectrum over [lo, hi]: x_rms^2 = a^2/(hi-lo) * int f^-4 df / (2 pi)^4
        x_rms = level / (2 * math.pi) ** 2 * math.sqrt((lo ** -3 - hi ** -3) / (3.0 * (hi - lo)))
        return RANDOM_CREST_FACTOR * x_rms, f"{RANDOM_CREST_FACTOR:g} x RMS displacement"

    def segments(self):
        return [PlannedSegment(i, "random", math.nan, float(a), self.level_units + "_rms", 0.0,
                               float(self.duration_s), self.rest_s,
                               band_hz=(float(self.band_hz[0]), float(self.band_hz[1])))
                for i, a in enumerate(self.levels_rms)]


#: any plan (every kind is a PlanBase)
Plan = PlanBase


@dataclass
class PlannedSegment:
    """One excitation of a plan, in the order it is run."""

    index: int
    kind: str                 # "sine", "sweep", "random" (segment kinds of the run file)
    frequency_hz: float       # sine frequency; sweep start; NaN for random
    level: float              # amplitude (peak), or RMS for random
    level_units: str          # "N", "m/s^2", "N_rms", "m/s^2_rms"
    settle_s: float           # drive on, not part of the recorded segment
    duration_s: float         # recorded
    rest_s: float             # drive off afterwards
    stop_hz: float = math.nan           # sweeps
    band_hz: tuple | None = None        # random


# ---------------------------------------------------------------- built-in plans

def _paper_levels_n(arm_length_m=0.1):
    # The paper's 8 levels: 0.8 .. 6 N*m of hinge moment, geometric, as tip force.
    return [round(0.8 * (6.0 / 0.8) ** (k / 7) / arm_length_m, 2) for k in range(8)]


def builtin_plan(name: str) -> Plan:
    """A fresh copy of a built-in plan (see :data:`BUILTIN`)."""
    if name == "stepped-sine":
        return SteppedSine(
            name="stepped-sine",
            description="the paper's dynamic test: 4 frequencies x 8 tip-force levels "
                        "(0.8-6 N*m about the hinge for a 0.1 m arm)",
            frequencies_hz=[5.0, 15.0, 30.0, 50.0], levels=_paper_levels_n(0.1),
            level_units="N", control_channel="force", dwell_s=2.0, settle_s=0.5, rest_s=0.5,
            sample_rate_hz=10240.0, arm_length_m=0.1)
    if name == "sweep":
        return Sweep(
            name="sweep",
            description="log sine sweep 20-120 Hz up then down at three levels (Fig. 2): "
                        "the resonance moves with level and direction",
            start_hz=20.0, stop_hz=120.0, octaves_per_minute=2.0, levels=[10.0, 20.0, 40.0],
            level_units="N", control_channel="force", direction="up-down", rest_s=1.0,
            sample_rate_hz=10240.0, arm_length_m=0.1)
    if name == "random":
        return Random(
            name="random",
            description="band-limited random 10-400 Hz at the input levels of Table 4 "
                        "(3.1, 50.7, 266 rad/s^2 at a 0.1 m arm)",
            band_hz=(10.0, 400.0), levels_rms=[0.31, 5.07, 26.6], level_units="m/s^2",
            control_channel="acceleration", duration_s=20.0, rest_s=1.0,
            sample_rate_hz=10240.0, arm_length_m=0.1)
    cls = plan_kinds().get(name)
    if cls is not None and hasattr(cls, "builtin"):
        return cls.builtin()
    raise PlanError(f"unknown plan {name!r}; built-in plans: {', '.join(builtin_names())}, "
                    f"or the path of a .toml plan file")


BUILTIN = ("stepped-sine", "sweep", "random")


def builtin_names() -> tuple[str, ...]:
    """The built-in plans: the three above, then every kind (a module of
    :mod:`rigctl.procedures`) whose plan class offers a ``builtin()`` plan
    under its kind's name, so that a new kind brings its own example plan."""
    return BUILTIN + tuple(k for k, cls in plan_kinds().items()
                           if k not in BUILTIN and hasattr(cls, "builtin"))


# ---------------------------------------------------------------- building from dicts

def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _number(key, value, *, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlanError(f"{key} = {value!r}: expected a number")
    if integer:
        if isinstance(value, float) and not value.is_integer():
            raise PlanError(f"{key} = {value!r}: expected a whole number")
        return int(value)
    return float(value)


def _number_list(key, value):
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)):
        raise PlanError(f"{key} = {value!r}: expected a list of numbers")
    return [_number(f"{key}[{i}]", v) for i, v in enumerate(value)]


def _text_value(key, value):
    if not isinstance(value, str):
        raise PlanError(f"{key} = {value!r}: expected a string")
    return value


def _coerce(cls, key, value, prefix=""):
    """Convert a TOML/override value for field ``key`` of ``cls``, as its
    annotation says."""
    full = prefix + key
    hint = typing.get_type_hints(cls)[key]
    args = typing.get_args(hint)
    if type(None) in args:                      # X | None
        if value is None:
            return None
        hint = next(a for a in args if a is not type(None))
    if hint is str:
        return _text_value(full, value)
    if hint == list[float]:
        return _number_list(full, value)
    if hint == tuple[float, float]:
        vals = _number_list(full, value)
        if len(vals) != 2:
            raise PlanError(f"{full} = {value!r}: expected [low, high] in Hz")
        return (vals[0], vals[1])
    return _number(full, value, integer=hint is int)


def _apply(plan, items: dict, source=None, *, from_file=True):
    """Set plan fields from a flat-or-nested dict; unknown keys are errors."""
    top = _fields(type(plan))
    if "dwell_s" in items and "cycles" in items and items["dwell_s"] is not None \
            and items["cycles"] is not None:
        raise PlanError(f"give one of dwell_s = {items['dwell_s']!r} and cycles = "
                        f"{items['cycles']!r}, not both", source)
    for key, value in items.items():
        if key in ("kind", "base"):
            continue
        if key in ("limits", "instruments"):
            if not isinstance(value, dict):
                raise PlanError(f"{key} = {value!r}: expected a table [{key}]", source)
            _apply_table(plan, key, value, source)
            continue
        if "." in key and not from_file:
            table, sub = key.split(".", 1)
            if table in ("limits", "instruments"):
                _apply_table(plan, table, {sub: value}, source)
                continue
        if key == "levels" and not from_file:
            key = plan.levels_key
        if key not in top:
            hint = _hint(plan, key)
            raise PlanError(f"unknown key {key!r} for a {plan.kind} plan{hint}", source)
        try:
            setattr(plan, key, _coerce(type(plan), key, value))
        except PlanError as exc:
            raise PlanError(str(exc), source) from None
        # The control channel follows the level units unless given with them.
        if key == "level_units" and "control_channel" not in items:
            plan.control_channel = ""
        # A dwell is a time or a number of cycles: setting one replaces the other.
        if key == "cycles" and value is not None and "dwell_s" in top:
            plan.dwell_s = None
        elif key == "dwell_s" and value is not None and "cycles" in top:
            plan.cycles = None


def _apply_table(plan, table, values, source):
    obj = getattr(plan, table)
    names = _fields(type(obj))
    for key, value in values.items():
        if key not in names:
            raise PlanError(f"unknown key '{table}.{key}'; [{table}] keys are "
                            f"{', '.join(names)}", source)
        try:
            setattr(obj, key, _coerce(type(obj), key, value, prefix=f"{table}."))
        except PlanError as exc:
            raise PlanError(str(exc), source) from None


def _hint(plan, key):
    names = [k for k in _fields(type(plan)) if k not in ("limits", "instruments")]
    for kind, cls in plan_kinds().items():
        if cls is not type(plan) and key in _fields(cls):
            return f" (it is a {kind} key); {plan.kind} keys are {', '.join(names)}"
    return f"; {plan.kind} keys are {', '.join(names)}, and the tables [limits], [instruments]"


def plan_from_dict(d: dict, source=None) -> Plan:
    """A plan (not yet validated) from a dict like a TOML file's."""
    if not isinstance(d, dict):
        raise PlanError(f"a plan must be a table of keys, got {type(d).__name__}", source)
    base = d.get("base")
    kind = d.get("kind")
    if base is not None:
        if not isinstance(base, str) or base not in builtin_names():
            raise PlanError(f"base = {base!r}: expected one of {', '.join(builtin_names())}",
                            source)
        plan = builtin_plan(base)
        if kind is not None and kind != plan.kind:
            raise PlanError(f"kind = {kind!r} contradicts base = {base!r} (a {plan.kind} plan)", source)
    else:
        kinds = plan_kinds()
        if kind is None:
            raise PlanError(f"missing key 'kind': expected one of {', '.join(kinds)} "
                            f"(or 'base' naming a built-in plan)", source)
        if not isinstance(kind, str) or kind not in kinds:
            raise PlanError(f"kind = {kind!r}: expected one of {', '.join(kinds)}", source)
        plan = kinds[kind]()
        if source:
            plan.name = Path(str(source)).stem
    _apply(plan, d, source)
    return plan


def load_plan(name_or_path, overrides: dict | None = None, *, simulated: bool = False) -> Plan:
    """A validated plan from a built-in name or a TOML file, with overrides.

    Raises :class:`PlanError` (one line) for anything that must not be run.
    ``simulated`` waives the instrument addresses.
    """
    src = str(name_or_path)
    source = None
    if src in builtin_names():
        plan = builtin_plan(src)
    else:
        path = Path(src)
        if path.suffix.lower() != ".toml" and not path.exists():
            raise PlanError(f"unknown plan {src!r}; built-in plans: {', '.join(builtin_names())}, "
                            f"or the path of a .toml plan file")
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise PlanError("plan file not found", source) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise PlanError(f"cannot read the plan file ({exc})", source) from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise PlanError(f"not valid TOML: {exc}", source) from None
        plan = plan_from_dict(data, source)
    if overrides:
        clean = {k: v for k, v in overrides.items() if v is not None}
        _apply(plan, clean, "override" if source is None else f"{source} (override)",
               from_file=False)
    _validate(plan, simulated=simulated, source=source)
    return plan


# ---------------------------------------------------------------- validation

def check_positive(key, value, *, allow_zero=False, source=None):
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise PlanError(f"{key} = {value!r}: expected a finite number {'>= 0' if allow_zero else '> 0'}",
                        source)


def check_frequency(key, f, fs, source):
    fmax = NYQUIST_FRACTION * fs
    if not (math.isfinite(f) and 0 < f <= fmax):
        raise PlanError(f"{key} = {f!r} Hz: expected 0 < f <= {fmax:g} Hz "
                        f"({NYQUIST_FRACTION} x sample_rate_hz {fs:g})", source)


def _validate(plan, *, simulated=False, source=None):
    if not isinstance(plan, PlanBase):
        raise PlanError(f"not a plan: {type(plan).__name__}", source)
    fs = plan.sample_rate_hz
    if not (math.isfinite(fs) and 0 < fs <= MAX_SAMPLE_RATE_HZ):
        raise PlanError(f"sample_rate_hz = {fs!r}: expected 0 < rate <= {MAX_SAMPLE_RATE_HZ:g} Hz", source)
    check_positive("arm_length_m", plan.arm_length_m, source=source)
    check_positive("rest_s", plan.rest_s, allow_zero=True, source=source)
    units = _UNIT_ALIASES.get(plan.level_units.strip().lower(), plan.level_units)
    if units not in LEVEL_UNITS:
        raise PlanError(f"level_units = {plan.level_units!r}: expected 'N' (tip force) or "
                        f"'m/s^2' (tip acceleration)", source)
    plan.level_units = units
    want = LEVEL_UNITS[units]
    if not plan.control_channel:
        plan.control_channel = want
    elif plan.control_channel != want:
        raise PlanError(f"control_channel = {plan.control_channel!r} does not measure "
                        f"level_units {units!r}: expected {want!r}", source)
    lim = plan.limits
    for f in dataclasses.fields(Limits):
        check_positive(f"limits.{f.name}", getattr(lim, f.name), source=source)

    f_low = plan.check_kind(source)
    key = plan.levels_key
    levels = getattr(plan, key)
    if not levels:
        raise PlanError(f"{key} is empty: expected at least one level", source)
    for i, a in enumerate(levels):
        check_positive(f"{key}[{i}]", a, source=source)
        _check_level(plan, f"{key}[{i}]", a, units, f_low, source)

    if not simulated:
        missing = [k for k in Instruments.REQUIRED if not getattr(plan.instruments, k).strip()]
        if missing:
            raise PlanError(f"instruments.{missing[0]} is not set: expected its address "
                            f"(e.g. 'TCPIP0::host::5025::SOCKET' or '/dev/ttyUSB0') in "
                            f"[instruments], or run simulated", source)


def _check_level(plan, key, a, units, f_low, source):
    lim = plan.limits
    peak, what = plan.level_peak(a)
    if units == "N":
        if peak > lim.force_n:
            raise PlanError(f"{key} = {a:g} N: peak force {what} N exceeds limits.force_n = "
                            f"{lim.force_n:g} N", source)
        return
    if peak > lim.peak_acceleration_m_s2:
        raise PlanError(f"{key} = {a:g} m/s^2: peak acceleration {what} m/s^2 exceeds "
                        f"limits.peak_acceleration_m_s2 = {lim.peak_acceleration_m_s2:g}", source)
    x_peak, how = plan.displacement_peak(a, f_low)
    if x_peak > lim.stroke_m:
        raise PlanError(f"{key} = {a:g} m/s^2 at {f_low:g} Hz means a {how} of {x_peak * 1e3:.3g} mm, "
                        f"beyond limits.stroke_m = {lim.stroke_m * 1e3:g} mm", source)


# ---------------------------------------------------------------- command-line options

def _float_list(text):
    import argparse

    try:
        return [float(v) for v in str(text).replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def add_plan_arguments(p) -> None:
    """Options that override plan keys (for ``rigctl run`` and friends)."""
    g = p.add_argument_group("plan overrides")
    g.add_argument("--frequencies", type=_float_list, metavar="F1,F2,..",
                   help="stepped-sine frequencies [Hz]")
    g.add_argument("--levels", type=_float_list, metavar="A1,A2,..",
                   help="levels in the plan's level_units (RMS for random)")
    g.add_argument("--level-units", choices=sorted(LEVEL_UNITS), help="units of the levels")
    g.add_argument("--dwell", type=float, metavar="S", help="stepped-sine dwell per level [s]")
    g.add_argument("--cycles", type=int, metavar="N", help="stepped-sine cycles per dwell")
    g.add_argument("--settle", type=float, metavar="S", help="settle time before each dwell [s]")
    g.add_argument("--rest", type=float, metavar="S", help="rest after each segment [s]")
    g.add_argument("--duration", type=float, metavar="S", help="random: duration per level [s]")
    g.add_argument("--sample-rate", type=float, metavar="HZ", help="sample rate [Hz]")
    g.add_argument("--sweep-rate", type=float, metavar="OCT_PER_MIN", help="sweep rate [octaves/min]")
    g.add_argument("--band", type=_float_list, metavar="LO,HI", help="random band [Hz]")
    g.add_argument("--instrument", action="append", default=None, metavar="NAME=ADDRESS",
                   help="instrument address, e.g. generator=TCPIP0::10.0.0.5::5025::SOCKET "
                        "(repeatable; names: generator, digitizer, amplifier, laser)")


def overrides_from_args(args) -> dict:
    """The overrides dict of :func:`load_plan` from :func:`add_plan_arguments` options."""
    o = {
        "frequencies_hz": getattr(args, "frequencies", None),
        "levels": getattr(args, "levels", None),
        "level_units": getattr(args, "level_units", None),
        "settle_s": getattr(args, "settle", None),
        "rest_s": getattr(args, "rest", None),
        "duration_s": getattr(args, "duration", None),
        "sample_rate_hz": getattr(args, "sample_rate", None),
        "octaves_per_minute": getattr(args, "sweep_rate", None),
        "band_hz": getattr(args, "band", None),
        "dwell_s": getattr(args, "dwell", None),
        "cycles": getattr(args, "cycles", None),
    }
    out = {k: v for k, v in o.items() if v is not None}
    for item in getattr(args, "instrument", None) or []:
        name, sep, address = str(item).partition("=")
        if not sep or not name.strip() or not address.strip():
            raise PlanError(f"--instrument {item!r}: expected NAME=ADDRESS, e.g. "
                            f"amplifier=/dev/ttyUSB0")
        out[f"instruments.{name.strip()}"] = address.strip()
    return out
