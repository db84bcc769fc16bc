"""The sampled-data closed loop and its result object.

Per control sample t_k = k·dt, for all agents at once:

1. measure y_i (the plant's output, plus sensor noise on the MuJoCo plant if set);
2. every agent broadcasts its message (y_i, x̂_{i,2}); the controllers step (16)–(41)
   and give u_d;
3. the controller-side inverse gives v = H^I(u_d) (6)–(7);
4. the plant-side Bouc–Wen element gives u = H(v) (3)–(5), the actuator torque;
5. the plant advances to t_{k+1} with u held.

A non-finite value, a value beyond the scenario's bounds or an engine warning
stops the run; the samples up to then are kept and the result says why.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from controllers import backstepping as bs
from controllers.hysteresis import bouc_wen_step, inverse_step, inverse_step_euler
from controllers.hysteresis import initial_state as hyst_state
from controllers.observer import lyapunov_P

from .plants.analytic import AnalyticPlant, RobotArmParams, numerical_mas_rhs, robot_arm_rhs
from .progress import Progress
from .scenario import Scenario, ScenarioError

__all__ = ["RunResult", "simulate", "make_plant", "SIGNAL_NAMES"]

SIGNAL_NAMES = ("time", "y", "y0", "y0dot", "x", "xhat", "z", "u_d", "v", "u", "theta", "Delta1", "W_norm", "M1_norm")


@dataclass
class RunResult:
    """One run: signals by name (arrays over time × agents), metrics, success, message."""

    scenario: Scenario
    plant: str
    signals: dict[str, np.ndarray]
    metrics: dict
    success: bool
    message: str
    failure: dict = field(default_factory=dict)

    @property
    def time(self) -> np.ndarray:
        return self.signals["time"]

    def save_signals(self, path) -> None:
        np.savez(path, **self.signals)


def arm_params(scn: Scenario) -> RobotArmParams:
    s = scn.section("arm")
    s.pop("link_length")
    return RobotArmParams(**s)


def make_plant(scn: Scenario, kind: str):
    """The plant of ``kind`` ("analytic" or "mujoco") for this scenario."""
    n_agents = scn.graph().n_agents
    if kind == "analytic":
        if scn["plant.model"] == "numerical_mas":
            return AnalyticPlant(numerical_mas_rhs, None, n_agents, 3, scn["plant.substeps"])
        return AnalyticPlant(robot_arm_rhs, arm_params(scn), n_agents, 2, scn["plant.substeps"])
    if kind == "mujoco":
        if scn["plant.model"] != "robot_arm":
            raise ScenarioError(f"--plant mujoco needs plant.model = 'robot_arm', scenario has {scn['plant.model']!r}")
        from .plants.mujoco_arms import MujocoArmPlant

        return MujocoArmPlant.from_scenario(scn, n_agents)
    raise ScenarioError(f"unknown plant {kind!r}: use 'analytic' or 'mujoco'")


def initial_conditions(scn: Scenario, n_agents: int):
    """Seeded normal initial conditions x(0), Ŵ(0), M̂_1(0), Δ̂_1(0) (Sect. 4)."""
    n = scn.order
    rng = np.random.default_rng(scn["simulation.seed"])
    p, p1 = scn["controller.psi.nodes"], scn["controller.phi.nodes"]
    x0 = rng.normal(0.0, scn["initial.x_std"], size=(n_agents, n))
    W0 = rng.normal(0.0, scn["initial.W_std"], size=(n_agents, n, p))
    M10 = rng.normal(0.0, scn["initial.M1_std"], size=(n_agents, p1))
    D10 = np.abs(rng.normal(0.0, scn["initial.Delta1_std"], size=n_agents))
    return x0, W0, M10, D10, rng


def simulate(scn: Scenario, plant_kind: str | None = None, *, progress: bool = True, sink=None) -> RunResult:
    """Run the closed loop of ``scn`` on ``plant_kind`` and return a :class:`RunResult`.

    ``sink`` (optional) receives chunks of signals as they are produced, see
    :mod:`arms.recording`; it is closed in every case.
    """
    kind = plant_kind or scn["plant.default"]
    graph = scn.graph()
    cp = scn.controller(graph)
    hp_ctrl = scn.hysteresis()
    plant = make_plant(scn, kind)
    hp_plant = scn.plant_hysteresis() if kind == "mujoco" else hp_ctrl
    noise_std = scn["reality.sensor_noise_std"] if kind == "mujoco" else 0.0
    N, n = graph.n_agents, scn.order
    dt, T = scn["simulation.dt"], scn["simulation.duration"]
    K = int(round(T / dt))
    leader = scn.leader()
    max_state, max_ctrl = scn["bounds.max_abs_state"], scn["bounds.max_abs_control"]
    use_euler_inverse = scn["controller.inverse"] == "euler"

    x0, W0, M10, D10, rng = initial_conditions(scn, N)
    noise_rng = np.random.default_rng([scn["simulation.seed"], 1])
    plant.reset(x0, 0.0)
    xhat0 = np.zeros((N, n))
    y = plant.output()
    if scn["initial.xhat"] == "measured":
        xhat0[:, 0] = y
    y0, y0d = leader(0.0)
    cs = bs.initial_state(cp, xhat0, W0, M10, D10, y, y, xhat0[:, 1], y0, y0d)
    inv, act = hyst_state(N), hyst_state(N)
    ud_prev = np.zeros(N)

    sig = {
        "time": np.empty(K),
        "y": np.empty((K, N)),
        "y0": np.empty(K),
        "y0dot": np.empty(K),
        "x": np.empty((K, N, n)),
        "xhat": np.empty((K, N, n)),
        "z": np.empty((K, N, n)),
        "u_d": np.empty((K, N)),
        "v": np.empty((K, N)),
        "u": np.empty((K, N)),
        "theta": np.empty((K, N)),
        "Delta1": np.empty((K, N)),
        "W_norm": np.empty((K, N, n)),
        "M1_norm": np.empty((K, N)),
    }
    failure: dict = {}
    bar = Progress(K, label=f"{scn.name} on {kind}", enabled=progress)
    t_start = time.perf_counter()
    k_done = 0
    try:
        for k in range(K):
            t = k * dt
            y0, y0d = leader(t)
            y_true = plant.output()
            y = y_true + noise_rng.normal(0.0, noise_std, N) if noise_std > 0 else y_true
            x = plant.state()
            cs_new, u_d, info = bs.step(cp, cs, y, y, cs.xhat[:, 1], y0, y0d)
            if use_euler_inverse:
                inv, v = inverse_step_euler(hp_ctrl, inv, u_d, ud_prev)
            else:
                inv, v = inverse_step(hp_ctrl, inv, u_d)
            act, u = bouc_wen_step(hp_plant, act, v)
            sig["time"][k] = t
            sig["y"][k] = y_true
            sig["y0"][k] = y0
            sig["y0dot"][k] = y0d
            sig["x"][k] = x
            sig["xhat"][k] = cs.xhat
            sig["z"][k] = info.z
            sig["u_d"][k] = u_d
            sig["v"][k] = v
            sig["u"][k] = u
            sig["theta"][k] = act.theta
            sig["Delta1"][k] = cs.Delta1
            sig["W_norm"][k] = np.linalg.norm(cs.W, axis=2)
            sig["M1_norm"][k] = np.linalg.norm(cs.M1, axis=1)
            k_done = k + 1
            failure = _check(k, t, x, u_d, v, u, cs_new, max_state, max_ctrl, plant)
            if failure:
                break
            plant.step(u, t, dt)
            cs, ud_prev = cs_new, u_d
            bar.update(k_done)
    finally:
        bar.close()
    wall = time.perf_counter() - t_start
    if not failure and not np.all(np.isfinite(plant.state())):
        failure = {"agent": None, "signal": "x", "value": float("nan"), "time": T, "reason": "non-finite final state"}
    sig = {k: v[:k_done] for k, v in sig.items()}
    success = not failure
    message = "ok" if success else _failure_message(failure)
    metrics = compute_metrics(scn, kind, sig, wall, success, message, plant)
    res = RunResult(scn, kind, sig, metrics, success, message, failure)
    if sink is not None:
        sink(res)
    return res


def _check(k, t, x, u_d, v, u, cs, max_state, max_ctrl, plant) -> dict:
    """Stop reasons: non-finite or out-of-bound signals, engine warnings."""
    checks = (
        ("x", x.reshape(x.shape[0], -1), max_state),
        ("xhat", cs.xhat, max_state),
        ("u_d", u_d[:, None], max_ctrl),
        ("v", v[:, None], max_ctrl),
        ("u", u[:, None], max_ctrl),
        ("W", cs.W.reshape(cs.W.shape[0], -1), max_state),
    )
    for name, arr, bound in checks:
        bad = ~np.isfinite(arr) | (np.abs(arr) > bound)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            return {
                "agent": int(i) + 1,
                "signal": name,
                "value": float(arr[i, j]),
                "time": t,
                "reason": "non-finite" if not np.isfinite(arr[i, j]) else f"|value| > bound {bound:g}",
            }
    w = plant.warnings()
    if any(w.values()):
        name = next(k for k, c in w.items() if c)
        return {
            "agent": None,
            "signal": f"mujoco warning {name}",
            "value": float(w[name]),
            "time": t,
            "reason": "physics engine warning",
        }
    return {}


def _failure_message(f: dict) -> str:
    who = f"agent {f['agent']}" if f.get("agent") else "plant"
    return f"diverged at t = {f['time']:.4f} s: {who}, signal {f['signal']} = {f['value']:.6g} ({f['reason']})"


def compute_metrics(scn: Scenario, kind: str, sig: dict, wall: float, success: bool, message: str, plant) -> dict:
    """The metrics of ``metrics.json`` (see docs/cli.md)."""
    import platform

    import mujoco

    t = sig["time"]
    dt, T = scn["simulation.dt"], scn["simulation.duration"]
    t0, t1 = scn.settle_window
    steps = int(t.size)
    err = sig["y"] - sig["y0"][:, None]
    win = (t >= t0) & (t <= t1)

    def fmax(a):
        return float(np.max(a)) if a.size else float("nan")

    if steps and win.any():
        e = err[win]
        rms_settled = fmax(np.sqrt(np.mean(e**2, axis=0)))
        max_settled = fmax(np.abs(e))
        obs = sig["x"][win] - sig["xhat"][win]
        obs_settled = fmax(np.abs(obs))
    else:
        rms_settled = max_settled = obs_settled = float("nan")
    rms_total = fmax(np.sqrt(np.mean(err**2, axis=0))) if steps else float("nan")
    ud, u = sig["u_d"], sig["u"]
    tv = fmax(np.abs(np.diff(ud, axis=0)).sum(axis=0)) / max(steps * dt, dt) if steps > 1 else 0.0
    sim_time = steps * dt
    P = lyapunov_P(
        np.asarray(scn["controller.l_gain"]), np.diag(scn["controller.Q_diag"]), scn["controller.lyapunov_form"]
    )
    return {
        "scenario": scn.name,
        "scenario_file": scn.source,
        "plant": kind,
        "seed": scn["simulation.seed"],
        "dt": dt,
        "duration": T,
        "steps": steps,
        "simulated_time": sim_time,
        "n_agents": int(sig["y"].shape[1]) if steps else scn.graph().n_agents,
        "order": scn.order,
        "settle_window": [t0, t1],
        "rms_tracking_error_settled": rms_settled,
        "max_abs_tracking_error_settled": max_settled,
        "rms_tracking_error_total": rms_total,
        "max_observer_error_settled": obs_settled,
        "max_abs_control": fmax(np.abs(ud)) if steps else float("nan"),
        "max_abs_torque": fmax(np.abs(u)) if steps else float("nan"),
        "control_total_variation_per_s": float(tv),
        "hysteresis_inverse_max_error": fmax(np.abs(u - ud)) if steps else float("nan"),
        "max_abs_state": fmax(np.abs(sig["x"])) if steps else float("nan"),
        "max_W_norm": fmax(sig["W_norm"]) if steps else float("nan"),
        "lyapunov_P": P.tolist(),
        "engine_warnings": plant.warnings(),
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else float("inf"),
        "success": bool(success),
        "message": message,
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
        },
        "argv": sys.argv[1:],
    }
