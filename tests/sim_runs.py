"""Test helpers: a plan run through rigctl's engine on a simulated rig, and
the recorded samples of its segments read back from the run file."""

from __future__ import annotations

import h5py
import numpy as np

from rigctl.commands.run import execute
from rigctl.rig_setup import Rig, sensors_from_sim_config
from rigctl.safety import EXIT_OK
from rigctl.sim.rig import SimOptions, SimulatedRig


def run_on_sim(plan, out):
    """(engine, status lines) of ``plan`` run to completion on a fresh --fast simulated rig."""
    sim = SimulatedRig(fast=True, options=SimOptions())
    sim.start()
    rig = Rig(sim.resources(), sensors=sensors_from_sim_config(sim.config), sim=sim)
    lines: list[str] = []
    try:
        status, eng = execute(rig, plan, out, printer=lines.append, simulated=True)
    finally:
        rig.close()
    assert status == EXIT_OK, (eng.shutdown.trip if eng else lines)
    return eng, lines


def segments_with_samples(path, kind: str, channel: str):
    """(sample rate, [(segment row, that segment's samples of ``channel``)]) of
    every segment of ``kind`` in a complete run file, the samples found
    through ``sample_counter``."""
    with h5py.File(path, "r") as f:
        g = f["runs/run001"]
        assert bool(g.attrs["complete"])
        rows = [s for s in g["segments"][:] if s["kind"].decode() == kind]
        x = g["channels"][channel][:].astype(np.float64)
        counter = g["sample_counter"][:].astype(np.int64)
        fs = float(g.attrs["sample_rate_hz"])
    out = []
    for s in rows:
        i0 = int(np.searchsorted(counter, int(s["first_sample"])))
        i1 = int(np.searchsorted(counter, int(s["last_sample"]))) + 1
        assert counter[i0] == s["first_sample"] and counter[i1 - 1] == s["last_sample"]
        out.append((s, x[i0:i1]))
    return fs, out
