"""The simulated modal-test set-up: a free–free substructure, a hammer, an LDV.

:class:`ModalPhysics` has the ``RigPhysics`` interface (so a
:class:`~rigctl.sim.rig.SimulatedRig` serves it through the same simulated
generator, digitizer, amplifier and laser, on the same transports); its
digitizer channels are ``force`` (the hammer's load cell) and ``velocity``
(the LDV's velocity decoder output).  There is no shaker: the generator and
amplifier are served but drive nothing.

* **Structure.**  An ``identify update`` model file (default: the built-in
  free–free aluminium plate :data:`DEFAULT_MODEL_TOML`, 105 DOF) whose group
  factors are set to TRUE values that differ from the analytical model
  (:data:`DEFAULT_TRUE_FACTORS`), so that an update has something to find.
  Response by modal superposition of all its modes below 0.4 × the sample
  rate, each a second-order filter discretised exactly for a force that is
  linear between samples (first-order hold); modal damping ζ = η/2 (η the
  model's loss factor: the hysteretic damping of the model is not causal).
  The rigid-body modes hang on a soft suspension (``suspension_hz``,
  ``suspension_damping``), as a free–free test piece on bungees.
* **Hammer.**  A half-sine pulse of width π·√(m/k) (hammer mass, tip
  stiffness), the peak force scattered by ``peak_scatter`` (an operator's
  hand); hit numbers in ``double_hits`` get a second, weaker impact
  ``double_hit_delay_s`` later, those in ``overload_hits`` a blow of
  ``overload_peak_n``.  The load cell's output carries ``noise_n`` RMS of
  electrical noise (it measures, it does not excite the structure): a live
  IEPE input never reads exactly 0 V, which ``rigctl check`` tests.
* **LDV.**  Measures the velocity along the model DOF it points at (moved per
  point); decoder noise (RMS) and range (the output clips beyond it).
* **The operator.**  :meth:`ModalPhysics.operator_point` points the LDV or
  moves the hammer, :meth:`ModalPhysics.operator_hits` schedules hits every
  ``hit_interval_s`` — what a person at the rig does after a prompt.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import scipy.linalg as sla
import tomllib
from scipy import signal

from identify.modal.model_file import UpdateModel, parse_model
from identify.modal.plate_case import PLATE_MODEL_TOML, PLATE_TRUE_FACTORS

__all__ = ["DEFAULT_MODEL_TOML", "DEFAULT_TRUE_FACTORS", "HammerConfig", "LdvConfig",
           "ModalRigConfig", "ModalPhysics", "MODAL_CHANNELS"]

MODAL_CHANNELS = ("force", "velocity")
#: an FE mode below this is a rigid-body mode of the free–free model
RIGID_BELOW_HZ = 0.5

#: the built-in test piece (an ``identify update`` model file): the paper's wing A size
DEFAULT_MODEL_TOML = PLATE_MODEL_TOML

#: the built-in plate's true factors (parameter name -> factor; others 1)
DEFAULT_TRUE_FACTORS = PLATE_TRUE_FACTORS


@dataclass
class HammerConfig:
    mass_kg: float = 0.1
    tip_stiffness_n_m: float = 1.0e6          # the tip sets the pulse width
    peak_n: float = 20.0
    peak_scatter: float = 0.15                # relative std of the peak
    hit_interval_s: float = 2.5
    double_hits: list = field(default_factory=list)     # hit numbers (0-based, whole run)
    double_hit_delay_s: float = 0.004
    double_hit_fraction: float = 0.35
    overload_hits: list = field(default_factory=list)
    overload_peak_n: float = 215.0            # just inside the default input range (222 N)
    noise_n: float = 0.002                    # load cell + conditioning noise, RMS [N]

    @property
    def pulse_width_s(self) -> float:
        """Contact time of a half-sine impact: half a period of hammer mass on tip stiffness."""
        return math.pi * math.sqrt(self.mass_kg / self.tip_stiffness_n_m)


@dataclass
class LdvConfig:
    noise_m_s: float = 2.0e-6                 # decoder noise, RMS
    range_m_s: float = 1.0                    # decoder range (output clips beyond)
    volts_per_m_s: float = 10.0               # decoder output scale


@dataclass
class ModalRigConfig:
    model_toml: str = DEFAULT_MODEL_TOML
    model_source: str = "built-in plate"
    true_factors: dict = field(default_factory=lambda: dict(DEFAULT_TRUE_FACTORS))
    sample_rate_hz: float = 51200.0
    suspension_hz: float = 2.0
    suspension_damping: float = 0.25
    modal_damping: float | None = None        # default: loss_factor / 2
    force_volts_per_n: float = 0.0225         # the hammer's load cell (IEPE)
    hammer: HammerConfig = field(default_factory=HammerConfig)
    ldv: LdvConfig = field(default_factory=LdvConfig)
    seed: int = 1
    channels: tuple = MODAL_CHANNELS

    @classmethod
    def from_file(cls, path, **keys) -> "ModalRigConfig":
        p = Path(path)
        text = p.read_text()
        tomllib.loads(text)                   # a TOML error here names the file below
        return cls(model_toml=text, model_source=str(p), **keys)

    def model(self) -> UpdateModel:
        return parse_model(tomllib.loads(self.model_toml), self.model_source, Path("."))


@dataclass
class _Pulse:
    start_s: float
    width_s: float
    peak_n: float


class ModalPhysics:
    """The free–free structure, hammer and LDV (module docstring)."""

    def __init__(self, config: ModalRigConfig | None = None):
        self.config = config or ModalRigConfig()
        c = self.config
        self.fs = float(c.sample_rate_hz)
        self.model = c.model()
        names = [p.name for p in self.model.parameters]
        unknown = sorted(set(c.true_factors) - set(names))
        if unknown:
            raise ValueError(f"true_factors: unknown parameter(s) {', '.join(unknown)}; the model "
                             f"has {', '.join(names)}")
        self.factors = np.array([float(c.true_factors.get(n, 1.0)) for n in names])
        K, M = self.model.matrices(self.factors)
        lam, phi = sla.eigh(K.toarray(), M.toarray())
        zeta = c.modal_damping if c.modal_damping is not None else self.model.loss_factor / 2
        w_rigid = 2 * math.pi * c.suspension_hz
        # rigid-body modes (numerically zero: far below 1 Hz) hang on the suspension
        rigid = lam < (2 * math.pi * RIGID_BELOW_HZ) ** 2
        w = np.sqrt(np.clip(lam, 0.0, None))
        w[rigid] = w_rigid
        z = np.where(rigid, c.suspension_damping, zeta)
        keep = w < 2 * math.pi * 0.4 * self.fs
        self.omega, self.zeta, self.phi = w[keep], z[keep], phi[:, keep]
        self.true_frequencies_hz = np.sort(w[keep & ~rigid]) / (2 * math.pi)
        dt = 1.0 / self.fs
        self._ba = []
        for wr, zr in zip(self.omega, self.zeta):
            A = np.array([[0.0, 1.0], [-wr * wr, -2 * zr * wr]])
            sysd = signal.cont2discrete((A, np.array([[0.0], [1.0]]), np.array([[0.0, 1.0]]),
                                         np.zeros((1, 1))), dt, method="foh")
            b, a = signal.ss2tf(*sysd[:4])
            self._ba.append((np.ravel(b), np.ravel(a)))
        self._zi = np.zeros((len(self._ba), 2))
        self._sample = 0
        self._rng = np.random.default_rng(c.seed)
        # its own stream: the load cell's noise leaves the LDV noise sequence as it was
        self._rng_force = np.random.default_rng([c.seed, 1])
        self._pulses: list[_Pulse] = []
        self.hits_scheduled = 0
        self._last_force = 0.0
        self.reference = self._default_dof()
        self.response = self.reference
        self.drive: dict = {}
        self.amp = dict(enabled=False, gain=10.0, fault=None)
        self.last_overload = {ch: False for ch in c.channels}
        self.ranges = {ch: 10.0 for ch in c.channels}

    # ------------------------------------------------------------ the model's points
    def _default_dof(self) -> int:
        dm = self.model.sub.dof_map
        if dm is None:
            return 0
        w = np.flatnonzero(dm[:, 1] == 3)
        return int(w[0] if w.size else 0)

    def dof(self, node: int, component: int) -> int:
        return self.model.sub.dof_index(node, component)

    # ------------------------------------------------------------ the operator
    def operator_point(self, *, response=None, reference=None) -> None:
        """Point the LDV at ``response`` and/or put the hammer at ``reference``
        ((node, component) of the model)."""
        if response is not None:
            self.response = self.dof(*response)
        if reference is not None:
            self.reference = self.dof(*reference)

    def operator_hits(self, n: int, first_delay_s: float = 0.3) -> float:
        """Schedule ``n`` hits, the first ``first_delay_s`` from now; returns the
        simulated time after the last hit's ring-down (one interval)."""
        h = self.config.hammer
        t = self.time_s + first_delay_s
        for _ in range(int(n)):
            k = self.hits_scheduled
            peak = h.peak_n * max(0.2, 1 + h.peak_scatter * float(self._rng.standard_normal()))
            if k in h.overload_hits:
                peak = h.overload_peak_n
            self._pulses.append(_Pulse(t, h.pulse_width_s, peak))
            if k in h.double_hits:
                self._pulses.append(_Pulse(t + h.pulse_width_s + h.double_hit_delay_s,
                                           h.pulse_width_s, h.double_hit_fraction * peak))
            self.hits_scheduled += 1
            t += h.hit_interval_s
        return t

    # ------------------------------------------------------------ RigPhysics interface
    @property
    def sample_index(self) -> int:
        return self._sample

    @property
    def time_s(self) -> float:
        return self._sample / self.fs

    def set_drive(self, **kw) -> None:
        self.drive = dict(kw)                 # no shaker on a modal test

    def set_amplifier(self, enabled: bool, gain: float | None = None) -> None:
        if gain is not None:
            self.amp["gain"] = float(gain)
        self.amp["enabled"] = bool(enabled)

    def amplifier_state(self) -> dict:
        return dict(current_a=0.0, voltage_v=0.0, enabled=bool(self.amp["enabled"]), fault=None)

    def reset_amplifier_fault(self) -> None:
        self.amp["enabled"] = False

    def laser_reading(self) -> dict:
        return dict(displacement_m=0.0, status="OK")

    def set_input_range(self, channel: str, range_v: float) -> None:
        self.ranges[channel] = float(range_v)

    def _force(self, t: np.ndarray) -> np.ndarray:
        f = np.zeros_like(t)
        t0, t1 = float(t[0]), float(t[-1])
        for p in self._pulses:
            if p.start_s > t1 or p.start_s + p.width_s < t0:
                continue
            u = (t - p.start_s) / p.width_s
            on = (u >= 0) & (u <= 1)
            f[on] += p.peak_n * np.sin(np.pi * u[on])
        # forget pulses long past
        self._pulses = [p for p in self._pulses if p.start_s + p.width_s >= t0 - 1.0]
        return f

    def advance(self, n_samples: int) -> dict:
        n = int(n_samples)
        c = self.config
        t = (self._sample + np.arange(n)) / self.fs
        force = self._force(t) if n else np.zeros(0)
        v = np.zeros(n)
        if n:
            phi_ref = self.phi[self.reference]
            phi_resp = self.phi[self.response]
            for r, (b, a) in enumerate(self._ba):
                gain = phi_ref[r]
                y, self._zi[r] = signal.lfilter(b, a, gain * force, zi=self._zi[r])
                v += phi_resp[r] * y
            v = v + c.ldv.noise_m_s * self._rng.standard_normal(n)
            v = np.clip(v, -c.ldv.range_m_s, c.ldv.range_m_s)
            self._last_force = float(force[-1])
        self._sample += n
        measured = force + c.hammer.noise_n * self._rng_force.standard_normal(n) if n else force
        volts_f = c.force_volts_per_n * measured
        volts_v = c.ldv.volts_per_m_s * v
        self.last_overload = {"force": bool(n and np.max(np.abs(volts_f)) > self.ranges["force"]),
                              "velocity": False}
        return {"force": volts_f, "velocity": volts_v}

    def describe(self) -> SimpleNamespace:
        return SimpleNamespace(parameters=[p.name for p in self.model.parameters],
                               true_factors=self.factors.copy(),
                               frequencies_hz=self.true_frequencies_hz.copy())


