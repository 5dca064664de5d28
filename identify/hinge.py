"""The paper's hinge model, Eq. 3: preload, viscous damping, Coulomb friction
and a bilinear stiffness with free play between the break points s1 < s2.

Units follow the paper: K [N*m/rad], s [rad], C1 [N*m*s/rad], Fc and P [N*m].
Without an arm length the same law is used in translational units
(N/m, m, N*s/m, N); nothing here depends on which.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

#: The parameter names in the order of Table 1, plus the effective inertia.
PARAMETER_NAMES = ("K1", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J")

ROTATIONAL_UNITS = {
    "K1": "N*m/rad", "K2": "N*m/rad", "K3": "N*m/rad",
    "s1": "rad", "s2": "rad", "C1": "N*m*s/rad", "Fc": "N*m", "P": "N*m",
    "J": "kg*m^2",
}
TRANSLATIONAL_UNITS = {
    "K1": "N/m", "K2": "N/m", "K3": "N/m",
    "s1": "m", "s2": "m", "C1": "N*s/m", "Fc": "N", "P": "N",
    "J": "kg",
}


@dataclass(frozen=True)
class HingeParams:
    """Eq. 3 parameters and the effective inertia J [kg*m^2] of Eq. 1."""

    K1: float
    K2: float
    K3: float
    s1: float
    s2: float
    C1: float
    Fc: float
    P: float
    J: float = 0.0

    def __post_init__(self):
        if not self.s1 < self.s2:
            raise ValueError(f"hinge break points need s1 < s2, got s1={self.s1}, s2={self.s2}")
        if self.Fc < 0:
            raise ValueError(f"Coulomb friction Fc must be >= 0, got {self.Fc}")

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "HingeParams":
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in names})

    @classmethod
    def from_fit(cls, d: dict) -> "HingeParams":
        """The law a fit's estimates describe.  Noise can make the estimate
        of a small friction slightly negative; Eq. 3 has Fc >= 0, so such an
        estimate is evaluated as no friction (the fit still reports it as
        estimated, with a warning)."""
        p = {k: float(v) for k, v in d.items() if k in {f.name for f in fields(cls)}}
        p["Fc"] = max(p.get("Fc", 0.0), 0.0)
        return cls(**p)

    def replace(self, **kw) -> "HingeParams":
        d = self.as_dict()
        d.update(kw)
        return HingeParams(**d)


#: Table 1 of the paper, one row per excitation frequency [Hz], and its average.
TABLE1 = {
    5.0: dict(K1=365.72, K2=65.62, K3=436.63, s1=-0.0050, s2=0.0194, C1=0.211, Fc=0.192, P=-0.185),
    15.0: dict(K1=364.42, K2=56.17, K3=421.84, s1=-0.0050, s2=0.0196, C1=0.131, Fc=0.194, P=-0.105),
    30.0: dict(K1=366.23, K2=60.31, K3=410.63, s1=-0.0047, s2=0.0197, C1=0.102, Fc=0.212, P=-0.112),
    50.0: dict(K1=398.33, K2=62.78, K3=427.26, s1=-0.0042, s2=0.0187, C1=0.086, Fc=0.203, P=-0.030),
}
TABLE1_AVERAGE = dict(K1=373.67, K2=61.22, K3=424.09, s1=-0.0048, s2=0.0194, C1=0.132, Fc=0.200, P=-0.108)

#: Inertia [kg*m^2] that puts the in-gap mode sqrt(K2/J) at the paper's 61.4 Hz (Table 4).
PAPER_INERTIA = TABLE1_AVERAGE["K2"] / (2 * np.pi * 61.4) ** 2


def paper_hinge(frequency_hz: float | None = None, J: float = PAPER_INERTIA) -> HingeParams:
    """Table 1's row for ``frequency_hz`` (or its average row) as parameters."""
    row = TABLE1_AVERAGE if frequency_hz is None else TABLE1[float(frequency_hz)]
    return HingeParams(J=J, **row)


def stiffness_basis(x, s1: float, s2: float):
    """The three columns that make F_nonlinear linear in (K1, K2, K3).

    F_nonlinear = K1*a + K2*b + K3*c with
    a = min(x - s1, 0), b = clip(x, s1, s2) - s1, c = max(x - s2, 0),
    which reproduces every branch of Eq. 3 and is continuous at s1 and s2.
    """
    x = np.asarray(x, dtype=float)
    a = np.minimum(x - s1, 0.0)
    b = np.clip(x, s1, s2) - s1
    c = np.maximum(x - s2, 0.0)
    return a, b, c


def elastic_force(p: HingeParams, x):
    """P + F_nonlinear(x): the part of Eq. 3 that depends on position only."""
    a, b, c = stiffness_basis(x, p.s1, p.s2)
    return p.P + p.K1 * a + p.K2 * b + p.K3 * c


def restoring_force(p: HingeParams, x, v):
    """Eq. 3: f = P + C1*v + Fc*sign(v) + F_nonlinear(x)."""
    v = np.asarray(v, dtype=float)
    return elastic_force(p, x) + p.C1 * v + p.Fc * np.sign(v)
