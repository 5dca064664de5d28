"""Transducers and digitizer: SI truth in, volts as the digitizer reports them out.

Per channel, in the order the hardware applies them:

1. transducer latency (pure delay; the laser's internal processing, or an
   extra ``ExtraPhysics.sensor_delay``) by linear interpolation between
   samples (amplitude error < 0.2 % below 1 kHz at 51.2 kS/s);
2. the transducer's own measuring range (laser): out of range the alarm flag
   is set and the output holds the last valid value or is limited;
3. sensitivity [V/SI] and offset;
4. white noise (scaled so that ``noise_v_rms`` is what the digitized signal
   shows, i.e. after the anti-alias filter);
5. clipping at the input range +-range_v (sets the block's overload flag);
6. the digitizer's anti-alias filter, the same for every channel so it
   delays all of them alike;
7. quantisation to ``bits`` over +-range_v.

The filter runs at the output rate: it reproduces the digitizer's pass-band
response and delay (what identification sees), not the suppression of
aliases from a faster modulator.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from .config import CHANNELS, RigConfig, SensorConfig


class DelayLine:
    """Fractional-sample pure delay with state across blocks."""

    def __init__(self, delay_samples: float):
        if delay_samples < 0:
            raise ValueError(f"delay must be >= 0, got {delay_samples} samples")
        self.d = float(delay_samples)
        self.n_hist = int(np.ceil(self.d)) + 1
        self.hist: np.ndarray | None = None

    def process(self, y: np.ndarray) -> np.ndarray:
        if self.d == 0.0:
            return y
        if self.hist is None:
            self.hist = np.full(self.n_hist, y[0] if y.size else 0.0)
        buf = np.concatenate([self.hist, y])
        pos = self.n_hist + np.arange(y.size) - self.d
        i0 = np.floor(pos).astype(int)
        fr = pos - i0
        i1 = np.minimum(i0 + 1, buf.size - 1)
        out = buf[i0] * (1.0 - fr) + buf[i1] * fr
        self.hist = buf[-self.n_hist:]
        return out

    def latest(self) -> float | None:
        """The delayed value at the last processed sample."""
        if self.hist is None:
            return None
        pos = self.n_hist - 1 - self.d
        i0 = int(np.floor(pos))
        fr = pos - i0
        return float(self.hist[i0] * (1 - fr) + self.hist[min(i0 + 1, self.n_hist - 1)] * fr)


def anti_alias_filter(cfg: RigConfig):
    """(b, a) of the digitizer's filter, shared by all channels."""
    d = cfg.digitizer
    if d.filter == "none":
        return np.array([1.0]), np.array([1.0])
    if not 0 < d.cutoff_fraction < 0.5:
        raise ValueError(f"digitizer cutoff_fraction must be in (0, 0.5), got {d.cutoff_fraction}")
    wn = 2.0 * d.cutoff_fraction            # scipy normalises to Nyquist
    if d.filter == "fir":
        if d.fir_taps < 3 or d.fir_taps % 2 == 0:
            raise ValueError(f"fir_taps must be odd and >= 3, got {d.fir_taps}")
        # Kaiser window, beta 8: < -80 dB stop band; flat to 0.01 dB below 0.3 fs.
        return signal.firwin(d.fir_taps, wn, window=("kaiser", 8.0)), np.array([1.0])
    if d.filter == "butterworth":
        b, a = signal.butter(d.butterworth_order, wn)
        return b, a
    raise ValueError(f"digitizer filter must be 'fir', 'butterworth' or 'none', got {d.filter!r}")


def filter_group_delay_s(cfg: RigConfig) -> float:
    """Low-frequency delay [s] of the anti-alias filter (the same on all channels)."""
    b, a = anti_alias_filter(cfg)
    _, gd = signal.group_delay((b, a), w=[1e-3])
    return float(gd[0]) / cfg.sample_rate_hz


