"""The power amplifier's protection logic: enable, gain, latched faults.

The electrical dynamics (coil, back-EMF, the current limit as a regime) live
in ``physics_linear``; this module only decides whether the output is live,
what voltage it commands and when a fault latches.
"""

from __future__ import annotations

import numpy as np

from .config import AmplifierConfig

FAULTS = (None, "over_current", "over_temperature", "interlock_open")


class Amplifier:
    """Voltage amplifier state. A latched fault keeps the output off until
    ``reset()``; a reset never re-enables the output by itself (a real
    amplifier needs a deliberate enable after a trip)."""

    def __init__(self, cfg: AmplifierConfig):
        self.cfg = cfg
        self.enabled = bool(cfg.start_enabled)
        self.gain = float(cfg.gain_v_per_v)
        self.fault: str | None = None
        self.interlock_closed = True
        #: First-order filtered (i / I_continuous)^2; the fault latches above 1.
        self.thermal_load = 0.0
        self.current_a = 0.0
        self.voltage_v = 0.0

    @property
    def active(self) -> bool:
        return self.enabled and self.fault is None

    def set(self, enabled: bool, gain: float | None = None):
        if gain is not None:
            if not np.isfinite(gain) or gain < 0:
                raise ValueError(f"amplifier gain must be >= 0, got {gain}")
            self.gain = float(gain)
        if enabled and not self.interlock_closed:
            self.trip("interlock_open")
            return
        self.enabled = bool(enabled) and self.fault is None

    def trip(self, fault: str):
        if fault not in FAULTS[1:]:
            raise ValueError(f"unknown amplifier fault {fault!r}")
        if self.fault is None:
            self.fault = fault
        self.enabled = False

    def reset(self):
        """Clear the latched fault unless its cause persists."""
        if not self.interlock_closed:
            self.fault = "interlock_open"
        elif self.thermal_load > 1.0:
            self.fault = "over_temperature"
        else:
            self.fault = None
        self.enabled = False

    def set_interlock(self, closed: bool):
        self.interlock_closed = bool(closed)
        if not closed and self.enabled:
            self.trip("interlock_open")

    def command(self, generator_v: np.ndarray) -> np.ndarray:
        """Commanded output voltage: gain times input, clipped at the rails."""
        if not self.active:
            return np.zeros_like(generator_v)
        lim = self.cfg.voltage_limit_v
        return np.clip(self.gain * generator_v, -lim, lim)

    def update_thermal(self, current_a: np.ndarray, dt_s: float):
        """Advance the I^2 thermal model over a block; latch over-temperature."""
        if current_a.size == 0:
            return
        tau = self.cfg.thermal_time_constant_s
        a = np.exp(-dt_s * current_a.size / tau)
        load = float(np.mean(current_a ** 2)) / self.cfg.continuous_current_a_rms ** 2
        self.thermal_load = float(a * self.thermal_load + (1 - a) * load)
        if self.thermal_load > 1.0 and self.enabled:
            self.trip("over_temperature")

    def state(self) -> dict:
        return dict(current_a=self.current_a, voltage_v=self.voltage_v, enabled=self.enabled,
                    fault=self.fault, gain=self.gain, interlock_closed=self.interlock_closed,
                    thermal_load=self.thermal_load)
