"""The ideal network (the paper's assumption): every message arrives at once over the fixed graph."""

from __future__ import annotations

import numpy as np

from arms.core.abi import DELIVER, LEAD
from arms.core.contracts import BuiltNetwork, NetworkSection
from arms.core.jit import entry
from arms.core.layout import Field, Layout, Packing, part

__all__ = ["Ideal", "IdealNetwork", "ideal_network", "deliver_ideal", "PACKING"]


class IdealNetwork(NetworkSection, frozen=True, tag="ideal"):
    """``[network]`` of ``model = "ideal"``: every message, at once, over the fixed graph (no other keys)."""


PACKING = Packing(
    "ideal_network",
    doc="The ideal network (``arms/network/ideal.py``).",
    dims=("N", "K", "m"),
    ints=Layout(
        Field("nbr", "N", "K", doc="the padded in-neighbour table: agent i's slot k hears agent nbr[i, k]"),
        Field("counts", "N", doc="link slots in use per agent"),
    ),
    int_array="INP",
)
H, IF = PACKING.head, PACKING.at("INP")


@entry(DELIVER)
def deliver_ideal(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats):
    """Every message arrives at once over the fixed graph (the paper's assumption).

    The link weights, the pinning and the ages never change here: they are the loop's initial
    ones (w = a_ij, b = b_i, ages 0), so only the messages are written, on each agent's slots in
    use (the padding slots beyond them keep the first messages, with weight 0).
    """
    N, K, m = INP[H.N], INP[H.K], INP[H.m]
    nbr = part(INP, INP, IF.nbr)  # (N, K), row by row
    counts = part(INP, INP, IF.counts)
    y0, y0dot = lead_sent[LEAD.y0], lead_sent[LEAD.y0dot]
    for i in range(N):
        for s in range(counts[i]):
            j = nbr[i * K + s]
            for c in range(m):
                recv[i, s, c] = sent[j, c]
        lead[i, LEAD.y0] = y0
        lead[i, LEAD.y0dot] = y0dot


def ideal_network(graph, message_size: int) -> BuiltNetwork:
    """The ideal network over ``graph``: no delay, no loss, every sample, fixed links."""
    idx, wgt = graph.neighbours
    N, K = idx.shape
    count = (wgt > 0).sum(axis=1).astype(np.int64)
    packed = PACKING.build({"N": N, "K": K, "m": message_size}, INP={"nbr": idx, "counts": count})
    return BuiltNetwork(
        deliver_ideal,
        np.zeros(1),
        packed["INP"],
        np.zeros(1),
        idx,
        count,
        np.array(wgt),
        np.array(graph.pinning),
        model="ideal",
    )


class Ideal:
    """``network.model = "ideal"``."""

    name = "ideal"
    Params = IdealNetwork

    def build(self, graph, message_size: int, params, scn, chunk_rows: int) -> BuiltNetwork:
        return ideal_network(graph, message_size)
