"""The league: every controller on the same cases, one table (``arms league``).

:func:`league` takes a scenario and controller kinds (``paper``, its ablations, the oracle, the
baselines of :mod:`controllers.baselines`, or any registered kind) and runs each on the same
cases (seeds × topologies × grid points × plants) through the campaign engine; the table
resumes like a sweep's.  For the paper's family (``defaults_from = "paper"``) a controller keeps
the scenario's ``[controller]`` table and changes only its kind and the switch the kind stands
for; any other kind gets its own section with the plant model's defaults for it (the gains
``arms tune`` found, docs/league.md) and the scenario's hysteresis inverse.

Outputs in ``out``: ``league.csv`` (one row per case, resumable), ``league.md`` (per plant and grid
point, one row per controller: settled RMS and max error, transient RMS, peak and settled torque,
chattering, observer error, failures, wall time), ``league.png`` and ``league.json``.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import msgspec
import numpy as np

from controllers import CONTROLLERS
from controllers.paper import PaperParams

from ..progress import progress_bar
from ..scenario import ScenarioError, load_scenario
from .cases import Case, _key, build_cases
from .engine import run_cases
from .table import Table, _f

__all__ = ["league", "controller_table", "COLUMNS"]

COLUMNS = (  # (metric, heading, aggregate over the cases)
    ("rms_tracking_error_settled", "settled RMS (median)", "median"),
    ("rms_tracking_error_settled", "settled RMS (max)", "max"),
    ("max_abs_tracking_error_settled", "settled max error (max)", "max"),
    ("rms_tracking_error_total", "transient RMS (median)", "median"),
    ("max_abs_torque", "peak torque (max)", "max"),
    ("max_abs_applied_torque_settled", "settled torque (max)", "max"),
    ("control_total_variation_per_s", "chattering (median)", "median"),
    ("max_observer_error_settled", "observer error (median)", "median"),
    ("wall_time_s", "loop time [s] (median)", "median"),
)


def controller_table(ctrl: dict, kind_name: str) -> dict:
    """The ``[controller]`` table of a case run by ``kind_name``, from the scenario's resolved one."""

    kind = CONTROLLERS.get(kind_name)
    if getattr(kind, "defaults_from", None) == "paper" and hasattr(kind.Params, "rho"):
        out = {k: v for k, v in ctrl.items() if k != "kind"}
        mine = msgspec.structs.fields(kind.Params)
        base = {f.name: f.default for f in msgspec.structs.fields(PaperParams)}
        for f in mine:  # the switch this kind stands for: its own default, not the scenario's value
            if f.name in base and f.default != base[f.name]:
                out.pop(f.name, None)
        return {**out, "kind": kind_name}
    common = ("inverse", "resilience", "resilience_f", "resilience_by")  # every controller's keys (ControllerSection)
    return {"kind": kind_name, **{k: ctrl[k] for k in common if k in ctrl}}


def _cases(scenario, controllers, seeds, overrides, topologies, grid, plants) -> tuple[object, list[Case]]:
    cases: list[Case] = []
    base = None
    for plant in plants:
        base, found = build_cases(scenario, seeds, overrides, topologies, grid, plant)
        for name in controllers:
            resolved = None
            for c in found:
                raw = copy.deepcopy(c.raw)
                if resolved is None:  # bad input fails here, before anything runs
                    raw["controller"] = controller_table(raw["controller"], name)
                    probe = Case("probe", c.seed, c.topology, plant, raw, c.graph, {})
                    try:
                        # the controller table as resolved (the plant model's defaults included), so that a
                        # case's key changes when the gains it runs with change
                        resolved = probe.scenario().as_dict()["controller"]
                    except (ScenarioError, ValueError) as exc:
                        raise ScenarioError(f"controller {name!r} on {scenario}: {exc}") from None
                raw["controller"] = copy.deepcopy(resolved)
                point = {"controller": name, **c.grid}
                cases.append(Case(_key(raw, c.graph, plant), c.seed, c.topology, plant, raw, c.graph, point))
    return base, cases


