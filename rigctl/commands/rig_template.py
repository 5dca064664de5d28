"""``rigctl rig-template [OUT.toml] [--force]``: write a commented example rig file.

The example is :data:`rigctl.rigfile.TEMPLATE` (every key, the built-in
calibration table as its sensors); ``rigctl check|run|sim --rig`` read it.
Without ``OUT`` it goes to standard output.  An existing file is refused
unless ``--force``.
"""

from __future__ import annotations

import sys

HELP = "write a commented example rig file (instruments, drivers, sensors, limits)"


def add_arguments(p) -> None:
    p.add_argument("out", nargs="?", metavar="OUT.toml",
                   help="file to write (default: standard output)")
    p.add_argument("--force", action="store_true", help="replace an existing file")


def run(args) -> int:
    from pathlib import Path

    from ..errors import UsageError
    from ..rigfile import TEMPLATE

    if not args.out:
        sys.stdout.write(TEMPLATE)
        return 0
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists; choose another name or give --force")
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        tmp.write_text(TEMPLATE, encoding="utf-8")
        tmp.replace(out)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise UsageError(f"{out}: cannot write ({exc.strerror or exc})") from None
    print(f"wrote {out}: edit the addresses, drivers and calibration sheets, then "
          f"rigctl check --rig {out}")
    return 0
