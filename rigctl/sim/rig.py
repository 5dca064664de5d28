"""The simulated rig: instruments on real transports around one ``RigPhysics``.

:class:`SimulatedRig` owns one physics engine and a simulated clock, and
serves

* ``generator`` – :class:`SimGenerator`, Keysight 33500B-like SCPI, on a TCP port;
* ``digitizer`` – :class:`SimDigitizer`, SCPI with binary data blocks, on a TCP port;
* ``amplifier`` – the ASCII amplifier protocol on a pseudo-terminal;
* ``laser`` – the laser head protocol on a pseudo-terminal.

Clock: in real time (default) a clock thread advances the physics so that
simulated time follows the wall clock, and a ``FETC?`` waits for its samples
to exist; with ``fast=True`` there is no clock thread and a ``FETC?``
advances the physics as quickly as it can compute the samples it needs
(simulated time then only moves while the digitizer acquires).

::

    with SimulatedRig(fast=True) as rig:
        gen = FunctionGenerator.open(rig.resources()["generator"])

``rigctl sim --config FILE`` reads the TOML file with
:func:`load_sim_config`: ``[sim]`` (options below) and ``[faults.*]``
(:mod:`rigctl.sim.faults`) are this module's; every other key is the
physics' ``RigConfig`` (``RigConfig.from_dict``).  ``[sim]`` keys:

=============================  ==========  ==========================================
key                            default     meaning
=============================  ==========  ==========================================
``fast``                       false       run faster than real time
``generator_port``             0           TCP port (0: the OS picks)
``digitizer_port``             0           TCP port (0: the OS picks)
``digitizer_buffer_samples``   1048576     acquisition buffer per channel; beyond it
                                           new samples are discarded (OVERRUN flag)
``ac_coupling_corner_hz``      0.5         −3 dB corner of AC coupling (1st order)
``iepe_sensors``               ["force", "acceleration"]  signals that read 0 V
                                           unless their input's IEPE current is on
``tick_s``                     0.005       real-time clock step
``keysight_daq``               false       also serve one simulated Keysight 34465A
                                           per signal (:mod:`rigctl.sim.sim_truevolt`);
                                           ``resources()["keysight-daq"]`` addresses them
``keysight_indefinite_blocks`` false       the meters answer ``#0`` indefinite blocks
``keysight_memory``            2000000     readings each meter stores
``laser_protocol``             "rigctl"    the laser's command set: "rigctl" (the
                                           original head), "keyence-lkg" or
                                           "polytec-ofv" (:mod:`rigctl.sim.sim_lasers`)
``laser_decimals``             4           LK-G: decimals of the measured values
``structure``                  "hinge"     what the shaker drives: "hinge" (the
                                           single-DOF hinge, :mod:`rigctl.sim.physics`)
                                           or "fin" (the coupled fin, its options the
                                           ``[fin]`` table: :mod:`rigctl.sim.fin_physics`)
=============================  ==========  ==========================================
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field

import tomllib

from ..drivers.digitizer import MAX_BLOCK
from .faults import INSTRUMENTS, FaultConfigError, FaultPlan, InstrumentFaults, parse_faults
from .serial_protocol import AmplifierProtocol, LaserProtocol
from .servers import PtySerialServer, ScpiTcpServer
from .sim_digitizer import DEFAULT_CHANNELS, SimDigitizer
from .sim_generator import SimGenerator
from .sim_lasers import LkgProtocol, OfvProtocol
from .sim_truevolt import SimTruevolt

log = logging.getLogger(__name__)

class SimConfigError(ValueError):
    """A simulator configuration problem, as one line naming the key."""


#: the allowed values of the string options of [sim]
CHOICES = {"laser_protocol": ("rigctl", "keyence-lkg", "polytec-ofv"),
           "structure": ("hinge", "fin")}


@dataclass
class SimOptions:
    fast: bool = False
    generator_port: int = 0
    digitizer_port: int = 0
    digitizer_buffer_samples: int = 1 << 20
    ac_coupling_corner_hz: float = 0.5
    iepe_sensors: list = field(default_factory=lambda: ["force", "acceleration"])
    tick_s: float = 0.005
    keysight_daq: bool = False
    keysight_indefinite_blocks: bool = False
    keysight_memory: int = 2_000_000
    laser_protocol: str = "rigctl"
    laser_decimals: int = 4
    structure: str = "hinge"


@dataclass
class SimConfigFile:
    rig: object            # RigConfig
    sim: SimOptions
    faults: dict           # name -> InstrumentFaults


def parse_sim_options(table: dict | None, where: str = "sim") -> SimOptions:
    opts = SimOptions()
    if not table:
        return opts
    if not isinstance(table, dict):
        raise SimConfigError(f"[{where}] must be a table")
    names = [f.name for f in dataclasses.fields(SimOptions)]
    for key, value in table.items():
        if key not in names:
            raise SimConfigError(f"unknown key '{where}.{key}'; expected one of {', '.join(names)}")
        default = getattr(opts, key)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0
            value = float(value) if ok else value
        elif isinstance(default, str):
            ok = value in CHOICES[key]
            if not ok:
                raise SimConfigError(f"{where}.{key}: bad value {value!r}; expected one of "
                                     f"{', '.join(CHOICES[key])}")
        else:
            ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        if not ok:
            raise SimConfigError(f"{where}.{key}: bad value {value!r}")
        setattr(opts, key, value)
    if opts.generator_port > 65535 or opts.digitizer_port > 65535:
        raise SimConfigError(f"{where}: ports must be 0..65535")
    if opts.laser_decimals > 6:
        raise SimConfigError(f"{where}.laser_decimals must be 0..6")
    if opts.digitizer_buffer_samples < MAX_BLOCK:
        raise SimConfigError(f"{where}.digitizer_buffer_samples must be >= {MAX_BLOCK}")
    return opts


def load_sim_config(path=None, data: dict | None = None) -> SimConfigFile:
    """Read a simulator config (TOML); :class:`SimConfigError` names a bad key."""
    where = str(path) if path is not None else "config"
    if data is None:
        data = {}
        if path is not None:
            try:
                with open(path, "rb") as fh:
                    data = tomllib.load(fh)
            except OSError as exc:
                raise SimConfigError(f"{where}: cannot read: {exc.strerror or exc}") from None
            except tomllib.TOMLDecodeError as exc:
                raise SimConfigError(f"{where}: not valid TOML: {exc}") from None
    data = dict(data)
    try:
        sim = parse_sim_options(data.pop("sim", None))
        faults = parse_faults(data.pop("faults", None))
    except (SimConfigError, FaultConfigError) as exc:
        raise SimConfigError(f"{where}: {exc}") from None
    try:
        from .config import RigConfig
    except ImportError as exc:  # pragma: no cover - the physics package is missing
        raise SimConfigError(f"{where}: rig configuration unavailable: {exc}") from None
    try:
        rig = RigConfig.from_dict(data) if hasattr(RigConfig, "from_dict") else RigConfig(**data)
    except (ValueError, TypeError, KeyError) as exc:
        raise SimConfigError(f"{where}: {exc}") from None
    for name in sim.iepe_sensors:
        if name not in _channel_names(rig):
            raise SimConfigError(f"{where}: sim.iepe_sensors: unknown signal {name!r}")
    if sim.structure == "fin":
        _check_fin(rig, path, where)
    return SimConfigFile(rig, sim, faults)


def _check_fin(rig, path, where: str) -> None:
    """The fin's own checks now, so a bad [fin] is a one-line config error;
    ``fin.hinge_model`` is relative to the config file's folder."""
    import dataclasses as dc
    from pathlib import Path

    from .fin_physics import check_fin_config
    hm = rig.fin.hinge_model
    if hm and path is not None and not Path(hm).is_absolute():
        rig.fin = dc.replace(rig.fin, hinge_model=str(Path(path).parent / hm))
    try:
        check_fin_config(rig)
    except ValueError as exc:
        raise SimConfigError(f"{where}: {exc}") from None


