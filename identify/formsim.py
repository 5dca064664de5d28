"""An independent simulator of hinge recordings whose physics and
measurement chain differ in *form* from the model the fit and ``explain``
assume (Eq. 3 behind a linear-phase FIR).

It exists to test the fit and ``explain`` against model-form error: real
hinges never follow Eq. 3 exactly. Nothing here is shared with
:mod:`identify.simulate` or :mod:`identify.synthetic` (or with the
catalogue's models): the equations of motion are integrated by
``scipy.integrate.solve_ivp`` (DOP853, or LSODA where a rounded friction law
makes them stiff) with event location at velocity reversals, stick and
break-away; every concealed effect is an ODE state or term of its own.

Baseline physics (a :class:`FormHinge`):

- friction: ``"coulomb"`` (Fc*sign(v), true sticking), ``"stiction"``
  (static Fs > kinetic Fc), ``"stribeck"`` (Fc + (Fs - Fc)*exp(-(v/vs)^2),
  sticking below Fs), ``"tanh"`` and ``"arctan"`` (rounded transitions over
  a velocity scale vs, no sticking: the hinge creeps);
- stops that engage over a finite width ``stop_width`` (stiffness rising
  smoothly from K2 to K1 or K3 across [s - w/2, s + w/2]) instead of a kink.

Measurement chains (a :class:`FormChain`), all different from ours:

- ``"sigma_delta"``: a sinc^3 (CIC) decimator followed by a linear-phase
  half-band-like FIR decimator, as a sigma-delta ADC does;
- ``"analog"``: a causal 4-pole Butterworth anti-alias filter on every
  channel alike (non-linear phase);
- IEPE coupling: a 1st-order high-pass on force and/or acceleration;
- a laser's own causal 2-pole low-pass on displacement, whose low-frequency
  group delay is written as the channel's documented ``latency_s`` (as a
  vendor states it) unless ``laser_latency_documented`` is False;
- sensor noise added before the chain (so it is band-limited like real
  sensor noise), ranged per segment, and quantisation.

Concealed effects (a :class:`Concealed`): cubic stiffness, quadratic
damping, Dahl or Bouc-Wen hysteresis, a sensor delay on one channel, a
linear stiffness drift and a flexible mode.

Excitations: stepped sine (the paper's test), a sine sweep, band-limited
random and multisine. The result is an ordinary
:class:`~identify.recording.Recording` with the metadata conventions of
:mod:`identify.synthetic`, so ``identify fit`` and ``identify explain`` read
it (and :func:`write_h5` is not needed: any writer in the package takes it).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.interpolate import make_interp_spline

from .recording import Recording, Segment

# --------------------------------------------------------------------------
# Physics
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class FormHinge:
    """Nominal Eq. 3 parameters (what a fit should come close to) and the
    ways the simulated hinge departs from Eq. 3's form."""

    K1: float
    K2: float
    K3: float
    s1: float
    s2: float
    C1: float
    Fc: float
    P: float
    J: float
    friction: str = "coulomb"
    #: Static friction [N*m] for "stiction"/"stribeck" (None: Fc).
    Fs: float | None = None
    #: Velocity scale [rad/s] of the Stribeck decay or of a rounded law.
    vs: float = 0.0
    #: Width [rad] over which each stop engages (0: a kink).
    stop_width: float = 0.0

    def __post_init__(self):
        if self.friction not in FRICTION_LAWS:
            raise ValueError(f"friction must be one of {FRICTION_LAWS}, got {self.friction!r}")
        if self.friction in ("tanh", "arctan", "stribeck") and not self.vs > 0:
            raise ValueError(f"friction {self.friction!r} needs a velocity scale vs > 0")
        if not self.J > 0:
            raise ValueError(f"J must be > 0, got {self.J}")

    @property
    def static(self) -> float:
        return self.Fc if self.Fs is None else max(self.Fs, self.Fc)

    @property
    def sticks(self) -> bool:
        return self.friction in ("coulomb", "stiction", "stribeck")

    @classmethod
    def from_params(cls, p, **form) -> "FormHinge":
        """From a :class:`~identify.hinge.HingeParams` (or a dict) plus form options."""
        d = p.as_dict() if hasattr(p, "as_dict") else dict(p)
        keys = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J")
        # Any: the values are floats, the form options of several types.
        values: dict[str, Any] = {k: float(d[k]) for k in keys}
        return cls(**values, **form)


