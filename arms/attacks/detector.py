"""A detector of false broadcasts: a follower whose messages cannot come from an arm.

The test (:class:`Detector`), for every entry e of a message whose time derivative is entry d
(the controller's ``message_derivatives``: the output y and x̂₂ for the paper's controller): the
residual

    r_j(k) = (m_j,e(k) − m_j,e(k−1))/dt − (m_j,d(k) + m_j,d(k−1))/2,

how fast the broadcast output moves against the velocity the same messages claim (the
trapezoidal rule of ẏ = x₂, the first row of (49); an honest agent's residual is its observer
error and the disturbance of that row).  Its mean over a sliding ``window`` is compared with
``threshold`` from ``start`` on; an agent is flagged the first time the mean's magnitude exceeds
it.  It sees offsets that differ between the two entries (bias, ramp, noise); a replay of true
messages and the ``consistent`` attack satisfy the test by construction, and are not seen.

The detector watches what each follower broadcast (what its neighbours receive on the ideal
network); it only reports: the controllers do not use it.
"""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from arms.core.section import Section, doc

__all__ = ["DetectorSection", "Detector"]


class DetectorSection(Section, frozen=True):
    """``[detector]``: flag followers whose broadcast cannot come from an arm (off by default)."""

    enabled: Annotated[bool, doc("run the detector over the broadcast messages (metrics.json: detector)")] = False
    threshold: Annotated[
        float, doc("flag when the windowed mean residual exceeds this", "rad/s"), msgspec.Meta(gt=0)
    ] = 0.5  # honest agents of Example 2 peak at 0.23-0.36 rad/s (Fig. 4 and ring12_k3, docs/resilience.md)
    window: Annotated[float, doc("length of the sliding mean", "s"), msgspec.Meta(gt=0)] = 2.0
    start: Annotated[float, doc("no flag before this time (the observer's transient)", "s"), msgspec.Meta(ge=0)] = 4.0


class Detector:
    """The detector over a run's chunks (a sink: ``update(k0, view)`` with ``view["msg"]``)."""

    def __init__(self, section: DetectorSection, derivatives, n_agents: int, dt: float):
        self.sec, self.dt = section, dt
        self.pairs = [(e, d) for e, d in enumerate(derivatives) if d >= 0]
        self.width = max(1, int(round(section.window / dt)))
        self.N = n_agents
        self.prev = None  # the last message of the previous chunk
        self.tail = np.zeros((0, n_agents, max(len(self.pairs), 1)))  # the last width − 1 residuals
        self.flagged: dict[int, float] = {}
        self.peak = np.zeros(n_agents)  # the largest |windowed mean| after start, per agent

    def update(self, k0: int, view) -> None:
        msg = view["msg"]
        if not self.pairs or msg.shape[0] == 0:
            return
        prev = msg[:1] if self.prev is None else self.prev
        full = np.concatenate([prev, msg])
        e = [p[0] for p in self.pairs]
        d = [p[1] for p in self.pairs]
        r = (full[1:, :, e] - full[:-1, :, e]) / self.dt - 0.5 * (full[1:, :, d] + full[:-1, :, d])
        if self.prev is None:
            r[0] = 0.0  # no residual at the first sample
        self.prev = msg[-1:].copy()
        seq = np.concatenate([self.tail, r])
        first = k0 - self.tail.shape[0]  # the sample of seq[0]
        self.tail = seq[-(self.width - 1) :] if self.width > 1 else seq[:0]
        if seq.shape[0] < self.width:
            return
        c = np.cumsum(np.concatenate([np.zeros((1, *seq.shape[1:])), seq]), axis=0)
        mean = np.abs((c[self.width :] - c[: -self.width]) / self.width).max(axis=2)  # (rows, N), window ending at
        t_end = (first + self.width - 1 + np.arange(mean.shape[0])) * self.dt  # the window's last sample
        ok = t_end >= self.sec.start
        if not ok.any():
            return
        mean, t_end = mean[ok], t_end[ok]
        self.peak = np.maximum(self.peak, mean.max(axis=0))
        over = mean > self.sec.threshold
        for j in np.flatnonzero(over.any(axis=0)):
            if j not in self.flagged:
                self.flagged[int(j)] = float(t_end[np.argmax(over[:, j])])

    def result(self, normal=None) -> dict:
        return {
            "flagged": [{"agent": j + 1, "time": t} for j, t in sorted(self.flagged.items(), key=lambda x: x[1])],
            "peak_residual": self.peak.tolist(),
            "threshold": self.sec.threshold,
            "window": self.sec.window,
            "start": self.sec.start,
            "test": "windowed mean of Δy/dt − x̂₂ (trapezoidal) of each follower's broadcast",
        }
