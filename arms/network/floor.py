"""The lag floor of a run: the tracking error an ideal follower would have on the run's own deliveries.

An ideal follower holds its consensus error (16) at zero on what it has received: its output is the
weighted mean of the messages it holds,

    y^f_i(t) = (Σ_j a_ij(t) ŷ_j(t) + b_i(t) ŷ_0(t)) / (Σ_j a_ij(t) + b_i(t)),

where a_ij(t), b_i(t) are the links' weights at t (0 while a link is down) and ŷ_j(t) the message
held on link j → i: the ideal follower j's own output at the sample it was sent (its age earlier),
quantized as the network quantizes it; ŷ_0 is the leader's y0 at its send time.  An ideal follower
sends its velocity too, the same weighted mean of the velocities it holds (ẏ0 from the leader), and
with ``network.predictor = "linear"`` each held output is extrapolated by its age with the held
velocity, as the receivers of the run extrapolate theirs.
Messages of age zero (sent and delivered in the same sample) make the equations of one sample
simultaneous; Gauss–Seidel sweeps solve them.  Only agents the leader reaches over the links that
are up at the sample follow their messages; the others go on at their last velocity (with links
down, a group that hears only itself would satisfy its consensus errors at any common value: an
ideal follower does not jump to its neighbours' stale one; it does what the scheme does for an
agent that hears nobody, which keeps the velocity it was last asked for).  With the ideal network
every message is of age zero and y^f = y0 exactly: the floor is 0.

The error y^f_i − y0 is what the network alone costs a controller that follows its messages
exactly.  It is a reference, not a bound: a controller with dynamics of its own filters the
staleness a little and can sit slightly below it (docs/network-effects.md measures by how much),
and one that is cut off may do better or worse than going on at its last velocity.  ``metrics.json`` gives its RMS
over the settled window (worst agent, as the tracking metric) as ``network.lag_floor_rms`` and the
run's ``excess_over_floor`` (its settled RMS minus the floor): the part of the error that is the
scheme's own.  The ideal follower's output is stored as the signal ``y_floor`` (time, agent).

It is computed beside the loop, from the per-link statistics the standard network model writes at
every sample (each link's message age and weight, for networks of up to 400 links): a model that
writes none has no floor here (None).
"""

from __future__ import annotations

import math

import numpy as np

from arms.core.jit import law
from arms.core.layout import columns
from arms.metrics import first_bucket

__all__ = ["LagFloor", "floor_chunk"]

HISTORY_VALUES = 1 << 21  # samples × agents of the ideal followers' history kept (y and ẏ: 32 MB)
MAX_SWEEPS = 200
FLOOR = columns("FloorAcc", "window", "clamped", "sweeps")  # floor_chunk's running counts (its ``acc``)


@law(inline="always")
def _quantize(v, q):
    return q * math.floor(v / q + 0.5) if q > 0.0 else v


@law(inline="always")
def _leader(sines, t):
    y, yd = 0.0, 0.0
    for r in range(sines.shape[0]):
        a, w, ph = sines[r, 0], sines[r, 1], sines[r, 2]
        y += a * math.sin(w * t + ph)
        yd += a * w * math.cos(w * t + ph)
    return y, yd


