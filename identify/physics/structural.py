"""Physics a coupled fin model can lack, for ``identify explain --baseline
FIN_MODEL`` (identify.explain.fin_baseline), and the single-DOF catalogue
entries that still apply to it, expressed on the fin.

A fin term does not give restoring-moment columns (the fin recording has
no hinge state): it gives how the recorded tip response changes per unit of
its parameter. Most are an extra load on the reduced model evaluated on the
baseline trajectory (``fin_loads``: a vector in reduced coordinates and its
time history), turned into a response by the tangent-linear model of the
simulation (identify.fin.tangent); sensor effects and a truncated mode act
on the outputs directly (``fin_columns``). The columns enter the fit
linearly; at most one nonlinear parameter set is searched on a grid (``fin_values``, or ``fin_grid`` for the truncated mode).

``interface_stiffness`` and ``nonproportional_damping`` are registered
terms (``searched = False``: the single-DOF hinge search has no columns for
them). The fin forms of ``unmodelled_mode``, ``cubic_stiffness``,
``quadratic_damping`` and ``sensor_delay`` share their names with the
single-DOF terms and live in ``FIN_TERMS`` only, so the registry keeps the
single-DOF ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .term import Term

#: Channels of a fin recording, as identify reads them (identify.recording).
FIN_CHANNELS = ("force", "displacement", "acceleration")


class FinTerm(Term):
    """A term of the fin search (see the module docstring)."""
    searched = False                 # never a candidate of the single-DOF search
    #: Coefficient -> unit, for the report.
    fin_units: dict[str, str] = {}

    def fin_loads(self, fc: Any) -> dict[Any, tuple[np.ndarray, np.ndarray]]:
        """Every extra load it may need, keyed by its nonlinear value (None
        for a term without one): (vector in reduced coordinates, history
        per simulation step) per unit of the coefficient. Empty when the
        term acts on the outputs (then ``fin_columns`` is overridden)."""
        return {}

    def fin_values(self, fc: Any) -> list | None:
        """The values its nonlinear parameter is searched over (None: it
        has none, or the engine searches it itself)."""
        return None

    def fin_coef(self) -> str:
        return next(iter(self.fin_units))

    def fin_columns(self, fc: Any, nl: Any, name: str) -> dict[str, np.ndarray]:
        """Its columns: coefficient -> (samples × 2) change of the recorded
        displacement and acceleration per unit coefficient."""
        return {self.fin_coef(): fc.tangent(name, nl)}

    def fin_parameters(self, coef: dict, nl: Any, name: str) -> dict:
        return {k: coef[k] for k in self.fin_units}

    def fin_simulate(self, coef: dict, nl: Any, sim: Any, name: str) -> bool:
        """Carry it in the exact re-simulation ``sim`` (fin_baseline.FinSim):
        False when only its first-order effect can be shown."""
        return False

    def fin_evidence(self, params: dict) -> str:
        return ""


class InterfaceStiffness(FinTerm):
    """A linear rotational spring on the hinge rotation φ that the model's
    hinge line lacks (or has too much of: the stiffness may be negative): a
    wrong hinge-line spring stiffness, e.g. of the pin's bearings."""
    name = "interface_stiffness"
    fin_units = {"k_interface": "N·m/rad"}

    def fin_loads(self, fc):
        return {None: (fc.model.e, -fc.phi)}

    def fin_simulate(self, coef, nl, sim, name):
        sim.Ks = sim.Ks + coef["k_interface"] * np.outer(sim.e, sim.e)
        return True

    def fin_evidence(self, params):
        k = params["k_interface"]
        return (f"the hinge line is {'stiffer' if k > 0 else 'softer'} than the model by "
                f"{abs(k):.4g} N·m/rad on φ, in every free-play region alike")


class NonproportionalDamping(FinTerm):
    """A discrete viscous damper on w at one node of the upper wing B (a
    stinger, an attached sensor, a cable), its node searched over B's nodes
    off the hinge line: damping not proportional to the stiffness, damping
    each mode by its motion at that node."""
    name = "nonproportional_damping"
    positive = "c_damper"
    fin_units = {"c_damper": "N·s/m"}

    def fin_values(self, fc):
        return list(fc.node_rows)

    def fin_loads(self, fc):
        return {node: (row, -fc.node_velocity[node]) for node, row in fc.node_rows.items()}

    def fin_parameters(self, coef, nl, name):
        return {"c_damper": coef["c_damper"], "node": int(nl)}

    def fin_simulate(self, coef, nl, sim, name):
        b = sim.node_rows[nl]
        sim.C = sim.C + coef["c_damper"] * np.outer(b, b)
        return True

    def fin_evidence(self, params):
        return (f"a discrete damper of {params['c_damper']:.4g} N·s/m on w at node {params['node']} of B "
                "(not stiffness-proportional: it damps each mode by its motion there)")


