"""Progress bars (tqdm) on standard error, shown only for work longer than a second."""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["progress_bar"]


class _Quiet:
    def update(self, done: int) -> None:
        pass

    def close(self) -> None:
        pass

    def set_postfix_str(self, text: str) -> None:
        pass


class _Bar:
    """``update(done)`` with the absolute count (tqdm counts increments)."""

    def __init__(self, total: int, label: str, unit: str, delay: float):
        self._bar = tqdm(
            total=total,
            desc=label,
            unit=unit,
            delay=delay,
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=0.2,
            unit_scale=unit == "steps",
            leave=True,
        )
        self._done = 0

    def update(self, done: int) -> None:
        if done > self._done:
            self._bar.update(done - self._done)
            self._done = done

    def set_postfix_str(self, text: str) -> None:
        self._bar.set_postfix_str(text, refresh=False)

    def close(self) -> None:
        self._bar.close()


def progress_bar(total: int, label: str = "", *, enabled: bool = True, unit: str = "steps", delay: float = 1.0):
    """A progress bar of ``total`` units (nothing is drawn during the first ``delay`` seconds)."""
    return _Bar(max(int(total), 1), label, unit, delay) if enabled else _Quiet()
