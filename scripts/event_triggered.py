"""Event-triggered messages against periodic sending at the same rate; writes docs/event-triggered.md.

    python scripts/event_triggered.py [--jobs 2] [--duration 20]

Every case is a campaign case (`arms.campaigns.sweep`, one sweep per configuration and condition,
on one Dask cluster): Example 2 on the analytic plant, the paper's gains, on the Fig. 4
reconstruction (seed 0) and five random graphs of the class random:12 (seeds 0-4, each its own
initial conditions), each with the network ideal but for the sending, and with a 5 ms delay and
10 % loss on top.  The triggers (`network.trigger`) over a range of thresholds; periodic sending
(`network.period`) over a range of periods, with and without the receivers' linear predictor.  For
each trigger setting and graph, the periodic sending at the same average rate is interpolated (in
log-log) from that graph's periodic curve with the same predictor setting; the comparison is paired
per graph.  The documented setting is then run on both plants on Fig. 4.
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
PRED = ["network.predictor=linear", "network.trigger_reference=predicted"]
TRIGGERS = {  # name -> (fixed keys, the swept key, its values)
    "fixed": (["network.trigger=fixed"], "network.trigger_threshold", [0.005, 0.01, 0.02, 0.05, 0.1]),
    "fixed, predicted": (["network.trigger=fixed", *PRED], "network.trigger_threshold",
                         [0.005, 0.01, 0.02, 0.03, 0.05]),
    "relative, predicted": (["network.trigger=relative", "network.trigger_floor=0.002", *PRED], "network.trigger_sigma",
                            [0.005, 0.01, 0.02, 0.05, 0.1]),
    "switching, predicted": (["network.trigger=switching", "network.trigger_sigma=0.01", "network.trigger_floor=0.002",
                              "network.trigger_switch=1.0", *PRED], "network.trigger_threshold",
                             [0.005, 0.01, 0.02, 0.03, 0.05]),
}  # fmt: skip
PERIODS = [0.002, 0.003, 0.005, 0.008, 0.01, 0.02, 0.05]
PERIODIC = {"periodic": [], "periodic, predicted": ["network.predictor=linear"]}
MATCH = {"fixed": "periodic"}  # the periodic curve each trigger is held to (the same predictor setting)
CONDITIONS = {"ideal": [], "delay 5 ms, loss 10 %": ["network.delay=0.005", "network.loss=0.1"]}
DOCUMENTED = ["network.trigger=fixed", "network.trigger_threshold=0.02", *PRED]
N_RANDOM, RANDOM_SEEDS = 12, range(5)


def campaign(engine, scenario: str, sets: list[str], key: str, values: list, duration: float, out: Path) -> list:
    rows = []
    for n, (seeds, topo) in enumerate(((range(1), [None]), (RANDOM_SEEDS, [N_RANDOM]))):
        r, _ = sweep(scenario, seeds, [f"simulation.duration={duration}", *sets], topo, [(key, values)], "analytic",
                     out=out / str(n), engine=engine, progress=False)  # fmt: skip
        rows += r
    return rows


def cells(rows: list, key: str) -> dict:
    """{graph: [(value, messages/s per agent, settled RMS or nan), ...]} from a sweep's rows."""
    out: dict = {}
    for r in rows:
        ok = r["success"] == "True"
        g = "fig4" if r["topology"] == "scenario" else f"{r['topology']} seed {r['seed']}"
        rate = float(r["network.send_fraction"]) / 1e-3 if ok else float("nan")
        out.setdefault(g, []).append((json.loads(r[f"grid:{key}"]), rate, float(r["rms_tracking_error_settled"])
                                      if ok else float("nan")))  # fmt: skip
    return {g: sorted(v) for g, v in out.items()}


def _g(v: float) -> str:
    """A number to 4 digits; — where there is none (no periodic point at that rate, a diverged run)."""
    return f"{v:.4g}" if np.isfinite(v) else "—"


def _median(values: list) -> float:
    v = np.asarray(values, float)
    return float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")


def at_rate(curve: list, rate: float) -> float:
    """The periodic curve's settled RMS at ``rate`` messages/s, interpolated in log-log (nan outside it)."""
    pts = sorted((r, e) for _, r, e in curve if np.isfinite(e) and r > 0)
    if len(pts) < 2 or not pts[0][0] <= rate <= pts[-1][0]:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.exp(np.interp(np.log(rate), x, y)))


