"""Physics outside Eq. 3, for recordings that are not exactly the model.

Each effect is switched on in ``config.ExtraPhysics`` and OFF by default.
Where they enter the engine:

* cubic stiffening k3*theta^3, quadratic damping c2*theta_dot*|theta_dot| and
  the Bouc-Wen hysteretic moment form an extra hinge moment ``m_extra``
  (``SmoothExtras``). The engine treats it as an input of the linear regime
  and solves m = g(theta(m), theta_dot(m)) per window by Newton on the
  regime's exact linear response to m;
* the wing mode is linear: two more states in ``physics_linear`` (a modal
  mass on a spring/damper at the tip);
* the stiffness drift rebuilds the linear regimes with K1, K2, K3 scaled by
  ``drift_scale(t)`` as a fine staircase;
* the sensor delay is an extra pure delay in ``sensors``.
"""

from __future__ import annotations

import numpy as np

from .config import ExtraPhysics, StiffnessDrift

#: Relative stiffness step of the drift staircase, and the shortest time
#: between two rebuilds of the regimes [s] (a rebuild costs ~0.5 ms).
DRIFT_STEP = 1e-5
DRIFT_MIN_INTERVAL_S = 0.01


def drift_scale(cfg: StiffnessDrift, t_s: float) -> float:
    """Multiplier of K1, K2, K3 at time t_s: linear from 1 to 1+change over duration_s."""
    if not cfg.enabled:
        return 1.0
    if cfg.duration_s <= 0:
        return 1.0 + cfg.stiffness_change
    return 1.0 + cfg.stiffness_change * min(max(t_s, 0.0) / cfg.duration_s, 1.0)