FRICTION_LAWS = ("coulomb", "stiction", "stribeck", "tanh", "arctan")


@dataclass(frozen=True)
class Concealed:
    """Physics beyond Eq. 3, implemented independently of identify.simulate.

    k3: cubic stiffness [N*m/rad^3]; c2: quadratic damping [N*m*s^2/rad^2];
    dahl_moment, dahl_stiffness: a Dahl element, z' = kh*v*(1 - z*sign(v)/Fh);
    bw_*: a Bouc-Wen element, moment bw_alpha*z with
      z' = v - bw_beta*|v|*|z|^(n-1)*z - bw_gamma*v*|z|^n;
    drift: relative stiffness change of K1, K2, K3, linear over the record;
    mode_hz, mode_inertia, mode_zeta: a flexible mode carried by the fin;
    delay_s: {channel: lag [s]} on the recorded channel (not physics).
    """

    k3: float = 0.0
    c2: float = 0.0
    dahl_moment: float = 0.0
    dahl_stiffness: float = 0.0
    bw_alpha: float = 0.0
    bw_beta: float = 0.0
    bw_gamma: float = 0.0
    bw_n: float = 1.0
    drift: float = 0.0
    mode_hz: float = 0.0
    mode_inertia: float = 0.0
    mode_zeta: float = 0.02
    delay_s: dict = field(default_factory=dict)


def _smooth_excess(x, w):
    """Excess force shape of a stop engaging over width w centred at 0:
    integral of a smoothstep stiffness ramp; equals max(x, 0) beyond w/2."""
    if isinstance(x, float):
        if x >= 0.5 * w:
            return x
        if x <= -0.5 * w:
            return 0.0
        u = x / w + 0.5
        return w * (u ** 3 - 0.5 * u ** 4)
    if w <= 0:
        return np.maximum(x, 0.0)
    u = np.clip(x / w + 0.5, 0.0, 1.0)
    return np.where(x >= 0.5 * w, x, w * (u ** 3 - 0.5 * u ** 4))


