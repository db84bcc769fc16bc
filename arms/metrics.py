"""The metrics of a run (``metrics.json``, docs/cli.md), accumulated chunk by chunk at full rate."""

from __future__ import annotations

import platform
import sys
from importlib.metadata import version

import numpy as np

from . import __version__
from .attacks import AS
from .envelopes import Envelopes, signal_names
from .kernels import ACC, BUCKET, bucket_extremes, envelope_chunk, metrics_chunk

__all__ = ["MetricsAccumulator", "LoopEnvelopes", "ColumnEnvelopes", "compute_metrics", "early_start", "first_bucket"]


class MetricsAccumulator:
    """Running metrics over chunks of signals, at full rate (independent of what is stored).

    ``estimate`` names the controller's recorded estimate of x (for the observer error), or None.
    Each chunk goes through one compiled pass (:func:`arms.kernels.metrics_chunk`) for the signals
    it reads; the finiteness of the others, ‖Ŵ‖'s maximum and the network's statistics are taken
    here.
    """

    KERNEL = ("time", "y", "y0", "x", "u_d", "u", "v", "theta", "applied")  # what metrics_chunk reads
    FIELDS = ("max_ud", "max_u", "max_inv", "max_x")
    WINDOW = {"max_win": "e", "obs_win": "obs", "max_u_win": "u", "max_applied_win": "applied"}  # of max_agent

    BUCKETS = 500  # spans of the planned run over which the settled window of an early stop is taken

    def __init__(
        self, window: tuple[float, float], n_agents: int, estimate: str | None = "xhat", n_samples: int | None = None
    ):
        self.t0, self.t1 = window
        self.estimate = estimate
        K = int(n_samples) if n_samples else 2**62
        B = max(1, min(self.BUCKETS, K))
        self.edges = np.linspace(0, K, B + 1).astype(np.int64) if n_samples else np.array([0, K], np.int64)
        B = self.edges.size - 1
        self.sq_b, self.n_b = np.zeros((B, n_agents)), np.zeros(B)
        self.max_b = np.zeros((B, n_agents, len(BUCKET)))  # per bucket and agent (columns BUCKET)
        self.max_agent = np.zeros((n_agents, len(BUCKET)))  # per agent over the settled window
        self.sq_win, self.n_win = np.zeros(n_agents), 0
        self.sq_tot, self.n_tot = np.zeros(n_agents), 0
        self.tv = np.zeros(n_agents)
        self.last_ud = np.zeros(n_agents)
        self.ud2_tot = np.zeros(n_agents)  # Σ u_d² over the run
        self.tv_win = np.zeros(n_agents)  # total variation of u_d over the settled window
        self.tv_b = np.zeros((B, n_agents))  # ... per bucket (of the later sample of each pair)
        self.tv_first_b = np.zeros((B, n_agents))  # ... the pair entering each bucket
        self.acc = np.zeros(len(ACC))  # the kernel's running values (columns ACC)
        self.acc[ACC.finite] = 1.0
        self.max_w = 0.0
        self.sent = self.arrived = 0.0
        self.age_sum, self.age_n, self.age_max = 0.0, 0, 0.0
        self.events = 0.0  # followers' sends (events), all of them
        self.agent_events = np.zeros(n_agents)
        self.last_event = np.full(n_agents, -1, np.int64)  # each follower's last event sample so far
        self.intervals = np.zeros(0, np.int64)  # histogram of the samples between two events of an agent

    def __getattr__(self, name: str):
        if name in MetricsAccumulator.FIELDS:  # the maxima the kernel keeps
            return float(self.acc[getattr(ACC, name)])
        if name in MetricsAccumulator.WINDOW:  # the settled window's: the worst agent's
            return float(self.max_agent[:, getattr(BUCKET, MetricsAccumulator.WINDOW[name])].max())
        raise AttributeError(name)

    def tail(self, k_start: int) -> dict:
        """The settled statistics per agent over the buckets from the first one starting at or after
        sample ``k_start`` to the last sample taken: the window of a run that stopped early (exact in
        its samples; its start is that bucket's first sample)."""
        b = first_bucket(self.edges, k_start)
        used = slice(b, self.edges.size - 1)
        n = float(self.n_b[used].sum())
        out = {"start_sample": int(self.edges[min(b, self.edges.size - 1)]), "samples": int(n)}
        if n:
            out["rms"] = np.sqrt(self.sq_b[used].sum(axis=0) / n)
            out["max"] = self.max_b[used].max(axis=0)  # (N, BUCKET)
            out["tv"] = self.tv_b[used].sum(axis=0) - self.tv_first_b[b]  # the pair entering the window left out
        return out

    @property
    def finite(self) -> bool:
        """Every signal of every sample so far was finite (what validate checks), not only what is stored."""
        return bool(self.acc[ACC.finite] == 1.0)

    def update(self, c: dict) -> None:
        rows = c["time"].size
        if rows == 0:
            return
        x = np.ascontiguousarray(c["x"], dtype=np.float64)
        est = c.get(self.estimate) if self.estimate is not None else None
        n_est = 0 if est is None else est.shape[2]
        est = x if est is None else np.ascontiguousarray(est, dtype=np.float64)
        f64 = {n: np.ascontiguousarray(c[n], dtype=np.float64) for n in self.KERNEL if n != "x"}
        metrics_chunk(
            f64["time"], f64["y"], f64["y0"], x, f64["u_d"], f64["u"], f64["v"], f64["theta"], f64["applied"],
            est, n_est, self.t0, self.t1, self.acc, self.sq_tot, self.sq_win, self.tv, self.last_ud,
            self.n_tot, self.edges, self.sq_b, self.n_b, self.max_b, self.max_agent, self.ud2_tot, self.tv_win,
            self.tv_b, self.tv_first_b,
        )  # fmt: skip
        self.n_tot += rows
        self.n_win = int(self.acc[ACC.n_win])
        if self.finite:
            skip = {*self.KERNEL, self.estimate}
            if not all(bool(np.isfinite(a).all()) for n, a in c.items() if n not in skip):
                self.acc[ACC.finite] = 0.0
        if "W_norm" in c:
            self.max_w = max(self.max_w, float(np.max(c["W_norm"])))
        if "net_sent" in c:  # a network model with statistics (arms.network.STATS)
            self.sent += float(c["net_sent"].sum())
            self.arrived += float(c["net_arrived"].sum())
            self.age_sum += float(c["net_mean_age"].sum())
            self.age_n += c["net_mean_age"].shape[0]
            self.age_max = max(self.age_max, float(c["net_max_age"].max()))
        if "net_events" in c:
            self.events += float(c["net_events"].sum())
        if "net_agent_sent" in c:
            self._events(self.n_tot - rows, c["net_agent_sent"])

    def _events(self, k0: int, sent: np.ndarray) -> None:
        """Per follower: its events and the samples between consecutive ones (a histogram), from the
        chunk's 0/1 flags (rows, N) starting at sample k0."""
        rows, N = sent.shape
        ks, agents = np.nonzero(sent > 0.5)
        if ks.size == 0:
            return
        order = np.lexsort((ks, agents))
        ks, agents = ks[order] + k0, agents[order]
        self.agent_events += np.bincount(agents, minlength=N)
        prev = np.empty_like(ks)
        prev[1:] = ks[:-1]
        first = np.ones(ks.size, bool)
        first[1:] = agents[1:] != agents[:-1]
        prev[first] = self.last_event[agents[first]]
        gaps = (ks - prev)[prev >= 0]
        if gaps.size:
            h = np.bincount(gaps)
            if h.size > self.intervals.size:
                h[: self.intervals.size] += self.intervals
                self.intervals = h
            else:
                self.intervals[: h.size] += h
        last = np.flatnonzero(np.r_[agents[1:] != agents[:-1], True])
        self.last_event[agents[last]] = ks[last]


