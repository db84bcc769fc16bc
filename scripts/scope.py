"""Scope stated by measurement: the tuned scenarios beyond the class they were tuned for (docs/scope.md).

    .venv/bin/python scripts/scope.py [--graphs 20] [--long-graphs 10] [--jobs 2] [--work runs/scope]

``example2-random30`` and ``example1-random30`` were tuned on ``random:30`` (30 followers, one of them
pinned, seeds 0-11), nominal arms, 20 s.  This runs each, with its shipped gains and the analytic
plant, on graphs, arms and horizons no study saw (graph seeds 2000 on):

- **classes**: random digraphs of 12, 30 and 60 followers with one pinned follower, and of 30 with 3
  and 6 pinned (:func:`arms.campaigns.cases.random_topology`: the same edges, more followers hearing
  the leader);
- **perturbed** (Example 2, on MuJoCo, beside the nominal arms on MuJoCo): each arm's J and K and
  its actuator's Bouc–Wen ρ1, ρ2, β, χ multiplied by its own draw from U(0.7, 1.3) (seeded by the
  graph's seed), the controller keeping the nominal model (its inverse is of the nominal
  hysteresis: ``reality.hysteresis_mismatch``, which acts on the MuJoCo plant); m stays 2 (the
  exponent, whose closed forms are for 1 and 2).  Example 1
  has no J and K, and a Bouc–Wen change its inverse knows is cancelled exactly (measured: the same
  settled RMS to 1e-15), so it has no perturbed rows;
- **200 s**: the nominal case run ten times longer, its settled window the last 20 s, beside the same
  graph's 20 s run (window 10-20 s): does the error stay bounded, does ‖Ŵ‖ drift?

The cases resume (``runs/scope/<scenario>/scope.csv``); the page states the wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from arms.campaigns.cases import case_on, random_topology
from arms.campaigns.engine import run_cases
from arms.campaigns.table import Table, _median_ci
from arms.progress import progress_bar
from arms.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SEED0 = 2000  # graph seeds from here on: no study, league or table used them
CLASSES = [(12, 1), (30, 1), (60, 1), (30, 3), (30, 6)]  # (followers, pinned)
SPREAD = 0.3
LONG = 200.0
# the targets each scenario was tuned to on its own class (random:30, one pinned; docs/design.md), checked on every
# class:
CLAIMS = {
    "example2-random30": (
        "settled RMS ≤ 0.05 rad on every graph",
        lambda n_ok, n, rms: n_ok == n and rms.max() <= 0.05,
    ),
    "example1-random30": (
        "≥ 95 % of the graphs bounded, median settled RMS ≤ 0.1",
        lambda n_ok, n, rms: n_ok >= 0.95 * n and np.median(rms) <= 0.1,
    ),
}


def set_spread(spread: float) -> None:
    global SPREAD
    SPREAD = spread


def class_label(n: int, pinned: int) -> str:
    return f"random:{n}" + (f", {pinned} pinned" if pinned > 1 else "")


def _list(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def perturbation(scn, n: int, seed: int, spread: float | None = None) -> list[str] | None:
    """The overrides of one perturbed case: each arm's own factors from U(1 - spread, 1 + spread) on J, K
    and on its actuator's Bouc–Wen ρ1, ρ2, β, χ (the MuJoCo plant's: the controller keeps the nominal
    model); None for a plant without arms (Example 1)."""
    if "arm" not in scn.as_dict():
        return None
    spread = SPREAD if spread is None else spread
    rng = np.random.default_rng([seed, n, 30])
    draw = lambda v: _list(np.broadcast_to(np.asarray(v, float), (n,)) * rng.uniform(1 - spread, 1 + spread, n))  # noqa: E731
    sets = [f"arm.{name}={draw(getattr(scn.arm, name))}" for name in ("J", "K")]
    sets.append("reality.hysteresis_mismatch=true")
    h = scn.hysteresis
    sets += [f"reality.plant_hysteresis.{name}={draw(getattr(h, name))}" for name in ("rho1", "rho2", "beta", "chi")]
    sets.append(f"reality.plant_hysteresis.m={_list(np.broadcast_to(np.asarray(h.m, float), (n,)))}")
    return sets


def cases_of(scenario: str, graphs: int, long_graphs: int, folder: Path) -> list:
    """Every case of one scenario (the graphs written to ``folder``: a per-arm table needs its graph's size)."""
    base = load_scenario(scenario)
    long = load_scenario(scenario, [f"simulation.duration={LONG}", f"simulation.settle_start={LONG - 20}"])
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for n, pinned in CLASSES:
        label = class_label(n, pinned)
        for seed in range(SEED0, SEED0 + graphs):
            g = random_topology(n, seed, pinned)
            out.append(case_on(base, g, seed, label, "analytic", {"class": label, "setting": "nominal"}))
            sets = perturbation(base, n, seed)
            if sets is not None:  # the nominal arms on MuJoCo too: the perturbed rows' own reference
                out.append(case_on(base, g, seed, label, "mujoco", {"class": label, "setting": "nominal, MuJoCo"}))
                # per-arm tables need their graph's size: the graph as a file
                path = folder / f"{g.name}.toml"
                g.to_toml(path)
                scn = load_scenario(scenario, [f'graph.file="{path}"', *sets])
                out.append(case_on(scn, g, seed, label, "mujoco", {"class": label, "setting": "perturbed"}))
            if pinned == 1 and seed < SEED0 + long_graphs:
                out.append(case_on(long, g, seed, label, "analytic", {"class": label, "setting": "200 s"}))
    return out


def gv(r: dict, key: str):
    """A row's grid value (the table keeps them as JSON)."""
    return json.loads(r[f"grid:{key}"])


def ok(r: dict) -> bool:
    return str(r["success"]) == "True"


def f(r: dict, key: str) -> float:
    try:
        return float(r[key])
    except (TypeError, ValueError, KeyError):
        return float("nan")


def section(scenario: str, rows: list[dict], unit: str) -> tuple[list[str], list[str]]:
    """The scenario's table and its lines of the claims' reading."""
    claim, holds = CLAIMS[scenario]
    by = {}
    for r in rows:
        by.setdefault((gv(r, "class"), gv(r, "setting")), []).append(r)
    lines = [
        f"## {scenario}",
        "",
        "| graphs | setting | bounded | median settled RMS [95 % CI] | max | peak abs(u_d) (max) | max ‖Ŵ‖ (median) | "
        "claim holds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    reading = []
    for n, pinned in CLASSES:
        label = class_label(n, pinned)
        for setting in ("nominal", "nominal, MuJoCo", "perturbed"):
            rs = by.get((label, setting), [])
            if not rs:
                continue
            good = [r for r in rs if ok(r)]
            rms = np.array([f(r, "rms_tracking_error_settled") for r in good])
            med, lo, hi = _median_ci(rms) if rms.size else (np.nan, np.nan, np.nan)
            peak = max((f(r, "max_abs_control") for r in good), default=np.nan)
            w = np.median([f(r, "max_W_norm") for r in good]) if good else np.nan
            yes = bool(rms.size) and holds(len(good), len(rs), rms)
            lines.append(
                f"| {label} | {setting} | {len(good)} / {len(rs)} | {med:.3g} [{lo:.3g}, {hi:.3g}] | "
                f"{(rms.max() if rms.size else np.nan):.3g} | {peak:.3g} | {w:.3g} | {'yes' if yes else '**no**'} |"
            )
            reading.append((label, setting, yes))
    lines += ["", f"Settled RMS in {unit}; the claim: {claim} (on random:30, one pinned, nominal, 20 s).", ""]
    long_rows = [r for r in rows if gv(r, "setting") == "200 s"]
    if long_rows:
        lines += [
            f"**{LONG:g} s** (settled window the last 20 s) against the same graph's 20 s run (window 10-20 s):",
            "",
            "| graphs | bounded at 200 s | settled RMS ratio 200 s / 20 s: median, max | max ‖Ŵ‖ ratio: median, max |",
            "|---|---|---|---|",
        ]
        for n, pinned in CLASSES:
            label = class_label(n, pinned)
            lr = [r for r in long_rows if gv(r, "class") == label]
            if not lr:
                continue
            short = {r["seed"]: r for r in by.get((label, "nominal"), [])}
            pairs = [(r, short[r["seed"]]) for r in lr if ok(r) and r["seed"] in short and ok(short[r["seed"]])]
            e = np.array([f(a, "rms_tracking_error_settled") / f(b, "rms_tracking_error_settled") for a, b in pairs])
            wr = np.array([f(a, "max_W_norm") / f(b, "max_W_norm") for a, b in pairs])
            cell = lambda v: f"{np.median(v):.3g}, {v.max():.3g}" if v.size else "—"  # noqa: E731
            lines.append(f"| {label} | {sum(ok(r) for r in lr)} / {len(lr)} | {cell(e)} | {cell(wr)} |")
            reading.append((label, "200 s", bool(len(pairs) == len(lr) and e.size and e.max() <= 2.0)))
        lines.append("")
    said = []
    fails = [f"{lab} ({s})" for lab, s, y in reading if s != "200 s" and not y]
    holds_on = [f"{lab} ({s})" for lab, s, y in reading if s != "200 s" and y]
    said.append(
        f"- `{scenario}`: the claim ({claim}) holds on {', '.join(holds_on) or 'none'}; "
        f"it does not on {', '.join(fails) or 'none'}."
    )
    long_bad = [lab for lab, s, y in reading if s == "200 s" and not y]
    long_good = [lab for lab, s, y in reading if s == "200 s" and y]
    if long_good or long_bad:
        said.append(
            f"  Over {LONG:g} s, the last 20 s within 2× of the 10-20 s error on every graph of: "
            f"{', '.join(long_good) or 'none'}; not on: {', '.join(long_bad) or 'none'}."
        )
    return lines, said


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graphs", type=int, default=20, help="graphs per class and setting")
    ap.add_argument("--long-graphs", type=int, default=10, help="graphs per one-pinned class run for 200 s")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "scope")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "scope.md")
    ap.add_argument("--scenarios", default=",".join(CLAIMS))
    ap.add_argument("--spread", type=float, default=SPREAD, help="the perturbation: factors from U(1 - s, 1 + s)")
    args = ap.parse_args()
    if not 0 < args.spread < 1:
        ap.error(f"--spread {args.spread}: must be in (0, 1)")
    set_spread(args.spread)
    t0 = time.perf_counter()
    body, reading, versions = [], [], []
    for scenario in args.scenarios.split(","):
        out = args.work / scenario
        cases = cases_of(scenario, args.graphs, args.long_graphs, out / "graphs")
        out.mkdir(parents=True, exist_ok=True)
        table = Table(out, ["class", "setting"], name="scope.csv")
        todo = [c for c in cases if c.key not in table.done]
        bar = progress_bar(len(cases), f"scope {scenario}", delay=0.0, unit="cases")
        done = [len(cases) - len(todo)]
        bar.update(done[0])

        def on_row(row, table=table, bar=bar, done=done) -> None:
            table.append(row)
            done[0] += 1
            bar.update(done[0])

        try:
            run_cases(todo, on_row, None, jobs=args.jobs)
        finally:
            bar.close()
            table.close()
        keys = {c.key for c in cases}
        rows = [r for r in table.rows() if r["key"] in keys]
        scn = load_scenario(scenario)
        versions.append(f"{scenario} v{scn.version}")
        lines, said = section(scenario, rows, scn.plant_model.output_unit or "the output's (dimensionless) units")
        body += lines
        reading += said
        (out / "scope.json").write_text(json.dumps({"cases": len(cases), "rows": len(rows)}) + "\n")
    wall = time.perf_counter() - t0
    total = args.work / "wall.json"  # the runs' time summed over the command's runs (a rerun resumes)
    wall += json.loads(total.read_text())["wall_s"] if total.exists() else 0.0
    total.write_text(json.dumps({"wall_s": wall}) + "\n")
    head = [
        "# Scope: where the tuned scenarios' claims hold",
        "",
        "Regenerated by `python scripts/scope.py` (this run: "
        f"{args.graphs} graphs per class and setting, {args.long_graphs} per one-pinned class at {LONG:g} s; "
        f"{wall / 60:.1f} min on 2 cores, summed over the command's runs: a rerun keeps the cases run). "
        f"Scenarios: {', '.join(versions)}, "
        "their shipped gains, the analytic plant (the perturbed rows: MuJoCo). They were tuned on random:30 "
        "(one pinned follower), "
        "nominal arms, 20 s; here, on graph seeds "
        f"{SEED0}–{SEED0 + args.graphs - 1} (no study, league or table used them):",
        "",
        "- **graphs**: random digraphs of 12, 30 and 60 followers (one pinned: follower 1), and of 30 with 3 and "
        "6 pinned (the same edges; the other pinned followers drawn at random, leader weight 4);",
        "- **perturbed** (Example 2, MuJoCo; beside it the nominal arms on MuJoCo): each arm's J, K and its "
        f"actuator's Bouc–Wen ρ1, ρ2, β, χ times its "
        f"own U({1 - SPREAD:g}, {1 + SPREAD:g}) draw, the controller keeping the nominal model (its inverse is of "
        "the nominal hysteresis); m stays 2. Example 1 has no J, K, and a Bouc–Wen change its inverse knows is "
        "cancelled exactly (the same settled RMS to 1e-15, measured), so it has no perturbed rows; an unknown "
        "one acts on the MuJoCo plant only (`reality.hysteresis_mismatch`);",
        f"- **{LONG:g} s**: the nominal case, its settled window the last 20 s.",
        "",
        "Which claims hold where (from the tables below):",
        "",
        *reading,
        "",
    ]
    args.out.write_text("\n".join(head + body))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
