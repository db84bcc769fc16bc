"""Speed and size of the testbed, measured side by side in one run; writes docs/performance.md.

    python benchmarks/bench.py [--reps 3] [--quick] [--write docs/performance.md]

1. The loop, per step: bare ``mj_step`` for the project's N-arm scene (with MuJoCo's timers, as
   by default, and without them, as the loop runs it), the closed loop on MuJoCo (ideal network,
   and a network model with delay, jitter and loss at N = 12) and on the analytic plant, at
   N = 12, 100, 1000.  Configurations run once per repetition, interleaved; medians.
2. The whole command, as a user runs it (``arms run``, default outputs, warm caches): its time,
   its loop's time and the difference, against bare ``mj_step`` over the same steps; at N = 12
   also where the time goes (the command and its output process, from their event trace); the
   peak memory of the command's processes and the size of its outputs at N = 1000.
3. The recording's cost for 20 s runs at N = 12, 100, 1000: the same command with and without it.
4. The usual alternatives on Example 2: the closed loop as one ODE for ``solve_ivp``, and the
   same laws as plain Python (``benchmarks/alternatives.py``, built from the project's laws).

Every target is printed beside its figure, the earlier targets beside the current ones.  With
``--write``, the whole report (this output and the notes around it) becomes that file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from alternatives import plain_python_loop, solve_ivp_closed_loop  # noqa: E402

from arms.plants.mujoco_arms import _no_clock, build_scene  # noqa: E402
from arms.scenario import load_scenario  # noqa: E402
from arms.simulate import simulate  # noqa: E402
from controllers.graph import Graph  # noqa: E402

NETWORK_ON = ["network.delay=0.002", "network.jitter=0.001", "network.loss=0.05"]
COMMAND_TARGETS = {12: (4, "12–13×"), 100: (2, "3.5×")}  # N: (the limit, the figure before issue 15)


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
    """Seconds per ``mj_step`` of the N-arm scene (RK4, contacts off), in C: ``mj_step(m, d, nstep)``."""
    m = build_scene(n)
    d = mujoco.MjData(m)
    previous = mujoco.get_mjcb_time()
    if not timers:
        mujoco.set_mjcb_time(_no_clock())
    try:
        t = time.perf_counter()
        mujoco.mj_step(m, d, nstep=steps)
        return (time.perf_counter() - t) / steps
    finally:
        mujoco.set_mjcb_time(previous)


_REPLAY: list = []


def _replay_kernel():
    """The compiled replay loop (built on first use): the plant's own ``advance`` with given torques."""
    if not _REPLAY:
        import numba

        @numba.njit
        def replay(plant, torques, dt, applied):
            warned = 0
            for k in range(torques.shape[0]):
                warned += plant.advance(plant.PP, plant.IPP, plant.PS, torques[k], k * dt, dt, applied)
            return warned

        _REPLAY.append(replay)
    return _REPLAY[0]


class RunPhysics:
    """The run's physics alone: the closed loop of ``example2`` with ``sets`` on MuJoCo is run once
    with every sample stored, and :meth:`time` replays its torques through the plant's compiled
    ``advance`` (the same ``mj_step`` calls, controls and disturbance torques, from the same initial
    state, MuJoCo's timers as in the run) with no controller, network or hysteresis.

    This is bare ``mj_step`` on the trajectory the loop drives.  Arms at rest (``bare_mj_step``)
    take fast paths of the engine's trigonometry and cost ~10 % less per step than arms in motion.
    """

    def __init__(self, sets: list[str]):
        self.scn = load_scenario("example2", [*sets, "simulation.store_every=1", "simulation.store_dtype=float64"])
        res = simulate(self.scn, "mujoco", progress=False)
        self.torques = np.ascontiguousarray(res.signals["u"], dtype=float)
        self.q_last = res.signals["y"][-1]
        self.replay = _replay_kernel()
        prep, plant = self._plant()  # prep owns the engine's data the compiled plant points into: keep it
        self.replay(plant, self.torques[:1], self.scn.simulation.dt, np.zeros(self.torques.shape[1]))  # compiles

    def _plant(self):
        from arms.simulate import prepare

        prep = prepare(self.scn, "mujoco")
        return prep, prep.plant.compiled()

    def time(self) -> tuple[float, float]:
        """(seconds per sample, max |q| difference at the last stored sample, replay against the run)."""
        prep, plant = self._plant()
        applied = np.zeros(self.torques.shape[1])
        with prep.plant.hold():
            t = time.perf_counter()
            self.replay(plant, self.torques[:-1], self.scn.simulation.dt, applied)  # to the last stored sample
            per = (time.perf_counter() - t) / (self.torques.shape[0] - 1)
        return per, float(np.max(np.abs(prep.plant.state()[:, 0] - self.q_last)))


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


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
    import numba
    import rerun

    return (
        f"Machine: {cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, numpy {np.__version__}, "
        f"numba {numba.__version__}, mujoco {mujoco.__version__}, rerun-sdk {rerun.__version__}."
    )