class _Physics:
    """Right-hand sides; state y = [q, v, (z), (eta, eta_d)]."""

    def __init__(self, h: FormHinge, c: Concealed, duration_s: float):
        self.h, self.c = h, c
        self.T = max(duration_s, 1e-9)
        self.has_dahl = c.dahl_moment > 0 and c.dahl_stiffness > 0
        self.has_bw = c.bw_alpha != 0
        self.has_z = self.has_dahl or self.has_bw
        self.has_mode = c.mode_hz > 0 and c.mode_inertia > 0
        self.iz = 2
        self.ie = 2 + int(self.has_z)
        self.n = self.ie + (2 if self.has_mode else 0)
        if self.has_mode:
            w = 2 * np.pi * c.mode_hz
            self.kw = c.mode_inertia * w * w
            self.cw = 2 * c.mode_zeta * c.mode_inertia * w

    def elastic(self, q, t):
        """P + stiffness moment (with the smooth stops, drift and cubic)."""
        h = self.h
        w = h.stop_width
        # K2 everywhere, plus the extra stiffness of each stop.
        f = h.K2 * (q - h.s1) + (h.K3 - h.K2) * _smooth_excess(q - h.s2, w) \
            + (h.K1 - h.K2) * (-_smooth_excess(h.s1 - q, w))
        if self.c.drift:
            f *= 1.0 + self.c.drift * t / self.T
        return h.P + f + self.c.k3 * q ** 3

    def other(self, y, t):
        """Moments on the fin other than drive, elastic and friction."""
        m = 0.0
        if self.has_z:
            z = y[self.iz]
            m += z if self.has_dahl else self.c.bw_alpha * z
        if self.has_mode:
            m -= self.kw * y[self.ie] + self.cw * y[self.ie + 1]
        return m

    def sliding_friction(self, v):
        h = self.h
        if h.friction == "tanh":
            return h.Fc * np.tanh(v / h.vs)
        if h.friction == "arctan":
            return h.Fc * (2 / np.pi) * np.arctan(v / h.vs)
        s = (1.0 if v > 0 else -1.0) if isinstance(v, float) else np.where(v > 0, 1.0, -1.0)
        if h.friction == "stribeck":
            return s * (h.Fc + (h.static - h.Fc) * np.exp(-(v / h.vs) ** 2))
        return s * h.Fc

    def z_rate(self, v, z):
        c = self.c
        if self.has_dahl:
            s = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
            return c.dahl_stiffness * v * (1.0 - z * s / c.dahl_moment)
        az = abs(z)
        return v - c.bw_beta * abs(v) * az ** (c.bw_n - 1) * z - c.bw_gamma * v * az ** c.bw_n

    def rhs(self, t, y, M, direction):
        """Sliding (direction +-1, or 0 for a law without sticking)."""
        q, v = float(y[0]), float(y[1])
        fr = self.sliding_friction(v) if direction == 0 else (
            direction * self.h.Fc if self.h.friction in ("coulomb", "stiction")
            else self.sliding_friction(v if v * direction > 0 else direction * 1e-300))
        net = M(t) - self.elastic(q, t) - self.other(y, t) - self.h.C1 * v \
            - self.c.c2 * v * abs(v) - fr
        a = net / self.h.J
        dy = np.empty(self.n)
        dy[0], dy[1] = v, a
        if self.has_z:
            dy[self.iz] = self.z_rate(v, y[self.iz])
        if self.has_mode:
            e, ed = y[self.ie], y[self.ie + 1]
            dy[self.ie] = ed
            dy[self.ie + 1] = -a - (self.kw * e + self.cw * ed) / self.c.mode_inertia
        return dy

    def effect(self, t, Y):
        """Moment of the concealed physics (cubic, quadratic, hysteresis,
        drift and the mode's reaction), vectorised over samples."""
        q, v = Y[0], Y[1]
        c, h = self.c, self.h
        e = c.k3 * q ** 3 + c.c2 * v * np.abs(v)
        if self.has_z:
            e = e + (Y[self.iz] if self.has_dahl else c.bw_alpha * Y[self.iz])
        if self.has_mode:
            e = e - (self.kw * Y[self.ie] + self.cw * Y[self.ie + 1])
        if c.drift:
            w = h.stop_width
            base = h.K2 * (q - h.s1) + (h.K3 - h.K2) * _smooth_excess(q - h.s2, w) \
                - (h.K1 - h.K2) * _smooth_excess(h.s1 - q, w)
            e = e + base * c.drift * t / self.T
        return e

    def acceleration(self, t, Y, mode, M):
        """Vectorised over samples: Y is (n_state, n), mode +-1 sliding,
        0 stuck, 2 a law without sticking."""
        h = self.h
        q, v = Y[0], Y[1]
        if h.friction in ("coulomb", "stiction"):
            fr = np.where(mode == 2, 0.0, mode) * h.Fc
        else:
            vv = np.where((mode == 1) | (mode == -1), np.where(v * mode > 0, v, mode * 1e-300), v)
            fr = self.sliding_friction(vv)
        net = M.vector(t) - self.elastic(q, t) - self.other(Y, t) - h.C1 * v - self.c.c2 * v * np.abs(v) - fr
        return np.where(mode == 0, 0.0, net / h.J)

    def stuck_drive(self, t, y, M):
        """Moment the friction must hold while stuck (v = 0)."""
        return M(t) - self.elastic(y[0], t) - self.other(y, t)

    def rhs_stuck(self, t, y, M):
        dy = np.zeros(self.n)
        if self.has_mode:
            e, ed = y[self.ie], y[self.ie + 1]
            dy[self.ie] = ed
            dy[self.ie + 1] = -(self.kw * e + self.cw * ed) / self.c.mode_inertia
        return dy


