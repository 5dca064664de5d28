"""Bounds on the numbers a recording may hold, checked where files are read.

They are far outside any shaker test, and exist so that a damaged or
mistyped number is refused with its name instead of overflowing (or
underflowing) deep in a fit: squares and fourth powers of values within
``SIGNAL_PEAK`` stay finite and nonzero in float64.
"""

#: Arm from hinge axis to the tip sensors [m]: a micrometre to a kilometre.
ARM_LENGTH_M = (1e-6, 1e3)
#: Sample rate [Hz].
SAMPLE_RATE_HZ = (1e-6, 1e12)
#: Largest absolute value of a channel in SI: a signal peaking outside this
#: range is noise of the float format, or a corrupt sample.
SIGNAL_PEAK = (1e-30, 1e30)
#: Largest segment label / index (the run file stores it as a 32-bit integer).
MAX_SEGMENT_INDEX = 2 ** 31 - 1


def in_range(value, bounds) -> bool:
    lo, hi = bounds
    return lo <= value <= hi  # False for NaN
