"""Counting what preprocessing skips or flags, per (sensor, reason)."""

from __future__ import annotations

from agrinav.stream import PreprocessReport


class Tally:
    """Mutable counts while a stream is built; :meth:`report` freezes them."""

    def __init__(self) -> None:
        self.counts: dict[tuple[str, str], int] = {}

    def add(self, sensor: str, reason: str, n: int = 1) -> None:
        """Count ``n`` items of ``sensor`` for ``reason`` (zero counts are not recorded)."""
        n = int(n)
        if n > 0:
            self.counts[(sensor, reason)] = self.counts.get((sensor, reason), 0) + n

    def note(self, sensor: str, reason: str) -> None:
        """A once-per-run remark (counted as 1 and never doubled)."""
        self.counts[(sensor, reason)] = 1

    def report(self) -> PreprocessReport:
        return PreprocessReport(dict(self.counts))
