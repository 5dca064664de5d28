"""``rigctl`` command line.

Subcommands register themselves in :data:`COMMANDS` through
:func:`command`: each is a function ``(args) -> int`` plus a function that
adds its options to an ``argparse`` sub-parser.  To add one::

    def _add_run(p):
        p.add_argument("plan")

    @command("run", "run a test plan", _add_run)
    def cmd_run(args) -> int:
        ...
        return 0

Errors the user can fix (a bad config file, an unknown key) are printed as
one line, ``rigctl: <message>``, and the exit status is 2.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Callable

from .rigfile import add_rig_arguments

COMMANDS: dict[str, tuple[str, Callable, Callable]] = {}


class UsageError(Exception):
    """A problem the user can fix: printed as one line, exit status 2."""


def command(name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None]):
    def deco(fn):
        COMMANDS[name] = (help, add_arguments, fn)
        return fn
    return deco


# ---------------------------------------------------------------------------
# rigctl sim
# ---------------------------------------------------------------------------

def _add_sim(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE",
                   help="simulator config (TOML): rig physics keys, [sim] and [faults.*]")
    p.add_argument("--fast", action="store_true",
                   help="run faster than real time (a fetch computes samples on demand)")
    add_rig_arguments(p, run_options=False)


@command("sim", "serve the simulated instruments until Ctrl-C", _add_sim)
def cmd_sim(args) -> int:
    from .rig_setup import sim_data_from_args
    from .sim.rig import SimConfigError, SimulatedRig, load_sim_config

    try:
        cfg = load_sim_config(args.config, data=sim_data_from_args(args))
    except SimConfigError as exc:
        raise UsageError(str(exc)) from None
    from .sim.faults import FaultConfigError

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


# ---------------------------------------------------------------------------
# rigctl info | export | monitor (each in its own module)
# ---------------------------------------------------------------------------

def _register_run_file_commands():
    from . import cmd_export, cmd_info, cmd_monitor, cmd_recover, cmd_rig_template
    COMMANDS["info"] = ("describe a run file (also one being written or crashed)",
                        cmd_info.add_arguments, cmd_info.run)
    COMMANDS["export"] = ("export a run as UFF 58 time data or CSV",
                          cmd_export.add_arguments, cmd_export.run)
    COMMANDS["monitor"] = ("watch a run being written", cmd_monitor.add_arguments, cmd_monitor.run)
    COMMANDS["recover"] = ("make a crash-left run file a normal closed file (marked incomplete)",
                           cmd_recover.add_arguments, cmd_recover.run)
    COMMANDS["rig-template"] = (cmd_rig_template.HELP, cmd_rig_template.add_arguments, cmd_rig_template.run)


_register_run_file_commands()


# ---------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rigctl",
                                     description="Shaker rig control for the fin hinge test.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (help_, add_arguments, fn) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        add_arguments(p)
        p.set_defaults(func=fn)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = int(args.func(args) or 0)
    except UsageError as exc:
        print(f"rigctl: {exc}", file=sys.stderr)
        status = 2
    except KeyboardInterrupt:
        status = 130
    except BrokenPipeError:
        # Output piped into head and closed: not an error of ours.
        status = 0
    _exit_if_hdf5_lost(status)
    return status


def _exit_if_hdf5_lost(status: int) -> None:
    """After a run file failed to close (disk full), HDF5 may crash while it
    shuts down (it did: segfault at exit); the file is as good as it gets
    already, so leave without the library's exit handlers."""
    stream = sys.modules.get("rigctl.stream")
    if stream is not None and stream.hdf5_state_lost():
        import os
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:
            pass
        os._exit(status)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


# ---------------------------------------------------------------------------
# rigctl run | check (each in its own module)
# ---------------------------------------------------------------------------

def _register_run_commands():
    from . import cmd_check, cmd_run
    COMMANDS["run"] = ("run a test plan on the rig (or --sim), streaming into a run file",
                       cmd_run.add_arguments, cmd_run.run)
    COMMANDS["check"] = ("pre-test check: identities, error queues, sensor bias and noise, loop check",
                         cmd_check.add_arguments, cmd_check.run)


_register_run_commands()
