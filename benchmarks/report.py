"""docs/performance.md from the benchmark's measurements (:mod:`measure`): the tables, each target
beside its figure, and the verdicts.  Medians are taken here, from the raw repetitions.

    python benchmarks/report.py RESULTS.json [--write docs/performance.md]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
from measure import STACK

__all__ = ["render", "TARGETS"]

TARGETS = {
    "loop": {12: 1.5, 100: 1.6, 1000: 1.6},  # closed loop on MuJoCo ≤ this × mj_step (per step)
    "network": 1.5,  # the network model on ≤ this × the loop without, N = 12
    "command": {12: 4.0, 100: 2.0},  # the command beyond its loop ≤ this × bare mj_step over the same steps
    "memory_1000": 2 * 2**30,  # N = 1000 analytic command: peak memory [bytes]
    "disk_1000": 2**30,  # and its outputs on disk
    "recording": 0.10,  # the recording's cost ≤ this share of the loop
    "solve_ivp": 10.0,  # ours ≥ this × faster than the solve_ivp closed loop at equal tracking
}


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _median(values) -> float:
    return statistics.median(values)


def render(r: dict) -> str:
    """The whole report (``r`` as :func:`measure.measure` gives it, after a JSON round trip)."""
    lines: list[str] = []
    say = lines.append
    verdicts: list[tuple[str, str, str]] = []
    loop, reps = r["loop"], r["reps"]
    dt, sizes = loop["dt"], loop["sizes"]
    med = {k: _median(v) for k, v in loop["per_step"].items()}

    def m(kind: str, n) -> float:
        return med[f"{kind}:{n}"]

    say("# Performance")
    say("")
    say(
        f"Command: `.venv/bin/python benchmarks/bench.py --reps {reps} --write docs/performance.md` (`--quick` for "
        "a short look; `--json FILE` keeps the raw measurements, `benchmarks/report.py FILE` renders them). "
        "Everything below was measured in that one run; ratios are of figures measured side by side in it. "
        "How the loop and the command came to cost this: [performance-history.md](performance-history.md)."
    )
    say("")
    say(r["machine"])
    say("")
    say("## The loop")
    say("")
    say(
        f"Per control step (dt = {dt * 1e3:g} ms), medians of {reps} interleaved repetitions; "
        + ", ".join(f"N = {n}: {d:g} s simulated" for n, d in sizes.items())
        + " (N = 12 is Example 2 on the Fig. 4 reconstruction; larger N a shallow random digraph: a tenth "
        "of the followers pinned, every other one listening to one of them). The loop is the closed loop "
        "with the metrics and the stored signals (`wall_time_s`), its own outputs aside. MuJoCo's "
        "profiling timers are off while the loop runs (`mujoco.timers = false`). Three baselines: "
        "**the run's physics**, bare `mj_step` on the run's own trajectory (the loop's torques, stored at "
        "every sample, replayed through the plant's compiled step with no controller, from the same "
        "initial state, timers off: the like-for-like one); and bare `mj_step` of the scene at rest, "
        "timers off and on (MuJoCo's default). Arms at rest take fast paths of the engine's trigonometry, "
        "so at rest is the cheaper baseline."
    )
    say("")
    say(
        "| N | configuration | µs per step | × the run's physics | × bare at rest (timers off) "
        "| × bare at rest (default) | target |"
    )
    say("|---|---|---|---|---|---|---|")
    labels = {
        "mujoco": "closed loop, MuJoCo",
        "mujoco-network": "closed loop, MuJoCo, network model on",
        "analytic": "closed loop, analytic plant",
    }
    for n in sizes:
        bare, bare0, phys = m("bare", n), m("bare-no-timers", n), m("physics", n)
        say(f"| {n} | bare mj_step at rest, timers on (default) | {bare * 1e6:.1f} | {bare / phys:.2f} "
            f"| {bare / bare0:.2f} | 1.00 | |")  # fmt: skip
        say(f"| {n} | bare mj_step at rest, timers off | {bare0 * 1e6:.1f} | {bare0 / phys:.2f} | 1.00 "
            f"| {bare0 / bare:.2f} | |")  # fmt: skip
        say(f"| {n} | the run's physics (its torques replayed, timers off) | {phys * 1e6:.1f} | 1.00 "
            f"| {phys / bare0:.2f} | {phys / bare:.2f} | |")  # fmt: skip
        for kind in labels:
            if f"{kind}:{n}" not in med:
                continue
            per, target = m(kind, n), ""
            if kind == "mujoco":
                lim = TARGETS["loop"][int(n)]
                okp, ok0, ok = per / phys <= lim, per / bare0 <= lim, per / bare <= lim
                target = (
                    f"≤ {lim:g}×: {_met(okp)} against the run's physics, {_met(ok0)} against bare at rest "
                    f"(timers off), {_met(ok)} against the default"
                )
                verdicts.append((
                    f"closed loop ≤ {lim:g} × `mj_step` at N = {n}",
                    f"{per / phys:.2f} × the run's physics, {per / bare0:.2f} × bare at rest (timers off both), "
                    f"{per / bare:.2f} × bare at rest (its default timers)",
                    f"{_met(okp)} against the run's physics; {_met(ok0)} against bare at rest; {_met(ok)} against "
                    "the default",
                ))  # fmt: skip
            if kind == "mujoco-network":
                ratio = per / m("mujoco", n)
                target = f"network model on ≤ {TARGETS['network']:g}× the loop without: {ratio:.2f}×, "
                target += _met(ratio <= TARGETS["network"])
                verdicts.append((
                    f"network model on (delay, jitter, loss) ≤ {TARGETS['network']:g} × the loop without, N = 12",
                    f"{ratio:.2f} ×",
                    _met(ratio <= TARGETS["network"]),
                ))  # fmt: skip
            ratios = f"{per / phys:.2f} | {per / bare0:.2f} | {per / bare:.2f}"
            say(f"| {n} | {labels[kind]} | {per * 1e6:.1f} | {ratios} | {target} |")
    say("")
    say(
        "The replays followed their runs: at the last stored sample the replayed arms' angles differ from "
        f"the run's by at most {loop['replay_gap']:.1e} rad."
    )
    _command(r, say, verdicts, m)
    _alternatives(r, say, verdicts)
    say("")
    say("## Targets")
    say("")
    say("| target | figure | verdict |")
    say("|---|---|---|")
    for target, figure, verdict in verdicts:
        say(f"| {target} | {figure} | {verdict} |")
    return "\n".join(lines) + "\n"


def _command(r: dict, say, verdicts: list, m) -> None:
    c, reps = r["command"], r["reps"]
    duration = c["duration"]
    say("")
    say("## The whole command")
    say("")
    say(
        f"`arms run example2` as a user runs it ({duration:g} s simulated, default outputs: signals.npz at 100 Hz "
        "in float32, metrics.json, scenario.toml, three figures, run.rrd), warm caches, timed from outside. "
        "Beyond its loop, the command imports Python's numerical stack, builds the run, writes its files and "
        "waits for its output process (Rerun and matplotlib, started first, beside the loop). The target "
        "compares that time with bare `mj_step` (timers on) over the same steps. "
        f"Medians of {reps} runs at each N; the peak memory is that of one more run at each N, whose "
        "processes' memory is read every 20 ms (reading it slows the command, so the timed runs do not)."
    )
    say("")
    say(
        "| N | plant | command [s] | its loop [s] | beyond the loop [s] | bare mj_step, same steps [s] | "
        "beyond ÷ bare | target | peak memory | outputs on disk |"
    )
    say("|---|---|---|---|---|---|---|---|---|---|")
    for n, pairs in c["runs"].items():
        runs = [p["recording"] for p in pairs]
        wall, loop = _median(x["wall"] for x in runs), _median(x["loop"] for x in runs)
        size = _median(x["size"] for x in runs)
        peak, bare_run = c["memory"][n]["peak"], c["bare"][n]
        beyond = wall - loop
        if int(n) in TARGETS["command"]:
            limit = TARGETS["command"][int(n)]
            ratio = beyond / bare_run
            target = f"≤ {limit:g}×: {_met(ratio <= limit)}"
            verdicts.append((
                f"the command beyond its loop ≤ {limit:g} × bare `mj_step`, N = {n}, {duration:g} s",
                f"{ratio:.2f} × ({wall:.2f} s command, {loop:.2f} s loop, {bare_run:.2f} s bare)",
                _met(ratio <= limit),
            ))  # fmt: skip
        else:
            ok = peak <= TARGETS["memory_1000"] and size <= TARGETS["disk_1000"]
            target = f"memory ≤ 2 GB, outputs well under 1 GB: {_met(ok)}"
            verdicts.append((
                f"N = {n}, {duration:g} s on the analytic plant, default outputs: ≤ 2 GB of memory, outputs well "
                "under 1 GB",
                f"{peak / 2**20:.0f} MB peak (both processes), {size / 2**20:.0f} MB on disk",
                _met(ok),
            ))  # fmt: skip
        plant = "analytic" if n == "1000" else "MuJoCo"
        say(f"| {n} | {plant} | {wall:.2f} | {loop:.2f} | {beyond:.2f} | {bare_run:.2f} | {beyond / bare_run:.1f} "
            f"| {target} | {peak / 2**20:.0f} MB | {size / 2**20:.1f} MB |")  # fmt: skip
    m12 = c["runs"]["12"][-1]["recording"]["metrics"]
    say("")
    say(
        f"The summary line gives both: loop {m12['wall_time_s']:.2f} s (× {m12['real_time_factor']:.0f} real time), "
        f"command {m12['command_wall_time_s']:.2f} s (× {m12['command_real_time_factor']:.1f}); metrics.json holds "
        "`command_wall_time_s` and `command_real_time_factor` beside `wall_time_s`."
    )
    wall, _ = r["imports"]["stack"]
    say("")
    say(
        f"Importing the command's numerical stack alone ({STACK}) in a fresh process takes {wall:.2f} s (best of "
        "3), before any of the project's code; numba then initialises its compiler when the first function is "
        "loaded from its cache."
    )
    if c["timeline"]:
        say("")
        say("Where the time of one N = 12 command went (from its event trace, `ARMS_OUTPUTS_TRACE`):")
        say("")
        say("| phase | s |")
        say("|---|---|")
        for phase, secs in c["timeline"]:
            say(f"| {phase} | {secs:.2f} |")
    say("")
    say("## The recording")
    say("")
    say(
        f"The same command with and without its Rerun recording ({duration:g} s runs). The recording is made in "
        "the output process from the samples it keeps (every 10th); the loop's process only hands them on. "
        "Up to `recording.detail_agents` (24) arms every arm has its own entities; beyond, the first 24 keep "
        "theirs and every signal of every arm is one entity (`all_arms/...`), the other arms drawn as arrows in 3D."
    )
    say("")
    say(
        "| N | loop, recording [s] | loop, none [s] | command, recording [s] | command, none [s] | "
        "recording's cost ÷ loop | .rrd size | target |"
    )
    say("|---|---|---|---|---|---|---|---|")
    lim = TARGETS["recording"]
    for n, pairs in c["runs"].items():
        a, b = [p["recording"] for p in pairs], [p["none"] for p in pairs]
        la, lb = _median(x["loop"] for x in a), _median(x["loop"] for x in b)
        wa, wb = _median(x["wall"] for x in a), _median(x["wall"] for x in b)
        # each pair's cost (the two runs made one after the other), then the median over the pairs
        costs = [max(x["wall"] - y["wall"], x["loop"] - y["loop"], 0.0) / y["loop"] for x, y in zip(a, b, strict=True)]
        share = _median(costs)
        verdicts.append((f"recording ≤ {100 * lim:g} % of the loop, N = {n}, {duration:g} s", f"{100 * share:.1f} %",
                         _met(share <= lim)))  # fmt: skip
        say(f"| {n} | {la:.2f} | {lb:.2f} | {wa:.2f} | {wb:.2f} | {100 * share:.1f} % | "
            f"{_median(x['rrd'] for x in a) / 2**20:.1f} MB | ≤ {100 * lim:g} %: {_met(share <= lim)} |")  # fmt: skip
    say("")
    say(
        f"(The runs with and without the recording alternate, {reps} pairs at each N. A pair's cost is the "
        "larger of its two differences, command and loop, over its loop without recording (a negative difference "
        "is noise and counts as 0); the cost shown is the median over the pairs. The other columns are medians.)"
    )
    wall, cpu = r["imports"]["rerun"]
    first = next(iter(c["runs"]))
    loop0 = _median(p["none"]["loop"] for p in c["runs"][first])
    share = cpu / loop0
    say("")
    say(
        f"Importing Rerun's Python SDK alone, in a fresh process, takes {wall:.2f} s and {cpu:.2f} s of CPU (best "
        f"of 3): {100 * share:.0f} % of the N = {first} loop without recording ({loop0:.2f} s). "
        + (
            f"On two cores that import competes with the command's own start, so at N = {first} the recording "
            "cannot cost under 10 % of the loop whatever it logs; at larger N it is a fixed cost the loop outgrows."
            if share > lim
            else "That import alone is within the target."
        )
    )


def _alternatives(r: dict, say, verdicts: list) -> None:
    a = r["alternatives"]
    T = a["T"]
    say("")
    say("## The alternatives")
    say("")
    say(f"Example 2, N = 12, {T:g} s; tracking = max over agents of RMS(y_i − y0) over [{T / 2:g}, {T:g}] s.")
    say("")
    say("| implementation | wall [s] | tracking RMS [rad] | ours faster by | note |")
    say("|---|---|---|---|---|")
    ivp = a["ivp"]
    ref = ivp[-1]["rms"]
    usable = [v for v in ivp if np.isfinite(v["rms"]) and v["rms"] <= 1.05 * ref]  # within 5 % of the tightest
    best_ivp = min(usable, key=lambda v: v["wall"])
    ours = [{**o, "wall": _median(o["walls"])} for o in a["ours"]]
    equal = [o for o in ours if np.isfinite(o["rms"]) and o["rms"] <= best_ivp["rms"]]
    best_ours = min(equal, key=lambda o: o["wall"]) if equal else None
    for v in ivp:
        used = v is best_ivp
        ratio = f"{v['wall'] / best_ours['wall']:.1f}×" if best_ours and used else ""
        say(f"| solve_ivp RK45, rtol {v['rtol']:g}{' (used)' if used else ''} | {v['wall']:.3f} | {v['rms']:.4g} "
            f"| {ratio} | {v['nfev']} RHS evaluations; u = u_d (Lemma 1), no hysteresis states |")  # fmt: skip
    for o in ours:
        used = best_ours is not None and o["dt"] == best_ours["dt"]
        say(f"| ours, analytic plant, dt = {o['dt'] * 1e3:g} ms{' (used)' if used else ''} | {o['wall']:.3f} | "
            f"{o['rms']:.4g} | | sampled-data loop with exact inverse and hysteresis |")  # fmt: skip
    if best_ours:
        ratio = best_ivp["wall"] / best_ours["wall"]
        lim = TARGETS["solve_ivp"]
        verdicts.append((f"ours ≥ {lim:g} × faster than the `solve_ivp` closed loop at equal tracking accuracy",
                         f"{ratio:.1f} ×", _met(ratio >= lim)))  # fmt: skip
        say("")
        say(f"At equal tracking accuracy (ours {best_ours['rms']:.4g} ≤ solve_ivp {best_ivp['rms']:.4g} rad): ours "
            f"is {ratio:.1f}× faster.")  # fmt: skip
    py, us = _median(a["plain"]), _median(a["compiled"])
    say("")
    say(f"| loop on MuJoCo, N = 12, {a['plain_T']:g} s | µs per step | ours faster by |")
    say("|---|---|---|")
    say(f"| the same laws as plain Python (NUMBA_DISABLE_JIT=1: a Python loop over agents) | {py * 1e6:.1f} "
        f"| {py / us:.0f}× |")  # fmt: skip
    say(f"| ours (compiled loop) | {us * 1e6:.1f} | 1× |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="the measurements (bench.py --json FILE)")
    ap.add_argument("--write", type=Path, default=None, help="write the report there (docs/performance.md)")
    args = ap.parse_args()
    text = render(json.loads(args.results.read_text()))
    print(text, end="")
    if args.write is not None:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
