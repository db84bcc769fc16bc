"""Tuned against tuned, on graphs no tuning saw: writes docs/league-tuned.md.

    python scripts/tuned_league.py [--example 1|2|all] [--trials K] [--jobs 2] [--out runs/tuned-league]

Every controller of the comparison (the paper's scheme and the two published baselines) is tuned by
`arms tune` with the same budget and rules: the same trials, the same training graphs
(`--topology random:30`, seeds 0-11), the same validation graphs (seeds 100-105: the trial is chosen
among each study's Pareto front on them), the same constraints (no case diverged, settled peak
applied torque <= 20 N·m for Example 2) and the same objectives (tracking and the transient peak
|u_d|), the analytic plant.  Each chosen controller then runs on the test graphs (seeds 300-339), which
no study saw; the table gives, per controller, the median settled RMS with its bootstrap interval, the
worst, the effort (peak |u_d|, control energy, settled chattering) and, paired on the same graphs,
the share of graphs where it beats `paper` and the Wilcoxon signed-rank p-value.  The studies
resume (the same command continues them); the wall time is stated.
"""

from __future__ import annotations

import argparse
import json
import shlex
import time
from pathlib import Path

import numpy as np

from arms.campaigns import sweep
from arms.campaigns.cases import random_topology
from arms.campaigns.engine import DaskEngine
from arms.campaigns.league import controller_table, fmt_p, settled_or_diverged, verdict, vs_paper
from arms.campaigns.table import _median_ci
from arms.design.tune import TuneSpec, tune
from arms.scenario import build_scenario, load_scenario
from controllers.baselines import design_rule_c

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = ("paper", "coop-observer", "coop-nn")
TRAIN, VAL, TEST = range(0, 12), range(100, 106), range(300, 340)
N = 30
EXAMPLES = {1: ("example1", float("inf")), 2: ("example2", 20.0)}  # scenario, settled torque limit
OBJECTIVES = ("tracking", "peak_input")
INVERSE_OFF = ("inverse off", ("controller.inverse='none'",))
# each chosen controller also as a practitioner would run it, on the same test graphs (the same gains,
# not tuned again): without the hysteresis inverse; coop-observer with c raised to its design rule
VARIANTS = {
    "paper": (INVERSE_OFF,),
    "coop-observer": (INVERSE_OFF, ("c by its design rule", ("controller.c_rule='design'",))),
    "coop-nn": (INVERSE_OFF,),
}


def scenario_file(example: str, kind: str, folder: Path) -> Path:
    """The example with ``kind``'s [controller] (its defaults for a baseline), as a file a study names."""
    raw = load_scenario(example).as_dict()
    raw["controller"] = controller_table(raw["controller"], kind)
    raw["name"] = f"{example}-{kind}"
    scn = build_scenario(raw)
    path = folder / f"{example}-{kind}.toml"
    path.write_text(scn.to_toml(header=f"{example} with controller.kind = {kind} (scripts/tuned_league.py)"))
    return path


BUDGET = {1: 400, 2: 80}  # trials per controller: the shipped tuned scheme's own (example1/2-random30 v1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--example", choices=("1", "2", "all"), default="all", help="the example, or both (default)")
    ap.add_argument(
        "--trials", type=int, default=None, help="trials per controller (default: 400 for Example 1, 80 for 2)"
    )
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "tuned-league")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    ap.add_argument("--smoke", action="store_true", help="2 training graphs, 1 validation, 2 test, 2 s runs (tests)")
    args = ap.parse_args()
    global TRAIN, VAL, TEST, N
    if args.smoke:
        TRAIN, VAL, TEST, N = range(0, 2), range(100, 101), range(300, 302), 6
    for number in (2, 1) if args.example == "all" else (int(args.example),):
        args.trials_now = args.trials if args.trials is not None else BUDGET[number]
        run_example(args, number)


