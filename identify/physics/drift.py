"""Parameter drift: the hinge's stiffness changing over the record (wear,
temperature), linear in time."""

from __future__ import annotations

from ..hinge import stiffness_basis
from .term import Term


def elastic_law(law, q):
    """Elastic moment (no preload) of a frozen law {"K1".., "breaks"} or {"K"..}."""
    if law.get("breaks") is not None:
        s1, s2 = law["breaks"]
        a, b, c = stiffness_basis(q, s1, s2)
        e = law["K1"] * a + law["K2"] * b + law["K3"] * c
    else:
        e = law.get("K", 0.0) * q
    return e + law.get("k3", 0.0) * q ** 3


class ParameterDrift(Term):
    """The elastic law the drift was found against (frozen in its nonlinear
    value, so the column stays what it was fitted with), scaled by time:
    the coefficient is the relative stiffness change from start to end."""
    name = "parameter_drift"
    cacheable = False
    formats = {"stiffness_change": lambda v: f"stiffness change {100 * v:+.2f} % from start to end"}
    report = ("stiffness_change",)
    simulated = {"stiffness_change": "extra:stiffness_change"}

    def columns(self, p, nl, ctx, k, name):
        t = p.time_s / ctx.duration_s - 0.5
        return {"stiffness_change": elastic_law(nl, p.q) * t}

    def start_nl(self, model):
        c = model.coef
        return {"breaks": model.nl.get("freeplay") if "freeplay" in model.terms else None,
                **{k: float(c[k]) for k in ("K1", "K2", "K3", "K", "k3") if k in c}}

    def complexity(self, nl):
        return 0    # the frozen law is not searched


PARAMETER_DRIFT = ParameterDrift()
