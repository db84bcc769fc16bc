"""Campaigns: many closed-loop runs (seeds × topologies × parameter grids), resumable, on Dask.

``arms sweep`` and :func:`sweep` build every case first (bad input fails before anything runs),
skip the cases already in ``OUT/sweep.csv`` (keyed by their full parameters; ``fresh`` starts
over), run the rest on an engine (:mod:`arms.campaigns.engine`: a local Dask cluster by default,
a running cluster with ``scheduler``, or this process with ``serial``), append each finished row
to the CSV at once, and write ``sweep.parquet``, ``summary.json`` and ``summary.png`` at the end.
An interrupted campaign keeps every finished row and leaves no worker running; the same command
resumes it.  docs/campaigns.md has the recipes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..progress import progress_bar
from .cases import Case, build_cases, parse_grid, parse_seeds, parse_topology, random_topology
from .engine import DaskEngine, SerialEngine, run_case, run_cases
from .table import METRIC_COLUMNS, Table, summarise, summary_figure

__all__ = [
    "sweep",
    "Case",
    "build_cases",
    "parse_grid",
    "parse_seeds",
    "parse_topology",
    "random_topology",
    "run_case",
    "run_cases",
    "DaskEngine",
    "SerialEngine",
    "Table",
    "METRIC_COLUMNS",
]


def sweep(
    scenario: str,
    seeds: range,
    overrides: list[str] = (),
    topologies: list[int | None] = (None,),
    grid: list[tuple[str, list]] = (),
    plant: str | None = None,
    *,
    out: Path,
    jobs: int = 2,
    scheduler: str | None = None,
    serial: bool = False,
    fresh: bool = False,
    progress: bool = True,
    engine=None,
) -> tuple[list[dict], dict]:
    """Run a campaign into ``out``; returns (every row of the table, the summary).

    ``engine`` (an :class:`~arms.campaigns.engine.Engine`) runs the cases; by default one is made
    from ``jobs``, ``scheduler`` and ``serial`` and closed at the end.
    """

    t_build = time.perf_counter()
    out = Path(out)
    base, cases = build_cases(scenario, seeds, list(overrides), list(topologies), list(grid), plant)
    out.mkdir(parents=True, exist_ok=True)
    grid_keys = [k for k, _ in grid]
    table = Table(out, grid_keys, fresh=fresh)
    spec = {
        "scenario": scenario,
        "scenario_label": base.label,
        "seeds": [seeds.start, seeds.stop],
        "overrides": list(overrides),
        "topologies": [f"random:{t}" if t else "scenario" for t in topologies],
        "grid": {k: v for k, v in grid},
        "plant": base.check_plant(plant),
        "cases": len(cases),
    }
    (out / "campaign.json").write_text(json.dumps(spec, indent=2) + "\n")
    graphs = out / "graphs"
    for t in {t for t in topologies if t}:  # every random graph on disk: any case can be rerun alone
        graphs.mkdir(exist_ok=True)
        for seed in seeds:
            path = graphs / f"random{t}_seed{seed}.toml"
            if not path.exists():
                random_topology(t, seed).to_toml(path, comment=f"random digraph of {t} followers, seed {seed}")
    todo = [c for c in cases if c.key not in table.done]
    done_before = len(cases) - len(todo)
    bar = progress_bar(len(cases), f"sweep {base.label}", enabled=progress, delay=0.0, unit="cases")
    counts = {"done": done_before, "failed": 0}

    def on_row(row: dict) -> None:
        table.append(row)
        counts["done"] += 1
        counts["failed"] += 0 if row.get("success") is True else 1
        bar.set_postfix_str(f"failed {counts['failed']}")
        bar.update(counts["done"])

    bar.update(done_before)
    t_run = time.perf_counter()
    try:
        start_s, run_s = run_cases(todo, on_row, engine, jobs=jobs, scheduler=scheduler, serial=serial)
    finally:
        bar.close()
        table.close()
    t_end = time.perf_counter()
    order = {c.key: n for n, c in enumerate(cases)}
    first: dict[str, dict] = {}
    others = []
    for r in table.rows():  # each case of this campaign exactly once; rows of other cases are kept after
        if r["key"] in order:
            first.setdefault(r["key"], r)
        else:
            others.append(r)
    rows = sorted(first.values(), key=lambda r: order[r["key"]])
    if len(rows) == len(cases):  # complete: the table in the campaign's order (seeds, topologies, grid)
        table.rewrite(rows + others)
    table.write_parquet()
    grid_cols = [f"grid:{k}" for k in grid_keys]
    summary = summarise(rows, grid_cols)
    summary.update({k: v for k, v in spec.items() if k != "cases"})
    summary["resumed_from"] = done_before
    summary["output_unit"] = base.plant_model.output_unit
    if rows:
        summary_figure(summary, rows, grid_cols, out / "summary.png", f"{base.label}: settled error per group")
    summary["timings_s"] = {
        "build_cases": t_run - t_build + start_s,  # the cluster's start counts as setting up
        "run": run_s,
        "write_summary": time.perf_counter() - t_end,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return rows, summary
