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

import numpy as np

from controllers._jit import entry, law
from controllers.abi import DELIVER
from controllers.graph import Graph, GraphError

from . import BuiltNetwork, ideal

__all__ = ["standard", "read_schedule", "read_trace", "Schedule", "LOSS_NONE", "LOSS_BERNOULLI", "LOSS_GILBERT"]

LOSS_NONE, LOSS_BERNOULLI, LOSS_GILBERT = 0, 1, 2
SCHEDULE_HELP = "a TOML file: switches = [[t_start, graph file], ...] (optional repeat = period [s])"
HEADER = 16  # INP[0:16]: N, K, m, L, period, cap, loss mode, segments, leader, delay, jitter?, trace?, failures?
LINK = 7  # per-link state: held send sample, Gilbert–Elliott state (1 bad), trace pointer, failure pointer, up,
# packets sent and packets arrived so far


@law
def quantize(v, q):
    """A uniform mid-tread quantizer of step q (q = 0: the value itself)."""
    return q * math.floor(v / q + 0.5) if q > 0.0 else v


@law(inline="always")
def _tables(NP, INP, NS):
    """Views of the packed arrays (the layout :func:`standard` writes)."""
    m, L = INP[2], INP[3]
    cap, nseg = INP[5], INP[7]
    M = max(m, 2)
    o = HEADER
    src, dst, slot = INP[o : o + L], INP[o + L : o + 2 * L], INP[o + 2 * L : o + 3 * L]
    o += 3 * L
    seg_start = INP[o : o + nseg]
    o += nseg
    repeat = INP[o]
    o += 1
    toff = INP[o : o + L + 1]
    o += L + 1
    ntr = toff[L]
    trace_k, trace_d = INP[o : o + ntr], INP[o + ntr : o + 2 * ntr]
    o += 2 * ntr
    foff = INP[o : o + L + 1]
    o += L + 1
    fail_k = INP[o : o + foff[L]]
    seg_w = NP[4 : 4 + nseg * L].reshape((nseg, L))
    s_link = NS[0 : LINK * L].reshape((L, LINK))
    o2 = LINK * L
    ring = NS[o2 : o2 + L * cap * (2 + M)].reshape((L, cap, 2 + M))
    o2 += L * cap * (2 + M)
    held = NS[o2 : o2 + L * M].reshape((L, M))
    o2 += L * M
    rows = int(NS[o2])
    draws = NS[o2 + 2 : o2 + 2 + 2 * rows * L].reshape((2, rows, L))
    return (
        src,
        dst,
        slot,
        seg_start,
        repeat,
        toff,
        trace_k,
        trace_d,
        foff,
        fail_k,
        seg_w,
        s_link,
        ring,
        held,
        int(NS[o2 + 1]),
        draws,
    )


