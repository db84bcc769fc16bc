"""A small progress bar on standard error, shown only for runs longer than a second."""

from __future__ import annotations

import sys
import time


class Progress:
    """``Progress(total, label)``; ``update(done)``; ``close()``.

    Nothing is printed during the first second, so short runs and tests stay quiet;
    after that the bar is redrawn at most five times a second.
    """

    def __init__(
        self, total: int, label: str = "", enabled: bool = True, stream=None, delay: float = 1.0, unit: str = "steps"
    ):
        self.total, self.label, self.enabled, self.unit = max(int(total), 1), label, enabled, unit
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.delay = delay
        self._last = 0.0
        self._shown = False
        self._done = 0

    def update(self, done: int) -> None:
        self._done = done
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.t0 < self.delay or now - self._last < 0.2:
            return
        self._last = now
        self._draw(done, now)

    def _draw(self, done: int, now: float) -> None:
        frac = min(done / self.total, 1.0)
        width = 30
        fill = int(round(frac * width))
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float("inf")
        self.stream.write(
            f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}% "
            f"{done}/{self.total} {self.unit}, {eta:5.1f} s left "
        )
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            self._draw(self._done, time.perf_counter())
            self.stream.write("\n")
            self.stream.flush()
