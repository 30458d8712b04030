"""The kernels' compile progress on the console: one line (redrawn on a terminal) or, on a
server's console, a line at every tenth; silent for a verified cache."""

from __future__ import annotations

import sys
import time
from typing import IO

__all__ = ["ProgressLine"]


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr is not None and sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class ProgressLine:
    """Compile progress on a stream (stderr), silent for a verified cache.

    One line by default: redrawn on a terminal; elsewhere written once and completed with the
    time taken. ``lines=True`` (a server's console, where other log lines interleave): a line at
    the start, at every tenth and at least every 10 s, each naming ``url`` if given.
    """

    def __init__(
        self, stream: IO[str] | None = None, *, enabled: bool = True, lines: bool = False, url: str | None = None
    ):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.lines = lines
        self.url = url
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0: float | None = None
        self.last = 0.0
        self.tenth = -1
        self.width = 0

    def __call__(self, done: int, total: int, detail: str) -> None:
        if not self.enabled or detail == "ready":
            return
        now = time.monotonic()
        first = self.t0 is None
        if self.t0 is None:
            self.t0 = now
        if self.lines:
            tenth = 10 * done // max(total, 1)
            if first or tenth > self.tenth or now - self.last >= 10:
                self.tenth = max(self.tenth, tenth)
                self.last = now
                where = f" (progress at {self.url})" if first and self.url else ""
                self.stream.write(f"csfilter: {detail}{where}\n")
                self.stream.flush()
        elif self.tty:
            if first or now - self.last > 0.1 or done >= total:
                self.last = now
                bar = "#" * (24 * done // max(total, 1))
                text = f"csfilter: {detail} [{bar:<24}] {now - self.t0:3.0f} s"
                self.stream.write("\r" + text + " " * max(0, self.width - len(text)))
                self.width = len(text)
                self.stream.flush()
        elif first:
            self.stream.write("csfilter: compiling the filter kernels (first start; cached for later runs) ...")
            self.stream.flush()

    def finish(self) -> None:
        """End the progress output (if any was written)."""
        if self.t0 is None or not self.enabled:
            return
        took = time.monotonic() - self.t0
        if self.lines:
            self.stream.write(f"csfilter: compiled the filter kernels in {took:.0f} s (cached for later starts)\n")
        elif self.tty:
            text = f"csfilter: compiled the filter kernels in {took:.0f} s (cached for later runs)"
            self.stream.write("\r" + text + " " * max(0, self.width - len(text)) + "\n")
        else:
            self.stream.write(f" done in {took:.0f} s\n")
        self.stream.flush()
        self.t0 = None
