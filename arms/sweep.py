"""``arms sweep``: many cases (seeds × topology) in parallel processes, one CSV row each.

A case that fails (diverges, raises, or its worker dies) is recorded with its message and
never stops the sweep.  Random topologies are drawn with
:func:`controllers.graph.random_digraph` from ``numpy.random.default_rng([seed, N])`` and
written to ``OUT/graphs/`` so every case can be rerun alone.
"""

from __future__ import annotations

import csv
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from controllers.graph import random_digraph

from .progress import progress_bar
from .scenario import ScenarioError, load_scenario

METRIC_COLUMNS = (
    "rms_tracking_error_settled",
    "max_abs_tracking_error_settled",
    "rms_tracking_error_total",
    "max_observer_error_settled",
    "max_abs_control",
    "max_abs_torque",
    "control_total_variation_per_s",
    "hysteresis_inverse_max_error",
    "max_abs_state",
    "max_W_norm",
    "steps",
    "wall_time_s",
)
COLUMNS = ("seed", "topology", "n_agents", "plant", "success", "message", "lemma2_min_real_part", *METRIC_COLUMNS)


def parse_seeds(text: str) -> range:
    """``A:B`` -> seeds A..B−1 (B exclusive, like Python slices); ``K`` -> the single seed K."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":", 1))
        else:
            a = int(text)
            b = a + 1
    except ValueError:
        raise ScenarioError(f"--seeds {text!r}: expected A:B with integers A < B") from None
    if b <= a:
        raise ScenarioError(f"--seeds {text!r}: expected A < B")
    return range(a, b)


def parse_topology(text: str | None) -> int | None:
    """``random:N`` -> N followers; None -> the scenario's graph."""
    if text is None or text == "scenario":
        return None
    kind, _, n = text.partition(":")
    if kind != "random" or not n.isdigit() or int(n) < 1:
        raise ScenarioError(f"--topology {text!r}: expected random:N with N >= 1, or scenario")
    return int(n)


def make_topology(n: int, seed: int, folder: Path) -> Path:
    g = random_digraph(n, np.random.default_rng([seed, n]))
    g = type(g)(g.adjacency, g.pinning, name=f"random{n}_seed{seed}")
    path = folder / f"random{n}_seed{seed}.toml"
    g.to_toml(path, comment=f"random digraph, {n} followers, spanning tree rooted at the leader, seed {seed}")
    return path


def run_case(case: dict) -> dict:
    """One case, in a worker process; never raises."""
    from .simulate import simulate

    row = {
        "seed": case["seed"],
        "topology": case["topology"],
        "plant": case["plant"],
        "success": False,
        "message": "",
        "n_agents": "",
        "lemma2_min_real_part": "",
    }
    try:
        scn = load_scenario(case["scenario"], case["overrides"], **{"simulation.seed": case["seed"]})
        g = scn.graph()
        row["n_agents"] = g.n_agents
        row["lemma2_min_real_part"] = g.lemma2_min_real_part()
        res = simulate(scn, case["plant"], progress=False)
        for k in METRIC_COLUMNS:
            row[k] = res.metrics[k]
        row["success"] = res.success
        row["message"] = res.message
    except Exception as exc:  # noqa: BLE001 - a failing case is a result, not a crash
        row["message"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return row


def sweep(
    scenario: str,
    seeds: range,
    overrides: list[str],
    topology: int | None,
    jobs: int,
    out: Path,
    plant: str | None = None,
    progress: bool = True,
) -> tuple[list[dict], dict]:
    out.mkdir(parents=True, exist_ok=True)
    base = load_scenario(scenario, overrides)  # bad input fails here, before any case
    kind = base.check_plant(plant)
    cases = []
    for seed in seeds:
        sets = list(overrides)
        topo = "scenario"
        if topology is not None:
            (out / "graphs").mkdir(exist_ok=True)
            path = make_topology(topology, seed, out / "graphs")
            sets.append(f'graph.file="{path}"')
            topo = f"random:{topology}"
        cases.append({"scenario": scenario, "overrides": sets, "seed": seed, "topology": topo, "plant": kind})
    rows: list[dict] = []
    bar = progress_bar(len(cases), f"sweep {base.label}", enabled=progress, delay=0.0, unit="cases")
    jobs = max(1, min(jobs, len(cases), os.cpu_count() or 1))
    if jobs == 1:
        for c in cases:
            rows.append(run_case(c))
            bar.update(len(rows))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_case, c): c for c in cases}
            for fut in as_completed(futures):
                c = futures[fut]
                try:
                    rows.append(fut.result())
                except Exception as exc:  # noqa: BLE001 - e.g. a worker that died
                    rows.append(
                        {
                            "seed": c["seed"],
                            "topology": c["topology"],
                            "plant": c["plant"],
                            "success": False,
                            "message": f"worker failed: {type(exc).__name__}: {exc}",
                        }
                    )
                bar.update(len(rows))
    bar.close()
    rows.sort(key=lambda r: r["seed"])
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    summary = summarise(rows)
    summary.update(
        {
            "scenario": base.label,
            "plant": kind,
            "topology": f"random:{topology}" if topology else "scenario",
            "seeds": [seeds.start, seeds.stop],
            "overrides": list(overrides),
        }
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return rows, summary


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]
    errs = np.array([r["rms_tracking_error_settled"] for r in ok], float)
    q = {}
    if errs.size:
        for name, p in (("min", 0), ("median", 50), ("p90", 90), ("p99", 99), ("max", 100)):
            q[name] = float(np.percentile(errs, p))
    return {
        "cases": len(rows),
        "succeeded": len(ok),
        "failed": len(rows) - len(ok),
        "failures": [{"seed": r["seed"], "message": r["message"]} for r in rows if not r["success"]],
        "rms_tracking_error_settled": q,
        "max_abs_state": max((float(r["max_abs_state"]) for r in ok), default=float("nan")),
    }
