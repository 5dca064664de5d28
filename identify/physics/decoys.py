"""Decoys: one-coefficient shapes of the states that name no physics. The
rule asks every candidate to beat all of them: where a generic shape
lowers the held-out error as much, the residual is form error of the
model (friction, stops, chain, derivation), which any flexible column
partly absorbs, not the physics a candidate names. None is close to a
catalogue term within the span of a baseline (q|q| or sin q would be a
cubic, q'^3 a quadratic damper, and would reject true findings by chance)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .term import Term


class Decoy(Term):
    """A decoy column in the record's own scales (so its size is that of the
    state it shapes): ``shape(x, v)`` of q and q' over their largest values."""
    pointwise = True
    searched = False

    def __init__(self, name: str, shape: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        self.name = name
        self.shape = shape

    def columns(self, p, nl, ctx, k, name):
        qs, vs = ctx.scales
        return {"decoy": self.shape(p.q / qs, p.qd / vs)}


DECOY_TERMS = (
    Decoy("decoy:q2", lambda x, v: x * x),
    Decoy("decoy:q2_qd", lambda x, v: x * x * v),
    Decoy("decoy:q_qd", lambda x, v: x * v),
    Decoy("decoy:absqd", lambda x, v: np.abs(v)),
)
#: Their names, in the order the search tries them.
DECOYS = tuple(d.name for d in DECOY_TERMS)
