"""What the figures draw of a run: the min and max of each signal over equal spans of time.

An :class:`Envelopes` holds, for ``buckets`` equal spans of a run of ``K`` samples, the minimum
and maximum of each drawn signal over every sample of the span (per agent, or over agents), so
every extreme of the loop is drawn whatever is stored, at a cost of buckets × N per signal.  The
loop takes them as it runs (:class:`arms.metrics.LoopEnvelopes`, compiled kernels); this module is
the plain data, which the output process reads without importing numba.

Signals: ``y``, ``e`` (y_i − y0), ``u``, ``v``, ``obs1``.. (x_{i,k} − x̂_{i,k}, with an observer),
per agent; ``y0`` and ``rms_e`` (the RMS of e over agents), over agents.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Envelopes", "ENVELOPE_BUCKETS", "PER_AGENT", "OVER_AGENTS"]

ENVELOPE_BUCKETS = 750  # per run: the figures draw the min and the max of each, 1500 points per curve
PER_AGENT = ("y", "e", "u", "v")  # then obs1.. (one per state component), per agent
OVER_AGENTS = ("y0", "rms_e")


def signal_names(n_obs: int) -> tuple[list[str], list[str]]:
    """(per-agent names, over-agent names) of the envelopes of a run with ``n_obs`` observer errors."""
    return [*PER_AGENT, *(f"obs{k + 1}" for k in range(n_obs))], list(OVER_AGENTS)


class Envelopes:
    """The min and max of each drawn signal over ``buckets`` equal spans of a run (see the module).

    edges : (B + 1,) the first sample of each bucket, then K.  lo, hi : name -> (B, N) or (B, 1).
    reached : the buckets the run has touched so far.
    """

    def __init__(self, n_samples: int, dt: float, estimate: str | None, order: int, buckets: int = ENVELOPE_BUCKETS):
        self.K, self.dt, self.estimate, self.order = int(n_samples), float(dt), estimate, int(order)
        B = max(1, min(int(buckets), self.K))
        self.edges = np.linspace(0, self.K, B + 1).astype(np.int64)
        self.lo: dict[str, np.ndarray] = {}
        self.hi: dict[str, np.ndarray] = {}
        self.reached = 0

    @property
    def time(self) -> np.ndarray:
        """(B,) the middle of each bucket reached [s]."""
        e = self.edges[: self.reached + 1]
        return 0.5 * (e[:-1] + np.minimum(e[1:], self.K) - 1) * self.dt

    def get(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi), each (B, N) (or (B, 1)), over the buckets reached."""
        return self.lo[name][: self.reached], self.hi[name][: self.reached]

    def line(self, name: str, agent: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) to draw: each bucket's min then its max, (2B,) or (2B, N)."""
        lo, hi = self.get(name)
        if agent is not None:
            lo, hi = lo[:, agent], hi[:, agent]
        yy = np.empty((2 * lo.shape[0], *lo.shape[1:]))
        yy[0::2], yy[1::2] = lo, hi
        return np.repeat(self.time, 2), yy

    def compact(self) -> Envelopes:
        """A copy holding the buckets reached only, in float32 (what is sent to the output process)."""
        out = Envelopes.__new__(Envelopes)
        out.K, out.dt, out.estimate, out.order = self.K, self.dt, self.estimate, self.order
        out.edges = self.edges[: self.reached + 1].copy()
        out.reached = self.reached
        out.lo = {k: v[: self.reached].astype(np.float32) for k, v in self.lo.items()}
        out.hi = {k: v[: self.reached].astype(np.float32) for k, v in self.hi.items()}
        return out