def integrate(h: FormHinge, drive, t_grid, *, concealed: Concealed | None = None,
              rtol=1e-8, breaks=(), return_effect=False):
    """Integrate the hinge driven by ``drive(t)`` [N*m] over ``t_grid``.

    ``breaks``: times where the drive is not smooth (the solver restarts
    there). Returns (q, v, a, stuck) on ``t_grid``; ``a`` is evaluated from
    the equations of motion at each reported state. With ``return_effect``
    the concealed physics' moment is returned fifth.
    """
    c = concealed or Concealed()
    t_grid = np.asarray(t_grid, float)
    ph = _Physics(h, c, t_grid[-1] - t_grid[0])
    y = np.zeros(ph.n)
    out = np.zeros((len(t_grid), ph.n))
    mode = np.zeros(len(t_grid), int)        # +-1 sliding, 0 stuck, 2 smooth law
    t = float(t_grid[0])
    t_end = float(t_grid[-1])
    stops = sorted({float(b) for b in breaks if t < b < t_end} | {t_end})
    smooth = not h.sticks
    state = 2 if smooth else 0               # start at rest: stuck (or smooth)
    vscale = 1e-9
    i_next = 0
    while t < t_end:
        t_stop = next(b for b in stops if b > t)
        sel = (t_grid >= t) & (t_grid <= t_stop)
        sel[:i_next] = False
        te = t_grid[sel]
        # The span's end is always evaluated: the next span starts from it.
        te_ext = te if len(te) and te[-1] == t_stop else np.append(te, t_stop)
        if state == 2:
            sol = solve_ivp(lambda tt, yy: ph.rhs(tt, yy, drive, 0), (t, t_stop), y, method="LSODA",
                            t_eval=te_ext, rtol=rtol, atol=_atol(h, ph.n))
            ev = None
        elif state == 0:
            hold = h.static

            breakaway = _Event(lambda tt, yy: abs(ph.stuck_drive(tt, yy, drive)) - hold, direction=1)
            if abs(ph.stuck_drive(t, y, drive)) > hold:
                state = 1 if ph.stuck_drive(t, y, drive) > 0 else -1
                continue
            sol = solve_ivp(lambda tt, yy: ph.rhs_stuck(tt, yy, drive), (t, t_stop), y,
                            method="DOP853", t_eval=te_ext, events=breakaway, rtol=rtol,
                            atol=_atol(h, ph.n), max_step=min(_max_step(drive), (t_stop - t) / 100))
            ev = sol.t_events[0]
        else:
            d = state

            # Used within this span only, so the closure's d is this span's.
            reversal = _Event(lambda tt, yy: d * yy[1] + vscale, direction=-1)
            sol = solve_ivp(lambda tt, yy: ph.rhs(tt, yy, drive, d), (t, t_stop), y, method="DOP853",
                            t_eval=te_ext, events=reversal, rtol=rtol, atol=_atol(h, ph.n))
            ev = sol.t_events[0]
        if not sol.success:
            raise RuntimeError(f"formsim: integration failed at t = {t:.6f} s: {sol.message}")
        k = min(len(sol.t), len(te))
        if k:
            idx = np.flatnonzero(sel)[:k]
            out[idx] = np.asarray(sol.y)[:, :k].T
            mode[idx] = state
            i_next = idx[-1] + 1
        if ev is not None and len(ev):
            t = float(ev[0])
            y = sol.y_events[0][0].copy()
            if state == 0:
                state = 1 if ph.stuck_drive(t, y, drive) > 0 else -1
            else:
                y[1] = 0.0
                net = ph.stuck_drive(t, y, drive)
                state = 0 if abs(net) <= h.static else (1 if net > 0 else -1)
        else:
            t = t_stop
            y = np.asarray(sol.y)[:, -1].copy()
            if not smooth and state != 0 and abs(y[1]) < vscale:
                state = 0
    q, v = out[:, 0], out[:, 1]
    a = ph.acceleration(t_grid, out.T, mode, drive)
    if return_effect:
        return q, v, a, mode == 0, ph.effect(t_grid, out.T)
    return q, v, a, mode == 0


