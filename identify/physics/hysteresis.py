"""Hysteresis: a Dahl, Bouc-Wen or Iwan (Masing) element in parallel with
the hinge, its form chosen by held-out evidence (identify.hysteresis holds
the states)."""

from __future__ import annotations

import numpy as np

from .. import hysteresis as hy
from .term import Term

_STIFFNESS = "{f}/{q}"


def _rich(nl) -> bool:
    return isinstance(nl, dict) and nl.get("form") in ("bouc_wen", "iwan")


class Hysteresis(Term):
    name = "hysteresis"
    pointwise = True
    #: Dahl's rate (pre-sliding stiffness over saturation moment) [1/rad].
    grid = tuple(np.geomspace(20.0, 5000.0, 14))
    nl_name = "rate_per_rad"
    units = {"Fh": "{f}", "pre_sliding_stiffness": _STIFFNESS, "rate_per_unit": "1/{q}",
             "alpha": _STIFFNESS, "k_iwan": _STIFFNESS, "slip_max": "{q}", "density_exponent": "",
             "n": ""}

    def columns(self, p, nl, ctx, k, name):
        if _rich(nl):
            return {"kh": hy.state(p.q, p.qd, nl, periodic=p.periodic)}
        return {"Fh": hy.dahl(p.q, p.qd, nl, periodic=p.periodic)}

    def candidates(self, have, channels):
        out = super().candidates(have, channels)
        # The richer loop shapes, chosen over Dahl by held-out evidence
        # (their grids are the family searches of explain.search).
        return out + [(self.name, "bouc_wen"), (self.name, "iwan")] if out else out

    def positive_coef(self, coef):
        return "kh" if "kh" in coef else "Fh"

    def parameters(self, name, model, rotational):
        c = model.coef
        nl = model.nl["hysteresis"]
        if isinstance(nl, dict):
            kh = c["kh"]
            if nl["form"] == "bouc_wen":
                n = nl["n"]
                return {"form": "bouc_wen", "alpha": kh, "beta_gamma": nl["a"] * kh ** (1 - n),
                        "beta_delta": nl["d"] * kh ** (1 - n), "n": n,
                        "model": "Bouc-Wen: z' = alpha*q' - beta*(gamma*|q'|*|z|^(n-1)*z + delta*q'*|z|^n), "
                                 "moment z (only beta*gamma and beta*delta are identifiable)"}
            return {"form": "iwan", "k_iwan": kh, "slip_max": nl["r_max"], "density_exponent": nl["chi"],
                    "model": "Iwan/Masing: parallel Jenkins elements of equal stiffness, slip displacements "
                             "spread over (0, slip_max] with density ~ r^density_exponent; total stiffness "
                             "k_iwan"}
        return {"form": "dahl", "Fh": c["Fh"], "pre_sliding_stiffness": c["Fh"] * nl, "rate_per_unit": nl,
                "model": "Dahl: dz/dq = rate*(1 - z*sign(q')), moment Fh*z"}

    def simulate(self, name, model, sim):
        c = model.coef
        if "kh" in c:
            # A Bouc-Wen or Iwan element, stepped along the simulated path by
            # the same law it was fitted with (identify.hysteresis_step).
            if c["kh"] > 0:
                sim.extra.hysteresis_form = dict(model.nl["hysteresis"])
                sim.extra.hysteresis_gain = c["kh"]
            return True
        if c.get("Fh", 0.0) > 0:
            sim.extra.hysteresis_moment = c["Fh"]
            sim.extra.hysteresis_stiffness = c["Fh"] * model.nl["hysteresis"]
        return True


HYSTERESIS = Hysteresis()
