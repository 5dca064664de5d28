"""The one physics engine under every simulated instrument.

Signal path (paper Fig. 3): function generator -> voltage amplifier (gain,
rails, current limit, latched trips) -> shaker coil (R, L, back-EMF Bl*v) ->
armature on its suspension -> stinger (spring + damper) -> fin tip. The fin
is one rotation theta about the hinge axis:

    J * theta_ddot = L * F_stinger - f(theta, theta_dot) [- L*F_wing - m_extra]

with f from Eq. 3 (``identify.hinge``). Coulomb friction sticks for real:
when theta_dot reaches 0 and |net moment| <= Fc the fin is held (theta_dot
and theta_ddot exactly 0) until the net moment exceeds Fc.

Between events the rig is linear (``physics_linear``) and is solved exactly
on the 51.2 kS/s grid, a window at a time. An event (a break point crossed,
theta_dot reaching 0, stick, break-away, current limit on/off) is the first
sample where a regime constraint goes negative; it is located inside that
sample interval (first root of the cubic Hermite of the constraint, state by
Hermite interpolation, ~1e-12 relative for the fin modes), and the rest of
the interval is solved exactly in the new regime. So every sample satisfies
the equations of the regime it is in (Eq. 3 holds to ~1e-13 N*m), and the
trajectory matches an independent event-located ODE solver to ~1e-10 rad.

Sensors (``sensors``): force sensor = stinger force into the fin; laser =
tip displacement x = L*theta (small-angle, < 0.02 % from L*sin(theta) at
0.03 rad); accelerometer = tangential tip acceleration L*theta_ddot
(centripetal L*theta_dot^2 is across its axis and ignored).
"""

from __future__ import annotations

import collections

import numpy as np
from scipy.linalg.lapack import dtrtrs as _dtrtrs

from .config import RigConfig
from .extra_physics import DRIFT_MIN_INTERVAL_S, DRIFT_STEP, SmoothExtras, drift_scale
from .physics_generator import FunctionGenerator
from .physics_linear import (
    ELEC_CLAMP_NEG,
    ELEC_CLAMP_POS,
    ELEC_FREE,
    ELEC_OFF,
    OM,
    TH,
    U_M,
    U_V,
    VA,
    XA,
    XW,
    I,
    LinearRig,
    Regime,
    region_of,
)
from .sensors import SensorChain
from .shaker import Amplifier

MIN_WINDOW = 64


