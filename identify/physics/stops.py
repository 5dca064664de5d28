"""Stops that engage over a width: the commonest departure of a real hinge
from Eq. 3's kinked bilinear stiffness, carried by every baseline that has
free play (fitted with it, reported with it, never a finding).

Each kink of the fitted free play is rounded by a quadratic blend over +-5 %
and over +-20 % of the gap: two columns, the change of the elastic moment
that rounding makes, each scaled by its stop's stiffness step. Their
coefficients say how much of the step is spread so (about 1 for a stop that
engages over that width, 0 for a kink); together they span the widths real
stops show. Without them a cubic stiffness with the break points refitted
takes up a smooth engagement (held-out gains of 5-19 % on form-error nulls)
and is named though there is none; with them a true cubic, which acts over
the whole range, is still told from it."""

from __future__ import annotations

from typing import Any

import numpy as np

from .term import Term

#: Half-widths of the blends [share of the gap], and their coefficients.
SHARES = {"stop_round_5": 0.05, "stop_round_20": 0.20}


def rounding(x, w):
    """h(x) - max(x, 0), h the kink max(x, 0) blended over |x| <= w."""
    inside = np.abs(x) <= w
    return np.where(inside, (x + w) ** 2 / (4 * w) - np.maximum(x, 0.0), 0.0)


def stop_steps(ctx, s1, s2) -> tuple[float, float]:
    """Stiffness steps K1 - K2 and K3 - K2 of the current model, read off
    its local slope (ctx.slope); once per model state, not per piece."""
    held = ctx.cache.get("stop_steps")
    if held is not None and held[0] is ctx.slope and held[1] == (s1, s2):
        return held[2]
    out = _steps(ctx, s1, s2)
    # The slope list itself is held (compared by identity): a new fit makes
    # a new list, and a held one cannot be confused with a later one.
    ctx.cache["stop_steps"] = (ctx.slope, (s1, s2), out)
    return out


def _steps(ctx, s1, s2):
    q = np.concatenate([p.q for p in ctx.pieces])
    ks = np.concatenate(ctx.slope)

    def at(sel):
        return float(np.median(ks[sel])) if np.any(sel) else 0.0
    k2 = at((q >= s1) & (q < s2))
    return max(at(q < s1) - k2, 0.0), max(at(q >= s2) - k2, 0.0)


class StopEngagement(Term):
    name = "stop_engagement"
    pointwise = True
    searched = False
    cacheable = False       # made of the current break points and stiffnesses
    nuisance = True
    #: what it is made of: a baseline without it gets none
    needs = "freeplay"

    def columns(self, p, nl, ctx, k, name):
        s1, s2 = ctx.breaks
        dk1, dk3 = stop_steps(ctx, s1, s2)
        return {c: dk3 * rounding(p.q - s2, share * (s2 - s1)) - dk1 * rounding(s1 - p.q, share * (s2 - s1))
                for c, share in SHARES.items()}

    def parameters(self, name: str, model: Any, rotational: bool) -> dict:
        return {"term": name, **{f"rounded_over_{round(100 * s)}pct_of_gap": float(model.coef[c])
                                 for c, s in SHARES.items()}}

    def simulate(self, name: str, model: Any, sim: Any) -> bool:
        # The response check keeps the kinked stops: the rounding changes the
        # moment only within a fifth of the gap of each break.
        return True


STOP_ENGAGEMENT = StopEngagement()
