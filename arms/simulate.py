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

__all__ = ["RunResult", "simulate", "make_plant", "MetricsAccumulator"]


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
        """Write ``signals.npz`` byte for byte reproducibly (fixed zip timestamps)."""
        save_npz(path, self.signals)


def save_npz(path, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez`` but deterministic: same arrays, same bytes (zip entries carry a
    fixed date instead of the current time).  Readable by ``np.load``."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)


def arm_params(scn: Scenario) -> RobotArmParams:
    s = scn.section("arm")
    s.pop("link_length")
    return RobotArmParams(**s)


def make_plant(scn: Scenario, kind: str):
    """The plant of ``kind`` ("analytic" or "mujoco") for this scenario."""
    kind = scn.check_plant(kind)
    n_agents = scn.graph().n_agents
    if kind == "mujoco":
        from .plants.mujoco_arms import MujocoArmPlant

        return MujocoArmPlant.from_scenario(scn, n_agents)
    if scn["plant.model"] == "numerical_mas":
        return AnalyticPlant(numerical_mas_rhs, None, n_agents, 3, scn["plant.substeps"])
    return AnalyticPlant(robot_arm_rhs, arm_params(scn), n_agents, 2, scn["plant.substeps"])


def initial_conditions(scn: Scenario, n_agents: int):
    """Seeded normal initial conditions x(0), Ŵ(0), M̂_1(0), Δ̂_1(0) (Sect. 4)."""
    n = scn.order
    rng = np.random.default_rng(scn["simulation.seed"])
    p, p1 = scn["controller.psi.nodes"], scn["controller.phi.nodes"]
    x0 = rng.normal(0.0, scn["initial.x_std"], size=(n_agents, n))
    W0 = rng.normal(0.0, scn["initial.W_std"], size=(n_agents, n, p))
    M10 = rng.normal(0.0, scn["initial.M1_std"], size=(n_agents, p1))
    D10 = np.abs(rng.normal(0.0, scn["initial.Delta1_std"], size=n_agents))
    return x0, W0, M10, D10


def _signal_shapes(N: int, n: int) -> dict[str, tuple]:
    return {
        "time": (),
        "y": (N,),
        "y0": (),
        "y0dot": (),
        "x": (N, n),
        "xhat": (N, n),
        "z": (N, n),
        "u_d": (N,),
        "v": (N,),
        "u": (N,),
        "theta": (N,),
        "Delta1": (N,),
        "W_norm": (N, n),
        "M1_norm": (N,),
    }


def simulate(
    scn: Scenario,
    plant_kind: str | None = None,
    *,
    progress: bool = True,
    recorder=None,
    root: str = "",
    chunk_steps: int = 2000,
) -> RunResult:
    """Run the closed loop of ``scn`` on ``plant_kind`` and return a :class:`RunResult`.

    Signals are produced in chunks of ``chunk_steps`` samples.  Each chunk updates the
    metrics (at full rate), goes to ``recorder`` (an :class:`arms.recording.RunRecorder`,
    under entity root ``root``) and is kept, decimated by ``simulation.store_every``, for
    ``signals.npz``; memory therefore grows only with what is stored.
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
    Y0, Y0D = scn.leader(np.arange(K) * dt)
    bounds = (scn["bounds.max_abs_state"], scn["bounds.max_abs_control"], scn["bounds.max_abs_weight"])
    use_euler_inverse = scn["controller.inverse"] == "euler"
    store_every = scn["simulation.store_every"]

    x0, W0, M10, D10 = initial_conditions(scn, N)
    noise_rng = np.random.default_rng([scn["simulation.seed"], 1])
    plant.reset(x0, 0.0)
    xhat0 = np.zeros((N, n))
    y = plant.output()
    if scn["initial.xhat"] == "measured":
        xhat0[:, 0] = y
    cs = bs.initial_state(cp, xhat0, W0, M10, D10, y, y, xhat0[:, 1], Y0[0], Y0D[0])
    inv, act = hyst_state(N), hyst_state(N)
    ud_prev = np.zeros(N)

    C = max(1, min(int(chunk_steps), K))
    shapes = _signal_shapes(N, n)
    buf = {name: np.empty((C, *shape)) for name, shape in shapes.items()}
    stored: dict[str, list] = {name: [] for name in shapes}
    acc = MetricsAccumulator(scn.settle_window, N)
    rec_time = 0.0
    if recorder is not None:
        t_rec = time.perf_counter()
        recorder.begin_run(root, scn, graph, kind)
        rec_setup = time.perf_counter() - t_rec
    else:
        rec_setup = 0.0

    def flush(k_end: int, rows: int) -> float:
        chunk = {name: b[:rows] for name, b in buf.items()}
        acc.update(chunk)
        k0 = k_end - rows
        keep = (np.arange(k0, k_end) % store_every) == 0
        for name, b in chunk.items():
            stored[name].append(b[keep].copy())
        if recorder is None:
            return 0.0
        t_rec = time.perf_counter()
        recorder.log_chunk(root, chunk)
        return time.perf_counter() - t_rec

    kernel = _kernel(scn, cp, cs, hp_ctrl, hp_plant, bounds)  # compiles (or loads) before the clock starts
    failure: dict = {}
    bar = Progress(K, label=f"{scn.name} on {kind}", enabled=progress)
    t_start = time.perf_counter()
    k_done = 0
    j = 0

    def reference_loop():
        """The closed loop on the numpy reference (controllers.backstepping + hysteresis)."""
        nonlocal cs, inv, act, ud_prev
        rec, j, k_done, t, failure = 0.0, 0, 0, 0.0, {}
        try:
            for k in range(K):
                t = k * dt
                y0, y0d = Y0[k], Y0D[k]
                y_true = plant.output()
                y = y_true + noise_rng.normal(0.0, noise_std, N) if noise_std > 0 else y_true
                x = plant.state()
                cs_new, u_d, info = bs.step(cp, cs, y, y, cs.xhat[:, 1], y0, y0d)
                if use_euler_inverse:
                    inv, v = inverse_step_euler(hp_ctrl, inv, u_d, ud_prev)
                else:
                    inv, v = inverse_step(hp_ctrl, inv, u_d)
                act, u = bouc_wen_step(hp_plant, act, v)
                buf["time"][j] = t
                buf["y"][j] = y_true
                buf["y0"][j] = y0
                buf["y0dot"][j] = y0d
                buf["x"][j] = x
                buf["xhat"][j] = cs.xhat
                buf["z"][j] = info.z
                buf["u_d"][j] = u_d
                buf["v"][j] = v
                buf["u"][j] = u
                buf["theta"][j] = act.theta
                buf["Delta1"][j] = cs.Delta1
                buf["W_norm"][j] = np.linalg.norm(cs.W, axis=2)
                buf["M1_norm"][j] = np.linalg.norm(cs.M1, axis=1)
                j += 1
                k_done = k + 1
                failure = _check(t, x, u_d, v, u, cs_new, bounds, plant)
                if failure:
                    break
                plant.step(u, t, dt)
                cs, ud_prev = cs_new, u_d
                if j == C:
                    rec += flush(k_done, j)
                    j = 0
                bar.update(k_done)
        except (ArithmeticError, RuntimeError, ValueError, FloatingPointError) as exc:
            failure = _exception_failure(exc, t)
        return k_done, j, failure, rec

    try:
        if kernel is not None:
            k_done, j, failure, rec_loop = _fast_loop(
                kernel, plant, K, dt, Y0, Y0D, noise_std, noise_rng, buf, C, bounds, flush, bar
            )
        else:
            k_done, j, failure, rec_loop = reference_loop()
        rec_time += rec_loop
        if not failure:
            failure = _check_final(plant, T)
    finally:
        bar.close()
        if j:
            rec_time += flush(k_done, j)
        if recorder is not None:
            t_rec = time.perf_counter()
            recorder.flush(root)
            rec_time += time.perf_counter() - t_rec
    wall = time.perf_counter() - t_start - rec_time
    sig = {name: (np.concatenate(parts) if parts else np.empty((0, *shapes[name]))) for name, parts in stored.items()}
    success = not failure
    message = "ok" if success else _failure_message(failure)
    metrics = compute_metrics(scn, kind, acc, k_done, wall, success, message, plant)
    metrics["recording_wall_time_s"] = rec_time + rec_setup
    metrics["recording_setup_s"] = rec_setup
    res = RunResult(scn, kind, sig, metrics, success, message, failure)
    if recorder is not None:
        recorder.end_run(root, metrics)
    return res


def _kernel(scn, cp, cs, hp_ctrl, hp_plant, bounds):
    """The compiled loop kernel for this run, or None for the numpy reference."""
    backend = scn["simulation.backend"]
    if backend == "numpy":
        return None
    from controllers.kernel import KernelLoop, supported

    why = supported(cp, hp_ctrl, hp_plant, scn["controller.inverse"])
    if why is None:
        return KernelLoop(cp, cs, hp_ctrl, hp_plant, bounds)
    if backend == "numba":
        raise ScenarioError(f"simulation.backend = 'numba': not available for this scenario ({why})")
    return None


def _fast_loop(kernel, plant, K, dt, Y0, Y0D, noise_std, noise_rng, buf, C, bounds, flush, bar):
    """The closed loop with the compiled kernel: per sample, one kernel call and one plant step.

    Returns (samples done, rows pending in the chunk buffer, failure, recording time).
    """
    N = kernel.N
    kernel.bind(buf)
    b_time, b_y, b_y0, b_y0d, b_x, b_u = buf["time"], buf["y"], buf["y0"], buf["y0dot"], buf["x"], buf["u"]
    rec_time = 0.0
    failure: dict = {}
    j = k_done = 0
    t = 0.0
    try:
        for k in range(K):
            t = k * dt
            y_true = plant.output()
            y = y_true + noise_rng.normal(0.0, noise_std, N) if noise_std > 0 else y_true
            x = plant.state(b_x[j])  # written into the chunk buffer
            b_time[j] = t
            b_y[j] = y_true
            b_y0[j] = Y0[k]
            b_y0d[j] = Y0D[k]
            code = kernel.step(y, Y0[k], Y0D[k], j)
            j += 1
            k_done = k + 1
            if code:
                failure = _kernel_failure(kernel, code, buf, j - 1, bounds, t, x)
                break
            w = plant.warnings()
            if w:
                failure = _warning_failure(w, t)
                break
            plant.step(b_u[j - 1], t, dt)
            if j == C:
                rec_time += flush(k_done, j)
                j = 0
            bar.update(k_done)
    except (ArithmeticError, RuntimeError, ValueError, FloatingPointError) as exc:
        failure = _exception_failure(exc, t)
    return k_done, j, failure, rec_time


def _kernel_failure(kernel, code: int, buf: dict, row: int, bounds, t: float, x: np.ndarray) -> dict:
    name, agent = kernel.decode(code)
    arrays = {
        "u_d": (buf["u_d"][row], 1),
        "v": (buf["v"][row], 1),
        "u": (buf["u"][row], 1),
        "xhat": (kernel.xhat, 0),
        "W": (kernel.W, 2),
        "M1": (kernel.M1, 2),
        "Delta1": (kernel.D1, 2),
        "x": (x, 0),
    }
    arr, which = arrays[name]
    vals = np.ravel(arr[agent - 1])
    bad = ~(np.abs(vals) <= bounds[which])
    val = float(vals[np.argmax(bad)])
    return {
        "agent": agent,
        "signal": name,
        "value": val,
        "time": t,
        "reason": "non-finite" if not np.isfinite(val) else f"|value| > bound {bounds[which]:g}",
    }


def _warning_failure(w: dict, t: float) -> dict:
    name = next(iter(w))
    return {
        "agent": None,
        "signal": f"mujoco warning {name}",
        "value": float(w[name]),
        "time": t,
        "reason": "physics engine warning",
    }


def _exception_failure(exc: Exception, t: float) -> dict:
    """A numerical failure inside a step: stop like a divergence, keep what was done."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return {"agent": None, "signal": type(exc).__name__, "value": float("nan"), "time": t, "reason": text}


def _check(t, x, u_d, v, u, cs, bounds, plant) -> dict:
    """Stop reasons at one sample: non-finite or out-of-bound signals, engine warnings."""
    max_state, max_ctrl, max_weight = bounds
    checks = [
        ("x", x.reshape(x.shape[0], -1), max_state),
        ("u_d", u_d[:, None], max_ctrl),
        ("v", v[:, None], max_ctrl),
        ("u", u[:, None], max_ctrl),
    ]
    if cs is not None:
        checks += [
            ("xhat", cs.xhat, max_state),
            ("W", cs.W.reshape(cs.W.shape[0], -1), max_weight),
            ("M1", cs.M1, max_weight),
            ("Delta1", cs.Delta1[:, None], max_weight),
        ]
    for name, arr, bound in checks:
        bad = ~(np.abs(arr) <= bound)  # also true for NaN
        if bad.any():
            i, jj = np.argwhere(bad)[0]
            val = float(arr[i, jj])
            return {
                "agent": int(i) + 1,
                "signal": name,
                "value": val,
                "time": t,
                "reason": "non-finite" if not np.isfinite(val) else f"|value| > bound {bound:g}",
            }
    w = plant.warnings()
    return _warning_failure(w, t) if w else {}


def _check_final(plant, T: float) -> dict:
    w = plant.warnings()
    if w:
        return _warning_failure(w, T)
    if not np.all(np.isfinite(plant.state())):
        return {"agent": None, "signal": "x", "value": float("nan"), "time": T, "reason": "non-finite final state"}
    return {}


def _failure_message(f: dict) -> str:
    who = f"agent {f['agent']}" if f.get("agent") else "plant"
    return f"diverged at t = {f['time']:.4f} s: {who}, signal {f['signal']} = {f['value']:.6g} ({f['reason']})"


class MetricsAccumulator:
    """Running metrics over chunks of signals, at full rate (independent of storage)."""

    def __init__(self, window: tuple[float, float], n_agents: int):
        self.t0, self.t1 = window
        z = np.zeros(n_agents)
        self.sq_win, self.n_win, self.max_win = z.copy(), 0, 0.0
        self.sq_tot, self.n_tot = z.copy(), 0
        self.obs_win = 0.0
        self.max_ud = self.max_u = self.max_inv = self.max_x = self.max_w = 0.0
        self.tv = z.copy()
        self.last_ud = None

    def update(self, c: dict) -> None:
        if c["time"].size == 0:
            return
        err = c["y"] - c["y0"][:, None]
        win = (c["time"] >= self.t0) & (c["time"] <= self.t1)
        self.sq_tot += np.sum(err**2, axis=0)
        self.n_tot += err.shape[0]
        if win.any():
            e = err[win]
            self.sq_win += np.sum(e**2, axis=0)
            self.n_win += e.shape[0]
            self.max_win = max(self.max_win, float(np.max(np.abs(e))))
            self.obs_win = max(self.obs_win, float(np.max(np.abs(c["x"][win] - c["xhat"][win]))))
        ud = c["u_d"]
        self.max_ud = max(self.max_ud, float(np.max(np.abs(ud))))
        self.max_u = max(self.max_u, float(np.max(np.abs(c["u"]))))
        self.max_inv = max(self.max_inv, float(np.max(np.abs(c["u"] - ud))))
        self.max_x = max(self.max_x, float(np.max(np.abs(c["x"]))))
        self.max_w = max(self.max_w, float(np.max(c["W_norm"])))
        if self.last_ud is not None:
            self.tv += np.abs(ud[0] - self.last_ud)
        self.tv += np.sum(np.abs(np.diff(ud, axis=0)), axis=0)
        self.last_ud = ud[-1].copy()


def compute_metrics(
    scn: Scenario, kind: str, acc: MetricsAccumulator, steps: int, wall: float, success: bool, message: str, plant
) -> dict:
    """The metrics of ``metrics.json`` (see docs/cli.md)."""
    import platform

    import mujoco

    dt, T = scn["simulation.dt"], scn["simulation.duration"]
    nan = float("nan")
    sim_time = steps * dt
    have = steps > 0
    win = acc.n_win > 0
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
        "n_agents": int(acc.sq_tot.size),
        "order": scn.order,
        "settle_window": [acc.t0, acc.t1],
        "rms_tracking_error_settled": float(np.max(np.sqrt(acc.sq_win / acc.n_win))) if win else nan,
        "max_abs_tracking_error_settled": acc.max_win if win else nan,
        "rms_tracking_error_total": float(np.max(np.sqrt(acc.sq_tot / acc.n_tot))) if have else nan,
        "max_observer_error_settled": acc.obs_win if win else nan,
        "max_abs_control": acc.max_ud if have else nan,
        "max_abs_torque": acc.max_u if have else nan,
        "control_total_variation_per_s": float(np.max(acc.tv)) / sim_time if have else nan,
        "hysteresis_inverse_max_error": acc.max_inv if have else nan,
        "max_abs_state": acc.max_x if have else nan,
        "max_W_norm": acc.max_w if have else nan,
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
