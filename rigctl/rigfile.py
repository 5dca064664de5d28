"""The rig file (TOML): one description of a real rig, read by ``rigctl check|run|sim --rig``.

What it holds – each instrument's driver (by registry name,
:mod:`rigctl.drivers.registry`), address and VISA library; the generator's
output load; every sensor's digitizer input and calibration sheet (model,
serial number, sensitivity with its unit, calibration date, IEPE excitation
current); the arm length; the rig's limits.  ``rigctl rig-template`` writes
:data:`TEMPLATE`, which documents every key; its sensors are the built-in
calibration table (:data:`rigctl.rig_setup.DEFAULT_SENSORS` is parsed from
it).

Parsing is strict: an unknown key, a wrong type or an unknown unit is a
:class:`RigFileError` whose message is one line naming the file, the key and
what was expected.

How the rig file combines with the rest (decided here, the issue is silent):

* addresses: ``--instrument NAME=ADDRESS`` > the rig file > the plan's
  ``[instruments]`` (ignored when a rig file is given); with ``--sim`` the
  simulated instruments' addresses, the rig file's drivers;
* ``arm_length_m`` replaces the plan's; each ``[limits]`` key gives the
  smaller of the rig's and the plan's value (a plan can be stricter than the
  rig, never laxer), and the plan is checked again against the result;
* with ``--sim`` the simulated rig follows the rig file: its sensors'
  sensitivities, the arm length, a manual amplifier's gain (enabled at
  power-up, as an amplifier without remote control is); ``--sim-config``
  keys win over it (so a mis-calibrated sensor can still be simulated).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass, field
from decimal import Decimal
from typing import Any

import tomllib

__all__ = ["RigFileError", "SensorCal", "InstrumentEntry", "RigFile", "TEMPLATE",
           "parse_rig_file", "parse_rig_text", "template_rig", "add_rig_arguments",
           "sensitivity_in_si", "SENSOR_QUANTITIES", "ROLES"]

ROLES = ("generator", "digitizer", "amplifier", "laser")
REQUIRED_ROLES = ("generator", "digitizer", "amplifier")

#: sensor name (the engine's channel label) -> (quantity, SI unit)
SENSOR_QUANTITIES = {
    "force": ("force", "N"),
    "displacement": ("displacement", "m"),
    "acceleration": ("acceleration", "m/s^2"),
    "drive": ("voltage", "V"),
    "current": ("current", "A"),
}

G0 = 9.80665
#: sheet voltage unit -> how many of it make a volt (divisors keep 1.0197 mV exact)
_PER_VOLT = {"V": 1.0, "mV": 1e3, "uV": 1e6, "µV": 1e6}
#: per SI unit: the units a calibration sheet may give, in SI units
_PER = {
    "N": {"N": 1.0, "kN": 1e3, "lbf": 4.4482216152605},
    "m/s^2": {"m/s^2": 1.0, "m/s²": 1.0, "(m/s^2)": 1.0, "(m/s²)": 1.0, "g": G0},
    "m": {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6},
    "V": {"V": 1.0},
    "A": {"A": 1.0, "mA": 1e-3},
}


class RigFileError(ValueError):
    """A rig-file problem: one line naming the file, the key and what was expected."""


@dataclass
class SensorCal:
    """One sensor on one digitizer input: what converts its volts to SI."""

    label: str
    quantity: str
    units: str
    sensitivity: float          # V per SI unit
    coupling: str = "DC"
    iepe: bool = False
    latency_s: float = 0.0
    range_v: float = 10.0
    noise_limit: float = math.inf   # largest acceptable noise std at rest [units]
    channel: int = 0                # digitizer input (0: found by the input's label)
    model: str = ""
    serial: str = ""
    calibration_date: str = ""      # ISO date of the calibration sheet
    sheet_sensitivity: str = ""     # as on the sheet, e.g. "10.2 mV/g"
    iepe_current_ma: float = 0.0    # excitation current; 0 when not IEPE

    @property
    def sensitivity_units(self) -> str:
        return f"V/{self.units}"

    def as_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class InstrumentEntry:
    """One instrument of the rig file."""

    role: str
    driver: str
    address: str = ""
    visa_library: str = "@py"
    timeout_s: float | None = None
    #: generator: output load [ohm] (math.inf: high impedance)
    load_ohm: float | None = None
    #: manual amplifier: the gain the operator sets [V/V], model and serial
    gain_v_per_v: float | None = None
    model: str = ""
    serial: str = ""

    def as_json(self) -> dict:
        d = dataclasses.asdict(self)
        if d["load_ohm"] is not None and math.isinf(d["load_ohm"]):
            d["load_ohm"] = "INF"
        return {k: v for k, v in d.items() if v not in (None, "")}


@dataclass
class RigFile:
    path: str
    arm_length_m: float
    instruments: dict[str, InstrumentEntry]
    sensors: dict[str, SensorCal]
    limits: dict[str, float] = field(default_factory=dict)
    name: str = ""
    description: str = ""
    text: str = ""

    @property
    def manual_amplifier(self) -> bool:
        amp = self.instruments.get("amplifier")
        return amp is not None and amp.driver == "manual"

    def as_json(self) -> dict:
        """What the run file stores (``instruments`` JSON, key ``rig``)."""
        return {"path": self.path, "name": self.name, "description": self.description,
                "arm_length_m": self.arm_length_m, "limits": dict(self.limits),
                "instruments": {k: v.as_json() for k, v in self.instruments.items()},
                "sensors": {k: v.as_json() for k, v in self.sensors.items()},
                "text": self.text}


# ---------------------------------------------------------------------------
# the template (also the built-in calibration table)
# ---------------------------------------------------------------------------

TEMPLATE = '''\
# finrig rig file: the rig as it is wired, read by rigctl check|run|sim --rig FILE.
# Every key is listed; unknown keys are refused. Units are in the key names.

name = "fin hinge rig"           # free text
description = ""
arm_length_m = 0.1               # force sensor / laser spot to the hinge axis [m], > 0

# The rig's own limits (SI). A run uses the smaller of these and its plan's.
[limits]
peak_acceleration_m_s2 = 600.0   # tip acceleration
stroke_m = 0.010                 # +- tip displacement (laser range, shaker stroke)
force_n = 100.0                  # tip force (force link, shaker rating)
drive_voltage_v = 10.0           # generator output amplitude
amplifier_current_a = 10.0       # amplifier output current (peak)

# Instruments: driver = a name in the driver registry (rigctl.drivers, extended by
# packages through the "rigctl.drivers" entry point group); address = VISA resource
# or serial port; visa_library = "@py" (pyvisa-py, the default) or "@ivi" (the
# system's NI-VISA / Keysight IO Libraries) or the path of a VISA library;
# timeout_s = reply timeout [s] (optional).
[generator]
driver = "keysight-33500b"
address = "TCPIP0::192.168.0.10::5025::SOCKET"
visa_library = "@py"
load = "INF"                     # output load: "INF" (high-impedance amplifier input) or 50 [ohm]

[digitizer]
driver = "rigctl-digitizer"
address = "TCPIP0::192.168.0.11::5025::SOCKET"
visa_library = "@py"

[amplifier]
driver = "rigctl-amplifier"      # or "manual": no remote control (then gain_v_per_v,
address = "/dev/ttyUSB0"         # model, serial; no address: the operator sets the gain
                                 # and every shutdown is the generator's output off)

[laser]                          # optional
driver = "rigctl-laser"
address = "/dev/ttyUSB1"

# Sensors: one table per signal (force, displacement, acceleration, drive, current),
# from the calibration sheet. channel = digitizer input (1-based); sensitivity with
# sensitivity_unit "<V|mV|uV>/<unit>" (force: N, kN, lbf; acceleration: g, m/s^2;
# displacement: m, mm, um; drive: V; current: A, mA); iepe_current_ma > 0 switches
# the input's IEPE supply on (AC coupling); range_v = input range [+-V];
# latency_s = sensor delay the run takes out; noise_limit = largest noise at rest
# [SI units] rigctl check accepts.
[sensors.force]
channel = 1
model = "PCB 208C03"
serial = "LW12345"
sensitivity = 22.5
sensitivity_unit = "mV/N"
calibration_date = 2024-01-15
iepe_current_ma = 4.0
coupling = "AC"
range_v = 5.0
noise_limit = 0.05

[sensors.displacement]
channel = 2
model = "Keyence LK-G152"
serial = "K0001"
sensitivity = 1.0
sensitivity_unit = "V/mm"
calibration_date = 2024-01-15
coupling = "DC"
range_v = 10.0
latency_s = 0.0002
noise_limit = 20e-6

[sensors.acceleration]
channel = 3
model = "PCB 352C23"
serial = "LW67890"
sensitivity = 1.0197
sensitivity_unit = "mV/(m/s^2)"
calibration_date = 2024-01-15
iepe_current_ma = 4.0
coupling = "AC"
range_v = 5.0
noise_limit = 0.5

[sensors.drive]                  # generator output monitor
channel = 4
sensitivity = 1.0
sensitivity_unit = "V/V"
range_v = 10.0
noise_limit = 0.01

[sensors.current]                # amplifier current monitor
channel = 5
sensitivity = 0.1
sensitivity_unit = "V/A"
range_v = 10.0
noise_limit = 0.05
'''


# ---------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------

class _Reader:
    """Typed access to one table; every failure names the file and the key."""

    def __init__(self, where: str, table: dict, prefix: str):
        self.where = where
        self.table = table
        self.prefix = prefix
        self.used: set[str] = set()

    def fail(self, key: str, expected: str, value: Any = dataclasses.MISSING):
        got = "" if value is dataclasses.MISSING else f", got {value!r}"
        raise RigFileError(f"{self.where}: {self.prefix}{key}: expected {expected}{got}")

    def _get(self, key: str, required: bool):
        self.used.add(key)
        if key not in self.table:
            if required:
                raise RigFileError(f"{self.where}: {self.prefix}{key} is missing")
            return dataclasses.MISSING
        return self.table[key]

    def number(self, key, default=None, *, required=False, positive=False,
               nonnegative=False, nonzero=False):
        v = self._get(key, required)
        if v is dataclasses.MISSING:
            return default
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, "a number", v)
        v = float(v)
        if positive and not v > 0:
            self.fail(key, "a number > 0", v)
        if nonnegative and v < 0:
            self.fail(key, "a number >= 0", v)
        if nonzero and v == 0:
            self.fail(key, "a non-zero number", v)
        return v

    def integer(self, key, default=None, *, required=False, minimum=None):
        v = self._get(key, required)
        if v is dataclasses.MISSING:
            return default
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, "an integer", v)
        if minimum is not None and v < minimum:
            self.fail(key, f"an integer >= {minimum}", v)
        return int(v)

    def text(self, key, default="", *, required=False, choices=None):
        v = self._get(key, required)
        if v is dataclasses.MISSING:
            return default
        if not isinstance(v, str):
            self.fail(key, "a string", v)
        if choices is not None and v not in choices:
            self.fail(key, "one of " + ", ".join(repr(c) for c in choices), v)
        return v

    def date(self, key):
        v = self._get(key, False)
        if v is dataclasses.MISSING:
            return ""
        if isinstance(v, _dt.date) and not isinstance(v, _dt.datetime):
            return v.isoformat()
        if isinstance(v, str):
            try:
                return _dt.date.fromisoformat(v).isoformat()
            except ValueError:
                pass
        self.fail(key, "a date YYYY-MM-DD", v)

    def table_of(self, key, *, required=False) -> dict | None:
        if required and key not in self.table:
            raise RigFileError(f"{self.where}: [{self.prefix}{key}] is missing: expected a "
                               f"table (rigctl rig-template shows one)")
        v = self._get(key, required)
        if v is dataclasses.MISSING:
            return None
        if not isinstance(v, dict):
            self.fail(key, "a table", v)
        return v

    def only(self, keys) -> None:
        """Refuse a key not in ``keys`` (before anything else: a typo is named as
        such, not as the key it misspells being missing)."""
        for key in self.table:
            if key not in keys:
                raise RigFileError(f"{self.where}: unknown key {self.prefix}{key}; "
                                   f"expected one of {', '.join(keys)}")


def sensitivity_in_si(value: float, unit: str, si_unit: str) -> float:
    """``value`` in ``unit`` (e.g. 10, "mV/g") as V per ``si_unit``; ValueError if
    the unit is not a voltage per a unit of that quantity."""
    num, sep, den = unit.strip().partition("/")
    if not sep or num.strip() not in _PER_VOLT or den.strip() not in _PER[si_unit]:
        raise ValueError(unit)
    # in decimal: the sheet's "1.0197 mV/(m/s^2)" is exactly the float 1.0197e-3
    d = Decimal(repr(float(value))) / (Decimal(repr(_PER_VOLT[num.strip()]))
                                       * Decimal(repr(_PER[si_unit][den.strip()])))
    return float(d)


def _unit_choices(si_unit: str) -> str:
    dens = [d for d in _PER[si_unit] if not d.startswith("(") and d.isascii()]
    return f"<V|mV|uV>/<{'|'.join(dens)}>"


_SENSOR_KEYS = ("channel", "model", "serial", "sensitivity", "sensitivity_unit",
                "calibration_date", "iepe_current_ma", "coupling", "range_v", "latency_s",
                "noise_limit")
_INSTRUMENT_KEYS = ("driver", "address", "visa_library", "timeout_s")
_MANUAL_KEYS = ("gain_v_per_v", "model", "serial")


def _limits_fields() -> tuple[str, ...]:
    from .plans import Limits
    return tuple(f.name for f in dataclasses.fields(Limits))


def _parse_sensor(where: str, label: str, table: Any, channels: dict[int, str]) -> SensorCal:
    if label not in SENSOR_QUANTITIES:
        raise RigFileError(f"{where}: unknown sensor [sensors.{label}]; expected one of "
                           + ", ".join(SENSOR_QUANTITIES))
    if not isinstance(table, dict):
        raise RigFileError(f"{where}: sensors.{label}: expected a table, got {table!r}")
    r = _Reader(where, table, f"sensors.{label}.")
    r.only(_SENSOR_KEYS)
    quantity, si = SENSOR_QUANTITIES[label]
    channel = r.integer("channel", required=True, minimum=1)
    if channel in channels:
        r.fail("channel", f"an input no other sensor is on (sensors.{channels[channel]} "
                          f"has {channel})", channel)
    channels[channel] = label
    value = r.number("sensitivity", required=True, nonzero=True)
    unit = r.text("sensitivity_unit", required=True)
    try:
        sens = sensitivity_in_si(value, unit, si)
    except ValueError:
        r.fail("sensitivity_unit", f"volts per unit of {quantity}: {_unit_choices(si)}", unit)
    iepe_ma = r.number("iepe_current_ma", 0.0, nonnegative=True)
    if iepe_ma > 30.0:
        r.fail("iepe_current_ma", "an IEPE excitation of 0 .. 30 mA", iepe_ma)
    coupling = r.text("coupling", "AC" if iepe_ma > 0 else "DC", choices=("AC", "DC"))
    if iepe_ma > 0 and coupling != "AC":
        r.fail("coupling", "\"AC\" for an IEPE sensor (iepe_current_ma > 0)", coupling)
    cal = SensorCal(label=label, quantity=quantity, units=si, sensitivity=sens,
                    coupling=coupling, iepe=iepe_ma > 0,
                    latency_s=r.number("latency_s", 0.0, nonnegative=True),
                    range_v=r.number("range_v", 10.0, positive=True),
                    noise_limit=r.number("noise_limit", math.inf, positive=True),
                    channel=channel, model=r.text("model"), serial=r.text("serial"),
                    calibration_date=r.date("calibration_date"),
                    sheet_sensitivity=f"{value:g} {unit}", iepe_current_ma=iepe_ma)
    return cal


def _parse_instrument(where: str, role: str, table: Any) -> InstrumentEntry:
    from .drivers.generator import parse_load
    from .drivers.registry import DEFAULT_DRIVERS, known_drivers, role_of

    if not isinstance(table, dict):
        raise RigFileError(f"{where}: {role}: expected a table, got {table!r}")
    r = _Reader(where, table, f"{role}.")
    driver = r.text("driver", DEFAULT_DRIVERS[role])
    r.only(_INSTRUMENT_KEYS + (("load",) if role == "generator" else ())
           + (_MANUAL_KEYS if driver == "manual" else ()))
    names = known_drivers(role)
    if driver not in names:
        r.fail("driver", f"a {role} driver: " + ", ".join(sorted(names)), driver)
    other = role_of(driver)
    if other is not None and other != role:
        r.fail("driver", f"a {role} driver (this one is a {other})", driver)
    e = InstrumentEntry(role=role, driver=driver, address=r.text("address"),
                        visa_library=r.text("visa_library", "@py"),
                        timeout_s=r.number("timeout_s", None, positive=True))
    if role == "generator":
        raw = r._get("load", False)
        if raw is dataclasses.MISSING:
            e.load_ohm = math.inf
        else:
            try:
                e.load_ohm = parse_load(raw)
            except (TypeError, ValueError):
                r.fail("load", "\"INF\" or a load in ohm (50)", raw)
    if driver == "manual":
        e.gain_v_per_v = r.number("gain_v_per_v", required=True, positive=True)
        e.model = r.text("model")
        e.serial = r.text("serial")
        if e.address:
            r.fail("address", "none for a manual amplifier (it has no remote control)",
                   e.address)
    return e


def parse_rig_text(text: str, where: str = "rig file") -> RigFile:
    """Parse rig-file TOML text (:class:`RigFileError` on any problem)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"{where}: not valid TOML: {exc}") from None
    r = _Reader(where, data, "")
    r.only(("name", "description", "arm_length_m", "limits") + ROLES + ("sensors",))
    name = r.text("name")
    description = r.text("description")
    arm = r.number("arm_length_m", required=True, positive=True)
    limits: dict[str, float] = {}
    lt = r.table_of("limits")
    if lt is not None:
        lr = _Reader(where, lt, "limits.")
        lr.only(_limits_fields())
        for key in _limits_fields():
            v = lr.number(key, None, positive=True)
            if v is not None:
                limits[key] = v
    instruments = {}
    for role in ROLES:
        t = r.table_of(role, required=role in REQUIRED_ROLES)
        if t is not None:
            instruments[role] = _parse_instrument(where, role, t)
    st = r.table_of("sensors", required=True)
    assert st is not None
    if not st:
        r.fail("sensors", "at least one [sensors.<name>] table")
    channels: dict[int, str] = {}
    sensors = {label: _parse_sensor(where, label, t, channels) for label, t in st.items()}
    return RigFile(path=where, arm_length_m=arm, instruments=instruments, sensors=sensors,
                   limits=limits, name=name, description=description, text=text)


