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

Differences from the single-DOF rig's electrics: the amplifier's current
limit is not a foldback regime here. A coil current above the limit for
``overcurrent_trip_s`` trips the over-current fault (checked every
``TRIP_CHECK_SAMPLES``, so up to 5 ms late) but the current is not clamped
meanwhile. Of the extra physics, ``sensor_delay`` and ``stiffness_drift``
(of K1, K2, K3, per block) apply; the other extras are hinge-rig terms
(cubic stiffness, quadratic damping, Bouc–Wen, the lumped wing mode) and
are refused with the fin.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from identify.fin.stepper import HingeStepper
from identify.hinge import HingeParams

from .config import RigConfig
from .extra_physics import drift_scale
from .fin_structure import build_fin_rig, rest_state
from .physics import RigPhysics
from .physics_generator import FunctionGenerator
from .physics_linear import ELEC_FREE, ELEC_OFF
from .sensors import SensorChain
from .shaker import Amplifier

#: samples between over-current checks (~5 ms at 51.2 kS/s)
TRIP_CHECK_SAMPLES = 256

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
        self._on = HingeStepper(rig.M, rig.C, rig.K, rig.e, rig.load, self.hinge, self.h, x0=x0)
        self._off = HingeStepper(rig.M, rig.C_off, rig.K, rig.e, 0.0 * rig.load, self.hinge, self.h, x0=x0)
        self._stepper = self._off
        self._scale = 1.0
        self._sample = 0
        self._over_samples = 0
        self._trip_samples = max(1, int(round(cfg.amplifier.overcurrent_trip_s * self.fs)))
        self.event_counts: dict[str, int] = {}
        self.chatter_intervals = 0
        self._sync_elec()

    # ------------------------------------------------------------ electrics

    def _sync_elec(self):
        """Swap the stepper when the output relay opens or closes; the state
        carries over (the coil current drops to 0 when it opens)."""
        want = self._on if self.amplifier.active else self._off
        old = self._stepper
        if want is old:
            return
        x = old.x.copy()
        if want is self._off:
            x[self.rig.n + self.rig.i_q] = 0.0
            self._over_samples = 0
        want.branch, want.rho = old.branch, old.rho
        want.restart(x, F=0.0)
        self._stepper = want

    # ------------------------------------------------------------ properties

    @property
    def state(self) -> dict:
        rig, x = self.rig, self._stepper.x
        n, ip = rig.n, self._stepper.ip
        return dict(theta=float(x[ip]), theta_dot=float(x[n + ip]), phi=float(x[ip]),
                    coil_current_a=float(x[n + rig.i_q]), armature_m=float(x[rig.i_xa]),
                    tip_w_m=float(rig.tip @ x[:n]), tip_velocity_m_s=float(rig.tip @ x[n:2 * n]),
                    stuck=self._stepper.stuck, region=int(self._stepper.branch[0]),
                    electrical=ELEC_FREE if self._stepper is self._on else ELEC_OFF,
                    stiffness_scale=self._scale, structure="fin")

    @property
    def events(self) -> int:
        """Hinge events located so far (break points, reversals, stick/slip)."""
        return self._on.events + self._off.events

    # --------------------------------------------------------------- advance

    def advance(self, n_samples: int, with_truth: bool = False) -> dict[str, np.ndarray]:
        n = int(n_samples)
        if n < 0:
            raise ValueError(f"n_samples must be >= 0, got {n}")
        with one_blas_thread():
            truth = self._simulate(n)
        si = {"force": truth["force_n"], "displacement": truth["tip_w"],
              "acceleration": truth["tip_a"], "drive": truth["generator_v"],
              "current": truth["coil_current_a"]}
        out = self.sensors.process(si)
        if with_truth:
            out.update(truth)
        return out

    def _simulate(self, n: int) -> dict:
        rig = self.rig
        N = rig.n
        ug = self.generator.take(n)
        self._sync_elec()
        self._update_drift()
        V = self.amplifier.command(ug)
        X = np.empty((n, 3 * N))
        v_amp = np.zeros(n)
        stuck = np.zeros(n, dtype=bool)
        # sample k is the state at t_k; a step from k to k+1 takes V[k+1]
        if n:
            X[0] = self._stepper.x
            stuck[0] = self._stepper.stuck
        pos = 0
        while pos < n - 1:
            st = self._stepper
            m = min(n - 1 - pos, TRIP_CHECK_SAMPLES)
            on = st is self._on
            st.F_last = float(V[pos]) if on else 0.0
            v_amp[pos] = V[pos] if on else 0.0
            X[pos + 1:pos + 1 + m] = st.run(V[pos + 1:pos + 1 + m] if on else np.zeros(m))
            stuck[pos + 1:pos + 1 + m] = st.last_friction == 0
            if on:
                v_amp[pos + 1:pos + 1 + m] = V[pos + 1:pos + 1 + m]
                self._watch_current(X[pos + 1:pos + 1 + m, N + rig.i_q])
                if not self.amplifier.active:
                    V[pos + 1 + m:] = 0.0
            pos += m
        if n and self._stepper is self._on:
            v_amp[n - 1] = V[n - 1]
        # the step into the next block's first sample
        if n:
            st = self._stepper
            on = st is self._on
            st.F_last = float(V[n - 1]) if on else 0.0
            st.run(np.array([V[n] if on else 0.0]))
        self._sample += n
        self.event_counts["hinge"] = self.events
        amp = self.amplifier
        I = X[:, N + rig.i_q]
        if n:
            amp.current_a = float(I[-1])
            amp.voltage_v = float(v_amp[-1])
            amp.update_thermal(I, self.h)
            self._sync_elec()
            if self._stepper is self._off:
                amp.current_a = amp.voltage_v = 0.0
        u, v, a = X[:, :N], X[:, N:2 * N], X[:, 2 * N:]
        ip = self._stepper.ip
        return dict(
            phi=u[:, ip].copy(), phi_dot=v[:, ip].copy(), phi_ddot=a[:, ip].copy(),
            theta=u[:, ip].copy(), theta_dot=v[:, ip].copy(), theta_ddot=a[:, ip].copy(),
            tip_w=u @ rig.tip, tip_a=a @ rig.tip, force_n=rig.stinger_force(X),
            generator_v=ug[:n].copy(), amplifier_v=v_amp, coil_current_a=I.copy(),
            armature_m=u[:, rig.i_xa].copy(), stuck=stuck,
        )

    def _watch_current(self, I: np.ndarray):
        """Over-current: the limit exceeded continuously for the trip time latches."""
        over = np.abs(I) > self.config.amplifier.current_limit_a
        if over.all():
            self._over_samples += over.size
        else:
            self._over_samples = int(over.size - 1 - np.flatnonzero(~over)[-1])
        if self._over_samples >= self._trip_samples:
            self.amplifier.trip("over_current")
            self._count("trip_over_current")
            self._sync_elec()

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
        self._on.set_hinge(scaled)
        self._off.set_hinge(scaled)
