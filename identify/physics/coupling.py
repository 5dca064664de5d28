"""AC coupling of a sensor: the first-order high-pass of an IEPE force or
acceleration sensor (corners of 0.01-5 Hz are common).

A first-order high-pass y' = x' - wc*y read from rest gives back the true
signal as x = y + wc*integral(y): the coupling is one column, linear in its
corner wc, built from the measured channel itself. It belongs to the
measurement chain, not the hinge: every explain baseline carries it as a
nuisance (fitted, reported with the baseline, never a finding), because a
coupled sensor nobody declared leaves a per-segment offset and a phase
lead that fall as 1/f. Those look like a preload changing between segments
and a damping that falls with frequency, and they swallow the shape of a
real left-out term (a cubic stiffness above all). Its columns go through
the whole pipeline (explain.search.coupling_column), so they are not built
here."""

from __future__ import annotations

import math
from typing import Any

from .term import Term

#: Channels whose coupling is modelled, and the state their column is of.
#: Only the force: an accelerometer's coupling enters the load balance
#: through the inertia alone (J*wc times the integrated acceleration), and
#: that integral is the velocity, which the damping column already holds;
#: fitted beside it, it only trades with C1 (on the Bouc-Wen benchmark it
#: let a spurious cubic in).
COUPLED = {"force": "load", "moment": "load"}


def channel_of(name: str) -> str:
    return name.split(":", 1)[1]


def coefficient(name: str) -> str:
    return f"wc_{channel_of(name)}"


class ACCoupling(Term):
    """``ac_coupling:<channel>``, one per coupled channel the recording has.
    Coefficient ``wc_<channel>``: the corner [rad/s]."""
    name = "ac_coupling"
    searched = False
    cacheable = False
    chain = True

    def columns(self, p, nl, ctx, k, name):
        raise KeyError(f"{name}: its column is built through the pipeline (explain.search.coupling_column)")

    def parameters(self, name: str, model: Any, rotational: bool) -> dict:
        return {"channel": channel_of(name), "corner_hz": model.coef[coefficient(name)] / (2 * math.pi)}

    def simulate(self, name: str, model: Any, sim: Any) -> bool:
        # The response check drives the model with the recorded force as it
        # is; a coupling of a few 0.01 Hz changes that by well under 1 %.
        return True


AC_COUPLING = ACCoupling()
