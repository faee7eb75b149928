"""CLI habits shared by every command: progress bar, one-line summaries, exit codes.

Exit codes: 0 success, 1 failed (an estimator or job failed), 2 bad usage or input.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class Progress:
    """A progress bar on stderr, drawn only on a terminal and when not quiet.

    Work shorter than ``delay_s`` never draws anything.
    """

    def __init__(self, total: float, label: str, quiet: bool = False, delay_s: float = 2.0,
                 stream=None) -> None:
        self.total = max(float(total), 1e-12)
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = (not quiet) and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.delay_s = delay_s
        self._t0 = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._t0 < self.delay_s or now - self._last < 0.2:
            return
        self._last = now
        frac = min(max(done / self.total, 0.0), 1.0)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        self.stream.write(f"\r{self.label} [{bar}] {100 * frac:5.1f}%")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\r" + " " * (len(self.label) + 42) + "\r")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def track(items: Iterable[T], total: int, label: str, quiet: bool = False) -> Iterator[T]:
    """Iterate ``items`` with a progress bar."""
    with Progress(total, label, quiet) as p:
        for i, x in enumerate(items):
            yield x
            p.update(i + 1)


def summary(line: str) -> None:
    """The one-line summary a command prints at the end (stdout)."""
    print(line, flush=True)


def warn(line: str) -> None:
    """A note on stderr (counts of skipped records and the like)."""
    print(line, file=sys.stderr, flush=True)