def run_example(args, number: int) -> None:
    """Tune every controller of one example, score the chosen ones on the test graphs, write its section."""
    example, torque = EXAMPLES[number]
    out = args.out / example
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    engine = DaskEngine(jobs=args.jobs)
    studies, rows = {}, {}
    try:
        for kind in CONTROLLERS:
            spec = TuneSpec(
                scenario=str(scenario_file(example, kind, out)),
                overrides=("simulation.duration=2.0",) if args.smoke else (),
                topology=N,
                train_seeds=TRAIN,
                val_seeds=VAL,
                test_seeds=range(TEST.start, TEST.start + 1),  # the report's own test run: one graph; the table below
                plant="analytic",
                max_torque=torque,
                objectives=OBJECTIVES,
            )
            t_kind = time.perf_counter()
            s = tune(spec, args.trials_now, out / f"tune-{kind}", engine=engine, progress=True,
                     command=f"scripts/tuned_league.py --example {number} ({kind})")  # fmt: skip
            s["wall_s"] = time.perf_counter() - t_kind
            studies[kind] = s
            if s["best"] is None:
                rows[kind] = []
                continue
            best = str(out / f"tune-{kind}" / "best.toml")
            r, _ = sweep(best, TEST, [], [N], [], "analytic", out=out / f"test-{kind}", engine=engine, progress=False)
            rows[kind] = r
            for label, sets in VARIANTS.get(kind, ()):
                folder = out / f"test-{kind}-{label.replace(' ', '-')}"
                r, _ = sweep(best, TEST, list(sets), [N], [], "analytic", out=folder, engine=engine, progress=False)
                rows[f"{kind}, {label}"] = r
    finally:
        engine.close()
    wall = time.perf_counter() - t0
    prev = out / "tuned_league.json"  # a resumed command adds its time to the earlier runs'
    if prev.exists():
        old = json.loads(prev.read_text())
        wall += old.get("wall_s", 0.0)
        for kind, s in studies.items():
            s["wall_s"] = s.get("wall_s", 0.0) + old.get("studies", {}).get(kind, {}).get("wall_s", 0.0)
    write(args, example, studies, rows, wall, torque)


