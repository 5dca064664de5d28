"""A FIN_MODEL file: the coupled fin a recording is compared with
(``identify explain REC --baseline FIN.toml``), in TOML::

    [fin]
    modes_a = 1          # fixed-interface modes of A (default 1)
    modes_b = 6          # of B (default 6)
    fixed = true         # A clamped at its root (default true)
    zeta = 0.005         # structural damping ratio (stiffness-proportional)
    # optional FinGeometry fields: chord, span_a, span_b, fillet, thick_a,
    # thick_b, E, nu, rho, n_chord, n_span

    [hinge]              # either Eq. 3 inline ...
    K1 = 373.67
    K2 = 61.22
    K3 = 424.09
    s1 = -0.0048
    s2 = 0.0194
    C1 = 0.132
    Fc = 0.2
    P = -0.108
    # ... or a model file (identify fit --model-out, explain --json final),
    # relative to this file:   model = "hinge.json"

Every key is checked: an unknown key, a missing hinge parameter or a value
out of range is one line naming the file, the key and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import tomllib

from ..errors import RecordingError
from ..hinge import HingeParams
from .geometry import FinGeometry

HINGE_KEYS = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P")
FIN_KEYS = ("modes_a", "modes_b", "fixed", "zeta")
GEOMETRY_KEYS = tuple(f.name for f in fields(FinGeometry))
_INT_GEOMETRY = ("n_chord", "n_span")


@dataclass
class FinSpec:
    """What a FIN_MODEL file declares (the model itself is built by ``build``)."""
    source: str
    modes_a: int
    modes_b: int
    fixed: bool
    zeta: float
    geometry: FinGeometry
    hinge: HingeParams

    def build(self):
        from .model import build_model
        return build_model(self.modes_a, self.modes_b, self.fixed, self.geometry, self.zeta)

    def as_dict(self) -> dict:
        return {"modes_a": self.modes_a, "modes_b": self.modes_b, "fixed": self.fixed,
                "zeta": self.zeta, "geometry": self.geometry.__dict__.copy(),
                "hinge": {k: getattr(self.hinge, k) for k in HINGE_KEYS}}


def _number(src, key, v, *, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RecordingError(src, f"{key} is {v!r}, expected a finite number")
    if positive and not v > 0:
        raise RecordingError(src, f"{key} is {v!r}, expected > 0")
    if nonneg and not v >= 0:
        raise RecordingError(src, f"{key} is {v!r}, expected >= 0")
    return float(v)


def _table(src, d, name, allowed):
    t = d.get(name)
    if t is None:
        raise RecordingError(src, f"needs a [{name}] table")
    if not isinstance(t, dict):
        raise RecordingError(src, f"[{name}] must be a table")
    unknown = sorted(set(t) - set(allowed))
    if unknown:
        raise RecordingError(src, f"[{name}]: unknown key {unknown[0]!r} (allowed: {', '.join(allowed)})")
    return t


def read_fin_model(path) -> FinSpec:
    """The FIN_MODEL file at ``path``, checked (RecordingError otherwise)."""
    path = Path(path)
    src = str(path)
    try:
        d = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RecordingError(src, "fin model file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise RecordingError(src, f"cannot read the fin model file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise RecordingError(src, f"not a TOML fin model file ({e})") from None
    unknown = sorted(set(d) - {"fin", "hinge"})
    if unknown:
        raise RecordingError(src, f"unknown table {unknown[0]!r} (expected [fin] and [hinge])")
    fin = _table(src, d, "fin", FIN_KEYS + GEOMETRY_KEYS)
    modes = {}
    for k, default in (("modes_a", 1), ("modes_b", 6)):
        v = fin.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise RecordingError(src, f"[fin] {k} is {v!r}, expected a whole number >= 1")
        modes[k] = v
    fixed = fin.get("fixed", True)
    if not isinstance(fixed, bool):
        raise RecordingError(src, f"[fin] fixed is {fixed!r}, expected true or false")
    zeta = _number(src, "[fin] zeta", fin.get("zeta", 0.005), nonneg=True)
    if zeta >= 1:
        raise RecordingError(src, f"[fin] zeta is {zeta!r}, expected a damping ratio below 1")
    geo = {}
    for k in GEOMETRY_KEYS:
        if k not in fin:
            continue
        v = fin[k]
        if k in _INT_GEOMETRY:
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise RecordingError(src, f"[fin] {k} is {v!r}, expected a whole number >= 1")
            geo[k] = v
        elif k == "nu":
            geo[k] = _number(src, "[fin] nu", v)
            if not 0 <= geo[k] < 0.5:
                raise RecordingError(src, f"[fin] nu is {v!r}, expected 0 <= nu < 0.5")
        else:
            geo[k] = _number(src, f"[fin] {k}", v, positive=True)
    hinge = _hinge(src, path, _table(src, d, "hinge", HINGE_KEYS + ("model",)))
    return FinSpec(src, modes["modes_a"], modes["modes_b"], fixed, zeta, FinGeometry(**geo), hinge)


def _hinge(src, path: Path, t: dict) -> HingeParams:
    if "model" in t:
        if len(t) > 1:
            other = sorted(k for k in t if k != "model")[0]
            raise RecordingError(src, f"[hinge] gives both model = ... and {other!r}: give one or the other")
        ref = t["model"]
        if not isinstance(ref, str) or not ref:
            raise RecordingError(src, f"[hinge] model is {ref!r}, expected a file name")
        from .verify_cli import read_hinge
        p = Path(ref)
        try:
            return read_hinge(p if p.is_absolute() else path.parent / p)
        except RecordingError as e:
            raise RecordingError(src, f"[hinge] model = {ref!r}: {e}") from None
    missing = [k for k in HINGE_KEYS if k not in t]
    if missing:
        raise RecordingError(src, f"[hinge] lacks {', '.join(missing)} (expected Eq. 3's K1 K2 K3 s1 s2 C1 Fc P, "
                             "or model = \"hinge.json\")")
    v = {k: _number(src, f"[hinge] {k}", t[k]) for k in HINGE_KEYS}
    for k in ("K1", "K2", "K3"):
        if not v[k] > 0:
            raise RecordingError(src, f"[hinge] {k} is {t[k]!r}, expected > 0")
    for k in ("C1", "Fc"):
        if not v[k] >= 0:
            raise RecordingError(src, f"[hinge] {k} is {t[k]!r}, expected >= 0")
    if not v["s1"] < v["s2"]:
        raise RecordingError(src, f"[hinge] s1 = {v['s1']!r} is not below s2 = {v['s2']!r}")
    return HingeParams(**v)


def write_fin_model(spec_or_dict, path) -> None:
    """A FIN_MODEL file (atomically) from a FinSpec or its ``as_dict``; only
    geometry fields that differ from the default are written."""
    from ..atomic import write_text_atomic
    d = spec_or_dict.as_dict() if isinstance(spec_or_dict, FinSpec) else spec_or_dict
    default = FinGeometry().__dict__
    lines = ["# coupled fin model (identify explain --baseline FIN.toml)", "[fin]",
             f"modes_a = {int(d['modes_a'])}", f"modes_b = {int(d['modes_b'])}",
             f"fixed = {'true' if d['fixed'] else 'false'}", f"zeta = {float(d['zeta'])!r}"]
    for k, v in d.get("geometry", {}).items():
        if v != default[k]:
            lines.append(f"{k} = {v!r}")
    lines.append("")
    lines.append("[hinge]")
    lines += [f"{k} = {float(d['hinge'][k])!r}" for k in HINGE_KEYS]
    write_text_atomic(path, "\n".join(lines) + "\n")
