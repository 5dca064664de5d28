"""Connect to the instruments, bring them into a known state, describe the sensors.

The instruments, their drivers and the sensors come from a rig file
(:mod:`rigctl.rigfile`, ``--rig``); without one, from the rig-file template
(the built-in table below).  Drivers are looked up by name in
:mod:`rigctl.drivers.registry` (built-in table + ``rigctl.drivers`` entry
points).

``--sim`` starts a :class:`~rigctl.sim.rig.SimulatedRig` in this process
(``--fast``: faster than real time) and connects to it through the same
drivers and transports as to the real rig; ``--sim-config FILE`` is the
simulator's TOML (physics keys, ``[sim]``, ``[faults.*]``, as for
``rigctl sim --config``).

Sensors (:class:`SensorCal`) – what the digitizer inputs carry
---------------------------------------------------------------
=============  ============  ==============  ========  =========================
input label    quantity      sensitivity     coupling  notes
=============  ============  ==============  ========  =========================
force          force [N]     22.5 mV/N       AC, IEPE  ICP force link
displacement   displacement  1 V/mm          DC        laser head analog output,
               [m]                                     0.2 ms internal latency
acceleration   acceleration  1.0197 mV/m/s²  AC, IEPE  10 mV/g accelerometer
               [m/s^2]
drive          voltage [V]   1 V/V           DC        generator output monitor
current        current [A]   0.1 V/A         DC        amplifier current monitor
=============  ============  ==============  ========  =========================

This table is the ``[sensors]`` of :data:`rigctl.rigfile.TEMPLATE` (parsed
from it).  With ``--sim`` and no rig file the sensitivities are this
table's (the calibration sheet), latencies and input ranges the
simulator's (:func:`sensors_from_sim_config`); with a rig file, the rig
file's (and the simulated hardware follows it).
Sensitivities are also written to the digitizer (``CHAN<n>:SENS``) and
into the run file.

Conditioning applied before samples are recorded (so the recorded channels
are time-aligned physical quantities; each channel's attributes say what
was done): volts / sensitivity → SI; AC-coupled inputs are corrected for
the digitizer's first-order 0.5 Hz high-pass (its exact inverse,
``ac_corrected_hz``); a sensor latency (the laser's 0.2 ms) is removed by
reading that channel ``latency_s`` later (4-point Lagrange interpolation,
``latency_corrected_s``).
"""

from __future__ import annotations

import inspect
import math
import sys
from pathlib import Path
from typing import Any

import tomllib

from .drivers import RigError
from .drivers.registry import DriverError, load_driver, resource_manager
from .rigfile import ROLES, RigFile, SensorCal, template_rig

__all__ = ["SensorCal", "DEFAULT_SENSORS", "AC_CORNER_HZ", "Rig", "start_sim", "block_size_for",
           "sensors_from_sim_config", "rig_from_args", "sim_config_data"]

#: -3 dB corner of the digitizer's AC coupling [Hz] (first order).
AC_CORNER_HZ = 0.5


def _defaults() -> dict[str, SensorCal]:
    return template_rig().sensors


DEFAULT_SENSORS = _defaults()


def sensors_from_sim_config(cfg) -> dict[str, SensorCal]:
    """The calibration sheet used with a simulated rig: the nominal
    sensitivities of the table above (what the lab believes), the latency
    and input range of the simulator's sensors.  A simulator config that
    changes a sensitivity (a reversed or mis-calibrated sensor) thus makes
    the hardware differ from the sheet, as on a real bench, and ``rigctl
    check`` catches it."""
    out = _defaults()
    for name, cal in out.items():
        sc = getattr(cfg.sensors, name, None)
        if sc is None:
            continue
        cal.latency_s = float(sc.latency_s)
        cal.range_v = float(sc.range_v)
    return out


def block_size_for(fs: float) -> int:
    """Samples per fetch: a power of two near 25 ms (256 .. 8192)."""
    n = 1 << int(round(math.log2(max(1.0, fs * 0.025))))
    return int(min(8192, max(256, n)))


