"""Where ``identify explain`` finds its physics terms: the built-in list
(which fixes the search order), then any further module-level Term of a
module in this package (a new built-in term is one new file), then every
term registered through the entry-point group ``identify.physics`` (a
user's own terms, in their own package, with no edit of this product), then
any registered at run time with ``register``.

An entry point names a Term, a Terms composition, or a callable returning
either, e.g. in the user's pyproject.toml::

    [project.entry-points."identify.physics"]
    detent = "mypkg.detent:DETENT"
"""

from __future__ import annotations

import sys
from importlib import metadata
from typing import Any

from .term import Term, Terms

ENTRY_POINT_GROUP = "identify.physics"

_terms: dict[str, Term] = {}
_loaded = False


def _builtin() -> Terms:
    from .baseline import (
        COULOMB_FRICTION,
        FREEPLAY,
        INERTIA,
        LINEAR_STIFFNESS,
        OFFSET,
        PRELOAD,
        VISCOUS_DAMPING,
    )
    from .decoys import DECOY_TERMS
    from .delay import SENSOR_DELAY
    from .drift import PARAMETER_DRIFT
    from .hysteresis import HYSTERESIS
    from .mode import UNMODELLED_MODE
    from .polynomial import CUBIC_STIFFNESS, QUADRATIC_DAMPING
    # The order is the search's: baseline physics, then left-out physics.
    out = (INERTIA + OFFSET + PRELOAD + VISCOUS_DAMPING + COULOMB_FRICTION + LINEAR_STIFFNESS + FREEPLAY
           + CUBIC_STIFFNESS + QUADRATIC_DAMPING + HYSTERESIS + PARAMETER_DRIFT + UNMODELLED_MODE
           + SENSOR_DELAY)
    for d in DECOY_TERMS:
        out = out + d
    # A further built-in term is one new module here, with no edit elsewhere.
    for t in discover(_package_where(), known=out):
        out = out + t
    return out


def _package_where() -> tuple[list[str], str]:
    from . import __path__ as path
    return list(path), __package__ or "identify.physics"


def discover(where: tuple[list[str], str], known: Terms = Terms()) -> list[Term]:
    """Every module-level Term instance of the modules in ``where`` (the
    package's folders and its name) that is not ``known``, modules in name
    order, terms in the order each module defines them."""
    import importlib
    import pkgutil
    path, package = where
    found: list[Term] = []
    for info in sorted(pkgutil.iter_modules(path), key=lambda i: i.name):
        if info.name in ("term", "registry"):
            continue
        mod = importlib.import_module(f"{package}.{info.name}")
        for obj in vars(mod).values():
            if isinstance(obj, Term) and obj not in known.terms and obj not in found:
                found.append(obj)
    return found


def register(*terms: Term | Terms) -> None:
    """Make terms known to ``explain`` (a later term of the same name
    replaces the earlier). The entry-point loader uses this too."""
    _ensure_loaded()
    _add(terms)


def unregister(*names: str) -> None:
    """Forget terms by name (a test's own term, after the test)."""
    for n in names:
        _terms.pop(n, None)


def _add(terms: tuple[Term | Terms, ...]) -> None:
    for t in terms:
        for one in (t.terms if isinstance(t, Terms) else (t,)):
            if not isinstance(one, Term) or not one.name:
                raise TypeError(f"not a physics term: {one!r} (expected an identify.physics.Term "
                                "with a name)")
            _terms[one.name] = one


def load_entry_points(group: str = ENTRY_POINT_GROUP) -> list[str]:
    """Register the terms every installed distribution offers in ``group``;
    returns their names. A broken entry point is reported on stderr and
    skipped: one user's plug-in must not stop the search."""
    names = []
    for ep in metadata.entry_points(group=group):
        try:
            obj: Any = ep.load()
            if callable(obj) and not isinstance(obj, (Term, Terms)):
                obj = obj()
            _add((obj,))
        except Exception as e:  # any failure of foreign code
            print(f"identify: physics entry point {ep.name} = {ep.value} not loaded: {e}",
                  file=sys.stderr)
            continue
        names += list(obj.names if isinstance(obj, Terms) else (obj.name,))
    return names


def _ensure_loaded() -> None:
    global _loaded
    if not _loaded:
        _loaded = True
        _add((_builtin(),))
        load_entry_points()


def registered() -> Terms:
    """Every known term, in search order."""
    _ensure_loaded()
    return Terms(tuple(_terms.values()))


def lookup(name: str) -> Term:
    """The term of a model name (``sensor_delay:<channel>`` is the
    sensor_delay family); KeyError if unknown."""
    _ensure_loaded()
    t = _terms.get(name)
    if t is None and ":" in name:
        t = _terms.get(name.split(":", 1)[0])
    if t is None:
        raise KeyError(name)
    return t
