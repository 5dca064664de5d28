"""Hinge states of one averaged excitation cycle per sine segment.

Whatever channels the recording has, each averaged cycle gets rotation q,
rate qd, acceleration qdd and moment, derived by periodic operations:
- position and acceleration both measured: the rate is the complementary
  fusion of the differentiated position (below the crossover) and the
  integrated acceleration (above it), crossed over where their noise floors
  are equal, which keeps noise off the rate near reversals;
- position only: differentiation within a band narrowed until the derived
  rate and acceleration carry at most a few percent noise;
- acceleration (or rate) only: periodic integration; the mean position of
  each segment is then unknown and is left at zero for the fit to align.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cycles import CycleStack
from .spectral import band_gain, lowpass_gain

#: Targets for derived channels: noise std over signal RMS for rate, acceleration.
DERIVED_NOISE = (0.015, 0.03)


@dataclass
class CycleStates:
    stack: CycleStack
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    load: np.ndarray
    edge_hz: float
    noise: dict          # std of the noise on q, qd, qdd, load after averaging
    derived: tuple
    cov: dict            # noise (co)variances: qdd, qd, q, q_qdd

    @property
    def rate_hz(self):
        return self.stack.rate_hz


def _cross_gain(G, H):
    """Covariance multiplier of white noise through two real periodic filters
    given on rfft bins (two-sided sum of Re(G conj H) over the sample count)."""
    n = 2 * (len(G) - 1)
    g = np.real(G * np.conj(H))
    return float((g[0] + 2 * g[1:-1].sum() + g[-1]) / n)


def _noise_gain(G):
    return float(np.sqrt(max(_cross_gain(G, G), 0.0)))


class Deriver:
    """The linear operations that turn one segment's averaged channels into
    states; fixed once per segment so bootstrap replicates reuse them."""

    def __init__(self, stack: CycleStack, floors: dict, edge_hz: float | None = None):
        self.stack = stack
        avg = stack.average()
        P = stack.samples_per_cycle
        rate = stack.rate_hz
        self.f = np.fft.rfftfreq(P, 1.0 / rate)
        self.w = 2j * np.pi * self.f
        with np.errstate(divide="ignore", invalid="ignore"):
            self.winv = np.where(self.f > 0, 1.0 / np.where(self.w == 0, 1, self.w), 0.0)
        have = set(avg)
        # Averaging n cycles divides white noise by sqrt(n).
        scale = 1.0 / np.sqrt(stack.n_cycles)
        sig = {k: floors.get(k, 0.0) * scale for k in have}
        self.sig = sig
        f0 = stack.frequency_hz
        edge = edge_hz or 0.4 * rate
        self.derived: tuple[str, ...] = ()
        w, winv = self.w, self.winv
        if "angle" in have and "angular_acceleration" in have:
            wc = np.sqrt(max(sig["angular_acceleration"], 1e-300) / max(sig["angle"], 1e-300))
            fc = float(np.clip(wc / (2 * np.pi), 0.5 * f0, 0.25 * rate))
            G = lowpass_gain(self.f, fc, order=2)
            self.ops = {"q": {"angle": G, "angular_acceleration": (1 - G) * winv ** 2},
                        "qd": {"angle": G * w, "angular_acceleration": (1 - G) * winv},
                        "qdd": {"angular_acceleration": np.ones_like(w)}}
            if "angular_velocity" in have:
                self.ops["qd"] = {"angular_velocity": np.ones_like(w)}
            else:
                self.derived = ("velocity",)
        elif "angle" in have:
            self.ops = {"q": {"angle": np.ones_like(w)},
                        "qd": ({"angular_velocity": np.ones_like(w)} if "angular_velocity" in have
                               else {"angle": w}),
                        "qdd": {"angle": w ** 2}}
            self.derived = (("velocity",) if "angular_velocity" not in have else ()) + ("acceleration",)
            edge = self._narrow(avg, edge, 6 * f0)
        elif "angular_velocity" in have:
            self.ops = {"q": {"angular_velocity": winv},
                        "qd": {"angular_velocity": np.ones_like(w)},
                        "qdd": ({"angular_acceleration": np.ones_like(w)} if "angular_acceleration" in have
                                else {"angular_velocity": w})}
            self.derived = ("displacement",) + (() if "angular_acceleration" in have else ("acceleration",))
        else:
            self.ops = {"q": {"angular_acceleration": winv ** 2},
                        "qd": {"angular_acceleration": winv},
                        "qdd": {"angular_acceleration": np.ones_like(w)}}
            self.derived = ("displacement", "velocity")
        self.ops["load"] = {"moment": np.ones_like(w)}
        self.edge = edge
        B = band_gain(self.f, edge)
        wide = band_gain(self.f, 0.4 * rate)
        # Position for the nonlinear model columns: barely filtered. The fit
        # filters those columns itself (bandfit), and a position smoothed by
        # the narrow band would shift the samples near the stiff extremes,
        # where the acceleration is largest.
        self.ops["q_wide"] = {c: g * wide for c, g in self.ops["q"].items()}
        self.ops = {k: ({c: g * B for c, g in v.items()} if k != "q_wide" else v)
                    for k, v in self.ops.items()}
        self.noise = {k: float(np.sqrt(sum((sig.get(c, 0.0) * _noise_gain(g)) ** 2 for c, g in v.items())))
                      for k, v in self.ops.items()}
        # Noise covariances the fit subtracts from its normal equations
        # (bias-compensated least squares): a noisy regressor would otherwise
        # pull its coefficient towards zero, J first of all.
        def cov(a, b):
            oa, ob = self.ops[a], self.ops[b]
            return sum(sig.get(c, 0.0) ** 2 * _cross_gain(oa[c], ob[c]) for c in oa if c in ob)
        self.cov = {"qdd": cov("qdd", "qdd"), "qd": cov("qd", "qd"), "q": cov("q_wide", "q_wide"),
                    "q_qdd": cov("q_wide", "qdd")}

    def _narrow(self, avg, edge, min_edge):
        """Narrow the band until differentiated position is quiet enough."""
        X = np.fft.rfft(avg["angle"])
        sx = self.sig["angle"]
        while edge > min_edge:
            B = band_gain(self.f, edge)
            ok = True
            for order, target in zip((1, 2), DERIVED_NOISE):
                G = B * self.w ** order
                d = np.fft.irfft(X * G, 2 * (len(G) - 1))
                ok &= sx * _noise_gain(G) <= target * np.sqrt(np.mean(d ** 2))
            if ok:
                break
            edge = max(0.85 * edge, min_edge)
        return edge

    def cycle_states(self) -> dict:
        """Every state of every single cycle, (n_cycles, samples_per_cycle)
        per state: the operations are linear, so the states of any weighted
        average of cycles are that average of these (a bootstrap replicate
        then costs one weighted sum instead of FFTs)."""
        if getattr(self, "_cyc", None) is None:
            P = self.stack.samples_per_cycle
            spec = {k: np.fft.rfft(v, axis=1) for k, v in self.stack.channels.items()}
            # Only the states a CycleStates carries (the narrow-band q is not).
            self._cyc = {k: np.fft.irfft(sum(spec[c] * g for c, g in self.ops[k].items()), P, axis=1)
                         for k in ("q_wide", "qd", "qdd", "load")}
        return self._cyc

    def states(self, weights=None) -> CycleStates:
        P = self.stack.samples_per_cycle
        out = {}
        if weights is not None:
            w = np.asarray(weights, float)
            w = w / w.sum()
            out = {k: w @ v for k, v in self.cycle_states().items()}
        else:
            avg = self.stack.average()
            spec = {k: np.fft.rfft(v) for k, v in avg.items()}
            for k, v in self.ops.items():
                Y = sum(spec[c] * g for c, g in v.items())
                out[k] = np.fft.irfft(Y, P)
        return CycleStates(stack=self.stack, q=out["q_wide"], qd=out["qd"], qdd=out["qdd"],
                           load=out["load"], edge_hz=self.edge, noise=self.noise,
                           derived=self.derived, cov=self.cov)


def keep_away_from_reversals(cs: CycleStates, *, rel_rate=0.02, n_sigma=4.0, guard_periods=0.3,
                  aa_samples=3) -> np.ndarray:
    """Samples of an averaged cycle that are fit for the Eq. 3 fit: the rate
    is clearly away from zero and no reversal (or stick) lies within the
    band filter's reach (``guard_periods`` periods of its edge) plus a few
    samples for the recording's own anti-alias filter."""
    qd = cs.qd
    thr = max(n_sigma * cs.noise["qd"], rel_rate * np.sqrt(np.mean(qd ** 2)))
    near = np.abs(qd) < thr
    sc = np.flatnonzero(np.signbit(qd) != np.signbit(np.roll(qd, -1)))
    near[sc] = True
    guard = int(np.ceil(guard_periods * cs.rate_hz / cs.edge_hz)) + aa_samples
    # Periodic dilation: the cycle wraps around.
    k = np.ones(2 * guard + 1)
    ext = np.concatenate([near[-guard:], near, near[:guard]]).astype(float)
    near = np.convolve(ext, k, mode="valid") > 0
    return ~near