def drive_hint(ratio: float, rig=None) -> str:
    """Why the drive monitor reads ``ratio`` x the commanded amplitude (the loop
    check's message): a 50 ohm source told the wrong load is off by 2."""
    entry = getattr(rig, "entries", {}).get("generator")
    told = getattr(entry, "load_ohm", None)
    where = getattr(getattr(rig, "rig_file", None), "path", None) or "the rig file"
    if abs(ratio - 2.0) <= 0.2 and told is not None and not math.isinf(told):
        return (f"twice the commanded amplitude: the generator is told its load is {told:g} ohm "
                f"but drives a high-impedance input; set generator.load = \"INF\" in {where}")
    if abs(ratio - 0.5) <= 0.05 and told is not None and math.isinf(told):
        return ("half the commanded amplitude: the generator is told its load is high "
                f"impedance but drives a 50 ohm input; set generator.load = 50 in {where}")
    return "generator, its output load setting, or the monitor wiring"


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def sim_config_data(rig: RigFile) -> dict:
    """The simulator-config keys a rig file sets: the hardware follows the sheet
    (sensitivities, latencies, arm length; a manual amplifier's gain)."""
    data: dict = {"arm_length_m": rig.arm_length_m, "sensors": {}}
    for label, cal in rig.sensors.items():
        data["sensors"][label] = {"sensitivity": cal.sensitivity, "latency_s": cal.latency_s}
    amp = rig.instruments.get("amplifier")
    if amp is not None and amp.driver == "manual":
        data["amplifier"] = {"gain_v_per_v": float(amp.gain_v_per_v or 0.0)}
    return data


def sim_data(rig: RigFile | None, config_path=None) -> dict | None:
    """The simulator config data for ``load_sim_config(config_path, data=...)``: the
    rig file's hardware with the ``config_path`` file's keys over it (None without
    a rig file: ``load_sim_config`` reads the file itself)."""
    from .sim.rig import load_sim_config

    if rig is None:
        return None
    own: dict = {}
    if config_path is not None:
        load_sim_config(config_path)      # the file's own problems, named as without a rig file
        with open(config_path, "rb") as fh:
            own = tomllib.load(fh)
    return _merge(sim_config_data(rig), own)


def sim_data_from_args(args) -> dict | None:
    """:func:`sim_data` for ``rigctl sim --rig FILE [--config FILE]``."""
    from .rigfile import load_rig_arg
    return sim_data(load_rig_arg(args), getattr(args, "config", None))


def start_sim(*, fast: bool, config_path=None, rig: RigFile | None = None):
    """Start a simulated rig in this process; returns it (``.resources()``).
    ``rig``: a rig file the simulated hardware follows (``config_path`` keys win)."""
    from .sim.rig import SimulatedRig, load_sim_config

    # SimConfigError -> caller's usage error
    cfg = load_sim_config(config_path, data=sim_data(rig, config_path))
    sim = SimulatedRig(cfg.rig, fast=bool(fast or cfg.sim.fast), faults=cfg.faults,
                       options=cfg.sim)
    sim.start()
    if rig is not None and rig.manual_amplifier:
        operator_switches_on(sim, rig)
    return sim


def operator_switches_on(sim, rig: RigFile) -> None:
    """A manual amplifier on the simulated rig: the operator's part (gain set, stage
    on) done on the simulated amplifier's front panel, its serial protocol."""
    from .drivers import AsciiPowerAmplifier

    amp = AsciiPowerAmplifier.open(sim.resources()["amplifier"])
    try:
        amp.gain = float(rig.instruments["amplifier"].gain_v_per_v or 0.0)
        amp.enable()
    finally:
        amp.close()


def _accepts(fn, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == name or p.kind is p.VAR_KEYWORD for p in params)


def _ask_stdin(prompt: str) -> bool:
    print(prompt, end="", flush=True)
    line = sys.stdin.readline()
    return line.strip().lower() in ("y", "yes")


