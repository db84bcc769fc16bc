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
chattering over the whole run (``control_total_variation_per_s``) and over the settled window,
control energy (the mean of u_d² over the run), observer error, failures, wall time; each median
with its bootstrap 95 % interval), ``league.png`` and ``league.json``.

Against ``paper`` (when it is in the league), per group (plant, grid point) and controller, on the
same cases (seed and topology): ``vs_paper.win_fraction``, the share of the cases where the
controller's settled RMS is lower; ``vs_paper.p_value``, the two-sided Wilcoxon signed-rank test of
the paired settled RMS (scipy), with its ``n``; a case that diverged counts as ``DIVERGED_RMS``
(worse than any finished one, ranked as such); no p-value where every pair is equal.  The plain
reading of league.md is generated from these numbers.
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
from .cases import Case, _key, build_cases, first_repeat
from .engine import run_cases
from .table import Table, _f, _median_ci

__all__ = ["league", "controller_table", "COLUMNS", "vs_paper", "verdict", "settled_or_diverged"]

DIVERGED_RMS = 1e3  # the settled RMS a diverged case counts as in the paired comparison
ALPHA = 0.05  # the level the plain reading calls a difference at

COLUMNS = (  # (metric, heading, aggregate over the cases)
    ("rms_tracking_error_settled", "settled RMS (median)", "median"),
    ("rms_tracking_error_settled", "settled RMS (max)", "max"),
    ("max_abs_tracking_error_settled", "settled max error (max)", "max"),
    ("rms_tracking_error_total", "transient RMS (median)", "median"),
    ("max_abs_torque", "peak torque (max)", "max"),
    ("max_abs_applied_torque_settled", "settled torque (max)", "max"),
    ("control_total_variation_per_s", "chattering (median)", "median"),
    ("control_total_variation_settled_per_s", "settled chattering (median)", "median"),
    ("control_energy", "control energy (median)", "median"),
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
            resolved: dict[str, dict] = {}  # by the case's controller table: a grid may change it
            for c in found:
                raw = copy.deepcopy(c.raw)
                table = controller_table(raw["controller"], name)
                # the plant model too: the resolved defaults of a kind follow it
                tkey = json.dumps([raw["plant"].get("model"), table], sort_keys=True, default=str)
                if tkey not in resolved:  # bad input fails here, before anything runs
                    raw["controller"] = table
                    probe = Case("probe", c.seed, c.topology, plant, raw, c.graph, {})
                    try:
                        # the controller table as resolved (the plant model's defaults included), so that a
                        # case's key changes when the gains it runs with change
                        resolved[tkey] = probe.scenario().as_dict()["controller"]
                    except (ScenarioError, ValueError) as exc:
                        raise ScenarioError(f"controller {name!r} on {scenario}: {exc}") from None
                raw["controller"] = copy.deepcopy(resolved[tkey])
                point = {"controller": name, **c.grid}
                cases.append(Case(_key(raw, c.graph, plant), c.seed, c.topology, plant, raw, c.graph, point))
    repeat = first_repeat(cases)
    if repeat is not None:
        a, b = repeat
        raise ScenarioError(
            f"two cases of this league run the same thing ({a.grid} and {b.grid}, seed {b.seed}): a grid "
            "value or a controller that changes nothing for it"
        )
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
                    if how == "median":
                        _, lo, hi = _median_ci(v)
                        g[heading + " CI"] = [lo, hi] if v.size >= 3 and np.isfinite(lo) else None
                g["_cases"] = {_case_key(r): settled_or_diverged(r) for r in rs}
                groups.append(g)
    for g in groups:  # paired against the paper's scheme on the same cases of its group
        ref = next(
            (h for h in groups if h["controller"] == "paper" and h["plant"] == g["plant"] and h["grid"] == g["grid"]),
            None,
        )
        g["vs_paper"] = vs_paper(g["_cases"], ref["_cases"]) if ref is not None and g["controller"] != "paper" else None
    for g in groups:
        del g["_cases"]
    return {"groups": groups}


def _case_key(r: dict) -> tuple:
    return (r["seed"], r["topology"])


def settled_or_diverged(r: dict) -> float:
    """A table row's settled RMS, or DIVERGED_RMS for a case that did not finish (the paired comparison's)."""
    v = _f(r.get("rms_tracking_error_settled"))
    return v if r["success"] == "True" and np.isfinite(v) else DIVERGED_RMS


def vs_paper(mine: dict, paper: dict) -> dict | None:
    """The paired comparison of one controller's settled RMS with the paper's on the cases both ran:
    ``win_fraction`` (lower), ``p_value`` (two-sided Wilcoxon signed-rank; None where every pair is
    equal), ``n``; None without a common case."""
    from scipy.stats import wilcoxon

    common = sorted(set(mine) & set(paper))
    if not common:
        return None
    a = np.array([mine[k] for k in common])
    b = np.array([paper[k] for k in common])
    d = a - b
    out = {"n": len(common), "win_fraction": float(np.mean(a < b)), "p_value": None,
           "median_difference": float(np.median(d))}  # fmt: skip
    if np.any(d != 0):
        out["p_value"] = float(wilcoxon(a, b, zero_method="wilcox", alternative="two-sided").pvalue)
    return out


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
    paired = any(g.get("vs_paper") for g in summary["groups"])
    last = None
    for g in summary["groups"]:
        where = (g["plant"], json.dumps(g["grid"]))
        if where != last:
            grid = ", ".join(f"{k} = {v}" for k, v in g["grid"].items())
            lines += ["", f"## {g['plant']}{' — ' + grid if grid else ''}", ""]
            extra = ["lower RMS than paper (cases)", "Wilcoxon p (n)"] if paired else []
            lines.append("| controller | cases | failed | " + " | ".join([*heads, *extra]) + " |")
            lines.append("|---" * (3 + len(heads) + len(extra)) + "|")
            last = where
        cells = [_fmt_ci(g[h], g.get(h + " CI")) for h in heads]
        if paired:
            vp = g.get("vs_paper")
            cells += [f"{vp['win_fraction']:.0%}" if vp else "—", fmt_p(vp)]
        lines.append(f"| {g['controller']} | {g['cases']} | {g['failed']} | " + " | ".join(cells) + " |")
    if paired:
        lines += ["", "Medians with their bootstrap 95 % interval in brackets (3 or more cases). Against paper: "
                  "the share of the same cases with a lower settled RMS, and the paired two-sided Wilcoxon "
                  "signed-rank p-value (a diverged case counts as 10^3).", "", "## Reading", "",
                  *reading(summary)]  # fmt: skip
    return "\n".join(lines) + "\n"


def _fmt_ci(v, ci) -> str:
    return _fmt(v) + (f" [{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "")


def fmt_p(vp) -> str:
    """A :func:`vs_paper`'s p-value and n for a table cell."""
    if not vp:
        return "—"
    return ("—" if vp["p_value"] is None else f"{vp['p_value']:.2g}") + f" ({vp['n']})"


def reading(summary: dict) -> list[str]:
    """Where each controller beats, matches or trails the paper's scheme, from the paired numbers."""
    out = []
    for g in summary["groups"]:
        vp = g.get("vs_paper")
        if not vp:
            continue
        grid = ", ".join(f"{k} = {v}" for k, v in g["grid"].items())
        where = f"{g['plant']}{', ' + grid if grid else ''}"
        out.append(f"- {where}: `{g['controller']}` {verdict(vp)}.")
    return out


def verdict(vp: dict, cases: str = "cases") -> str:
    """Whether a controller beats, trails or is not told apart from paper, from its :func:`vs_paper`."""
    p, n = vp["p_value"], vp["n"]
    if p is None:
        return f"the same settled RMS as paper on every one of the {n} {cases}"
    if p >= ALPHA:
        return f"is not distinguishable from paper at the {ALPHA:g} level (p = {p:.2g}, n = {n})"
    lower = f"lower settled RMS on {vp['win_fraction']:.0%} of the {cases}, p = {p:.2g}, n = {n}"
    return f"**beats** paper ({lower})" if vp["median_difference"] < 0 else f"trails paper ({lower})"


def figure(summary: dict, path: Path) -> Path:
    """Median and max settled RMS per controller (dots on a log axis, the range between them a line: a
    position on it is the value, unlike a bar's length on a log axis), one panel per plant and grid point,
    on one scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels: dict[tuple, list] = {}
    for g in summary["groups"]:
        panels.setdefault((g["plant"], json.dumps(g["grid"])), []).append(g)
    fig, axes = plt.subplots(1, len(panels), figsize=(max(5.0, 0.9 * len(summary["controllers"])) * len(panels), 4.2),
                             squeeze=False, sharey=True, constrained_layout=True)  # fmt: skip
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