def _channel_names(config) -> tuple[str, ...]:
    own = getattr(config, "channels", None)      # e.g. the modal-test set-up's
    if own:
        return tuple(own)
    try:
        from .config import CHANNELS
        return tuple(CHANNELS)
    except ImportError:  # pragma: no cover
        return DEFAULT_CHANNELS


# ---------------------------------------------------------------------------
# the rig
# ---------------------------------------------------------------------------

class SimulatedRig:
    """One physics engine, a clock and four simulated instruments (module docstring).

    Parameters
    ----------
    config:
        ``RigConfig`` (default ``RigConfig()``).
    physics:
        An object with the ``RigPhysics`` interface (default
        ``RigPhysics(config)``); tests pass a stand-in.
    fast:
        Run faster than real time.
    faults:
        The ``[faults]`` table (dict of instrument → keys) or a dict of
        :class:`~rigctl.sim.faults.InstrumentFaults`.
    options:
        :class:`SimOptions` (ports, buffer size, AC corner, IEPE sensors).
    """

    def __init__(self, config=None, *, physics=None, fast: bool | None = None,
                 faults: dict | None = None, options: SimOptions | None = None):
        self.options = options or SimOptions()
        if config is None:
            config = getattr(physics, "config", None)
        if config is None:
            from .config import RigConfig
            config = RigConfig()
        self.config = config
        if physics is None and self.options.structure == "fin":
            from .fin_physics import FinRigPhysics
            physics = FinRigPhysics(config)
        if physics is None:
            from .physics import RigPhysics
            physics = RigPhysics(config)
        self.physics = physics
        self.fast = self.options.fast if fast is None else bool(fast)
        self.sample_rate = float(getattr(config, "sample_rate_hz", 51200.0))
        self.lock = threading.RLock()
        self.stopping = False
        self._samples = 0
        self._clock_thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self.lag_warned = False
        self.started = False
        #: drive-state transitions as the instruments themselves hold them:
        #: (time.monotonic(), time.time(), generator output on, amplifier enabled).
        #: time.monotonic() is the system-wide CLOCK_MONOTONIC, comparable
        #: with another process's on the same machine.
        self.state_log: list[tuple[float, float, bool, bool]] = []
        self._state_lock = threading.Lock()

        if faults and all(isinstance(v, InstrumentFaults) for v in faults.values()):
            fcfg = {n: faults.get(n, InstrumentFaults()) for n in INSTRUMENTS}
        else:
            fcfg = parse_faults(faults)

        self.generator = SimGenerator(self)
        self.digitizer = SimDigitizer(self, _channel_names(config),
                                      buffer_samples=self.options.digitizer_buffer_samples,
                                      ac_corner_hz=self.options.ac_coupling_corner_hz,
                                      iepe_sensors=self.options.iepe_sensors)
        self.amplifier = AmplifierProtocol(self)
        amp_cfg = getattr(config, "amplifier", None)
        if amp_cfg is not None and hasattr(amp_cfg, "gain_v_per_v"):
            self.amplifier.gain = round(float(amp_cfg.gain_v_per_v), 2)
        self.laser = self._laser_protocol()
        self.plans = {
            "generator": FaultPlan("generator", fcfg["generator"], self.generator.canonical),
            "digitizer": FaultPlan("digitizer", fcfg["digitizer"], self.digitizer.canonical),
            "amplifier": FaultPlan("amplifier", fcfg["amplifier"], self.amplifier.canonical),
            "laser": FaultPlan("laser", fcfg["laser"], self.laser.canonical),
        }
        self.generator.inject_error = self.plans["generator"].injected_error
        self.digitizer.inject_error = self.plans["digitizer"].injected_error
        self.digitizer.faults = self.plans["digitizer"]
        self.amplifier.faults = self.plans["amplifier"]
        self.laser.faults = self.plans["laser"]
        self.servers: dict[str, ScpiTcpServer | PtySerialServer] = {
            "generator": ScpiTcpServer("generator", self.generator, self.plans["generator"],
                                       port=self.options.generator_port),
            "digitizer": ScpiTcpServer("digitizer", self.digitizer, self.plans["digitizer"],
                                       port=self.options.digitizer_port),
            "amplifier": PtySerialServer("amplifier", self.amplifier, self.plans["amplifier"]),
            "laser": PtySerialServer("laser", self.laser, self.plans["laser"]),
        }
        #: Keysight digitizing DMMs, one per signal (``[sim] keysight_daq``)
        self.meters: list[SimTruevolt] = []
        if self.options.keysight_daq:
            for i, label in enumerate(_channel_names(config)):
                meter = SimTruevolt(self, label, i + 1, memory=self.options.keysight_memory,
                                    indefinite=self.options.keysight_indefinite_blocks)
                self.meters.append(meter)
                self.servers[f"dmm-{label}"] = ScpiTcpServer(f"dmm-{label}", meter)
        # bring the physics in line with the instruments' power-up state
        self.generator.reset()
        with self.amplifier.lock:
            self.amplifier._apply()

    def _laser_protocol(self) -> LaserProtocol:
        kind = self.options.laser_protocol
        if kind == "keyence-lkg":
            return LkgProtocol(self, decimals=self.options.laser_decimals)
        if kind == "polytec-ofv":
            return OfvProtocol(self)
        return LaserProtocol(self)

    def note_drive_state(self) -> None:
        """Append to :attr:`state_log` if the drive state changed."""
        g = bool(getattr(getattr(self, "generator", None), "output", False))
        a = bool(getattr(getattr(self, "amplifier", None), "enabled", False))
        with self._state_lock:
            if not self.state_log or self.state_log[-1][2:] != (g, a):
                self.state_log.append((time.monotonic(), time.time(), g, a))

    def drive_off_since(self, t0: float):
        """First time.monotonic() at or after ``t0`` when the generator output
        was off or the amplifier disabled (and the one each became so), or None."""
        with self._state_lock:
            log_ = list(self.state_log)
        out: dict[str, float | None] = {"drive": None, "generator": None, "amplifier": None}
        state = None
        for t, _, g, a in log_:
            if t < t0:
                state = (g, a)
                continue
            if out["generator"] is None and not g:
                out["generator"] = t
            if out["amplifier"] is None and not a:
                out["amplifier"] = t
        if state is not None:
            # already off at t0
            if not state[0]:
                out["generator"] = t0
            if not state[1]:
                out["amplifier"] = t0
        ts: list[float] = [t for t in (out["generator"], out["amplifier"]) if t is not None]
        out["drive"] = min(ts) if ts else None
        return out

    # -- clock -------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self._samples / self.sample_rate

    @property
    def sample_index(self) -> int:
        return self._samples

    def advance(self, n: int) -> None:
        """Advance the physics by ``n`` samples and feed the digitizer."""
        n = int(n)
        if n <= 0:
            return
        with self.lock:
            out = self.physics.advance(n)
            self._samples += n
            self.digitizer.on_samples(out, n)
            for meter in self.meters:
                meter.on_samples(out, n)
        self.amplifier.check_timers()

    def _clock(self) -> None:
        t0 = time.monotonic()
        s0 = self._samples
        tick = self.options.tick_s
        while not self._stop_event.wait(tick):
            target = s0 + int((time.monotonic() - t0) * self.sample_rate)
            n = target - self._samples
            if n > 2 * self.sample_rate and not self.lag_warned:
                self.lag_warned = True
                log.warning("simulated rig is %.1f s behind real time", n / self.sample_rate)
            while n > 0 and not self._stop_event.is_set():
                k = min(n, 4096)
                try:
                    self.advance(k)
                except Exception:  # pragma: no cover - physics bug: keep serving
                    log.exception("physics advance failed")
                    self._stop_event.wait(0.1)
                    break
                n -= k

    # -- life cycle -------------------------------------------------------
    def start(self) -> "SimulatedRig":
        if self.started:
            return self
        self.stopping = False
        self._stop_event.clear()
        started = []
        try:
            for srv in self.servers.values():
                srv.start()
                started.append(srv)
        except Exception:
            for srv in started:
                srv.stop()
            raise
        if not self.fast:
            self._clock_thread = threading.Thread(target=self._clock, name="sim-clock",
                                                  daemon=True)
            self._clock_thread.start()
        self.started = True
        return self

    def stop(self) -> None:
        if not self.started:
            return
        self.stopping = True
        self._stop_event.set()
        for cond in [self.digitizer.cond, *(m.cond for m in self.meters)]:
            with cond:
                cond.notify_all()
        if self._clock_thread is not None:
            self._clock_thread.join(5)
            self._clock_thread = None
        for srv in self.servers.values():
            srv.stop()
        self.started = False

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- introspection and faults -------------------------------------------
    def resources(self) -> dict[str, str]:
        """``{"generator": "TCPIP0::127.0.0.1::<port>::SOCKET", ..., "amplifier": "/dev/pts/N", ...}``"""
        out = {name: srv.resource for name, srv in self.servers.items()
               if not name.startswith("dmm-")}
        if self.meters:
            out["keysight-daq"] = ";".join(f"{m.label}={self.servers['dmm-' + m.label].resource}"
                                           for m in self.meters)
        return out

    def inject(self, instrument: str, **keys) -> None:
        """Add fault keys (see :mod:`rigctl.sim.faults`) to one instrument at run time."""
        if instrument not in self.plans:
            raise FaultConfigError(f"unknown instrument {instrument!r}")
        self.plans[instrument].update(**keys)

    def clear_faults(self, instrument: str | None = None) -> None:
        for name in ([instrument] if instrument else list(self.plans)):
            self.plans[name].clear()

    def drop(self, instrument: str, mode: str = "reset") -> None:
        """Drop an instrument's connection now (TCP reset / pty hang-up)."""
        srv = self.servers[instrument]
        if isinstance(srv, ScpiTcpServer):
            srv.drop_connections(mode)
        else:
            srv.hang_up()

    def internal_errors(self) -> int:
        """Handler bugs caught by the simulated instruments (0 in a healthy run)."""
        return (self.generator.internal_errors + self.digitizer.internal_errors
                + self.amplifier.internal_errors + self.laser.internal_errors
                + sum(m.internal_errors for m in self.meters))