@entry(DELIVER)
def deliver_standard(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats):
    """One sample of the standard network model (see the module docstring)."""
    N, m, L = INP[0], INP[2], INP[3]
    period, cap, loss_mode, nseg = INP[4], INP[5], INP[6], INP[7]
    leader_net, delay0, jitter_on, trace_on, fail_on = INP[8] == 1, INP[9], INP[10] == 1, INP[11] == 1, INP[12] == 1
    dt, qstep, loss, jitter_s = NP[0], NP[1], NP[2], NP[3]
    p_gb, p_bg = NP[4 + nseg * L], NP[5 + nseg * L]  # Gilbert–Elliott: good -> bad, bad -> good
    (src, dst, slot, seg_start, repeat, toff, trace_k, trace_d, foff, fail_k, seg_w, s_link, ring, held, k0, draws) = (
        _tables(NP, INP, NS)
    )
    j = k - k0  # this sample's row of the chunk's draws
    kk = k % repeat if repeat > 0 else k
    seg = 0
    for s in range(nseg):  # the topology of this sample
        if seg_start[s] <= kk:
            seg = s
    broadcast = (k % period) == 0
    n_sent = 0.0
    n_arrived = 0.0
    for ln in range(L):
        is_leader = src[ln] == N
        i = dst[ln]
        nv = 2 if is_leader else m
        up = 1.0
        if fail_on:  # the link's failure chain toggles at fail_k: up, down, up, ...
            p = int(s_link[ln, 3])
            while foff[ln] + p < foff[ln + 1] and fail_k[foff[ln] + p] <= k:
                p += 1
            s_link[ln, 3] = p
            up = 1.0 if p % 2 == 0 else 0.0
        s_link[ln, 4] = up
        weight = seg_w[seg, ln] * up
        if is_leader:
            b[i] = weight
        else:
            w[i, slot[ln]] = weight
        if is_leader and not leader_net:  # the leader's messages off the network: every sample, exact
            for c in range(nv):
                held[ln, c] = lead_sent[c]
            s_link[ln, 0] = k
        elif k == 0:  # the first message reaches every receiver
            for c in range(nv):
                held[ln, c] = quantize(lead_sent[c] if is_leader else sent[src[ln], c], qstep)
            s_link[ln, 0] = 0.0
            for r in range(cap):
                ring[ln, r, 0] = -1.0
        else:
            if broadcast and weight > 0.0:  # a link that is down (failed, or absent from the graph now) carries nothing
                n_sent += 1.0
                s_link[ln, 5] += 1.0
                lost = False
                dly = delay0
                from_trace = False
                if trace_on and toff[ln + 1] > toff[ln]:  # the trace row in force at this send
                    p = int(s_link[ln, 2])
                    while toff[ln] + p + 1 < toff[ln + 1] and trace_k[toff[ln] + p + 1] <= k:
                        p += 1
                    s_link[ln, 2] = p
                    if trace_k[toff[ln] + p] <= k:
                        from_trace = True
                        lost = trace_d[toff[ln] + p] < 0
                        dly = trace_d[toff[ln] + p]
                if not from_trace:
                    u = draws[0, j, ln]
                    if loss_mode == LOSS_BERNOULLI:
                        lost = u < loss
                    elif loss_mode == LOSS_GILBERT:  # the chain steps once per packet; the bad state loses
                        bad = (u >= p_bg) if s_link[ln, 1] == 1.0 else (u < p_gb)
                        s_link[ln, 1] = 1.0 if bad else 0.0
                        lost = bad
                    if jitter_on:
                        dly = delay0 + int(math.ceil(draws[1, j, ln] * jitter_s / dt - 1e-9))
                if not lost:  # into a free place of the ring (or over the oldest packet in it)
                    r_new = 0
                    oldest = 1e300
                    for r in range(cap):
                        if ring[ln, r, 0] < 0.0:
                            r_new = r
                            break
                        if ring[ln, r, 1] < oldest:
                            oldest = ring[ln, r, 1]
                            r_new = r
                    ring[ln, r_new, 0] = k + dly
                    ring[ln, r_new, 1] = k
                    for c in range(nv):
                        ring[ln, r_new, 2 + c] = quantize(lead_sent[c] if is_leader else sent[src[ln], c], qstep)
            for r in range(cap):  # packets that have arrived: the newest by send time is kept
                if ring[ln, r, 0] >= 0.0 and ring[ln, r, 0] <= k:
                    n_arrived += 1.0
                    s_link[ln, 6] += 1.0
                    if ring[ln, r, 1] > s_link[ln, 0]:
                        s_link[ln, 0] = ring[ln, r, 1]
                        for c in range(nv):
                            held[ln, c] = ring[ln, r, 2 + c]
                    ring[ln, r, 0] = -1.0
        a_s = (k - s_link[ln, 0]) * dt
        if is_leader:
            lead[i, 0] = held[ln, 0]
            lead[i, 1] = held[ln, 1]
            lead[i, 2] = a_s
        else:
            for c in range(nv):
                recv[i, slot[ln], c] = held[ln, c]
            age[i, slot[ln]] = a_s
        if stats.size > 4:  # per link: the age of its newest packet, its weight now (0 while it is down),
            stats[4 + ln] = a_s  # and the packets sent and arrived on it so far
            stats[4 + L + ln] = weight
            stats[4 + 2 * L + ln] = s_link[ln, 5]
            stats[4 + 3 * L + ln] = s_link[ln, 6]
    mean_a = 0.0
    max_a = 0.0
    for ln in range(L):
        a_s = (k - s_link[ln, 0]) * dt
        mean_a += a_s
        max_a = max(max_a, a_s)
    stats[0] = n_sent
    stats[1] = n_arrived
    stats[2] = mean_a / max(L, 1)
    stats[3] = max_a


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
    from ..scenario import ScenarioError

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
    from ..scenario import ScenarioError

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


