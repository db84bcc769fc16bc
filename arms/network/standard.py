"""The standard network model: delay, jitter, loss (independent or bursty), quantization, a slower
broadcast, switching topologies, random link failures, and replayed traces.

Every message on a link j → i (and, with ``network.leader``, the leader's (y0, ẏ0) to each pinned
agent) is a packet: sent at a broadcast sample (every ``network.period``), each value quantized by
the sender, lost or not (an independent draw with probability ``loss``, or a two-state
Gilbert–Elliott chain with that mean loss and mean burst length ``loss_burst``), and delivered
after ``delay`` plus a uniform draw on [0, ``jitter``] (so packets may arrive out of order).  A
receiver keeps, on each link, the newest packet by send time among those that have arrived, and
knows its age.  The first packet (t = 0) reaches every receiver.

A link that is *down* (by the switching schedule, or a random failure of its two-state Markov
chain) is absent from the graph: its weight a_ij (or b_i) is 0 until it is up again, and its
newest packet stays held.  A lost packet, by contrast, leaves the link in the graph with its older
value.  Link slots follow the padded in-neighbour table of the union of every graph of the run
(so Φ_{i,1} keeps one layout); the leader's link of agent i is its own link, not a slot.

Random numbers come from ``default_rng([seed, 2])``: for each sample, one uniform draw per link
for the losses, then one per link for the jitter (drawn a chunk at a time, in sample order, so
the chunking of the loop never changes them); the failure chains from ``default_rng([seed, 3])``
at the start.  A run is therefore the same in any process and for any chunk size.
"""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from arms.core.abi import DELIVER, LEAD
from arms.core.contracts import BuiltNetwork, NetworkSection
from arms.core.errors import ScenarioError
from arms.core.jit import entry, law, shaped
from arms.core.layout import Field, Layout, Packing, item, part
from arms.core.section import FieldError, doc
from controllers.graph import Graph, GraphError

from .ideal import ideal_network

__all__ = [
    "Standard",
    "StandardNetwork",
    "read_schedule",
    "read_trace",
    "Schedule",
    "PACKING",
    "LOSS_NONE",
    "LOSS_BERNOULLI",
    "LOSS_GILBERT",
]

LOSS_NONE, LOSS_BERNOULLI, LOSS_GILBERT = 0, 1, 2
TRIGGER_NONE, TRIGGER_FIXED, TRIGGER_RELATIVE, TRIGGER_SWITCHING = 0, 1, 2, 3
TRIGGERS = {"none": TRIGGER_NONE, "fixed": TRIGGER_FIXED, "relative": TRIGGER_RELATIVE, "switching": TRIGGER_SWITCHING}
SCHEDULE_HELP = "a TOML file: switches = [[t_start, graph file], ...] (optional repeat = period [s])"


