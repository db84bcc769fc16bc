"""What a graph and a set of gains mean for the scheme, before any run (``arms analyze``).

:func:`analyze` returns plain data (the JSON of ``arms analyze --json``):

- the graph: N, each follower's depth (hops from the leader, by breadth-first search), its
  in-degree |N_i|, d_i + b_i, the spectrum of H = L + B (min Re λ, σ_min, ‖H⁻¹‖₂: the
  tracking error is H⁻¹ times the consensus error, y − 1·y0 = H⁻¹ z_1, so ‖H⁻¹‖ is the factor
  between the two), Assumption 3;
- the observer: the poles of A − l·cᵀ (12);
- the conditions of (45) that involve no unknown bound, per agent, each held or not:
  ρ̄_{i,k} = 2ρ_{i,k} − max{d_i + b_i, 1} > 0; the part of τ̄_{i,k} without M_{i,k}²/ς,
  2/τ_{i,k} − max{d_i + b_i, 1} > 0 (necessary, not sufficient); and
  Q̄_i = Q_i − ½(2 + d_i + b_i + Σ_j k_j)·I_n > 0 with k_j = Σ_{l∈N_j} a_jl² (20)
  (the reading of the printed (45) written down in docs/design.md);
- the followers' digraph's r- and (r, s)-robustness and the largest F a W-MSR filter tolerates
  on it, with the leader's part (:mod:`arms.design.robustness`);
- a measured risk: where the graph's quantities fall among random graphs of the same size
  (percentiles over ``REFERENCE_GRAPHS`` draws of ``--topology random:N``), and, where the
  project's shipped reference campaign (``assets/campaigns/random_graphs.csv``, made by
  ``scripts/reference_campaign.py``) has graphs of this size, what happened with the paper's
  gains to the graphs nearest to this one in (log ‖H⁻¹‖, log min Re λ(H)), the two quantities
  that predict the settled error best (docs/design.md).
"""

from __future__ import annotations

import csv
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import shortest_path

from controllers.graph import Graph
from controllers.observer import observer_matrix

from ..campaigns.cases import random_topology
from ..paths import asset_dir
from ..scenario import load_scenario
from .robustness import robustness

__all__ = ["graph_quantities", "conditions_45", "analyze", "risk", "REFERENCE_GRAPHS", "reference_campaign"]

REFERENCE_GRAPHS = 200  # random graphs of the same size the percentiles are taken over (fewer for N > 200)
NEAREST = 15  # graphs of the shipped campaign nearest to the analysed one


def depth_from_leader(g: Graph) -> np.ndarray:
    """Hops from the leader to each follower (inf where unreachable), by breadth-first search."""

    n = g.n_agents
    aug = np.zeros((n + 1, n + 1))
    aug[0, 1:] = g.pinning > 0  # leader -> i
    aug[1:, 1:] = (g.adjacency > 0).T  # j -> i when a_ij > 0
    return shortest_path(aug, directed=True, unweighted=True, indices=0)[1:]


def graph_quantities(g: Graph) -> dict:
    """The graph's numbers that matter to the scheme (see the module docstring)."""
    H = g.H
    eig = np.linalg.eigvals(H)
    sv = np.linalg.svd(H, compute_uv=False)
    depth = depth_from_leader(g)
    dpb = g.degree + g.pinning
    reachable = bool(np.all(np.isfinite(depth)))
    return {
        "n_agents": g.n_agents,
        "name": g.name,
        "depth": [int(d) if np.isfinite(d) else None for d in depth],
        "max_depth": int(depth.max()) if reachable else None,
        "in_degree": [int(k) for k in (g.adjacency > 0).sum(axis=1)],
        "pinned": [int(i) + 1 for i in np.flatnonzero(g.pinning > 0)],
        "d_plus_b": dpb.tolist(),
        "max_d_plus_b": float(dpb.max()),
        "H_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "H_min_real_part": float(eig.real.min()),
        "H_sigma_min": float(sv.min()),
        "H_inverse_norm": float(1.0 / sv.min()) if sv.min() > 0 else float("inf"),
        "assumption3": {"held": reachable, "unreachable": g.unreachable()},
    }


