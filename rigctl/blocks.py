"""The unit of acquired data passed from acquisition to the run-file writer.

A :class:`Block` holds consecutive samples of every recorded channel, the
acquisition's sample counter of its first row, per-channel overload flags
and the wall-clock time it arrived.  Ownership of the arrays passes to the
receiver with the block: do not modify them after handing the block on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Block:
    #: acquisition sample counter of the first row (the digitizer's count from trigger)
    first_sample: int
    #: channel name -> float32 samples; every array has the same length
    data: dict[str, np.ndarray]
    #: channel name -> True if the channel was over its range somewhere in this block
    overload: dict[str, bool] = field(default_factory=dict)
    #: wall-clock time (``time.time()``) the block was received
    t_wall: float = field(default_factory=time.time)

    @property
    def n_samples(self) -> int:
        for x in self.data.values():
            return int(np.shape(x)[0])
        return 0

    @property
    def next_sample(self) -> int:
        """Counter the following block starts at when the stream is continuous."""
        return int(self.first_sample) + self.n_samples

    @classmethod
    def from_columns(cls, first_sample: int, columns: np.ndarray, names, *, overload=None,
                     t_wall: float | None = None) -> "Block":
        """A block from an (n, C) array whose columns are ``names``."""
        columns = np.asarray(columns, dtype=np.float32)
        if columns.ndim != 2 or columns.shape[1] != len(names):
            raise ValueError(f"columns of shape {columns.shape} do not match {len(names)} names")
        data = {name: np.ascontiguousarray(columns[:, i]) for i, name in enumerate(names)}
        return cls(int(first_sample), data, dict(overload or {}),
                   time.time() if t_wall is None else float(t_wall))