def _mode_grid():
    # Frequencies spaced by about 2 % (the middle damping ratio tried): a
    # resonance is a dip that narrow in the cost; the search refines the
    # best one and then picks its damping ratio (explain.fin_baseline).
    return tuple(float(f) for f in np.geomspace(50.0, 5000.0, 230))


class StructuralMode(FinTerm):
    """A structural mode the reduction truncated (or the FE model lacks):
    a modal oscillator seen at the tip, driven by the tip force,
    w_extra = r·F/(ω²−Ω²+2iζωΩ), static part included (the tip force acts
    inside B, not on its interface, so the Craig–Bampton constraint modes
    do not carry a truncated mode's static flexibility for it).
    r = φ_tip²/m_modal > 0 (drive and laser at one point)."""
    name = "unmodelled_mode"
    positive = "residue"
    fin_units = {"residue": "1/kg"}
    #: Frequencies tried [Hz] (the engine refines the best and picks ζ).
    fin_grid = _mode_grid()

    def fin_columns(self, fc, nl, name):
        f, z = nl
        return {"residue": fc.mode_column(f, z)}

    def fin_parameters(self, coef, nl, name):
        f, z = nl
        r = coef["residue"]
        return {"frequency_hz": f, "damping_ratio": z, "residue": r,
                "modal_mass_kg": 1.0 / r if r > 0 else float("inf")}

    def fin_simulate(self, coef, nl, sim, name):
        sim.output_terms.append((name, coef, nl))
        return True

    def fin_evidence(self, params):
        return (f"a mode at {params['frequency_hz']:.4g} Hz (damping ratio {params['damping_ratio']:g}, "
                f"tip modal mass {params['modal_mass_kg']:.3g} kg) that the reduced model does not hold; "
                "add modes (modes_a, modes_b) to the reduction")


class HingeMoment(FinTerm):
    """An extra hinge moment −θ·f(φ, φ̇) on φ (a single-DOF catalogue entry
    expressed on the fin)."""

    def __init__(self, name, coef, unit, fn, positive=False, words=""):
        self.name = name
        self.fin_units = {coef: unit}
        self.positive = coef if positive else None
        self._fn = fn
        self._words = words

    def fin_loads(self, fc):
        return {None: (fc.model.e, -self._fn(fc.phi, fc.dphi))}

    def fin_evidence(self, params):
        return self._words


class FinSensorDelay(FinTerm):
    """A channel's sensor lags the others by τ. The force lagging: the fin
    was driven by F(t + τ) of the record, so both outputs read y(t + τ) ≈
    y + τ ẏ; an output lagging reads y(t − τ) ≈ y − τ ẏ."""
    positive = "tau"
    fin_units = {"tau": "s"}

    def __init__(self, channel):
        self.name = f"sensor_delay:{channel}"
        self.channel = channel

    def fin_columns(self, fc, nl, name):
        d = fc.output_rates()
        col = np.zeros_like(d)
        if self.channel == "force":
            col = d
        elif self.channel == "displacement":
            col[:, 0] = -d[:, 0]
        else:
            col[:, 1] = -d[:, 1]
        return {"tau": col}

    def fin_parameters(self, coef, nl, name):
        return {"tau": coef["tau"], "channel": self.channel}

    def fin_simulate(self, coef, nl, sim, name):
        sim.output_terms.append((name, coef, nl))
        return True

    def fin_evidence(self, params):
        return f"the {params['channel']} sensor lags by {1e6 * params['tau']:.3g} µs"

    def report_name(self, name):
        return "sensor_delay"


INTERFACE_STIFFNESS = InterfaceStiffness()
NONPROPORTIONAL_DAMPING = NonproportionalDamping()

#: Every term of the fin search, in its order: what the coupled model can
#: lack, then the single-DOF entries that still apply on φ or a sensor.
FIN_TERMS: dict[str, FinTerm] = {t.name: t for t in (
    StructuralMode(), INTERFACE_STIFFNESS, NONPROPORTIONAL_DAMPING,
    HingeMoment("cubic_stiffness", "k3", "N·m/rad³", lambda p, v: p ** 3,
                words="the hinge stiffens (or softens) with the cube of φ"),
    HingeMoment("quadratic_damping", "C2", "N·m·s²/rad²", lambda p, v: v * np.abs(v), positive=True,
                words="the hinge's damping grows with |φ̇|"),
    *(FinSensorDelay(c) for c in FIN_CHANNELS))}


def fin_catalogue() -> dict[str, FinTerm]:
    """The fin search's terms: FIN_TERMS, then every registered FinTerm
    (a user's own, through identify.physics.register or the entry point
    group) not among them."""
    from .registry import registered
    out = dict(FIN_TERMS)
    for t in registered():
        if isinstance(t, FinTerm) and t.name not in out:
            out[t.name] = t
    return out


def fin_term(name: str) -> FinTerm:
    """The fin term of a name (KeyError if none)."""
    t = FIN_TERMS.get(name)
    if t is not None:
        return t
    from .registry import lookup
    t2 = lookup(name)
    if not isinstance(t2, FinTerm):
        raise KeyError(name)
    return t2
