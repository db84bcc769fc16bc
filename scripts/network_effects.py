"""Measure what the network does to the scheme; write docs/network-effects.md and its figures.

    python scripts/network_effects.py [--jobs 2] [--duration 20] [--margin-duration 100]

Each study is one campaign (`arms.campaigns.sweep` with a --grid over one network key) on the Fig. 4
reconstruction, seed 0, for Example 2 on both plants and Example 1 on its analytic plant: constant
delay, loss (independent and bursty), quantization, broadcast period, switching among three graphs
that are each not spanning but jointly are, random link failures; every cell gives the settled error,
the lag floor (an ideal follower on the run's own deliveries, arms/network/floor.py) and the excess
over it.  Then the receiver-side predictor against no predictor, and the margins: for delay, burst
loss, quantization and broadcast period, the largest value at which the closed loop stays bounded
(it does not diverge within --margin-duration seconds, and its excess over the floor over the last
fifth of the run is at most twice that over [0.4, 0.6] of it), by bisection on a grid, on Fig. 4
(three seeds) and on ten random graphs of the class random:12, run as tasks on the campaign engine's
Dask cluster.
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
from arms.campaigns.cases import random_topology  # noqa: E402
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


# studies whose lag floor is no reference: among graphs that are each not spanning, most agents are cut off most of
# the time, and the ideal follower that goes on at its last velocity drifts (tens of rad, measured)
NO_FLOOR = {"switching"}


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
                ok = r["success"] == "True"
                err = float(r["rms_tracking_error_settled"]) if ok else float("nan")
                floor = float(r["network.lag_floor_rms"]) if ok else float("nan")
                res[json.dumps(_value(r, key))] = (err, ok, r["message"], floor)
            out[f"{scenario} on {plant}"] = [res[json.dumps(v)] for v in grid_values]
    return {"key": key, "values": values, "label": label, "scale": scale, "extra": extra, "results": out,
            "floor": name not in NO_FLOOR}  # fmt: skip


PREDICTOR_DELAYS = [0.001, 0.002, 0.005, 0.01, 0.02, 0.05]
PREDICTOR_RUNS = [("example2", "mujoco"), ("example2", "analytic"), ("example1", "analytic")]
ROUGH = ["network.jitter=0.005", "network.loss=0.1"]  # the predictor with jitter and loss too (delay 10 ms)

# the margins: effect -> (what is searched, the grid of values, fixed keys, label, shown as)
MARGINS = {
    "delay": ("network.delay", [float(d) * 1e-3 for d in np.unique(np.round(np.geomspace(1, 1000, 40)))], [],
              "constant delay", "ms", 1e3),
    "delay_followers": ("network.delay", [float(d) * 1e-3 for d in np.unique(np.round(np.geomspace(1, 1000, 40)))],
                        ["network.leader=false"], "constant delay on the followers' links only (the leader's exact)",
                        "ms", 1e3),
    "burst_loss": ("network.loss", [float(v) for v in np.round(np.linspace(0.02, 0.9, 45), 4)],
                   ["network.loss_burst=10.0"], "loss in bursts of 10 messages on average", "%", 100),
    "quantization": ("network.quantization", [float(v) for v in np.geomspace(1e-3, 10.0, 41)], [],
                     "quantization step", "", 1),
    "period": ("network.period", [float(p) * 1e-3 for p in np.unique(np.round(np.geomspace(2, 1000, 40)))], [],
               "broadcast period", "ms", 1e3),
}  # fmt: skip
MARGIN_RUNS = [  # (scenario, plant, effects)
    ("example2", "analytic", ["delay", "delay_followers", "burst_loss", "quantization", "period"]),
    ("example2", "mujoco", ["delay"]),
    ("example1", "analytic", ["delay", "period"]),
]
FIG4_SEEDS = (0, 1, 2)
RANDOM = (12, range(10))  # random:12, graph seeds 0..9 (each its own initial conditions too)
GROWTH_FLOOR = 1e-3  # the excess over [0.4, 0.6] of the run counts as at least this when it is compared


def excess(res, a: float, b: float) -> float:
    """Settled-style RMS (worst agent) of y − y0 over [a, b) minus that of the lag floor, from the stored rows."""
    t = res.time
    w = (t >= a) & (t < b)
    y0 = res["y0"][w].astype(float)[:, None]
    e = float(np.max(np.sqrt(np.mean((res["y"][w].astype(float) - y0) ** 2, axis=0))))
    yf = res.signals.get("y_floor") if "y_floor" in res.signals else None
    f = float(np.max(np.sqrt(np.mean((yf[w].astype(float) - y0) ** 2, axis=0)))) if yf is not None else 0.0
    return e - f


def bounded(scenario: str, plant: str, sets: list[str], duration: float) -> tuple[bool, str]:
    """Whether the closed loop stays bounded (see the module), and what was seen."""
    res = simulate(load_scenario(scenario, [f"simulation.duration={duration}", *sets]), plant, progress=False)
    if res.status != "completed":
        return False, f"diverged at {res.failure.time:.3g} s" if res.failure else res.message
    early, late = excess(res, 0.4 * duration, 0.6 * duration), excess(res, 0.8 * duration, duration)
    grows = late > 2.0 * max(early, GROWTH_FLOOR)
    return not grows, f"excess {early:.3g} then {late:.3g}"


def margin_task(scenario: str, plant: str, effect: str, graph: str | None, seed: int, duration: float) -> dict:
    """The largest bounded value of the effect's grid by bisection (the grid's order assumed monotone)."""
    key, grid, extra, *_ = MARGINS[effect]
    fixed = [f"simulation.seed={seed}", *extra, *([f'graph.file="{graph}"'] if graph else [])]
    seen = {}

    def ok(i: int) -> bool:
        if i not in seen:
            seen[i] = bounded(scenario, plant, [*fixed, f"{key}={grid[i]!r}"], duration)
        return seen[i][0]

    lo, hi = -1, len(grid)
    if ok(len(grid) - 1):
        lo = len(grid) - 1
    elif not ok(0):
        hi = 0
    else:
        lo, hi = 0, len(grid) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if ok(mid):
                lo = mid
            else:
                hi = mid
    return {
        "scenario": scenario, "plant": plant, "effect": effect, "graph": graph or "fig4", "seed": seed,
        "margin": grid[lo] if lo >= 0 else None, "first_unbounded": grid[hi] if hi < len(grid) else None,
        "evaluated": {repr(grid[i]): v for i, v in sorted(seen.items())},
    }  # fmt: skip


def margins(engine, duration: float, folder: Path) -> list[dict]:
    n, seeds = RANDOM
    graphs = []
    for s in seeds:
        p = folder / f"random{n}_seed{s}.toml"
        random_topology(n, s).to_toml(p)
        graphs.append((str(p), s))
    tasks = []
    for scenario, plant, effects in MARGIN_RUNS:
        for effect in effects:
            for seed in FIG4_SEEDS:
                tasks.append((scenario, plant, effect, None, seed, duration))
            for g, seed in graphs:
                tasks.append((scenario, plant, effect, g, seed, duration))
    futures = [engine.client.submit(margin_task, *t, pure=False) for t in tasks]
    return engine.client.gather(futures)


def predictor_study(engine, duration: float) -> dict:
    """Settled error and floor without and with network.predictor = linear, over delays, and with jitter and loss."""
    out = {}
    for scenario, plant in PREDICTOR_RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            rows, _ = sweep(scenario, range(1), [f"simulation.duration={duration}"], [None],
                            [("network.predictor", ["none", "linear"]), ("network.delay", PREDICTOR_DELAYS)], plant,
                            out=Path(tmp) / "p", engine=engine, progress=False)  # fmt: skip
            rough, _ = sweep(scenario, range(1), [f"simulation.duration={duration}", "network.delay=0.01", *ROUGH],
                             [None], [("network.predictor", ["none", "linear"])], plant, out=Path(tmp) / "r",
                             engine=engine, progress=False)  # fmt: skip
        cell = {}
        for r in [*rows, *rough]:
            ok = r["success"] == "True"
            d = _value(r, "network.delay") if "grid:network.delay" in r and r["grid:network.delay"] else "rough"
            cell[(_value(r, "network.predictor"), json.dumps(d))] = (
                float(r["rms_tracking_error_settled"]) if ok else float("nan"),
                ok,
                float(r["network.lag_floor_rms"]) if ok else float("nan"),
            )
        out[f"{scenario} on {plant}"] = cell
    return out


def figure(study: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8.4, 4.2))
    x = np.asarray(study["values"], float) * study["scale"]
    for (run, vals), marker, colour in zip(study["results"].items(), "os^", ("#332288", "#CC6677", "#117733"),
                                           strict=False):  # fmt: skip
        e = np.array([v[0] for v in vals])
        f = np.array([v[3] for v in vals])
        ok = np.isfinite(e)
        ax.plot(x[ok], e[ok], marker + "-", color=colour, label=f"{run}: settled RMS", ms=5)
        if study["floor"] and np.isfinite(f).any() and np.nanmax(f) > 0:
            ax.plot(x[ok], f[ok], marker + ":", color=colour, mfc="none", label=f"{run}: lag floor", ms=5)
        if (~ok).any():
            ax.plot(x[~ok], np.full((~ok).sum(), ax.get_ylim()[1] if ok.any() else 1.0), "x", color="red", ms=9)
    ax.set_yscale("log")
    ax.set_xlabel(study["label"])
    ax.set_ylabel("RMS tracking error, settled window,\nworst agent [rad; Example 1: dimensionless]")
    ax.set_title(("solid: the run; dotted: its lag floor; " if study["floor"] else "") + "red ×: the run diverged",
                 fontsize=8)  # fmt: skip
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.subplots_adjust(left=0.12, right=0.62, bottom=0.14, top=0.9)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fmt(v: float) -> str:
    return f"{v:.4g}" if np.isfinite(v) else "—"


def _show(r: dict, grid: list, scale: float) -> str:
    """A case's margin: the largest bounded value; ≥ it when the grid's top was bounded; < the grid's bottom."""
    if r["margin"] is None:
        return f"< {grid[0] * scale:.4g}"
    return f"≥ {r['margin'] * scale:.4g}" if r["first_unbounded"] is None else f"{r['margin'] * scale:.4g}"