def _atol(h, n):
    return np.array([1e-10, 1e-8] + [1e-10] * (n - 2))


def _max_step(drive):
    return getattr(drive, "max_step", np.inf)


class _Event:
    """A terminal ``solve_ivp`` event: the function, stopping the
    integration where it crosses zero in ``direction``."""

    terminal = True

    def __init__(self, fn: Callable[[float, np.ndarray], float], direction: int):
        self.fn, self.direction = fn, direction

    def __call__(self, t, y):
        return self.fn(t, y)


# --------------------------------------------------------------------------
# Excitations
# --------------------------------------------------------------------------

@dataclass
class Drive:
    """A drive moment as a function of time (``vector``: numpy, any shape),
    with the plan of its segments: (index, kind, t_first, t_last, f, level)."""

    vector: Callable[[Any], Any]
    duration_s: float
    segments: list
    breaks: list
    max_step: float = np.inf
    #: Fast pure-float version for the integrator (None: use ``vector``).
    scalar: Callable[[float], float] | None = None

    def __call__(self, t):
        if self.scalar is not None:
            return self.scalar(t)
        return float(self.vector(np.float64(t)))


def _ramp(t, tr):
    """Raised-cosine soft start over tr seconds (a controller's ramp)."""
    return np.where(t < tr, 0.5 * (1 - np.cos(np.pi * np.clip(t, 0, tr) / tr)), 1.0)


def stepped_sine(frequencies_hz, levels, *, order=None, min_duration_s=1.0, settle_s=0.3,
                 rest_s=0.2, min_cycles=8, settle_cycles=3, ramp_cycles=1.0) -> Drive:
    """Dwells at each (frequency, level), each started with a raised-cosine
    ramp over ``ramp_cycles``, settled over whole cycles and then recorded
    over whole cycles, with a rest of zero moment after each."""
    combos = [(f, a) for f in frequencies_hz for a in levels]
    idx = list(order) if order is not None else list(range(len(combos)))
    parts, segs, breaks = [], [], []
    t0 = 0.0
    for k in idx:
        f, a = combos[k]
        n_cyc = max(min_cycles, int(np.ceil(min_duration_s * f)))
        t_set = np.ceil(max(settle_s, settle_cycles / f) * f) / f
        t_rec = n_cyc / f
        parts.append((t0, t0 + t_set + t_rec, f, a, ramp_cycles / f))
        segs.append((k, "sine", t0 + t_set, t0 + t_set + t_rec, f, a))
        breaks += [t0, t0 + t_set + t_rec]
        t0 += t_set + t_rec + rest_s
    P = np.array(parts)

    def vector(t):
        t = np.asarray(t, float)
        i = np.clip(np.searchsorted(P[:, 0], t, side="right") - 1, 0, len(P) - 1)
        s, e, f, a, tr = (P[i, j] for j in range(5))
        on = (t >= s) & (t <= e)
        return np.where(on, a * np.sin(2 * np.pi * f * (t - s)) * _ramp(t - s, tr), 0.0)

    starts = [p[0] for p in parts]

    def scalar(t):
        i = bisect.bisect_right(starts, t) - 1
        if i < 0:
            return 0.0
        s, e, f, a, tr = parts[i]
        if t > e:
            return 0.0
        u = t - s
        x = a * math.sin(2 * math.pi * f * u)
        return x * 0.5 * (1 - math.cos(math.pi * u / tr)) if u < tr else x
    # While the hinge sticks the state does not move, so the solver's steps
    # would grow without bound and step over a break-away: keep them short.
    return Drive(vector=vector, duration_s=t0, segments=segs, breaks=breaks, scalar=scalar,
                 max_step=0.02 / max(frequencies_hz))