# -- the whole command -------------------------------------------------------------------------------
def _tree_rss(pid: int) -> int:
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
    """Run ``arms ARGS --out OUT`` as a user would; its wall time, outputs' size, metrics and, with
    ``memory``, its processes' peak memory.  Watching the memory reads /proc every 20 ms, which on two
    cores slowed a 12-arm command by ~0.1 s (6 alternating pairs): the timed runs do not watch it."""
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
        peak = max(peak, _tree_rss(p.pid))
        time.sleep(0.02)
    _, err = p.communicate()
    wall = time.perf_counter() - t
    if trace is not None:
        with open(trace, "a") as fh:
            fh.write(f"{time.time():.4f} shell end\n")
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {"wall": wall, "loop": m["wall_time_s"], "peak": peak, "size": size, "metrics": m}


def timeline(trace: Path) -> list[tuple[str, float]]:
    """(phase, seconds) of a traced command, from its event trace."""
    ev = [(float(t), rest.strip()) for t, rest in (ln.split(None, 1) for ln in trace.read_text().splitlines())]
    t0 = ev[0][0]

    def at(what: str, last: bool = False) -> float:
        hits = [t for t, w in ev if w == what]
        return (hits[-1] if last else hits[0]) - t0

    first_rows = at("main send rows")
    phases = [
        ("start, imports, scenario (to the output process's first message)", at("main send open")),
        ("controller, plant and network built, first chunk ready", first_rows - at("main send open")),
        ("the loop (first to last chunk handed on)", at("main send end") - first_rows),
        ("signals and metrics written, figures handed on", at("main send close") - at("main send end")),
        ("waiting for the output process (figures)", at("child done") - at("main send close")),
        ("the command's exit", at("shell end") - at("child done")),
    ]
    return phases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="shorter runs, the large commands skipped")
    ap.add_argument("--write", type=Path, default=None, help="write the report to this file (docs/performance.md)")
    args = ap.parse_args()
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    def note(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="arms-bench-"))
    sizes = {12: 20.0, 100: 2.0, 1000: 0.5}
    if args.quick:
        sizes = {12: 2.0, 100: 0.5}
    graphs = {}
    for n in (100, 1000):
        graphs[n] = tmp / f"g{n}.toml"
        shallow_digraph(n, np.random.default_rng(n)).to_toml(graphs[n])

    def sets(n: int, dur: float) -> list[str]:
        out = [f"simulation.duration={dur}"]
        if n != 12:
            out.append(f'graph.file="{graphs[n]}"')
        return out

    dt = load_scenario("example2").simulation.dt
    # warm-up (loads the compiled kernels) outside the measurement
    for plant in ("mujoco", "analytic"):
        simulate(load_scenario("example2", ["simulation.duration=0.01", *NETWORK_ON]), plant, progress=False)
        simulate(load_scenario("example2", ["simulation.duration=0.01"]), plant, progress=False)

    # 1. the loop --------------------------------------------------------------------------------------
    configs = []
    for n in sizes:
        configs += [("bare", n), ("bare-no-timers", n), ("physics", n), ("mujoco", n), ("analytic", n)]
        if n == 12:
            configs.append(("mujoco-network", n))
    times: dict[tuple, list] = {c: [] for c in configs}
    scns = {
        (kind, n): load_scenario("example2", sets(n, d) + (NETWORK_ON if kind == "mujoco-network" else []))
        for n, d in sizes.items()
        for kind in ("mujoco", "analytic", "mujoco-network")
    }
    physics = {n: RunPhysics(sets(n, d)) for n, d in sizes.items()}
    replay_gap = 0.0
    for rep in range(args.reps):
        for kind, n in configs:
            steps = int(round(sizes[n] / dt))
            if kind == "physics":
                per, gap = physics[n].time()
                replay_gap = max(replay_gap, gap)
                times[(kind, n)].append(per)
            elif kind == "bare":
                times[(kind, n)].append(bare_mj_step(n, steps, timers=True))
            elif kind == "bare-no-timers":
                times[(kind, n)].append(bare_mj_step(n, steps, timers=False))
            else:
                plant = "analytic" if kind == "analytic" else "mujoco"
                res = simulate(scns[(kind, n)], plant, progress=False)
                assert res.success, res.message
                times[(kind, n)].append(res.metrics["wall_time_s"] / res.metrics["steps"])
        note(f"loop: repetition {rep + 1}/{args.reps} done")
    med = {c: statistics.median(v) for c, v in times.items()}

    say("# Performance")
    say()
    say(
        f"Command: `.venv/bin/python benchmarks/bench.py --write docs/performance.md` (`--reps {args.reps}`; "
        "`--quick` for a short look). Everything below was measured in that one run; ratios are of figures "
        "measured side by side in it."
    )
    say()
    say(machine())
    say()
    say("## The loop")
    say()
    say(
        f"Per control step (dt = {dt * 1e3:g} ms), medians of {args.reps} interleaved repetitions; "
        + ", ".join(f"N = {n}: {d:g} s simulated" for n, d in sizes.items())
        + " (N = 12 is Example 2 on the Fig. 4 reconstruction; larger N a shallow random digraph: a tenth "
        "of the followers pinned, every other one listening to one of them). The loop is the closed loop "
        "with the metrics and the stored signals (`wall_time_s`), its own outputs aside. MuJoCo's "
        "profiling timers are off while the loop runs (`mujoco.timers = false`). Three baselines: "
        "**the run's physics**, bare `mj_step` on the run's own trajectory (the loop's torques, stored at "
        "every sample, replayed through the plant's compiled step with no controller, from the same "
        "initial state, timers off: the like-for-like one); and bare `mj_step` of the scene at rest, "
        "timers off and on (MuJoCo's default), as the earlier reports measured it. Arms at rest take fast "
        "paths of the engine's trigonometry, so at rest is the cheaper baseline."
    )
    say()
    say(
        "| N | configuration | µs per step | × the run's physics | × bare at rest (timers off) "
        "| × bare at rest (default) | target |"
    )
    say("|---|---|---|---|---|---|---|")
    verdicts = []
    for n in sizes:
        bare, bare0, phys = med[("bare", n)], med[("bare-no-timers", n)], med[("physics", n)]
        say(
            f"| {n} | bare mj_step at rest, MuJoCo's timers on (default) | {bare * 1e6:.1f} | {bare / phys:.2f} "
            f"| {bare / bare0:.2f} | 1.00 | |"
        )
        say(
            f"| {n} | bare mj_step at rest, timers off | {bare0 * 1e6:.1f} | {bare0 / phys:.2f} | 1.00 "
            f"| {bare0 / bare:.2f} | |"
        )
        say(
            f"| {n} | the run's physics (its torques replayed, timers off) | {phys * 1e6:.1f} | 1.00 "
            f"| {phys / bare0:.2f} | {phys / bare:.2f} | |"
        )
        for kind in ("mujoco", "mujoco-network", "analytic"):
            if (kind, n) not in med:
                continue
            per = med[(kind, n)]
            target = ""
            if kind == "mujoco":
                lim = 1.5 if n == 12 else 1.6
                okp, ok0, ok = per / phys <= lim, per / bare0 <= lim, per / bare <= lim
                target = (
                    f"≤ {lim:g}×: {_met(okp)} against the run's physics, {_met(ok0)} against bare at rest "
                    f"(timers off), {_met(ok)} against the default; earlier ≤ {4 if n == 12 else 2}× bare: "
                    f"{_met(per / bare <= (4 if n == 12 else 2))}"
                )
                verdicts.append(
                    (
                        f"closed loop ≤ {lim:g} × `mj_step` at N = {n}",
                        f"{per / phys:.2f} × the run's physics, {per / bare0:.2f} × bare at rest (timers off "
                        f"both), {per / bare:.2f} × bare at rest (its default timers)",
                        f"{_met(okp)} against the run's physics; {_met(ok0)} against bare at rest; "
                        f"{_met(ok)} against the default",
                    )
                )
            if kind == "mujoco-network":
                ratio = per / med[("mujoco", n)]
                target = (
                    f"network model on ≤ 1.5× the loop without: {ratio:.2f}×, {'met' if ratio <= 1.5 else 'NOT met'}"
                )
                verdicts.append(
                    (
                        "network model on (delay, jitter, loss) ≤ 1.5 × the loop without, N = 12",
                        f"{ratio:.2f} ×",
                        "met" if ratio <= 1.5 else "NOT met",
                    )
                )
            label = {
                "mujoco": "closed loop, MuJoCo",
                "mujoco-network": "closed loop, MuJoCo, network model on",
                "analytic": "closed loop, analytic plant",
            }[kind]
            ratios = f"{per / phys:.2f} | {per / bare0:.2f} | {per / bare:.2f}"
            say(f"| {n} | {label} | {per * 1e6:.1f} | {ratios} | {target} |")
    say()
    say(
        f"The replays followed their runs: at the last stored sample the replayed arms' angles differ from "
        f"the run's by at most {replay_gap:.1e} rad."
    )

    # 2. the whole command ----------------------------------------------------------------------------
    cmd_runs, memory_runs = {}, {}
    cmd_sets = {
        12: [],
        100: ["--set", f'graph.file="{graphs[100]}"'],
        1000: ["--plant", "analytic", "--set", f'graph.file="{graphs[1000]}"'],
    }
    cmd_ns = (12,) if args.quick else (12, 100, 1000)
    duration = 2.0 if args.quick else 20.0
    trace = tmp / "trace.txt"
    for n in cmd_ns:  # with and without the recording in turn, so that the machine's drift hits both alike
        run = ["run", "example2", *cmd_sets[n], "--duration", f"{duration:g}"]
        for r in range(args.reps):
            for rec in (True, False):
                traced = trace if (n == 12 and rec and r == args.reps - 1) else None
                args_rec = run if rec else [*run, "--no-rrd"]
                cmd_runs.setdefault((n, rec), []).append(command(args_rec, tmp / f"cmd{n}-{int(rec)}-{r}", traced))
        # the memory, in a run of its own (watching it costs the command time)
        memory_runs[n] = command(run, tmp / f"mem{n}", memory=True)
        note(f"command N = {n}, with and without recording, {args.reps} pairs, and one for its memory: done")
    say()
    say("## The whole command")
    say()
    say(
        f"`arms run example2` as a user runs it ({duration:g} s simulated, default outputs: signals.npz at 100 Hz "
        "in float32, metrics.json, scenario.toml, three figures, run.rrd), warm caches, timed from outside. "
        "Beyond its loop, the command imports Python's numerical stack, builds the run, writes its files and "
        "waits for its output process (Rerun and matplotlib, started first, beside the loop). The "
        "target compares that time with bare `mj_step` (timers on, as the earlier figure did) over the same steps. "
        f"Medians of {args.reps} runs at each N; the peak memory is that of one more run at each N, whose "
        "processes' memory is read every 20 ms (reading it slows the command, so the timed runs do not)."
    )
    say()
    say(
        "| N | plant | command [s] | its loop [s] | beyond the loop [s] | bare mj_step, same steps [s] | "
        "beyond ÷ bare | target | peak memory | outputs on disk |"
    )
    say("|---|---|---|---|---|---|---|---|---|---|")
    for n in cmd_ns:
        runs = cmd_runs[(n, True)]
        wall = statistics.median(r["wall"] for r in runs)
        loop = statistics.median(r["loop"] for r in runs)
        peak = memory_runs[n]["peak"]
        size = statistics.median(r["size"] for r in runs)
        steps = int(round(duration / dt))
        bare_run = med[("bare", n)] * steps if ("bare", n) in med else bare_mj_step(n, steps, timers=True) * steps
        beyond = wall - loop
        plant = "analytic" if n == 1000 else "MuJoCo"
        target = ""
        if n in COMMAND_TARGETS:  # the command beyond its loop, against bare mj_step over the same steps
            limit, before = COMMAND_TARGETS[n]
            ratio = beyond / bare_run
            verdict = "met" if ratio <= limit else "NOT met"
            target = f"≤ {limit}×: {verdict} (was ≈ {before})"
            verdicts.append(
                (
                    f"the command beyond its loop ≤ {limit} × bare `mj_step`, N = {n}, 20 s",
                    f"{ratio:.2f} × ({wall:.2f} s command, {loop:.2f} s loop, {bare_run:.2f} s bare)",
                    verdict,
                )
            )
        else:
            ok = peak <= 2 * 2**30 and size <= 2**30
            target = f"memory ≤ 2 GB, outputs well under 1 GB: {'met' if ok else 'NOT met'}"
            verdicts.append(
                (
                    "N = 1000, 20 s on the analytic plant, default outputs: ≤ 2 GB of memory, outputs well under 1 GB",
                    f"{peak / 2**20:.0f} MB peak (both processes), {size / 2**20:.0f} MB on disk",
                    "met" if ok else "NOT met",
                )
            )
        say(
            f"| {n} | {plant} | {wall:.2f} | {loop:.2f} | {beyond:.2f} | {bare_run:.2f} | "
            f"{beyond / bare_run:.1f} | {target} | "
            f"{peak / 2**20:.0f} MB | {size / 2**20:.1f} MB |"
        )
    m12 = cmd_runs[(12, True)][-1]["metrics"]
    say()
    say(
        f"The summary line now gives both: loop {m12['wall_time_s']:.2f} s (× {m12['real_time_factor']:.0f} "
        f"real time), "
        f"command {m12['command_wall_time_s']:.2f} s (× {m12['command_real_time_factor']:.1f}), and metrics.json holds "
        "`command_wall_time_s` and `command_real_time_factor` beside `wall_time_s`."
    )
    if trace.exists():
        stack = "numpy, msgspec, scipy.linalg, scipy.sparse.csgraph, numba, mujoco"
        wall, cpu = import_cost(stack.replace(" ", ""))
        say()
        say(
            f"Importing the command's numerical stack alone ({stack}) in a fresh process takes {wall:.2f} s "
            f"(best of 3), before any of the project's code; numba then initialises its compiler when the first "
            "function is loaded from its cache."
        )
        say()
        say("Where the time of one N = 12 command went (from its event trace, `ARMS_OUTPUTS_TRACE`):")
        say()
        say("| phase | s |")
        say("|---|---|")
        for phase, secs in timeline(trace):
            say(f"| {phase} | {secs:.2f} |")

    # 3. the recording's share --------------------------------------------------------------------------
    say()
    say("## The recording")
    say()
    say(
        f"The same command with and without its Rerun recording ({duration:g} s runs). The recording is made in "
        "the output process from the samples it keeps (every 10th); the loop's process only hands them on. "
        "Up to `recording.detail_agents` (24) arms every arm has its own entities; beyond, the first 24 keep "
        "theirs and every signal of every arm is one entity (`all_arms/...`), the other arms drawn as arrows in 3D."
    )
    say()
    say(
        "| N | loop, recording [s] | loop, none [s] | command, recording [s] | command, none [s] | "
        "recording's cost ÷ loop | .rrd size | target |"
    )
    say("|---|---|---|---|---|---|---|---|")
    for n in cmd_ns:
        a, b = cmd_runs[(n, True)], cmd_runs[(n, False)]
        la, lb = statistics.median(r["loop"] for r in a), statistics.median(r["loop"] for r in b)
        wa, wb = statistics.median(r["wall"] for r in a), statistics.median(r["wall"] for r in b)
        rrd = statistics.median((tmp / f"cmd{n}-1-{i}" / "run.rrd").stat().st_size for i in range(len(a)))
        # each pair's cost (the two runs made one after the other), then the median over the pairs
        share = statistics.median(
            max(x["wall"] - y["wall"], x["loop"] - y["loop"], 0.0) / y["loop"] for x, y in zip(a, b, strict=True)
        )
        ok = share <= 0.10
        verdicts.append(
            (
                f"recording ≤ 10 % of the loop, N = {n}, {duration:g} s",
                f"{100 * share:.1f} %",
                "met" if ok else "NOT met",
            )
        )
        say(
            f"| {n} | {la:.2f} | {lb:.2f} | {wa:.2f} | {wb:.2f} | {100 * share:.1f} % | {rrd / 2**20:.1f} MB "
            f"| ≤ 10 %: {'met' if ok else 'NOT met'} |"
        )
    say()
    say(
        f"(The runs with and without the recording alternate, {args.reps} pairs at each N. A pair's cost is the "
        "larger of its two differences, command and loop, over its loop without recording (a negative difference "
        "is noise and counts as 0); the cost shown is the median over the pairs. The other columns are medians.)"
    )
    wall, cpu = import_cost("rerun")
    loop12 = statistics.median(r["loop"] for r in cmd_runs[(cmd_ns[0], False)])
    say()
    share = cpu / loop12
    say(
        f"Importing Rerun's Python SDK alone, in a fresh process, takes {wall:.2f} s and {cpu:.2f} s of CPU (best "
        f"of 3): {100 * share:.0f} % of the N = {cmd_ns[0]} loop without recording ({loop12:.2f} s). "
        + (
            f"On two cores that import competes with the command's own start, so at N = {cmd_ns[0]} the recording "
            "cannot cost under 10 % of the loop whatever it logs; at larger N it is a fixed cost the loop outgrows."
            if share > 0.10
            else "That import alone is within the 10 % target."
        )
    )

    # 4. the alternatives ----------------------------------------------------------------------------
    T = 5.0 if args.quick else 20.0
    say()
    say("## The alternatives")
    say()
    say(f"Example 2, N = 12, {T:g} s; tracking = max over agents of RMS(y_i − y0) over [{T / 2:g}, {T:g}] s.")
    say()
    say("| implementation | wall [s] | tracking RMS [rad] | ours faster by | note |")
    say("|---|---|---|---|---|")
    ivp = []
    for rtol in (1e-2, 1e-3, 1e-5):
        scn = load_scenario("example2", [f"simulation.duration={T}"])
        r = solve_ivp_closed_loop(scn, rtol)
        if r["success"]:
            y0 = scn.leader_signal(r["time"])[0]
            e = r["y"] - y0[:, None]
            w = r["time"] >= T / 2
            ivp.append((rtol, r["wall"], float(np.sqrt((e[w] ** 2).mean(axis=0)).max()), r["nfev"]))
        else:
            ivp.append((rtol, r["wall"], float("nan"), r["nfev"]))
    ref_rms = ivp[-1][2]
    usable = [v for v in ivp if np.isfinite(v[2]) and v[2] <= 1.05 * ref_rms]  # within 5 % of the tightest
    best_ivp = min(usable, key=lambda v: v[1])
    ours_rows = []
    for step in (1e-3, 2e-3, 5e-3):
        scn = load_scenario("example2", [f"simulation.duration={T}", f"simulation.dt={step}", "plant.substeps=1"])
        walls, rms = [], None
        for _ in range(args.reps):
            res = simulate(scn, "analytic", progress=False)
            walls.append(res.metrics["wall_time_s"])
            rms = res.metrics["rms_tracking_error_settled"] if res.success else float("nan")
        ours_rows.append((step, statistics.median(walls), rms))
    equal = [o for o in ours_rows if np.isfinite(o[2]) and o[2] <= best_ivp[2]]
    best_ours = min(equal, key=lambda o: o[1]) if equal else None
    for rtol, wall, rms, nfev in ivp:
        mark = " (used)" if (rtol, wall, rms, nfev) == best_ivp else ""
        ratio = f"{wall / best_ours[1]:.1f}×" if best_ours and mark else ""
        say(
            f"| solve_ivp RK45, rtol {rtol:g}{mark} | {wall:.3f} | {rms:.4g} | {ratio} | {nfev} RHS evaluations; "
            "u = u_d (Lemma 1), no hysteresis states |"
        )
    for step, wall, rms in ours_rows:
        mark = " (used)" if best_ours and step == best_ours[0] else ""
        say(
            f"| ours, analytic plant, dt = {step * 1e3:g} ms{mark} | {wall:.3f} | {rms:.4g} | | sampled-data "
            f"loop with exact inverse and hysteresis |"
        )
    if best_ours:
        ratio = best_ivp[1] / best_ours[1]
        verdicts.append(
            (
                "ours ≥ 10 × faster than the `solve_ivp` closed loop at equal tracking accuracy",
                f"{ratio:.1f} ×",
                "met" if ratio >= 10 else "NOT met",
            )
        )
        say()
        say(
            f"At equal tracking accuracy (ours {best_ours[2]:.4g} ≤ solve_ivp {best_ivp[2]:.4g} rad): ours is "
            f"{ratio:.1f}× faster."
        )
    Tp = 0.5 if args.quick else 2.0
    psets = [f"simulation.duration={Tp}"]
    scn = load_scenario("example2", psets)
    py, us = [], []
    for _ in range(args.reps):
        r = plain_python_loop("example2", "mujoco", psets)
        py.append(r["wall"] / r["steps"])
        res = simulate(scn, "mujoco", progress=False)
        us.append(res.metrics["wall_time_s"] / res.metrics["steps"])
    py_m, us_m = statistics.median(py), statistics.median(us)
    say()
    say("| loop on MuJoCo, N = 12 | µs per step | ours faster by |")
    say("|---|---|---|")
    say(
        f"| the same laws as plain Python (NUMBA_DISABLE_JIT=1: a Python loop over agents) | {py_m * 1e6:.1f} "
        f"| {py_m / us_m:.0f}× |"
    )
    say(f"| ours (compiled loop) | {us_m * 1e6:.1f} | 1× |")

    # the targets --------------------------------------------------------------------------------------
    say()
    say("## Targets")
    say()
    say("| target | figure | verdict |")
    say("|---|---|---|")
    for target, figure, verdict in verdicts:
        say(f"| {target} | {figure} | {verdict} |")
    say()
    say(NOTES.strip())
    if args.write is not None:
        args.write.write_text("\n".join(lines) + "\n")
        note(f"written {args.write}")


