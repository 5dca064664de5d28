"""``rigctl`` command line.

Every subcommand is a module of :mod:`rigctl.commands` exposing ``HELP``
(its one-line help), ``add_arguments(parser)`` and ``run(args) -> int``,
listed once in :data:`COMMANDS` (see README, "Adding a command").

Errors the user can fix (a bad config file, an unknown key) are raised as
:class:`rigctl.errors.UsageError`, printed as one line, ``rigctl:
<message>``, and the exit status is 2.
"""

from __future__ import annotations

import argparse
import sys

from identify.command import Command, add_commands

from .commands import check, export, info, monitor, recover, rig_template, run, sim
from .errors import UsageError

#: name -> command module, in the order ``rigctl --help`` lists them.
COMMANDS: dict[str, Command] = {
    "sim": sim,
    "info": info,
    "export": export,
    "monitor": monitor,
    "recover": recover,
    "run": run,
    "check": check,
    "rig-template": rig_template,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rigctl",
                                     description="Shaker rig control for the fin hinge test.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_commands(sub, COMMANDS, describe=True)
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
