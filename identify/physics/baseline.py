"""The hinge's own physics (Eq. 3) and a linear model's pieces: inertia,
offset, preload, viscous damping, Coulomb friction, linear stiffness and
free play (bilinear stiffness with the gap s1..s2)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..hinge import stiffness_basis
from .term import N_SE, StdErr, Term

#: Smallest share of the kept samples in each of the three free-play regions
#: for its stiffnesses and break points to be resolved by the data.
MIN_REGION_SHARE = 0.02

_STIFFNESS = "{f}/{q}"


class Inertia(Term):
    name = "inertia"
    searched = False
    units = {"J": "{J}"}
    simulated = {"J": "hinge:J"}

    def columns(self, p, nl, ctx, k, name):
        return {"J": p.qdd}


class Preload(Term):
    """A constant moment P (the hinge's preload)."""
    name = "preload"
    units = {"P": "{f}"}
    report = ("P",)
    simulated = {"P": "hinge:P"}

    def columns(self, p, nl, ctx, k, name):
        return {"P": np.ones_like(p.q)}

    def candidates(self, have, channels):
        # A linear model's offset already is that constant.
        return [] if "offset" in have else super().candidates(have, channels)


class Offset(Preload):
    """A linear model's constant, reported as the preload it becomes once
    free play is found."""
    name = "offset"
    physics = "preload"
    searched = False


class ViscousDamping(Term):
    name = "viscous_damping"
    units = {"C1": "{f}·s/{q}"}
    report = ("C1",)
    simulated = {"C1": "hinge:C1"}

    def columns(self, p, nl, ctx, k, name):
        return {"C1": p.qd}


class CoulombFriction(Term):
    name = "coulomb_friction"
    pointwise = True
    positive = "Fc"
    units = {"Fc": "{f}"}
    report = ("Fc",)

    def columns(self, p, nl, ctx, k, name):
        return {"Fc": np.sign(p.qd)}

    def simulate(self, name, model, sim):
        sim.hinge["Fc"] = max(model.coef.get("Fc", 0.0), 0.0)
        return True


class LinearStiffness(Term):
    name = "linear_stiffness"
    searched = False
    units = {"K": _STIFFNESS}

    def columns(self, p, nl, ctx, k, name):
        return {"K": p.q}

    def elastic(self, coef, nl, q):
        K = coef.get("K", 0.0)
        return K * q, np.full_like(q, K)

    def simulate(self, name, model, sim):
        # Equal stiffnesses, s1 = 0 (Setup's default): the moment is K*q.
        K = model.coef.get("K", 0.0)
        sim.hinge.update(K1=K, K2=K, K3=K)
        return True


class Freeplay(Term):
    """Bilinear stiffness: K1 below s1, K2 in the gap, K3 above s2. Its
    break points are the hinge fit's profiled search (explain.search),
    not a grid."""
    name = "freeplay"
    pointwise = True
    units = {"s1": "{q}", "s2": "{q}", "K1": _STIFFNESS, "K2": _STIFFNESS, "K3": _STIFFNESS}

    def columns(self, p, nl, ctx, k, name):
        s1, s2 = nl if nl is not None else ctx.breaks
        a, b, c = stiffness_basis(p.q, s1, s2)
        return {"K1": a, "K2": b, "K3": c}

    def elastic(self, coef, nl, q):
        s1, s2 = nl
        a, b, cc = stiffness_basis(q, s1, s2)
        e = coef["K1"] * a + coef["K2"] * b + coef["K3"] * cc
        return e, np.where(q < s1, coef["K1"], np.where(q < s2, coef["K2"], coef["K3"]))

    def candidates(self, have, channels):
        # Free play replaces a linear stiffness; a model without one has
        # no stiffness for it to split.
        return super().candidates(have, channels) if "linear_stiffness" in have else []

    def add_to(self, terms, name):
        return [t for t in terms if t != "linear_stiffness"] + [name]

    def remove_from(self, terms, name):
        out = super().remove_from(terms, name)
        return out if "linear_stiffness" in out else out + ["linear_stiffness"]

    def validity(self, pr: Any, name: str, model: Any, se: StdErr) -> str | None:
        """A softer gap between stiffer sides, no negative stiffness, and
        samples in all three regions."""
        c = model.coef
        K = {k: c[k] for k in ("K1", "K2", "K3")}
        for k, v in K.items():
            if v < 0:
                return f"it needs a negative stiffness ({k} = {v:.4g})"
        for k in ("K1", "K3"):
            d = K[k] - K["K2"]
            def gap(cc: dict, k: str = k) -> float:
                return cc[k] - cc["K2"]
            if not d > N_SE * se(gap):
                return (f"its stiffnesses do not make a gap: {k} - K2 = {d:.3g} is not positive "
                        f"beyond {N_SE:g} standard errors (K1, K2, K3 = {K['K1']:.4g}, "
                        f"{K['K2']:.4g}, {K['K3']:.4g})")
        s1, s2 = model.nl["freeplay"]
        q = pr.ctx.stack("q")
        share = [np.mean(q < s1), np.mean((q >= s1) & (q < s2)), np.mean(q >= s2)]
        if min(share) < MIN_REGION_SHARE:
            return (f"the data do not resolve its gap {s1:.4g}..{s2:.4g}: "
                    f"{100 * min(share):.1f} % of the samples lie in its least visited region")
        return None

    def parameters(self, name, model, rotational):
        s1, s2 = model.nl["freeplay"]
        c = model.coef
        return {"s1": s1, "s2": s2, "K1": c["K1"], "K2": c["K2"], "K3": c["K3"]}

    def simulate(self, name, model, sim):
        s1, s2 = model.nl["freeplay"]
        c = model.coef
        sim.hinge.update(s1=s1, s2=s2, K1=c["K1"], K2=c["K2"], K3=c["K3"])
        return True


INERTIA = Inertia()
OFFSET = Offset()
PRELOAD = Preload()
VISCOUS_DAMPING = ViscousDamping()
COULOMB_FRICTION = CoulombFriction()
LINEAR_STIFFNESS = LinearStiffness()
FREEPLAY = Freeplay()

#: The baselines of ``identify explain --baseline``.
HINGE = INERTIA + PRELOAD + VISCOUS_DAMPING + COULOMB_FRICTION + FREEPLAY
LINEAR = INERTIA + OFFSET + VISCOUS_DAMPING + LINEAR_STIFFNESS