class StandardNetwork(NetworkSection, frozen=True, tag="standard"):
    """``[network]`` of ``model = "standard"`` (the default): how messages travel, every effect off by
    default (the paper's ideal network)."""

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
    trigger: Annotated[
        Literal["none", "fixed", "relative", "switching"],
        doc(
            "event-triggered sending of the followers' messages (the leader's are periodic): none (every broadcast), "
            "fixed (when ‖m_i − m_i,sent‖ > trigger_threshold), relative (> trigger_sigma·‖m_i‖ + trigger_floor), "
            "switching (relative while ‖m_i‖ < trigger_switch, fixed above); m_i the message vector"
        ),
    ] = "none"
    trigger_threshold: Annotated[float, doc("fixed trigger: the threshold on ‖m_i − m_i,sent‖"), msgspec.Meta(ge=0)] = (
        0.0
    )
    trigger_sigma: Annotated[float, doc("relative trigger: the fraction of ‖m_i‖"), msgspec.Meta(ge=0)] = 0.0
    trigger_floor: Annotated[float, doc("relative trigger: the floor added to it"), msgspec.Meta(ge=0)] = 0.0
    trigger_switch: Annotated[
        float, doc("switching trigger: ‖m_i‖ at which it changes from relative to fixed"), msgspec.Meta(ge=0)
    ] = 0.0
    trigger_min_interval: Annotated[
        float,
        doc("least time between two events of an agent (rounded up to whole broadcasts; at least one sample)", "s"),
        msgspec.Meta(ge=0),
    ] = 0.0
    trigger_max_interval: Annotated[
        float,
        doc("heartbeat: an agent silent this long sends anyway, so a silent agent is told from a lost one (0 = none)",
            "s"),
        msgspec.Meta(ge=0),
    ] = 0.0  # fmt: skip
    trigger_reference: Annotated[
        Literal["sent", "predicted"],
        doc(
            "what the deviation is measured from: the last message sent, or what the receivers predict from it "
            "(needs predictor = linear)"
        ),
    ] = "sent"
    predictor: Annotated[
        Literal["none", "linear"],
        doc(
            "receiver side: each held message as it is (none), or extrapolated by its age with the message's own "
            "derivative entries (linear: y_j + age·x̂_{j,2}, x̂_{j,k} + age·x̂_{j,k+1}, y0 + age·ẏ0)"
        ),
    ] = "none"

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
        if self.trigger in ("fixed", "switching") and not self.trigger_threshold > 0:
            raise FieldError(
                ("trigger", "trigger_threshold"), f"trigger = {self.trigger!r} needs trigger_threshold > 0"
            )
        if self.trigger in ("relative", "switching") and not (self.trigger_sigma > 0 or self.trigger_floor > 0):
            raise FieldError(
                ("trigger", "trigger_sigma", "trigger_floor"),
                f"trigger = {self.trigger!r} needs trigger_sigma > 0 or trigger_floor > 0",
            )
        if self.trigger == "switching" and not self.trigger_switch > 0:
            raise FieldError(("trigger", "trigger_switch"), "trigger = 'switching' needs trigger_switch > 0")
        if self.trigger_max_interval and self.trigger_max_interval < self.trigger_min_interval:
            raise FieldError(
                ("trigger_max_interval", "trigger_min_interval"),
                "the heartbeat must not be shorter than the least interval",
            )
        if self.trigger_reference == "predicted" and self.predictor != "linear":
            raise FieldError(
                ("trigger_reference", "predictor"), "trigger_reference = 'predicted' needs predictor = 'linear'"
            )

    def effects_off(self, dt: float) -> bool:
        """True when the section asks for no effect at all: the run is then the ideal network's, bit for bit."""
        return (
            self.delay == 0
            and self.jitter == 0
            and self.loss == 0
            and self.quantization == 0
            and int(round(self.period / dt)) <= 1
            and not self.schedule
            and not (self.link_mtbf > 0 and self.link_mttr > 0)
            and not self.trace
            and self.trigger == "none"
        )


