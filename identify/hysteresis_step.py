"""The richer hysteresis forms of ``identify explain`` (Bouc-Wen, Iwan)
stepped along a simulated path, one position at a time, for
``identify.simulate``. The laws are those of :mod:`identify.hysteresis`,
which runs them along a measured path: a model found by explain simulates
with the element it was fitted with.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from . import hysteresis as hy


def stepper(nl: dict, q0: float) -> Callable[[float], float]:
    """A function of the next position that returns the element's state
    there (Bouc-Wen: w, in units of q; Iwan: the weighted stretch of its
    Jenkins elements), starting unloaded at ``q0``. ``nl`` is the parameter
    set of the form, as explain stores it."""
    if nl["form"] == "bouc_wen":
        return _bouc_wen(float(nl["a"]), float(nl["d"]), float(nl["n"]), q0)
    if nl["form"] == "iwan":
        return _iwan(np.asarray(nl["radii"], float), float(nl["r_max"]), float(nl["chi"]), q0)
    raise KeyError(nl["form"])


def _bouc_wen(a: float, d: float, n: float, q0: float) -> Callable[[float], float]:
    """dw/dq = 1 - |w|^n*(a*sign(dq*w) + d). For n = 1 the law is linear in
    w while the signs hold (w' = 1 - c*w), so each step is exact; otherwise
    a midpoint step in q, as identify.hysteresis.bouc_wen takes."""
    st = [0.0, float(q0)]

    def step(q: float) -> float:
        w, qp = st
        s = q - qp
        st[1] = q
        if s == 0.0:
            return w
        sg = 1.0 if s > 0 else -1.0
        if n == 1.0:
            cc = a * sg + d if w >= 0 else -(a * -sg + d)
            x = cc * s
            w = w + s if abs(x) < 1e-9 else 1.0 / cc + (w - 1.0 / cc) * math.exp(min(max(-x, -50.0), 50.0))
        else:
            def f(v: float) -> float:
                return 1.0 - abs(v) ** n * (a * (1.0 if s * v > 0 else -1.0 if s * v < 0 else 0.0) + d)
            w = w + s * f(w + 0.5 * s * f(w))
        w = min(max(w, -1e6), 1e6)
        st[0] = w
        return w
    return step


def _iwan(radii: np.ndarray, r_max: float, chi: float, q0: float) -> Callable[[float], float]:
    """Jenkins elements (play operators) of the radii with their weights;
    elements of zero weight (slip beyond r_max) are left out."""
    w = hy.iwan_weights(radii, r_max, chi)[:, 0]
    on = w > 0
    R, w = radii[on], w[on]
    x = np.full(len(R), float(q0))

    def step(q: float) -> float:
        nonlocal x
        x = np.minimum(np.maximum(x, q - R), q + R)
        return float(w @ (q - x))
    return step