class SensorChain:
    """All five channels: truth (SI) -> digitized volts, with state across blocks."""

    def __init__(self, cfg: RigConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.fs = cfg.sample_rate_hz
        self.rng = rng
        seed_seq = getattr(rng.bit_generator, "seed_seq", None)
        self.channel_rngs = ([np.random.default_rng(ss) for ss in seed_seq.spawn(len(CHANNELS))]
                             if isinstance(seed_seq, np.random.SeedSequence) else [rng] * len(CHANNELS))
        self.sensors: dict[str, SensorConfig] = {ch: cfg.sensors.get(ch) for ch in CHANNELS}
        for ch, s in self.sensors.items():
            if s.range_v <= 0:
                raise ValueError(f"sensors.{ch}.range_v must be > 0, got {s.range_v}")
            if s.sensitivity == 0:
                raise ValueError(f"sensors.{ch}.sensitivity must be non-zero")
            if s.out_of_range not in ("hold", "limit"):
                raise ValueError(f"sensors.{ch}.out_of_range must be 'hold' or 'limit', got {s.out_of_range!r}")
        extra = cfg.extra.sensor_delay
        if extra.enabled and extra.channel not in CHANNELS:
            raise ValueError(f"extra.sensor_delay.channel {extra.channel!r} is not one of {', '.join(CHANNELS)}")
        self.delays = {}
        for ch, s in self.sensors.items():
            d = s.latency_s + (extra.delay_s if extra.enabled and extra.channel == ch else 0.0)
            self.delays[ch] = DelayLine(d * self.fs)
        self.b, self.a = anti_alias_filter(cfg)
        imp = signal.lfilter(self.b, self.a, np.r_[1.0, np.zeros(4096)])
        self.noise_gain = float(np.sqrt(np.sum(imp ** 2)))
        self.zi: np.ndarray | None = None
        self.bits = cfg.digitizer.bits
        self.ranges = np.array([self.sensors[ch].range_v for ch in CHANNELS])
        self._held: dict[str, float | None] = {ch: None for ch in CHANNELS}
        self.last_overload = {ch: False for ch in CHANNELS}
        self.overload_latched = {ch: False for ch in CHANNELS}
        self.last_alarm = {ch: False for ch in CHANNELS}
        self._laser_last: tuple[float, bool] | None = None   # (value_m, in_range) after latency/range logic
        self._laser_noise_m = 0.0

    def set_range(self, channel: str, range_v: float):
        """Change one input range (+-V) at run time, as a digitizer command would."""
        if range_v <= 0:
            raise ValueError(f"range must be > 0 V, got {range_v}")
        self.ranges[CHANNELS.index(channel)] = float(range_v)

    def _measuring_range(self, ch: str, x: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """(output, any sample out of range, last sample in range)."""
        s = self.sensors[ch]
        if s.measuring_range is None or not x.size:
            return x, False, True
        lim = s.measuring_range
        valid = np.abs(x) <= lim
        if valid.all():
            self._held[ch] = float(x[-1])
            return x, False, True
        if s.out_of_range == "limit":
            out = np.clip(x, -lim, lim)
        else:
            idx = np.where(valid, np.arange(x.size), -1)
            idx = np.maximum.accumulate(idx)
            held = self._held[ch]
            prev = held if held is not None else float(np.clip(x[0], -lim, lim))
            out = np.where(idx >= 0, x[np.maximum(idx, 0)], prev)
            self._held[ch] = float(out[-1])
        return out, True, bool(valid[-1])

    def process(self, truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Digitize one block. ``truth`` maps each channel to its SI samples."""
        n = truth[CHANNELS[0]].size
        if n == 0:
            for ch in CHANNELS:
                self.last_overload[ch] = False
                self.last_alarm[ch] = False
            return {ch: np.zeros(0) for ch in CHANNELS}
        analog = np.empty((len(CHANNELS), n))
        sigma = np.empty(len(CHANNELS))
        for k, ch in enumerate(CHANNELS):
            s = self.sensors[ch]
            x = self.delays[ch].process(np.asarray(truth[ch], dtype=float))
            x, alarm, last_ok = self._measuring_range(ch, x)
            self.last_alarm[ch] = alarm
            if ch == "displacement" and n:
                self._laser_last = (float(x[-1]), last_ok)
                self._laser_noise_m = s.noise_v_rms / abs(s.sensitivity)
            analog[k] = s.sensitivity * x + s.offset_v
            sigma[k] = s.noise_v_rms / self.noise_gain
        if n:
            # One stream per channel, so the noise does not depend on how the
            # run is cut into blocks; float32 draws cost half and 1e-7
            # relative is far below any noise floor.
            for k, rng in enumerate(self.channel_rngs):
                if sigma[k] > 0:
                    analog[k] += sigma[k] * rng.standard_normal(n, dtype=np.float32)
        rng_v = self.ranges[:, None]
        over = np.asarray((np.abs(analog) > rng_v).any(axis=1))
        np.clip(analog, -rng_v, rng_v, out=analog)
        if self.zi is None:
            # Start the filter in steady state on the first sample (no start-up step).
            zi1 = signal.lfilter_zi(self.b, self.a) if self.b.size > 1 or self.a.size > 1 else np.zeros(0)
            first = analog[:, :1] if n else np.zeros((len(CHANNELS), 1))
            self.zi = zi1[None, :] * first
        assert self.zi is not None
        if self.zi.shape[1]:
            analog, self.zi = signal.lfilter(self.b, self.a, analog, axis=1, zi=self.zi)
        q = 2.0 * rng_v / 2.0 ** self.bits
        half = 2.0 ** (self.bits - 1)
        codes = np.clip(np.round(analog / q), -half, half - 1)
        digital = codes * q
        out = {}
        for k, ch in enumerate(CHANNELS):
            out[ch] = digital[k]
            self.last_overload[ch] = bool(over[k])
            self.overload_latched[ch] |= bool(over[k])
        return out

    def clear_overload(self):
        for ch in CHANNELS:
            self.overload_latched[ch] = False

    def laser_reading(self) -> dict:
        """The laser head's own (serial) reading of the latest sample:
        displacement [m] with the head's noise and resolution, and status."""
        s = self.sensors["displacement"]
        if self._laser_last is None:
            value, ok = 0.0, True
        else:
            value, ok = self._laser_last
        value += self._laser_noise_m * self.rng.standard_normal()
        if s.readout_resolution > 0:
            value = round(value / s.readout_resolution) * s.readout_resolution
        return dict(displacement_m=float(value), in_range=bool(ok),
                    status="OK" if ok else "OUT_OF_RANGE", alarm=not ok)

    def to_si(self, channel: str, volts: np.ndarray) -> np.ndarray:
        """Volts back to SI through the nominal sensitivity and offset."""
        s = self.sensors[channel]
        return (np.asarray(volts) - s.offset_v) / s.sensitivity
