"""JOB arguments -> the recording files they name."""

from __future__ import annotations

import glob
from pathlib import Path

from ..errors import RecordingError
from ..load import FORMATS

#: Files a folder is searched for (run files, CSV interchange, MATLAB).
SUFFIXES = tuple(FORMATS)


def _is_recording(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in SUFFIXES and not p.name.startswith(".")


def expand_jobs(jobs) -> list[Path]:
    """Every recording named by ``jobs`` (files, folders searched recursively,
    globs), each once, in a stable order: the order given, sorted within a
    folder or glob.  A JOB that names nothing is bad input: a campaign with a
    typo in one of its folders should not quietly run without it."""
    out, seen = [], set()

    def add(p: Path):
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)

    for job in jobs:
        p = Path(job)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if _is_recording(q))
            if not found:
                raise RecordingError(job, f"folder holds no recording ({', '.join(SUFFIXES)})")
            for q in found:
                add(q)
        elif p.exists():
            # A file named explicitly is a job even if it turns out unreadable:
            # it becomes a failure row, not a silent skip.
            add(p)
        elif glob.has_magic(job):
            found = sorted(Path(q) for q in glob.glob(job, recursive=True) if _is_recording(Path(q)))
            if not found:
                raise RecordingError(job, "pattern matches no recording")
            for q in found:
                add(q)
        else:
            raise RecordingError(job, "file not found (expected a run file, a folder or a glob)")
    return out
