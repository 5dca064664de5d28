"""Drivers by name: the built-in table merged with the ``rigctl.drivers`` entry points.

A rig file names each instrument's driver (``driver = "keysight-33500b"``).
The names resolve here: first the built-in drivers (:data:`BUILTIN`, a
table in this module), then every entry point of the group
``rigctl.drivers`` that an installed package declares, e.g. in its
``pyproject.toml``::

    [project.entry-points."rigctl.drivers"]
    my-laser = "mypkg.laser:MyLaser"

so a user's own driver is used without editing the product.  Built-in names
are reserved: an entry point with one of them is ignored (a package cannot
silently replace a product driver).

A driver is a class with ``open(address, *, timeout_s, **options)`` returning
a connected instance that has the interface of its role (generator:
:class:`~rigctl.drivers.generator.FunctionGenerator`'s methods; amplifier:
:class:`~rigctl.drivers.amplifier.PowerAmplifier`; ...).  Optional class
attributes: ``ROLE`` (``"generator"``, ``"digitizer"``, ``"amplifier"``,
``"laser"``: a rig file that puts it elsewhere is refused) and
``TRANSPORT = "visa"`` (its ``open`` takes ``resource_manager=``, and the rig
file's ``visa_library`` applies to it).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import threading
from dataclasses import dataclass
from typing import Any

GROUP = "rigctl.drivers"


@dataclass(frozen=True)
class DriverInfo:
    name: str
    target: str               # "module:attribute"
    role: str | None          # None: not declared (an entry point, before loading)
    transport: str | None     # "visa", "serial", ... (None: not declared)
    origin: str               # "built-in" or the distribution that declares it


#: name -> (role, "module:Class", transport)
BUILTIN: dict[str, tuple[str, str, str]] = {
    "keysight-33500b": ("generator", "rigctl.drivers.generator:FunctionGenerator", "visa"),
    "rigctl-digitizer": ("digitizer", "rigctl.drivers.digitizer:Digitizer", "visa"),
    "rigctl-amplifier": ("amplifier", "rigctl.drivers.amplifier:AsciiPowerAmplifier", "serial"),
    "manual": ("amplifier", "rigctl.drivers.amplifier:ManualAmplifier", "none"),
    "rigctl-laser": ("laser", "rigctl.drivers.laser:LaserHead", "serial"),
    "keysight-daq": ("digitizer", "rigctl.drivers.keysight_daq:KeysightDaq", "visa"),
    "nidaqmx": ("digitizer", "rigctl.drivers.nidaq:NiDaq", "nidaqmx"),
    "keyence-lkg": ("laser", "rigctl.drivers.keyence_lkg:KeyenceLkg", "serial"),
    "polytec-ofv": ("laser", "rigctl.drivers.polytec_ofv:PolytecOfv", "serial"),
}

#: the driver of each role when the rig file (or no rig file) names none
DEFAULT_DRIVERS = {"generator": "keysight-33500b", "digitizer": "rigctl-digitizer",
                   "amplifier": "rigctl-amplifier", "laser": "rigctl-laser"}


class DriverError(LookupError):
    """A driver name that does not resolve, or a driver that cannot be loaded."""


def _entry_points() -> list:
    return list(importlib.metadata.entry_points(group=GROUP))


def drivers() -> dict[str, DriverInfo]:
    """Every driver name: the built-in ones, then the entry points (read now, so a
    package installed since, or a ``*.dist-info`` put on ``sys.path``, is seen)."""
    out = {name: DriverInfo(name, target, role, transport, "built-in")
           for name, (role, target, transport) in BUILTIN.items()}
    for ep in _entry_points():
        if ep.name in out:
            continue
        dist = getattr(getattr(ep, "dist", None), "name", None) or "an installed package"
        out[ep.name] = DriverInfo(ep.name, ep.value, None, None, str(dist))
    return out


def known_drivers(role: str) -> list[str]:
    """Names usable for ``role`` (entry points of undeclared role included)."""
    return [n for n, d in drivers().items() if d.role in (None, role)]


def role_of(name: str) -> str | None:
    d = drivers().get(name)
    return d.role if d is not None else None


_cache: dict[str, Any] = {}
_cache_lock = threading.Lock()


def load_driver(name: str, role: str | None = None) -> tuple[Any, DriverInfo]:
    """(driver class, info) for ``name``; :class:`DriverError` if unknown or broken."""
    info = drivers().get(name)
    if info is None:
        raise DriverError(f"unknown driver {name!r}; known: {', '.join(sorted(drivers()))}")
    with _cache_lock:
        cls = _cache.get(info.target)
    if cls is None:
        module, _, attr = info.target.partition(":")
        obj: Any
        try:
            obj = importlib.import_module(module)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except Exception as exc:
            raise DriverError(f"driver {name!r} ({info.target}, from {info.origin}) cannot "
                              f"be loaded: {type(exc).__name__}: {exc}") from None
        if not callable(getattr(obj, "open", None)):
            raise DriverError(f"driver {name!r} ({info.target}) has no open(address, ...)")
        cls = obj
        with _cache_lock:
            _cache[info.target] = cls
    declared = getattr(cls, "ROLE", None) or info.role
    if role is not None and declared is not None and declared != role:
        raise DriverError(f"driver {name!r} is a {declared} driver, not a {role} driver")
    transport = info.transport or getattr(cls, "TRANSPORT", None)
    return cls, DriverInfo(info.name, info.target, declared, transport, info.origin)


_rms: dict[str, object] = {}
_rm_lock = threading.Lock()


def resource_manager(library: str):
    """The pyvisa ResourceManager of a VISA library: ``"@py"`` (pyvisa-py, shared with
    :func:`rigctl.drivers.adapters.default_resource_manager`), ``"@ivi"`` or ``""``
    (the system's NI-VISA / Keysight IO Libraries), or a library path."""
    lib = str(library).strip()
    if lib in ("@py", "py"):
        from .adapters import default_resource_manager
        return default_resource_manager()
    with _rm_lock:
        rm = _rms.get(lib)
        if rm is None:
            import pyvisa
            try:
                rm = pyvisa.ResourceManager(lib)
            except Exception as exc:
                raise DriverError(f"VISA library {lib or '(system default)'!r} cannot be "
                                  f"loaded: {exc}") from None
            _rms[lib] = rm
        return rm