def league(
    scenario: str,
    controllers: list[str],
    seeds: range | None = None,
    overrides: list[str] = (),
    topologies: list[int | None] = (None,),
    grid: list[tuple[str, list]] = (),
    plants: list[str] | None = None,
    *,
    out: Path,
    jobs: int = 2,
    scheduler: str | None = None,
    serial: bool = False,
    fresh: bool = False,
    progress: bool = True,
    engine=None,
) -> dict:
    """Run the league into ``out``; returns its summary (also ``out/league.json``)."""

    if not controllers:
        raise ScenarioError("--controllers: name at least one controller kind")
    if len(set(controllers)) != len(controllers):
        raise ScenarioError("--controllers: a controller is named twice")
    scn = load_scenario(scenario, list(overrides))
    plants = list(plants or scn.plant_model.kinds)
    for p in plants:
        scn.check_plant(p)
    seeds = seeds if seeds is not None else range(scn.simulation.seed, scn.simulation.seed + 1)
    _, cases = _cases(scenario, controllers, seeds, list(overrides), list(topologies), list(grid), plants)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid_keys = ["controller", *(k for k, _ in grid)]
    table = Table(out, grid_keys, fresh=fresh, name="league.csv")
    todo = [c for c in cases if c.key not in table.done]
    bar = progress_bar(len(cases), f"league {scn.label}", enabled=progress, delay=0.0, unit="cases")
    counts = {"done": len(cases) - len(todo)}

    def on_row(row: dict) -> None:
        table.append(row)
        counts["done"] += 1
        bar.update(counts["done"])

    bar.update(counts["done"])
    try:
        run_cases(todo, on_row, engine, jobs=jobs, scheduler=scheduler, serial=serial)
    finally:
        bar.close()
        table.close()
    keys = {c.key for c in cases}
    rows = [r for r in table.rows() if r["key"] in keys]
    summary = summarise(rows, controllers, plants, grid)
    summary.update(
        {
            "scenario": scn.label,
            "output_unit": scn.plant_model.output_unit,
            "controllers": controllers,
            "plants": plants,
            "seeds": [seeds.start, seeds.stop],
            "topologies": [f"random:{t}" if t else "scenario" for t in topologies],
            "grid": {k: v for k, v in grid},
            "overrides": list(overrides),
            "cases": len(cases),
        }
    )
    (out / "league.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (out / "league.md").write_text(markdown(summary))
    figure(summary, out / "league.png")
    return summary


def summarise(rows: list[dict], controllers: list[str], plants: list[str], grid) -> dict:
    """Per (plant, grid point, controller): the aggregates of :data:`COLUMNS` and the failures."""
    points = sorted({tuple(r.get(f"grid:{k}", "") for k, _ in grid) for r in rows}) or [()]
    groups = []
    for plant in plants:
        for point in points:
            for name in controllers:
                rs = [
                    r
                    for r in rows
                    if r["plant"] == plant
                    and json.loads(r["grid:controller"]) == name
                    and tuple(r.get(f"grid:{k}", "") for k, _ in grid) == point
                ]
                ok = [r for r in rs if r["success"] == "True"]
                g = {
                    "plant": plant,
                    "grid": {k: json.loads(v) for (k, _), v in zip(grid, point, strict=True)},
                    "controller": name,
                    "cases": len(rs),
                    "failed": len(rs) - len(ok),
                    "failures": [r["message"] for r in rs if r["success"] != "True"][:5],
                }
                for metric, heading, how in COLUMNS:
                    v = np.array([_f(r.get(metric)) for r in ok])
                    v = v[np.isfinite(v)]
                    g[heading] = (float(np.median(v)) if how == "median" else float(v.max())) if v.size else None
                groups.append(g)
    return {"groups": groups}


def _fmt(v) -> str:
    if v is None:
        return "—"
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.2e}"


def markdown(summary: dict) -> str:
    lines = [
        f"# League: {summary['scenario']}",
        "",
        f"Controllers {', '.join(summary['controllers'])}; seeds {summary['seeds'][0]}..{summary['seeds'][1] - 1}; "
        f"topologies {', '.join(summary['topologies'])}; {summary['cases']} cases. Aggregates over the cases that "
        "finished; a failed case (diverged) is counted, not averaged.",
        "",
    ]
    heads = [h for _, h, _ in COLUMNS]
    last = None
    for g in summary["groups"]:
        where = (g["plant"], json.dumps(g["grid"]))
        if where != last:
            grid = ", ".join(f"{k} = {v}" for k, v in g["grid"].items())
            lines += ["", f"## {g['plant']}{' — ' + grid if grid else ''}", ""]
            lines.append("| controller | cases | failed | " + " | ".join(heads) + " |")
            lines.append("|---" * (3 + len(heads)) + "|")
            last = where
        lines.append(
            f"| {g['controller']} | {g['cases']} | {g['failed']} | " + " | ".join(_fmt(g[h]) for h in heads) + " |"
        )
    return "\n".join(lines) + "\n"


def figure(summary: dict, path: Path) -> Path:
    """Median and max settled RMS per controller (dots on a log axis, the range between them a line: a
    position on it is the value, unlike a bar's length on a log axis), one panel per plant and grid point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels: dict[tuple, list] = {}
    for g in summary["groups"]:
        panels.setdefault((g["plant"], json.dumps(g["grid"])), []).append(g)
    fig, axes = plt.subplots(1, len(panels), figsize=(max(5.0, 0.9 * len(summary["controllers"])) * len(panels), 4.2),
                             squeeze=False, constrained_layout=True)  # fmt: skip
    for ax, ((plant, grid), gs) in zip(axes[0], panels.items(), strict=True):
        names = [g["controller"] for g in gs]
        med = [g["settled RMS (median)"] or np.nan for g in gs]
        worst = [g["settled RMS (max)"] or np.nan for g in gs]
        x = np.arange(len(gs))
        ax.vlines(x, med, worst, color="0.6", lw=1.5, zorder=2)
        ax.scatter(x, med, color="#332288", marker="o", s=36, label="median over the cases", zorder=3)
        ax.scatter(x, worst, color="#CC6677", marker="^", s=36, label="max over the cases", zorder=3)
        for xi, g in zip(x, gs, strict=True):
            if g["failed"]:
                ax.annotate(f"{g['failed']} failed", (xi, 1.0), xycoords=("data", "axes fraction"), ha="center",
                            va="top", fontsize=8, color="C3")  # fmt: skip
        ax.set_yscale("log")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        extra = ", ".join(f"{k}={v}" for k, v in json.loads(grid).items())
        ax.set_title(f"{plant}{' — ' + extra if extra else ''}", fontsize=10)
        unit = summary.get("output_unit") or ""
        ax.set_ylabel("settled RMS tracking error" + (f" [{unit}]" if unit else ""))
        ax.grid(axis="y", alpha=0.3, which="both")
        ax.set_xlim(-0.6, len(gs) - 0.4)
    axes[0, -1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.suptitle(f"League: {summary['scenario']}", fontsize=11)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
