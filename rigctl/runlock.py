"""One writer per run file: an advisory lock on a sidecar ``RUN.h5.lock``.

Why a sidecar and not the run file: HDF5 drops its own lock on the file
when a writer switches to SWMR (so that readers can open it), which is how
a second ``rigctl run --overwrite`` used to truncate a file being written;
and a POSIX ``fcntl`` lock on the run file itself would be released by the
first ``close()`` of any other descriptor of that file in the process (the
writer reopens it at the end).  ``flock`` on a file of our own has neither
problem, the kernel releases it when the process dies (even by ``kill -9``),
and readers (``rigctl info``, ``monitor``, ``identify``) never look at it, so
they are never blocked.

The sidecar holds ``pid``, ``host`` and ``since`` of the holder, so the
refused process can name it.  It is removed when the lock is released; one
left by a killed process is stale (unlocked) and is simply taken over.

Locks are counted per process: ``rigctl run`` takes the lock before it
touches the instruments and the :class:`~rigctl.stream.RunWriter` it starts
takes the same lock again without conflict.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import threading
import time
from pathlib import Path

__all__ = ["RunLocked", "RunLock", "lock_path", "holder_of", "acquire", "remove_left_overs"]


class RunLocked(RuntimeError):
    """Another process is writing the run file."""


def lock_path(path) -> Path:
    """``RUN.h5.lock`` next to the real file (two links to one file share it)."""
    p = Path(os.path.realpath(os.fspath(path)))
    return p.with_name(p.name + ".lock")


def _key(path) -> str:
    return os.path.realpath(os.fspath(path))


_held: dict[str, "RunLock"] = {}
_held_guard = threading.Lock()


def holder_of(path, wait_s: float = 0.5) -> str:
    """Who holds (or last held) the lock of ``path``: 'pid N on host H since T'.

    The holder writes its pid just after taking the lock, so a run started
    at the same moment may read the file in between: it looks again for up
    to ``wait_s`` before saying the pid is not known."""
    import time

    deadline = time.monotonic() + wait_s
    while True:
        try:
            info = json.loads(lock_path(path).read_text())
            text = f"pid {int(info['pid'])} on host {info['host']}"
            if info.get("since"):
                text += f", since {info['since']}"
            return text
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() >= deadline:
                return "another process (its pid is not recorded yet)"
            time.sleep(0.02)


class RunLock:
    """An exclusive lock on the run file ``path``; :func:`acquire` makes one."""

    def __init__(self, path):
        self.path = Path(path)
        self.file = lock_path(path)
        self._fd = None
        self._count = 0
        #: the file system refuses locks (some network file systems): not enforced
        self.unsupported = False

    def _take(self):
        # The holder unlinks the sidecar when it releases; a descriptor opened on the
        # old inode would then "win" a lock nobody else can see: retry on the new one.
        for _ in range(50):
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise RunLocked(f"{self.path} is being written by {holder_of(self.path)}; "
                                f"wait for that run to end or choose another --out") from None
            except OSError as exc:
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                    os.close(fd)
                    raise
                # No locks on this file system: run unprotected rather than not at all.
                self.unsupported = True
                break
            try:
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:   # pragma: no cover - a lock file that keeps vanishing
            raise RunLocked(f"{self.file}: cannot take the lock (the file keeps being replaced)")
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd

    def release(self) -> None:
        with _held_guard:
            self._count -= 1
            if self._count > 0:
                return
            _held.pop(_key(self.path), None)
            fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.unlink(self.file)   # while still holding it: see _take
            except OSError:
                pass
            os.close(fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
        return False


def acquire(path) -> RunLock:
    """Take the write lock of run file ``path`` (again, if this process holds it).

    Raises :class:`RunLocked` naming the holder when another process has it,
    ``OSError`` when the sidecar cannot be created (e.g. a read-only folder)."""
    key = _key(path)
    with _held_guard:
        lock = _held.get(key)
        if lock is None:
            lock = RunLock(path)
            lock._take()
            _held[key] = lock
        lock._count += 1
        return lock



def remove_left_overs(path) -> None:
    """Remove temporary files of run file ``path`` (``.RUN.h5.new-PID`` of an
    overwrite, ``.RUN.h5.recover-PID`` of a recovery) that a killed process
    left.  Call it holding the lock: nobody else can be writing them then."""
    import glob

    p = Path(path)
    for stale in p.parent.glob(f".{glob.escape(p.name)}.*-[0-9]*"):
        if stale.name.startswith((f".{p.name}.new-", f".{p.name}.recover-")):
            try:
                stale.unlink()
            except OSError:
                pass
