"""Attacks against graphs of known robustness, with and without the W-MSR filter; writes docs/resilience.md.

    python scripts/resilience.py [--jobs 2] [--duration 20]

Every run is a campaign case (`arms.campaigns.engine`, one local Dask cluster): Example 2 on the
analytic plant with the paper's gains, on six graphs of 12 followers whose robustness
`arms analyze` computes (the Fig. 4 reconstruction, ring lattices where each follower hears its
k nearest on each side for k = 1..4, and the complete digraph; the leader pins followers 1, 4, 7
and 10 with b = 4 on all but Fig. 4).  For one and two attackers, at each of three placements
(drawn once with numpy's generator seeded 2026, the same on every graph), each attack kind at
one magnitude, without the filter and with W-MSR at F = 1 and F = 2: the normal agents' settled
RMS tracking error (`rms_tracking_error_settled_normal`) and peak |u_d| (`max_abs_control`).
Then the filter's cost with no attack, a denial-of-service map over frequency and duration on
Fig. 4 (seeds 0-2: each its own placement of the intervals), the detector on each kind, and the
bundled `example2-resilient` on both plants.  Only what was measured is written.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from arms.campaigns.cases import build_cases  # noqa: E402
from arms.campaigns.engine import DaskEngine  # noqa: E402
from arms.design.robustness import robustness  # noqa: E402
from arms.progress import progress_bar  # noqa: E402
from arms.scenario import load_scenario  # noqa: E402
from arms.simulate import simulate  # noqa: E402
from controllers.graph import Graph  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
N = 12
PINNED = (1, 4, 7, 10)
KINDS = {"bias": 0.5, "ramp": 0.25, "noise": 0.5, "replay": 1.0, "consistent": 1.0}  # magnitude of each
UNITS = {"bias": "rad", "ramp": "rad/s", "noise": "rad", "replay": "s", "consistent": "rad"}
FILTERS = {
    "none": ["controller.resilience=none"],
    **{
        f"W-MSR F={f}{', entry' if by == 'entry' else ''}": [
            "controller.resilience=wmsr",
            f"controller.resilience_f={f}",
            f"controller.resilience_by={by}",
        ]
        for by in ("link", "entry")
        for f in (1, 2)
    },
}  # the filter settings: W-MSR by link (the default) and by entry, F = 1 and 2
PLACEMENT_SEED = 2026
DOS_FREQ = [0.2, 0.5, 1.0, 2.0, 5.0]
DOS_DUR = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
DOS_SEEDS = range(3)
TARGET = 0.05  # rad: the normal agents' settled RMS the issue asks of the resilient scenario


def _pins() -> np.ndarray:
    b = np.zeros(N)
    b[[p - 1 for p in PINNED]] = 4.0
    return b


def ring(k: int) -> Graph:
    edges = [(((i - 1 + d) % N) + 1, i, 1.0) for i in range(1, N + 1) for d in range(-k, k + 1) if d]
    return Graph.from_edges(N, edges, _pins(), name=f"ring{N}_k{k}")


def complete() -> Graph:
    edges = [(j, i, 1.0) for i in range(1, N + 1) for j in range(1, N + 1) if j != i]
    return Graph.from_edges(N, edges, _pins(), name=f"complete{N}")


def placements() -> dict[int, list[list[int]]]:
    rng = np.random.default_rng(PLACEMENT_SEED)
    return {f: [sorted(int(a) + 1 for a in rng.choice(N, f, replace=False)) for _ in range(3)] for f in (1, 2)}


def cases_of(tag, scenario, sets, grid, seeds=range(1)):
    _, cases = build_cases(scenario, seeds, list(sets), [None], list(grid), "analytic")
    return [replace(c, key=f"{tag}|{c.key}") for c in cases]


def run_all(engine, cases) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    bar = progress_bar(len(cases), "resilience cases", enabled=True, delay=0.0, unit="cases")
    try:

        def take(r):
            rows.setdefault(r["key"].split("|")[0], []).append(r)
            bar.update(sum(len(v) for v in rows.values()))

        engine.run(cases, take)
    finally:
        bar.close()
    return rows


def _val(r, key="rms_tracking_error_settled_normal") -> float:
    return float(r[key]) if r.get("success") in (True, "True") else float("inf")


def _g(v: float) -> str:
    return "diverged" if not np.isfinite(v) else f"{v:.3g}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = ap.parse_args()
    (args.docs / "figures").mkdir(exist_ok=True)
    t0 = time.perf_counter()
    dur = f"simulation.duration={args.duration}"
    place = placements()
    with tempfile.TemporaryDirectory() as tmp:
        graphs = {"Fig. 4": None, **{f"ring k={k}": ring(k) for k in (1, 2, 3, 4)}, "complete": complete()}
        files, rob = {}, {}
        for name, g in graphs.items():
            if g is None:
                g = load_scenario("example2").graph()
            else:
                path = Path(tmp) / f"{g.name}.toml"
                g.to_toml(path)
                files[name] = f'graph.file="{path}"'
            rob[name] = robustness(g.adjacency, g.pinning)
        cases = []
        for gname in graphs:
            gset = [files[gname]] if gname in files else []
            for fname, fsets in FILTERS.items():
                cases += cases_of(f"clean/{gname}/{fname}", "example2", [dur, *gset, *fsets], [])
                for kind, mag in KINDS.items():
                    att = [f"attack.kind={kind}", f"attack.magnitude={mag}"]
                    for f, sets_of_agents in place.items():
                        cases += cases_of(f"att/{gname}/{fname}/{kind}/{f}", "example2", [dur, *gset, *fsets, *att],
                                          [("attack.agents", sets_of_agents)])  # fmt: skip
        dos = cases_of("dos", "example2", [dur], [("attack.dos_frequency", DOS_FREQ),
                       ("attack.dos_duration", DOS_DUR)], DOS_SEEDS)  # fmt: skip
        engine = DaskEngine(jobs=args.jobs)
        try:
            rows = run_all(engine, cases + dos)
        finally:
            engine.close()
    campaign_s = time.perf_counter() - t0
    # the detector and the bundled scenario, in this process
    det = {}
    for kind, mag in KINDS.items():
        m = simulate(load_scenario("example2-resilient", [dur, "detector.enabled=true", f"attack.kind={kind}",
                                   f"attack.magnitude={mag}", "attack.agents=[3]", "attack.start=5.0"]),
                     "analytic", progress=False).metrics  # fmt: skip
        det[kind] = m["detector"]
    clean_det = simulate(load_scenario("example2-resilient", [dur, "detector.enabled=true"]), "analytic",
                         progress=False).metrics["detector"]  # fmt: skip
    bundled = {}
    for plant in ("analytic", "mujoco"):
        cell = {"clean, no filter": ["controller.resilience=none", "controller.resilience_f=0"], "clean": []}
        cell["bias 0.5, no filter"] = [*cell["clean, no filter"], "attack.kind=bias", "attack.magnitude=0.5",
                                       "attack.agents=[3]"]  # fmt: skip
        for kind, mag in (("bias", 1.0), ("noise", 1.0), ("ramp", 0.5), ("replay", 1.0), ("consistent", 1.0)):
            cell[f"{kind} {mag:g}"] = [f"attack.kind={kind}", f"attack.magnitude={mag}", "attack.agents=[3]"]
        bundled[plant] = {k: simulate(load_scenario("example2-resilient", [dur, *v]), plant, progress=False).metrics
                          for k, v in cell.items()}  # fmt: skip
    write(args, rows, rob, place, det, clean_det, bundled, campaign_s, len(cases) + len(dos))


def write(args, rows, rob, place, det, clean_det, bundled, campaign_s, n_cases) -> None:
    graphs = list(rob)
    L = [
        "# Attacks and resilience",
        "",
        "Regenerated by `python scripts/resilience.py` (" + f"{n_cases} campaign cases, {campaign_s / 60:.1f} min "
        "on 2 cores, then the detector and the bundled scenario in the command's process). Example 2, the paper's "
        f"gains, analytic plant, {args.duration:g} s, seed 0 unless stated. What each attack sends, the filter and the "
        "detector are defined in `arms/attacks/laws.py` and `arms/attacks/detector.py`; the keys in "
        "[scenarios.md](scenarios.md) (`[attack]`, `controller.resilience`, `[detector]`).",
        "",
        "**Metric.** The normal agents' settled RMS tracking error, worst normal agent "
        "(`rms_tracking_error_settled_normal`): the attacking followers are left out. Effort beside it: the "
        "worst peak |u_d| over the run (`max_abs_control`, every agent).",
        "",
        "## The graphs",
        "",
        "| graph | r-robust | (r, s) | W-MSR tolerates (F-total, F-local) | pinned followers |",
        "|---|---|---|---|---|",
    ]
    for g in graphs:
        b = rob[g]
        rs = f"({b['rs_robustness'][0]}, {b['rs_robustness'][1]})" if b["rs_robustness"] else "—"
        L.append(f"| {g} | {b['r_robustness']} | {rs} | {b['max_f_total']}, {b['max_f_local']} | "
                 f"{b['leader']['pinned']} |")  # fmt: skip
    L += ["", "Attacker placements (followers, numpy `default_rng(2026)`): "
          + "; ".join(f"{f} attacker{'s' if f > 1 else ''}: {place[f]}" for f in place) + ".", ""]  # fmt: skip
    L += ["## The filter's cost with no attack", "",
          "| graph | " + " | ".join(f"{f}: RMS, peak abs(u_d)" for f in FILTERS) + " |",
          "|---|" + "---|" * len(FILTERS)]  # fmt: skip
    cost = {}
    for g in graphs:
        cells = []
        for f in FILTERS:
            (r,) = rows[f"clean/{g}/{f}"]
            cost[(g, f)] = _val(r)
            cells.append(f"{_g(_val(r))}, {_g(_val(r, 'max_abs_control'))}")
        L.append(f"| {g} | " + " | ".join(cells) + " |")
    L += [""]
    for nf in (1, 2):
        L += [f"## {nf} attacker{'s' if nf > 1 else ''}: worst normal RMS over the 3 placements [rad]", "",
              "| graph | filter | " + " | ".join(f"{k} {m:g} {UNITS[k]}" for k, m in KINDS.items())
              + " | peak abs(u_d) |", "|---|---|" + "---|" * (len(KINDS) + 1)]  # fmt: skip
        for g in graphs:
            for f in FILTERS:
                vals, peak = [], 0.0
                for kind in KINDS:
                    rs = rows[f"att/{g}/{f}/{kind}/{nf}"]
                    vals.append(max(_val(r) for r in rs))
                    peak = max(peak, max(_val(r, "max_abs_control") for r in rs))
                cells = [f"**{_g(v)}**" if v <= TARGET else _g(v) for v in vals]
                L.append(f"| {g} | {f} | " + " | ".join(cells) + f" | {_g(peak)} |")
        L += ["", f"Bold: at most {TARGET} rad.", ""]
    # the DoS map
    grid = np.full((len(DOS_FREQ), len(DOS_DUR)), np.nan)
    for i, nu in enumerate(DOS_FREQ):
        for j, delta in enumerate(DOS_DUR):
            vs = [_val(r) for r in rows["dos"] if r["grid"]["attack.dos_frequency"] == nu
                  and r["grid"]["attack.dos_duration"] == delta]  # fmt: skip
            grid[i, j] = max(vs)
    fig, ax = plt.subplots(figsize=(7.5, 3.8), constrained_layout=True)
    shown = np.where(np.isfinite(grid), grid, np.nan)
    im = ax.imshow(np.log10(shown), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(DOS_DUR)), [f"{d:g}" for d in DOS_DUR])
    ax.set_yticks(range(len(DOS_FREQ)), [f"{f:g}" for f in DOS_FREQ])
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            dark = np.isfinite(grid[i, j]) and grid[i, j] < np.nanmedian(shown)
            label = "div." if not np.isfinite(grid[i, j]) else f"{grid[i, j]:.2g}"
            ax.text(j, i, label, ha="center", va="center", fontsize=7, color="w" if dark else "k")
    ax.set_xlabel("dos_duration: fraction of the time denied")
    ax.set_ylabel("dos_frequency [1/s]")
    fig.colorbar(im, ax=ax, label="log10 worst settled RMS [rad]")
    ax.set_title(f"Fig. 4, no filter: worst settled RMS over seeds {DOS_SEEDS.start}-{DOS_SEEDS.stop - 1}", fontsize=9)
    fig.savefig(args.docs / "figures" / "resilience_dos.png", dpi=100)
    plt.close(fig)
    L += ["## Denial of service", "",
          "Every link down (the receivers hold what they last received, the leader's message too) for a "
          "`dos_duration` fraction of each period of 1/`dos_frequency` s, at a random place in the period. "
          f"Fig. 4, no filter, no false data; the worst settled RMS over seeds {DOS_SEEDS.start}–{DOS_SEEDS.stop - 1} "
          "[rad]:", "",
          "| dos_frequency [1/s] | " + " | ".join(f"δ = {d:g}" for d in DOS_DUR) + " |",
          "|---|" + "---|" * len(DOS_DUR)]  # fmt: skip
    for i, nu in enumerate(DOS_FREQ):
        L.append(f"| {nu:g} | " + " | ".join(f"**{_g(v)}**" if v <= TARGET else _g(v) for v in grid[i]) + " |")
    L += ["", "![DoS map](figures/resilience_dos.png)", "",
          "No bound of De Persis and Tesi's form is computed for this nonlinear adaptive scheme: their "
          "condition needs the closed loop's decay rates with and without communication, which are not "
          "known here. The map is what was measured; the boundary it shows is below.", ""]  # fmt: skip
    # the detector
    L += ["## The detector", "",
          "`example2-resilient`, attacker 3 from t = 5 s, the detector's defaults (threshold "
          f"{clean_det['threshold']:g} rad/s, window {clean_det['window']:g} s, from {clean_det['start']:g} s). "
          f"With no attack the largest honest peak residual is {max(clean_det['peak_residual']):.3g} rad/s; "
          f"flagged: {_flags(clean_det)}.", "",
          "| attack | flagged | the attacker's peak residual [rad/s] | largest honest peak [rad/s] |",
          "|---|---|---|---|"]  # fmt: skip
    for kind, d in det.items():
        fl = _flags(d)
        honest = max(v for i, v in enumerate(d["peak_residual"]) if i != 2)
        L.append(f"| {kind} {KINDS[kind]:g} {UNITS[kind]} | {fl} | {d['peak_residual'][2]:.3g} | {honest:.3g} |")
    L += [""]
    L += ["## The bundled scenario `example2-resilient`", "",
          "ring k=3 (3-robust), W-MSR F = 1, attacker 3 from t = 0 (the test `tests/test_resilience.py` holds "
          "these to the targets):", "",
          "| case | " + " | ".join(f"{p}: normal RMS [rad]" for p in bundled) + " |",
          "|---|" + "---|" * len(bundled)]  # fmt: skip
    for case in next(iter(bundled.values())):
        L.append(f"| {case} | " + " | ".join(_g(bundled[p][case]["rms_tracking_error_settled_normal"])
                                           for p in bundled) + " |")  # fmt: skip
    L += ["", "## Reading", "", *reading(rows, rob, place, cost, grid), ""]
    (args.docs / "resilience.md").write_text("\n".join(L))
    print("wrote", args.docs / "resilience.md")


def _flags(det: dict) -> str:
    return ", ".join(f"agent {x['agent']} at {x['time']:.3g} s" for x in det["flagged"]) or "nobody"


def reading(rows, rob, place, cost, grid) -> list[str]:
    """Plain statements computed from the tables."""
    out = []
    for by, suffix in (("link", ""), ("entry", ", entry")):
        inside, outside = [], []  # (held, case, the placements that failed and how many of their agents are pinned)
        for g, b in rob.items():
            for nf in (1, 2):
                for f in (1, 2):
                    fname = f"W-MSR F={f}{suffix}"
                    worst_of = {}
                    for kind in KINDS:
                        for r in rows[f"att/{g}/{fname}/{kind}/{nf}"]:
                            agents = tuple(r["grid"]["attack.agents"])
                            worst_of[agents] = max(worst_of.get(agents, 0.0), _val(r))
                    worst = max(worst_of.values())
                    bad = [a for a, v in worst_of.items() if v > TARGET]
                    case = f"{g} (r = {b['r_robustness']}), {nf} attacker(s), F = {f}: worst {_g(worst)} rad"
                    covered = nf <= f and b["r_robustness"] >= 2 * f + 1
                    (inside if covered else outside).append((worst <= TARGET, case, bad))
        fails = [(c, bad) for ok, c, bad in inside if not ok]
        text = (
            f"- **W-MSR by {by}, where the followers' robustness covers it** (at most F attackers, r ≥ 2F + 1): "
            f"{sum(ok for ok, _, _ in inside)} of {len(inside)} graph/attacker/F cases keep every normal agent "
            f"within {TARGET} rad over every kind and placement"
        )
        if fails:
            parts = []
            for c, bad in fails:
                pins = [sum(a in PINNED for a in placement) for placement in bad]
                parts.append(
                    f"{c}, at placements {', '.join(str(list(a)) for a in bad)} "
                    f"({', '.join(str(n) for n in pins)} of them pinned followers)"
                )
            text += "; not: " + "; ".join(parts)
        out.append(text + ".")
        held_out = [c for ok, c, _ in outside if ok]
        out.append(
            f"- **W-MSR by {by}, outside it** (more attackers than F, or r < 2F + 1): {len(held_out)} of "
            f"{len(outside)} cases still hold" + (": " + "; ".join(held_out) if held_out else "") + "."
        )
    out.append(
        "- The robustness above is of the followers' digraph with the leader left out; the leader reaches the "
        f"others only through the pinned followers ({', '.join(map(str, PINNED))} on the rings and the complete "
        "digraph). Where a case inside it fails, the count of pinned followers among the failing placements' "
        "attackers is given; no cause is claimed beyond that count."
    )
    unf = [max(_val(r) for r in rows[f"att/{g}/none/bias/1"]) for g in rob]
    out.append(
        f"- **Without the filter** one attacker's 0.5 rad bias moves the normal agents by {_g(min(unf))} to "
        f"{_g(max(unf))} rad (worst over placements, per graph)."
    )
    for fname in ("W-MSR F=1", "W-MSR F=1, entry"):
        tolerated = [g for g, b in rob.items() if b["r_robustness"] >= 3]
        ratios = [cost[(g, fname)] / cost[(g, "none")] for g in tolerated]
        others = [g for g in rob if g not in tolerated]
        out.append(
            f"- **The filter's cost** with no attack, {fname}: the settled RMS times {min(ratios):.2g} to "
            f"{max(ratios):.2g} on the graphs that tolerate F = 1 ({', '.join(tolerated)}); on the others "
            f"({', '.join(others)}) it is {', '.join(_g(cost[(g, fname)]) for g in others)} rad."
        )
    ok = np.where(grid <= TARGET)
    if ok[0].size:
        largest = {DOS_FREQ[i]: max(DOS_DUR[j] for ii, j in zip(*ok, strict=True) if ii == i) for i in set(ok[0])}
        out.append(
            "- **Denial of service** on Fig. 4: the largest denied fraction with every seed within "
            f"{TARGET} rad, per frequency: "
            + ", ".join(f"{nu:g}/s: {largest[nu]:g}" for nu in sorted(largest))
            + (
                "; " + ", ".join(f"{nu:g}/s: none" for nu in DOS_FREQ if nu not in largest)
                if len(largest) < len(DOS_FREQ)
                else ""
            )
            + "."
        )
    else:
        out.append(f"- **Denial of service** on Fig. 4: no setting of the map keeps every seed within {TARGET} rad.")
    return out


if __name__ == "__main__":
    main()
