"""The metrics of a run (``metrics.json``, docs/cli.md), accumulated chunk by chunk at full rate."""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["MetricsAccumulator", "Envelopes", "compute_metrics"]

ENVELOPE_BUCKETS = 750  # per run: the figures draw the min and the max of each, 1500 points per curve


class MetricsAccumulator:
    """Running metrics over chunks of signals, at full rate (independent of what is stored).

    ``estimate`` names the controller's recorded estimate of x (for the observer error), or None.
    """

    def __init__(self, window: tuple[float, float], n_agents: int, estimate: str | None = "xhat"):
        self.t0, self.t1 = window
        self.estimate = estimate
        z = np.zeros(n_agents)
        self.sq_win, self.n_win, self.max_win = z.copy(), 0, 0.0
        self.sq_tot, self.n_tot = z.copy(), 0
        self.obs_win = 0.0
        self.max_ud = self.max_u = self.max_inv = self.max_x = self.max_w = 0.0
        self.max_u_win = self.max_applied_win = 0.0
        self.tv = z.copy()
        self.last_ud = None
        self.sent = self.arrived = 0.0
        self.age_sum, self.age_n, self.age_max = 0.0, 0, 0.0
        self.finite = True

    KERNEL = ("time", "y", "y0", "x", "u_d", "u", "v", "theta", "applied")  # what metrics_chunk reads
    FIELDS = ("max_win", "obs_win", "max_u_win", "max_applied_win", "max_ud", "max_u", "max_inv", "max_x")

    def update(self, c: dict) -> None:
        if c["time"].size == 0:
            return
        if self._compiled(c):
            self._update_compiled(c)
            return
        if self.finite:  # every signal of every sample (what validate checks), not only what is stored
            self.finite = all(bool(np.isfinite(a).all()) for a in c.values())
        err = c["y"] - c["y0"][:, None]
        win = (c["time"] >= self.t0) & (c["time"] <= self.t1)
        self.sq_tot += np.sum(err**2, axis=0)
        self.n_tot += err.shape[0]
        if win.any():
            e = err[win]
            self.sq_win += np.sum(e**2, axis=0)
            self.n_win += e.shape[0]
            self.max_win = max(self.max_win, float(np.max(np.abs(e))))
            if self.estimate is not None:
                self.obs_win = max(self.obs_win, float(np.max(np.abs(c["x"][win] - c[self.estimate][win]))))
            self.max_u_win = max(self.max_u_win, float(np.max(np.abs(c["u"][win]))))
            self.max_applied_win = max(self.max_applied_win, float(np.max(np.abs(c["applied"][win]))))
        ud = c["u_d"]
        self.max_ud = max(self.max_ud, float(np.max(np.abs(ud))))
        self.max_u = max(self.max_u, float(np.max(np.abs(c["u"]))))
        self.max_inv = max(self.max_inv, float(np.max(np.abs(c["u"] - ud))))
        self.max_x = max(self.max_x, float(np.max(np.abs(c["x"]))))
        self._update_weights_and_network(c)
        if self.last_ud is not None:
            self.tv += np.abs(ud[0] - self.last_ud)
        self.tv += np.sum(np.abs(np.diff(ud, axis=0)), axis=0)
        self.last_ud = ud[-1].copy()
        self._numpy = True

    def _update_weights_and_network(self, c: dict) -> None:
        """‖Ŵ‖'s maximum and the network's statistics (both paths of :meth:`update`)."""
        if "W_norm" in c:
            self.max_w = max(self.max_w, float(np.max(c["W_norm"])))
        net = c.get("net")
        if net is not None and net.shape[1] >= 4:
            self.sent += float(net[:, 0].sum())
            self.arrived += float(net[:, 1].sum())
            self.age_sum += float(net[:, 2].sum())
            self.age_n += net.shape[0]
            self.age_max = max(self.age_max, float(net[:, 3].max()))

    def _compiled(self, c: dict) -> bool:
        """Whether this chunk goes to :func:`arms.kernels.metrics_chunk` (compiled code available,
        float64 signals, and not begun by the numpy path)."""
        if getattr(self, "_numpy", False) or "numba" not in sys.modules:
            return False
        from controllers._jit import JIT_DISABLED

        if JIT_DISABLED or not all(n in c and c[n].dtype == np.float64 for n in self.KERNEL):
            return False
        est = c.get(self.estimate) if self.estimate is not None else None
        return est is None or (est.dtype == np.float64 and est.ndim == 3 and est.shape == c["x"].shape)

    def _update_compiled(self, c: dict) -> None:
        """:meth:`update` in one pass for the signals of :data:`KERNEL` (the same sums, in the same
        order, and the same maxima); the other signals' finiteness and ‖Ŵ‖ in numpy."""
        from .kernels import metrics_chunk

        acc = getattr(self, "_acc", None)
        if acc is None:
            acc = self._acc = np.array([1.0, 0, *(getattr(self, f) for f in self.FIELDS), 0.0])
            self._last = np.zeros(self.tv.size)
        x = c["x"]
        est = c.get(self.estimate) if self.estimate is not None else None
        acc[0] = 1.0 if self.finite else 0.0
        metrics_chunk(
            c["time"], c["y"], c["y0"], x, c["u_d"], c["u"], c["v"], c["theta"], c["applied"],
            x if est is None else est, 0 if est is None else est.shape[2], self.t0, self.t1,
            acc, self.sq_tot, self.sq_win, self.tv, self._last,
        )  # fmt: skip
        rows = c["time"].size
        self.n_tot += rows
        self.n_win = int(acc[1])
        for k, f in enumerate(self.FIELDS):
            setattr(self, f, float(acc[2 + k]))
        self.finite = bool(acc[0] == 1.0)
        if self.finite:
            skip = {*self.KERNEL, self.estimate}
            self.finite = all(bool(np.isfinite(a).all()) for n, a in c.items() if n not in skip)
        self._update_weights_and_network(c)
        self.last_ud = self._last


