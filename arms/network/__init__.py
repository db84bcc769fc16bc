"""Network models: how the messages of the agents and of the leader reach their receivers.

Every message on a link j → i (and the leader's (y0, ẏ0) to the pinned agents) passes through
one function, the model's ``deliver`` entry point (:mod:`arms.core.abi`), once per sample:
from what every agent sent at this sample it fills, for every receiver i and each of its link
slots k, the newest message received ``recv[i, k, :]``, its age, the current link weight
``w[i, k]`` and pinning ``b[i]``, and the leader's message ``lead[i, :]``.

A network model (:class:`arms.core.contracts.NetworkModel`) declares its own ``[network]``
section (``network.model`` selects it; the rest of the table are its keys) and builds the
network of a run.  ``standard`` (:mod:`arms.network.standard`: delay, jitter, loss, ..., every
effect off by default) is the default; ``ideal`` (:mod:`arms.network.ideal`) is the paper's
assumption, every message at once over the fixed graph.  A new network model is one module and
one registry line (docs/extending.md).
"""

from __future__ import annotations

from arms.core.contracts import BuiltNetwork, NetworkSection, check_network
from arms.core.registry import Registry

from .ideal import Ideal, IdealNetwork, ideal_network
from .standard import Standard, StandardNetwork

__all__ = ["NETWORKS", "BuiltNetwork", "NetworkSection", "IdealNetwork", "StandardNetwork", "ideal_network", "STATS"]

STATS = ("sent", "arrived", "mean_age", "max_age")  # the statistics a model with statistics writes first

NETWORKS: Registry = Registry("network model", "arms.networks", check=check_network)
NETWORKS.register("standard", Standard(), builtin=True)
NETWORKS.register("ideal", Ideal(), builtin=True)
