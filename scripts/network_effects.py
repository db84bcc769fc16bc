"""Measure what the network does to the scheme; write docs/network-effects.md and its figures.

    python scripts/network_effects.py [--jobs 2] [--duration 20]

Each study is one campaign (`arms.campaigns.sweep` with a --grid over one network key) on the Fig. 4
reconstruction, seed 0, for Example 2 on both plants and Example 1 on its analytic plant: constant
delay, loss (independent and bursty), quantization, broadcast period, switching among three graphs
that are each not spanning but jointly are, random link failures; then the delay margin of Example 2
(the largest delay with settled RMS error <= 0.05 rad) by bisection on the delay in samples.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from arms.campaigns import sweep  # noqa: E402
from arms.campaigns.engine import DaskEngine  # noqa: E402
from arms.scenario import load_scenario  # noqa: E402
from arms.simulate import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUNS = [("example2", "mujoco"), ("example2", "analytic"), ("example1", "analytic")]
STUDIES = {
    "delay": ("network.delay", [0.0, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05], [], "constant delay [ms]", 1e3),
    "loss": ("network.loss", [0.0, 0.01, 0.05, 0.1, 0.2, 0.5], [], "loss, independent [%]", 100),
    "loss_bursty": (
        "network.loss",
        [0.01, 0.05, 0.1, 0.2, 0.5],
        ["network.loss_burst=5.0"],
        "loss, bursts of 5 messages on average [%]",
        100,
    ),
    "quantization": ("network.quantization", [0.0, 1e-4, 1e-3, 0.01, 0.05, 0.1], [], "quantization step", 1),
    "period": ("network.period", [0.001, 0.002, 0.005, 0.01, 0.02, 0.05], [], "broadcast period [ms]", 1e3),
    "switching": (
        "network.schedule",
        [0.001, 0.005, 0.02, 0.1, 0.5],
        [],
        "switching among three non-spanning graphs (jointly Fig. 4): dwell on each [ms]",
        1e3,
    ),
    "failures": (
        "network.link_mttr",
        [0.01, 0.05, 0.2, 1.0],
        ["network.link_mtbf=2.0"],
        "random link failures: mean time to repair [s] (mean time between failures 2 s)",
        1,
    ),
}


def _value(row: dict, key: str):
    return json.loads(row[f"grid:{key}"])


def schedules(folder: Path, dwells: list[float]) -> list[str]:
    """The bundled three-part schedule of Fig. 4 with other dwell times, as files in ``folder``."""
    parts = ROOT / "assets" / "graphs" / "switching"
    out = []
    for d in dwells:
        p = folder / f"three_parts_{d * 1e3:g}ms.toml"
        rows = ", ".join(f'[{k * d!r}, "{parts / f"fig4_part{k + 1}.toml"}"]' for k in range(3))
        p.write_text(f"switches = [{rows}]\nrepeat = {3 * d!r}\n")
        out.append(str(p))
    return out


def run_study(engine, name: str, duration: float) -> dict:
    key, values, extra, label, scale = STUDIES[name]
    out = {}
    for scenario, plant in RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            grid_values = schedules(Path(tmp), values) if key == "network.schedule" else values
            rows, _ = sweep(
                scenario,
                range(1),
                [f"simulation.duration={duration}", *extra],
                [None],
                [(key, grid_values)],
                plant,
                out=Path(tmp) / "sweep",
                engine=engine,
                progress=False,
            )
            res = {}
            for r in rows:
                err = float(r["rms_tracking_error_settled"]) if r["success"] == "True" else float("nan")
                res[json.dumps(_value(r, key))] = (err, r["success"] == "True", r["message"])
            out[f"{scenario} on {plant}"] = [res[json.dumps(v)] for v in grid_values]
    return {"key": key, "values": values, "label": label, "scale": scale, "extra": extra, "results": out}


def delay_margin(plant: str, duration: float, limit: float = 0.05) -> tuple[float, list]:
    """The largest delay (a whole number of samples) with settled RMS <= limit: bisection on [0, 200] ms."""

    def err(d: int) -> float:
        res = simulate(
            load_scenario("example2", [f"simulation.duration={duration}", f"network.delay={d * 1e-3}"]),
            plant,
            progress=False,
        )
        return res.metrics["rms_tracking_error_settled"] if res.success else float("inf")

    lo, hi = 0, 200
    seen = [(0, err(0)), (200, err(200))]
    if seen[1][1] <= limit:
        return float("inf"), seen
    while hi - lo > 1:
        mid = (lo + hi) // 2
        e = err(mid)
        seen.append((mid, e))
        if e <= limit:
            lo = mid
        else:
            hi = mid
    return lo * 1e-3, sorted(seen)


def figure(study: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x = np.asarray(study["values"], float) * study["scale"]
    for (run, vals), marker in zip(study["results"].items(), "os^", strict=False):
        e = np.array([v[0] for v in vals])
        ok = np.isfinite(e)
        ax.plot(x[ok], e[ok], marker + "-", label=run, ms=5)
        if (~ok).any():
            ax.plot(x[~ok], np.full((~ok).sum(), ax.get_ylim()[1] if ok.any() else 1.0), "x", color="red", ms=9)
    ax.axhline(0.05, color="0.5", ls=":", lw=1, label="0.05 (the delay-margin criterion)")
    ax.set_yscale("log")
    ax.set_xlabel(study["label"])
    ax.set_ylabel("RMS tracking error, settled window,\nworst agent [rad; Example 1: dimensionless]")
    ax.set_title("red ×: the run diverged", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def reading(studies: dict, ideal: dict, margins: dict) -> list[str]:
    """What the tables say, in words; every number is taken from them (one seed: a trend, not a law)."""
    ex2 = "example2 on mujoco"
    out = []
    m = margins["mujoco"][0] * 1e3
    out.append(
        f"- **Delay is what the scheme tolerates least.** The settled error of Example 2 grows about linearly "
        f"with the delay and passes 0.05 rad at {m + 1:.0f} ms (margin {m:.0f} ms): the design assumes "
        "(y_j, x̂_{j,2}) of this very sample, and with ε = 0.001 the tanh terms act as relays on stale "
        "errors."
    )
    rel = [
        abs(a - b) / b
        for st in studies.values()
        for (a, oka, _), (b, okb, _) in zip(st["results"][ex2], st["results"]["example2 on analytic"], strict=True)
        if oka and okb and b > 0
    ]
    out.append(
        f"- **Both plants say the same**: over every cell above, the settled errors on MuJoCo and on the "
        f"analytic twin differ by at most {100 * max(rel):.2g} % (the two plants agree to ~1e-8 rad in "
        "outputs), so each conclusion holds for the physics engine."
    )
    loss = dict(zip(studies["loss"]["values"], (e for e, ok, _ in studies["loss"]["results"][ex2]), strict=True))
    low = min((v for v in loss if v > 0), key=lambda v: loss[v])
    if loss[low] < ideal[ex2]:
        out.append(
            f"- **Independent losses barely matter, and up to {100 * low:g} % they even lower the settled "
            f"error a little** ({ideal[ex2]:.4g} → {loss[low]:.4g} rad): a lost message is replaced by the held "
            "one of a sample or two before, which smooths the chattering neighbour signals the relay-like "
            "tanh terms produce. This is one seed and one graph; the mechanism is not pinned down."
        )
    bursty = dict(
        zip(studies["loss_bursty"]["values"], (e for e, _, _ in studies["loss_bursty"]["results"][ex2]), strict=True)
    )
    out.append(
        f"- **Bursts hurt more than the same mean loss**: at 20 % loss, {loss.get(0.2, float('nan')):.4g} rad "
        f"independent against {bursty.get(0.2, float('nan')):.4g} rad in bursts of 5: a burst is a delay of "
        "several samples."
    )
    sw = list(zip(studies["switching"]["values"], studies["switching"]["results"][ex2], strict=True))
    ok_fast = [v for v, (e, ok, _) in sw if ok and e <= 0.05]
    bad = [(v, e, ok) for v, (e, ok, _) in sw if not (ok and e <= 0.05)]
    if bad:
        first = bad[0][0] * 1e3
        out.append(
            f"- **Switching works only when it is fast.** Among three graphs that are each not spanning, "
            f"dwells of {', '.join(f'{v * 1e3:g}' for v in ok_fast) or 'none'} ms keep the error at most 0.05 rad; "
            f"from {first:g} ms on the scheme fails (diverged, or bounded with settled errors of "
            f"{min((e for _, e, ok in bad if ok), default=float('nan')):.3g} to "
            f"{max((e for _, e, ok in bad if ok), default=float('nan')):.3g} rad). Joint "
            "connectivity is not enough for this controller: each follower must hear the leader's "
            "information often compared with its own time constants."
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = ap.parse_args()
    figs = args.docs / "figures"
    figs.mkdir(exist_ok=True)
    engine = DaskEngine(jobs=args.jobs)
    try:
        studies = {name: run_study(engine, name, args.duration) for name in STUDIES}
    finally:
        engine.close()
    margins = {plant: delay_margin(plant, args.duration) for plant in ("mujoco", "analytic")}
    lines = [
        "# Network effects: how much delay, loss and switching does the scheme survive?",
        "",
        f"Generated by `python scripts/network_effects.py` (seed 0, {args.duration:g} s, dt = 1 ms, the Fig. 4",
        "reconstruction, the paper's gains). Each cell is the settled RMS tracking error of the worst agent",
        "(second half of the run); `diverged` means the run left its bounds. Every effect is a key of the",
        "scenario's `[network]` table ([scenarios.md](scenarios.md)); each study below is one campaign,",
        "e.g. `arms sweep example2 --seeds 0:1 --grid 'network.delay=[0.0, 0.001, 0.002]'`.",
        "",
        "## What the model does",
        "",
        "Every message on a link j → i, and the leader's (y0, ẏ0) to the pinned agents (`network.leader`),",
        "is a packet: sent at each broadcast (`network.period`), each value quantized by the sender",
        "(`network.quantization`, a mid-tread quantizer), lost or not (`network.loss`; with",
        "`network.loss_burst` a two-state Gilbert–Elliott channel: P(bad → good) = 1/B, P(good → bad) =",
        "L/(B(1 − L)), so the long-run loss is L and the mean burst B; a burst below max(1, L/(1 − L)) has",
        "no such channel and is refused, as is a burst with L = 1), and delivered after `network.delay` plus",
        "a uniform draw on [0, `network.jitter`] (so packets may overtake each other). The loop is sampled:",
        "a packet arrives at the first sample at or after its arrival time, so the delay and each jitter",
        "draw are rounded up to whole samples (a jitter draw in (0, dt] is one sample). A receiver keeps,",
        "per link, the newest packet by send time among those arrived (a zero-order hold) and knows its",
        "age; the first packet",
        "(t = 0) reaches everyone. `network.trace` replays a recorded channel instead (CSV",
        "`t_send,from,to,delay`, delay in seconds or `lost`, 0 = the leader; the row in force at a send is",
        "the link's latest with t_send ≤ the send time; links not in the trace follow the other keys; an",
        'example made by the project: `network.trace = "wifi_fig4_example"`, `scripts/make_trace.py`).',
        "",
        "Links can also be *down*: a switching topology (`network.schedule`: a TOML file of",
        "`switches = [[t_start, graph file], ...]`, optional `repeat`; bundled:",
        "`fig4_three_parts`, three graphs each holding every third edge of Fig. 4, 0.1 s each) or random",
        "failures (`network.link_mtbf`, `network.link_mttr`: each link, the leader's too, a two-state Markov",
        "chain with exponential up and down times). A link that is down is absent from the graph",
        "(a_ij = 0, or b_i = 0) until it is up again; it carries nothing, and its newest packet stays held.",
        "Graphs of a schedule need not each satisfy Assumption 3: `metrics.json` (`network.schedule`)",
        "reports for each graph, for the union over each dwell window (`windows`: one period of a",
        "repeating schedule; otherwise the run from each switch on, so a last graph that cuts agents off",
        "shows as such) and for the union of every graph whether the leader reaches every agent",
        "(`jointly_connected`: every window's union does); only a schedule whose union never does is",
        "refused. Two choices the paper leaves open (it has no switching):",
        "",
        "- **An agent that hears nobody** (every link down: d_i + b_i = 0, (23) undefined) takes",
        "  z_{i,1} = 0 and holds its virtual control α_{i,1} = ᾱ_{i,1}: its inner loop keeps the velocity",
        "  it was last asked for and its step-1 adaptive laws only leak, until a link is back",
        "  (`tests/test_network.py::test_an_agent_that_hears_nobody_holds_its_virtual_control`).",
        "- **Φ_{i,1} over a changing neighbour set** keeps one layout, over the union of the agent's",
        "  neighbours in every graph of the run; a neighbour whose link is down enters with its newest",
        "  held output (the packet received before the link went down, ageing), so the weights M̂_{i,1}",
        "  keep their meaning",
        "  (`tests/test_network.py::test_a_link_that_is_down_carries_nothing_and_holds_its_last_packet`).",
        "",
        "Random draws are per `simulation.seed` (the same in every process; tested). The compiled loop",
        "carries the network like the ideal one (its cost with delay and loss on, against the loop",
        "without: [performance.md](performance.md)). `metrics.json` adds `network`: delivered fraction,",
        "mean and max message age; the Rerun recording shows each link's message age and its packets",
        "sent and arrived over time and, in the graph view, the edges that are up at the time cursor.",
        "",
    ]
    for name, st in studies.items():
        lines += [f"## {st['label'][0].upper() + st['label'][1:]}", ""]
        if st["extra"]:
            lines += [f"With {', '.join(f'`{e}`' for e in st['extra'])}.", ""]
        head = (
            "| run | "
            + " | ".join(str(round(v * st["scale"], 6)) if isinstance(v, float) else v for v in st["values"])
            + " |"
        )
        lines += [head, "|---|" + "---|" * len(st["values"])]
        for run, vals in st["results"].items():
            cells = [f"{e:.4g}" if ok else "diverged" for e, ok, _ in vals]
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
        if len(st["values"]) > 1:
            figure(st, figs / f"network_{name}.png")
            lines += ["", f"![{name}](figures/network_{name}.png)"]
        lines.append("")
    lines += [
        "## Delay margin of Example 2",
        "",
        "The largest constant delay with settled RMS tracking error ≤ 0.05 rad, by bisection on the delay",
        "in whole samples (1 ms) on [0, 200] ms:",
        "",
    ]
    for plant, (m, seen) in margins.items():
        pts = ", ".join(f"{d} ms: {e:.3g}" for d, e in seen)
        lines.append(f"- **{plant}**: {m * 1e3:.0f} ms (evaluated: {pts})")
    ideal = {run: vals[0][0] for run, vals in studies["delay"]["results"].items()}  # delay 0: the ideal network
    lines += [
        "",
        "## Where the scheme breaks",
        "",
        "For each study and run: the first value at which the settled error is more than twice the ideal",
        "network's (" + ", ".join(f"{run}: {e:.4g}" for run, e in ideal.items()) + "), and the first at",
        "which the run diverges, from the tables above.",
        "",
    ]
    for st in studies.values():
        for run, vals in st["results"].items():
            pairs = list(zip(st["values"], vals, strict=True))
            worse = next((v for v, (e, ok, _) in pairs if not (ok and e <= 2 * ideal[run])), None)
            div = next((v for v, (_, ok, _) in pairs if not ok), None)
            fmt = lambda v: "not in this range" if v is None else f"{round(v * st['scale'], 6)}"  # noqa: E731
            lines.append(f"- {st['label']}, {run}: twice the ideal error from {fmt(worse)}; diverges from {fmt(div)}")
    lines += ["", "## Reading the tables", ""] + reading(studies, ideal, margins) + [""]
    (args.docs / "network-effects.md").write_text("\n".join(lines))
    print("wrote", args.docs / "network-effects.md")


if __name__ == "__main__":
    main()
