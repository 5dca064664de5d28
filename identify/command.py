"""The shape of one subcommand of ``identify`` and ``rigctl``, and the
one function that turns a command table into argparse sub-parsers.

A command is a module (or any object) with ``HELP``, its one-line help;
``add_arguments(parser)``, which adds its options to an argparse
sub-parser; and ``run(args) -> int``, which does the work and returns the
exit status.  Each CLI lists its commands once, in a ``COMMANDS`` dict
(name -> command), in the order ``--help`` shows them.
"""

from __future__ import annotations

import argparse
from typing import Any, Mapping, Protocol


class Command(Protocol):
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: Any) -> int: ...


def add_commands(sub: Any, table: Mapping[str, Command], *, describe: bool = False) -> None:
    """One sub-parser per entry of ``table`` on ``sub`` (an
    ``add_subparsers()`` result); ``args.func`` is the command's ``run``.
    ``describe``: the help line is also the sub-parser's description."""
    for name, command in table.items():
        extra = {"description": command.HELP} if describe else {}
        p = sub.add_parser(name, help=command.HELP, **extra)
        command.add_arguments(p)
        p.set_defaults(func=command.run)