class RigPhysics:
    """Stateful time-stepping simulation of the whole rig."""

    def __init__(self, config: RigConfig | None = None):
        self.config = cfg = config if config is not None else RigConfig()
        self.fs = float(cfg.sample_rate_hz)
        self.h = 1.0 / self.fs
        seeds = np.random.SeedSequence(cfg.seed).spawn(2)
        self.generator = FunctionGenerator(self.fs, cfg.generator, np.random.default_rng(seeds[0]))
        self.amplifier = Amplifier(cfg.amplifier)
        self.sensors = SensorChain(cfg, np.random.default_rng(seeds[1]))
        self.extras = SmoothExtras(cfg.extra)
        self._scale = drift_scale(cfg.extra.stiffness_drift, 0.0)
        self._drift_t = 0.0
        self.lin = LinearRig(cfg, self._scale)
        self._sample = 0
        self._x = self._initial_state()
        self._z = 0.0                       # Bouc-Wen state [rad]
        self._m_prev = self._m_now = float(self.extras.moment(self._x[TH], self._x[OM], self._z)) \
            if self.extras.active else 0.0
        self._clamp_samples = 0
        self._trip_samples = max(1, int(round(cfg.amplifier.overcurrent_trip_s * self.fs)))
        self._window = 256
        self._spacings: collections.deque = collections.deque(maxlen=6)
        self._reg = self._classify(self._x)
        #: Counters for diagnostics and tests.
        self.event_counts: dict[str, int] = {}
        self.chatter_intervals = 0

    # ------------------------------------------------------------------ setup

    def _initial_state(self) -> np.ndarray:
        cfg, lin = self.config, self.lin
        x = np.zeros(lin.n)
        th = cfg.initial_angle_rad
        x[TH] = th
        # Armature where suspension and stinger balance with the fin at theta0.
        x[XA] = lin.kst * lin.L * th / (lin.ksu + lin.kst)
        if lin.wing:
            x[XW] = lin.L * th
        return x

    def _regime(self, region: int, fin: int, elec: str, theta_stuck: float = 0.0) -> Regime:
        return self.lin.regime(region, fin, elec, theta_stuck)

    def _elec_mode(self, x) -> str:
        if not self.amplifier.active:
            return ELEC_OFF
        return ELEC_FREE

    def _classify(self, x: np.ndarray, m_extra: float | None = None) -> Regime:
        """The regime a state is in (used at start-up and after external changes)."""
        p = self.lin.hinge
        m = self._m_now if m_extra is None else m_extra
        region = region_of(p, x[TH])
        elec = self._elec_mode(x)
        if elec == ELEC_OFF:
            x[I] = 0.0
        if x[OM] > 0:
            return self._regime(region, 1, elec)
        if x[OM] < 0:
            return self._regime(region, -1, elec)
        N = self.lin.net_moment(x, m)
        if abs(N) <= p.Fc:
            return self._regime(region, 0, elec, float(x[TH]))
        return self._regime(region, 1 if N > 0 else -1, elec)

    def _with_elec(self, reg: Regime, elec: str) -> Regime:
        return self._regime(reg.region, reg.fin, elec, reg.theta_stuck)

    # --------------------------------------------------------------- controls

    def set_drive(self, waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.1, offset_v=0.0,
                  output_on=True, sweep=None, noise_bandwidth_hz=None):
        """Function generator settings; take effect at the next sample."""
        self.generator.set(waveform, frequency_hz, amplitude_vpp, offset_v, output_on, sweep,
                           noise_bandwidth_hz)

    def set_amplifier(self, enabled: bool, gain: float | None = None):
        """Enable/disable the amplifier output and set its gain [V/V]. Enabling
        does nothing while a fault is latched."""
        self.amplifier.set(enabled, gain)
        self._sync_elec()

    def reset_amplifier_fault(self):
        """Clear a latched fault (unless its cause persists); the output stays off."""
        self.amplifier.reset()
        self._sync_elec()

    def set_interlock(self, closed: bool):
        """Safety interlock loop; opening it trips the amplifier."""
        self.amplifier.set_interlock(closed)
        self._sync_elec()

    def amplifier_state(self) -> dict:
        return self.amplifier.state()

    def set_input_range(self, channel: str, range_v: float):
        """Digitizer input range [+-V] of one channel."""
        self.sensors.set_range(channel, range_v)

    def _sync_elec(self):
        """Bring the electrical regime in line with the amplifier state."""
        want_off = not self.amplifier.active
        if want_off and self._reg.elec != ELEC_OFF:
            # Output relay opens: the coil current drops to zero.
            self._x[I] = 0.0
            self._reg = self._with_elec(self._reg, ELEC_OFF)
            self._clamp_samples = 0
        elif not want_off and self._reg.elec == ELEC_OFF:
            self._reg = self._with_elec(self._reg, ELEC_FREE)

    # ------------------------------------------------------------ properties

    @property
    def sample_index(self) -> int:
        """Index of the next sample ``advance`` will return."""
        return self._sample

    @property
    def time_s(self) -> float:
        return self._sample / self.fs

    @property
    def last_overload(self) -> dict[str, bool]:
        """Per channel: was the input range exceeded in the last block."""
        return dict(self.sensors.last_overload)

    @property
    def overload_latched(self) -> dict[str, bool]:
        """Per channel: exceeded since the last ``clear_overload()``."""
        return dict(self.sensors.overload_latched)

    def clear_overload(self):
        self.sensors.clear_overload()

    @property
    def laser_alarm(self) -> bool:
        """Was the laser out of its measuring range in the last block."""
        return self.sensors.last_alarm["displacement"]

    def laser_reading(self) -> dict:
        """The serial laser head: current displacement [m] and status."""
        return self.sensors.laser_reading()

    @property
    def state(self) -> dict:
        """Current mechanical state (SI) and regime, for diagnostics."""
        x = self._x
        return dict(theta=float(x[TH]), theta_dot=float(x[OM]), coil_current_a=float(x[I]),
                    armature_m=float(x[XA]), stuck=self._reg.fin == 0, region=self._reg.region,
                    electrical=self._reg.elec, stiffness_scale=self._scale)

    # ---------------------------------------------------------------- advance

    def advance(self, n_samples: int, with_truth: bool = False) -> dict[str, np.ndarray]:
        """Simulate n samples; return the digitized channels in volts.

        Keys: ``force``, ``displacement``, ``acceleration``, ``drive``,
        ``current``. With ``with_truth`` also, in SI: ``theta``,
        ``theta_dot``, ``theta_ddot``, ``moment`` (L*F_stinger), ``force_n``,
        ``generator_v``, ``amplifier_v``, ``coil_current_a``, ``stuck``
        (bool), ``z_hysteresis``, ``m_extra``, and ``wing_force_n`` with the
        wing mode. Overload flags of the block: ``last_overload``.
        """
        n = int(n_samples)
        if n < 0:
            raise ValueError(f"n_samples must be >= 0, got {n}")
        truth = self._simulate(n)
        lin = self.lin
        si = {
            "force": truth["force_n"],
            "displacement": lin.L * truth["theta"],
            "acceleration": lin.L * truth["theta_ddot"],
            "drive": truth["generator_v"],
            "current": truth["coil_current_a"],
        }
        out = self.sensors.process(si)
        if with_truth:
            out.update(truth)
        return out

    def _simulate(self, n: int) -> dict:
        lin = self.lin
        ug = self.generator.take(n)
        self._sync_elec()
        U = np.zeros((2, n + 1))
        U[U_V] = self.amplifier.command(ug)
        X = np.empty((lin.n, n + 1))          # state-major history
        X[:, 0] = self._x
        omdot = np.zeros(n)
        v_amp = np.zeros(n)
        stuck = np.zeros(n, dtype=bool)
        smooth = self.extras.active
        Zbw = np.zeros(n + 1)
        Zbw[0] = self._z
        U[U_M, 0] = self._m_now
        pos = 0
        while pos < n:
            self._update_drift(pos)
            reg = self._reg
            if reg.elec in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG) and self._clamp_samples >= self._trip_samples:
                self._trip(X, U, pos, "over_current")
                continue
            W = min(n - pos, self._window)
            if reg.elec in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
                W = min(W, self._trip_samples - self._clamp_samples)
            if smooth:
                W = min(W, self.config.numerics.extras_window_samples)
                Xw = self._window_extras(reg, X, U, Zbw, pos, W)
            else:
                Xw = reg.propagate(X[:, pos], U[:, pos:pos + W + 1], False)
            G = reg.constraints(Xw, U[:, pos + 1:pos + W + 1])
            bad = np.flatnonzero(G.min(axis=0) < 0.0)
            if bad.size == 0:
                X[:, pos + 1:pos + W + 1] = Xw
                self._derive(reg, X, U, pos, pos + W, omdot, v_amp, stuck)
                pos += W
                self._window = min(2 * self._window, self.config.numerics.max_window_samples)
                continue
            j = int(bad[0]) + 1
            X[:, pos + 1:pos + j] = Xw[:, :j - 1]
            self._derive(reg, X, U, pos, pos + j, omdot, v_amp, stuck)
            k = pos + j - 1
            x_next, new_reg = self._resolve(X[:, k], reg, U[:, k], U[:, k + 1], Xw[:, j - 1])
            X[:, k + 1] = x_next
            self._reg = new_reg
            if smooth:
                self._refresh_extras(X, U, Zbw, k)
            pos += j
            # Next look-ahead from the longest of the recent event spacings: a
            # window costs ~50 us, a sample computed past the event ~50 ns,
            # so overshooting by hundreds of samples beats a second window.
            self._spacings.append(j)
            self._window = int(max(MIN_WINDOW, min(self.config.numerics.max_window_samples,
                                                   1.25 * max(self._spacings) + 64)))
        self._x = X[:, n].copy()
        if smooth:
            self._z = float(Zbw[n])
            self._m_prev = float(U[U_M, n - 1]) if n else self._m_prev
            self._m_now = float(U[U_M, n])
        self._sample += n
        amp = self.amplifier
        if n:
            amp.current_a = float(X[I, n - 1])
            amp.voltage_v = float(v_amp[-1])
            amp.update_thermal(X[I, :n], self.h)
            self._sync_elec()
            if self._reg.elec == ELEC_OFF:
                amp.current_a = amp.voltage_v = 0.0
        Xs = X[:, :n]
        truth = dict(
            theta=Xs[TH].copy(), theta_dot=Xs[OM].copy(), theta_ddot=omdot,
            force_n=lin.stinger_force(Xs), generator_v=ug[:n].copy(), amplifier_v=v_amp,
            coil_current_a=Xs[I].copy(), stuck=stuck, armature_m=Xs[XA].copy(),
            z_hysteresis=Zbw[:n].copy(), m_extra=U[U_M, :n].copy(),
        )
        truth["moment"] = lin.L * truth["force_n"]
        if lin.wing:
            truth["wing_force_n"] = lin.wing_force(Xs)
        return truth

    # ------------------------------------------------------------- internals

    def _derive(self, reg: Regime, X, U, a: int, b: int, omdot, v_amp, stuck):
        """Per-sample quantities of the run [a, b) that sits in ``reg``."""
        if b <= a:
            return
        S = reg.structure
        if reg.fin != 0:
            omdot[a:b] = S.A[OM] @ X[:, a:b] + S.B[OM] @ U[:, a:b] + reg.c[OM]
        else:
            omdot[a:b] = 0.0
            stuck[a:b] = True
        if reg.elec == ELEC_FREE:
            v_amp[a:b] = U[U_V, a:b]
            self._clamp_samples = 0
        elif reg.elec == ELEC_OFF:
            v_amp[a:b] = 0.0
            self._clamp_samples = 0
        else:
            v_amp[a:b] = self.lin.R * X[I, a:b] + self.lin.Bl * X[VA, a:b]
            self._clamp_samples += b - a

    def _trip(self, X, U, pos: int, fault: str):
        self.amplifier.trip(fault)
        self._count("trip_" + fault)
        X[I, pos] = 0.0
        U[U_V, pos:] = 0.0
        self._reg = self._with_elec(self._reg, ELEC_OFF)
        self._clamp_samples = 0

    def _update_drift(self, pos: int):
        cfg = self.config.extra.stiffness_drift
        if not cfg.enabled:
            return
        t = (self._sample + pos) / self.fs
        if t - self._drift_t < DRIFT_MIN_INTERVAL_S:
            return
        s = drift_scale(cfg, t)
        if abs(s - self._scale) < DRIFT_STEP:
            return
        self._scale = s
        self._drift_t = t
        self.lin = LinearRig(self.config, s)
        r = self._reg
        self._reg = self._regime(r.region, r.fin, r.elec, r.theta_stuck)

    def _count(self, kind: str):
        self.event_counts[kind] = self.event_counts.get(kind, 0) + 1

    # -- events ---------------------------------------------------------------

    def _resolve(self, x0: np.ndarray, reg: Regime, u0: np.ndarray, u1: np.ndarray,
                 x_end: np.ndarray | None = None):
        """Finish the sample interval from x0 (at its start) through every event in it.

        ``x_end`` is the interval's end state in ``reg`` if already known.
        Returns the state at the interval's end and the regime then in force.
        """
        h = self.h
        du = (u1 - u0) * self.fs
        t = 0.0
        x = x0
        xe = x_end
        XX = np.empty((x0.size, 2))
        UU = np.empty((2, 2))
        UU[:, 1] = u1
        for _ in range(self.config.numerics.max_events_per_sample):
            dt = h - t
            ut = u0 + du * t if t else u0
            if xe is None:
                xe = reg.step(x, ut, du, dt)
                # Usually the new regime holds to the interval's end: check cheaply.
                if (reg.Gx @ xe + reg.Gu @ u1 + reg.g0).min() >= 0.0:
                    return xe, reg
            # Both ends at once: constraint values and state derivatives.
            XX[:, 0] = x
            XX[:, 1] = xe
            UU[:, 0] = ut
            M, N, o = reg.stacked()
            Y = M @ XX
            Y += N @ UU
            Y += o
            nc = reg.g0.size
            ge = Y[:nc, 1]
            if ge.min() >= 0.0:
                return xe, reg
            gs = Y[:nc, 0]
            xd0, xd1 = Y[nc:, 0], Y[nc:, 1]
            dG = reg.Gx @ Y[nc:]
            dG += (reg.Gu @ du)[:, None]
            dG *= dt
            ds, de = dG[:, 0], dG[:, 1]
            best_s, best_c = 2.0, -1
            for c in np.flatnonzero(ge < 0.0):
                s = _hermite_first_root(float(gs[c]), float(ds[c]), float(ge[c]), float(de[c]))
                if s < best_s:
                    best_s, best_c = s, int(c)
            # The state at the event by cubic Hermite interpolation between the
            # interval's ends (relative error ~(|lambda|*h)^4/384 < 1e-5 for the
            # fastest, stinger mode; the fin modes are exact to 1e-12).
            s = best_s
            h01 = s * s * (3.0 - 2.0 * s)
            h10 = s * (1.0 - s) ** 2 * dt
            h11 = s * s * (s - 1.0) * dt
            xt = x + h01 * (xe - x) + h10 * xd0 + h11 * xd1
            t += s * dt
            reg, x = self._transition(reg, reg.kinds[best_c], xt, u0 + du * t)
            xe = None
        # Chattering at an exact force balance: finish the interval as is.
        self.chatter_intervals += 1
        return reg.step(x, u0 + du * t, du, h - t), reg

    def _transition(self, reg: Regime, kind: str, x: np.ndarray, u: np.ndarray):
        """The regime after event ``kind`` at state x (adjusted in place)."""
        self._count(kind)
        p = self.lin.hinge
        if kind == "reversal":
            x[OM] = 0.0
            N = self.lin.net_moment(x, float(u[U_M]))
            if abs(N) <= p.Fc:
                return self._regime(reg.region, 0, reg.elec, float(x[TH])), x
            return self._regime(reg.region, 1 if N > 0 else -1, reg.elec), x
        if kind == "region_up":
            return self._regime(reg.region + 1, reg.fin, reg.elec), x
        if kind == "region_down":
            return self._regime(reg.region - 1, reg.fin, reg.elec), x
        if kind in ("break+", "break-"):
            x[OM] = 0.0
            x[TH] = reg.theta_stuck
            return self._regime(region_of(p, reg.theta_stuck), 1 if kind == "break+" else -1, reg.elec), x
        if kind == "clamp+":
            x[I] = self.lin.I_lim
            return self._with_elec(reg, ELEC_CLAMP_POS), x
        if kind == "clamp-":
            x[I] = -self.lin.I_lim
            return self._with_elec(reg, ELEC_CLAMP_NEG), x
        if kind == "release":
            return self._with_elec(reg, ELEC_FREE), x
        raise AssertionError(kind)

    # -- smooth extra moments -------------------------------------------------

    def _window_extras(self, reg: Regime, X, U, Zbw, pos: int, W: int) -> np.ndarray:
        """Propagate a window with the extra moment m solved as part of it.

        The regime is linear in m, so theta = theta_0 + R_theta @ m and
        omega = omega_0 + R_omega @ m exactly (``Structure.m_response``); the
        algebraic equation m = g(theta, omega) is solved by Newton (2-4
        steps), then the window is propagated once more with the converged m.
        """
        ex = self.extras
        m0 = U[U_M, pos]
        if reg.fin == 0:
            # A stuck fin does not move: theta, omega and z are frozen, so is m.
            U[U_M, pos + 1:pos + W + 1] = m0
            Zbw[pos + 1:pos + W + 1] = Zbw[pos]
            return reg.propagate(X[:, pos], U[:, pos:pos + W + 1])
        Ub = U[:, pos:pos + W + 1].copy()
        Ub[U_M, 1:] = 0.0
        Xb = reg.propagate(X[:, pos], Ub)
        R_th, R_om = reg.structure.m_response(W)
        slope = m0 - self._m_prev_sample(U, pos)
        m = m0 + slope * np.arange(1, W + 1)
        th0, z0 = float(X[TH, pos]), float(Zbw[pos])
        z = None
        eye = np.eye(W)
        for _ in range(self.config.numerics.extras_max_iterations):
            th = Xb[TH] + R_th @ m
            om = Xb[OM] + R_om @ m
            g, g_th, g_om, z = ex.moment_along(th, om, z0, th0, reg.fin)
            r = m - g
            if np.abs(r).max() <= 1e-10 + 1e-9 * np.abs(g).max():
                break
            # Newton: the Jacobian I - diag(g_th) R_th - diag(g_om) R_om is
            # lower triangular (causality), so one forward substitution.
            Jm = eye - g_th[:, None] * R_th - g_om[:, None] * R_om
            dm, info = _dtrtrs(Jm, r, lower=1)
            if info != 0:
                break
            m = m - dm
        else:
            self._count("extras_not_converged")
        U[U_M, pos + 1:pos + W + 1] = m
        Zbw[pos + 1:pos + W + 1] = z
        return reg.propagate(X[:, pos], U[:, pos:pos + W + 1])

    def _m_prev_sample(self, U, pos: int) -> float:
        return float(U[U_M, pos - 1]) if pos > 0 else self._m_prev

    def _refresh_extras(self, X, U, Zbw, k: int):
        """After an event in interval k: z and m at sample k+1 from the new state."""
        ex = self.extras
        z = ex.z_step(float(Zbw[k]), float(X[TH, k]), float(X[TH, k + 1]))
        Zbw[k + 1] = z
        U[U_M, k + 1] = float(ex.moment(X[TH, k + 1], X[OM, k + 1], z))


