"""Progress bars (tqdm) on standard error, shown only for work longer than a second."""

from __future__ import annotations

import sys
import threading
import time

from tqdm import tqdm

__all__ = ["progress_bar", "CompileNotice"]


class _Quiet:
    def update(self, done: int) -> None:
        pass

    def close(self) -> None:
        pass

    def set_postfix_str(self, text: str) -> None:
        pass


class _Bar:
    """``update(done)`` with the absolute count (tqdm counts increments)."""

    def __init__(self, total: int, label: str, unit: str, delay: float, initial: int = 0):
        self._bar = tqdm(
            total=total,
            initial=initial,
            desc=label,
            unit=unit,
            delay=delay,
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=0.2,
            unit_scale=unit == "steps",
            leave=True,
        )
        self._done = initial

    def update(self, done: int) -> None:
        if done > self._done:
            self._bar.update(done - self._done)
            self._done = done

    def set_postfix_str(self, text: str) -> None:
        self._bar.set_postfix_str(text, refresh=False)

    def close(self) -> None:
        self._bar.close()


def progress_bar(
    total: int, label: str = "", *, enabled: bool = True, unit: str = "steps", delay: float = 1.0, initial: int = 0
):
    """A progress bar of ``total`` units (nothing is drawn during the first ``delay`` seconds); its rate and
    time left count from its start, with ``initial`` units already done."""
    return _Bar(max(int(total), 1), label, unit, delay, int(initial)) if enabled else _Quiet()


class CompileNotice:
    """One line on standard error when a run's first chunk takes longer than ``after`` seconds (numba
    compiling the closed loop for this machine, once: the next runs load it from the cache), and
    how long it took when it is done.  ``enabled`` False: silent."""

    def __init__(self, enabled: bool, after: float = 2.0, file=None):
        self._t0 = time.perf_counter()
        self._said = False
        self._lock = threading.Lock()
        self._file = file or sys.stderr
        self._timer = threading.Timer(after, self._say) if enabled else None
        if self._timer is not None:
            self._timer.daemon = True
            self._timer.start()

    def _say(self) -> None:
        with self._lock:
            self._said = True
            print("arms: compiling the closed loop for this machine (the first run only: it is cached) ...",
                  file=self._file, flush=True)  # fmt: skip

    def done(self) -> float | None:
        """The first chunk is done: the seconds it took if the notice was shown, else None."""
        if self._timer is None:
            return None
        self._timer.cancel()
        with self._lock:
            said, self._said = self._said, False
            self._timer = None
        if said:
            took = time.perf_counter() - self._t0
            print(f"arms: compiled in {took:.0f} s", file=self._file, flush=True)
            return took
        return None
