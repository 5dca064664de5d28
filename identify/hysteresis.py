"""The hysteresis family of ``identify explain``: Dahl, Bouc-Wen and a
Masing/Iwan distributed-slip element, each a state z along the measured
path whose moment enters the regression linearly.

- Dahl: dz/dq = r*(1 - z*sign(q')), moment Fh*z (z in [-1, 1]).
- Bouc-Wen: dw/dq = 1 - |w|^n * (a*sign(q'*w) + d), moment alpha*w
  (w in units of q). With z = alpha*w this is the classical
  z' = alpha*q' - beta*(gamma*|q'|*|z|^(n-1)*z + delta*q'*|z|^n) with
  beta*gamma = a*alpha^(1-n) and beta*delta = d*alpha^(1-n): only those
  products are identifiable. Dahl is a = r, d = 0, n = 1.
- Iwan (Masing): parallel Jenkins elements (spring and slider) of equal
  stiffness whose slip displacements r are spread over (0, r_max] with a
  density proportional to r^chi; moment k_I * sum_j w_j*(q - play_{r_j}(q)).
  Its branches follow Masing's rule (the virgin curve scaled by two).

Every state is run along the recorded path sample by sample; for a periodic
piece twice, keeping the second pass (the steady loop). The grid searches
evaluate many parameter sets at once (vectorised across the set).
"""

from __future__ import annotations

import math

import numpy as np

#: Preference for the simplest form: a richer one must gain this much more
#: held-out error (absolute fraction) than Dahl to be chosen.
FORM_MARGIN = 0.01
#: Range of d/a searched for Bouc-Wen (the benchmark has -1.375).
RHO_MAX = 2.5


def dahl(q, qd, rate, *, periodic=False):
    """Dahl state z in [-1, 1] along the measured path,
    dz/dq = rate*(1 - z*sign(qd)).

    ``rate`` = pre-sliding stiffness over saturation moment [1/rad]: the
    joint is elastic for about 1/rate after each reversal, then slides.
    Between reversals the law has the closed form
    z = s - (s - z0)*exp(-rate*s*(q - q0)), so only reversals are stepped
    through one by one. A periodic piece is run twice and the second pass
    kept, so its start state is the steady one.
    """
    if periodic:
        return dahl(np.concatenate([q, q]), np.concatenate([qd, qd]), rate)[len(q):]
    s = np.where(qd >= 0, 1.0, -1.0)
    first = np.concatenate([[0], np.flatnonzero(s[1:] != s[:-1]) + 1])
    last = np.concatenate([first[1:], [len(q)]]) - 1
    # Each run between reversals starts from the state and position where
    # the previous one ended. Its decay factor at its own end depends on the
    # path only, so all of them come in one vector operation, and only the
    # start states are chained, in plain floats (a noisy rate reverses every
    # few samples: a numpy call per run cost seconds on long records). The
    # operations and their order are those of a per-run loop, so the result
    # is the same to the last bit.
    q0 = np.concatenate([[q[0]], q[last[:-1]]])
    sg = s[first]
    decay = np.exp(np.clip(-rate * sg * (q[last] - q0), -700, 700)).tolist()
    z0 = np.empty(len(first))
    z = 0.0
    for k, (g, e) in enumerate(zip(sg.tolist(), decay)):
        z0[k] = z
        z = min(max(g - (g - z) * e, -1.0), 1.0)
    run = np.repeat(np.arange(len(first)), last - first + 1)
    g = sg[run]
    return np.clip(g - (g - z0[run]) * np.exp(np.clip(-rate * g * (q - q0[run]), -700, 700)), -1.0, 1.0)


def bouc_wen(q, qd, a, d, n, *, periodic=False):
    """Bouc-Wen state w along the path for arrays of parameter sets (a, d, n
    broadcast to shape (G,)); returns (len(q), G)."""
    a = np.atleast_1d(np.asarray(a, float))
    d = np.broadcast_to(np.asarray(d, float), a.shape).copy()
    n = np.broadcast_to(np.asarray(n, float), a.shape).copy()
    if periodic:
        return bouc_wen(np.concatenate([q, q]), np.concatenate([qd, qd]), a, d, n)[len(q):]
    dq = np.diff(q, prepend=q[0])
    if len(a) == 1 and n[0] == 1.0:
        return _bouc_wen_one(dq.tolist(), float(a[0]), float(d[0]))[:, None]
    out = np.empty((len(q), len(a)))
    w = np.zeros(len(a))
    one = np.all(n == 1.0)
    for i, s in enumerate(dq.tolist()):
        if s != 0.0:
            sg = 1.0 if s > 0 else -1.0
            pos = w >= 0
            c = a * np.where(pos, sg, -sg) + d
            if one:
                # Exact for constant signs over the step: w' = 1 - c|w|.
                cc = np.where(pos, c, -c)
                small = np.abs(cc * s) < 1e-9
                e = np.exp(np.clip(-cc * s, -50.0, 50.0))
                w = np.where(small, w + s, 1.0 / np.where(small, 1.0, cc) + (w - 1.0 / np.where(small, 1.0, cc)) * e)
            else:
                def f(x):
                    return 1.0 - np.abs(x) ** n * (a * np.sign(s * x) + d)
                k1 = f(w)
                k2 = f(w + 0.5 * s * k1)
                w = w + s * k2
            w = np.clip(w, -1e6, 1e6)
        out[i] = w
    return out