PACKING = Packing(
    "standard_network",
    doc="The standard network model (``arms/network/standard.py``).  Links: every follower link j → i of the "
    "union of the run's graphs, then the leader's link to each pinned agent.",
    dims=("N", "K", "m", "M", "L", "nseg", "ntr", "nfail", "cap", "C", "Lstat", "Nstat"),
    header=(
        Field("period_samples", doc="broadcast every this many samples (``network.period``)"),
        Field("loss_mode", doc="LOSS_NONE, LOSS_BERNOULLI or LOSS_GILBERT"),
        Field("leader", doc="1: the leader's messages go through the network (``network.leader``)"),
        Field("delay_samples", doc="``network.delay`` in whole samples"),
        Field("jitter_on", doc="1: ``network.jitter`` > 0"),
        Field("trace_on", doc="1: a trace is replayed (``network.trace``)"),
        Field("failures_on", doc="1: random link failures (``network.link_mtbf``, ``link_mttr``)"),
        Field("repeat", doc="the switching schedule repeats every this many samples (0: it does not)"),
        Field("predict", doc="1: the linear predictor (``network.predictor``)"),
        Field("trigger_mode", doc="TRIGGER_NONE, TRIGGER_FIXED, TRIGGER_RELATIVE or TRIGGER_SWITCHING"),
        Field("trigger_min", doc="least broadcasts between two events of an agent"),
        Field("trigger_max", doc="the heartbeat in samples (0: none)"),
        Field("trigger_predicted", doc="1: the deviation from what the receivers predict"),
    ),
    arrays={
        "NP": Layout(
            Field("dt", doc="sample time [s]"),
            Field("quantization", doc="quantizer step"),
            Field("loss", doc="mean loss"),
            Field("jitter", doc="jitter [s]"),
            Field("seg_w", "nseg", "L", doc="each link's weight in each graph of the schedule"),
            Field("p_gb", doc="Gilbert–Elliott: P(good → bad) per packet"),
            Field("p_bg", doc="Gilbert–Elliott: P(bad → good) per packet"),
            Field("trigger_threshold"),
            Field("trigger_sigma"),
            Field("trigger_floor"),
            Field("trigger_switch"),
        ),
        "NS": Layout(
            Field("held_k", "L", doc="send sample of the packet each link holds"),
            Field("ge_bad", "L", doc="Gilbert–Elliott state (1: bad)"),
            Field("trace_ptr", "L", doc="each link's row of the trace in force"),
            Field("fail_ptr", "L", doc="each link's position in its failure toggles"),
            Field("up", "L", doc="1 while the link is up"),
            Field("link_sent", "L", doc="packets sent so far"),
            Field("link_arrived", "L", doc="packets arrived so far"),
            Field("ring_arrive", "L", "cap", doc="packets in flight: arrival sample (−1: free place)"),
            Field("ring_sent", "L", "cap", doc="packets in flight: send sample"),
            Field("ring_value", "L", "cap", "M", doc="packets in flight: the values"),
            Field("held", "L", "M", doc="the packet each link holds"),
            Field("last_sent", "N", "M", doc="each follower's last message sent (the event trigger's reference)"),
            Field("last_event", "N", doc="the sample of each follower's last event"),
            Field("send_now", "N", doc="1: the follower sends at this sample"),
            Field("chunk_rows", doc="rows of the chunk whose draws are below"),
            Field("chunk_k0", doc="its first sample"),
            Field("draw_loss", "C", "L", doc="the chunk's uniform draws for the losses, per sample and link"),
            Field("draw_jitter", "C", "L", doc="the chunk's uniform draws for the jitter"),
            default=0.0,
        ),
        "stats": Layout(
            Field("sent", doc="packets sent at this sample"),
            Field("arrived", doc="packets arrived at this sample"),
            Field("mean_age", doc="mean age of the newest packet over the links [s]"),
            Field("max_age", doc="its maximum [s]"),
            Field("link_age", "Lstat", doc="per link: the age of its newest packet [s]"),
            Field("link_weight", "Lstat", doc="per link: its weight now (0 while it is down)"),
            Field("link_sent", "Lstat", doc="per link: packets sent so far"),
            Field("link_arrived", "Lstat", doc="per link: packets arrived so far"),
            Field("events", doc="followers that sent at this sample"),
            Field("agent_sent", "Nstat", doc="per follower: 1 if it sent at this sample"),
            doc="the statistics of each sample (the chunk's ``net`` rows), per link when L <= 400",
            allocate=False,
        ),
    },
    ints=Layout(
        Field("src", "L", doc="each link's sender (N: the leader)"),
        Field("dst", "L", doc="its receiver"),
        Field("slot", "L", doc="its slot at the receiver (−1: the leader's link)"),
        Field("seg_start", "nseg", doc="first sample of each graph of the schedule"),
        Field("toff", "L + 1", doc="each link's first row of the trace"),
        Field("trace_k", "ntr", doc="trace: send sample of each row"),
        Field("trace_d", "ntr", doc="trace: delay in samples (−1: lost)"),
        Field("foff", "L + 1", doc="each link's first failure toggle"),
        Field("fail_k", "nfail", doc="the samples at which each link goes down, up, down, ..."),
        Field("deriv", "M", doc="per message entry, the entry holding its derivative (−1: none), for the predictor"),
    ),
    int_array="INP",
)
H, NF, SF, TF, IF = PACKING.head, PACKING.at("NP"), PACKING.at("NS"), PACKING.at("stats"), PACKING.at("INP")


@law
def quantize(v, q):
    """A uniform mid-tread quantizer of step q (q = 0: the value itself)."""
    return q * math.floor(v / q + 0.5) if q > 0.0 else v


@law(inline="always")
def predicted(values, c, d, age):
    """Entry c of a message ``values`` as the linear predictor sees it ``age`` seconds after it was sent:
    extrapolated by entry d, its derivative (d < 0: none, the entry itself)."""
    return values[c] + age * values[d] if d >= 0 else values[c]


@law
def _events(NP, INP, NS, k, sent, dt, send_now):
    """At a broadcast sample k: ``send_now[j]`` = 1 for each follower j that sends, the count returned.

    Without a trigger every follower sends.  With one, j sends when at least ``t_min`` broadcasts have
    passed since its last event and its message m_j deviates from the reference (its last message
    sent, or what the receivers predict from it) by more than the trigger's threshold
    (``network.trigger``), or when it has been silent ``t_max`` samples (the heartbeat).  At k = 0
    every follower sends (the first message reaches everyone).
    """
    N, m = INP[H.N], INP[H.m]
    trig, t_min, t_max = INP[H.trigger_mode], INP[H.trigger_min], INP[H.trigger_max]
    last_sent = shaped(part(NS, INP, SF.last_sent), (N, INP[H.M]))
    last_event = part(NS, INP, SF.last_event)
    deriv = part(INP, INP, IF.deriv)
    thr = item(NP, INP, NF.trigger_threshold)
    sigma, floor, switch = (
        item(NP, INP, NF.trigger_sigma),
        item(NP, INP, NF.trigger_floor),
        item(NP, INP, NF.trigger_switch),
    )
    period = INP[H.period_samples]
    from_prediction = INP[H.trigger_predicted] == 1
    count = 0.0
    for j in range(N):
        fire = True
        if trig != TRIGGER_NONE and k > 0:
            since = k - last_event[j]
            dev2, mag2 = 0.0, 0.0
            age = since * dt
            for c in range(m):
                ref = predicted(last_sent[j], c, deriv[c] if from_prediction else -1, age)
                dev2 += (sent[j, c] - ref) ** 2
                mag2 += sent[j, c] ** 2
            dev, mag = math.sqrt(dev2), math.sqrt(mag2)
            if trig == TRIGGER_FIXED or (trig == TRIGGER_SWITCHING and mag >= switch):
                bound = thr
            else:
                bound = sigma * mag + floor
            fire = since >= t_min * period and (dev > bound or (t_max > 0 and since >= t_max))
        if fire:
            send_now[j] = 1.0
            last_event[j] = k
            for c in range(m):
                last_sent[j, c] = sent[j, c]
            count += 1.0
        else:
            send_now[j] = 0.0
    return count