class Rig:
    """The four instruments of the bench, connected (any may be None).

    ``rig``: the rig file (drivers, VISA libraries, generator load, sensors;
    default the template's drivers).  ``transcripts_dir``: record every
    instrument's session there (``<role>.jsonl``).  ``adapters``: replay –
    drivers are built on these adapters (``{role: ReplayAdapter}``) instead
    of opening an address (:meth:`replaying`).  ``assume_yes`` / ``ask``:
    a manual amplifier's gain confirmation."""

    def __init__(self, resources: dict, *, sensors: dict | None = None, sim=None,
                 timeout_s: float = 1.0, rig: RigFile | None = None,
                 transcripts_dir=None, adapters: dict | None = None,
                 assume_yes: bool = False, ask=None):
        self.resources = {k: v for k, v in resources.items() if v}
        self.rig_file = rig
        self.entries = dict(template_rig().instruments)
        if rig is not None:
            self.entries.update(rig.instruments)
            if "laser" not in rig.instruments:
                self.entries.pop("laser", None)
        default = rig.sensors if rig is not None else DEFAULT_SENSORS
        self.sensors = dict(sensors or default)
        self.sim = sim
        self.timeout_s = float(timeout_s)
        self.transcripts_dir = Path(transcripts_dir) if transcripts_dir else None
        self.adapters = dict(adapters or {})
        self.assume_yes = bool(assume_yes)
        self.ask = ask or _ask_stdin
        # drivers of each role's interface (a registry driver: any class)
        self.generator: Any = None
        self.digitizer: Any = None
        self.amplifier: Any = None
        self.laser: Any = None
        self.identities: dict[str, dict] = {}
        self.problems: list[str] = []
        self.channel_map: dict[str, int] = {}     # label -> digitizer input
        self.amplifier_gain = math.nan
        self.recorders: list = []

    @classmethod
    def replaying(cls, directory, *, rig: RigFile | None = None, sensors=None) -> "Rig":
        """A rig whose drivers replay the transcripts in ``directory`` (recorded with
        ``--record-transcripts``): no instrument is needed."""
        from .drivers.transcript import ReplayAdapter
        adapters, resources = {}, {}
        for role in ROLES:
            path = Path(directory) / f"{role}.jsonl"
            if path.exists():
                adapters[role] = ReplayAdapter(path)
                resources[role] = adapters[role].resource
        return cls(resources, sensors=sensors, rig=rig, adapters=adapters, assume_yes=True)

    def run_file_description(self) -> dict:
        """The rig file (or "template defaults") as the run file stores it."""
        if self.rig_file is None:
            return {"path": None, "note": "no rig file: the built-in drivers and the "
                                          "template's sensors"}
        return self.rig_file.as_json()

    def _open(self, role: str, res: str | None):
        entry = self.entries[role]
        cls, info = load_driver(entry.driver, role)
        kw: dict = {}
        if info.transport == "visa" and role not in self.adapters:
            kw["resource_manager"] = resource_manager(entry.visa_library)
        elif entry.visa_library != "@py" and info.transport != "visa":
            raise DriverError(f"visa_library {entry.visa_library!r} given, but driver "
                              f"{entry.driver!r} is not a VISA driver")
        if role == "generator" and entry.load_ohm is not None and _accepts(cls.open, "load"):
            kw["load"] = entry.load_ohm
        if entry.driver == "manual":
            kw.update(gain_v_per_v=entry.gain_v_per_v, model=entry.model, serial=entry.serial,
                      generator=self.generator)
        adapter = self.adapters.get(role)
        if adapter is not None and entry.driver != "manual":
            kw.pop("resource_manager", None)
            dev = cls(adapter, connect=False, **kw)
        else:
            dev = cls.open(res or "", timeout_s=entry.timeout_s or self.timeout_s, **kw)
        if self.transcripts_dir is not None and getattr(dev, "adapter", None) is not None:
            from .drivers.transcript import record_to
            rec = record_to(self.transcripts_dir / f"{role}.jsonl", dev.adapter, role=role,
                            driver=entry.driver, driver_class=info.target)
            dev.adapter = rec
            self.recorders.append(rec)
        return dev, entry

    def connect(self, *, required=("generator", "digitizer", "amplifier")) -> list[str]:
        """Open every configured instrument and read its identity.  Returns
        the problems (one line each); a required instrument missing is one."""
        self.problems = []
        for name in ROLES:
            entry = self.entries.get(name)
            if entry is None:
                continue
            manual = entry.driver == "manual"
            res = self.resources.get(name)
            if not res and not manual and name not in self.adapters:
                if name in required:
                    self.problems.append(f"{name}: no address configured")
                continue
            where = res or entry.driver
            try:
                dev, entry = self._open(name, res)
            except (RigError, DriverError) as exc:
                self.problems.append(f"{name}: cannot connect to {where}: {exc}")
                continue
            except Exception as exc:   # e.g. a serial port that does not exist
                self.problems.append(f"{name}: cannot connect to {where}: {exc}")
                continue
            setattr(self, name, dev)
            try:
                idn = dev.identify()
                self.identities[name] = {"resource": res or where, "manufacturer": idn.manufacturer,
                                         "model": idn.model, "serial": idn.serial,
                                         "firmware": idn.firmware, "driver": entry.driver}
            except RigError as exc:
                self.problems.append(f"{name}: no identity from {res}: {exc}")
                continue
            ident = self.identities[name]
            if name == "generator" and entry.load_ohm is not None:
                ident["output_load_ohm"] = "INF" if math.isinf(entry.load_ohm) else entry.load_ohm
            if manual:
                self._confirm_manual(dev, ident)
        return self.problems

    def _confirm_manual(self, amp, ident: dict) -> None:
        try:
            ok = amp.confirm(self.ask, assume_yes=self.assume_yes)
        except (EOFError, OSError):
            ok = False
        ident.update(amp.describe())
        ident["resource"] = (f"manual: gain {amp.gain:g} V/V set by the operator "
                             f"({amp.confirmed}); every shutdown is the generator's output off")
        if not ok:
            self.problems.append("amplifier: the operator did not confirm the manual "
                                 "amplifier's gain (answer yes, or give --yes)")

    def error_queues(self) -> dict[str, list]:
        """Pending errors of the SCPI instruments (read, so the queues are empty after)."""
        out = {}
        for name in ("generator", "digitizer"):
            dev = getattr(self, name)
            if dev is not None:
                out[name] = [(int(c), str(m)) for c, m in dev.errors()]
        return out

    def configure(self, sample_rate_hz: float, block: int) -> dict:
        """Known state: generator reset with output off; amplifier disabled;
        digitizer reset, every sensor's input configured from the sensor
        table (on the rig file's input, or the input of that label),
        continuous acquisition at ``sample_rate_hz``."""
        gen, dig, amp = self.generator, self.digitizer, self.amplifier
        gen.output_off()
        gen.reset()
        gen.output_off()
        gen.configure_sine(10.0, 0.01)
        if amp is not None:
            amp.disable()
            self.amplifier_gain = float(amp.gain)
        dig.reset()
        dig.sample_rate = float(sample_rate_hz)
        actual = float(dig.sample_rate)
        if abs(actual - sample_rate_hz) > 1e-6 * sample_rate_hz:
            raise RigError(f"digitizer: sample rate {sample_rate_hz:g} Hz was coerced to "
                           f"{actual:g} Hz; choose a rate the digitizer supports")
        dig.points = 0
        dig.trigger_source = "IMM"
        dig.block_size = int(block)
        labels = dig.labels()
        wanted = {}
        for label, cal in self.sensors.items():
            number = int(cal.channel) or next((n for n, l in labels.items() if l == label), 0)
            if number:
                wanted[number] = cal
        for number, cal in wanted.items():
            seen = labels.get(number)
            if number not in labels:
                raise RigError(f"digitizer: the {cal.label} sensor is on input {number}, "
                               f"which the digitizer does not have (inputs "
                               f"{min(labels, default=0)}..{max(labels, default=0)})")
            if seen in self.sensors and seen != cal.label:
                raise RigError(f"digitizer: input {number} carries {seen!r}, but the rig "
                               f"file puts the {cal.label} sensor there")
        self.channel_map = {}
        for number in labels:
            cal = wanted.get(number)
            ch = dig.channel(number)
            if cal is None:
                ch.enabled = False
                continue
            # The range is only sent when it differs: the simulated digitizer can
            # deadlock on CHAN:RANG while its real-time clock runs (lock order in
            # rigctl.sim.rig.SimDigitizer), and a real one re-settles its input.
            rng = None if abs(float(ch.range) - cal.range_v) <= 1e-9 * cal.range_v else cal.range_v
            ch.configure(enabled=True, coupling=cal.coupling, iepe=cal.iepe, range=rng,
                         sensitivity=cal.sensitivity, unit=cal.units)
            self.channel_map[cal.label] = number
        dig.labels()
        return dict(sample_rate_hz=actual, block=int(block), channels=dict(self.channel_map))

    def close(self) -> None:
        for name in ("generator", "amplifier", "laser", "digitizer"):
            dev = getattr(self, name)
            if dev is not None:
                try:
                    dev.close()
                except Exception:
                    pass
        for rec in self.recorders:
            rec.finish()
        if self.sim is not None:
            try:
                self.sim.stop()
            except Exception:
                pass
            self.sim = None


