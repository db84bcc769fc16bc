"""Speed of the testbed, measured side by side in one process.

    python benchmarks/bench.py [--reps 3] [--quick]

Prints one markdown table: bare ``mj_step`` for the project's N-arm scene, the full closed
loop per step (controller, inverse, hysteresis, plant, metrics) on MuJoCo and on the analytic
plant, with and without recording, at N = 12, 100, 1000; the ratio to bare ``mj_step``, the
real-time factor and the recording's share; then the usual alternatives on Example 2 (the
closed loop as one ODE for ``solve_ivp``, and the same laws run as plain Python, a Python loop
over agents) with the ratio of ours to each.  Both alternatives are built from the project's own
laws (``benchmarks/alternatives.py``).  Every configuration runs once per repetition, the
repetitions interleaved, and the median is reported.  Each target of docs/performance.md is printed beside its figure.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from alternatives import plain_python_loop, solve_ivp_closed_loop  # noqa: E402

from arms.plants.mujoco_arms import build_scene  # noqa: E402
from arms.recording import RunRecorder  # noqa: E402
from arms.scenario import load_scenario  # noqa: E402
from arms.simulate import simulate  # noqa: E402
from controllers.graph import Graph  # noqa: E402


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


def bare_mj_step(n: int, steps: int) -> float:
    m = build_scene(n)
    d = mujoco.MjData(m)
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    return (time.perf_counter() - t) / steps


def closed_loop(scn, plant: str, record: bool) -> tuple[float, float, float]:
    """(seconds per step of the loop incl. recording, of which streaming the recording,
    fixed recording cost in seconds: static data, blueprint, closing the file)."""
    if not record:
        res = simulate(scn, plant, progress=False)
        assert res.success, res.message
        return res.metrics["wall_time_s"] / res.metrics["steps"], 0.0, 0.0
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        rec = RunRecorder(Path(tmp) / "b.rrd", [""], scn.graph().n_agents, every=scn.recording.every)
        opened = time.perf_counter() - t
        res = simulate(scn, plant, progress=False, recorder=rec)
        t = time.perf_counter()
        rec.close()
        close = time.perf_counter() - t
    assert res.success, res.message
    m = res.metrics
    steps = m["steps"]
    streaming = m["recording_wall_time_s"] - m["recording_setup_s"]
    fixed = opened + m["recording_setup_s"] + close
    return (m["wall_time_s"] + streaming) / steps, streaming / steps, fixed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="shorter runs, N = 1000 skipped")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    sizes = {12: 20.0, 100: 0.5, 1000: 0.1}  # N = 12: the full Example 2 run
    if args.quick:
        sizes = {12: 0.5, 100: 0.2}
    scns = {}
    for n, dur in sizes.items():
        sets = [f"simulation.duration={dur}"]
        if n != 12:
            g = shallow_digraph(n, np.random.default_rng(n))
            g.to_toml(tmp / f"g{n}.toml")
            sets.append(f'graph.file="{tmp / f"g{n}.toml"}"')
        scns[n] = load_scenario("example2", sets)
    dt = scns[12].simulation.dt
    configs = [("bare", n, None, False) for n in sizes]
    configs += [(plant, n, None, rec) for n in sizes for plant in ("mujoco", "analytic") for rec in (False, True)]
    times: dict[tuple, list] = {c: [] for c in configs}
    rec_share: dict[tuple, list] = {c: [] for c in configs}
    rec_fixed: dict[tuple, list] = {c: [] for c in configs}
    # warm-up (compiles or loads the kernels) outside the measurement
    simulate(load_scenario("example2", ["simulation.duration=0.01"]), "mujoco", progress=False)
    for rep in range(args.reps):
        for c in configs:
            kind, n, _, rec = c
            steps = int(round(sizes[n] / dt))
            if kind == "bare":
                times[c].append(bare_mj_step(n, steps))
            else:
                per, rec_per, fixed = closed_loop(scns[n], kind, rec)
                times[c].append(per)
                rec_share[c].append(rec_per / per if per else 0.0)
                rec_fixed[c].append(fixed)
        print(f"repetition {rep + 1}/{args.reps} done", file=sys.stderr, flush=True)
    med = {c: statistics.median(v) for c, v in times.items()}

    print(
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}, mujoco {mujoco.__version__}; medians of {args.reps} interleaved repetitions; "
        f"dt = {dt * 1e3:g} ms; simulated {', '.join(f'{d:g} s at N = {n}' for n, d in sizes.items())}."
    )
    print()
    print(
        "| N | configuration | µs per step | × bare mj_step | real-time factor | recording share (fixed cost) "
        "| target |"
    )
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        bare = med[("bare", n, None, False)]
        print(f"| {n} | bare mj_step | {bare * 1e6:.1f} | 1.00 | {dt / bare:.1f} | | |")
        for plant in ("mujoco", "analytic"):
            for rec in (False, True):
                c = (plant, n, None, rec)
                per = med[c]
                share = statistics.median(rec_share[c]) if rec else None
                target = ""
                if plant == "mujoco" and not rec:
                    lim = 4.0 if n == 12 else 2.0
                    target = f"≤ {lim:g}× bare: {'met' if per / bare <= lim else 'NOT met'}"
                if plant == "mujoco" and rec and n == 12:
                    total = per + fixed / int(round(sizes[n] / dt))  # the whole run, fixed costs included
                    target = f"RTF ≥ 25 (whole run {dt / total:.1f}): {'met' if dt / total >= 25 else 'NOT met'}"
                if rec and share is not None and n == 12 and plant == "mujoco":
                    target += f"; recording ≤ 10%: {'met' if share <= 0.10 else 'NOT met'}"
                if plant == "analytic" and n == 1000 and not rec:
                    target = f"RTF ≥ 1: {'met' if dt / per >= 1 else 'NOT met'}"
                label = f"closed loop, {plant}" + (", recording" if rec else "")
                fixed = statistics.median(rec_fixed[c]) if rec else 0.0
                share_s = f"{100 * share:.1f} % (+{fixed:.2f} s once)" if share is not None else ""
                print(f"| {n} | {label} | {per * 1e6:.1f} | {per / bare:.2f} | {dt / per:.1f} | {share_s} | {target} |")

    # -- the usual alternatives on Example 2, N = 12 ---------------------------------------------
    T = 5.0 if args.quick else 20.0
    print()
    print(
        f"Alternatives on Example 2 (N = 12, {T:g} s; tracking = max over agents of RMS(y_i − y0) over "
        f"[{T / 2:g}, {T:g}] s):"
    )
    print()
    print("| implementation | wall [s] | tracking RMS [rad] | ours faster by | note |")
    print("|---|---|---|---|---|")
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
    # the loosest tolerance whose accuracy is within 5 % of the tightest
    usable = [v for v in ivp if np.isfinite(v[2]) and v[2] <= 1.05 * ref_rms]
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
        print(
            f"| solve_ivp RK45, rtol {rtol:g}{mark} | {wall:.3f} | {rms:.4g} | {ratio} | {nfev} RHS evaluations; "
            f"u = u_d (Lemma 1), no hysteresis states |"
        )
    for step, wall, rms in ours_rows:
        mark = " (used)" if best_ours and step == best_ours[0] else ""
        print(
            f"| ours, analytic plant, dt = {step * 1e3:g} ms{mark} | {wall:.3f} | {rms:.4g} | | sampled-data loop "
            f"with exact inverse and hysteresis |"
        )
    if best_ours:
        ratio = best_ivp[1] / best_ours[1]
        print(
            f"\nAt equal tracking accuracy (ours {best_ours[2]:.4g} ≤ solve_ivp {best_ivp[2]:.4g} rad): ours is "
            f"{ratio:.1f}× faster; target ≥ 10×: {'met' if ratio >= 10 else 'NOT met'}."
        )

    # the same laws as plain Python (a Python loop over agents) vs compiled, same MuJoCo plant, per step
    Tp = 0.5 if args.quick else 2.0
    sets = [f"simulation.duration={Tp}"]
    scn = load_scenario("example2", sets)
    py, us = [], []
    for _ in range(args.reps):
        r = plain_python_loop("example2", "mujoco", sets)
        py.append(r["wall"] / r["steps"])
        res = simulate(scn, "mujoco", progress=False)
        us.append(res.metrics["wall_time_s"] / res.metrics["steps"])
    py_m, us_m = statistics.median(py), statistics.median(us)
    print()
    print("| loop on MuJoCo, N = 12 | µs per step | ours faster by |")
    print("|---|---|---|")
    print(
        f"| the same laws as plain Python (NUMBA_DISABLE_JIT=1: a Python loop over agents) | {py_m * 1e6:.1f} | "
        f"{py_m / us_m:.1f}× |"
    )
    print(f"| ours (compiled loop) | {us_m * 1e6:.1f} | 1.0× |")


if __name__ == "__main__":
    main()
