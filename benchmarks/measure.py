"""The benchmark's measurements: every figure of docs/performance.md, measured side by side in one run.

:func:`measure` returns plain data (what was run, the raw timings of every repetition); the
report (:mod:`report`) turns it into the tables and the verdicts.  Nothing here judges a figure.

1. The loop, per step: bare ``mj_step`` of the project's N-arm scene (MuJoCo's timers on, as by
   default, and off, as the loop runs it), the run's own physics (its torques replayed through the
   plant's compiled step), and the closed loop on MuJoCo (ideal network, and a network model with
   delay, jitter and loss at N = 12) and on the analytic plant, at N = 12, 100, 1000;
   configurations interleaved, once per repetition.
2. The whole command, as a user runs it (``arms run``, default outputs, warm caches), with and
   without its recording in alternating pairs; one more watched run per N for its peak memory; at
   N = 12 the event trace of one command.
3. The import costs of the numerical stack and of Rerun's SDK, in fresh interpreters.
4. The usual alternatives on Example 2: the closed loop as one ODE for ``solve_ivp``, and the same
   laws as plain Python (``benchmarks/alternatives.py``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numba
import numpy as np
import rerun
from alternatives import plain_python_loop, solve_ivp_closed_loop

from arms.plants.mujoco import no_clock
from arms.scenario import load_scenario
from arms.scene import build_scene
from arms.simulate import prepare, simulate
from controllers.graph import Graph

__all__ = ["measure", "NETWORK_ON", "STACK"]

NETWORK_ON = ["network.delay=0.002", "network.jitter=0.001", "network.loss=0.05"]
STACK = "numpy, msgspec, scipy.linalg, scipy.sparse.csgraph, numba, mujoco"  # what a command imports first


def shallow_digraph(n: int, rng: np.random.Generator) -> Graph:
    """Benchmark topology for large N: a tenth of the followers hear the leader, every other
    follower hears one of them, plus random extra edges (spanning tree, depth 2)."""
    a = np.zeros((n, n))
    b = np.zeros(n)
    pinned = max(1, n // 10)
    b[:pinned] = 4.0
    for i in range(pinned, n):
        a[i, rng.integers(0, pinned)] = 1.0
    extra = rng.random((n, n)) < 2.0 / n
    np.fill_diagonal(extra, False)
    a[extra & (a == 0)] = 0.5
    return Graph(a, b, name=f"shallow{n}")


def bare_mj_step(n: int, steps: int, timers: bool) -> float:
    """Seconds per ``mj_step`` of the N-arm scene at rest (RK4, contacts off), in C: ``mj_step(m, d, nstep)``."""
    m = build_scene(n)
    d = mujoco.MjData(m)
    previous = mujoco.get_mjcb_time()
    if not timers:
        mujoco.set_mjcb_time(no_clock())
    try:
        t = time.perf_counter()
        mujoco.mj_step(m, d, nstep=steps)
        return (time.perf_counter() - t) / steps
    finally:
        mujoco.set_mjcb_time(previous)


@numba.njit
def _replay(plant, torques, dt, applied):
    """The plant's own compiled ``advance`` with given torques, sample after sample."""
    warned = 0
    for k in range(torques.shape[0]):
        warned += plant.advance(plant.PP, plant.IPP, plant.PS, torques[k], k * dt, dt, applied)
    return warned


