"""Configuration of the simulated rig: what the hardware is, in SI units.

Every number has a unit in its name (or in the docstring where the unit is
the obvious SI one) and a reason for its default. The defaults describe one
plausible bench: the paper's fin (Table 1 averages, J from Table 4) on a
small electrodynamic modal shaker driven by a voltage amplifier, with the
three tip sensors of Fig. 3 on a 24-bit sigma-delta digitizer.

``RigConfig.from_toml(path)`` / ``RigConfig.from_dict(d)`` build a config
from nested tables whose names are the field names below; an unknown key is
a ValueError that names it (a typo must never silently fall back to a
default).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import tomllib

from identify.hinge import HingeParams, paper_hinge

from .fin_config import FinConfig

#: The channels the digitizer records, in the order the engine stacks them.
CHANNELS = ("force", "displacement", "acceleration", "drive", "current")


@dataclass
class ShakerConfig:
    """Electrodynamic shaker, its stinger and the mounting.

    The stinger and the suspension are relaxed with the armature at 0 m and
    the fin at 0 rad (the mounting position), so the shaker adds stiffness
    but no static preload there.
    """

    #: Coil resistance [ohm]. Small modal shakers have 1-4 ohm; with 2 ohm the
    #: paper's top level (~4 A) needs ~10 V, far inside the 40 V swing.
    coil_resistance_ohm: float = 2.0
    #: Coil inductance [H]. 0.3 mH puts the electrical corner R/(2*pi*L) at
    #: about 1.1 kHz, above the 5-50 Hz test band but not negligible.
    coil_inductance_h: float = 0.3e-3
    #: Force factor Bl [N/A]. 15 N/A: the paper's top level (6 N*m = 60 N at
    #: the tip, plus armature inertia and suspension) takes <= 4 A, leaving the
    #: 10 A limit for abuse tests. Back-EMF damping Bl^2/R = 112 N*s/m makes
    #: the voltage-driven shaker a well damped force source (outside the force
    #: sensor, so it does not bias the hinge identification).
    force_factor_n_per_a: float = 15.0
    #: Moving mass of armature, table and stinger root [kg]; 50 g is typical
    #: of 50-100 N modal shakers.
    armature_mass_kg: float = 0.05
    #: Flexure (suspension) stiffness [N/m]. Modal shakers are soft (1-5 N/mm)
    #: so the shaker adds little to the hinge (2000 N/m * L^2 = 20 N*m/rad at the
    #: fin, outside the force sensor, so it does not bias identification).
    suspension_stiffness_n_per_m: float = 2000.0
    #: Flexure damping [N*s/m] (~5 % of critical on the armature mass alone).
    suspension_damping_n_s_per_m: float = 1.0
    #: Stinger axial stiffness [N/m]. A steel rod of 1.5 mm diameter and
    #: ~0.15 m length; 2e6 N/m is 50x the fin's stiffest tip stiffness
    #: (K3/L^2 = 4.2e4 N/m), so the stinger mode (~1.5 kHz) sits far above the
    #: fin's (61-162 Hz) and the drive is effectively a force.
    stinger_stiffness_n_per_m: float = 2.0e6
    #: Stinger damping [N*s/m]; a few percent of critical for the stinger mode.
    stinger_damping_n_s_per_m: float = 5.0


@dataclass
class AmplifierConfig:
    """Voltage-mode power amplifier with a current limit and latched trips."""

    #: Voltage gain [V/V] from generator output to amplifier output; 10 V/V
    #: lets 0.17-3 Vpp from the generator span the paper's whole test.
    gain_v_per_v: float = 10.0
    #: Output swing limit [V] (rails); the command is clipped there.
    voltage_limit_v: float = 40.0
    #: Current limit [A peak]: above it the amplifier becomes a current source
    #: at the limit (foldback), which is how real amplifiers protect a coil.
    current_limit_a: float = 10.0
    #: Time [s] the limiter may stay engaged continuously before the
    #: over-current fault latches and disables the output.
    overcurrent_trip_s: float = 0.02
    #: Continuous rating [A rms] of the thermal model (first-order I^2 model);
    #: the over-temperature fault latches when the filtered I^2 exceeds it.
    continuous_current_a_rms: float = 6.0
    #: Thermal time constant [s] of that model.
    thermal_time_constant_s: float = 30.0
    #: Input impedance [ohm] the function generator drives (a 50 ohm source):
    #: high impedance (inf), as shaker amplifiers' inputs are (10-100 kohm).
    #: A generator told OUTP:LOAD 50 then delivers twice its programmed Vpp
    #: (rigctl.sim.rig.SimGenerator); 50 makes a terminated input.
    input_impedance_ohm: float = math.inf
    #: Whether the output is enabled at power-up. False: a rig never starts
    #: driving by itself; ``RigPhysics.set_amplifier(True, gain)`` enables it.
    start_enabled: bool = False


@dataclass
class GeneratorConfig:
    """Function generator output stage."""

    #: Largest output amplitude [Vpp] into the amplifier's high-impedance input.
    max_amplitude_vpp: float = 20.0
    #: Noise amplitude convention: rms = Vpp / this. 6 makes +-3 sigma span
    #: the peak-to-peak setting (the noise is not clipped).
    noise_vpp_per_rms: float = 6.0
    #: Default noise bandwidth [Hz] when ``set_drive`` gives none; None means
    #: 0.45 * sample rate (white up to the digitizer's pass band).
    noise_bandwidth_hz: float | None = None


@dataclass
class SensorConfig:
    """One transducer plus its digitizer input.

    The digitized value in volts is ``sensitivity * SI + offset_v`` plus white
    noise, clipped at +-``range_v`` (overload), filtered and quantised.
    """

    #: Sensitivity [V per SI unit of ``unit``].
    sensitivity: float = 1.0
    #: SI unit of the measured quantity (documentation and calibration export).
    unit: str = "V"
    #: White noise floor [V rms] as it appears in the digitized signal (after
    #: the anti-alias filter), independent of the sensitivity.
    noise_v_rms: float = 0.0
    #: Input range [+-V]: the signal clips here and the block's overload flag
    #: is set; 24-bit quantisation spans +-range_v.
    range_v: float = 10.0
    #: Electrical offset [V] added to the signal.
    offset_v: float = 0.0
    #: Transducer latency [s]: a pure delay of the measured quantity.
    latency_s: float = 0.0
    #: Measuring range of the transducer itself [+-SI unit]; None = unlimited.
    #: Outside it the alarm flag is set and ``out_of_range`` applies.
    measuring_range: float | None = None
    #: What the output does out of range: "hold" the last valid value or
    #: "limit" it to the measuring range.
    out_of_range: str = "hold"
    #: Resolution [SI unit] of the transducer's own digital readout (serial
    #: laser head); 0 = not quantised.
    readout_resolution: float = 0.0

    def __post_init__(self):
        if self.out_of_range not in ("hold", "limit"):
            raise ValueError(f"out_of_range must be 'hold' or 'limit', got {self.out_of_range!r}")
        if self.range_v <= 0 or self.sensitivity == 0:
            raise ValueError("a sensor needs range_v > 0 and a non-zero sensitivity")


def _force_sensor() -> SensorConfig:
    # A 22.5 mV/N ICP force link (PCB 208C03 class): 60 N tip force (6 N*m)
    # is 1.35 V, well inside +-5 V; 16 uV = its 0.7 mN broadband resolution.
    return SensorConfig(sensitivity=0.0225, unit="N", noise_v_rms=1.6e-5, range_v=5.0)


def _laser_sensor() -> SensorConfig:
    # A triangulation laser with +-10 mm measuring range and a 1 V/mm analog
    # output (Keyence LK-G class). The tip moves -2..+3 mm at the top level,
    # so +-10 mm leaves margin; 0.2 um-equivalent noise; 0.2 ms latency is its
    # internal sampling plus averaging, typical of 20-50 kHz heads.
    return SensorConfig(sensitivity=1000.0, unit="m", noise_v_rms=2e-4, range_v=10.0,
                        latency_s=0.2e-3, measuring_range=0.010, out_of_range="hold",
                        readout_resolution=1e-8)


def _accelerometer() -> SensorConfig:
    # A light 10 mV/g IEPE accelerometer (1.02 mV per m/s^2, +-500 g): the
    # 50 Hz top level reaches ~30 g plus stick-slip spikes. 3 mg-equivalent
    # broadband noise.
    return SensorConfig(sensitivity=1.0197e-3, unit="m/s^2", noise_v_rms=3e-5, range_v=5.0)


def _drive_monitor() -> SensorConfig:
    # The generator output wired straight into a digitizer input; noise-free
    # so an output that is off reads exactly 0 V.
    return SensorConfig(sensitivity=1.0, unit="V", noise_v_rms=0.0, range_v=10.0)


def _current_monitor() -> SensorConfig:
    # The amplifier's current monitor output, 0.1 V/A (10 A -> 1 V).
    return SensorConfig(sensitivity=0.1, unit="A", noise_v_rms=1e-5, range_v=10.0)


@dataclass
class SensorSet:
    """The five digitizer channels (see ``CHANNELS``)."""

    force: SensorConfig = field(default_factory=_force_sensor)
    displacement: SensorConfig = field(default_factory=_laser_sensor)
    acceleration: SensorConfig = field(default_factory=_accelerometer)
    drive: SensorConfig = field(default_factory=_drive_monitor)
    current: SensorConfig = field(default_factory=_current_monitor)

    def get(self, name: str) -> SensorConfig:
        if name not in CHANNELS:
            raise ValueError(f"unknown channel {name!r}; expected one of {', '.join(CHANNELS)}")
        return getattr(self, name)


@dataclass
class DigitizerConfig:
    """The anti-alias filter and converter shared by every channel."""

    #: "fir" (linear phase, like a sigma-delta's decimation filter),
    #: "butterworth" or "none". Identical for all channels, so it delays them
    #: all alike and leaves their relations intact.
    filter: str = "fir"
    #: Filter corner as a fraction of the sample rate (0.45 fs is where
    #: sigma-delta converters put their pass-band edge).
    cutoff_fraction: float = 0.45
    #: FIR length (odd: the delay is an integer (taps-1)/2 samples = 0.625 ms).
    fir_taps: int = 65
    #: Butterworth order when ``filter == "butterworth"``.
    butterworth_order: int = 6
    #: Converter resolution [bits] over +-range_v.
    bits: int = 24

    def __post_init__(self):
        if self.filter not in ("fir", "butterworth", "none"):
            raise ValueError(f"digitizer filter must be 'fir', 'butterworth' or 'none', got {self.filter!r}")


@dataclass
class CubicStiffness:
    """Added hinge moment k3*theta^3 (a hardening spring outside Eq. 3)."""

    enabled: bool = False
    #: k3 [N*m/rad^3]; 2e5 adds 5.4 N*m at 0.03 rad, ~40 % of the K3 moment.
    k3: float = 2.0e5


@dataclass
class QuadraticDamping:
    """Added hinge moment c2*theta_dot*|theta_dot| (aerodynamic-like drag)."""

    enabled: bool = False
    #: c2 [N*m*s^2/rad^2]; 0.01 gives 0.09 N*m at 3 rad/s (50 Hz, 0.01 rad).
    c2: float = 0.01


@dataclass
class Hysteresis:
    """Bouc-Wen hysteretic hinge element, moment = stiffness * z, with
    dz/dtheta = 1 - (beta*sign(dtheta*z) + gamma) * |z/yield|^n."""

    enabled: bool = False
    #: Initial (elastic) stiffness [N*m/rad] of the element.
    stiffness_nm_per_rad: float = 20.0
    #: Yield rotation [rad]: the element saturates at stiffness*yield_rad.
    yield_rad: float = 0.004
    #: Sharpness exponent n of the Bouc-Wen law.
    n: float = 2.0
    #: beta, gamma with beta + gamma = 1 so |z| saturates at yield_rad.
    beta: float = 0.5
    gamma: float = 0.5


@dataclass
class SensorDelay:
    """An extra pure delay on one digitizer channel (a cable, filter or
    sensor lag the identification does not know about)."""

    enabled: bool = False
    #: Channel name, one of ``CHANNELS``.
    channel: str = "acceleration"
    #: Delay [s]; 0.25 ms is the lag the field notes say moves Fc by -32 %.
    delay_s: float = 0.25e-3


@dataclass
class StiffnessDrift:
    """Slow linear change of K1, K2, K3 (wear, warming)."""

    enabled: bool = False
    #: Relative change of K1, K2 and K3 reached at ``duration_s`` (held after).
    stiffness_change: float = -0.05
    #: Time [s] from t = 0 over which the change develops.
    duration_s: float = 600.0


@dataclass
class WingMode:
    """A flexible wing mode: a modal mass on a spring/damper at the fin tip,
    a second DOF the single-DOF hinge model does not have."""

    enabled: bool = False
    #: Fixed-base (tip held) natural frequency [Hz] of the wing mode.
    frequency_hz: float = 220.0
    #: Modal mass [kg] at the tip (the fin's tip-equivalent mass is J/L^2 = 41 g).
    modal_mass_kg: float = 0.008
    #: Damping ratio of the wing mode.
    damping_ratio: float = 0.02


@dataclass
class ExtraPhysics:
    """Physics outside Eq. 3, each OFF by default (for missing-physics work)."""

    cubic_stiffness: CubicStiffness = field(default_factory=CubicStiffness)
    quadratic_damping: QuadraticDamping = field(default_factory=QuadraticDamping)
    hysteresis: Hysteresis = field(default_factory=Hysteresis)
    sensor_delay: SensorDelay = field(default_factory=SensorDelay)
    stiffness_drift: StiffnessDrift = field(default_factory=StiffnessDrift)
    wing_mode: WingMode = field(default_factory=WingMode)

    def any_smooth_nonlinearity(self) -> bool:
        """Whether a state-dependent extra moment needs the iterated scheme."""
        return (self.cubic_stiffness.enabled or self.quadratic_damping.enabled
                or self.hysteresis.enabled)


@dataclass
class NumericsConfig:
    """Integration settings (not physics)."""

    #: Longest look-ahead window [samples] of the piecewise-linear propagator.
    max_window_samples: int = 4096
    #: Window [samples] when a smooth extra nonlinearity is solved per window.
    extras_window_samples: int = 96
    #: Chord-Newton iterations per window for the extra moment.
    extras_max_iterations: int = 12
    #: Regime changes allowed inside one sample interval before the engine
    #: stops refining (guards against chattering at exact force balance).
    max_events_per_sample: int = 16


def _default_hinge() -> HingeParams:
    return paper_hinge()


@dataclass
class RigConfig:
    """The whole simulated rig."""

    #: Digitizer sample rate [Hz] (the paper-era DAQ rate, 2^11 * 25).
    sample_rate_hz: float = 51200.0
    #: Seed of every random stream (sensor noise, generator noise).
    seed: int = 0
    #: Hinge law (Eq. 3) and inertia: Table 1 averages, J = PAPER_INERTIA so
    #: sqrt(K2/J) is the 61.4 Hz in-gap mode of Table 4.
    hinge: HingeParams = field(default_factory=_default_hinge)
    #: Hinge axis to the tip sensors / stinger [m]: M = F*L, x = L*theta.
    arm_length_m: float = 0.1
    #: Fin angle [rad] at power-up (at rest, stuck by friction there: at 0 rad
    #: the net elastic moment 0.186 N*m is below Fc = 0.200 N*m).
    initial_angle_rad: float = 0.0
    shaker: ShakerConfig = field(default_factory=ShakerConfig)
    amplifier: AmplifierConfig = field(default_factory=AmplifierConfig)
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)
    sensors: SensorSet = field(default_factory=SensorSet)
    digitizer: DigitizerConfig = field(default_factory=DigitizerConfig)
    extra: ExtraPhysics = field(default_factory=ExtraPhysics)
    numerics: NumericsConfig = field(default_factory=NumericsConfig)
    #: The coupled fin, the rig's structure when ``[sim] structure = "fin"``
    #: (``rigctl.sim.fin_config``); unused by the single-DOF hinge rig.
    fin: FinConfig = field(default_factory=FinConfig)

    def __post_init__(self):
        if self.sample_rate_hz <= 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz}")
        if self.arm_length_m <= 0:
            raise ValueError(f"arm_length_m must be > 0, got {self.arm_length_m}")
        if self.hinge.J <= 0:
            raise ValueError(f"hinge.J must be > 0 for the simulation, got {self.hinge.J}")

    # -- (de)serialisation ---------------------------------------------------

    @classmethod
    def from_dict(cls, d: dict) -> "RigConfig":
        """Build from nested dicts; unknown keys raise ValueError naming them."""
        return _build(cls(), d, "")

    @classmethod
    def from_toml(cls, path) -> "RigConfig":
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        try:
            return cls.from_dict(data)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    def to_dict(self) -> dict:
        """Plain nested dict (TOML/JSON-able except None values)."""
        return _to_dict(self)


def _to_dict(obj) -> Any:
    if isinstance(obj, HingeParams):
        return obj.as_dict()
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return obj


def _build(base, d: dict, where: str):
    """``base`` (a dataclass instance) with the keys of ``d`` replaced, recursively.

    Nested tables start from ``base``'s own nested defaults, so giving one
    field of ``[sensors.force]`` keeps the force sensor's other defaults.
    """
    section = where.rstrip(".") or "rig"
    if not isinstance(d, dict):
        raise ValueError(f"[{section}] must be a table, got {type(d).__name__}")
    if isinstance(base, HingeParams):
        names = [f.name for f in dataclasses.fields(HingeParams)]
        for key in d:
            if key not in names:
                raise ValueError(f"unknown key {where + key!r} in [{section}]; expected one of {', '.join(names)}")
        merged = base.as_dict()
        for key, value in d.items():
            merged[key] = _coerce(0.0, value, f"{where}{key}")
        return HingeParams(**merged)
    fields = [f.name for f in dataclasses.fields(base)]
    kwargs = {}
    for key, value in d.items():
        if key not in fields:
            raise ValueError(f"unknown key {where + key!r} in [{section}]; expected one of {', '.join(fields)}")
        current = getattr(base, key)
        if isinstance(current, HingeParams) or dataclasses.is_dataclass(current):
            kwargs[key] = _build(current, value, f"{where}{key}.")
        else:
            kwargs[key] = _coerce(current, value, f"{where}{key}")
    return dataclasses.replace(base, **kwargs)


def _coerce(default, value, where: str):
    if value is None and default is None:
        return None
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(default, float) or default is None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    return value