def margin_rows(found: list[dict]) -> list[dict]:
    """One summary per (example, plant, effect): Fig. 4's cases, and the random graphs' median and spread."""
    keys = []
    for r in found:
        k = (r["scenario"], r["plant"], r["effect"])
        if k not in keys:
            keys.append(k)
    out = []
    for scenario, plant, effect in keys:
        _, grid, _, label, unit, scale = MARGINS[effect]
        rs = [r for r in found if (r["scenario"], r["plant"], r["effect"]) == (scenario, plant, effect)]
        rnd = [r for r in rs if r["graph"] != "fig4"]
        vals = np.array([grid[0] if r["margin"] is None else r["margin"] for r in rnd], float) * scale
        firsts = np.array([np.nan if r["first_unbounded"] is None else r["first_unbounded"] for r in rnd]) * scale
        out.append({
            "run": f"{scenario} on {plant}", "effect": effect, "label": label + (f" [{unit}]" if unit else ""),
            "fig4": [_show(r, grid, scale) for r in rs if r["graph"] == "fig4"],
            "fig4_bounded_at_top": sum(1 for r in rs if r["graph"] == "fig4" and r["first_unbounded"] is None),
            "median": float(np.median(vals)), "min": float(vals.min()), "max": float(vals.max()),
            "top": sum(1 for r in rnd if r["first_unbounded"] is None), "cases": len(rnd),
            "first_median": float(np.nanmedian(firsts)) if np.isfinite(firsts).any() else None,
            "unbounded": [(r["graph"].rsplit("/", 1)[-1], _show(r, grid, scale)) for r in rnd if r["first_unbounded"]],
            "top_value": grid[-1] * scale,
        })  # fmt: skip
    return out


