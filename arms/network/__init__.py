"""Network models: how the messages of the agents and of the leader reach their receivers.

Every message on a link j → i (and the leader's (y0, ẏ0) to the pinned agents) passes through
one function, the model's ``deliver`` entry point (:mod:`controllers.abi`), once per sample:
from what every agent sent at this sample it fills, for every receiver i and each of its link
slots k, the newest message received ``recv[i, k, :]``, its age, the current link weight
``w[i, k]`` and pinning ``b[i]``, and the leader's message ``lead[i, :]``.

``ideal`` (the paper's assumption, the default) delivers every message at once over the fixed
graph.  A new network model is one module and one registry line (docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers._jit import JIT_DISABLED, entry
from controllers.abi import DELIVER, Registry

__all__ = ["NETWORKS", "BuiltNetwork", "ideal"]


@dataclass
class BuiltNetwork:
    """A network model built for one run.

    deliver : its entry point; NP, INP, NS : packed parameters and state.
    nbr_index, nbr_count : (N, K) the padded in-neighbour table every controller's link slots
        follow (over the union of all graphs the network may switch between), (N,) the slots in
        use per agent.
    weights, pinning : (N, K) a_ij and (N,) b_i at t = 0.
    refill : ``refill(k0, rows)`` called before each chunk of ``rows`` samples from sample k0
        (draws the chunk's random numbers into NS), or None.
    stats_size : length of the per-sample statistics vector the model writes.
    summary : ``summary(stats_rows) -> dict`` of metrics from the recorded statistics, or None.
    """

    deliver: Any
    NP: np.ndarray
    INP: np.ndarray
    NS: np.ndarray
    nbr_index: np.ndarray
    nbr_count: np.ndarray
    weights: np.ndarray
    pinning: np.ndarray
    refill: Any = None
    stats_size: int = 1
    summary: Any = None
    info: dict = field(default_factory=dict)

    @property
    def compiled_deliver(self):
        return self.deliver if JIT_DISABLED else self.deliver.compiled


@entry(DELIVER)
def deliver_ideal(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats):
    """Every message arrives at once over the fixed graph (the paper's assumption)."""
    N, K, m = INP[0], INP[1], INP[2]
    for i in range(N):
        for s in range(K):
            j = INP[3 + i * K + s]
            for c in range(m):
                recv[i, s, c] = sent[j, c]
            age[i, s] = 0.0
            w[i, s] = NP[i * K + s]
        b[i] = NP[N * K + i]
        lead[i, 0] = lead_sent[0]
        lead[i, 1] = lead_sent[1]
        lead[i, 2] = 0.0


def ideal(graph, message_size: int, **_: Any) -> BuiltNetwork:
    """The ideal network over ``graph``: no delay, no loss, every sample, fixed links."""
    idx, wgt = graph.neighbours
    N, K = idx.shape
    count = (wgt > 0).sum(axis=1).astype(np.int64)
    INP = np.concatenate([[N, K, message_size], idx.ravel()]).astype(np.int64)
    NP = np.concatenate([wgt.ravel(), graph.pinning]).astype(float)
    return BuiltNetwork(deliver_ideal, NP, INP, np.zeros(1), idx, count, np.array(wgt), np.array(graph.pinning))


NETWORKS: Registry = Registry("network model", "arms.networks")
NETWORKS.register("ideal", ideal, builtin=True)
