"""``rigctl sim [--config FILE] [--fast]``: serve the simulated instruments.

Prints one ``name: resource`` line per instrument (the addresses a plan's
``[instruments]`` table takes) and serves them until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import threading

from ..errors import UsageError
from ..rigfile import add_rig_arguments

HELP = "serve the simulated instruments until Ctrl-C"


def add_arguments(p) -> None:
    p.add_argument("--config", metavar="FILE",
                   help="simulator config (TOML): rig physics keys, [sim] and [faults.*]")
    p.add_argument("--fast", action="store_true",
                   help="run faster than real time (a fetch computes samples on demand)")
    add_rig_arguments(p, run_options=False)


def run(args) -> int:
    from ..rig_setup import operator_switches_on, sim_data_from_args
    from ..rigfile import load_rig_arg
    from ..sim.faults import FaultConfigError
    from ..sim.rig import SimConfigError, SimulatedRig, load_sim_config

    try:
        cfg = load_sim_config(args.config, data=sim_data_from_args(args))
    except SimConfigError as exc:
        raise UsageError(str(exc)) from None
    try:
        rig = SimulatedRig(cfg.rig, fast=bool(args.fast or cfg.sim.fast), faults=cfg.faults,
                           options=cfg.sim)
    except FaultConfigError as exc:
        raise UsageError(f"{args.config or 'config'}: {exc}") from None
    stop = threading.Event()

    def _on_signal(signum, frame):
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            rig.start()
        except OSError as exc:
            raise UsageError(f"cannot start the simulated instruments: {exc}") from None
        rig_file = load_rig_arg(args)
        if rig_file is not None and rig_file.manual_amplifier:
            # a rig without remote amplifier control: the operator's part
            # (gain set, stage on) is done here, as run/check --sim do
            operator_switches_on(rig, rig_file)
        for name, resource in rig.resources().items():
            print(f"{name}: {resource}")
        print(f"# {'fast' if rig.fast else 'real-time'} simulation running; Ctrl-C stops it",
              file=sys.stderr)
        sys.stdout.flush()
        while not stop.wait(0.2):
            pass
    finally:
        rig.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print("# simulated instruments stopped", file=sys.stderr)
    return 0
