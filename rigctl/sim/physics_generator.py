"""The function generator's output voltage, sample by sample.

Like a real DDS generator the phase accumulator runs continuously: changing
frequency or amplitude never restarts the waveform (phase-continuous), and
switching the output off forces exactly 0 V while the accumulator keeps
running, so switching it on again resumes mid-cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .config import GeneratorConfig

WAVEFORMS = ("SIN", "NOIS", "DC", "SQU")
SPACINGS = ("LIN", "LOG")


@dataclass(frozen=True)
class Sweep:
    """A frequency sweep start_hz -> stop_hz over time_s, repeated (DDS
    generators repeat in continuous trigger mode) unless ``repeat`` is False,
    in which case the frequency holds at stop_hz afterwards."""

    start_hz: float
    stop_hz: float
    time_s: float
    spacing: str = "LIN"
    repeat: bool = True

    @classmethod
    def from_dict(cls, d: dict) -> "Sweep":
        allowed = {"start_hz", "stop_hz", "time_s", "spacing", "repeat"}
        for key in d:
            if key not in allowed:
                raise ValueError(f"unknown sweep key {key!r}; expected {', '.join(sorted(allowed))}")
        sw = cls(float(d["start_hz"]), float(d["stop_hz"]), float(d["time_s"]),
                 str(d.get("spacing", "LIN")).upper(), bool(d.get("repeat", True)))
        if sw.spacing not in SPACINGS:
            raise ValueError(f"sweep spacing must be LIN or LOG, got {sw.spacing!r}")
        if sw.time_s <= 0:
            raise ValueError(f"sweep time_s must be > 0, got {sw.time_s}")
        if sw.start_hz <= 0 or sw.stop_hz <= 0:
            raise ValueError("sweep frequencies must be > 0")
        return sw

    def cycles(self, t):
        """Phase [cycles] accumulated since the sweep start, at sweep time t."""
        f0, f1, T = self.start_hz, self.stop_hz, self.time_s
        if self.spacing == "LIN":
            return f0 * t + (f1 - f0) * t * t / (2.0 * T)
        if f1 == f0:
            return f0 * t
        k = np.log(f1 / f0) / T
        return f0 * np.expm1(k * t) / k

    def frequency(self, t):
        f0, f1, T = self.start_hz, self.stop_hz, self.time_s
        if self.spacing == "LIN":
            return f0 + (f1 - f0) * t / T
        return f0 * (f1 / f0) ** (t / T)


class FunctionGenerator:
    """Produces the output voltage at the sample instants.

    ``take(n)`` returns n+1 values: the value at the current sample and the n
    following ones, and advances by n. The extra end point lets the physics
    treat the voltage as piecewise linear between samples; it is recomputed
    at the start of the next call, so a setting changed in between takes
    effect exactly at that sample.
    """

    def __init__(self, sample_rate_hz: float, cfg: GeneratorConfig, rng: np.random.Generator):
        self.fs = float(sample_rate_hz)
        self.cfg = cfg
        self.rng = rng
        self.waveform = "SIN"
        self.frequency_hz = 10.0
        self.amplitude_vpp = 0.1
        self.offset_v = 0.0
        self.output_on = False
        self.sweep: Sweep | None = None
        self.noise_bandwidth_hz: float | None = None
        self._phase = 0.0            # cycles, kept in [0, 1) for precision
        self._sweep_t = 0.0          # seconds into the current sweep
        self._sweep_base = 0.0       # phase at the sweep start, cycles
        self._noise_sos = None
        self._noise_zi = None
        self._noise_gain = 1.0
        self._noise_pending = None   # noise value at the current sample

    # -- settings ----------------------------------------------------------

    def set(self, waveform="SIN", frequency_hz=10.0, amplitude_vpp=0.1, offset_v=0.0,
            output_on=True, sweep=None, noise_bandwidth_hz=None):
        waveform = str(waveform).upper()
        if waveform not in WAVEFORMS:
            raise ValueError(f"waveform must be one of {', '.join(WAVEFORMS)}, got {waveform!r}")
        if frequency_hz is None or not np.isfinite(frequency_hz) or frequency_hz < 0:
            raise ValueError(f"frequency_hz must be >= 0, got {frequency_hz}")
        if frequency_hz >= self.fs / 2:
            raise ValueError(f"frequency_hz {frequency_hz} must be below Nyquist {self.fs / 2}")
        if not 0 <= amplitude_vpp <= self.cfg.max_amplitude_vpp:
            raise ValueError(f"amplitude_vpp must be in [0, {self.cfg.max_amplitude_vpp}], got {amplitude_vpp}")
        if abs(offset_v) + amplitude_vpp / 2 > self.cfg.max_amplitude_vpp / 2 + 1e-12:
            raise ValueError(f"offset {offset_v} V plus amplitude {amplitude_vpp} Vpp exceed the output swing")
        sw = None
        if sweep is not None:
            sw = sweep if isinstance(sweep, Sweep) else Sweep.from_dict(sweep)
            if max(sw.start_hz, sw.stop_hz) >= self.fs / 2:
                raise ValueError("sweep frequencies must be below Nyquist")
        if sw != self.sweep and sw is not None:
            self._sweep_t = 0.0
            self._sweep_base = self._phase
        bw = noise_bandwidth_hz if noise_bandwidth_hz is not None else self.cfg.noise_bandwidth_hz
        if bw is None:
            bw = 0.45 * self.fs
        if not 0 < bw < self.fs / 2:
            raise ValueError(f"noise bandwidth must be in (0, {self.fs / 2}) Hz, got {bw}")
        if waveform == "NOIS" and (self._noise_sos is None or bw != self.noise_bandwidth_hz):
            self._design_noise(bw)
        self.waveform = waveform
        self.frequency_hz = float(frequency_hz)
        self.amplitude_vpp = float(amplitude_vpp)
        self.offset_v = float(offset_v)
        self.output_on = bool(output_on)
        self.sweep = sw
        self.noise_bandwidth_hz = float(bw)

    def _design_noise(self, bw):
        # 4th-order Butterworth band limit; the white input is rescaled by the
        # filter's noise gain so the output rms is what was asked for.
        self._noise_sos = signal.butter(4, bw / (self.fs / 2), output="sos")
        imp = signal.sosfilt(self._noise_sos, np.r_[1.0, np.zeros(int(20 * self.fs / bw) + 256)])
        self._noise_gain = 1.0 / np.sqrt(np.sum(imp ** 2))
        self._noise_zi = signal.sosfilt_zi(self._noise_sos) * 0.0
        self._noise_pending = None

    # -- output ------------------------------------------------------------

    def instantaneous_frequency_hz(self) -> float:
        if self.sweep is None:
            return self.frequency_hz
        return float(self.sweep.frequency(self._sweep_t))

    def take(self, n: int) -> np.ndarray:
        """Output voltage at samples 0..n (n+1 values); advance by n."""
        shape = self._shape(n)
        if not self.output_on or self.waveform == "DC":
            out = np.zeros(n + 1) if not self.output_on else np.full(n + 1, self.offset_v)
            return out
        return self.offset_v + 0.5 * self.amplitude_vpp * shape

    def _shape(self, n: int) -> np.ndarray:
        """Unit waveform at samples 0..n; advances the accumulators by n
        samples whatever the output state (the DDS keeps running)."""
        j = np.arange(n + 1)
        if self.sweep is None:
            cyc = self._phase + j * (self.frequency_hz / self.fs)
        else:
            cyc = self._sweep_cycles(j)
        if self.sweep is None:
            self._phase = float(cyc[n] % 1.0)
        if self.waveform == "SIN":
            return np.sin(2 * np.pi * cyc)
        if self.waveform == "SQU":
            return np.where(cyc % 1.0 < 0.5, 1.0, -1.0)
        if self.waveform == "NOIS":
            return self._noise(n)
        return np.zeros(n + 1)

    def _sweep_cycles(self, j: np.ndarray) -> np.ndarray:
        sw = self.sweep
        assert sw is not None          # only called while a sweep is set
        t = self._sweep_t + j / self.fs
        if sw.repeat:
            k = np.floor(t / sw.time_s)
            tt = t - k * sw.time_s
            cyc = self._sweep_base + k * sw.cycles(sw.time_s) + sw.cycles(tt)
        else:
            tt = np.minimum(t, sw.time_s)
            cyc = self._sweep_base + sw.cycles(tt) + np.maximum(t - sw.time_s, 0.0) * sw.stop_hz
        # Advance: keep the sweep time small and the phase base in [0, 1).
        t_end = t[-1]
        whole = sw.cycles(sw.time_s)
        if sw.repeat and t_end >= sw.time_s:
            k_end = np.floor(t_end / sw.time_s)
            self._sweep_base = float((self._sweep_base + k_end * whole) % 1.0)
            self._sweep_t = float(t_end - k_end * sw.time_s)
        else:
            self._sweep_t = float(t_end)
        self._phase = float(cyc[-1] % 1.0)
        return cyc

    def _noise(self, n: int) -> np.ndarray:
        rms = 1.0 / (0.5 * self.cfg.noise_vpp_per_rms)   # unit shape * Vpp/2 -> rms = Vpp/ratio
        if self._noise_pending is None:
            first, self._noise_zi = signal.sosfilt(self._noise_sos, self.rng.standard_normal(1), zi=self._noise_zi)
            self._noise_pending = first[0]
        white = self.rng.standard_normal(n)
        y, self._noise_zi = signal.sosfilt(self._noise_sos, white, zi=self._noise_zi)
        out = np.empty(n + 1)
        out[0] = self._noise_pending
        out[1:] = y
        self._noise_pending = y[-1] if n else self._noise_pending
        return out * (self._noise_gain * rms)