class Envelopes:
    """The min and max of each drawn signal over ``buckets`` equal spans of a run, at every sample.

    The figures draw these (``lo``/``hi`` per bucket, per agent), not the stored rows: every
    extreme of the loop is in them whatever is stored, and they cost buckets × N per signal.
    Signals: ``y``, ``e`` (y_i − y0), ``u``, ``v``, ``obs1``.. (x_{i,k} − x̂_{i,k}, with an
    observer), ``y0`` and ``rms_e`` (the RMS of e over agents).
    """

    def __init__(self, n_samples: int, dt: float, estimate: str | None, order: int, buckets: int = ENVELOPE_BUCKETS):
        self.K, self.dt, self.estimate, self.order = int(n_samples), float(dt), estimate, int(order)
        B = max(1, min(int(buckets), self.K))
        self.edges = np.linspace(0, self.K, B + 1).astype(np.int64)
        self.lo: dict[str, np.ndarray] = {}
        self.hi: dict[str, np.ndarray] = {}
        self.reached = 0  # buckets touched so far

    @classmethod
    def from_signals(cls, signals: dict, estimate: str | None, order: int, buckets: int = ENVELOPE_BUCKETS):
        """The envelopes of stored signals (of the stored rows only)."""
        t = signals["time"]
        dt = float(t[1] - t[0]) if t.size > 1 else 1.0
        env = cls(t.size, dt, estimate, order, buckets)
        env.update(0, signals)
        return env

    def _parts(self, c: dict) -> dict[str, np.ndarray]:
        y, y0 = c["y"], c["y0"]
        e = y - y0[:, None]
        out = {
            "y": y,
            "e": e,
            "u": c["u"],
            "v": c["v"],
            "y0": y0[:, None],
            "rms_e": np.sqrt(np.mean(e**2, axis=1))[:, None],
        }
        if self.estimate is not None and self.estimate in c:
            obs = c["x"] - c[self.estimate]
            for k in range(obs.shape[2]):
                out[f"obs{k + 1}"] = obs[:, :, k]
        return out

    PER_AGENT = ("y", "e", "u", "v")  # then obs1.., per agent; then the two over agents:
    OVER_AGENTS = ("y0", "rms_e")

    def update(self, k0: int, c: dict) -> None:
        rows = c["time"].size
        if rows == 0:
            return
        edges = self.edges
        b0 = int(np.searchsorted(edges, k0, side="right")) - 1
        if self._compiled(c):
            self._update_compiled(k0, b0, c)
            return
        b1 = int(np.searchsorted(edges, k0 + rows - 1, side="right")) - 1
        starts = np.maximum(edges[b0 : b1 + 1], k0) - k0
        B = edges.size - 1
        for name, arr in self._parts(c).items():
            lo = np.minimum.reduceat(arr, starts, axis=0)
            hi = np.maximum.reduceat(arr, starts, axis=0)
            if name not in self.lo:
                self.lo[name] = np.full((B, arr.shape[1]), np.inf)
                self.hi[name] = np.full((B, arr.shape[1]), -np.inf)
            np.minimum(self.lo[name][b0 : b1 + 1], lo, out=self.lo[name][b0 : b1 + 1])
            np.maximum(self.hi[name][b0 : b1 + 1], hi, out=self.hi[name][b0 : b1 + 1])
        self.reached = max(self.reached, b1 + 1)

    def _compiled(self, c: dict) -> bool:
        """Whether this chunk goes to the compiled kernel: the standard signals (not a subclass's
        own ``_parts``), float64, compiled code available."""
        if type(self)._parts is not Envelopes._parts or "numba" not in sys.modules:
            return False
        if self.lo and not hasattr(self, "_lo"):  # begun by the numpy path: stay on it
            return False
        from controllers._jit import JIT_DISABLED

        return not JIT_DISABLED and all(c[n].dtype == np.float64 for n in ("y", "y0", "u", "v", "x"))

    def _update_compiled(self, k0: int, b0: int, c: dict) -> None:
        """:meth:`update` in one pass (:func:`arms.kernels.envelope_chunk`): the same buckets, minima
        and maxima (the RMS over agents summed in order, not pairwise: equal to ~1e-16)."""
        from .kernels import envelope_chunk

        est = c.get(self.estimate) if self.estimate is not None else None
        n_obs = 0 if est is None else est.shape[2]
        if not self.lo:
            B, N = self.edges.size - 1, c["y"].shape[1]
            names = [*self.PER_AGENT, *(f"obs{k + 1}" for k in range(n_obs))]
            self._lo, self._hi = np.full((len(names), B, N), np.inf), np.full((len(names), B, N), -np.inf)
            self._lo1, self._hi1 = np.full((2, B, 1), np.inf), np.full((2, B, 1), -np.inf)
            for s, name in enumerate(names):
                self.lo[name], self.hi[name] = self._lo[s], self._hi[s]
            for s, name in enumerate(self.OVER_AGENTS):
                self.lo[name], self.hi[name] = self._lo1[s], self._hi1[s]
        x = c["x"]
        b1 = envelope_chunk(
            k0,
            b0,
            self.edges,
            c["y"],
            c["y0"],
            c["u"],
            c["v"],
            x,
            x if est is None else est,
            n_obs,
            self._lo,
            self._hi,
            self._lo1[:, :, 0],
            self._hi1[:, :, 0],
        )
        self.reached = max(self.reached, int(b1) + 1)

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


