"""A recording in memory: SI channels on one uniform time base, its segments,
its events and its metadata, whatever file it came from.

Channel names are quantities, so the code downstream never guesses units:

==========================  =========  =========================================
name                        unit       meaning
==========================  =========  =========================================
``force``                   N          applied force at the fin tip
``moment``                  N*m        applied moment about the hinge axis
``displacement``            m          tip displacement
``angle``                   rad        hinge rotation
``velocity``                m/s        tip velocity
``angular_velocity``        rad/s      hinge rotation rate
``acceleration``            m/s^2      tip acceleration
``angular_acceleration``    rad/s^2    hinge angular acceleration
==========================  =========  =========================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CHANNEL_UNITS = {
    "force": "N",
    "moment": "N*m",
    "displacement": "m",
    "angle": "rad",
    "velocity": "m/s",
    "angular_velocity": "rad/s",
    "acceleration": "m/s^2",
    "angular_acceleration": "rad/s^2",
}

#: "unknown" comes from formats that only mark segment boundaries (CSV, MAT): classify from data.
SEGMENT_KINDS = ("sine", "sweep", "random", "rest", "unknown")


@dataclass
class Segment:
    """A stretch of samples ``first..last`` (both inclusive) of one excitation."""

    index: int
    kind: str
    first: int
    last: int
    frequency_hz: float = float("nan")
    target_level: float = float("nan")
    achieved_level: float = float("nan")
    level_units: str = ""

    @property
    def n_samples(self) -> int:
        return self.last - self.first + 1

    def slice(self) -> slice:
        return slice(self.first, self.last + 1)


@dataclass
class Recording:
    """What every reader returns and every writer takes."""

    source: str
    sample_rate_hz: float
    channels: dict[str, np.ndarray]
    segments: list[Segment] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    arm_length_m: float | None = None
    start_time_s: float = 0.0
    #: Per-channel calibration attributes kept from the source (sensitivity, range, ...).
    calibration: dict[str, dict] = field(default_factory=dict)
    #: Channels whose samples sit at an ADC limit: name -> fraction of samples clipped.
    clipped: dict[str, float] = field(default_factory=dict)
    #: Whether the run that wrote it finished (run files only; other formats are complete).
    complete: bool = True

    @property
    def n_samples(self) -> int:
        return len(next(iter(self.channels.values())))

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def time(self) -> np.ndarray:
        return self.start_time_s + np.arange(self.n_samples) / self.sample_rate_hz

    def units(self, name: str) -> str:
        return CHANNEL_UNITS[name]
