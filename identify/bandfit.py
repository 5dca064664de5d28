"""Second stage of the Eq. 3 fit: the model compared with the recording in
the band the recording resolves.

The states are band-limited (the recording's anti-alias filter, and the
analysis band that keeps differentiation noise down), so the measured moment
is the band-limited restoring force, LP(f(q, qd)), not f(LP q, LP qd): near
each stiffness kink and friction jump the two differ, and fitting the second
to the first biases K1, K3 and the break points. Here every nonlinear model
column is passed through the same band filter as the data before the linear
solve, so model and recording are compared alike. The break points are
refined from the first stage's global solution; this needs an FFT per
column and segment, so it is a local search, not a grid.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from .breakpoints import LINEAR_NAMES, Solution
from .hinge import stiffness_basis
from .spectral import band_gain


class BandProblem:
    def __init__(self, states, masks, *, fixed_J=None, offsets=None, noise=None):
        self.segs = []
        for k, (cs, m) in enumerate(zip(states, masks)):
            P = len(cs.q)
            f = np.fft.rfftfreq(P, 1.0 / cs.rate_hz)
            B = band_gain(f, cs.edge_hz)
            q = cs.q + (0.0 if offsets is None else offsets[k])
            sgn = np.fft.irfft(np.fft.rfft(np.sign(cs.qd)) * B, P)
            self.segs.append(dict(q=q, B=B, P=P, m=m, qdd=cs.qdd[m], qd=cs.qd[m],
                                  sgn=sgn[m], load=cs.load[m]))
        self.fixed_J = fixed_J
        self.noise = noise

    def design(self, s1, s2):
        cols, ys = [], []
        for s in self.segs:
            abc = np.stack(stiffness_basis(s["q"], s1, s2))
            abc = np.fft.irfft(np.fft.rfft(abc, axis=1) * s["B"], s["P"], axis=1)[:, s["m"]]
            X = np.column_stack([s["qdd"], np.ones(len(s["qd"])), s["qd"], s["sgn"], abc.T])
            cols.append(X)
            ys.append(s["load"])
        X = np.vstack(cols)
        y = np.concatenate(ys)
        if self.fixed_J is not None:
            y = y - self.fixed_J * X[:, 0]
            X = X[:, 1:]
        return X, y

    def solve(self, s1, s2):
        X, y = self.design(s1, s2)
        A = X.T @ X
        if self.noise is not None:
            # Bias compensation as in the first stage (see BreakpointProblem).
            j = 0 if self.fixed_J is None else None
            c1 = 2 if self.fixed_J is None else 1
            if j is not None:
                A[j, j] -= self.noise["qdd"].sum()
            A[c1, c1] -= self.noise["qd"].sum()
        scale = np.sqrt(np.abs(np.diag(A))) + 1e-300
        theta = np.linalg.solve(A / scale[:, None] / scale[None, :] + 1e-12 * np.eye(len(A)),
                                (X.T @ y) / scale) / scale
        r = y - X @ theta
        if self.fixed_J is not None:
            theta = np.concatenate([[self.fixed_J], theta])
        return theta, float(r @ r)

    def refine(self, sol0: Solution) -> Solution:
        gap = sol0.s2 - sol0.s1

        def cost(z):
            s1, s2 = z
            if s2 <= s1:
                return np.inf
            return self.solve(s1, s2)[1]

        res = optimize.minimize(cost, [sol0.s1, sol0.s2], method="Nelder-Mead",
                                options=dict(xatol=1e-5 * gap, fatol=1e-12, maxiter=200,
                                             initial_simplex=[[sol0.s1, sol0.s2],
                                                              [sol0.s1 + 0.02 * gap, sol0.s2],
                                                              [sol0.s1, sol0.s2 + 0.02 * gap]]))
        s1, s2 = res.x
        theta, c = self.solve(s1, s2)
        return Solution(float(s1), float(s2), theta, c)


def shift(sol: Solution, base: Solution, target: Solution) -> Solution:
    """``sol`` moved by the difference between two solutions of the same data
    (the band correction found for the point estimate, applied to a
    bootstrap replicate: the correction is deterministic, not noise)."""
    return Solution(sol.s1 + target.s1 - base.s1, sol.s2 + target.s2 - base.s2,
                    sol.theta + target.theta - base.theta, sol.cost)


__all__ = ["BandProblem", "shift", "LINEAR_NAMES"]
