"""An unmodelled structural mode: a wing mode carried by the fin."""

from __future__ import annotations

import numpy as np

from .term import Term

#: Damping ratio assumed for the mode (it is not identifiable far from it).
MODE_DAMPING_RATIO = 0.02


def transmitted(p, f_mode, zeta=MODE_DAMPING_RATIO):
    """What a wing mode at ``f_mode`` carried by the fin adds to its
    acceleration: the fin's acceleration through the base-excitation
    transmissibility minus one. Nearly zero far below the mode: there the
    mode only adds inertia, which J takes up."""
    w = 2 * np.pi * f_mode

    def H(f):
        s = 2j * np.pi * f
        return (2 * zeta * w * s + w * w) / (s * s + 2 * zeta * w * s + w * w) - 1.0

    return p.filt(p.qdd, H)


class UnmodelledMode(Term):
    name = "unmodelled_mode"
    # Spaced by about twice the assumed damping ratio (4 %): a resonance is
    # a dip that narrow in the cost, and a coarser grid steps over it.
    grid = tuple(np.geomspace(20.0, 2000.0, 120))
    nl_name = "frequency_hz"
    positive = "mode_inertia"
    units = {"frequency_hz": "Hz", "modal_inertia": "{J}", "mode_inertia": "{J}"}
    formats = {"damping_ratio": lambda v: f"damping ratio {v:g} (assumed)"}

    def columns(self, p, nl, ctx, k, name):
        return {"mode_inertia": transmitted(p, nl)}

    def parameters(self, name, model, rotational):
        return {"frequency_hz": model.nl["unmodelled_mode"], "modal_inertia": model.coef["mode_inertia"],
                "damping_ratio": MODE_DAMPING_RATIO}

    def simulate(self, name, model, sim):
        c = model.coef
        if c.get("mode_inertia", 0.0) > 0:
            sim.extra.mode_frequency_hz = model.nl["unmodelled_mode"]
            sim.extra.mode_inertia = c["mode_inertia"]
        return True


UNMODELLED_MODE = UnmodelledMode()