class LoopEnvelopes(Envelopes):
    """:class:`arms.envelopes.Envelopes` taken chunk by chunk as the loop runs, in one compiled pass
    per chunk (:func:`arms.kernels.envelope_chunk`)."""

    def update(self, k0: int, c: dict) -> None:
        rows = c["time"].size
        if rows == 0:
            return
        est = c.get(self.estimate) if self.estimate is not None else None
        n_obs = 0 if est is None else est.shape[2]
        x = np.ascontiguousarray(c["x"], dtype=np.float64)
        if not self.lo:
            B, N = self.edges.size - 1, c["y"].shape[1]
            per, over = signal_names(n_obs)
            self._lo, self._hi = np.full((len(per), B, N), np.inf), np.full((len(per), B, N), -np.inf)
            self._lo1, self._hi1 = np.full((len(over), B, 1), np.inf), np.full((len(over), B, 1), -np.inf)
            for s, name in enumerate(per):
                self.lo[name], self.hi[name] = self._lo[s], self._hi[s]
            for s, name in enumerate(over):
                self.lo[name], self.hi[name] = self._lo1[s], self._hi1[s]
        b0 = int(np.searchsorted(self.edges, k0, side="right")) - 1
        f64 = {n: np.ascontiguousarray(c[n], dtype=np.float64) for n in ("y", "y0", "u", "v")}
        b1 = envelope_chunk(
            k0, b0, self.edges, f64["y"], f64["y0"], f64["u"], f64["v"], x,
            x if est is None else np.ascontiguousarray(est, dtype=np.float64), n_obs,
            self._lo, self._hi, self._lo1[:, :, 0], self._hi1[:, :, 0],
        )  # fmt: skip
        self.reached = max(self.reached, int(b1) + 1)


