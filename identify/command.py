"""One ``identify`` subcommand as the command table holds it: its help line,
the function that adds its options to an argparse sub-parser, and the
function ``(args) -> int`` that runs it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Command:
    HELP: str
    add_arguments: Callable
    run: Callable