class RunPhysics:
    """The run's physics alone: the closed loop of ``example2`` with ``sets`` on MuJoCo is run once
    with every sample stored, and :meth:`time` replays its torques through the plant's compiled
    ``advance`` (the same ``mj_step`` calls, controls and disturbance torques, from the same initial
    state, MuJoCo's timers as in the run) with no controller, network or hysteresis: bare
    ``mj_step`` on the trajectory the loop drives."""

    def __init__(self, sets: list[str]):
        self.scn = load_scenario("example2", [*sets, "simulation.store_every=1", "simulation.store_dtype=float64"])
        res = simulate(self.scn, "mujoco", progress=False)
        self.torques = np.ascontiguousarray(res.signals["u"], dtype=float)
        self.q_last = res.signals["y"][-1]
        prep = prepare(self.scn, "mujoco")  # prep owns the engine's data the compiled plant points into
        _replay(prep.plant.compiled(), self.torques[:1], self.scn.simulation.dt, np.zeros(self.torques.shape[1]))

    def time(self) -> tuple[float, float]:
        """(seconds per sample, max |q| difference at the last stored sample, replay against the run)."""
        prep = prepare(self.scn, "mujoco")
        plant = prep.plant.compiled()
        applied = np.zeros(self.torques.shape[1])
        with prep.plant.hold():
            t = time.perf_counter()
            _replay(plant, self.torques[:-1], self.scn.simulation.dt, applied)  # to the last stored sample
            per = (time.perf_counter() - t) / (self.torques.shape[0] - 1)
        return per, float(np.max(np.abs(prep.plant.state()[:, 0] - self.q_last)))


def import_cost(module: str, reps: int = 3) -> tuple[float, float]:
    """(wall, CPU) seconds of ``import module`` in a fresh interpreter, best of ``reps`` (beyond a bare start)."""
    code = (
        f"import time; t = time.perf_counter(); c = time.process_time(); import {module}; "
        "print(time.perf_counter() - t, time.process_time() - c)"
    )
    best = (math.inf, math.inf)
    for _ in range(reps):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
        best = min(best, (float(out[0]), float(out[1])))
    return best


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"Machine: {cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, numpy {np.__version__}, "
        f"numba {numba.__version__}, mujoco {mujoco.__version__}, rerun-sdk {rerun.__version__}."
    )


def tree_memory(pid: int) -> int:
    """Memory of ``pid`` and all its descendants: their summed PSS (from /proc; RSS where PSS is unreadable)."""
    procs = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                st = Path(f"/proc/{name}/stat").read_text().rsplit(")", 1)[1].split()
                procs[int(name)] = (int(st[1]), int(st[21]) * os.sysconf("SC_PAGE_SIZE"))
            except (OSError, IndexError, ValueError):
                pass
    tree, grew = {pid}, True
    while grew:
        grew = False
        for p, (pp, _) in procs.items():
            if pp in tree and p not in tree:
                tree.add(p)
                grew = True
    total = 0
    for p in tree:  # proportional set size: pages shared with a forked child count once, not twice
        try:
            rollup = Path(f"/proc/{p}/smaps_rollup").read_text()
            total += int(next(line for line in rollup.splitlines() if line.startswith("Pss:")).split()[1]) * 1024
        except (OSError, StopIteration, ValueError):
            total += procs.get(p, (0, 0))[1]
    return total


def command(args: list[str], out: Path, trace: Path | None = None, memory: bool = False) -> dict:
    """Run ``arms ARGS --out OUT`` as a user would: its wall time, its loop's, its outputs' size and,
    with ``memory``, its processes' peak memory (read every 20 ms, which slows the command: the timed
    runs do not watch it)."""
    env = dict(os.environ)
    if trace is not None:
        env["ARMS_OUTPUTS_TRACE"] = str(trace)
        trace.write_text(f"{time.time():.4f} shell launch\n")
    exe = Path(sys.executable).with_name("arms")
    cmd = [str(exe) if exe.is_file() else "arms", *args, "--out", str(out), "--no-progress"]
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True)
    peak = 0
    while memory and p.poll() is None:
        peak = max(peak, tree_memory(p.pid))
        time.sleep(0.02)
    _, err = p.communicate()
    wall = time.perf_counter() - t
    if trace is not None:
        with open(trace, "a") as fh:
            fh.write(f"{time.time():.4f} shell end\n")
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    rrd = out / "run.rrd"
    keep = ("wall_time_s", "real_time_factor", "command_wall_time_s", "command_real_time_factor")
    return {
        "wall": wall,
        "loop": m["wall_time_s"],
        "peak": peak,
        "size": size,
        "rrd": rrd.stat().st_size if rrd.exists() else 0,
        "metrics": {k: m[k] for k in keep},
    }


