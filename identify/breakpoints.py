"""The Eq. 3 least-squares problem with its break points profiled out.

For fixed (s1, s2) every other parameter (J, P, C1, Fc, K1, K2, K3) enters
linearly, so the cost of a break-point pair is that of an exact linear
solve. Sorting the samples by position once lets prefix sums give the normal
equations of any pair in O(1), so the whole (s1, s2) plane can be searched on
a grid and refined without a starting guess: the result never depends on a
hand-picked start, which is where a joint nonlinear fit of all nine
parameters goes wrong (its cost has kinks at s1 and s2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Order of the linear parameters in every solution vector.
LINEAR_NAMES = ("J", "P", "C1", "Fc", "K1", "K2", "K3")


@dataclass
class Solution:
    s1: float
    s2: float
    theta: np.ndarray  # LINEAR_NAMES order
    cost: float        # weighted residual sum of squares

    def as_dict(self) -> dict:
        d = dict(zip(LINEAR_NAMES, map(float, self.theta)))
        d.update(s1=float(self.s1), s2=float(self.s2))
        return d


class BreakpointProblem:
    """Weighted least squares for  load = J*qdd + P + C1*qd + Fc*sign(qd) + F_nl(q; s1, s2).

    ``fixed_J``: subtract a known inertia instead of fitting it (its entry in
    the solution is then that value).
    """

    #: Above this many samples the problem is built on fine position bins
    #: (BINS of them) instead of single samples: break points then fall on
    #: bin edges, 1/BINS of the position range apart, and building the sums
    #: needs no sort and no N-row table.
    BIN_ABOVE = 200_000
    BINS = 1 << 16

    def __init__(self, q, qd, qdd, load, weights=None, *, fixed_J=None, min_count=None,
                 noise=None):
        q = np.asarray(q, float)
        n = len(q)
        self.fixed_J = fixed_J
        y = np.asarray(load, float)
        if fixed_J is not None:
            y = y - fixed_J * np.asarray(qdd, float)
        self.q = q
        self.G = np.column_stack([np.asarray(qdd, float), np.ones_like(q), np.asarray(qd, float),
                                  np.sign(qd)])
        self.y = y
        self.min_count = min_count if min_count is not None else max(20, int(0.003 * n))
        # Per-sample noise (co)variances of the regressors, for bias
        # compensation: keys qdd, qd, q, q_qdd.
        nz = noise or {}
        self.noise = [None if k not in nz else np.broadcast_to(np.asarray(nz[k], float), (n,))
                      for k in ("qdd", "qd", "q", "q_qdd")]
        if n > self.BIN_ABOVE:
            lo, hi = float(q.min()), float(q.max())
            width = (hi - lo) / self.BINS or 1.0
            self.unit = np.minimum(((q - lo) / width).astype(np.int64), self.BINS - 1)
            self.x = lo + width * np.arange(self.BINS)   # left edge of each bin
        else:
            order = np.argsort(q, kind="stable")
            self.unit = np.empty(n, np.int64)
            self.unit[order] = np.arange(n)
            self.x = q[order]
        self.set_weights(weights)

    def set_weights(self, weights):
        """(Re)build the prefix sums for per-sample weights (original order)."""
        n = len(self.q)
        unweighted = weights is None
        w = np.ones(n) if unweighted else np.asarray(weights, float)
        self.w = w
        q, G, y = self.q, self.G, self.y
        wx = q if unweighted else w * q
        wG = G if unweighted else G * w[:, None]
        cols = [None if unweighted else w, wx, wx * q] + [wG[:, j] for j in range(4)]
        cols += [wx * G[:, j] for j in range(4)] + [wG[:, 1] * y, wx * y]
        cols += [None if c is None else (c if unweighted else w * c) for c in self.noise]
        m = len(self.x)
        sums = np.zeros((m, len(cols)))
        for j, c in enumerate(cols):
            if j == 0 and c is None:
                sums[:, j] = np.bincount(self.unit, minlength=m)
            elif c is not None:
                sums[:, j] = np.bincount(self.unit, weights=c, minlength=m)
        self.P = np.vstack([np.zeros(len(cols)), np.cumsum(sums, axis=0)])
        self.GtG = wG.T @ G
        for j, k in ((0, 0), (1, 2)):
            if self.noise[j] is not None:
                self.GtG[k, k] -= w @ self.noise[j]
        self.Gty = wG.T @ y
        self.yty = float(np.dot(wG[:, 1] * y, y))
        cnt = sums[:, 0] if unweighted else np.bincount(self.unit, weights=(w > 0).astype(float), minlength=m)
        self.count = np.concatenate([[0], np.cumsum(cnt)])

    def quantiles(self, probs):
        """Positions below which the given shares of the weighted samples lie."""
        c = self.count[1:]
        idx = np.searchsorted(c, np.asarray(probs) * c[-1])
        return self.x[np.minimum(idx, len(self.x) - 1)]

    # Column offsets into the prefix table.
    _W, _WX, _WXX, _G, _XG, _Y, _XY, _NQ, _NQA = 0, 1, 2, 3, 7, 11, 12, 15, 16

    def _normal_equations(self, s1, s2):
        s1 = np.atleast_1d(np.asarray(s1, float))
        s2 = np.atleast_1d(np.asarray(s2, float))
        i1 = np.searchsorted(self.x, s1)
        i2 = np.searchsorted(self.x, s2)
        P = self.P
        T = P[-1]
        Lf = P[i1]
        Mf = P[i2] - P[i1]
        Rf = T - P[i2]
        d = s2 - s1
        g = slice(self._G, self._G + 4)
        xg = slice(self._XG, self._XG + 4)
        c1 = s1[:, None]
        c2 = s2[:, None]
        AG = Lf[:, xg] - c1 * Lf[:, g]
        BG = (Mf[:, xg] - c1 * Mf[:, g]) + d[:, None] * Rf[:, g]
        CG = Rf[:, xg] - c2 * Rf[:, g]
        W, WX, WXX, Y, XY = self._W, self._WX, self._WXX, self._Y, self._XY
        AA = Lf[:, WXX] - 2 * s1 * Lf[:, WX] + s1 ** 2 * Lf[:, W]
        BB = Mf[:, WXX] - 2 * s1 * Mf[:, WX] + s1 ** 2 * Mf[:, W] + d ** 2 * Rf[:, W]
        CC = Rf[:, WXX] - 2 * s2 * Rf[:, WX] + s2 ** 2 * Rf[:, W]
        BC = d * (Rf[:, WX] - s2 * Rf[:, W])
        Ay = Lf[:, XY] - s1 * Lf[:, Y]
        By = (Mf[:, XY] - s1 * Mf[:, Y]) + d * Rf[:, Y]
        Cy = Rf[:, XY] - s2 * Rf[:, Y]
        m = len(s1)
        A = np.zeros((m, 7, 7))
        A[:, :4, :4] = self.GtG
        A[:, :4, 4] = AG
        A[:, :4, 5] = BG
        A[:, :4, 6] = CG
        A[:, 4, :4] = AG
        A[:, 5, :4] = BG
        A[:, 6, :4] = CG
        A[:, 4, 4] = AA
        A[:, 5, 5] = BB
        A[:, 6, 6] = CC
        A[:, 5, 6] = A[:, 6, 5] = BC
        # Bias compensation for position noise: each stiffness column carries
        # the position noise in its own region, correlated with the
        # acceleration noise when both come from one sensor.
        NQ, NQA = self._NQ, self._NQA
        for col, part in ((4, Lf), (5, Mf), (6, Rf)):
            A[:, col, col] -= part[:, NQ]
            A[:, 0, col] -= part[:, NQA]
            A[:, col, 0] -= part[:, NQA]
        b = np.zeros((m, 7))
        b[:, :4] = self.Gty
        b[:, 4], b[:, 5], b[:, 6] = Ay, By, Cy
        cnt = self.count
        n_tot = cnt[-1]
        ok = ((cnt[i1] >= self.min_count) & (cnt[i2] - cnt[i1] >= self.min_count)
              & (n_tot - cnt[i2] >= self.min_count) & (s2 > s1))
        return A, b, ok

    def _solve(self, A, b):
        if self.fixed_J is not None:
            A = A[:, 1:, 1:]
            b = b[:, 1:]
        dg = np.sqrt(np.maximum(np.einsum("kii->ki", A), 1e-300))
        An = A / dg[:, :, None] / dg[:, None, :]
        bn = b / dg
        # A tiny ridge keeps numerically degenerate pairs from blowing up;
        # they are rejected by cost anyway.
        An = An + 1e-12 * np.eye(An.shape[1])
        z = np.linalg.solve(An, bn[..., None])[..., 0]
        theta = z / dg
        cost = self.yty - np.einsum("ki,ki->k", theta, b)
        if self.fixed_J is not None:
            theta = np.column_stack([np.full(len(theta), self.fixed_J), theta])
        return theta, cost

    def _cost1(self, s1, s2):
        """Profiled cost of one pair: the arithmetic of ``_normal_equations``
        and ``_solve`` for a single pair without the batch machinery, which
        costs more than the arithmetic here (the simplex polish calls this
        one pair at a time)."""
        x = self.x
        i1 = int(np.searchsorted(x, s1))
        i2 = int(np.searchsorted(x, s2))
        cnt = self.count
        if not (cnt[i1] >= self.min_count and cnt[i2] - cnt[i1] >= self.min_count
                and cnt[-1] - cnt[i2] >= self.min_count and s2 > s1):
            return np.inf
        P = self.P
        Lf = P[i1]
        P2 = P[i2]
        Mf = P2 - Lf
        Rf = P[-1] - P2
        d = s2 - s1
        g = slice(self._G, self._G + 4)
        xg = slice(self._XG, self._XG + 4)
        W, WX, WXX, Y, XY = self._W, self._WX, self._WXX, self._Y, self._XY
        A = np.empty((7, 7))
        A[:4, :4] = self.GtG
        A[:4, 4] = A[4, :4] = Lf[xg] - s1 * Lf[g]
        A[:4, 5] = A[5, :4] = (Mf[xg] - s1 * Mf[g]) + d * Rf[g]
        A[:4, 6] = A[6, :4] = Rf[xg] - s2 * Rf[g]
        A[4, 4] = Lf[WXX] - 2 * s1 * Lf[WX] + s1 ** 2 * Lf[W]
        A[5, 5] = Mf[WXX] - 2 * s1 * Mf[WX] + s1 ** 2 * Mf[W] + d ** 2 * Rf[W]
        A[6, 6] = Rf[WXX] - 2 * s2 * Rf[WX] + s2 ** 2 * Rf[W]
        A[4, 5] = A[5, 4] = A[4, 6] = A[6, 4] = 0.0
        A[5, 6] = A[6, 5] = d * (Rf[WX] - s2 * Rf[W])
        NQ, NQA = self._NQ, self._NQA
        for col, part in ((4, Lf), (5, Mf), (6, Rf)):
            A[col, col] -= part[NQ]
            A[0, col] -= part[NQA]
            A[col, 0] -= part[NQA]
        b = np.empty(7)
        b[:4] = self.Gty
        b[4] = Lf[XY] - s1 * Lf[Y]
        b[5] = (Mf[XY] - s1 * Mf[Y]) + d * Rf[Y]
        b[6] = Rf[XY] - s2 * Rf[Y]
        if self.fixed_J is not None:
            A = A[1:, 1:]
            b = b[1:]
        # The batch's exact operations (a batch of one), so that a polish
        # lands where it always did, to the last bit.
        A, b = A[None], b[None]
        dg = np.sqrt(np.maximum(np.einsum("kii->ki", A), 1e-300))
        An = A / dg[:, :, None] / dg[:, None, :] + 1e-12 * np.eye(A.shape[1])
        theta = np.linalg.solve(An, (b / dg)[..., None])[..., 0] / dg
        return float((self.yty - np.einsum("ki,ki->k", theta, b))[0])

    def costs(self, s1, s2):
        """Profiled cost for each pair (inf where a region holds too few samples)."""
        if np.ndim(s1) == 0 and np.ndim(s2) == 0:
            return np.array([self._cost1(float(s1), float(s2))])
        A, b, ok = self._normal_equations(s1, s2)
        cost = np.full(len(ok), np.inf)
        if ok.any():
            _, c = self._solve(A[ok], b[ok])
            cost[ok] = c
        return cost

    def solve(self, s1, s2) -> Solution:
        A, b, ok = self._normal_equations(s1, s2)
        theta, cost = self._solve(A, b)
        return Solution(float(s1), float(s2), theta[0], float(cost[0]))

    def search(self, *, n_grid=120, refine=4, window=None, lo_q=0.002, hi_q=0.998,
               polish=True) -> Solution:
        """Global grid over s1 < s2, then successive local refinements.

        ``window = (s1, s2, half_width)`` restricts the search to a square
        around a known solution (used by the bootstrap).
        """
        if window is None:
            xlo, xhi = self.quantiles([lo_q, hi_q])
            g = np.linspace(xlo, xhi, n_grid)
            S1, S2 = np.meshgrid(g, g, indexing="ij")
            sel = S1 < S2
            s1c, s2c = S1[sel], S2[sel]
            step = g[1] - g[0]
        else:
            c1, c2, hw = window
            g = np.linspace(-hw, hw, 25)
            S1, S2 = np.meshgrid(c1 + g, c2 + g, indexing="ij")
            s1c, s2c = S1.ravel(), S2.ravel()
            step = g[1] - g[0]
        cost = self.costs(s1c, s2c)
        if not np.isfinite(cost).any():
            raise ValueError("no break-point pair leaves enough samples in all three stiffness regions")
        k = int(np.argmin(cost))
        b1, b2 = s1c[k], s2c[k]
        for _ in range(refine):
            g = np.linspace(-1.5 * step, 1.5 * step, 15)
            S1, S2 = np.meshgrid(b1 + g, b2 + g, indexing="ij")
            s1c, s2c = S1.ravel(), S2.ravel()
            cost = self.costs(s1c, s2c)
            k = int(np.argmin(cost))
            b1, b2 = s1c[k], s2c[k]
            step = g[1] - g[0]
        if polish:
            b1, b2 = self._polish(b1, b2, step, maxiter=200 if window is None else 40)
        return self.solve(b1, b2)

    def _polish(self, b1, b2, step, maxiter=200):
        """Down to the exact optimum from the last grid cell: the profiled
        cost is smooth between samples, so a simplex closes the gap a grid
        leaves (about 3e-5 of the cost at the default grid)."""
        from scipy import optimize

        c0 = float(self.costs(b1, b2)[0])
        res = optimize.minimize(lambda z: float(self.costs(z[0], z[1])[0]), [b1, b2],
                                method="Nelder-Mead",
                                options=dict(xatol=1e-4 * step, fatol=1e-13 * max(c0, 1e-300),
                                             maxiter=maxiter, initial_simplex=[[b1, b2], [b1 + step, b2],
                                                                           [b1, b2 + step]]))
        if np.isfinite(res.fun) and res.fun <= c0:
            return float(res.x[0]), float(res.x[1])
        return b1, b2
