"""The catalogue of physics that ``identify explain`` can name.

Each term is a model that can be added to any baseline and fitted: columns
of the restoring-moment regression built from the recording's states, with
at most one nonlinear parameter searched on a grid (the columns then enter
linearly). Names follow the issue exactly.

Baseline terms: ``inertia``, ``offset`` (a linear model's constant),
``preload``, ``viscous_damping``, ``coulomb_friction``, ``linear_stiffness``,
``freeplay`` (bilinear stiffness with the gap s1..s2).
Left-out physics: ``cubic_stiffness``, ``quadratic_damping``, ``hysteresis``,
``sensor_delay``, ``parameter_drift``, ``unmodelled_mode``.

States come in pieces: one averaged excitation cycle per sine segment
(periodic, so filters and integrals wrap around) or stretches of raw samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .hinge import stiffness_basis
from .spectral import band_gain


@dataclass
class Piece:
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    load: np.ndarray
    rate_hz: float
    periodic: bool
    edge_hz: float          # analysis band edge (Gaussian, gain 1/2)
    time_s: float           # mid time of the piece in the recording
    segment: int            # index into the prepared segment list
    keep: np.ndarray        # samples fit for comparison

    def filt(self, x, H):
        """x through the transfer function H(f), periodically or on a mirror
        extension."""
        if self.periodic:
            n_fft = len(x)
            X = np.fft.rfft(x)
        else:
            n_fft = 2 * len(x)
            X = np.fft.rfft(np.concatenate([x, x[::-1]]))
        f = np.fft.rfftfreq(n_fft, 1.0 / self.rate_hz)
        return np.fft.irfft(X * H(f), n_fft)[:len(x)]

    def in_band(self, x):
        """A pointwise nonlinear column through the analysis band, as the
        recording went through it: model and recording compared alike."""
        return self.filt(x, lambda f: band_gain(f, self.edge_hz))


@dataclass
class Context:
    pieces: list
    rotational: bool
    duration_s: float
    breaks: tuple | None = None
    elastic: list | None = None   # per piece: current elastic law at q
    slope: list | None = None     # per piece: its local slope
    inertia: float = 0.0
    #: sensor_delay:<channel> -> its column over the kept samples (built by
    #: explain through the whole pipeline, see explain.delay_column).
    delay_cols: dict = field(default_factory=dict)
    #: Columns that depend on the states only, by (term, nonlinear value).
    cache: dict = field(default_factory=dict)
    #: Largest |q| and |q'| over the record (decoy columns are built in them).
    scales: tuple = (1.0, 1.0)

    def stack(self, attr):
        return np.concatenate([getattr(p, attr)[p.keep] for p in self.pieces])


@dataclass(frozen=True)
class Term:
    name: str
    grid: tuple | None = None     # grid of the one nonlinear parameter
    nl_name: str | None = None    # its name in the results


#: Decoys: one-coefficient shapes of the states that name no physics. The
#: rule asks every candidate to beat all of them: where a generic shape
#: lowers the held-out error as much, the residual is form error of the
#: model (friction, stops, chain, derivation), which any flexible column
#: partly absorbs, not the physics a candidate names. None is close to a
#: catalogue term within the span of a baseline (q|q| or sin q would be a
#: cubic, q'^3 a quadratic damper, and would reject true findings by chance).
DECOYS = ("decoy:q2", "decoy:q2_qd", "decoy:q_qd", "decoy:absqd")

#: Terms whose columns are pointwise nonlinear functions of the states.
POINTWISE = {"coulomb_friction", "freeplay", "cubic_stiffness", "quadratic_damping", "hysteresis",
             *DECOYS}


def columns(term: str, ctx: Context, nl=None) -> dict:
    """Columns of ``term`` over the kept samples of all pieces."""
    if term in ctx.delay_cols:
        return {"delay_s": ctx.delay_cols[term]}
    key = (term, _hashable(nl))
    cacheable = term not in ("parameter_drift",)
    if cacheable and key in ctx.cache:
        return ctx.cache[key]
    parts = [piece_columns(term, ctx, k, p, nl) for k, p in enumerate(ctx.pieces)]
    out = {name: np.concatenate([d[name] for d in parts]) for name in parts[0]}
    if cacheable:
        if len(ctx.cache) > 256:
            ctx.cache.clear()
        ctx.cache[key] = out
    return out


def _hashable(nl):
    if isinstance(nl, dict):
        return tuple(sorted((k, _hashable(v)) for k, v in nl.items()))
    if isinstance(nl, list):
        return tuple(nl)
    return nl


def piece_columns(term, ctx, k, p: Piece, nl):
    cols = _raw_columns(term, ctx, k, p, nl)
    if term in POINTWISE:
        cols = {n: p.in_band(c) for n, c in cols.items()}
    return {n: c[p.keep] for n, c in cols.items()}


def _raw_columns(term, ctx, k, p: Piece, nl):
    q, qd = p.q, p.qd
    if term == "inertia":
        return {"J": p.qdd}
    if term in ("offset", "preload"):
        return {"P": np.ones_like(q)}
    if term == "viscous_damping":
        return {"C1": qd}
    if term == "coulomb_friction":
        return {"Fc": np.sign(qd)}
    if term == "linear_stiffness":
        return {"K": q}
    if term == "freeplay":
        s1, s2 = nl if nl is not None else ctx.breaks
        a, b, c = stiffness_basis(q, s1, s2)
        return {"K1": a, "K2": b, "K3": c}
    if term == "cubic_stiffness":
        return {"k3": q ** 3}
    if term == "quadratic_damping":
        return {"c2": qd * np.abs(qd)}
    if term.startswith("decoy:"):
        return {"decoy": decoy(term, q, qd, ctx)}
    if term == "parameter_drift":
        # The elastic law the drift was found against (frozen in ``nl`` so
        # the column stays what it was fitted with), scaled by time: the
        # coefficient is the relative stiffness change from start to end.
        t = p.time_s / ctx.duration_s - 0.5
        return {"stiffness_change": elastic_law(nl, q) * t}
    if term == "hysteresis":
        if isinstance(nl, dict) and nl.get("form") in ("bouc_wen", "iwan"):
            from .hysteresis import state
            return {"kh": state(q, qd, nl, periodic=p.periodic)}
        return {"Fh": dahl(q, qd, nl, periodic=p.periodic)}
    if term == "unmodelled_mode":
        return {"mode_inertia": transmitted(p, nl)}
    if term.startswith("sensor_delay:"):
        return {"delay_s": delay_column(ctx, k, p, term.split(":", 1)[1])}
    raise KeyError(term)


def decoy(term, q, qd, ctx):
    """A decoy column, in the record's own scales (so its size is that of
    the state it shapes)."""
    qs, vs = ctx.scales
    x, v = q / qs, qd / vs
    f = {"decoy:q2": lambda: x * x, "decoy:q_absq": lambda: x * np.abs(x), "decoy:q2_qd": lambda: x * x * v,
         "decoy:qd3": lambda: v ** 3, "decoy:sin_q": lambda: np.sin(np.pi * x / 2),
         "decoy:cos_q": lambda: np.cos(np.pi * x / 2), "decoy:q_qd": lambda: x * v,
         "decoy:absqd": lambda: np.abs(v)}[term]
    return f()


def elastic_law(law, q):
    """Elastic moment (no preload) of a frozen law {"K1".., "breaks"} or {"K"..}."""
    if law.get("breaks") is not None:
        s1, s2 = law["breaks"]
        a, b, c = stiffness_basis(q, s1, s2)
        e = law["K1"] * a + law["K2"] * b + law["K3"] * c
    else:
        e = law.get("K", 0.0) * q
    return e + law.get("k3", 0.0) * q ** 3


def dahl(q, qd, rate, *, periodic=False):
    """Dahl state z in [-1, 1] along the measured path,
    dz/dq = rate*(1 - z*sign(qd)).

    ``rate`` = pre-sliding stiffness over saturation moment [1/rad]: the
    joint is elastic for about 1/rate after each reversal, then slides.
    Between reversals the law has the closed form
    z = s - (s - z0)*exp(-rate*s*(q - q0)), so only reversals are stepped
    through one by one. A periodic piece is run twice and the second pass
    kept, so its start state is the steady one.
    """
    if periodic:
        return dahl(np.concatenate([q, q]), np.concatenate([qd, qd]), rate)[len(q):]
    s = np.where(qd >= 0, 1.0, -1.0)
    bounds = np.concatenate([[0], np.flatnonzero(s[1:] != s[:-1]) + 1, [len(q)]])
    z = np.empty(len(q))
    z0, q0 = 0.0, q[0]
    for a, b in zip(bounds[:-1], bounds[1:]):
        sg = s[a]
        part = sg - (sg - z0) * np.exp(np.clip(-rate * sg * (q[a:b] - q0), -700, 700))
        z[a:b] = np.clip(part, -1.0, 1.0)
        z0, q0 = z[b - 1], q[b - 1]
    return z


def transmitted(p: Piece, f_mode, zeta=0.02):
    """What a wing mode at ``f_mode`` carried by the fin adds to its
    acceleration: the fin's acceleration through the base-excitation
    transmissibility minus one. Nearly zero far below the mode: there the
    mode only adds inertia, which J takes up."""
    w = 2 * np.pi * f_mode

    def H(f):
        s = 2j * np.pi * f
        return (2 * zeta * w * s + w * w) / (s * s + 2 * zeta * w * s + w * w) - 1.0

    return p.filt(p.qdd, H)


def delay_column(ctx, k, p: Piece, channel):
    """First-order effect of ``channel`` lagging the others by a small delay
    tau on the restoring-moment balance (coefficient = tau in seconds).

    A lagging position reads x(t - tau) ~ x - tau*x', so the true elastic
    moment is the modelled one plus tau*slope*x': the delay looks like a
    negative damping scaled by the local stiffness. A lagging acceleration
    adds tau*J*x''', a lagging force -tau*M'.
    """
    d = lambda x: p.filt(x, lambda f: 2j * np.pi * f)
    if channel in ("displacement", "angle"):
        return ctx.slope[k] * p.qd
    if channel in ("acceleration", "angular_acceleration"):
        return ctx.inertia * d(p.qdd)
    if channel in ("force", "moment"):
        return -d(p.load)
    raise KeyError(channel)


BASELINES = {
    "hinge": ("inertia", "preload", "viscous_damping", "coulomb_friction", "freeplay"),
    "linear": ("inertia", "offset", "viscous_damping", "linear_stiffness"),
}

#: Left-out physics, with the grids of their nonlinear parameters.
LEFT_OUT = (
    Term("cubic_stiffness"),
    Term("quadratic_damping"),
    Term("hysteresis", grid=tuple(np.geomspace(20.0, 5000.0, 14)), nl_name="rate_per_rad"),
    Term("parameter_drift"),
    # Spaced by about twice the assumed damping ratio (4 %): a resonance is
    # a dip that narrow in the cost, and a coarser grid steps over it.
    Term("unmodelled_mode", grid=tuple(np.geomspace(20.0, 2000.0, 120)), nl_name="frequency_hz"),
)
#: Baseline physics, candidates when a weaker baseline lacks them.
BASELINE_TERMS = (Term("preload"), Term("viscous_damping"), Term("coulomb_friction"), Term("freeplay"))