class SmoothExtras:
    """The state-dependent extra hinge moment and the Bouc-Wen state z [rad].

    Bouc-Wen (beta + gamma = 1 saturates |z| at the yield rotation):
    dz/dtheta = 1 - (beta*sign(dtheta*z) + gamma) * |z/z_y|^n, moment k_bw*z.
    Inside one slipping regime theta is monotonic, so z is a function of
    theta along the window; for n = 1 and n = 2 it has closed forms
    (exponential, tanh/tan) and is evaluated vectorised.
    """

    def __init__(self, extra: ExtraPhysics):
        self.k3 = extra.cubic_stiffness.k3 if extra.cubic_stiffness.enabled else 0.0
        self.c2 = extra.quadratic_damping.c2 if extra.quadratic_damping.enabled else 0.0
        hy = extra.hysteresis
        self.hysteresis = hy.enabled
        self.k_bw = hy.stiffness_nm_per_rad if hy.enabled else 0.0
        self.z_y = hy.yield_rad
        self.n_bw = hy.n
        self.beta = hy.beta
        self.gamma = hy.gamma
        if hy.enabled and (hy.yield_rad <= 0 or hy.n <= 0):
            raise ValueError("hysteresis yield_rad and n must be > 0")
        if hy.enabled and hy.beta + hy.gamma <= 0:
            raise ValueError("hysteresis needs beta + gamma > 0 (bounded loop)")
        self.active = bool(self.k3 or self.c2 or self.hysteresis)

    # -- moment ------------------------------------------------------------

    def moment(self, theta, omega, z):
        """Extra moment [N*m] resisting the motion (adds to Eq. 3's f)."""
        theta = np.asarray(theta, dtype=float)
        omega = np.asarray(omega, dtype=float)
        m = self.k3 * theta ** 3 + self.c2 * omega * np.abs(omega)
        if self.hysteresis:
            m = m + self.k_bw * np.asarray(z, dtype=float)
        return m

    def moment_along(self, theta: np.ndarray, omega: np.ndarray, z0: float, theta0: float, direction: int):
        """Moment, its slopes d/dtheta and d/domega, and z along a window in
        which theta moves monotonically in ``direction`` from (theta0, z0)."""
        m = self.k3 * theta ** 3 + self.c2 * omega * np.abs(omega)
        dth = 3.0 * self.k3 * theta * theta
        dom = 2.0 * self.c2 * np.abs(omega)
        if self.hysteresis:
            z, rate = self.z_along(theta, z0, theta0, direction)
            m = m + self.k_bw * z
            dth = dth + self.k_bw * rate
        else:
            z = np.zeros_like(theta)
        return m, dth, dom, z

    # -- Bouc-Wen ------------------------------------------------------------

    def _rate(self, zeta, c_load, c_unload):
        """d(zeta)/d(vartheta) in direction coordinates (zeta = d*z)."""
        c = np.where(zeta >= 0.0, c_load, c_unload)
        return 1.0 - c * np.abs(zeta / self.z_y) ** self.n_bw

    def z_along(self, theta: np.ndarray, z0: float, theta0: float, direction: int):
        """z and dz/dtheta at each theta of a monotonic path (direction +-1)."""
        d = 1.0 if direction >= 0 else -1.0
        v = d * (np.asarray(theta, dtype=float) - theta0)        # >= 0, increasing
        v = np.maximum(v, 0.0)
        zeta0 = d * z0
        cl = self.beta + self.gamma          # loading (zeta >= 0)
        cu = self.gamma - self.beta          # unloading (zeta < 0)
        if self.n_bw in (1.0, 2.0):
            zeta = self._closed_form(v, zeta0, cl, cu)
        else:
            zeta = self._stepwise(v, zeta0, cl, cu)
        return d * zeta, self._rate(zeta, cl, cu)

    def _closed_form(self, v, zeta0, cl, cu):
        zeta = np.empty_like(v)
        if zeta0 < 0.0:
            # Unloading towards zero, then loading from zero.
            v0 = self._reach_zero(zeta0, cu)
            early = v < v0
            zeta[early] = self._segment(v[early], zeta0, -1.0, cu)
            late = ~early
            zeta[late] = self._segment(v[late] - v0, 0.0, 1.0, cl)
        else:
            zeta[:] = self._segment(v, zeta0, 1.0, cl)
        return zeta

    def _segment(self, v, zeta0, sign, c):
        """zeta(v) from zeta0 with a fixed branch: sign=+1 loading (zeta >= 0),
        -1 unloading (zeta < 0); d zeta/dv = 1 - c*|zeta/zy|^n."""
        zy, n = self.z_y, self.n_bw
        if c == 0.0:
            return zeta0 + v
        if n == 1.0:
            # |zeta| = sign*zeta: d zeta/dv = 1 - c*sign*zeta/zy (linear ODE).
            a = c * sign / zy
            return 1.0 / a + (zeta0 - 1.0 / a) * np.exp(-a * v)
        # n == 2: d zeta/dv = 1 - c*zeta^2/zy^2.
        if c > 0.0:
            r = np.sqrt(c) / zy
            x0 = np.clip(r * zeta0, -1 + 1e-15, 1 - 1e-15)
            return np.tanh(np.arctanh(x0) + r * v) / r
        r = np.sqrt(-c) / zy
        return np.tan(np.arctan(r * zeta0) + r * v) / r

    def _reach_zero(self, zeta0, c):
        """Distance v at which the unloading branch from zeta0 < 0 reaches 0."""
        zy, n = self.z_y, self.n_bw
        if zeta0 >= 0.0:
            return 0.0
        if c == 0.0:
            return -zeta0
        if n == 1.0:
            a = -c / zy
            # zeta(v) = 1/a + (zeta0 - 1/a) e^{-a v} = 0
            arg = (1.0 / a) / (1.0 / a - zeta0)
            return float(-np.log(arg) / a) if arg > 0 else np.inf
        if c > 0.0:
            r = np.sqrt(c) / zy
            return float(-np.arctanh(np.clip(r * zeta0, -1 + 1e-15, 0.0)) / r)
        r = np.sqrt(-c) / zy
        return float(-np.arctan(r * zeta0) / r)

    def _stepwise(self, v, zeta0, cl, cu):
        """Midpoint rule in v for general n (sequential; slow but exact enough:
        the steps are ~1e-4 rad against a yield of ~1e-3 rad)."""
        zeta = np.empty_like(v)
        zk = float(zeta0)
        prev = 0.0
        zy, n = self.z_y, self.n_bw
        for k, vk in enumerate(v.tolist()):
            dv = vk - prev
            if dv > 0.0:
                c = cl if zk >= 0 else cu
                zm = zk + 0.5 * dv * (1.0 - c * abs(zk / zy) ** n)
                c = cl if zm >= 0 else cu
                zk = zk + dv * (1.0 - c * abs(zm / zy) ** n)
            zeta[k] = zk
            prev = vk
        return zeta

    def z_step(self, z0: float, theta0: float, theta1: float) -> float:
        """z after one step theta0 -> theta1."""
        if not self.hysteresis or theta1 == theta0:
            return z0
        direction = 1 if theta1 > theta0 else -1
        z, _ = self.z_along(np.array([theta1]), z0, theta0, direction)
        return float(z[0])