def margin_lines(rows: list[dict]) -> list[str]:
    lines = [
        "| example, plant | effect | Fig. 4, seeds 0–2 | random:12, 10 graphs: median (min–max) | bounded at the "
        "grid's top | first unbounded value (median of those found) |",
        "|---|---|---|---|---|---|",
    ]
    for m in rows:
        f = "—" if m["first_median"] is None else f"{m['first_median']:.4g}"
        lines.append(
            f"| {m['run']} | {m['label']} | {', '.join(m['fig4'])} | {m['median']:.4g} ({m['min']:.4g}–{m['max']:.4g})"
            f" | {m['top']} of {m['cases']} | {f} |"
        )
    return lines


def reading(studies: dict, pred: dict, rows: list[dict]) -> list[str]:
    """What the tables say, in words; every number is taken from them."""
    out = []
    ex2, an2, ex1 = "example2 on mujoco", "example2 on analytic", "example1 on analytic"
    d = dict(zip(studies["delay"]["values"], studies["delay"]["results"][ex2], strict=True))
    long = [(v, c) for v, c in d.items() if v >= 0.01 and c[1]]
    gaps = [(c[0] - c[3]) / c[3] for _, c in long]
    out.append(
        f"- **Under a constant delay the error is the network's lag.** At delays of 10 ms and more the settled error "
        f"of Example 2 on MuJoCo is within {100 * max(abs(g) for g in gaps):.2g} % of its lag floor ("
        f"{long[0][1][0]:.4g} rad against {long[0][1][3]:.4g} rad at {long[0][0] * 1e3:g} ms; "
        f"{long[-1][1][0]:.4g} against {long[-1][1][3]:.4g} at {long[-1][0] * 1e3:g} ms): an ideal follower holding "
        "every consensus error at zero on the same messages does about as well. The growth of the error with "
        "the delay measures how stale the messages are on this graph (chains and cycles compound each link's "
        'lag), not a failure of the scheme; the earlier reading of a 3 ms "delay margin" (where the error '
        "crosses 0.05 rad) is withdrawn: the closed loop stays bounded far beyond it (below)."
    )
    for run in (ex2, ex1):
        cs = [(v, c) for v, c in zip(studies["delay"]["values"], studies["delay"]["results"][run], strict=True)
              if v > 0 and c[1]]  # fmt: skip
        exc = [(v, c[0] - c[3]) for v, c in cs]
        neg = [v for v, e in exc if e < 0]
        out.append(
            f"- **Excess over the floor under delay, {run}**: from {min(e for _, e in exc):+.3g} to "
            f"{max(e for _, e in exc):+.3g} over 1–50 ms; negative (the scheme slightly below its floor) at "
            f"{len(neg)} of {len(exc)} delays: the floor is a reference, not a bound."
        )
    rel = [
        abs(a[0] - b[0]) / b[0]
        for st in studies.values()
        for a, b in zip(st["results"][ex2], st["results"][an2], strict=True)
        if a[1] and b[1] and b[0] > 0
    ]
    out.append(
        f"- **Both plants say the same**: over every cell, the settled errors on MuJoCo and on the analytic twin "
        f"differ by at most {100 * max(rel):.2g} %."
    )
    p = dict(zip(studies["period"]["values"], studies["period"]["results"][ex2], strict=True))
    if 0.005 in p and p[0.005][1]:
        e, f = p[0.005][0], p[0.005][3]
        out.append(
            f"- **A slower broadcast is not a delay.** At a 5 ms period (messages 0–4 ms old, 2 ms on average) the "
            f"floor is {f:.3g} rad and the error {e:.3g} rad: {100 * (e - f) / e:.0f} % of it is the scheme's own "
            f"excess. A constant delay of 2 ms gives about the same error ({d[0.002][0]:.4g} rad) but all of it is "
            f"its floor ({d[0.002][3]:.3g}): the scheme pays for the sample-and-hold of the neighbours' values, not "
            "for their age."
        )
    lo = dict(zip(studies["loss"]["values"], studies["loss"]["results"][ex2], strict=True))
    ideal = studies["delay"]["results"][ex2][0][0]
    if 0.2 in lo and lo[0.2][1]:
        out.append(
            f"- **Independent losses up to 20 % cost nothing**: {lo[0.2][0]:.4g} rad at 20 % against {ideal:.4g} "
            f"with every message (floor {lo[0.2][3]:.3g}); at 50 %, {lo[0.5][0]:.4g} against a floor of "
            f"{lo[0.5][3]:.3g}: the error then is the floor."
        )
    for run in (ex2, ex1):
        cell = pred[run]
        base, lin = cell[("none", json.dumps(0.01))], cell[("linear", json.dumps(0.01))]
        rb, rl = cell[("none", json.dumps("rough"))], cell[("linear", json.dumps("rough"))]
        bad = sorted(json.loads(k[1]) for k, v in cell.items() if k[0] == "linear" and not v[1] and k[1] != '"rough"')
        text = (
            f"- **The linear predictor, {run}, at 10 ms**: {lin[0]:.3g} against {base[0]:.3g} without it "
            f"({lin[0] / base[0]:.2f} ×; its floor {lin[2]:.3g}); with jitter 5 ms and 10 % loss on top "
            f"{_fmt(rl[0]) if rl[1] else 'diverged'} against {_fmt(rb[0]) if rb[1] else 'diverged'}."
        )
        if bad:
            below = max((x for x in PREDICTOR_DELAYS if x < bad[0] and cell[("linear", json.dumps(x))][1]), default=0)
            text += (
                f" It diverges at {', '.join(f'{b * 1e3:g}' for b in bad)} ms, where the run without it is bounded:"
                " the predictor has a limit of its own, between "
                f"{below * 1e3:g} and {bad[0] * 1e3:g} ms on this graph (why is not measured here)."
            )
        out.append(text)
    by = {(m["run"], m["effect"]): m for m in rows}
    m = by.get((an2, "delay"))
    if m:
        worst = "; ".join(f"{g}: bounded to {v} ms" for g, v in m["unbounded"]) or "none"
        out.append(
            f"- **Margins, Example 2**: on Fig. 4 the closed loop stays bounded over the whole delay grid (to "
            f"{m['top_value']:g} ms) for all three seeds; on random graphs for {m['top']} of {m['cases']} (not: "
            f"{worst}). Burst loss, quantization and a slower broadcast: bounded at the grid's top on "
            + ", ".join(
                f"{by[(an2, e)]['top']} of {by[(an2, e)]['cases']} ({e})"
                for e in ("burst_loss", "quantization", "period")
                if (an2, e) in by
            )  # fmt: skip
            + ". Bounded is not good: a bounded error of a large fraction of the leader's amplitude is in the "
            "tables above."
        )
    m = by.get((ex1, "delay"))
    if m:
        out.append(
            f"- **Margins, Example 1**: its delay margin is finite: median {m['median']:.4g} ms over the random "
            f"graphs ({m['min']:.4g}–{m['max']:.4g}; bounded at the grid's top on {m['top']} of {m['cases']}); on "
            f"Fig. 4 {', '.join(m['fig4'])} ms for seeds 0–2."
        )
    return out


