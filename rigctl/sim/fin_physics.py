"""The simulated rig with the coupled fin as its structure (``[sim] structure = "fin"``).

Same signal path and instruments as the single-DOF rig (``physics``):
function generator -> voltage amplifier (gain, rails, latched trips) ->
shaker coil (R, L, back-EMF) -> armature on its suspension -> stinger ->
the fin, here B's tip (mid-chord tip node, w: ``FinModel.b_tip``) of the
reduced coupled fin (``identify.fin.model``) with the Eq. 3 hinge on its
hinge rotation φ. The whole rig is one second-order system
(``fin_structure``) advanced by the resumable Newmark stepper
(``identify.fin.stepper``), its state carried from block to block, hinge
events (break points, velocity reversals, stick/slip) located inside the
sample interval.

Sensors: force = the stinger force into the fin's tip [N]; laser = w of
the same tip point [m]; accelerometer = its w acceleration [m/s²]; drive
and current monitors as on the single-DOF rig. ``advance(with_truth=True)``
adds ``phi``, ``phi_dot``, ``phi_ddot`` (also as ``theta*``), ``tip_w``,
``tip_a``, ``force_n``, ``generator_v``, ``amplifier_v``,
``coil_current_a``, ``armature_m``, ``stuck``.

Electrics as on the single-DOF rig: the amplifier is a voltage source
until the coil current reaches its limit, then a current source at the
limit (the coil current held, Bl*I on the armature) until the command
would drive the current back below it; held for ``overcurrent_trip_s``
the over-current fault latches and the output relay opens (I = 0). These
regime changes are taken at the first sample past them (not located
inside the sample interval as the hinge rig's are). Of the extra physics,
``sensor_delay`` and ``stiffness_drift`` (of K1, K2, K3, per block)
apply; the other extras are hinge-rig terms (cubic stiffness, quadratic
damping, Bouc–Wen, the lumped wing mode) and are refused with the fin.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from identify.fin.sampling import CausalDecimator, steps_for
from identify.fin.stepper import HingeStepper
from identify.hinge import HingeParams

from .config import RigConfig
from .extra_physics import drift_scale
from .fin_structure import build_fin_rig, rest_state
from .physics import RigPhysics
from .physics_generator import FunctionGenerator
from .physics_linear import ELEC_CLAMP_NEG, ELEC_CLAMP_POS, ELEC_FREE, ELEC_OFF
from .sensors import SensorChain
from .shaker import Amplifier

#: samples stepped before the electrical regime is checked (a regime change
#: inside them is found and the rest re-stepped from the sample it happens)
REGIME_CHECK_SAMPLES = 256

#: extras of the single-DOF rig that have no meaning on the fin
_REFUSED_EXTRAS = ("cubic_stiffness", "quadratic_damping", "hysteresis", "wing_mode")


_BLAS: list | None = None


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """OpenBLAS on one thread while a block is stepped. The stepper's
    products are small (a 82 x 85 matvec per sample, a block x 82 x 41 product
    per block); threaded, OpenBLAS's spinning threads made them 3-30x slower
    on the 2-core machine under load (measured: 27 k against 72 k steps/s).
    ``identify.blas.single_threaded_blas`` does the same but lists the loaded
    libraries on every call (0.6 ms); they are listed once here."""
    global _BLAS
    if _BLAS is None:
        from identify.blas import _loaded_openblas
        _BLAS = _loaded_openblas()
    before = [int(get()) for _, get in _BLAS]
    for set_, _ in _BLAS:
        set_(1)
    try:
        yield
    finally:
        for (set_, _), n in zip(_BLAS, before):
            set_(n)


def fin_hinge(cfg: RigConfig) -> HingeParams:
    """The hinge law of the fin: ``fin.hinge_model`` (a fit's JSON) or ``[hinge]``.
    A bad model file is a ValueError naming it."""
    path = cfg.fin.hinge_model
    if not path:
        return cfg.hinge.replace(J=0.0)
    from identify.errors import RecordingError
    from identify.fin.verify_cli import read_hinge
    try:
        return read_hinge(Path(path))
    except RecordingError as exc:
        raise ValueError(f"fin.hinge_model: {exc}") from None


def check_fin_config(cfg: RigConfig) -> HingeParams:
    """Refuse what the fin rig cannot simulate; return its hinge law."""
    for name in _REFUSED_EXTRAS:
        if getattr(cfg.extra, name).enabled:
            raise ValueError(f"extra.{name} is a single-DOF hinge rig term; it is not simulated "
                             f"with structure = \"fin\" (expected it disabled)")
    return fin_hinge(cfg)


_MODES = (ELEC_OFF, ELEC_FREE, ELEC_CLAMP_POS, ELEC_CLAMP_NEG)


class FinRigPhysics(RigPhysics):
    """``RigPhysics`` interface (controls, sensors, overload flags are
    inherited) on the coupled fin."""

    def __init__(self, config: RigConfig | None = None):
        self.config = cfg = config if config is not None else RigConfig()
        self.fs = float(cfg.sample_rate_hz)
        self.h = 1.0 / self.fs
        self.hinge = check_fin_config(cfg)
        seeds = np.random.SeedSequence(cfg.seed).spawn(2)
        self.generator = FunctionGenerator(self.fs, cfg.generator, np.random.default_rng(seeds[0]))
        self.amplifier = Amplifier(cfg.amplifier)
        self.sensors = SensorChain(cfg, np.random.default_rng(seeds[1]))
        self.rig = rig = build_fin_rig(cfg, self.hinge)
        x0 = rest_state(rig, self.hinge)
        #: Newmark steps per sample: the sensor signals are the step-rate ones
        #: low-passed and sampled (identify.fin.sampling), a delay of
        #: DELAY_SAMPLES on every sensor channel; the truth is at the samples
        self.steps = S = int(cfg.fin.steps_per_sample) or steps_for(self.fs)
        self._front_end = CausalDecimator(S, 5)
        self._front_end_out: np.ndarray | None = None      # sampled values not yet handed out
        mk = lambda C, load: HingeStepper(rig.M, C, rig.K, rig.e, load, self.hinge, self.h / S, x0=x0)
        clamp = mk(rig.C_clamp, rig.load_clamp)
        # one stepper per electrical regime (clamp+ and clamp- share theirs)
        self._steppers = {ELEC_FREE: mk(rig.C, rig.load), ELEC_OFF: mk(rig.C_off, 0.0 * rig.load),
                          ELEC_CLAMP_POS: clamp, ELEC_CLAMP_NEG: clamp}
        self._elec = ELEC_OFF
        self._stepper = self._steppers[ELEC_OFF]
        self._scale = 1.0
        self._sample = 0
        self._clamp_samples = 0
        self._trip_samples = max(1, int(round(cfg.amplifier.overcurrent_trip_s * self.fs)))
        self.I_lim = float(cfg.amplifier.current_limit_a)
        self.event_counts: dict[str, int] = {}
        self.chatter_intervals = 0
        self._sync_elec()

    # ------------------------------------------------------------ electrics

    def _mode_load(self, mode: str, v: float) -> float:
        """The stepper's load in ``mode`` with the amplifier commanding v."""
        if mode == ELEC_FREE:
            return v
        if mode == ELEC_CLAMP_POS:
            return self.I_lim
        if mode == ELEC_CLAMP_NEG:
            return -self.I_lim
        return 0.0

    def _switch(self, mode: str, x, branch, rho: float, v: float = 0.0):
        """Continue in electrical regime ``mode`` from state x (at a sample):
        the coil current is 0 with the relay open, at the limit when clamped."""
        x = np.array(x, float)
        iq = self.rig.n + self.rig.i_q
        if mode == ELEC_OFF:
            x[iq] = 0.0
        elif mode in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
            x[iq] = self._mode_load(mode, v)
        if mode not in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
            self._clamp_samples = 0
        st = self._steppers[mode]
        st.restart(x, F=self._mode_load(mode, v), branch=branch, rho=rho)
        self._elec, self._stepper = mode, st

    def _sync_elec(self):
        """Between blocks: the regime follows the amplifier's output relay."""
        if not self.amplifier.active and self._elec != ELEC_OFF:
            st = self._stepper
            self._switch(ELEC_OFF, st.x, st.branch, st.rho)
        elif self.amplifier.active and self._elec == ELEC_OFF:
            st = self._stepper
            self._switch(ELEC_FREE, st.x, st.branch, st.rho)

    # ------------------------------------------------------------ properties

    @property
    def state(self) -> dict:
        rig, x = self.rig, self._stepper.x
        n, ip = rig.n, self._stepper.ip
        return dict(theta=float(x[ip]), theta_dot=float(x[n + ip]), phi=float(x[ip]),
                    coil_current_a=float(x[n + rig.i_q]), armature_m=float(x[rig.i_xa]),
                    tip_w_m=float(rig.tip @ x[:n]), tip_velocity_m_s=float(rig.tip @ x[n:2 * n]),
                    stuck=self._stepper.stuck, region=int(self._stepper.branch[0]),
                    electrical=self._elec, stiffness_scale=self._scale, structure="fin")

    @property
    def events(self) -> int:
        """Hinge events located so far (break points, reversals, stick/slip)."""
        return sum(st.events for st in {id(s): s for s in self._steppers.values()}.values())

    # --------------------------------------------------------------- advance

    def advance(self, n_samples: int, with_truth: bool = False) -> dict[str, np.ndarray]:
        n = int(n_samples)
        if n < 0:
            raise ValueError(f"n_samples must be >= 0, got {n}")
        with one_blas_thread():
            truth = self._simulate(n)
        sensed = truth.pop("_sensed")
        si = {"force": sensed[:, 0], "displacement": sensed[:, 1],
              "acceleration": sensed[:, 2], "drive": sensed[:, 3],
              "current": sensed[:, 4]}
        out = self.sensors.process(si)
        if with_truth:
            out.update(truth)
        return out

    def _simulate(self, n: int) -> dict:
        rig = self.rig
        N = rig.n
        iq, iva = N + rig.i_q, N + rig.i_xa
        ug = self.generator.take(n)
        self._sync_elec()
        self._update_drift()
        V = self.amplifier.command(ug)
        R_coil, Bl = self.config.shaker.coil_resistance_ohm, self.config.shaker.force_factor_n_per_a
        # sample k is the state at t_k; the step from k to k+1 takes the load at
        # k+1; row n is the next block's first sample (the stepper's state after)
        Xa = np.empty((n + 1, 3 * N))
        Xa[0] = self._stepper.x
        stuck = np.empty(n + 1, dtype=bool)
        stuck[0] = self._stepper.stuck
        code = np.empty(n + 1, dtype=np.int8)        # index into _MODES of every sample
        code[0] = _MODES.index(self._elec)
        S = self.steps
        frac = np.arange(1, S + 1) / S
        # the command held linearly between samples (a DAC's first-order hold)
        if self._front_end_out is None:
            self._front_end_out = self._front_end.process(self._sensed_rows(Xa[:1], ug[:1]))
        sensed_parts = [self._front_end_out]
        pos = 0
        while pos < n:
            mode, st = self._elec, self._stepper
            m = min(n - pos, REGIME_CHECK_SAMPLES)
            Vs = V[pos:pos + 1 + m]
            Vsub = (Vs[:-1, None] + frac[None, :] * np.diff(Vs)[:, None]).ravel()
            gs = ug[pos:pos + 1 + m]
            gsub = (gs[:-1, None] + frac[None, :] * np.diff(gs)[:, None]).ravel()
            if mode == ELEC_FREE:
                st.set_load(float(V[pos]))
                Xsub = st.run(Vsub)
            else:
                Xsub = st.run(np.full(m * S, self._mode_load(mode, 0.0)))
            Xs = Xsub[S - 1::S]
            k, new = self._regime_change(mode, Xs, V[pos + 1:pos + 1 + m], R_coil, Bl, iq, iva)
            last = m if k is None else k + 1
            sensed_parts.append(self._front_end.process(
                self._sensed_rows(Xsub[:last * S], gsub[:last * S])))
            Xa[pos + 1:pos + 1 + last] = Xs[:last]
            stuck[pos + 1:pos + 1 + last] = st.last_friction[S - 1::S][:last] == 0
            code[pos + 1:pos + 1 + last] = _MODES.index(mode)
            if mode in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
                self._clamp_samples += last
            if k is None:
                pos += m
                continue
            s = pos + 1 + k                          # the first sample in the new regime
            if new == ELEC_OFF:
                self.amplifier.trip("over_current")
                self._count("trip_over_current")
            else:
                self._count(new if new != ELEC_FREE else "release")
            j = (k + 1) * S - 1
            self._switch(new, Xs[k], (int(st.last_region[j]), int(st.last_friction[j])),
                         float(st.last_rho[j]), float(V[s]))
            Xa[s] = self._stepper.x
            code[s] = _MODES.index(new)
            pos = s
        self._sample += n
        self.event_counts["hinge"] = self.events
        allv = np.concatenate(sensed_parts)
        sensed, self._front_end_out = allv[:n], allv[n:]
        X = Xa[:n]
        I = X[:, iq]
        c = code[:n]
        v_amp = np.where(c == 1, V[:n], 0.0)
        held = c >= 2
        v_amp[held] = R_coil * I[held] + Bl * X[held, iva]   # what holds the current at the limit
        amp = self.amplifier
        if n:
            amp.current_a = float(I[-1])
            amp.voltage_v = float(v_amp[-1])
            amp.update_thermal(I, self.h)
            self._sync_elec()
            if self._elec == ELEC_OFF:
                amp.current_a = amp.voltage_v = 0.0
        u, v, a = X[:, :N], X[:, N:2 * N], X[:, 2 * N:]
        ip = self._stepper.ip
        return dict(
            phi=u[:, ip].copy(), phi_dot=v[:, ip].copy(), phi_ddot=a[:, ip].copy(),
            theta=u[:, ip].copy(), theta_dot=v[:, ip].copy(), theta_ddot=a[:, ip].copy(),
            tip_w=u @ rig.tip, tip_a=a @ rig.tip, force_n=rig.stinger_force(X),
            generator_v=ug[:n].copy(), amplifier_v=v_amp, coil_current_a=I.copy(),
            armature_m=u[:, rig.i_xa].copy(), stuck=stuck[:n], _sensed=sensed,
        )

    def _sensed_rows(self, X, drive):
        """The sensor signals (force, tip w, tip a, drive, current) of step
        states, before the front end's filter."""
        rig, N = self.rig, self.rig.n
        return np.column_stack([rig.stinger_force(X), X[:, :N] @ rig.tip, X[:, 2 * N:] @ rig.tip,
                                drive, X[:, N + rig.i_q]])

    def _regime_change(self, mode, Xs, Vs, R_coil, Bl, iq, iva):
        """(index into Xs, new regime) of the first sample that leaves ``mode``, or (None, mode).

        Free: the coil current beyond the limit -> clamped there. Clamped: the
        command no longer drives the current to the limit (V below R*I_lim + Bl*v
        at +I_lim) -> free; or the limit held for the trip time -> over-current
        trip, output off."""
        if mode == ELEC_FREE:
            over = np.flatnonzero(np.abs(Xs[:, iq]) > self.I_lim)
            if over.size == 0:
                return None, mode
            k = int(over[0])
            return k, ELEC_CLAMP_POS if Xs[k, iq] > 0 else ELEC_CLAMP_NEG
        if mode in (ELEC_CLAMP_POS, ELEC_CLAMP_NEG):
            sgn = 1.0 if mode == ELEC_CLAMP_POS else -1.0
            need = sgn * R_coil * self.I_lim + Bl * Xs[:, iva]
            rel = np.flatnonzero(sgn * (Vs - need) < 0.0)
            k_rel = int(rel[0]) if rel.size else None
            k_trip = self._trip_samples - self._clamp_samples - 1
            if 0 <= k_trip < Xs.shape[0] and (k_rel is None or k_trip < k_rel):
                return k_trip, ELEC_OFF
            if k_trip < 0:
                return 0, ELEC_OFF
            return (k_rel, ELEC_FREE) if k_rel is not None else (None, mode)
        return None, mode

    def _update_drift(self):
        cfg = self.config.extra.stiffness_drift
        if not cfg.enabled:
            return
        s = drift_scale(cfg, self._sample / self.fs)
        if s == self._scale:
            return
        self._scale = s
        p = self.hinge
        scaled = p.replace(K1=p.K1 * s, K2=p.K2 * s, K3=p.K3 * s)
        for st in {id(x): x for x in self._steppers.values()}.values():
            st.set_hinge(scaled)