@law(nogil=True)
def floor_chunk(
    k0, time, y0, link_age, link_weight, src, dst, off, order, off_src, order_src, sines, dt, q_f, q_l, predict,
    hist_y, hist_v, cur, cur_v, reach, queue, edges, sq_b, n_b, t0, t1, sq_win, acc, out_y,
):  # fmt: skip
    """The ideal followers over one chunk of samples (from sample ``k0``), in place (see the module).

    ``src``, ``dst`` (L,): each link's sender (N: the leader) and receiver; ``off`` (N + 1) and ``order``
    (L): the links into each agent, ``off_src`` (N + 2) and ``order_src`` the links out of each sender
    (the leader last); ``reach``, ``queue`` (N + 1,): scratch of the search from the leader.
    ``hist_y``, ``hist_v`` (R, N): the followers' outputs and velocities of the last R
    samples; ``cur``, ``cur_v`` (N,): this sample's outputs and velocities (the last sample's when it
    starts).  The error y^f − y0 goes into the bucket sums ``sq_b`` (B, N), ``n_b`` (B,) and the window
    sums ``sq_win`` (N,);
    ``acc`` (columns :data:`FLOOR`): the samples in the window, the messages older than the history
    (taken at its oldest), the most sweeps of a sample.  ``out_y`` (rows, N): y^f of each sample.
    """
    rows = time.shape[0]
    N = cur.shape[0]
    R = hist_y.shape[0]
    b = 0
    while edges[b + 1] <= k0 and b + 2 < edges.size:
        b += 1
    for j in range(rows):
        k = k0 + j
        t = time[j]
        while edges[b + 1] <= k and b + 2 < edges.size:
            b += 1
        if k == 0:
            yl0, ydl0 = _leader(sines, t)
            for i in range(N):
                cur[i], cur_v[i] = yl0, ydl0
        for i in range(N + 1):  # who the leader reaches over the links up now (a breadth-first search)
            reach[i] = 0
        reach[N], queue[0] = 1, N
        head, tail = 0, 1
        while head < tail:
            s = queue[head]
            head += 1
            for p in range(off_src[s], off_src[s + 1]):
                ln = order_src[p]
                i = dst[ln]
                if link_weight[j, ln] > 0.0 and reach[i] == 0:
                    reach[i] = 1
                    queue[tail] = i
                    tail += 1
        sweeps = 0
        while True:
            sweeps += 1
            change = 0.0
            simultaneous = False
            for i in range(N):
                if reach[i] == 0:  # cut off from the leader now: it goes on at its last velocity
                    if sweeps == 1 and k > 0:
                        cur[i] += dt * cur_v[i]
                    continue
                num, num_v, den = 0.0, 0.0, 0.0
                for p in range(off[i], off[i + 1]):
                    ln = order[p]
                    wt = link_weight[j, ln]
                    if wt <= 0.0:
                        continue
                    a = link_age[j, ln]
                    s = src[ln]
                    if s == N:  # the leader's message: y0, ẏ0 at its send time
                        yl, ydl = _leader(sines, t - a)
                        v, vd = _quantize(yl, q_l), _quantize(ydl, q_l)
                    else:
                        ka = int(round(a / dt))
                        if ka == 0:  # sent this sample: this sample's values (simultaneous)
                            v, vd = _quantize(cur[s], q_f), _quantize(cur_v[s], q_f)
                            simultaneous = True
                        else:
                            ks = k - ka
                            if ka > R - 1:  # older than the history: its oldest
                                ks = k - (R - 1)
                                acc[FLOOR.clamped] += 1.0
                            if ks < 0:
                                ks = 0
                            v, vd = _quantize(hist_y[ks % R, s], q_f), _quantize(hist_v[ks % R, s], q_f)
                    if predict:
                        v += a * vd
                    num += wt * v
                    num_v += wt * vd
                    den += wt
                if den > 0.0:
                    new = num / den
                    change = max(change, abs(new - cur[i]))
                    cur[i] = new
                    cur_v[i] = num_v / den
            if not simultaneous or change <= 1e-14 * (1.0 + abs(y0[j])) or sweeps >= MAX_SWEEPS:
                break
        acc[FLOOR.sweeps] = max(acc[FLOOR.sweeps], float(sweeps))
        r = k % R
        win = time[j] >= t0 and time[j] <= t1
        if win:
            acc[FLOOR.window] += 1.0
        n_b[b] += 1.0
        for i in range(N):
            hist_y[r, i] = cur[i]
            hist_v[r, i] = cur_v[i]
            out_y[j, i] = cur[i]
            e = cur[i] - y0[j]
            sq_b[b, i] += e * e
            if win:
                sq_win[i] += e * e


