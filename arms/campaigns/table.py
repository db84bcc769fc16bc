"""A campaign's table on disk: one CSV row per finished case, appended and flushed as it finishes.

The CSV is what resumes a campaign: a case whose key is in it is done.  At the end a Parquet copy
is written from it (pyarrow), and ``summary.json`` and ``summary.png`` summarise it per grid point
and topology: median settled error with a bootstrap 95 % confidence interval over the seeds, p90,
max, failures.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from arms.core.errors import ScenarioError

__all__ = ["Table", "METRIC_COLUMNS", "NETWORK_COLUMNS", "summarise", "summary_figure"]

METRIC_COLUMNS = (
    "rms_tracking_error_settled",
    "max_abs_tracking_error_settled",
    "rms_tracking_error_total",
    "max_observer_error_settled",
    "rms_tracking_error_settled_normal",
    "max_abs_control",
    "max_abs_torque",
    "max_abs_torque_settled",
    "max_abs_applied_torque_settled",
    "control_total_variation_per_s",
    "control_total_variation_settled_per_s",
    "control_energy",
    "hysteresis_inverse_max_error",
    "max_abs_state",
    "max_W_norm",
    "steps",
    "wall_time_s",
)
# metrics.json's network object (None where the model does not say): what was delivered, and the lag floor
NETWORK_COLUMNS = (
    "network.delivered_fraction", "network.lag_floor_rms", "network.excess_over_floor", "network.send_fraction",
    "network.inter_event_median_s",
)  # fmt: skip
BASE_COLUMNS = ("key", "seed", "topology", "n_agents", "plant", "controller")
TAIL_COLUMNS = (
    "success", "criteria_met", "message", "lemma2_min_real_part", *METRIC_COLUMNS, *NETWORK_COLUMNS, "case_wall_s",
    "worker",
)  # fmt: skip


class Table:
    """``OUT/sweep.csv`` (or ``name``): rows appended and flushed one by one; ``done`` the keys already in it."""

    def __init__(self, out: Path, grid_keys: list[str], *, fresh: bool = False, name: str = "sweep.csv"):
        self.path = Path(out) / name
        self.columns = [*BASE_COLUMNS, *(f"grid:{k}" for k in grid_keys), *TAIL_COLUMNS]
        self.done: set[str] = set()
        if fresh and self.path.exists():
            self.path.unlink()
        if self.path.exists():
            with open(self.path, newline="") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames != self.columns:
                    raise ScenarioError(
                        f"{self.path} holds a campaign with other columns (another --grid?): use --fresh "
                        "or another --out"
                    )
                self.done = {r["key"] for r in reader if r.get("key")}
            self._fh = open(self.path, "a", newline="")  # noqa: SIM115 - kept open for appends
            self._w = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "w", newline="")  # noqa: SIM115
            self._w = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
            self._w.writeheader()
            self._fh.flush()

    def append(self, row: dict) -> None:
        """Write one finished case and flush it to the file at once (nothing finished is lost)."""
        grid = row.pop("grid", {})
        for k, v in grid.items():
            row[f"grid:{k}"] = json.dumps(v)
        self._w.writerow(row)
        self._fh.flush()
        self.done.add(row["key"])

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def rows(self) -> list[dict]:
        with open(self.path, newline="") as fh:
            return list(csv.DictReader(fh))

    def rewrite(self, rows: list[dict]) -> None:
        """Replace the file by ``rows`` (the campaign's order), atomically: what was on disk stays whole
        until the new file is complete."""
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.path)

    def write_parquet(self) -> Path | None:
        """A Parquet copy of the CSV (pyarrow comes with rerun-sdk)."""
        try:
            import pyarrow.csv as pacsv
            import pyarrow.parquet as pq
        except ImportError:  # pragma: no cover - pyarrow is a dependency of rerun-sdk
            return None
        out = self.path.with_suffix(".parquet")
        convert = pacsv.ConvertOptions(column_types={"message": "string", "key": "string", "worker": "string"})
        pq.write_table(pacsv.read_csv(self.path, convert_options=convert), out)
        return out


def _f(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _ok(r: dict) -> bool:
    return str(r.get("success")) == "True"


def _met(r: dict) -> bool:
    """The case met its scenario's validation criteria (``arms validate``'s), beyond not diverging."""
    return str(r.get("criteria_met")) == "True"


def _group_key(r: dict, grid_cols: list[str]) -> tuple:
    return (r["topology"], *(r[c] for c in grid_cols))


def _median_ci(x: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """Median and its bootstrap 95 % confidence interval (scipy.stats.bootstrap, percentile); with fewer
    than 3 values there is no interval to speak of: NaN."""
    if x.size == 0:
        return (float("nan"),) * 3
    med = float(np.median(x))
    if x.size < 3:
        return med, float("nan"), float("nan")
    if np.ptp(x) == 0:
        return med, med, med
    from scipy.stats import bootstrap

    ci = bootstrap(
        (x,),
        np.median,
        n_resamples=2000,
        confidence_level=0.95,
        method="percentile",
        random_state=np.random.default_rng(seed),
    ).confidence_interval
    return med, float(ci.low), float(ci.high)


def summarise(rows: list[dict], grid_cols: list[str]) -> dict:
    """Counts and settled-error quantiles, overall and per (topology, grid point)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group_key(r, grid_cols), []).append(r)

    def stats(rs: list[dict]) -> dict:
        ok = [r for r in rs if _ok(r)]
        e = np.array([_f(r["rms_tracking_error_settled"]) for r in ok])
        e = e[np.isfinite(e)]
        med, lo, hi = _median_ci(e)
        return {
            "cases": len(rs),
            "succeeded": len(ok),  # did not diverge
            "criteria_met": sum(1 for r in rs if _met(r)),  # and met the scenario's [validate] criteria
            "failed": len(rs) - len(ok),
            "rms_tracking_error_settled": {
                "median": med,
                "median_ci95": [lo, hi],
                "p90": float(np.percentile(e, 90)) if e.size else float("nan"),
                "max": float(e.max()) if e.size else float("nan"),
                "min": float(e.min()) if e.size else float("nan"),
            },
            "max_abs_torque_settled_max": max((_f(r["max_abs_torque_settled"]) for r in ok), default=float("nan")),
            "failures": [
                {
                    "seed": int(r["seed"]),
                    "topology": r["topology"],
                    "grid": {c[len("grid:") :]: json.loads(r[c]) for c in grid_cols if r.get(c, "") != ""},
                    "message": r["message"],
                }
                for r in rs
                if not _ok(r)
            ][:20],
        }

    out = stats(rows)
    out["groups"] = [
        {
            "topology": k[0],
            "grid": {c[len("grid:") :]: json.loads(v) for c, v in zip(grid_cols, k[1:], strict=True)},
            **stats(rs),
        }
        for k, rs in sorted(groups.items())
    ]
    walls = np.array([_f(r.get("case_wall_s")) for r in rows])
    out["case_wall_s_total"] = float(np.nansum(walls)) if walls.size else 0.0
    return out