def effects_off(sec, dt: float) -> bool:
    """True when the section asks for no effect at all: the run is then the ideal network's, bit for bit."""
    return (
        sec.delay == 0
        and sec.jitter == 0
        and sec.loss == 0
        and sec.quantization == 0
        and int(round(sec.period / dt)) <= 1
        and not sec.schedule
        and not (sec.link_mtbf > 0 and sec.link_mttr > 0)
        and not sec.trace
    )


def standard(graph: Graph, message_size: int, section=None, scn=None, chunk_rows: int = 2000) -> BuiltNetwork:
    """The standard model for a run of ``scn`` (the ideal network when every effect is off)."""
    from ..scenario import ScenarioError

    sec = section
    if sec is None or scn is None or effects_off(sec, scn.simulation.dt):
        return ideal(graph, message_size)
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
        layout_graph = schedule.union()
        graphs = schedule.graphs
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
    header = [
        N,
        Kslots,
        message_size,
        L,
        period,
        cap,
        mode,
        len(graphs),
        int(sec.leader),
        delay0,
        int(jit > 0),
        int(bool(trace)),
        int(any(fails)),
    ]
    INP = np.array(
        header + [0] * (16 - len(header)) + src + dst + slot + starts + [repeat] + toff + tk + td + foff + fk,
        dtype=np.int64,
    )
    NP = np.concatenate([[dt, sec.quantization, sec.loss, sec.jitter], seg_w.ravel(), [p_gb, p_bg]]).astype(float)
    M = max(message_size, 2)
    state_size = LINK * L + L * cap * (2 + M) + L * M
    NS = np.zeros(state_size + 2 + 2 * chunk_rows * L)  # the state, then the draws of a chunk
    NS[LINK * L : LINK * L + L * cap * (2 + M)] = -1.0
    rng = np.random.default_rng([scn.simulation.seed, 2])

    def refill(k0: int, rows: int) -> None:
        """The draws of the next chunk of ``rows`` samples from sample k0: per sample, one per link for
        the losses, then one per link for the jitter (one stream, so the chunking never changes them)."""
        NS[state_size] = rows
        NS[state_size + 1] = k0
        draws = NS[state_size + 2 : state_size + 2 + 2 * rows * L].reshape(2, rows, L)
        u = rng.random((rows, 2, L))
        draws[0] = u[:, 0]
        draws[1] = u[:, 1]

    w0 = np.zeros((N, Kslots))
    b0 = np.zeros(N)
    for ln in range(L):
        if src[ln] == N:
            b0[dst[ln]] = seg_w[0, ln]
        else:
            w0[dst[ln], slot[ln]] = seg_w[0, ln]
    per_link = L <= 400
    built = BuiltNetwork(
        deliver_standard,
        NP,
        INP,
        NS,
        np.array(idx),
        count.astype(np.int64),
        w0,
        b0,
        refill=refill,
        stats_size=4 + (4 * L if per_link else 0),
        info={
            "links": [(int(s_) + 1 if s_ < N else 0, int(d) + 1) for s_, d in zip(src, dst, strict=True)],
            "schedule": schedule.report(scn.simulation.duration) if schedule else None,
            "per_link": per_link,
        },
    )
    return built
