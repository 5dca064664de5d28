"""``identify map RECORDING --out DIR``: the force-state map and its sections."""

from __future__ import annotations

from pathlib import Path

from ..atomic import check_folder
from ..errors import RecordingError
from .inputs import add_input, incomplete, load

HELP = "force-state map (Fig. 4) and its sections"


def add_arguments(p) -> None:
    add_input(p)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG figures and gridded data")


def _require_one_cycle(rec):
    """A force that never crosses its mean both ways holds no full cycle."""
    import numpy as np

    from ..conditioning import hinge_channels
    ch, _ = hinge_channels(rec)
    x = ch["moment"] - np.mean(ch["moment"])
    up = np.count_nonzero((x[:-1] < 0) & (x[1:] >= 0))
    down = np.count_nonzero((x[:-1] >= 0) & (x[1:] < 0))
    if min(up, down) < 1:
        raise RecordingError(rec.source, f"record too short to hold one cycle of its excitation "
                                         f"({rec.n_samples} samples, {rec.duration_s:.3g} s)")


def run(args) -> int:
    from ..forcestate import write_map
    check_folder(args.out)
    rec = load(args)
    if "moment" in rec.channels or "force" in rec.channels:
        _require_one_cycle(rec)
    warn = incomplete(rec)
    if warn:
        print(f"warning: {warn}")
    for p in write_map(rec, Path(args.out)):
        print(f"wrote {p}")
    return 0