def write(args, example, studies, rows, wall, torque) -> None:
    path = args.docs / "league-tuned.md"
    scn = load_scenario(example)
    duration = 2.0 if args.smoke else scn.simulation.duration
    unit = scn.plant_model.output_unit
    unit = f" {unit}" if unit else ""  # Example 1's output has no unit
    head = (
        "# Tuned against tuned, on graphs no tuning saw\n\n"
        "Regenerated by `python scripts/tuned_league.py` (both examples; `--example N` one, its section alone). "
        "Every controller is tuned by `arms tune` with the same budget and rules; the seeds of each role:\n\n"
        f"- **train** (the trials are scored on them): `--topology random:{N}`, seeds "
        f"{TRAIN.start}–{TRAIN.stop - 1};\n"
        f"- **validation** (the trial is chosen on them, among the study's Pareto front): seeds "
        f"{VAL.start}–{VAL.stop - 1};\n"
        f"- **test** (this table, run once): seeds {TEST.start}–{TEST.stop - 1}.\n\n"
        "A diverged case counts as 10³ in the paired comparison (worse than any finished one).\n"
    )
    text = path.read_text() if path.exists() else head
    if "\n## " in text:  # the head as this script writes it now, the sections kept
        text = head + "\n## " + text.split("\n## ", 1)[1]
    marker = f"\n## {example}\n"
    sec = [marker.strip(), ""]
    limit = f"settled peak applied torque ≤ {torque:g} N·m, " if np.isfinite(torque) else ""
    walls = ", ".join(f"{k} {s.get('wall_s', 0) / 60:.1f}" for k, s in studies.items())
    sec.append(
        f"{args.trials_now} trials per controller on {len(TRAIN)} training graphs, objectives "
        f"{', '.join(OBJECTIVES)}, constraints: no case diverged, {limit}chosen on {len(VAL)} validation graphs "
        f"by least tracking; analytic plant, {duration:g} s. Wall time of the command, summed over its runs "
        f"(a rerun resumes the studies): {wall / 60:.1f} min on 2 cores ({walls} min, each with its test runs)."
    )
    sec += [
        "",
        "| controller | chosen trial | bounded | median settled RMS [95 % CI] | max | peak abs(u_d) (max) | "
        "control energy (median) | settled chattering (median) | beats paper on | Wilcoxon p (n) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    paper = {r["seed"]: settled_or_diverged(r) for r in rows.get("paper", [])}
    names = [x for k in CONTROLLERS for x in [(k, k), *((f"{k}, {lab}", k) for lab, _ in VARIANTS.get(k, ()))]]
    for kind, study in names:
        rs, s = rows.get(kind, []), studies.get(study, {})
        if not rs:
            if kind == study:
                sec.append(f"| {kind} | none feasible | — | — | — | — | — | — | — | — |")
            continue
        ok = [r for r in rs if r["success"] == "True"]
        rms = np.array([float(r["rms_tracking_error_settled"]) for r in ok])
        med, lo, hi = _median_ci(rms)

        def col(key, how="median", ok=ok):
            v = np.array([float(r[key]) for r in ok])
            return (np.median(v) if how == "median" else v.max()) if v.size else float("nan")

        vp = vs_paper({r["seed"]: settled_or_diverged(r) for r in rs}, paper) if kind != "paper" and paper else None
        beat = f"{vp['win_fraction']:.0%}" if vp else "—"
        pv = fmt_p(vp)
        sec.append(
            f"| {kind} | {s['best']['trial']} | {len(ok)} / {len(rs)} | {med:.3g} [{lo:.3g}, {hi:.3g}] | "
            f"{rms.max():.3g} | {col('max_abs_control', 'max'):.3g} | {col('control_energy'):.3g} | "
            f"{col('control_total_variation_settled_per_s'):.3g} | {beat} | {pv} |"
        )
    sec += ["", "Reading (from the table):", ""]
    for kind, _study in names[1:]:
        rs = rows.get(kind, [])
        if not rs or not paper:
            continue
        vp = vs_paper({r["seed"]: settled_or_diverged(r) for r in rs}, paper)
        sec.append(f"- `{kind}` {verdict(vp, 'graphs')}.")
        mine_ok = [r for r in rs if r["success"] == "True"]
        paper_ok = [r for r in rows["paper"] if r["success"] == "True"]
        if mine_ok and paper_ok:
            worst = max(float(r["rms_tracking_error_settled"]) for r in mine_ok)
            worst_p = max(float(r["rms_tracking_error_settled"]) for r in paper_ok)
            med = lambda rr, k: float(np.median([float(r[k]) for r in rr]))  # noqa: E731
            peak = lambda rr: max(float(r["max_abs_control"]) for r in rr)  # noqa: E731
            sec.append(
                f"  Its worst graph: {worst:.3g}{unit} against paper's {worst_p:.3g} "
                f"({'lower' if worst < worst_p else 'higher'}). Effort: paper's median control energy is "
                f"{med(paper_ok, 'control_energy') / med(mine_ok, 'control_energy'):.2g}× its own, paper's "
                f"worst peak |u_d| {peak(paper_ok) / peak(mine_ok):.2g}× its own."
            )
    c_obs = studies.get("coop-observer", {}).get("best")
    if c_obs:
        c = next(float(x.split("=", 1)[1]) for x in c_obs["sets"] if x.startswith("controller.c="))
        bound = [design_rule_c(random_topology(N, seed)) for seed in TEST]
        broken = sum(c < b for b in bound)
        sec.append(
            f"- coop-observer's tuned c = {c:.3g} breaks its design rule c ≥ 1/(2 min Re λ(L + B)) on {broken} of "
            f"the {len(bound)} test graphs (the bound there: median {np.median(bound):.3g}, max {max(bound):.3g}); "
            "the row *c by its design rule* raises c to the bound on those graphs, the other gains as tuned."
        )
    sec += [
        "- The *inverse off* rows run the chosen gains with `controller.inverse = 'none'` (v = u_d/ρ1; for the "
        "baselines ρ1 of the scenario's hysteresis): what the inverse buys each controller, not a tuning of its own.",
    ]
    sec += ["", "The chosen settings (each study's best.toml):", ""]
    for kind, s in studies.items():
        if s.get("best"):
            sec.append(f"- {kind}: `{' '.join(shlex.quote(x) for x in s['best']['sets'])}`")
    sec.append("")
    if marker in text:  # replace this example's section, keep the other's
        before, _, rest = text.partition(marker)
        nxt = rest.find("\n## ")
        text = before + "\n" + "\n".join(sec) + ("\n" + rest[nxt + 1 :] if nxt >= 0 else "")
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(sec)
    path.write_text(text)
    (args.out / example / "tuned_league.json").write_text(
        json.dumps({"studies": studies, "wall_s": wall}, indent=2, default=str) + "\n"
    )
    print("wrote", path)


if __name__ == "__main__":
    main()
