"""Polynomial physics left out of Eq. 3: a cubic (hardening or softening)
stiffness and a quadratic (velocity-squared) damper."""

from __future__ import annotations

from typing import Any

import numpy as np

from .term import N_SE, StdErr, Term

_STIFFNESSES = ("K", "K1", "K2", "K3")


class CubicStiffness(Term):
    name = "cubic_stiffness"
    pointwise = True
    units = {"k3": "{f}/{q}³"}
    report = ("k3",)
    simulated = {"k3": "extra:k3"}

    def columns(self, p, nl, ctx, k, name):
        return {"k3": p.q ** 3}

    def elastic(self, coef, nl, q):
        return coef["k3"] * q ** 3, 3 * coef["k3"] * q ** 2

    def validity(self, pr: Any, name: str, model: Any, se: StdErr) -> str | None:
        """A softening cubic must not make the local stiffness negative
        where the record goes."""
        c = model.coef
        q = pr.ctx.stack("q")
        qq = np.array([q.min(), q.max()]) ** 2
        base = min(v for k, v in c.items() if k in _STIFFNESSES)

        def low(cc):
            b = min(v for k, v in cc.items() if k in _STIFFNESSES)
            return b + 3 * cc["k3"] * qq.max() if cc["k3"] < 0 else b
        if low(c) < -N_SE * se(low) and low(c) < 0 <= base:
            return f"it makes the local stiffness negative ({low(c):.4g}) inside the recorded range"
        return None


class QuadraticDamping(Term):
    name = "quadratic_damping"
    pointwise = True
    positive = "c2"
    units = {"c2": "{f}·s²/{q}²"}
    report = ("c2",)
    simulated = {"c2": "extra:c2"}

    def columns(self, p, nl, ctx, k, name):
        return {"c2": p.qd * np.abs(p.qd)}


CUBIC_STIFFNESS = CubicStiffness()
QUADRATIC_DAMPING = QuadraticDamping()