@entry(DELIVER)
def deliver_standard(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats):
    """One sample of the standard network model (see the module docstring)."""
    N, m, M, L, cap, nseg = INP[H.N], INP[H.m], INP[H.M], INP[H.L], INP[H.cap], INP[H.nseg]
    period, loss_mode, repeat = INP[H.period_samples], INP[H.loss_mode], INP[H.repeat]
    leader_net, delay0, predict = INP[H.leader] == 1, INP[H.delay_samples], INP[H.predict] == 1
    jitter_on, trace_on, fail_on = INP[H.jitter_on] == 1, INP[H.trace_on] == 1, INP[H.failures_on] == 1
    dt, qstep = item(NP, INP, NF.dt), item(NP, INP, NF.quantization)
    loss, jitter_s = item(NP, INP, NF.loss), item(NP, INP, NF.jitter)
    p_gb, p_bg = item(NP, INP, NF.p_gb), item(NP, INP, NF.p_bg)  # Gilbert–Elliott: good -> bad, bad -> good
    seg_w = shaped(part(NP, INP, NF.seg_w), (nseg, L))
    src, dst, slot = part(INP, INP, IF.src), part(INP, INP, IF.dst), part(INP, INP, IF.slot)
    seg_start, toff, foff = part(INP, INP, IF.seg_start), part(INP, INP, IF.toff), part(INP, INP, IF.foff)
    trace_k, trace_d, fail_k = part(INP, INP, IF.trace_k), part(INP, INP, IF.trace_d), part(INP, INP, IF.fail_k)
    deriv = part(INP, INP, IF.deriv)
    held_k, ge_bad, up_now = part(NS, INP, SF.held_k), part(NS, INP, SF.ge_bad), part(NS, INP, SF.up)
    trace_ptr, fail_ptr = part(NS, INP, SF.trace_ptr), part(NS, INP, SF.fail_ptr)
    n_link_sent, n_link_arrived = part(NS, INP, SF.link_sent), part(NS, INP, SF.link_arrived)
    ring_arrive = shaped(part(NS, INP, SF.ring_arrive), (L, cap))
    ring_sent = shaped(part(NS, INP, SF.ring_sent), (L, cap))
    ring_value = shaped(part(NS, INP, SF.ring_value), (L, cap, M))
    held = shaped(part(NS, INP, SF.held), (L, M))
    C = INP[H.C]
    draw_loss = shaped(part(NS, INP, SF.draw_loss), (C, L))
    draw_jitter = shaped(part(NS, INP, SF.draw_jitter), (C, L))
    j = k - int(item(NS, INP, SF.chunk_k0))  # this sample's row of the chunk's draws
    kk = k % repeat if repeat > 0 else k
    seg = 0
    for s in range(nseg):  # the topology of this sample
        if seg_start[s] <= kk:
            seg = s
    broadcast = (k % period) == 0
    send_now = part(NS, INP, SF.send_now)
    n_events = 0.0
    if broadcast:  # which followers send now: every one, or those whose event trigger fires
        n_events = _events(NP, INP, NS, k, sent, dt, send_now)
    per_agent = INP[H.Nstat] > 0
    agent_sent = part(stats, INP, TF.agent_sent)
    if per_agent:
        for a in range(N):
            agent_sent[a] = send_now[a] if broadcast else 0.0
    per_link = INP[H.Lstat] > 0  # per link: the age of its newest packet, its weight now (0 while it is
    link_age, link_weight = part(stats, INP, TF.link_age), part(stats, INP, TF.link_weight)  # down), and the
    link_sent, link_arrived = part(stats, INP, TF.link_sent), part(stats, INP, TF.link_arrived)  # packets so far
    n_sent = 0.0
    n_arrived = 0.0
    for ln in range(L):
        is_leader = src[ln] == N
        i = dst[ln]
        nv = 2 if is_leader else m
        up = 1.0
        if fail_on:  # the link's failure chain toggles at fail_k: up, down, up, ...
            p = int(fail_ptr[ln])
            while foff[ln] + p < foff[ln + 1] and fail_k[foff[ln] + p] <= k:
                p += 1
            fail_ptr[ln] = p
            up = 1.0 if p % 2 == 0 else 0.0
        up_now[ln] = up
        weight = seg_w[seg, ln] * up
        if is_leader:
            b[i] = weight
        else:
            w[i, slot[ln]] = weight
        if is_leader and not leader_net:  # the leader's messages off the network: every sample, exact
            for c in range(nv):
                held[ln, c] = lead_sent[c]
            held_k[ln] = k
        elif k == 0:  # the first message reaches every receiver
            for c in range(nv):
                held[ln, c] = quantize(lead_sent[c] if is_leader else sent[src[ln], c], qstep)
            held_k[ln] = 0.0
            for r in range(cap):
                ring_arrive[ln, r] = -1.0
        else:
            # a link that is down (failed, or absent from the graph now) carries nothing; a follower whose
            # event trigger did not fire sends nothing
            if broadcast and weight > 0.0 and (is_leader or send_now[src[ln]] == 1.0):
                n_sent += 1.0
                n_link_sent[ln] += 1.0
                lost = False
                dly = delay0
                from_trace = False
                if trace_on and toff[ln + 1] > toff[ln]:  # the trace row in force at this send
                    p = int(trace_ptr[ln])
                    while toff[ln] + p + 1 < toff[ln + 1] and trace_k[toff[ln] + p + 1] <= k:
                        p += 1
                    trace_ptr[ln] = p
                    if trace_k[toff[ln] + p] <= k:
                        from_trace = True
                        lost = trace_d[toff[ln] + p] < 0
                        dly = trace_d[toff[ln] + p]
                if not from_trace:
                    u = draw_loss[j, ln]
                    if loss_mode == LOSS_BERNOULLI:
                        lost = u < loss
                    elif loss_mode == LOSS_GILBERT:  # the chain steps once per packet; the bad state loses
                        bad = (u >= p_bg) if ge_bad[ln] == 1.0 else (u < p_gb)
                        ge_bad[ln] = 1.0 if bad else 0.0
                        lost = bad
                    if jitter_on:
                        dly = delay0 + int(math.ceil(draw_jitter[j, ln] * jitter_s / dt - 1e-9))
                if not lost:  # into a free place of the ring (or over the oldest packet in it)
                    r_new = 0
                    oldest = 1e300
                    for r in range(cap):
                        if ring_arrive[ln, r] < 0.0:
                            r_new = r
                            break
                        if ring_sent[ln, r] < oldest:
                            oldest = ring_sent[ln, r]
                            r_new = r
                    ring_arrive[ln, r_new] = k + dly
                    ring_sent[ln, r_new] = k
                    for c in range(nv):
                        ring_value[ln, r_new, c] = quantize(lead_sent[c] if is_leader else sent[src[ln], c], qstep)
            for r in range(cap):  # packets that have arrived: the newest by send time is kept
                if ring_arrive[ln, r] >= 0.0 and ring_arrive[ln, r] <= k:
                    n_arrived += 1.0
                    n_link_arrived[ln] += 1.0
                    if ring_sent[ln, r] > held_k[ln]:
                        held_k[ln] = ring_sent[ln, r]
                        for c in range(nv):
                            held[ln, c] = ring_value[ln, r, c]
                    ring_arrive[ln, r] = -1.0
        a_s = (k - held_k[ln]) * dt
        if is_leader:  # the predictor: y0 + age·ẏ0
            lead[i, LEAD.y0] = predicted(held[ln], LEAD.y0, LEAD.y0dot if predict else -1, a_s)
            lead[i, LEAD.y0dot] = held[ln, LEAD.y0dot]
            lead[i, LEAD.age] = a_s
        else:
            for c in range(nv):  # the predictor: each entry plus its age times the entry of its derivative
                recv[i, slot[ln], c] = predicted(held[ln], c, deriv[c] if predict else -1, a_s)
            age[i, slot[ln]] = a_s
        if per_link:
            link_age[ln] = a_s
            link_weight[ln] = weight
            link_sent[ln] = n_link_sent[ln]
            link_arrived[ln] = n_link_arrived[ln]
    mean_a = 0.0
    max_a = 0.0
    for ln in range(L):
        a_s = (k - held_k[ln]) * dt
        mean_a += a_s
        max_a = max(max_a, a_s)
    stats[INP[TF.events]] = n_events
    stats[INP[TF.sent]] = n_sent
    stats[INP[TF.arrived]] = n_arrived
    stats[INP[TF.mean_age]] = mean_a / max(L, 1)
    stats[INP[TF.max_age]] = max_a