MODEL_TEXT = [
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
    "The leader's messages go to the agents the controller hears the leader at: the graph's pinned agents,",
    'or every agent for the oracle (`controller.kind = "oracle"`, `oracle_pinning`), which therefore runs',
    "under every network model",
    "(`tests/test_network_floor.py::test_the_oracle_tracks_within_its_floor_under_a_network`).",
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--margin-duration", type=float, default=100.0)
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = ap.parse_args()
    figs = args.docs / "figures"
    figs.mkdir(exist_ok=True)
    engine = DaskEngine(jobs=args.jobs)
    try:
        studies = {name: run_study(engine, name, args.duration) for name in STUDIES}
        pred = predictor_study(engine, args.duration)
        with tempfile.TemporaryDirectory() as tmp:
            found = margins(engine, args.margin_duration, Path(tmp))
    finally:
        engine.close()
    (args.docs / "figures" / "network_margins.json").write_text(json.dumps(found, indent=1) + "\n")
    lines = (
        [
            "# Network effects: what is the network's lag, and what is the scheme's",
            "",
            f"Generated by `python scripts/network_effects.py` (seed 0, {args.duration:g} s, dt = 1 ms, the Fig. 4",
            "reconstruction, the paper's gains; the margins from runs of "
            f"{args.margin_duration:g} s, also on random graphs). Each study is one campaign,",
            "e.g. `arms sweep example2 --seeds 0:1 --grid 'network.delay=[0.0, 0.001, 0.002]'`; every effect is a key",
            "of the scenario's `[network]` table ([scenarios.md](scenarios.md)).",
            "",
            "## What the model does",
            "",
        ]
        + MODEL_TEXT
        + [
            "",
            "## The lag floor",
            "",
            "A delayed, lost or held message is stale: no controller that acts on what it receives can",
            "track the leader better than the messages allow. The **lag floor** of a run is the settled RMS",
            "error (worst agent) of an *ideal follower* on the run's own deliveries (`arms/network/floor.py`): each",
            "follower's output is the weighted mean of the messages it holds, y^f_i = (Σ_j a_ij ŷ_j + b_i ŷ_0) /",
            "(Σ_j a_ij + b_i), each ŷ_j being the ideal follower j's own output at the sample it was sent (so cycles",
            "and chains of the graph compound the lag), quantized as the network quantizes it, and with the",
            "predictor extrapolated as the run's receivers extrapolate. It holds every consensus error (16) at",
            "zero. `metrics.json` gives `network.lag_floor_rms` and `network.excess_over_floor` (the run's settled",
            "RMS minus the floor: the part of the error that is the scheme's own); the ideal follower's output is",
            "the signal `y_floor`. With the ideal network the floor is 0. The floor is computed beside the loop",
            "from the per-link ages and weights the standard model records (networks of up to 400 links).",
            "",
            "Each cell below: **settled RMS / lag floor / excess** (worst agent, second half of the run;",
            "`diverged`: the run left its bounds).",
            "",
        ]
    )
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
        if not st["floor"]:
            drift = max(v[3] for vals in st["results"].values() for v in vals if v[1])
            lines += [
                "The lag floor is left out here: among graphs that are each not spanning, most agents are cut off from",
                "the leader most of the time, and the ideal follower, which then goes on at its last velocity, drifts",
                f"(its floor reached {drift:.3g} rad): it is no reference for a jointly connected schedule. Cells: the",
                "settled RMS.",
                "",
            ]
        for run, vals in st["results"].items():
            if st["floor"]:
                cells = [f"{e:.4g} / {f:.3g} / {e - f:+.2g}" if ok else "diverged" for e, ok, _, f in vals]
            else:
                cells = [f"{e:.4g}" if ok else "diverged" for e, ok, _, _ in vals]
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
        if len(st["values"]) > 1:
            figure(st, figs / f"network_{name}.png")
            lines += ["", f"![{name}](figures/network_{name}.png)"]
        lines.append("")
    lines += [
        "## The receiver-side predictor",
        "",
        '`network.predictor = "linear"` extrapolates every held message by its age with the entries its',
        "controller declares as derivatives (`message_derivatives`: the paper's y_j by x̂_{j,2}, the baselines'",
        "x̂_{j,k} by x̂_{j,k+1}) and the leader's y0 by ẏ0, in the network model's compiled delivery, for every",
        "controller kind. Settled RMS / lag floor, without and with it:",
        "",
        "| run | predictor | "
        + " | ".join(f"{d * 1e3:g} ms" for d in PREDICTOR_DELAYS)
        + " | 10 ms, jitter 5 ms, loss 10 % |",
        "|---|---|" + "---|" * (len(PREDICTOR_DELAYS) + 1),
    ]
    for run, cell in pred.items():
        for pr in ("none", "linear"):
            cells = []
            for d in [*PREDICTOR_DELAYS, "rough"]:
                e, ok, f = cell[(pr, json.dumps(d))]
                cells.append(f"{e:.4g} / {f:.3g}" if ok else "diverged")
            lines.append(f"| {run} | {pr} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Where the closed loop stops being bounded",
        "",
        "For each effect: the largest value of a grid at which the loop stays bounded over "
        f"{args.margin_duration:g} s:",
        "it does not diverge, and its excess over the lag floor over the last fifth of the run is at most twice",
        f"that over [0.4, 0.6] of it (an excess under {GROWTH_FLOOR:g} rad there counts as {GROWTH_FLOOR:g}). The",
        "search is a bisection on the grid, which assumes that a loop bounded at a value is bounded below it;",
        "`≥`: bounded at the grid's top (delay and period 1 s, quantization 10 rad, loss 90 %).",
        "The leader's messages are delayed with the followers' except in the row that takes them exact",
        "(`network.leader = false`); a delay of the leader's messages alone is not a setting of the model.",
        "Every evaluated point is in `docs/figures/network_margins.json`.",
        "",
        *margin_lines(margin_rows(found)),
        "",
        "## Reading the tables",
        "",
        *reading(studies, pred, margin_rows(found)),
        "",
    ]
    (args.docs / "network-effects.md").write_text("\n".join(lines))
    print("wrote", args.docs / "network-effects.md")


if __name__ == "__main__":
    main()