def _hermite_first_root(g0: float, d0: float, g1: float, d1: float) -> float:
    """First s in (0, 1] where the cubic Hermite through (0, g0, d0) and
    (1, g1, d1) crosses zero downwards; g1 < 0 is given."""
    if g0 < 0.0 or (g0 == 0.0 and d0 < 0.0):
        return 0.0
    a = 2.0 * (g0 - g1) + d0 + d1
    b = 3.0 * (g1 - g0) - 2.0 * d0 - d1
    c = d0
    # Bracket the first sign change on a coarse grid (so neither a root at
    # s = 0 nor a later one of three is returned), refined near 0 when the
    # start is already heading for the boundary; then safeguarded Newton.
    grid = _GRID
    if d0 < 0.0 and -g0 > 0.125 * d0:
        s_lin = -g0 / d0
        grid = (0.5 * s_lin, s_lin, 1.5 * s_lin, 2.0 * s_lin) + _GRID
    lo, hi = 0.0, 1.0
    for s in grid:
        if ((a * s + b) * s + c) * s + g0 < 0.0:
            hi = s
            break
        lo = s
    s = 0.5 * (lo + hi)
    for _ in range(60):
        ps = ((a * s + b) * s + c) * s + g0
        if ps < 0.0:
            hi = s
        else:
            lo = s
        dp = (3.0 * a * s + 2.0 * b) * s + c
        s_new = s - ps / dp if dp != 0.0 else -1.0
        if not lo < s_new < hi:
            s_new = 0.5 * (lo + hi)
        if abs(s_new - s) < 1e-12 or hi - lo < 1e-12:
            return s_new
        s = s_new
    return hi


_GRID = tuple(k * 0.125 for k in range(1, 9))
