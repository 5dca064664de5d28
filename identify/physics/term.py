"""A physics term of ``identify explain``: everything the search, the
report and the simulator need to know about one piece of physics, in one
object.

A term is columns of the restoring-moment regression built from the
recording's states (``columns``), with at most one nonlinear parameter
searched on a grid (``grid``; the columns then enter linearly). Pointwise
columns (functions of the states at the same instant) pass through the
recording's analysis band, so model and recording are compared alike.
Terms compose with ``+`` into a ``Terms`` set, the way pysindy's feature
libraries compose.

Most methods take the term's model name as given in a model (``name``):
one object may stand for a family (``sensor_delay:<channel>``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

if TYPE_CHECKING:
    from ..catalogue import Context, Piece

#: A coefficient "differs" when it does so by this many jackknife standard
#: errors (the folds are few, so this is about a one-sided 1 % level for a
#: t distribution with 7 degrees of freedom).
N_SE = 3.0

#: A jackknife standard error of a function of the coefficients.
StdErr = Callable[[Callable[[dict], float]], float]


class Term:
    """One physics term. Subclass it, set the class attributes and override
    ``columns`` (and, where the physics has them, the other hooks)."""

    #: Name in models, JSON and the terminal.
    name: str = ""
    #: Name reported for it (a linear model's "offset" is reported as "preload").
    physics: str | None = None
    #: Its columns are pointwise functions of the states: they go through
    #: the analysis band as the recording did.
    pointwise: bool = False
    #: Grid of its one nonlinear parameter, and that parameter's name.
    grid: tuple | None = None
    nl_name: str | None = None
    #: A candidate of the search (False for pieces of a baseline only).
    searched: bool = True
    #: Its columns depend on the states (and nonlinear value) only.
    cacheable: bool = True
    #: A property of the measurement chain carried by every baseline
    #: (reported with it, never as physics).
    chain: bool = False
    #: A departure of the baseline's form carried by every baseline that has
    #: the term it ``needs`` (reported with it, never as physics).
    nuisance: bool = False
    needs: str | None = None
    #: Coefficient that must come out positive for it to be this physics
    #: (dissipation, a mass, a saturating element), or None.
    positive: str | None = None
    #: Units of its report fields: templates in {q} (rad or m), {f} (N·m or
    #: N) and {J} (kg·m² or kg).
    units: dict[str, str] = {}
    #: Report fields printed in words rather than "name = value unit".
    formats: dict[str, Callable[[float], str]] = {}
    #: Coefficients reported as they are (the default ``parameters``).
    report: tuple[str, ...] = ()
    #: How the simulator switches it on, for the default ``simulate``: each
    #: coefficient -> "hinge:<HingeParams field>" or "extra:<ExtraTerms field>".
    simulated: dict[str, str] = {}

    # --- composition --------------------------------------------------------

    def __add__(self, other: Term | Terms) -> Terms:
        return Terms((self,)) + other

    def __repr__(self) -> str:
        return f"<physics term {self.name}>"

    # --- regression -----------------------------------------------------------

    def columns(self, p: Piece, nl: Any, ctx: Context, k: int, name: str) -> dict[str, np.ndarray]:
        """Its columns over all samples of piece ``p`` (the ``k``-th of
        ``ctx``), before band filtering and sample selection."""
        raise NotImplementedError(f"physics term {self.name} has no columns")

    def elastic(self, coef: dict, nl: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Its elastic moment at q and that moment's slope, or None when it
        has no elastic part (the delay and drift columns are built on the
        model's elastic law)."""
        return None

    # --- the search -----------------------------------------------------------

    def candidates(self, have: set[str], channels: tuple[str, ...]) -> list[tuple[str, Any]]:
        """(model name, grid) of each candidate it offers to a model with
        the terms ``have``: itself unless present."""
        if not self.searched or self.name in have:
            return []
        return [(self.name, self.grid)]

    def add_to(self, terms: list[str], name: str) -> list[str]:
        """The model's terms with it added."""
        return terms + [name]

    def remove_from(self, terms: list[str], name: str) -> list[str]:
        """The model's terms with it taken out."""
        return [t for t in terms if t != name]

    def start_nl(self, model: Any) -> Any:
        """Its nonlinear value before any search, from the model it is added
        to (None: searched on its grid, or none)."""
        return None

    def complexity(self, nl: Any) -> int:
        """Nonlinear parameters it searched: 0 for plain columns, 1 for one
        searched parameter, 2 for a richer set (Occam's tie-break)."""
        if nl is None:
            return 0
        return 2 if isinstance(nl, dict) else 1

    def positive_coef(self, coef: dict) -> str | None:
        """The coefficient its sign constraint is on, for these coefficients."""
        return self.positive

    def validity(self, pr: Any, name: str, model: Any, se: StdErr) -> str | None:
        """Why the fitted term is not the physics it names (beyond its sign
        constraint), or None when its parameters are physical and resolved.
        ``se`` gives the jackknife standard error of a function of the
        coefficients."""
        return None

    # --- what is said -----------------------------------------------------------

    def report_name(self, name: str) -> str:
        return self.physics or self.name

    def parameters(self, name: str, model: Any, rotational: bool) -> dict:
        """Its report fields (JSON "parameters" of a finding)."""
        return {k: model.coef[k] for k in self.report}

    def evidence(self, text: str, params: dict) -> str:
        """The evidence sentence of a finding of it (the search's wording
        by default; a term may add what the physics implies)."""
        return text

    # --- the simulator ------------------------------------------------------------

    def simulate(self, name: str, model: Any, sim: Any) -> bool:
        """Switch it on in the simulation ``sim`` (an explain.response.Setup:
        its ``extra`` is an identify.simulate.ExtraTerms, ``delay`` a
        (channel, seconds) pair). False when the simulator cannot carry it:
        the response check is then not made rather than made wrong."""
        if not self.simulated:
            return False
        for coef, where in self.simulated.items():
            part, field = where.split(":")
            v = model.coef.get(coef, 0.0)
            if part == "hinge":
                sim.hinge[field] = v
            else:
                setattr(sim.extra, field, v)
        return True


class Terms:
    """Terms composed with ``+``: a baseline or a search library."""

    def __init__(self, terms: tuple[Term, ...] = ()):
        self.terms = tuple(terms)

    def __add__(self, other: Term | Terms) -> Terms:
        more = other.terms if isinstance(other, Terms) else (other,)
        return Terms(self.terms + tuple(t for t in more if t not in self.terms))

    def __iter__(self) -> Iterator[Term]:
        return iter(self.terms)

    def __len__(self) -> int:
        return len(self.terms)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.terms)

    def __repr__(self) -> str:
        return " + ".join(self.names) or "Terms()"
