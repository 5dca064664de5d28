"""The procedure registry: segment kind -> what the plan does in a segment.

A procedure is a function ``proc(run, seg, n_segs)``: ``run`` is the
running engine seen through :class:`RunContext`, ``seg`` the
:class:`~rigctl.plans.PlannedSegment` to execute, ``n_segs`` the plan's
number of segments (for the status line).  It switches the drive on, brings
the level to the target, marks the recorded segment in the run file
(``run.writer.begin_segment`` / ``end_segment``), appends a
:class:`SegmentResult` to ``run.results`` and returns with the drive still
on: the engine then ramps it off and rests.  It raises
:class:`~rigctl.level.LevelNotReachable` for a level the drive limit cannot
give; every wait or generator command raises ``Aborted`` once the run has
tripped, so a procedure needs no safety code of its own.

A kind registers itself with :func:`procedure`; a module in this package
is found without an edit elsewhere (``rigctl.procedures`` imports them all).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

from ..acquisition import Ring
from ..plans import PlannedSegment
from ..stream import RunWriter

__all__ = ["RunContext", "SegmentResult", "Procedure", "PROCEDURES", "procedure", "procedure_for"]


@dataclass
class SegmentResult:
    index: int
    kind: str
    frequency_hz: float
    target: float
    achieved: float
    drive_vpp: float
    first: int
    last: int


class RunContext(Protocol):
    """What a procedure may use of the running engine (:class:`rigctl.engine.Engine`)."""

    plan: Any
    rig: Any
    fs: float
    block: int
    labels: list[str]
    ring: Ring
    max_drive_vpp: float
    drive_vpp: float
    results: list[SegmentResult]
    #: what procedures keep from one segment to the next, by a key of their choosing
    memory: dict[str, Any]

    @property
    def writer(self) -> RunWriter: ...

    def effective_counter(self) -> int:
        """A counter from which a generator change just made is surely in effect."""
        ...

    def wait_counter(self, counter: int) -> None:
        """Block until the acquisition has passed ``counter``."""
        ...

    def gen(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a generator command (a driver error is a fault)."""
        ...

    def set_amplitude(self, vpp: float) -> float: ...

    def ramp_to(self, vpp: float) -> float:
        """Change the drive amplitude without a shock; returns the amplitude set."""
        ...

    def drive_on(self, configure: Callable[[float], Any], vpp: float) -> float:
        """``configure(amplitude)`` the waveform at the smallest amplitude, output on,
        ramp to ``vpp``."""
        ...

    def event(self, kind: str, message: str, sample: int | None = None) -> None: ...

    def status_line(self, seg_no: int, n_segs: int, text: str) -> None: ...


Procedure = Callable[[RunContext, PlannedSegment, int], None]

#: segment kind -> procedure
PROCEDURES: dict[str, Procedure] = {}


def procedure(kind: str) -> Callable[[Procedure], Procedure]:
    """Decorator: register ``fn`` as the procedure of segments of ``kind``."""
    def register(fn: Procedure) -> Procedure:
        if kind in PROCEDURES and PROCEDURES[kind] is not fn:
            raise ValueError(f"segment kind {kind!r} already has a procedure "
                             f"({PROCEDURES[kind].__module__}.{PROCEDURES[kind].__name__})")
        PROCEDURES[kind] = fn
        return fn
    return register


def procedure_for(kind: str) -> Procedure:
    try:
        return PROCEDURES[kind]
    except KeyError:
        raise KeyError(f"no procedure for segment kind {kind!r} (known: "
                       f"{', '.join(sorted(PROCEDURES))})") from None