def sweep(f0_hz, f1_hz, level, duration_s, *, log=True, settle_s=0.5, rest_s=0.2) -> Drive:
    """A sine sweep from f0 to f1 (log or linear) over ``duration_s``, after
    a settle dwell at f0 (ramped in)."""
    T = float(duration_s)
    k = np.log(f1_hz / f0_hz) / T
    ts = np.ceil(settle_s * f0_hz) / f0_hz

    def phase(u):
        if log:
            return 2 * np.pi * f0_hz * np.expm1(k * u) / k
        return 2 * np.pi * (f0_hz * u + 0.5 * (f1_hz - f0_hz) / T * u * u)

    def vector(t):
        t = np.asarray(t, float)
        u = np.clip(t - ts, 0.0, T)
        x = np.where(t < ts, np.sin(2 * np.pi * f0_hz * t) * _ramp(t, 1.0 / f0_hz), np.sin(phase(u)))
        return np.where(t <= ts + T, level * x, 0.0)
    return Drive(vector=vector, duration_s=ts + T + rest_s,
                 segments=[(0, "sweep", ts, ts + T, np.nan, level)], breaks=[ts + T],
                 max_step=0.05 / f1_hz)


def multisine(f_lo_hz, f_hi_hz, rms, duration_s, *, seed=0, df_hz=None, settle_s=0.5,
              rest_s=0.2) -> Drive:
    """A random-phase multisine, flat amplitude over [f_lo, f_hi]."""
    df = df_hz or max(f_lo_hz / 4, 1.0 / duration_s)
    f = np.arange(np.ceil(f_lo_hz / df), np.floor(f_hi_hz / df) + 1) * df
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(f))
    amp = rms * np.sqrt(2.0 / len(f))
    T = settle_s + duration_s

    def vector(t):
        t = np.asarray(t, float)
        x = np.zeros(t.shape)
        for fk, pk in zip(f, ph):
            x = x + np.sin(2 * np.pi * fk * t + pk)
        return np.where(t <= T, amp * x * _ramp(t, 0.1), 0.0)
    return Drive(vector=vector, duration_s=T + rest_s, segments=[(0, "random", settle_s, T, np.nan, rms)],
                 breaks=[T], max_step=0.05 / f_hi_hz)


def random_drive(f_lo_hz, f_hi_hz, rms, duration_s, *, seed=0, settle_s=0.5, rest_s=0.2) -> Drive:
    """Band-limited Gaussian noise as a smooth (quintic spline) function of time."""
    rate = 20 * f_hi_hz
    T = settle_s + duration_s
    n = int(np.ceil(T * rate)) + 8
    b, a = signal.butter(4, [f_lo_hz, f_hi_hz], btype="bandpass", fs=rate)
    x = signal.filtfilt(b, a, np.random.default_rng(seed).normal(size=n + 2000))[1000:1000 + n]
    x *= rms / np.std(x)
    spl = make_interp_spline(np.arange(n) / rate, x, k=5)

    def vector(t):
        t = np.asarray(t, float)
        return np.where(t <= T, spl(np.clip(t, 0, T)) * _ramp(t, 0.1), 0.0)
    return Drive(vector=vector, duration_s=T + rest_s, segments=[(0, "random", settle_s, T, np.nan, rms)],
                 breaks=[T], max_step=0.1 / f_hi_hz)


# --------------------------------------------------------------------------
# Measurement chain
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class FormChain:
    """The measurement chain between the physics and the file.

    adc: "sigma_delta" (sinc^3 + FIR decimation) or "analog" (4-pole
    Butterworth at ``aa_cutoff_frac`` * fs, causal).
    iepe_hz: {channel: 1st-order high-pass corner [Hz]} (e.g. force, acceleration).
    laser_lp_hz: corner of the laser's own 2-pole low-pass (0: none); its
    group delay at DC is written as ``latency_s`` in the displacement
    channel's calibration when ``laser_latency_documented``.
    """

    adc: str = "sigma_delta"
    aa_cutoff_frac: float = 0.42
    iepe_hz: dict = field(default_factory=dict)
    laser_lp_hz: float = 0.0
    laser_latency_documented: bool = True
    noise_frac: float = 0.01
    adc_bits: int = 24
    range_margin: float = 1.25