# ---------------------------------------------------------------------------------------------
# Building it: schedules, traces, failure chains, packing
# ---------------------------------------------------------------------------------------------
class Schedule:
    """A switching topology: graphs and the times they start; optionally repeating."""

    def __init__(self, starts: list[float], graphs: list[Graph], repeat: float = 0.0, source: str = ""):
        self.starts, self.graphs, self.repeat, self.source = starts, graphs, repeat, source

    def union(self, members: list[int] | None = None) -> Graph:
        """The graph of every link of the graphs ``members`` (indices; default all of them)."""
        gs = self.graphs if members is None else [self.graphs[m] for m in members]
        a = np.max([g.adjacency for g in gs], axis=0)
        b = np.max([g.pinning for g in gs], axis=0)
        return Graph(a, b, name="union")

    def windows(self, duration: float) -> list[tuple[float, float, list[int]]]:
        """(t0, t1, graph indices) of the dwell windows whose unions must let the leader reach every agent.

        A repeating schedule: one period [0, repeat) (every period is the same).  Otherwise the run from
        each switch on, [t_k, duration): a window in which the leader never reaches some agent means
        those agents are cut off for good from t_k.
        """
        if self.repeat > 0:
            return [(0.0, self.repeat, list(range(len(self.graphs))))]
        return [(t0, max(duration, t0), list(range(k, len(self.graphs)))) for k, t0 in enumerate(self.starts)]

    def report(self, duration: float) -> dict:
        """Assumption 3 per graph, for the union over each dwell window (:meth:`windows`, the schedule's
        "jointly" connected form), and for the union of every graph."""
        per = []
        for t0, g in zip(self.starts, self.graphs, strict=True):
            per.append(
                {
                    "t_start": t0,
                    "graph": g.name,
                    "leader_reaches_all": not g.unreachable(),
                    "unreachable": g.unreachable(),
                }
            )
        wins = []
        for t0, t1, members in self.windows(duration):
            u = self.union(members)
            wins.append(
                {
                    "t0": t0,
                    "t1": t1,
                    "graphs": [self.graphs[m].name for m in members],
                    "leader_reaches_all": not u.unreachable(),
                    "unreachable": u.unreachable(),
                }
            )
        return {
            "graphs": per,
            "windows": wins,
            "jointly_connected": all(w["leader_reaches_all"] for w in wins),
            "union_leader_reaches_all": not self.union().unreachable(),
            "repeat": self.repeat,
        }


