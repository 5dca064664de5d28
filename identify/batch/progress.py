"""The progress line: runs done, failed, remaining and the rate."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, *, skipped: int = 0, stream=None, every_s: float = 2.0):
        self.total, self.skipped = total, skipped
        self.done = self.failed = 0
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.every_s = every_s
        self._last = -1e9
        self._last_line = None
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    @property
    def remaining(self) -> int:
        return self.total - self.done - self.failed

    def rate_per_min(self) -> float:
        dt = time.perf_counter() - self.t0
        n = self.done + self.failed
        return 60.0 * n / dt if dt > 0 and n else 0.0

    def line(self) -> str:
        width = 24
        frac = (self.done + self.failed) / self.total if self.total else 1.0
        bar = "#" * int(round(width * frac))
        rate = self.rate_per_min()
        eta = f", ~{self.remaining / rate:.1f} min left" if rate and self.remaining else ""
        skip = f", {self.skipped} skipped (--resume)" if self.skipped else ""
        return (f"[{bar:<{width}}] {self.done} done, {self.failed} failed, {self.remaining} remaining"
                f" of {self.total}{skip}; {rate:.1f} runs/min{eta}")

    def update(self, ok: bool):
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self.show()

    def show(self, force=False):
        now = time.perf_counter()
        if self._last_line == self.line().split(";")[0]:
            return  # nothing new since the last report
        if not force and self.remaining and now - self._last < self.every_s:
            return
        self._last_line = self.line().split(";")[0]
        self._last = now
        # On a terminal one line redrawn; in a log one line per report.
        end = "" if self.tty and self.remaining else "\n"
        prefix = "\r" if self.tty else ""
        print(prefix + self.line(), end=end, file=self.stream, flush=True)