def conditions_45(g: Graph, rho, tau, Q_diag) -> dict:  # (45)
    """The checkable conditions of (45), per agent (lists over agents, 1-based in the messages).

    ``rho``: ρ_{·,k}, k = 1..n (the same for every agent, or an (N, n) array); ``tau``: τ_{·,k},
    k = 1..n−1; ``Q_diag``: the diagonal of Q_i.
    """
    n_ag = g.n_agents
    dpb = g.degree + g.pinning
    m = np.maximum(dpb, 1.0)
    rho = np.atleast_2d(np.asarray(rho, float))
    rho = np.broadcast_to(rho, (n_ag, rho.shape[-1]))
    rho_bar = 2.0 * rho - m[:, None]
    tau = np.atleast_2d(np.asarray(tau, float))
    tau = np.broadcast_to(tau, (n_ag, tau.shape[-1])) if tau.size else np.zeros((n_ag, 0))
    tau_part = 2.0 / tau - m[:, None] if tau.size else np.zeros((n_ag, 0))
    k = (g.adjacency**2).sum(axis=1)  # k_j of (20)
    shift = 0.5 * (2.0 + dpb + k.sum())
    q_min = float(np.min(Q_diag))
    q_bar = q_min - shift  # λ_min(Q̄_i) for a diagonal Q_i
    return {
        "rho_bar": {
            "rule": "ρ̄_{i,k} = 2ρ_{i,k} − max{d_i + b_i, 1} > 0",
            "values": rho_bar.tolist(),
            "held": bool(np.all(rho_bar > 0)),
            "failing_agents": [int(i) + 1 for i in np.flatnonzero(np.any(rho_bar <= 0, axis=1))],
        },
        "tau_bar_known_part": {
            "rule": "2/τ_{i,k} − max{d_i + b_i, 1} > 0 (necessary: τ̄_{i,k} also subtracts M_{i,k}²/ς, unknown)",
            "values": tau_part.tolist(),
            "held": bool(np.all(tau_part > 0)),
            "failing_agents": [int(i) + 1 for i in np.flatnonzero(np.any(tau_part <= 0, axis=1))],
        },
        "Q_bar": {
            "rule": "λ_min(Q̄_i) = λ_min(Q_i) − (2 + d_i + b_i + Σ_j k_j)/2 > 0, k_j = Σ_l a_jl²",
            "values": q_bar.tolist(),
            "held": bool(np.all(q_bar > 0)),
            "failing_agents": [int(i) + 1 for i in np.flatnonzero(q_bar <= 0)],
            "smallest_Q_that_holds": float(shift.max()),
        },
        "not_checkable": "τ̄_{i,k} needs M_{i,k} (a bound on the compact set of the proof), unknown before a run",
    }


def reference_campaign() -> Path:
    return asset_dir() / "campaigns" / "random_graphs.csv"


@lru_cache(maxsize=1)
def _reference_rows() -> tuple[dict, ...]:
    p = reference_campaign()
    if not p.is_file():
        return ()
    with p.open(newline="") as fh:
        return tuple(csv.DictReader(fh))


def _percentile_of(x: float, sample: np.ndarray) -> float:
    """Percent of ``sample`` at or below ``x`` (ties count half)."""
    sample = np.asarray(sample, float)
    return float(100.0 * (np.mean(sample < x) + 0.5 * np.mean(sample == x)))


@lru_cache(maxsize=8)
def _random_class(n: int, count: int) -> dict[str, np.ndarray]:
    rows = [graph_quantities(random_topology(n, s)) for s in range(count)]
    return {k: np.array([r[k] for r in rows], float) for k in KEYS}


KEYS = ("H_min_real_part", "H_inverse_norm", "max_d_plus_b", "max_depth")