def modal_sensors(config: ModalRigConfig) -> dict:
    """The calibration sheet of the modal set-up's inputs (``rigctl.rig_setup.SensorCal``)."""
    from ..rig_setup import SensorCal
    v_range = 10.0
    return {
        "force": SensorCal("force", "force", "N", config.force_volts_per_n, "AC", True, 0.0, 5.0,
                           noise_limit=0.05),
        "velocity": SensorCal("velocity", "velocity", "m/s", config.ldv.volts_per_m_s, "DC",
                              False, 0.0, v_range, noise_limit=1e-3),
    }


def start_modal_rig(config: ModalRigConfig | None = None, *, fast: bool = True):
    """A started :class:`~rigctl.sim.rig.SimulatedRig` serving :class:`ModalPhysics`."""
    from .rig import SimOptions, SimulatedRig
    physics = ModalPhysics(config)
    rig = SimulatedRig(physics.config, physics=physics, fast=fast,
                       options=SimOptions(fast=fast, iepe_sensors=["force"]))
    rig.start()
    return rig


def _table(where: str, cls, table, skip=()) -> dict:
    if not isinstance(table, dict):
        raise ValueError(f"{where}: [{where.split(':')[-1].strip()}] must be a table")
    names = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
    out = {}
    for key, value in table.items():
        if key not in names or key in skip:
            raise ValueError(f"{where}: unknown key {key!r}; expected one of "
                             f"{', '.join(k for k in names if k not in skip)}")
        default = getattr(cls(), key) if key not in ("model_toml",) else None
        if isinstance(default, list):
            ok = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool)
                                                 for v in value)
        elif isinstance(default, dict):
            ok = isinstance(value, dict) and all(isinstance(v, (int, float))
                                                 and not isinstance(v, bool) for v in value.values())
        else:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0
        if not ok:
            raise ValueError(f"{where}: {key} = {value!r}: expected "
                             + ("a list of hit numbers" if isinstance(default, list) else
                                "a table of parameter factors" if isinstance(default, dict) else
                                "a number >= 0"))
        out[key] = value
    return out