def read_schedule(path: Path, base: Path | None = None) -> Schedule:
    """``switches = [[t_start, graph file], ...]`` (graph files relative to the schedule file), ``repeat``."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"network.schedule = {str(path)!r}: no such file ({SCHEDULE_HELP})")
    try:
        data = tomllib.loads(path.read_text())
        rows = data["switches"]
        repeat = float(data.get("repeat", 0.0))
        starts = [float(r[0]) for r in rows]
        files = [str(r[1]) for r in rows]
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise ScenarioError(f"network.schedule = {str(path)!r}: expected {SCHEDULE_HELP} ({exc})") from None
    if not starts or starts[0] != 0.0 or any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
        raise ScenarioError(f"network.schedule = {str(path)!r}: the t_start values must begin at 0 and increase")
    if repeat and repeat <= starts[-1]:
        raise ScenarioError(f"network.schedule = {str(path)!r}: repeat = {repeat} must exceed the last t_start")
    graphs = []
    for f in files:
        gp = Path(f) if Path(f).is_absolute() else path.parent / f
        try:
            graphs.append(Graph.from_toml(gp))
        except (OSError, GraphError, KeyError, tomllib.TOMLDecodeError) as exc:
            raise ScenarioError(f"network.schedule = {str(path)!r}: graph {f!r}: {exc}") from None
    sizes = {g.n_agents for g in graphs}
    if len(sizes) != 1:
        raise ScenarioError(f"network.schedule = {str(path)!r}: its graphs have different N: {sorted(sizes)}")
    return Schedule(starts, graphs, repeat, str(path))


def read_trace(path: Path, n_agents: int) -> dict[tuple[int, int], list[tuple[float, float | None]]]:
    """A trace: CSV rows ``t_send,from,to,delay`` (agents 1..N, 0 = the leader; delay in s, or ``lost``).

    Returns {(from, to): [(t_send, delay or None), ...]} sorted by send time.
    """
    path = Path(path)
    out: dict[tuple[int, int], list] = {}
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"t_send", "from", "to", "delay"} <= set(reader.fieldnames):
                raise ValueError("the header must be t_send,from,to,delay")
            for n, row in enumerate(reader, start=2):
                t, a, b_ = float(row["t_send"]), int(row["from"]), int(row["to"])
                d = None if row["delay"].strip() == "lost" else float(row["delay"])
                if not (0 <= a <= n_agents and 1 <= b_ <= n_agents) or (d is not None and d < 0) or t < 0:
                    raise ValueError(f"line {n}: {row}")
                out.setdefault((a, b_), []).append((t, d))
    except OSError as exc:
        raise ScenarioError(f"network.trace = {str(path)!r}: {exc.strerror}") from None
    except (ValueError, KeyError) as exc:
        raise ScenarioError(f"network.trace = {str(path)!r}: {exc}") from None
    for v in out.values():
        v.sort()
    return out


def _failure_toggles(L: int, mtbf: float, mttr: float, K: int, dt: float, seed: int) -> list[list[int]]:
    """Per link, the samples at which its two-state Markov chain goes down, up, down, ... (starts up)."""
    rng = np.random.default_rng([seed, 3])
    out = []
    for _ in range(L):
        ks, t, up = [], 0.0, True
        while True:
            t += rng.exponential(mtbf if up else mttr)
            k = int(math.ceil(t / dt - 1e-9))
            if k >= K:
                break
            ks.append(max(k, 1))
            up = not up
        out.append(ks)
    return out


def standard(graph: Graph, message_size: int, sec: StandardNetwork, scn, chunk_rows: int = 2000) -> BuiltNetwork:
    """The standard model for a run of ``scn`` (the ideal network when every effect is off)."""
    if sec.effects_off(scn.simulation.dt):
        return ideal_network(graph, message_size)
    dt = scn.simulation.dt
    K_total = int(round(scn.simulation.duration / dt))
    period = 1 if sec.period == 0 else int(round(sec.period / dt))
    schedule = None
    if sec.schedule:
        schedule = read_schedule(Path(sec.schedule))
        if schedule.graphs[0].n_agents != graph.n_agents:
            raise ScenarioError(
                f"network.schedule: its graphs have N = {schedule.graphs[0].n_agents}, "
                f"the scenario's graph {graph.n_agents}"
            )
        if schedule.union().unreachable():
            raise ScenarioError(
                "network.schedule: the leader reaches no spanning tree even over the union of the graphs "
                f"(agents {', '.join(map(str, schedule.union().unreachable()))} are never reached)"
            )
        graphs = [scn.leader_graph(g) for g in schedule.graphs]  # the leader's links the controller hears
        layout_graph = Schedule(schedule.starts, graphs).union()
        starts = [int(round(t / dt)) for t in schedule.starts]
        repeat = int(round(schedule.repeat / dt)) if schedule.repeat else 0
    else:
        layout_graph, graphs, starts, repeat = graph, [graph], [0], 0
    idx, wgt = layout_graph.neighbours
    N, Kslots = idx.shape
    count = (wgt > 0).sum(axis=1)
    src, dst, slot = [], [], []
    for i in range(N):
        for s in range(count[i]):
            src.append(int(idx[i, s]))
            dst.append(i)
            slot.append(s)
    pinned = np.flatnonzero(layout_graph.pinning > 0)
    for i in pinned:
        src.append(N)
        dst.append(int(i))
        slot.append(-1)
    L = len(src)
    seg_w = np.zeros((len(graphs), L))
    for s, g in enumerate(graphs):
        for ln in range(L):
            seg_w[s, ln] = g.pinning[dst[ln]] if src[ln] == N else g.adjacency[dst[ln], src[ln]]
    # the trace, per link
    trace = read_trace(Path(sec.trace), N) if sec.trace else {}
    toff, tk, td = [0], [], []
    for ln in range(L):
        rows = trace.get((0 if src[ln] == N else src[ln] + 1, dst[ln] + 1), [])
        for ts, d in rows:
            tk.append(int(round(ts / dt)))
            td.append(-1 if d is None else int(math.ceil(d / dt - 1e-9)))
        toff.append(len(tk))
    fails = (
        _failure_toggles(L, sec.link_mtbf, sec.link_mttr, K_total, dt, scn.simulation.seed)
        if (sec.link_mtbf > 0 and sec.link_mttr > 0)
        else [[] for _ in range(L)]
    )
    foff, fk = [0], []
    for f in fails:
        fk += f
        foff.append(len(fk))
    delay0 = int(math.ceil(sec.delay / dt - 1e-9))
    jit = int(math.ceil(sec.jitter / dt - 1e-9))
    max_delay = delay0 + jit + (max(td) if td else 0)
    cap = max(2, max_delay // period + 2)
    if sec.loss == 0:
        mode, p_gb, p_bg = LOSS_NONE, 0.0, 1.0
    elif sec.loss_burst is None:
        mode, p_gb, p_bg = LOSS_BERNOULLI, sec.loss, 1.0
    else:  # Gilbert–Elliott with mean loss L and mean burst B: P(bad->good) = 1/B, P(good->bad) = L/(B(1-L))
        B = sec.loss_burst
        mode = LOSS_GILBERT
        p_bg = 1.0 / B
        p_gb = sec.loss / (B * (1.0 - sec.loss))  # loss < 1 here (NetworkSection.check)
    M = max(message_size, 2)
    per_link = L <= 400
    C = max(int(chunk_rows), 1)
    packed = PACKING.build(
        {
            "N": N, "K": Kslots, "m": message_size, "M": M, "L": L, "nseg": len(graphs), "ntr": len(tk),
            "nfail": len(fk), "cap": cap, "C": C, "Lstat": L if per_link else 0, "Nstat": N if per_link else 0,
        },
        source=sec,
        header={
            "period_samples": period,
            "loss_mode": mode,
            "delay_samples": delay0,
            "jitter_on": jit > 0,
            "trace_on": bool(trace),
            "failures_on": any(fails),
            "repeat": repeat,
            "predict": sec.predictor == "linear",
            "trigger_mode": TRIGGERS[sec.trigger],
            "trigger_min": max(1, int(math.ceil(sec.trigger_min_interval / (period * dt) - 1e-9))),
            "trigger_max": int(math.ceil(sec.trigger_max_interval / dt - 1e-9)),
            "trigger_predicted": sec.trigger_reference == "predicted",
        },
        NP={"dt": dt, "seg_w": seg_w, "p_gb": p_gb, "p_bg": p_bg},  # the trigger's keys by their names
        NS={"ring_arrive": np.full((L, cap), -1.0)},
        INP={
            "src": src, "dst": dst, "slot": slot, "seg_start": starts, "toff": toff, "trace_k": tk, "trace_d": td,
            "foff": foff, "fail_k": fk, "deriv": _derivatives(scn, message_size, M),
        },
    )  # fmt: skip
    NS = packed["NS"]
    state = packed.views("NS")
    rng = np.random.default_rng([scn.simulation.seed, 2])

    def refill(k0: int, rows: int) -> None:
        """The draws of the next chunk of ``rows`` samples from sample k0: per sample, one per link for
        the losses, then one per link for the jitter (one stream, so the chunking never changes them)."""
        state["chunk_rows"][...] = rows
        state["chunk_k0"][...] = k0
        u = rng.random((rows, 2, L))
        state["draw_loss"][:rows] = u[:, 0]
        state["draw_jitter"][:rows] = u[:, 1]

    w0 = np.zeros((N, Kslots))
    b0 = np.zeros(N)
    for ln in range(L):
        if src[ln] == N:
            b0[dst[ln]] = seg_w[0, ln]
        else:
            w0[dst[ln], slot[ln]] = seg_w[0, ln]
    stats = {f.name: f.dims_of(packed.dims) for f in PACKING.layouts["stats"].fields}
    return BuiltNetwork(
        deliver_standard,
        packed["NP"],
        packed["INP"],
        NS,
        np.array(idx),
        count.astype(np.int64),
        w0,
        b0,
        refill=refill,
        model="standard",
        stats={k: v for k, v in stats.items() if math.prod(v)},
        info={
            "links": [(int(s_) + 1 if s_ < N else 0, int(d) + 1) for s_, d in zip(src, dst, strict=True)],
            "schedule": schedule.report(scn.simulation.duration) if schedule else None,
            "per_link": per_link,
        },
    )


def _derivatives(scn, message_size: int, M: int) -> list[int]:
    """The controller's message entries' derivative entries (−1: none), padded to M."""
    declared = getattr(scn.controller_kind, "message_derivatives", None)
    d = list(declared(scn.order)) if declared is not None else [-1] * message_size
    if len(d) != message_size or any(not (-1 <= v < message_size) or v == c for c, v in enumerate(d)):
        raise ScenarioError(
            f"controller.kind = {scn.controller_ref!r}: message_derivatives {d} must give, for each of its "
            f"{message_size} message entries, another entry or -1"
        )
    return d + [-1] * (M - message_size)


class Standard:
    """``network.model = "standard"`` (the default)."""

    name = "standard"
    Params = StandardNetwork

    def build(self, graph, message_size: int, params, scn, chunk_rows: int) -> BuiltNetwork:
        return standard(graph, message_size, params, scn, chunk_rows)