def timeline(trace: Path) -> list[tuple[str, float]]:
    """(phase, seconds) of a traced command, from its event trace."""
    ev = [(float(t), rest.strip()) for t, rest in (ln.split(None, 1) for ln in trace.read_text().splitlines())]
    t0 = ev[0][0]

    def at(what: str, last: bool = False) -> float:
        hits = [t for t, w in ev if w == what]
        return (hits[-1] if last else hits[0]) - t0

    first_rows = at("main send rows")
    return [
        ("start, imports, scenario (to the output process's first message)", at("main send open")),
        ("controller, plant and network built, first chunk ready", first_rows - at("main send open")),
        ("the loop (first to last chunk handed on)", at("main send end") - first_rows),
        ("signals and metrics written, figures handed on", at("main send close") - at("main send end")),
        ("waiting for the output process (figures)", at("child done") - at("main send close")),
        ("the command's exit", at("shell end") - at("child done")),
    ]


def _note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# -- the four parts -----------------------------------------------------------------------------------
def measure_loop(sizes: dict[int, float], graphs: dict[int, Path], reps: int) -> dict:
    """Seconds per step of every configuration at every N, one list entry per repetition."""
    dt = load_scenario("example2").simulation.dt

    def sets(n: int, dur: float) -> list[str]:
        return [f"simulation.duration={dur}", *([f'graph.file="{graphs[n]}"'] if n != 12 else [])]

    for plant in ("mujoco", "analytic"):  # warm-up (loads the compiled kernels) outside the measurement
        simulate(load_scenario("example2", ["simulation.duration=0.01", *NETWORK_ON]), plant, progress=False)
        simulate(load_scenario("example2", ["simulation.duration=0.01"]), plant, progress=False)
    configs = []
    for n in sizes:
        configs += [("bare", n), ("bare-no-timers", n), ("physics", n), ("mujoco", n), ("analytic", n)]
        if n == 12:
            configs.append(("mujoco-network", n))
    scns = {
        (kind, n): load_scenario("example2", sets(n, d) + (NETWORK_ON if kind == "mujoco-network" else []))
        for n, d in sizes.items()
        for kind in ("mujoco", "analytic", "mujoco-network")
    }
    physics = {n: RunPhysics(sets(n, d)) for n, d in sizes.items()}
    times: dict[str, list[float]] = {f"{k}:{n}": [] for k, n in configs}
    replay_gap = 0.0
    for rep in range(reps):
        for kind, n in configs:
            steps = int(round(sizes[n] / dt))
            if kind == "physics":
                per, gap = physics[n].time()
                replay_gap = max(replay_gap, gap)
            elif kind in ("bare", "bare-no-timers"):
                per = bare_mj_step(n, steps, timers=kind == "bare")
            else:
                res = simulate(scns[(kind, n)], "analytic" if kind == "analytic" else "mujoco", progress=False)
                assert res.success, res.message
                per = res.metrics["wall_time_s"] / res.metrics["steps"]
            times[f"{kind}:{n}"].append(per)
        _note(f"loop: repetition {rep + 1}/{reps} done")
    return {"dt": dt, "sizes": sizes, "per_step": times, "replay_gap": replay_gap}