def _bouc_wen_one(dq, a, d):
    """One parameter set with n = 1 in plain floats (numpy calls on single
    numbers cost ten times more); the same exact steps as the vector form."""
    out = np.empty(len(dq))
    w = 0.0
    exp = math.exp
    for i, s in enumerate(dq):
        if s != 0.0:
            if w >= 0:
                cc = a * (1.0 if s > 0 else -1.0) + d
            else:
                cc = -(a * (-1.0 if s > 0 else 1.0) + d)
            x = cc * s
            if abs(x) < 1e-9:
                w = w + s
            else:
                w = 1.0 / cc + (w - 1.0 / cc) * exp(min(max(-x, -50.0), 50.0))
            w = min(max(w, -1e6), 1e6)
        out[i] = w
    return out


def play(q, radii, *, periodic=False):
    """q minus the play (backlash) operator of each radius: the elastic
    stretch of a Jenkins element, bounded by +-r; returns (len(q), R)."""
    radii = np.asarray(radii, float)
    if periodic:
        return play(np.concatenate([q, q]), radii)[len(q):]
    x = np.full(len(radii), q[0])
    out = np.empty((len(q), len(radii)))
    for i, v in enumerate(q.tolist()):
        x = np.minimum(np.maximum(x, v - radii), v + radii)
        out[i] = v - x
    return out


def iwan_weights(radii, r_max, chi):
    """Weights of the Jenkins elements for slip displacements up to r_max
    with density ~ r^chi; (R, G) for arrays of r_max, chi."""
    radii = np.asarray(radii, float)[:, None]
    r_max = np.atleast_1d(np.asarray(r_max, float))[None, :]
    chi = np.broadcast_to(np.atleast_1d(np.asarray(chi, float)), r_max.shape[1:])[None, :]
    edges = np.sqrt(radii[1:] * radii[:-1])
    lo = np.concatenate([radii[:1] * 0.5, edges])
    hi = np.concatenate([edges, radii[-1:] * 1.5])
    hi = np.minimum(hi, r_max)
    lo = np.minimum(lo, r_max)
    w = (hi ** (chi + 1) - lo ** (chi + 1)) / (chi + 1)
    return w / np.maximum(w.sum(axis=0, keepdims=True), 1e-300)


def iwan_radii(q):
    """The slip displacements the elements are put at, from the record."""
    span = float(np.max(q) - np.min(q)) or 1.0
    return np.geomspace(1e-3 * span, span, 32)


def state(q, qd, nl, *, periodic=False):
    """The element's state along the path for one parameter set ``nl``: a
    float (Dahl rate) or a dict with "form"."""
    if not isinstance(nl, dict) or nl.get("form", "dahl") == "dahl":
        rate = nl if not isinstance(nl, dict) else nl["rate"]
        return dahl(q, qd, rate, periodic=periodic)
    if nl["form"] == "bouc_wen":
        return bouc_wen(q, qd, nl["a"], nl["d"], nl["n"], periodic=periodic)[:, 0]
    if nl["form"] == "iwan":
        R = np.asarray(nl["radii"], float)
        return play(q, R, periodic=periodic) @ iwan_weights(R, nl["r_max"], nl["chi"])[:, 0]
    raise KeyError(nl["form"])


def family_grid(form, q_scale, radii=None):
    """Parameter sets of the first-stage grid search of ``form``."""
    if form == "bouc_wen":
        out = []
        for n in (1.0, 2.0):
            for aq in np.geomspace(0.1, 30.0, 8):
                for rho in np.linspace(-RHO_MAX, RHO_MAX, 21):
                    a = aq / q_scale ** n
                    out.append({"form": "bouc_wen", "a": float(a), "d": float(rho * a), "n": n})
        return out
    if form == "iwan":
        return [{"form": "iwan", "r_max": float(r), "chi": chi, "radii": tuple(float(x) for x in radii)}
                for r in radii[4::2] for chi in (-0.5, 0.0, 1.0, 2.0)]
    raise KeyError(form)


def grid_states(q, qd, sets, *, periodic=False):
    """States of many parameter sets of one form at once: (len(q), G)."""
    form = sets[0]["form"]
    if form == "bouc_wen":
        return bouc_wen(q, qd, [s["a"] for s in sets], [s["d"] for s in sets], [s["n"] for s in sets],
                        periodic=periodic)
    R = np.asarray(sets[0]["radii"], float)
    return play(q, R, periodic=periodic) @ iwan_weights(R, [s["r_max"] for s in sets],
                                                          [s["chi"] for s in sets])