def rig_from_args(args, plan) -> Rig:
    """The (not yet connected) :class:`Rig` for ``rigctl run|check`` arguments:
    ``--rig`` applied to ``plan`` (arm length, limits), ``--sim`` started,
    addresses resolved (``--instrument`` > rig file > plan)."""
    import dataclasses

    from .errors import UsageError
    from .plans import PlanError
    from .rigfile import load_rig_arg

    rig = load_rig_arg(args)
    if rig is not None:
        plan.arm_length_m = rig.arm_length_m
        plan.limits = dataclasses.replace(plan.limits, **{
            k: min(v, getattr(plan.limits, k)) for k, v in rig.limits.items()})
        try:
            plan.validate(simulated=True, source=f"{args.plan if hasattr(args, 'plan') else 'plan'}"
                          f" with {rig.path}")
        except PlanError as exc:
            raise UsageError(str(exc)) from None
    explicit = {}
    for item in getattr(args, "instrument", None) or []:
        name, _, address = str(item).partition("=")
        explicit[name.strip()] = address.strip()
    sim = None
    if getattr(args, "sim", False):
        from .sim.faults import FaultConfigError
        from .sim.rig import SimConfigError
        own = getattr(plan, "start_sim", None)     # a kind with its own set-up (impact)
        own_sensors = None
        try:
            if own is not None:
                try:
                    sim, own_sensors = own(fast=bool(args.fast),
                                           config_path=getattr(args, "sim_config", None))
                except ValueError as exc:
                    raise UsageError(str(exc)) from None
            else:
                sim = start_sim(fast=bool(args.fast),
                                config_path=getattr(args, "sim_config", None), rig=rig)
        except (SimConfigError, FaultConfigError) as exc:
            raise UsageError(str(exc)) from None
        except OSError as exc:
            raise UsageError(f"cannot start the simulated instruments: {exc}") from None
        resources = sim.resources()
        if own_sensors is not None:
            sensors = own_sensors
        else:
            sensors = None if rig is not None else sensors_from_sim_config(sim.config)
    else:
        if getattr(args, "fast", False) or getattr(args, "sim_config", None):
            raise UsageError("--fast and --sim-config need --sim")
        if rig is not None:
            resources = {role: e.address for role, e in rig.instruments.items()}
        else:
            ins = plan.instruments
            resources = {"generator": ins.generator, "digitizer": ins.digitizer,
                         "amplifier": ins.amplifier, "laser": ins.laser}
        resources.update(explicit)
        if rig is not None:
            for role in ("generator", "digitizer", "amplifier"):
                manual = role == "amplifier" and rig.manual_amplifier
                if not resources.get(role) and not manual:
                    raise UsageError(f"{rig.path}: {role}.address is not set: expected the "
                                     f"instrument's address (or --instrument {role}=ADDRESS)")
        sensors = None
    return Rig(resources, sensors=sensors, sim=sim, rig=rig,
               transcripts_dir=getattr(args, "record_transcripts", None),
               assume_yes=bool(getattr(args, "yes", False)))
