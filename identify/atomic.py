"""Output files written whole or not at all.

Every output goes to a temporary name in the destination folder and is
renamed over the real name only once complete, so a full disk, a read-only
folder or a crash never leaves a half file under the real name; the
temporary file is removed on any failure.  Problems with the destination
are a RecordingError naming the path (the CLIs: one line, exit 2).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import RecordingError


def temporary_name(out: Path) -> Path:
    return out.with_name(f".{out.name}.{os.getpid()}.part")


def _reason(exc: OSError) -> str:
    return exc.strerror or " ".join(str(exc).split())


def check_destination(out, *, make_parents=False) -> Path:
    """``out`` as a Path whose folder exists (created if ``make_parents``)."""
    out = Path(out)
    if out.is_dir():
        raise RecordingError(out, "is a directory, expected a file name")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise RecordingError(out, f"{parent} is a file, not a folder")
    if not parent.exists():
        if not make_parents:
            raise RecordingError(out, f"folder {parent} does not exist")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(out, f"cannot create folder {parent} ({_reason(exc)})") from None
    return out


def check_outputs(*paths) -> None:
    """Refuse an unusable output file name before the work, not after it
    (None and "" are skipped: options not given)."""
    for p in paths:
        if p:
            if Path(p).is_dir():
                raise RecordingError(p, "is a directory, expected a file name")
            check_folder(Path(p).parent, named=p)


def check_folder(path, named=None, *, what="the output") -> None:
    """An output folder must be a folder, or creatable: no file in the way.
    ``named``: the output file the folder is for (named in the message)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RecordingError(named or p, f"{p} is a file, not a folder" if named
                             else f"is a file, expected a folder for {what}")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RecordingError(named or p, f"{parent} is a file, not a folder")
            break


def write_atomic(out, writer, *, make_parents=False) -> Path:
    """Call ``writer(tmp_path)`` and rename the result to ``out``."""
    out = check_destination(out, make_parents=make_parents)
    tmp = temporary_name(out)
    try:
        writer(tmp)
        os.replace(tmp, out)
    except OSError as exc:
        raise RecordingError(out, f"cannot write ({_reason(exc)})") from None
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass  # renamed, or never created
    return out


def write_text_atomic(out, text: str, *, make_parents=True) -> Path:
    def writer(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())  # a full disk shows here, not after the rename
    return write_atomic(out, writer, make_parents=make_parents)