class ColumnEnvelopes(Envelopes):
    """Envelopes of given columns (``update(k0, {name: (rows,) or (rows, C)})``), e.g. the
    gap between two plants of ``arms compare``; one compiled pass per column block
    (:func:`arms.kernels.bucket_extremes`)."""

    def update(self, k0: int, columns: dict[str, np.ndarray]) -> None:
        for name, a in columns.items():
            a = np.ascontiguousarray(a, dtype=np.float64).reshape(a.shape[0], -1)
            if a.shape[0] == 0:
                return
            if name not in self.lo:
                B = self.edges.size - 1
                self.lo[name], self.hi[name] = np.full((B, a.shape[1]), np.inf), np.full((B, a.shape[1]), -np.inf)
            b0 = int(np.searchsorted(self.edges, k0, side="right")) - 1
            b1 = bucket_extremes(k0, b0, self.edges, a, self.lo[name], self.hi[name])
            self.reached = max(self.reached, int(b1) + 1)


def early_start(scn, steps: int, planned: int) -> int | None:
    """Where the settled window of a run that stopped early starts, in samples, or None where the kernel's
    window holds: the run reached its planned end, or ``simulation.settle_start`` (the window is then
    the planned one cut at the time reached).  Else the second half of what ran."""
    t0 = scn.simulation.settle_start
    if steps >= planned or 0.0 <= t0 < steps * scn.simulation.dt:
        return None
    return (steps + 1) // 2


def first_bucket(edges: np.ndarray, k_start: int) -> int:
    """The first bucket (of ``edges``: each bucket's first sample, then the end) starting at or after ``k_start``."""
    return int(np.searchsorted(edges[:-1], k_start, side="left"))


def settled(scn, acc: MetricsAccumulator, steps: int, planned: int) -> dict:
    """The settled window's statistics per agent: the planned window's (from the kernel) for a run that
    reached its end; for one that stopped early (diverged, interrupted), the window the scenario's rule
    gives for the time reached: ``simulation.settle_start`` on, if it was reached (the kernel's, exact),
    else the second half of what ran, from the first of the :attr:`MetricsAccumulator.BUCKETS` spans of
    the planned run that starts in it.  Returns the window, ``rms`` (N,), ``max`` (N, BUCKET), the
    samples and a note saying which window an early stop took."""

    dt = scn.simulation.dt
    N = acc.sq_win.size
    reached = steps * dt
    nan = np.full(N, np.nan)
    k_start = early_start(scn, steps, planned)
    if k_start is None:  # the kernel's window (cut at the time reached)
        win = acc.n_win > 0
        mx = acc.max_agent.copy()
        if not acc.estimate:
            mx[:, BUCKET.obs] = np.nan
        out = {
            "window": [acc.t0, min(acc.t1, reached)],
            "rms": np.sqrt(acc.sq_win / acc.n_win) if win else nan,
            "max": mx if win else np.full(mx.shape, np.nan),
            "tv": acc.tv_win.copy() if win else nan,
            "samples": acc.n_win,
        }
        if steps < planned:
            out["note"] = f"the run stopped at t = {reached:g} s: settled metrics over [{acc.t0:g}, {reached:g}] s"
        return out
    tail = acc.tail(k_start)
    if not tail["samples"]:
        return {"window": [reached, reached], "rms": nan, "max": np.full((N, len(BUCKET)), np.nan), "tv": nan,
                "samples": 0, "note": "the run stopped before its first sample"}  # fmt: skip
    start = tail["start_sample"] * dt
    mx = tail["max"].copy()
    if not acc.estimate:
        mx[:, BUCKET.obs] = np.nan
    return {
        "window": [start, reached],
        "rms": tail["rms"],
        "max": mx,
        "tv": tail["tv"],
        "samples": tail["samples"],
        "note": (
            f"the run stopped at t = {reached:g} s, before the end of its planned settled window [{acc.t0:g}, "
            f"{acc.t1:g}] s: settled metrics over [{start:g}, {reached:g}] s, the second half of what ran"
        ),
    }