class LagFloor:
    """The ideal followers of a run, fed chunk by chunk (``update``) beside the loop; see the module.

    Made by :meth:`of` for a run whose network writes per-link ages and weights (else None).
    """

    def __init__(self, scn, prep, links: list[tuple[int, int]], edges: np.ndarray):
        N = prep.n_agents
        src = np.array([N if j == 0 else j - 1 for j, _ in links], np.int64)
        dst = np.array([i - 1 for _, i in links], np.int64)
        self.order = np.argsort(dst, kind="stable").astype(np.int64)
        self.off = np.searchsorted(dst[self.order], np.arange(N + 1)).astype(np.int64)
        self.order_src = np.argsort(src, kind="stable").astype(np.int64)
        self.off_src = np.searchsorted(src[self.order_src], np.arange(N + 2)).astype(np.int64)
        self.src, self.dst = src, dst
        self.reach, self.queue = np.zeros(N + 1, np.int64), np.zeros(N + 1, np.int64)
        net = scn.network
        self.dt = scn.simulation.dt
        q = float(getattr(net, "quantization", 0.0))
        self.q_f = q
        self.q_l = q if getattr(net, "leader", True) else 0.0  # the leader off the network: exact
        self.predict = getattr(net, "predictor", "none") == "linear"
        self.sines = np.ascontiguousarray(np.asarray(scn.leader.sines, float).reshape(-1, 3))
        R = int(max(16, min(prep.n_samples, HISTORY_VALUES // max(N, 1))))
        self.hist_y, self.hist_v = np.zeros((R, N)), np.zeros((R, N))
        self.cur, self.cur_v = np.zeros(N), np.zeros(N)
        self.edges = edges
        B = edges.size - 1
        self.sq_b, self.n_b = np.zeros((B, N)), np.zeros(B)
        self.t0, self.t1 = scn.settle_window
        self.sq_win = np.zeros(N)
        self.acc = np.zeros(len(FLOOR))
        self.N = N

    @classmethod
    def of(cls, scn, prep, edges: np.ndarray) -> LagFloor | None:
        """The floor of a run, or None: the ideal network (floor 0, nothing to compute) or a network model
        that writes no per-link ages and weights."""
        info = prep.network.info or {}
        stats = prep.network.stats
        if prep.network.model == "ideal" or "link_age" not in stats or "link_weight" not in stats:
            return None
        return cls(scn, prep, info["links"], edges)

    def update(self, k0: int, view: dict) -> None:
        """Take one chunk (the loop's view of it); adds ``view["y_floor"]``."""
        rows = view["time"].shape[0]
        out = np.empty((rows, self.N))
        if rows:
            floor_chunk(
                k0, np.ascontiguousarray(view["time"], np.float64), np.ascontiguousarray(view["y0"], np.float64),
                np.ascontiguousarray(view["net_link_age"], np.float64),
                np.ascontiguousarray(view["net_link_weight"], np.float64), self.src, self.dst, self.off, self.order,
                self.off_src, self.order_src, self.sines, self.dt, self.q_f, self.q_l, self.predict, self.hist_y,
                self.hist_v, self.cur, self.cur_v, self.reach, self.queue, self.edges, self.sq_b,
                self.n_b, self.t0, self.t1, self.sq_win, self.acc, out,
            )  # fmt: skip
        view["y_floor"] = out

    def rms(self, k_start: int | None) -> np.ndarray:
        """Per agent, the floor's RMS over the settled window the metrics use: the planned one (exact) for
        ``k_start`` None, else from the first bucket starting at or after ``k_start``
        (:func:`arms.metrics.early_start`)."""
        if k_start is None:
            n = self.acc[FLOOR.window]
            return np.sqrt(self.sq_win / n) if n else np.full(self.N, np.nan)
        b = first_bucket(self.edges, k_start)
        n = self.n_b[b:].sum()
        return np.sqrt(self.sq_b[b:].sum(axis=0) / n) if n else np.full(self.N, np.nan)

    def counts(self) -> dict:
        """How far back the floor's history reaches, and how many messages were older."""
        return {
            "lag_floor_history_s": self.hist_y.shape[0] * self.dt,
            "lag_floor_clamped_messages": int(self.acc[FLOOR.clamped]),
        }
