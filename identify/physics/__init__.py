"""The physics terms ``identify explain`` can name, one object each
(term.py), composed with ``+`` and found through a registry that also
loads a user's own terms from the entry-point group ``identify.physics``.

A user's term::

    import numpy as np
    from identify.physics import Term

    class QuinticStiffness(Term):
        name = "quintic_stiffness"
        pointwise = True
        units = {"k5": "{f}/{q}⁵"}
        report = ("k5",)

        def columns(self, p, nl, ctx, k, name):
            return {"k5": p.q ** 5}

    QUINTIC = QuinticStiffness()

registered with ``identify.physics.register(QUINTIC)`` or, from an
installed package, with an entry point in the group ``identify.physics``.
"""

from __future__ import annotations

from .registry import ENTRY_POINT_GROUP, load_entry_points, lookup, register, registered, unregister
from .term import N_SE, Term, Terms

__all__ = ["ENTRY_POINT_GROUP", "N_SE", "Term", "Terms", "load_entry_points", "lookup", "register",
           "registered", "unregister"]
