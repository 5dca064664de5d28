"""Units of recorded columns and their conversion to SI.

A column is named by what it measures (``force``, ``velocity``, ...); its unit
decides the quantity it becomes where one column name covers two: a
``velocity`` column in rad/s is an ``angular_velocity`` channel.

Spelling rules:

* Column names are case-insensitive (``Force`` = ``force``).
* Units are case-sensitive, because prefixes are: ``mN`` is a millinewton and
  ``MN`` would be a meganewton, ``m`` is a metre.  The only case variants
  accepted are ones that cannot mean anything else here: ``KN`` (kN), ``G``
  (g), ``LBF`` and ``Lbf`` (lbf), ``RAD``, ``DEG``, ``Deg``.
* Separators in products are free: ``N*m``, ``N·m``, ``N.m``, ``N m`` and
  ``Nm`` are the same unit; micro may be written ``u``, ``µ`` or ``μ``;
  squares ``^2``, ``²`` or ``2`` (``m/s^2``, ``m/s²``, ``m/s2``); degrees
  ``deg`` or ``°``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import RecordingError

G0 = 9.80665          # standard gravity [m/s^2], the definition of the unit g
INCH = 0.0254         # [m]
LBF = 4.4482216152605  # [N], pound-force
DEG = math.pi / 180.0

# column name -> {canonical unit: (channel quantity, factor to SI)}
_TABLE: dict[str, dict[str, tuple[str, float]]] = {
    "time": {"s": ("time", 1.0), "ms": ("time", 1e-3), "us": ("time", 1e-6)},
    "force": {
        "N": ("force", 1.0), "kN": ("force", 1e3), "mN": ("force", 1e-3),
        "lbf": ("force", LBF),
    },
    "moment": {
        "N*m": ("moment", 1.0), "kN*m": ("moment", 1e3), "N*mm": ("moment", 1e-3),
    },
    "displacement": {
        "m": ("displacement", 1.0), "mm": ("displacement", 1e-3),
        "um": ("displacement", 1e-6), "in": ("displacement", INCH),
    },
    "angle": {"rad": ("angle", 1.0), "mrad": ("angle", 1e-3), "deg": ("angle", DEG)},
    "velocity": {
        "m/s": ("velocity", 1.0), "mm/s": ("velocity", 1e-3), "in/s": ("velocity", INCH),
        "rad/s": ("angular_velocity", 1.0), "deg/s": ("angular_velocity", DEG),
    },
    "angular_velocity": {
        "rad/s": ("angular_velocity", 1.0), "deg/s": ("angular_velocity", DEG),
    },
    "acceleration": {
        "m/s^2": ("acceleration", 1.0), "mm/s^2": ("acceleration", 1e-3),
        "g": ("acceleration", G0),
        "rad/s^2": ("angular_acceleration", 1.0), "deg/s^2": ("angular_acceleration", DEG),
    },
    "angular_acceleration": {
        "rad/s^2": ("angular_acceleration", 1.0), "deg/s^2": ("angular_acceleration", DEG),
    },
}

#: Column names a file may use (lower case), ``segment`` aside.
COLUMN_NAMES = tuple(_TABLE)

# Whole-unit aliases, applied after separators are normalised.
_ALIASES = {
    "sec": "s", "msec": "ms",
    "KN": "kN", "LBF": "lbf", "Lbf": "lbf",
    "Nm": "N*m", "kNm": "kN*m", "KN*m": "kN*m", "KNm": "kN*m", "Nmm": "N*mm",
    "inch": "in", "RAD": "rad", "DEG": "deg", "Deg": "deg", "°": "deg",
    "degree": "deg", "degrees": "deg",
    "G": "g", "m/s2": "m/s^2", "mm/s2": "mm/s^2", "rad/s2": "rad/s^2",
    "deg/s2": "deg/s^2", "°/s": "deg/s", "°/s^2": "deg/s^2",
}


@dataclass(frozen=True)
class Conversion:
    """How one column becomes an SI channel: ``si = raw * factor``."""

    quantity: str
    factor: float
    unit: str  # the canonical spelling of the unit that was given


def normalise_unit(unit: str) -> str:
    """Canonical spelling of ``unit`` (same meaning, one way to write it)."""
    u = unit.strip()
    for micro in ("µ", "μ"):
        u = u.replace(micro, "u")
    u = u.replace("²", "^2")
    # Product separators all mean the same; "N m" and "N . m" included.
    for sep in ("·", "⋅", "."):
        u = u.replace(sep, "*")
    u = "*".join(p for p in u.replace(" ", "*").split("*") if p)
    return _ALIASES.get(u, u)


def accepted_units(column: str) -> list[str]:
    return list(_TABLE[column.strip().lower()])


def conversion(column: str, unit: str, source="") -> Conversion:
    """The SI conversion of ``column`` given in ``unit``.

    Raises RecordingError naming the column, the unit and what is accepted.
    """
    col = column.strip().lower()
    if col not in _TABLE:
        raise RecordingError(
            source, f"unknown column {column!r}; columns are {', '.join(COLUMN_NAMES)}")
    canon = normalise_unit(unit)
    try:
        quantity, factor = _TABLE[col][canon]
    except KeyError:
        raise RecordingError(
            source,
            f"column {column!r} has unit {unit!r}, which is not a {col} unit; "
            f"accepted: {', '.join(_TABLE[col])}") from None
    return Conversion(quantity, factor, canon)
