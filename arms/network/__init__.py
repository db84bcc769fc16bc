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
from typing import Annotated, Any

import msgspec
import numpy as np

from controllers._jit import JIT_DISABLED, entry
from controllers.abi import DELIVER, Registry
from controllers.section import FieldError, Section, doc

__all__ = ["NETWORKS", "BuiltNetwork", "NetworkSection", "ideal"]


class NetworkSection(Section, frozen=True):
    """``[network]``: how messages travel (every effect off by default: the paper's ideal network)."""

    model: Annotated[str, doc("network model: standard (the effects below), ideal, or a registered one")] = "standard"
    delay: Annotated[
        float, doc("constant transport delay on every link (rounded up to whole samples)", "s"), msgspec.Meta(ge=0)
    ] = 0.0
    jitter: Annotated[
        float,
        doc("extra delay per message, uniform on [0, jitter], rounded up to whole samples; may reorder", "s"),
        msgspec.Meta(ge=0),
    ] = 0.0
    loss: Annotated[float, doc("long-run fraction of messages lost"), msgspec.Meta(ge=0, le=1)] = 0.0
    loss_burst: Annotated[
        float | None,
        doc(
            "mean length of a run of consecutive losses [messages]; unset = "
            "independent drops, set = a Gilbert–Elliott channel"
        ),
    ] = None
    quantization: Annotated[
        float, doc("step of a uniform quantizer on each transmitted value (0 = off)"), msgspec.Meta(ge=0)
    ] = 0.0
    period: Annotated[
        float, doc("broadcast period, a multiple of simulation.dt (0 = every sample)", "s"), msgspec.Meta(ge=0)
    ] = 0.0
    leader: Annotated[bool, doc("the leader's (y0, ẏ0) to the pinned agents go through the network too")] = True
    schedule: Annotated[
        str,
        doc(
            "switching topology: a TOML file of switches = [[t_start, graph file], ...] (optional repeat = period [s])"
        ),
    ] = ""
    link_mtbf: Annotated[
        float, doc("random link failures: mean time between failures of each link (0 = none)", "s"), msgspec.Meta(ge=0)
    ] = 0.0
    link_mttr: Annotated[float, doc("random link failures: mean time to repair", "s"), msgspec.Meta(ge=0)] = 0.0
    trace: Annotated[
        str, doc("a recorded trace to replay: CSV t_send,from,to,delay (delay in s or 'lost'; 0 = the leader)")
    ] = ""

    def check(self) -> None:
        if self.loss_burst is not None:
            if self.loss >= 1.0:
                raise FieldError(
                    ("loss_burst", "loss"),
                    "loss = 1 loses every message, which no Gilbert–Elliott channel with a finite mean burst "
                    "does: leave loss_burst unset",
                )
            low = max(1.0, self.loss / (1.0 - self.loss))
            if self.loss_burst < low:
                raise FieldError(
                    ("loss_burst", "loss"),
                    f"no Gilbert–Elliott channel has mean loss {self.loss} with "
                    f"mean burst {self.loss_burst}: the burst must be >= max(1, loss/(1 - loss)) = "
                    f"{low:.4g}",
                )
        if (self.link_mtbf > 0) != (self.link_mttr > 0):
            raise FieldError(("link_mtbf", "link_mttr"), "random link failures need both > 0 (or both 0)")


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
    """Every message arrives at once over the fixed graph (the paper's assumption).

    The link weights, the pinning and the ages never change here: they are the loop's initial
    ones (w = a_ij, b = b_i, ages 0), so only the messages are written, on each agent's slots in
    use (the padding slots beyond them keep the first messages, with weight 0).
    """
    N, K, m = INP[0], INP[1], INP[2]
    y0, y0dot = lead_sent[0], lead_sent[1]
    o_count = 3 + N * K
    for i in range(N):
        for s in range(INP[o_count + i]):
            j = INP[3 + i * K + s]
            for c in range(m):
                recv[i, s, c] = sent[j, c]
        lead[i, 0] = y0
        lead[i, 1] = y0dot


def ideal(graph, message_size: int, section=None, scn=None, chunk_rows: int = 0) -> BuiltNetwork:
    """The ideal network over ``graph``: no delay, no loss, every sample, fixed links."""
    idx, wgt = graph.neighbours
    N, K = idx.shape
    count = (wgt > 0).sum(axis=1).astype(np.int64)
    INP = np.concatenate([[N, K, message_size], idx.ravel(), count]).astype(np.int64)
    NP = np.concatenate([wgt.ravel(), graph.pinning]).astype(float)
    return BuiltNetwork(deliver_ideal, NP, INP, np.zeros(1), idx, count, np.array(wgt), np.array(graph.pinning))


def _standard():
    from .standard import standard

    return standard


NETWORKS: Registry = Registry("network model", "arms.networks")
NETWORKS.register("standard", lazy=_standard, builtin=True)
NETWORKS.register("ideal", ideal, builtin=True)
