"""The measured trade-off between tracking and transient effort of a scenario's studies (docs/effort-front.md).

    .venv/bin/python scripts/effort_front.py --scenario example1 --study runs/tune-ex1-v2 \\
        --study runs/tuned-league/example1/tune-paper [--seeds 100:200] [--jobs 2]

Every finished trial of the given studies (``arms tune`` folders of the same scenario and training
graphs) with no diverged training case is a point (worst settled RMS, worst peak |u_d|) on the
training graphs; the points no other beats in both make the front.  Each trial of the front then
runs on ``--seeds`` graphs (validation graphs: choosing among trials is their role), and the page
gives, per trial, how many stayed bounded, the median and worst settled RMS and the worst peak
|u_d|, against the targets (``--bounded``, ``--median``, ``--peak``): which the front can meet at
once, and which it cannot.  The figure puts the trials on the two axes, the front's measured
points beside.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from arms.campaigns.engine import make_engine
from arms.design.tune import TuneSpec, evaluate

ROOT = Path(__file__).resolve().parents[1]
# the studies this measures: random:30, training seeds 0-11, the analytic plant, the worst-case score, no overrides
SETUP = {"topology": "random:30", "train_seeds": [0, 12], "plant": "analytic", "score": "worst", "overrides": []}


def points(folders: list[Path]) -> list[dict]:
    """Every finished trial without a diverged training case, of every study: its study, number, sets, score."""
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out, spec0 = [], None
    for folder in folders:
        study = optuna.load_study(study_name="tune", storage=f"sqlite:///{folder / 'study.db'}")
        spec = study.user_attrs["spec"]
        same = {k: spec.get(k) for k in ("topology", "train_seeds", "plant", "score", "overrides")}
        if same != SETUP:  # the front's runs below use this setup
            raise SystemExit(f"{folder}: a study of other cases ({same}); this script measures studies of {SETUP}")
        if spec0 is None:
            spec0 = same
        elif same != spec0:
            raise SystemExit(f"{folder}: trained on other cases than the first study ({same} against {spec0})")
        for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            s = t.user_attrs.get("score")
            if s and s["diverged"] == 0 and math.isfinite(s["peak_input"]):
                out.append({"study": folder.name, "trial": t.number, "sets": t.user_attrs["sets"], "train": s})
    return out


def front(pts: list[dict]) -> list[dict]:
    """The points no other point beats in both worst settled RMS and worst peak |u_d|, least RMS first."""
    key = lambda p: (p["train"]["tracking"], p["train"]["peak_input"])  # noqa: E731
    out = [p for p in pts if not any(all(a <= b for a, b in zip(key(q), key(p), strict=True)) and key(q) != key(p)
                                     for q in pts)]  # fmt: skip
    return sorted(out, key=key)


def figure(pts, fr, path: Path, targets) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    ax.scatter([p["train"]["peak_input"] for p in pts], [p["train"]["tracking"] for p in pts], s=8, c="0.7",
               label="trials (training graphs: worst over 12)")  # fmt: skip
    ax.plot([p["train"]["peak_input"] for p in fr], [p["train"]["tracking"] for p in fr], "o-", c="C0", ms=4,
            label="the front (training graphs)")  # fmt: skip
    n = fr[0]["val"]["cases"]
    for good, style in ((True, {"c": "C1"}), (False, {"facecolors": "none", "edgecolors": "C1"})):
        sel = [p for p in fr if (p["val"]["diverged"] == 0) == good]
        what = "none diverged" if good else "some diverged"
        ax.scatter([p["val"]["peak_input"] for p in sel], [p["val"]["median_rms"] for p in sel], marker="s", s=18,
                   label=f"the front on {n} other graphs: median RMS, worst peak ({what})", **style)  # fmt: skip
    ax.axvline(targets.peak, c="C3", ls="--", lw=1, label=f"peak |u_d| target {targets.peak:g}")
    ax.axhline(targets.median, c="C3", ls=":", lw=1, label=f"median RMS target {targets.median:g}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("transient peak |u_d| (worst over the graphs)")
    ax.set_ylabel("settled RMS tracking error")
    ax.legend(fontsize=7, loc="upper right")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="example1")
    ap.add_argument("--study", type=Path, action="append", required=True, help="an arms tune folder (repeatable)")
    ap.add_argument("--seeds", default="100:200", help="the graphs the front is measured on (validation)")
    ap.add_argument("--bounded", type=float, default=0.95, help="target: the share of graphs bounded")
    ap.add_argument("--median", type=float, default=0.1, help="target: median settled RMS")
    ap.add_argument("--peak", type=float, default=4e4, help="target: peak |u_d| on every graph")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "effort-front.md")
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "effort-front")
    ap.add_argument("--rewrite", action="store_true", help="rewrite the page from the last measurement (no runs)")
    args = ap.parse_args()
    a, b = map(int, args.seeds.split(":"))
    seeds = range(a, b)
    t0 = time.perf_counter()
    pts = points(args.study)
    fr = front(pts)
    saved = args.work / f"{args.scenario}.json"
    if args.rewrite:  # the page again from the measured front (nothing run)
        last = json.loads(saved.read_text())
        old = {(p["study"], p["trial"]): p for p in last["front"]}
        fr = [{**p, "val": old[p["study"], p["trial"]]["val"]} for p in fr]
        wall = last["wall_s"]
    else:
        spec = TuneSpec(args.scenario, topology=30, train_seeds=range(0, 12), test_seeds=seeds, plant="analytic")
        with make_engine(args.jobs, None, False) as engine:
            res = evaluate(spec, [(f"{p['study']}-{p['trial']}", p["sets"], seeds) for p in fr], engine)
        for p in fr:
            p["val"] = res[f"{p['study']}-{p['trial']}"][0]
        wall = time.perf_counter() - t0
    for p in fr:
        v = p["val"]
        p["meets"] = {
            "bounded": (v["cases"] - v["diverged"]) >= args.bounded * v["cases"],
            "median": v["median_rms"] <= args.median,
            "peak": v["peak_input"] <= args.peak,
        }
    args.work.mkdir(parents=True, exist_ok=True)
    saved.write_text(json.dumps({"front": fr, "wall_s": wall}, indent=1, default=str) + "\n")
    fig = ROOT / "docs" / "figures" / f"effort_front_{args.scenario}.png"
    figure(pts, fr, fig, args)
    n = len(seeds)
    lines = [
        f"# Tracking against transient effort: the measured front of {args.scenario}",
        "",
        f"Regenerated by `python scripts/effort_front.py --scenario {args.scenario} "
        + " ".join(f"--study {s.relative_to(ROOT) if s.is_absolute() else s}" for s in args.study)
        + f" --seeds {args.seeds}` ({wall / 60:.1f} min on 2 cores). The studies' finished trials with no diverged "
        f"training case: {len(pts)}, of which {len(fr)} on the front of (worst settled RMS, worst peak |u_d|) on "
        f"the training graphs (random:30, seeds 0–11). Each front trial then ran on {n} graphs no study trained on "
        f"(seeds {a}–{b - 1}, validation graphs). Targets: ≥ {args.bounded:.0%} bounded, median settled RMS ≤ "
        f"{args.median:g}, peak |u_d| ≤ {args.peak:g} on every graph. The worst RMS counts a diverged case as "
        "10³–10⁴ (as the tuner does); the worst peak is over the graphs that stayed bounded.",
        "",
        "| study, trial | training: worst RMS | training: worst peak | bounded | median RMS | worst RMS | "
        "worst peak abs(u_d) | meets |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in fr:
        t, v = p["train"], p["val"]
        meets = [k for k, ok in p["meets"].items() if ok]
        lines.append(
            f"| {p['study']} {p['trial']} | {t['tracking']:.3g} | {t['peak_input']:.3g} | {v['cases'] - v['diverged']}"
            f" / {v['cases']} | {v['median_rms']:.3g} | {v['tracking']:.3g} | {v['peak_input']:.3g} | "
            f"{', '.join(meets) if len(meets) < 3 else '**all three**'} |"
        )
    every = [p for p in fr if all(p["meets"].values())]
    lines += ["", "Reading (from the table):", ""]
    if every:
        names = ", ".join(f"{p['study']} {p['trial']}" for p in every)
        lines.append(f"- {len(every)} front trial(s) meet all three targets on the {n} graphs: {names}.")
    else:
        lines.append(f"- No front trial meets the three targets at once on the {n} graphs.")
    bounded = [p for p in fr if p["meets"]["bounded"]]
    if bounded:
        q = min(bounded, key=lambda p: p["val"]["peak_input"])
        lines.append(
            f"- Of the trials bounded on ≥ {args.bounded:.0%} of them, the least worst peak |u_d| is "
            f"{q['val']['peak_input']:.3g} ({q['study']} {q['trial']}, median RMS {q['val']['median_rms']:.3g})."
        )
    within = [p for p in fr if p["meets"]["peak"]]
    if within:
        q = max(within, key=lambda p: p["val"]["cases"] - p["val"]["diverged"])
        lines.append(
            f"- Of the trials within the peak target on every bounded graph, the most bounded is "
            f"{q['study']} {q['trial']}: {q['val']['cases'] - q['val']['diverged']} / {q['val']['cases']} "
            f"(median RMS {q['val']['median_rms']:.3g})."
        )
    else:
        lines.append("- No front trial stays within the peak target on every graph.")
    lines += ["", f"![the front](figures/{fig.name})", ""]
    args.out.write_text("\n".join(lines))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
