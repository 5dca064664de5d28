"""The ``[fin]`` table of the simulator config: the coupled fin as the rig's structure.

Used when ``[sim] structure = "fin"`` (:mod:`rigctl.sim.fin_physics`); the
single-DOF hinge rig ignores it. The hinge law on the fin's hinge
rotation φ is the config's ``[hinge]`` table (default Table 1's average
row, as ``identify verify`` uses; J is not used: the fin's inertia is its
FE model's), or ``hinge_model``: an ``identify fit --model-out`` JSON.

The concealed effects are physics the rig's structure has and the
coupled model (``identify.fin.model.build_model`` with ``modes_a``,
``modes_b``, ``zeta``) does not, for testing ``identify explain
--baseline FIN_MODEL``; each is off by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: where a discrete damper can sit: on B's tip edge (trailing-edge corner,
#: mid-chord = the driving point, leading-edge corner), w
DAMPER_LOCATIONS = ("tip_trailing", "tip_mid", "tip_leading")


@dataclass
class InterfaceStiffness:
    """A linear rotational spring on the hinge rotation φ in parallel with
    Eq. 3 (the hinge line's w/θy ties stay rigid): every stiffness of the
    hinge K1, K2, K3 is this much stiffer than the model says."""

    enabled: bool = False
    #: [N*m/rad]; 15 is a quarter of K2 (61.2): the in-gap mode moves ~+12 %.
    stiffness_nm_per_rad: float = 15.0


@dataclass
class NonproportionalDamping:
    """A discrete viscous damper from one point of B (w) to the ground: damping
    that is not stiffness-proportional, so not modal in the model's sense."""

    enabled: bool = False
    #: [N*s/m]; 0.3 roughly doubles the damping of the in-gap hinge mode.
    damping_n_s_per_m: float = 0.3
    #: the point, one of DAMPER_LOCATIONS
    location: str = "tip_trailing"


@dataclass
class FinConfig:
    """The coupled fin on the shaker (``[sim] structure = "fin"``)."""

    #: Craig–Bampton modes kept of A (the lower wing) and of B (the upper wing):
    #: the paper's reduced model has 1 and 6.
    modes_a: int = 1
    modes_b: int = 6
    #: A clamped at its root on the shaker fixture (Table 4); false: the fin
    #: hangs free–free on a soft suspension of ``suspension_hz``.
    fixed: bool = True
    #: rigid-body frequency [Hz] of the free fin on its suspension (fixed = false)
    suspension_hz: float = 2.0
    #: structural damping ratio at the hinge-locked first frequency
    #: (stiffness-proportional, as build_model's)
    zeta: float = 0.005
    #: hinge law from an ``identify fit --model-out`` JSON instead of [hinge]
    #: ("": use [hinge])
    hinge_model: str = ""
    #: concealed: the rig's structure keeps this many more modes of B than
    #: ``modes_b`` (the model misses them: a truncated mode)
    extra_modes_b: int = 0
    #: Newmark steps per sample; the sensor signals are low-passed at the step
    #: rate before sampling (identify.fin.sampling: 1 step/sample put B's high
    #: modes kHz off and aliased the stiff modes' ringing: 14 % acceleration error;
    #: 0 = ceil(40960 Hz / fs), 4 at 10.24 kS/s, keeps the rig in real time)
    steps_per_sample: int = 0
    interface_stiffness: InterfaceStiffness = field(default_factory=InterfaceStiffness)
    nonproportional_damping: NonproportionalDamping = field(default_factory=NonproportionalDamping)

    def __post_init__(self):
        if self.modes_a < 0 or self.modes_b < 1:
            raise ValueError(f"fin.modes_a must be >= 0 and fin.modes_b >= 1, got "
                             f"{self.modes_a} and {self.modes_b}")
        if isinstance(self.steps_per_sample, bool) or not isinstance(self.steps_per_sample, int) \
                or not 0 <= self.steps_per_sample <= 64:
            raise ValueError(f"fin.steps_per_sample must be an integer in [0, 64] (0: automatic), got {self.steps_per_sample!r}")
        if self.extra_modes_b < 0:
            raise ValueError(f"fin.extra_modes_b must be >= 0, got {self.extra_modes_b}")
        if not 0.0 <= self.zeta < 1.0:
            raise ValueError(f"fin.zeta must be in [0, 1), got {self.zeta}")
        if not self.suspension_hz > 0:
            raise ValueError(f"fin.suspension_hz must be > 0, got {self.suspension_hz}")
        if self.interface_stiffness.stiffness_nm_per_rad < 0:
            raise ValueError("fin.interface_stiffness.stiffness_nm_per_rad must be >= 0, got "
                             f"{self.interface_stiffness.stiffness_nm_per_rad}")
        nd = self.nonproportional_damping
        if nd.damping_n_s_per_m < 0:
            raise ValueError(f"fin.nonproportional_damping.damping_n_s_per_m must be >= 0, got "
                             f"{nd.damping_n_s_per_m}")
        if nd.location not in DAMPER_LOCATIONS:
            raise ValueError(f"fin.nonproportional_damping.location {nd.location!r}: expected one of "
                             f"{', '.join(DAMPER_LOCATIONS)}")

    @property
    def rig_modes_b(self) -> int:
        """Modes of B the rig's structure has (the model's plus the concealed ones)."""
        return self.modes_b + self.extra_modes_b