def measure_command(ns: tuple[int, ...], graphs: dict[int, Path], duration: float, reps: int, tmp: Path) -> dict:
    """The whole command at each N: alternating pairs with and without the recording, a watched run
    for the peak memory, bare ``mj_step`` over the same steps, and at N = 12 one traced command."""
    extra = {
        12: [],
        100: ["--set", f'graph.file="{graphs[100]}"'],
        1000: ["--plant", "analytic", "--set", f'graph.file="{graphs[1000]}"'],
    }
    dt = load_scenario("example2").simulation.dt
    trace = tmp / "trace.txt"
    out: dict = {"duration": duration, "runs": {}, "memory": {}, "bare": {}}
    for n in ns:
        run = ["run", "example2", *extra[n], "--duration", f"{duration:g}"]
        pairs = []
        for r in range(reps):  # with and without the recording in turn: the machine's drift hits both alike
            traced = trace if (n == 12 and r == reps - 1) else None
            with_rec = command(run, tmp / f"cmd{n}-1-{r}", traced)
            without = command([*run, "--no-rrd"], tmp / f"cmd{n}-0-{r}")
            pairs.append({"recording": with_rec, "none": without})
        out["runs"][n] = pairs
        out["memory"][n] = command(run, tmp / f"mem{n}", memory=True)
        out["bare"][n] = bare_mj_step(n, int(round(duration / dt)), timers=True) * int(round(duration / dt))
        _note(f"command N = {n}: {reps} pairs with and without recording, and one for its memory: done")
    out["timeline"] = timeline(trace) if trace.exists() else []
    return out


def measure_alternatives(T: float, Tp: float, reps: int) -> dict:
    """solve_ivp at three tolerances and ours at three steps (tracking and wall time), and the loop as
    plain Python against compiled, per step."""
    ivp = []
    for rtol in (1e-2, 1e-3, 1e-5):
        scn = load_scenario("example2", [f"simulation.duration={T}"])
        r = solve_ivp_closed_loop(scn, rtol)
        rms = float("nan")
        if r["success"]:
            e = r["y"] - scn.leader_signal(r["time"])[0][:, None]
            w = r["time"] >= T / 2
            rms = float(np.sqrt((e[w] ** 2).mean(axis=0)).max())
        ivp.append({"rtol": rtol, "wall": r["wall"], "rms": rms, "nfev": r["nfev"]})
    ours = []
    for step in (1e-3, 2e-3, 5e-3):
        scn = load_scenario("example2", [f"simulation.duration={T}", f"simulation.dt={step}", "plant.substeps=1"])
        walls, rms = [], float("nan")
        for _ in range(reps):
            res = simulate(scn, "analytic", progress=False)
            walls.append(res.metrics["wall_time_s"])
            rms = res.metrics["rms_tracking_error_settled"] if res.success else float("nan")
        ours.append({"dt": step, "walls": walls, "rms": rms})
    psets = [f"simulation.duration={Tp}"]
    scn = load_scenario("example2", psets)
    plain, compiled = [], []
    for _ in range(reps):
        r = plain_python_loop("example2", "mujoco", psets)
        plain.append(r["wall"] / r["steps"])
        res = simulate(scn, "mujoco", progress=False)
        compiled.append(res.metrics["wall_time_s"] / res.metrics["steps"])
    return {"T": T, "ivp": ivp, "ours": ours, "plain_T": Tp, "plain": plain, "compiled": compiled}


def measure(reps: int, quick: bool, tmp: Path) -> dict:
    """Everything docs/performance.md reports, as plain data."""
    sizes = {12: 2.0, 100: 0.5} if quick else {12: 20.0, 100: 2.0, 1000: 0.5}
    graphs = {}
    for n in (100, 1000):
        graphs[n] = tmp / f"g{n}.toml"
        shallow_digraph(n, np.random.default_rng(n)).to_toml(graphs[n])
    results = {"reps": reps, "quick": quick, "machine": machine()}
    results["loop"] = measure_loop(sizes, graphs, reps)
    ns = (12,) if quick else (12, 100, 1000)
    results["command"] = measure_command(ns, graphs, 2.0 if quick else 20.0, reps, tmp)
    results["imports"] = {"stack": import_cost(STACK.replace(" ", "")), "rerun": import_cost("rerun")}
    results["alternatives"] = measure_alternatives(5.0 if quick else 20.0, 0.5 if quick else 2.0, reps)
    return results