REFERENCE_SCENARIOS = {"numerical_mas": "example1", "robot_arm": "example2"}  # what the campaign ran, per model


def own_gains(scn) -> bool:
    """Whether ``scn`` runs the gains the shipped reference campaign ran (its model's example, the
    paper's): the controller table and the hysteresis inverse alike."""
    ref = REFERENCE_SCENARIOS.get(scn.plant.model)
    if ref is None:
        return False
    base = load_scenario(ref)
    return scn.controller_ref == base.controller_ref and scn.controller == base.controller


def risk(q: dict, model: str, paper_gains: bool = True) -> dict:
    """Where a graph (its :func:`graph_quantities`) falls among random graphs of its size, and, for the
    paper's gains (``paper_gains``), what they did on the nearest graphs of the shipped campaign."""
    n = q["n_agents"]
    count = REFERENCE_GRAPHS if n <= 200 else 20
    cls = _random_class(n, count)
    out = {
        "class": f"--topology random:{n} (seeds 0..{count - 1})",
        "percentiles": {k: _percentile_of(q[k] if q[k] is not None else np.inf, cls[k]) for k in KEYS},
        "note": "percent of random graphs of the same size at or below this graph "
        "(larger ‖H⁻¹‖, d+b, depth are harder)",
    }
    if not paper_gains:
        out["outcome"] = None
        out["outcome_note"] = (
            "the shipped reference campaign ran the paper's gains; this scenario's differ and no campaign of "
            "its own gains is shipped: no measured outcome (run `arms sweep SCENARIO --topology random:N`)"
        )
        return out
    rows = [r for r in _reference_rows() if int(r["n_agents"]) == n and r["model"] == model]
    if not rows:
        out["outcome"] = None
        out["outcome_note"] = f"the shipped reference campaign has no {model} graphs of {n} followers"
        return out
    xy = np.array([[np.log(float(r["H_inverse_norm"])), np.log(float(r["H_min_real_part"]))] for r in rows])
    scale = xy.std(axis=0)
    scale[scale == 0] = 1.0
    me = np.array([np.log(q["H_inverse_norm"]), np.log(max(q["H_min_real_part"], 1e-12))])
    dist = np.hypot(*((xy - me) / scale).T)
    near = [rows[i] for i in np.argsort(dist)[:NEAREST]]
    ok = [r for r in near if r["success"] == "True"]
    rms = np.array([float(r["rms_tracking_error_settled"]) for r in ok])
    out["outcome"] = {
        "nearest_graphs": len(near),
        "of": len(rows),
        "diverged": len(near) - len(ok),
        "median_settled_rms": float(np.median(rms)) if rms.size else None,
        "max_settled_rms": float(rms.max()) if rms.size else None,
        "gains": "the paper's",
        "source": str(reference_campaign().name),
    }
    return out


def analyze(scn, *, with_risk: bool = True) -> dict:
    """The analysis of a scenario's graph and gains (``arms analyze``)."""
    g = scn.graph()
    out = {"scenario": scn.label, "plant_model": scn.plant.model, "order": scn.order, "graph": graph_quantities(g)}
    rb = robustness(g.adjacency, g.pinning)
    out["r_robustness"] = rb["r_robustness"]  # of the followers' digraph (the leader left out)
    out["robustness"] = rb
    c = scn.controller
    if all(hasattr(c, k) for k in ("l_gain", "rho", "tau", "Q_diag")):
        eig = np.linalg.eigvals(observer_matrix(np.asarray(c.l_gain, float)))
        out["observer"] = {
            "l_gain": list(c.l_gain),
            "poles": [[float(e.real), float(e.imag)] for e in eig],
            "hurwitz": bool(np.all(eig.real < 0)),
            "slowest_real_part": float(eig.real.max()),
        }
        out["conditions_45"] = conditions_45(g, c.rho, c.tau, c.Q_diag)
    else:
        out["observer"] = None
        out["conditions_45"] = None
    if with_risk:
        out["risk"] = risk(out["graph"], scn.plant.model, paper_gains=own_gains(scn))
    return out


