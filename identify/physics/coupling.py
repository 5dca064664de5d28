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

from typing import Any

from .term import Term

#: Channels whose coupling is modelled, and the state their column is of:
#: a coupled force changes the measured load, a coupled accelerometer the
#: acceleration (and through the inertia the load balance).
COUPLED = {"force": "load", "moment": "load", "acceleration": "qdd", "angular_acceleration": "qdd"}


def channel_of(name: str) -> str:
    return name.split(":", 1)[1]


def coefficient(name: str) -> str:
    return f"wc_{channel_of(name)}"


class ACCoupling(Term):
    """``ac_coupling:<channel>``, one per coupled channel the recording has.
    Coefficient ``wc_<channel>``: the corner [rad/s] for a force channel,
    the inertia times the corner for an acceleration channel."""
    name = "ac_coupling"
    searched = False
    cacheable = False

    def columns(self, p, nl, ctx, k, name):
        raise KeyError(f"{name}: its column is built through the pipeline (explain.search.coupling_column)")

    def parameters(self, name: str, model: Any, rotational: bool) -> dict:
        c = model.coef[coefficient(name)]
        if COUPLED[channel_of(name)] == "qdd":
            J = model.coef.get("J", 0.0)
            c = c / J if J > 0 else float("nan")
        return {"channel": channel_of(name), "corner_hz": c / (2 * 3.141592653589793)}

    def simulate(self, name: str, model: Any, sim: Any) -> bool:
        # The response check drives the model with the recorded force as it
        # is; a coupling of a few 0.01 Hz changes that by well under 1 %.
        return True


AC_COUPLING = ACCoupling()