def load_modal_config(path) -> ModalRigConfig:
    """The modal set-up from a TOML file: ``[modal]`` (``model`` = an
    ``identify update`` model file, relative to this file; ``true_factors``;
    ``suspension_hz``, ``suspension_damping``, ``modal_damping``,
    ``sample_rate_hz``, ``force_volts_per_n``, ``seed``), ``[hammer]``
    (:class:`HammerConfig` keys), ``[ldv]`` (:class:`LdvConfig` keys).
    A problem is a ValueError of one line naming the file and key."""
    p = Path(path)
    where = str(p)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ValueError(f"{where}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - {"modal", "hammer", "ldv"})
    if unknown:
        raise ValueError(f"{where}: unknown table [{unknown[0]}]; expected [modal], [hammer], [ldv]")
    modal = dict(doc.get("modal", {}))
    model = modal.pop("model", None)
    keys = _table(f"{where}: modal", ModalRigConfig, modal,
                  skip=("model_toml", "model_source", "hammer", "ldv", "channels"))
    cfg = ModalRigConfig(**keys)
    if model is not None:
        mp = p.parent / str(model)
        try:
            cfg.model_toml, cfg.model_source = mp.read_text(), str(mp)
        except OSError as exc:
            raise ValueError(f"{where}: modal.model = {model!r}: cannot read {mp} "
                             f"({exc.strerror or exc})") from None
    cfg.hammer = HammerConfig(**_table(f"{where}: hammer", HammerConfig, doc.get("hammer", {})))
    cfg.ldv = LdvConfig(**_table(f"{where}: ldv", LdvConfig, doc.get("ldv", {})))
    return cfg
