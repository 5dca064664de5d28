"""A reference solution of the same reduced model with scipy's solve_ivp:
the right-hand side is smooth on each stiffness region of the hinge and the
integration restarts at every located crossing of s1 or s2 (terminal
events). Friction-free hinges only (Fc = 0): a stick phase would need a
constrained system, which the reference does not carry.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ..hinge import HingeParams
from .events import region, slopes


def reference(model, hinge: HingeParams, force, t_end: float, t_eval, load=None, method="LSODA",
              rtol=1e-10, atol=1e-14, y0=None):
    """State [u, v] at ``t_eval`` from rest (or ``y0``) at t = 0 to ``t_end``."""
    if hinge.Fc > 0:
        raise ValueError("the solve_ivp reference covers Fc = 0 only")
    M, e, n = model.M, model.e, model.n
    load = model.b_tip if load is None else load
    Minv = np.linalg.inv(M)
    C = model.C + hinge.C1 * np.outer(e, e)
    ks, ds = slopes(hinge)
    Ms_b, Ms_e = Minv @ load, Minv @ e
    A_lin = [np.block([[np.zeros((n, n)), np.eye(n)],
                       [-Minv @ (model.Ks + ks[j] * np.outer(e, e)), -Minv @ C]]) for j in range(3)]

    def rhs_for(j):
        Aj, cj = A_lin[j], hinge.P + ds[j]

        def rhs(t, y):
            dy = Aj @ y
            dy[n:] += Ms_b * float(force(t)) - Ms_e * cj
            return dy
        return rhs

    def ev(sb):
        f = lambda t, y: y[n - 1] - sb
        f.terminal = True
        return f

    y = np.zeros(2 * n) if y0 is None else np.array(y0, float)
    t0, out_t, out_y, n_events = 0.0, [], [], 0
    t_eval = np.asarray(t_eval)
    while t0 < t_end:
        j = region(hinge, y[n - 1])
        te = t_eval[(t_eval >= t0) & (t_eval <= t_end)]
        sol = solve_ivp(rhs_for(j), (t0, t_end), y, method=method, rtol=rtol, atol=atol,
                        t_eval=te, events=[ev(hinge.s1), ev(hinge.s2)], jac=(lambda t, y, A=A_lin[j]: A))
        out_t.append(sol.t)
        out_y.append(sol.y)
        if sol.status == 1:
            n_events += 1
            hit = [a for a in sol.y_events if len(a)]
            t_hit = min(float(a[0]) for a in sol.t_events if len(a))
            y = hit[0][0].copy()
            # step just past the break point in the direction of motion
            y[n - 1] = (hinge.s1 if abs(y[n - 1] - hinge.s1) < abs(y[n - 1] - hinge.s2) else hinge.s2) \
                + np.sign(y[2 * n - 1]) * 1e-15
            t0 = t_hit
        else:
            break
    t = np.concatenate(out_t)
    Y = np.concatenate(out_y, axis=1)
    t, idx = np.unique(t, return_index=True)
    return t, Y[:, idx], n_events