def _sigma_delta(x, oversample):
    """Decimate by ``oversample`` (a multiple of 4): sinc^3 (CIC) down to
    four times the output rate, then a linear-phase FIR (no droop
    compensation, so the sinc^3 droop stays) to the output rate. Both group
    delays are removed (the FIR also takes out the CIC's half sample), as a
    digitizer aligns its samples to the trigger."""
    R = oversample // 4
    y = np.asarray(x, float)
    lag = 0.0                                   # in samples at 4*fs
    if R > 1:
        box = np.ones(R) / R
        for _ in range(3):
            y = np.convolve(y, box)
        d = 3 * (R - 1)                         # delay in input samples
        y = y[d // 2: d // 2 + len(x)][::R]
        lag = (d / 2 - d // 2) / R
    n_taps = 255
    k = np.arange(n_taps) - (n_taps - 1) / 2 + lag
    cut = 0.42 / 4                              # 0.42*fs at a rate of 4*fs, in cycles/sample
    taps = 2 * cut * np.sinc(2 * cut * k) * np.kaiser(n_taps, 8.0)
    taps /= taps.sum()
    y = np.convolve(y, taps, mode="same")
    return y[::4]


def _analog_aa(x, rate, cutoff_hz):
    b, a = signal.butter(4, cutoff_hz, fs=rate)
    return signal.lfilter(b, a, x)


def _highpass(x, rate, fc):
    b, a = signal.butter(1, fc, btype="highpass", fs=rate)
    return signal.lfilter(b, a, x)


def _laser(x, rate, fc):
    b, a = signal.butter(2, fc, fs=rate)
    # Group delay at DC of a 2-pole Butterworth: sqrt(2)/(2*pi*fc).
    return signal.lfilter(b, a, x), np.sqrt(2) / (2 * np.pi * fc)


# --------------------------------------------------------------------------
# The recording
# --------------------------------------------------------------------------

def simulate(h: FormHinge, drive: Drive, *, sample_rate_hz=5000.0, oversample=8,
             chain: FormChain | None = None, concealed: Concealed | None = None,
             arm_length_m: float | None = 0.1,
             channels=("force", "displacement", "acceleration"), seed=0,
             source="<formsim>", rtol=1e-8, return_truth=False):
    """A recording of ``h`` under ``drive`` through ``chain``; with
    ``return_truth``, also the true states at the output samples (before the
    chain: moment, angle, rate, acceleration, stuck, and the concealed
    physics' moment ``effect``)."""
    chain = chain or FormChain()
    c = concealed or Concealed()
    if oversample % 4:
        raise ValueError(f"oversample must be a multiple of 4, got {oversample}")
    fs = float(sample_rate_hz)
    rate = fs * oversample
    n_out = int(np.floor(drive.duration_s * fs))
    t = np.arange(n_out * oversample) / rate
    q, v, a, stuck, eff = integrate(h, drive, t, concealed=c, rtol=rtol, breaks=drive.breaks,
                                    return_effect=True)
    m = drive.vector(t)
    L = arm_length_m
    truth = {"moment": m, "angle": q, "angular_velocity": v, "angular_acceleration": a}
    tip = {"force": ("moment", 1.0 / L if L else 1.0), "displacement": ("angle", L or 1.0),
           "velocity": ("angular_velocity", L or 1.0),
           "acceleration": ("angular_acceleration", L or 1.0)}
    labels = np.full(n_out, -1)
    segs: list[Segment] = []
    for k, kind, ta, tb, f, lev in drive.segments:
        first, last = int(np.ceil(ta * fs)), min(int(np.floor(tb * fs)) - 1, n_out - 1)
        labels[first:last + 1] = len(segs)
        segs.append(Segment(index=k, kind=kind, first=first, last=last, frequency_hz=float(f),
                            target_level=float(lev), achieved_level=float(lev), level_units="N*m"))
    rng = np.random.default_rng(seed)
    out, calib = {}, {}
    for name in channels:
        rot = tip[name][0] if L else (tip[name][0] if name in tip else name)
        x = truth[rot] * (tip[name][1] if L and name in tip else 1.0)
        out_name = name if L else rot
        cal = {}
        delay = c.delay_s.get(out_name, c.delay_s.get(name, 0.0))
        if delay:
            spl = make_interp_spline(t, x, k=3)
            x = spl(np.maximum(t - delay, 0.0))
        if name in ("displacement", "angle") and chain.laser_lp_hz > 0:
            x, lat = _laser(x, rate, chain.laser_lp_hz)
            if chain.laser_latency_documented:
                cal["latency_s"] = float(lat)
        hp = chain.iepe_hz.get(name, chain.iepe_hz.get(rot, 0.0))
        if hp:
            x = _highpass(x, rate, hp)
        y = _adc(x, chain, oversample, rate, fs)[:n_out]
        # Sensor noise is white before the chain, so the file's is band-limited
        # by it; scaled so its std is noise_frac of the segment's RMS.
        nz = _adc(rng.normal(size=len(x)), chain, oversample, rate, fs)[:n_out]
        nz /= max(np.std(nz), 1e-300)
        y = y + nz * _noise_std(y, labels, chain.noise_frac)
        rng_v = chain.range_margin * np.max(np.abs(y))
        lsb = 2 * rng_v / 2 ** chain.adc_bits
        out[out_name] = np.clip(np.round(y / lsb) * lsb, -rng_v, rng_v)
        if cal:
            calib[out_name] = cal
    rests = []
    for s in segs:
        nxt = min((o.first for o in segs if o.first > s.last), default=n_out)
        gap_end = min(nxt - 1, n_out - 1)
        # Only a stretch of zero drive is a rest.
        zero = drive.vector(np.arange(s.last + 1, gap_end + 1) / fs) == 0.0
        if zero.any():
            i0 = s.last + 1 + int(np.argmax(zero))
            i1 = s.last + 1 + len(zero) - 1 - int(np.argmax(zero[::-1]))
            if i1 > i0:
                rests.append(Segment(index=-1, kind="rest", first=i0, last=i1))
    meta = {"generator": "identify.formsim.simulate", "seed": seed,
            "noise_frac": chain.noise_frac, "sample_rate_hz": fs,
            "form": {k: v for k, v in asdict(h).items() if k in ("friction", "Fs", "vs", "stop_width")},
            "chain": {"adc": chain.adc, "iepe_hz": dict(chain.iepe_hz), "laser_lp_hz": chain.laser_lp_hz}}
    rec = Recording(source=source, sample_rate_hz=fs, channels=out,
                    segments=sorted(segs + rests, key=lambda s: s.first), metadata=meta,
                    arm_length_m=L, calibration=calib)
    if not return_truth:
        return rec
    d = slice(None, n_out * oversample, oversample)
    truth = {"moment": m[d], "angle": q[d], "angular_velocity": v[d], "angular_acceleration": a[d],
             "stuck": stuck[d], "effect": eff[d], "labels": labels}
    return rec, truth


def _adc(x, chain, oversample, rate, fs):
    if chain.adc == "sigma_delta":
        return _sigma_delta(x, oversample)
    if chain.adc == "analog":
        return _analog_aa(x, rate, chain.aa_cutoff_frac * fs)[::oversample]
    raise ValueError(f"adc must be 'sigma_delta' or 'analog', got {chain.adc!r}")


def _noise_std(y, labels, frac):
    """Noise ranged per recorded segment (rests get the quietest floor)."""
    std = np.empty(len(y))
    floor = np.inf
    for k in np.unique(labels[labels >= 0]):
        m = labels == k
        std[m] = frac * np.sqrt(np.mean(y[m] ** 2))
        floor = min(floor, std[m][0])
    std[labels < 0] = floor if np.isfinite(floor) else frac * np.sqrt(np.mean(y ** 2))
    return std