NOTES = """
## How the loop got here

Each sample of the loop is, for every agent: the message to its neighbours, the network model,
the controller (the RBF bases Ψ and Φ, (16)–(41), the adaptive laws, the observer (12)), the
exact right inverse of the Bouc–Wen hysteresis (Newton on the closed-form flow), the plant-side
hysteresis, the bounds; then the plant's step (MuJoCo's `mj_step`, called from compiled code, or
RK4 of the analytic equation). All of it is one compiled function over the chunk's samples.
What made it cost what it costs now:

- **Reference counting.** Compiled numba code counts references to an array's memory with an
  atomic increment and decrement for every view, slice and call that passes one; in the inner
  loops these atomics cost more than the arithmetic (about 80 % of the controller's step at
  N = 12, found with `perf` and `gdb`). The loop and the entry points take views without a memory
  record (`controllers._jit.unowned`, `shaped`), which skip them: the step went from 7.3 to 3.1 µs.
- **Calls.** Inlining the per-agent laws into the step (numba `inline="always"`) removed the
  passing of ~20 array structures per agent per call: 3.1 → 2.4 µs.
- **Arithmetic.** Each RBF row takes two exponentials (a recurrence from the nearest centre)
  instead of one per centre; the inverse's Newton iteration starts with a Halley step (2.0 flows
  per agent and sample on average instead of 2.6); tanh from one expm1.
- **The engine's own clock.** MuJoCo times every stage of `mj_step` (about ten clock reads a
  step, ~10 % of it here); the testbed does not read those timers, so the run installs a clock
  that reads 0 (`mujoco.timers = false`, restored after the run). This speeds the loop; the
  table shows the ratio against bare `mj_step` both with and without the timers.
- **Outputs beside the loop.** The compiled loop releases the interpreter and runs in a worker
  thread on one of two chunk buffers while the main thread hands the other to the metrics, the
  stored signals and the recording.
- **Chunks back to back, in cache.** The worker runs chunk after chunk by itself
  (`arms.simulate.ChunkProducer`): it used to wait for the main thread between two chunks, up to
  Python's 5 ms switch interval (a run shortens it to 0.2 ms), and each chunk went through
  numba's dispatcher, which types the ~60 arrays of its arguments (~200 µs; now once per run,
  then ~20 µs). Chunks hold at most about 1 MiB of buffers (`arms.simulate.chunk_rows`, at least
  100 samples): a 2000-sample chunk of 26 MB at N = 100 pushed MuJoCo's and the controller's data
  out of the cache at every sample. Together, N = 100: 149 → 124 µs a step. The network's random
  draws now follow the sample index, so no chunk size changes a run.
- **Less beside the loop.** What the main thread does with a chunk meanwhile slows the loop on
  two cores (measured: the same loop with the metrics and envelopes switched off was 5–8 % faster
  at N = 12 and 100). The metrics and the figures' envelopes of a chunk are now one compiled pass
  each (`arms/kernels.py`: 0.77 → 0.09 ms a chunk for the envelopes at N = 100, 0.79 → 0.32 ms for
  the metrics at N = 12), equal to the numpy forms they replace (tested bit for bit).
- **The controller's views inlined.** The step took its packed arrays' views from helper functions
  (`_views`, `_scratch`) that returned tuples of ~25 arrays, each handed back with its reference
  counting; compiled into the step instead (numba `inline="always"`), one step of 12 agents went
  from 2.58 to 1.81 µs (the engine's array helpers and the network's tables likewise).
- **BLAS on one thread.** After the set-up's few small LAPACK calls (the observer's
  discretisation, Lyapunov equations), OpenBLAS's threads spin for ~0.1 s, on the core the loop
  needs. A run now holds BLAS to one thread (threadpoolctl, whoever imported numpy first): N = 12,
  5 s runs, 16.8–17.8 µs a step against 18.1–22.5 µs (medians of 5, three processes each).

## How the command got here

- Signals are stored at 100 Hz in float32 by default (`simulation.store_every`,
  `simulation.store_dtype`, `--full-rate`): 1.6 MB instead of 29 MB for Example 2. The metrics,
  `compare`'s plant difference and `validate`'s finiteness are still taken in the loop at every
  sample, and the figures draw envelopes taken there (each bucket's min and max over every sample).
- The Rerun recording and the figures are made by an output process the command starts first:
  it imports Rerun and matplotlib while the command imports the physics, records while the loop
  runs, lays out and draws the figures once in advance, and at the end draws them in parallel
  (forked copies, one figure each). Figures use a fixed layout, few ticks, plain tick labels and
  light PNG compression.
- The command ends without the interpreter's teardown (`os._exit` after everything is written
  and every child ended).

What remains is fixed: starting Python and importing numpy, numba, SciPy, MuJoCo and msgspec
(measured above), numba's own initialisation when the first compiled function is loaded from
the cache (in "controller, plant and network built" above), Rerun's import in the output
process (measured above), and drawing the figures at the end.
"""


if __name__ == "__main__":
    main()
