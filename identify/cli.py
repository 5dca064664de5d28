"""``identify``: hinge models from stored shaker runs.

    identify fit RECORDING [--json OUT] [--plots DIR]
    identify map RECORDING --out DIR
    identify explain RECORDING [--baseline hinge|linear|MODEL.json] [--json OUT] [--report DIR]

Every subcommand is a module with ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int`` (identify.command), listed once in :data:`COMMANDS`;
see README, "Adding a command".

Exit status: 0 done; 2 bad input or an unusable output path (one line on
stderr naming the file and the problem); 1 an unexpected internal error, a
bug (one line; IDENTIFY_DEBUG=1 shows the traceback); 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .batch import batch_cli, trend_cli
from .command import Command, add_commands
from .commands import explain, fit
from .commands import map as map_
from .errors import RecordingError
from .fin import verify_cli
from .modal import update_cli
from .structure import plate_example_cli, synth_cli

#: name -> command module, in the order ``identify --help`` lists them.
COMMANDS: dict[str, Command] = {
    "fit": fit,
    "map": map_,
    "explain": explain,
    "synth": synth_cli,
    "plate-example": plate_example_cli,
    "update": update_cli,
    "batch": batch_cli,
    "trend": trend_cli,
    "verify": verify_cli,
}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="identify", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    add_commands(sub, COMMANDS)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            # numpy's RuntimeWarnings on odd data would print before (and
            # instead of) our one line; every input is checked where it is read.
            warnings.simplefilter("ignore", RuntimeWarning)
            return args.func(args)
    except RecordingError as e:
        print(f"identify: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        # A file that cannot be opened or read (permissions, a vanished
        # disk); outputs report their own path through identify.atomic.
        where = e.filename or getattr(args, "recording", "")
        print(f"identify: error: {where}: {_one_line(e.strerror or e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("identify: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug, not bad input: say so on one line
        if os.environ.get("IDENTIFY_DEBUG"):
            raise
        print(f"identify: internal error: {type(e).__name__}: {_one_line(e)} "
              "(set IDENTIFY_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


def _one_line(e) -> str:
    return " ".join(str(e).split())


if __name__ == "__main__":
    sys.exit(main())