def attack_metrics(scn, prep, steps: int) -> dict | None:
    """metrics.json's ``attack`` object: who attacked how, the share of samples under denial of
    service and the values the W-MSR filter discarded; None with no attack and no filter."""
    at, ctrl = scn.attack, scn.controller
    f = ctrl.resilience_f if getattr(ctrl, "resilience", "none") == "wmsr" else 0
    if not at.active and not f:
        return None
    stats = prep.work.att.stats
    return {
        "kind": at.kind,
        "agents": list(at.agents),
        "links": [list(ln) for ln in at.links],
        "magnitude": at.magnitude,
        "start": at.start,
        "dos_fraction": float(stats[AS.dos_samples]) / steps if steps and at.dos_frequency > 0 else 0.0,
        "resilience": getattr(ctrl, "resilience", "none"),
        "resilience_f": f,
        "values_discarded_per_sample": float(stats[AS.discarded]) / steps if steps else 0.0,
    }


def compute_metrics(
    scn, prep, acc: MetricsAccumulator, steps: int, wall: float, failure, interruption=None, floor=None
) -> dict:
    """The metrics of ``metrics.json`` (see docs/cli.md); ``failure`` a divergence, ``interruption`` a
    Ctrl-C or SIGTERM (or None); ``floor`` the run's :class:`arms.network.floor.LagFloor` (or None)."""
    dt, T = scn.simulation.dt, scn.simulation.duration
    nan = float("nan")
    sim_time = steps * dt
    have = steps > 0
    st = settled(scn, acc, steps, prep.n_samples)
    win = st["samples"] > 0
    rms, mx = st["rms"], st["max"]

    def worst(a) -> float:
        return float(np.nanmax(a)) if win and np.any(np.isfinite(a)) else nan

    status = "interrupted" if interruption is not None else "diverged" if failure is not None else "completed"
    out = {
        "scenario": scn.name,
        "scenario_file": scn.source,
        "plant": prep.kind,
        "controller": scn.controller_ref,
        "seed": scn.simulation.seed,
        "dt": dt,
        "duration": T,
        "steps": steps,
        "simulated_time": sim_time,
        "n_agents": int(acc.sq_tot.size),
        "order": scn.order,
        "status": status,
        "settle_window": st["window"],
        "settle_window_planned": [acc.t0, acc.t1],
        "settle_note": st.get("note"),
        "rms_tracking_error_settled": float(np.max(rms)) if win else nan,
        "worst_agent": int(np.argmax(rms if win else acc.sq_tot)) + 1 if have else None,
        "max_abs_tracking_error_settled": worst(mx[:, BUCKET.e]),
        "rms_tracking_error_total": float(np.max(np.sqrt(acc.sq_tot / acc.n_tot))) if have else nan,
        "max_observer_error_settled": worst(mx[:, BUCKET.obs]),
        "max_abs_control": acc.max_ud if have else nan,
        "max_abs_torque": acc.max_u if have else nan,
        "max_abs_torque_settled": worst(mx[:, BUCKET.u]),
        "max_abs_applied_torque_settled": worst(mx[:, BUCKET.applied]),
        "control_total_variation_per_s": float(np.max(acc.tv)) / sim_time if have else nan,
        "control_total_variation_settled_per_s": worst(st["tv"]) / (st["samples"] * dt) if win else nan,
        "control_energy": float(np.max(acc.ud2_tot)) / acc.n_tot if have else nan,
        "hysteresis_inverse_max_error": acc.max_inv if have else nan,
        "max_abs_state": acc.max_x if have else nan,
        "max_W_norm": acc.max_w if have else nan,
        "all_signals_finite": acc.finite,
    }
    # the normal agents (not attacking, [attack]): the metrics an attack is judged by; every agent without one
    attackers = scn.attack.attackers()
    normal = np.setdiff1d(np.arange(acc.sq_tot.size), attackers)
    out["normal_agents"] = [int(i) + 1 for i in normal]
    out["rms_tracking_error_settled_normal"] = float(np.max(rms[normal])) if win and normal.size else nan
    out["max_abs_tracking_error_settled_normal"] = worst(mx[normal, BUCKET.e]) if normal.size else nan
    tv = acc.tv / sim_time if have else np.full(acc.tv.size, nan)
    out["metrics_per_agent"] = {  # each a list over agents 1..N; the metric above is its worst entry
        "rms_tracking_error_settled": rms.tolist(),
        "max_abs_tracking_error_settled": mx[:, BUCKET.e].tolist(),
        "rms_tracking_error_total": (np.sqrt(acc.sq_tot / acc.n_tot) if have else tv).tolist(),
        "max_observer_error_settled": mx[:, BUCKET.obs].tolist(),
        "max_abs_control": acc.max_agent[:, BUCKET.ud].tolist() if have else tv.tolist(),
        "max_abs_torque_settled": mx[:, BUCKET.u].tolist(),
        "max_abs_applied_torque_settled": mx[:, BUCKET.applied].tolist(),
        "control_total_variation_per_s": tv.tolist(),
        "control_total_variation_settled_per_s": (st["tv"] / (st["samples"] * dt) if win else nan * tv).tolist(),
        "control_energy": (acc.ud2_tot / acc.n_tot if have else tv).tolist(),
    }
    model = prep.network.model
    ideal = model == "ideal"  # every message, at once: nothing to count
    counted = acc.age_n > 0  # the model writes the statistics arms.network.STATS
    out["network"] = {
        "model": model,
        "delivered_fraction": 1.0 if ideal else (acc.arrived / acc.sent if acc.sent else nan) if counted else None,
        "mean_message_age_s": 0.0 if ideal else acc.age_sum / acc.age_n if counted else None,
        "max_message_age_s": 0.0 if ideal else acc.age_max if counted else None,
        "messages_sent": acc.sent if counted else None,
    }
    N = int(acc.sq_tot.size)
    if ideal:  # every follower sends at every sample
        out["network"].update({"send_fraction": 1.0, "messages_per_agent_per_s": [1.0 / dt] * N,
                               "inter_event_min_s": dt, "inter_event_median_s": dt})  # fmt: skip
    elif acc.events or acc.agent_events.any():
        per_agent = acc.agent_events.any()
        h = acc.intervals
        cum = np.cumsum(h)
        out["network"].update({
            "send_fraction": acc.events / (steps * N) if steps else nan,
            "messages_per_agent_per_s": (acc.agent_events / sim_time).tolist() if per_agent and sim_time else None,
            "inter_event_min_s": float(np.flatnonzero(h)[0]) * dt if cum.size and cum[-1] else None,
            "inter_event_median_s": float(np.searchsorted(cum, 0.5 * cum[-1])) * dt if cum.size and cum[-1] else None,
        })  # fmt: skip
    rms_settled = out["rms_tracking_error_settled"]
    if floor is not None:  # over the same settled window
        per = floor.rms(early_start(scn, steps, prep.n_samples))
        low = float(np.max(per)) if np.all(np.isfinite(per)) else nan
        out["network"].update({"lag_floor_rms": low, "excess_over_floor": rms_settled - low,
                               "lag_floor_rms_per_agent": per.tolist(), **floor.counts()})  # fmt: skip
    elif ideal:  # every message at once: the ideal follower is the leader
        out["network"].update({"lag_floor_rms": 0.0, "excess_over_floor": rms_settled})
    else:  # a model that writes no per-link ages and weights
        out["network"].update({"lag_floor_rms": None, "excess_over_floor": None})
    if prep.network.info.get("schedule"):
        out["network"]["schedule"] = prep.network.info["schedule"]
    if prep.network.info.get("per_link"):  # the columns of the net_link_* signals: [from, to] (0: the leader)
        out["network"]["links"] = [list(pair) for pair in prep.network.info["links"]]
    out["attack"] = attack_metrics(scn, prep, steps)
    out.update(prep.built.kind.metrics(scn.controller))
    out.update(
        {
            "engine_warnings": prep.plant.warnings(),
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else float("inf"),
            "success": status == "completed",
            "message": (
                interruption.message if interruption is not None else "ok" if failure is None else failure.message
            ),
            "failure": None if failure is None else failure.as_dict(),
            "interruption": None if interruption is None else interruption.as_dict(),
            "versions": {
                "arms": __version__,
                "python": platform.python_version(),
                "numpy": np.__version__,
                "mujoco": version("mujoco"),
            },
            "argv": sys.argv[1:],
        }
    )
    return out