def summary_figure(summary: dict, rows: list[dict], grid_cols: list[str], path: Path, title: str) -> Path:
    """Distribution of the settled error per group (log scale), failures marked above the axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = summary["groups"]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(groups) + 3), 4.8))
    data, labels = [], []
    for g in groups:
        key = (g["topology"], *(json.dumps(g["grid"][c[len("grid:") :]]) for c in grid_cols))
        rs = [r for r in rows if _group_key(r, grid_cols) == key]
        e = np.array([_f(r["rms_tracking_error_settled"]) for r in rs if _ok(r)])
        data.append(e[np.isfinite(e) & (e > 0)])
        grid_text = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in g["grid"].items())
        labels.append("\n".join(x for x in (g["topology"], grid_text, f"{g['failed']} failed") if x))
    pos = np.arange(1, len(groups) + 1)
    nonempty = [i for i, d in enumerate(data) if d.size]
    if nonempty:
        ax.boxplot([data[i] for i in nonempty], positions=pos[nonempty], widths=0.5, showfliers=False)
        rng = np.random.default_rng(0)
        for i in nonempty:
            ax.plot(pos[i] + rng.uniform(-0.15, 0.15, data[i].size), data[i], ".", ms=3, alpha=0.5, color="C0")
    ax.set_yscale("log")
    top = ax.get_ylim()[1] if nonempty else 1.0
    for i, g in enumerate(groups):
        if g["failed"]:
            ax.plot([pos[i]], [top], "x", color="red", ms=9, clip_on=False)
            ax.annotate(
                f"{g['failed']} failed",
                (pos[i], top),
                textcoords="offset points",
                xytext=(6, -4),
                color="red",
                fontsize=8,
            )
    ax.set_xticks(pos, labels, fontsize=7)
    unit = summary.get("output_unit") or ""
    ax.set_ylabel("RMS tracking error, settled window, worst agent" + (f" [{unit}]" if unit else ""))
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
