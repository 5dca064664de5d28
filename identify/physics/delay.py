"""Sensor delay: one channel lagging the others (a laser's or a
digitizer's own filter, a cable), one term per channel."""

from __future__ import annotations

from typing import Any

import numpy as np

from .term import N_SE, StdErr, Term

#: Smallest delay that counts, in sample periods: anti-alias chains differ in
#: group delay by fractions of a sample (a sigma-delta filter against a
#: linear-phase FIR, a laser's own filter), which a delay term would take up.
MIN_DELAY_SAMPLES = 0.1


def delay_column(ctx, k, p, channel):
    """First-order effect of ``channel`` lagging the others by a small delay
    tau on the restoring-moment balance (coefficient = tau in seconds).

    A lagging position reads x(t - tau) ~ x - tau*x', so the true elastic
    moment is the modelled one plus tau*slope*x': the delay looks like a
    negative damping scaled by the local stiffness. A lagging acceleration
    adds tau*J*x''', a lagging force -tau*M'. (The search builds its delay
    columns through the whole pipeline instead: explain.search.delay_column.)
    """
    def d(x):
        return p.filt(x, lambda f: 2j * np.pi * f)
    if channel in ("displacement", "angle"):
        return ctx.slope[k] * p.qd
    if channel in ("acceleration", "angular_acceleration"):
        return ctx.inertia * d(p.qdd)
    if channel in ("force", "moment"):
        return -d(p.load)
    raise KeyError(channel)


def channel_of(name: str) -> str:
    return name.split(":", 1)[1]


class SensorDelay(Term):
    """``sensor_delay:<channel>``, one candidate per recorded channel."""
    name = "sensor_delay"
    formats = {"delay_s": lambda v: f"delay {1e3 * v:.3f} ms"}

    def columns(self, p, nl, ctx, k, name):
        return {"delay_s": delay_column(ctx, k, p, channel_of(name))}

    def candidates(self, have, channels):
        if any(t.startswith("sensor_delay:") for t in have):
            return []
        return [(f"sensor_delay:{chn}", None) for chn in channels]

    def validity(self, pr: Any, name: str, model: Any, se: StdErr) -> str | None:
        """A delay must exceed both its uncertainty and what the sample rate
        resolves."""
        tau = model.coef["delay_s"]
        fs = pr.rec.sample_rate_hz
        if abs(tau) < MIN_DELAY_SAMPLES / fs:
            return (f"its delay {1e3 * tau:.4f} ms is below {MIN_DELAY_SAMPLES:g} sample period "
                    f"({1e3 * MIN_DELAY_SAMPLES / fs:.4f} ms), which differences between anti-alias "
                    "chains can produce")
        e = se(lambda cc: cc["delay_s"])
        if abs(tau) < N_SE * e:
            return (f"its delay {1e3 * tau:.4f} ms is within {N_SE:g} standard errors "
                    f"({1e3 * e:.4f} ms) of zero")
        return None

    def parameters(self, name, model, rotational):
        return {"channel": channel_of(name), "delay_s": model.coef["delay_s"]}

    def simulate(self, name, model, sim):
        sim.delay = (channel_of(name), model.coef["delay_s"])
        return True


SENSOR_DELAY = SensorDelay()