def compute_metrics(scn, prep, acc: MetricsAccumulator, steps: int, wall: float, failure) -> dict:
    """The metrics of ``metrics.json`` (see docs/cli.md)."""
    import platform

    import mujoco

    from . import __version__

    dt, T = scn.simulation.dt, scn.simulation.duration
    nan = float("nan")
    sim_time = steps * dt
    have = steps > 0
    win = acc.n_win > 0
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
        "settle_window": [acc.t0, acc.t1],
        "rms_tracking_error_settled": float(np.max(np.sqrt(acc.sq_win / acc.n_win))) if win else nan,
        "worst_agent": int(np.argmax(acc.sq_win if win else acc.sq_tot)) + 1 if have else None,
        "max_abs_tracking_error_settled": acc.max_win if win else nan,
        "rms_tracking_error_total": float(np.max(np.sqrt(acc.sq_tot / acc.n_tot))) if have else nan,
        "max_observer_error_settled": acc.obs_win if (win and acc.estimate) else nan,
        "max_abs_control": acc.max_ud if have else nan,
        "max_abs_torque": acc.max_u if have else nan,
        "max_abs_torque_settled": acc.max_u_win if win else nan,
        "max_abs_applied_torque_settled": acc.max_applied_win if win else nan,
        "control_total_variation_per_s": float(np.max(acc.tv)) / sim_time if have else nan,
        "hysteresis_inverse_max_error": acc.max_inv if have else nan,
        "max_abs_state": acc.max_x if have else nan,
        "max_W_norm": acc.max_w if have else nan,
        "all_signals_finite": acc.finite,
    }
    ideal = acc.age_n == 0  # the ideal network records no statistics: every message, at once
    out["network"] = {
        "model": "ideal" if ideal else scn.network.model,
        "delivered_fraction": 1.0 if ideal else (acc.arrived / acc.sent if acc.sent else float("nan")),
        "mean_message_age_s": 0.0 if ideal else acc.age_sum / acc.age_n,
        "max_message_age_s": 0.0 if ideal else acc.age_max,
        "messages_sent": None if ideal else acc.sent,
    }
    if prep.network.info.get("schedule"):
        out["network"]["schedule"] = prep.network.info["schedule"]
    extra = getattr(prep.built.kind, "metrics", None)
    if extra is not None:
        out.update(extra(scn.controller))
    out.update(
        {
            "engine_warnings": prep.plant.warnings(),
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else float("inf"),
            "success": failure is None,
            "message": "ok" if failure is None else failure.message,
            "failure": None if failure is None else failure.as_dict(),
            "versions": {
                "arms": __version__,
                "python": platform.python_version(),
                "numpy": np.__version__,
                "mujoco": mujoco.__version__,
            },
            "argv": sys.argv[1:],
        }
    )
    return out