def figure(results: dict, periodic: dict, cond: str, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colours = ("#332288", "#CC6677", "#117733", "#AA4499", "#88CCEE", "#999933")
    for ax, which in zip(axes, ("fig4", "random"), strict=True):
        for (name, per_graph), c in zip([*results.items(), *periodic.items()], colours, strict=False):
            graphs = ["fig4"] if which == "fig4" else [g for g in per_graph if g != "fig4"]
            rates = np.array([[p[1] for p in per_graph[g]] for g in graphs])
            errs = np.array([[p[2] for p in per_graph[g]] for g in graphs])
            style = "--" if name.startswith("periodic") else "-"
            ax.plot(np.nanmedian(rates, axis=0), np.nanmedian(errs, axis=0), style + "o", color=c, ms=4, label=name)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("messages per agent per second")
        ax.set_title("Fig. 4" if which == "fig4" else f"random:{N_RANDOM}, median over {len(RANDOM_SEEDS)} graphs",
                     fontsize=9)  # fmt: skip
    axes[0].set_ylabel("settled RMS tracking error, worst agent [rad]")
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.suptitle(f"Example 2 (analytic), {cond}: triggers (solid) and periodic sending (dashed)", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.8, bottom=0.13, top=0.87, wspace=0.08)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = ap.parse_args()
    (args.docs / "figures").mkdir(exist_ok=True)
    engine = DaskEngine(jobs=args.jobs)
    data = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            base = Path(tmp)
            for cond, extra in CONDITIONS.items():
                trig = {name: cells(campaign(engine, "example2", [*fixed, *extra], key, vals, args.duration,
                                             base / f"{cond}-{name}"), key)
                        for name, (fixed, key, vals) in TRIGGERS.items()}  # fmt: skip
                per = {name: cells(campaign(engine, "example2", [*sets, *extra], "network.period", PERIODS,
                                            args.duration, base / f"{cond}-{name}"), "network.period")
                       for name, sets in PERIODIC.items()}  # fmt: skip
                data[cond] = (trig, per)
    finally:
        engine.close()
    documented = {}
    for plant in ("analytic", "mujoco"):
        res = simulate(load_scenario("example2", DOCUMENTED), plant, progress=False)
        documented[plant] = res.metrics
    lines = [
        "# Event-triggered messages against periodic sending at the same rate",
        "",
        "Generated by `python scripts/event_triggered.py` (Example 2, analytic plant, the paper's gains, "
        f"{args.duration:g} s,",
        f"dt = 1 ms; the Fig. 4 reconstruction, seed 0, and {len(RANDOM_SEEDS)} random graphs of random:{N_RANDOM}, "
        "seeds",
        f"{RANDOM_SEEDS.start}–{RANDOM_SEEDS.stop - 1}). Every case runs through the campaign engine (`arms sweep`).",
        "",
        "A follower sends only when its trigger fires (`network.trigger`, [scenarios.md](scenarios.md)):",
        "`fixed` when ‖m_i − m_i,sent‖ > `trigger_threshold`, `relative` when it exceeds",
        "`trigger_sigma`·‖m_i‖ + `trigger_floor`, `switching` relative below `trigger_switch` and fixed above",
        "(m_i the message, (y_i, x̂_{i,2}) for the paper's controller); at most once per",
        "`trigger_min_interval` (at least one sample: no Zeno behaviour) and at least once per",
        '`trigger_max_interval` when set (a heartbeat). With `trigger_reference = "predicted"` the',
        'deviation is measured from what the receivers predict with `network.predictor = "linear"`',
        "(the last message extrapolated by its age). The leader sends every sample. Receivers hold the",
        "last message they got. `metrics.json` counts: `network.send_fraction` (agent-samples with a",
        "send), `messages_per_agent_per_s`, `inter_event_min_s`, `inter_event_median_s`.",
        "",
        "**The comparison.** For each trigger setting and graph, the periodic sending at the same average",
        "rate (the same predictor setting: `fixed` against plain periodic sending, the predicted triggers",
        "against periodic sending with the predictor) is interpolated in log-log from that graph's",
        f"periodic curve (periods {', '.join(f'{p * 1e3:g}' for p in PERIODS)} ms). `better on` counts the",
        "graphs where the trigger's settled RMS is below the periodic one at its rate (paired, per graph); `—`:",
        "no periodic point at that rate (faster than every 2 ms, or slower than every 50 ms).",
        "",
    ]
    for cond, (trig, per) in data.items():
        lines += [f"## {cond[0].upper() + cond[1:]}", "",
                  "| trigger | setting | messages/agent/s (Fig. 4; random median) | settled RMS (Fig. 4; random "
                  "median, "
                  "max) | periodic at the same rate (Fig. 4; random median) | better on |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for name, per_graph in trig.items():
            curve_name = MATCH.get(name, "periodic, predicted")
            curve = per[curve_name]
            key = TRIGGERS[name][1].split(".")[1]
            for n_val in range(len(TRIGGERS[name][2])):
                f4 = per_graph["fig4"][n_val]
                rnd = [per_graph[g][n_val] for g in per_graph if g != "fig4"]
                pf4 = at_rate(curve["fig4"], f4[1])
                prnd = [at_rate(curve[g], per_graph[g][n_val][1]) for g in per_graph if g != "fig4"]
                pairs = [(per_graph[g][n_val][2], at_rate(curve[g], per_graph[g][n_val][1])) for g in per_graph]
                pairs = [(a, b) for a, b in pairs if np.isfinite(a) and np.isfinite(b)]
                wins = sum(1 for a, b in pairs if a < b)
                rr = np.array([p[1] for p in rnd])
                re = np.array([p[2] for p in rnd])
                lines.append(
                    f"| {name} | {key} = {f4[0]:g} | {_g(f4[1])}; {_g(np.nanmedian(rr))} | {_g(f4[2])}; "
                    f"{_g(np.nanmedian(re))}, {_g(np.nanmax(re))} | {_g(pf4)}; {_g(_median(prnd))} "
                    f"({curve_name}) | {wins} of {len(pairs)} |"
                )
        fig_name = "event_triggered_" + ("ideal" if cond == "ideal" else "delay_loss") + ".png"
        figure(trig, per, cond, args.docs / "figures" / fig_name)
        lines += ["", f"![{cond}](figures/{fig_name})", ""]
    lines += ["## The documented setting", "",
              "`" + " ".join(f"--set {s}" for s in DOCUMENTED) + "` on Fig. 4 (20 s, seed 0):", "",
              "| plant | settled RMS [rad] | send fraction | messages/agent/s | inter-event min, median [ms] |",
              "|---|---|---|---|---|"]  # fmt: skip
    for plant, m in documented.items():
        n = m["network"]
        lines.append(
            f"| {plant} | {m['rms_tracking_error_settled']:.4g} | {n['send_fraction']:.3f} | "
            f"{np.mean(n['messages_per_agent_per_s']):.4g} | {n['inter_event_min_s'] * 1e3:g}, "
            f"{n['inter_event_median_s'] * 1e3:g} |"
        )
    lines += ["", "## Reading", "", *reading(data), "", *TAIL]
    (args.docs / "event-triggered.md").write_text("\n".join(lines))
    print("wrote", args.docs / "event-triggered.md")


TAIL = [
    "## Choosing a threshold, and seeing the events",
    "",
    "`arms tune` searches a threshold as it searches gains, with the messages per second as an",
    "objective ([design.md](design.md#arms-tune)): for example the fewest messages under a tracking",
    "bound, the gains left as they are,",
    "",
    "```",
    "arms tune example2 --topology scenario --train-seeds 0:4 --trials 20 --plant analytic \\",
    "    --set network.trigger=fixed --set network.trigger_threshold=0.02 \\",
    "    --no-gains --param network.trigger_threshold=1e-3:0.1 \\",
    "    --objectives tracking,messages --choose messages --max-rms 0.03 --out runs/tune-trigger",
    "```",
    "",
    "The recording (`run.rrd`) has each arm's messages sent so far in `network/messages_sent`, one",
    'series per arm (its slope is the arm\'s rate), in the tab "messages sent per arm"; the signals',
    "`net_agent_sent` (per follower, 1 at a sample it sent) and `net_events` are in `signals.npz`.",
    "",
]


def reading(data: dict) -> list[str]:
    """Where a trigger beats periodic sending at its rate, and where not, counted over the table's rows."""
    out = []
    for cond, (trig, per) in data.items():
        total = better = 0
        for name, per_graph in trig.items():
            curve = per[MATCH.get(name, "periodic, predicted")]
            for g, pts in per_graph.items():
                for _, rate, e in pts:
                    b = at_rate(curve[g], rate)
                    if np.isfinite(e) and np.isfinite(b):
                        total += 1
                        better += e < b
        out.append(
            f"- **{cond}**: over every trigger setting and graph with a periodic point at the same rate, the "
            f"trigger's settled RMS is below periodic sending's in {better} of {total} cases"
            + (": at equal rate, the triggers do not beat periodic sending here." if better <= total / 2 else ".")
        )
    return out


if __name__ == "__main__":
    main()