def table(report: dict) -> str:
    """The report as lines of text for the terminal."""
    q = report["graph"]
    lines = [f"{report['scenario']}: graph {q['name'] or '(inline)'}, N = {q['n_agents']}, order n = {report['order']}"]

    def row(name, value, held=None):
        mark = "" if held is None else ("  held" if held else "  NOT held")
        lines.append(f"  {name:<34} {value}{mark}")

    a3 = q["assumption3"]
    row("Assumption 3 (spanning tree)", "" if a3["held"] else f"unreachable {a3['unreachable']}", a3["held"])
    row("depth from the leader (max)", q["max_depth"])
    row("in-degree |N_i| (max)", max(q["in_degree"]))
    row("d_i + b_i (max)", f"{q['max_d_plus_b']:.4g}")
    row("min Re λ(H)", f"{q['H_min_real_part']:.4g}")
    row("σ_min(H)", f"{q['H_sigma_min']:.4g}")
    row("‖H⁻¹‖₂", f"{q['H_inverse_norm']:.4g}")
    rb = report.get("robustness")
    if rb:
        r = rb["r_robustness"] if rb["r_exact"] else f"between {rb['r_bounds'][0]} and {rb['r_bounds'][1]}"
        rs = f", (r, s) = ({rb['rs_robustness'][0]}, {rb['rs_robustness'][1]})" if rb["rs_robustness"] else ""
        row("r-robustness (followers)", f"{r}{rs}")
        loc = "" if rb["max_f_local"] is None else f", F-local {rb['max_f_local']}"
        row("W-MSR tolerates", f"F-total {rb['max_f_total']}{loc}; leader trusted, pins {rb['leader']['pinned']}")
    ob = report.get("observer")
    if ob:
        poles = ", ".join(f"{re:.3g}{im:+.3g}j" if im else f"{re:.3g}" for re, im in ob["poles"])
        row("observer poles of A − l·cᵀ", poles, ob["hurwitz"])
    c45 = report.get("conditions_45")
    if c45:
        for key, label in (
            ("rho_bar", "(45) ρ̄_{i,k} > 0"),
            ("tau_bar_known_part", "(45) 2/τ − max{d+b,1} > 0"),
            ("Q_bar", "(45) Q̄_i > 0"),
        ):
            c = c45[key]
            v = np.asarray(c["values"], float)
            worst = f"min {v.min():.4g}" if v.size else "-"
            if not c["held"]:
                bad = c["failing_agents"]
                worst += f" (agents {', '.join(map(str, bad[:8]))}{' ...' if len(bad) > 8 else ''})"
            row(label, worst, c["held"])
        lines.append(
            f"  {'':<34} Q̄_i > 0 needs Q_i ≥ {c45['Q_bar']['smallest_Q_that_holds']:.4g}·I; τ̄ needs M_i,k (unknown)"
        )
    rk = report.get("risk")
    if rk:
        p = rk["percentiles"]
        lines.append(f"  risk among {rk['class']}: percentile of this graph")
        for k, label in (
            ("H_inverse_norm", "‖H⁻¹‖₂"),
            ("max_d_plus_b", "max d_i + b_i"),
            ("max_depth", "max depth"),
            ("H_min_real_part", "min Re λ(H)"),
        ):
            lines.append(f"    {label:<32} {p[k]:.0f} %")
        o = rk.get("outcome")
        if o:
            med = "-" if o["median_settled_rms"] is None else f"{o['median_settled_rms']:.3g}"
            mx = "-" if o["max_settled_rms"] is None else f"{o['max_settled_rms']:.3g}"
            lines.append(
                f"    the {o['nearest_graphs']} nearest of {o['of']} shipped random graphs, paper's gains: "
                f"{o['diverged']} diverged, settled RMS median {med}, max {mx}"
            )
        else:
            lines.append(f"    {rk['outcome_note']}")
    return "\n".join(lines)