def parse_rig_file(path) -> RigFile:
    """Read and parse a rig file (:class:`RigFileError` names a bad key)."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise RigFileError(f"{path}: cannot read the rig file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise RigFileError(f"{path}: not UTF-8 text") from None
    return parse_rig_text(text, str(path))


_template_cache: RigFile | None = None


def template_rig() -> RigFile:
    """The template's rig (the defaults when no rig file is given); a fresh copy."""
    global _template_cache
    if _template_cache is None:
        _template_cache = parse_rig_text(TEMPLATE, "rig-template")
    return dataclasses.replace(
        _template_cache,
        instruments={k: dataclasses.replace(v) for k, v in _template_cache.instruments.items()},
        sensors={k: dataclasses.replace(v) for k, v in _template_cache.sensors.items()},
        limits=dict(_template_cache.limits))


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------

def add_rig_arguments(p, *, run_options: bool = True) -> None:
    """``--rig`` (and, for run and check, ``--yes`` and ``--record-transcripts``)."""
    p.add_argument("--rig", metavar="RIG.toml",
                   help="rig file: instruments, drivers, sensors and their calibration, arm "
                        "length, limits (rigctl rig-template writes an example)")
    if run_options:
        p.add_argument("--yes", action="store_true",
                       help="unattended: do not ask the operator to confirm a manual "
                            "amplifier's gain (the run file says it was not confirmed); "
                            "impact plans: no prompt per point (prompt = 'none')")
        p.add_argument("--record-transcripts", metavar="DIR",
                       help="record every instrument's session as JSON lines "
                            "(DIR/<instrument>.jsonl; rigctl.drivers.transcript)")


def load_rig_arg(args) -> RigFile | None:
    """The ``--rig`` file of ``args`` (None without one); a bad file is a UsageError."""
    path = getattr(args, "rig", None)
    if not path:
        return None
    from .errors import UsageError
    try:
        return parse_rig_file(path)
    except RigFileError as exc:
        raise UsageError(str(exc)) from None
