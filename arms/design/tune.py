"""Gains designed for a class of graphs: an Optuna study over a controller's design parameters.

``arms tune SCENARIO --topology random:N --train-seeds A:B --trials K --out DIR`` (or ``--graph
FILE`` for one graph): each trial is a point of the controller's ``tuning_space`` (for the
paper's scheme: ρ_k, the observer bandwidth, τ, ε, σ, Γ, η_1, γ_1; Remark 4), scored by closed
loop runs on every training graph, run as campaign cases (:mod:`arms.campaigns`: a local Dask
cluster by default, a running one with ``--scheduler``), ``parallel`` trials at a time.

Beyond the controller's space, ``--param KEY=LO:HI[:lin]`` searches any scenario key too (e.g.
``network.trigger_threshold``), and ``--no-gains`` searches those keys alone, with the scenario's
gains.

Objectives (all minimised, as log10; :data:`OBJECTIVES`, ``--objectives``, default tracking and
chattering): ``tracking``, the worst (or p95) settled RMS tracking error over the training graphs;
``chattering``, the worst control total variation per second; ``messages``, the worst mean
messages per follower per second (``network.send_fraction``/dt).  Constraints (feasible when
≤ 0): the number of diverged cases, the settled peak applied torque minus ``max_torque``, and
(with ``max_rms``) the tracking score minus ``max_rms``.  A diverged case counts as a settled RMS
between 10⁴ (at once) and 10³ (at the end), by when it diverged (:func:`case_score`).  The trial
chosen is the feasible one of least ``choose`` (one of the objectives; ties: the others in order).

The study is an SQLite file (``DIR/study.db``): rerunning the same command resumes it, keeping
every finished trial; a trial that was running when the command was killed is marked failed
and its parameters are tried again first.  ``--trials K`` is the number of finished trials
wanted in all.  At the end: ``DIR/best.toml`` (a complete scenario; its header records the
command), ``DIR/pareto.png`` and ``DIR/report.md`` (the scenario's own gains against the tuned
ones on the training graphs and on test graphs the study never saw).
"""

from __future__ import annotations

import json
import math
import re
import shlex
import sys
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..campaigns.cases import build_cases
from ..campaigns.engine import make_engine
from ..core.section import Dimension
from ..progress import progress_bar
from ..scenario import ScenarioError, load_scenario
from .analyze import conditions_45

__all__ = ["TuneSpec", "OBJECTIVES", "parse_param", "tune", "evaluate", "score"]

DIVERGED_RMS = 1e3  # the settled RMS a diverged case counts as
STUDY = "tune"


@dataclass(frozen=True)
class Objective:
    """One thing a study minimises: the entry of a trial's score it reads, and how it is said."""

    key: str  # of :func:`score`'s dict
    label: str  # an axis label, "{out}"/"{inp}" the plant's output and input units


OBJECTIVES = {
    "tracking": Objective("tracking", "{how} settled RMS tracking error over the training graphs [{out}]"),
    "chattering": Objective("chattering", "chattering: worst Σ|Δu_d|/T [{inp}/s]"),
    "messages": Objective("messages_per_s", "worst mean messages per follower per second [1/s]"),
    "peak_input": Objective("peak_input", "transient peak |u_d|: worst max_abs_control [{inp}]"),
    "energy": Objective("energy", "control energy: worst mean u_d² [{inp}²]"),
    "settled_chattering": Objective("settled_chattering", "settled chattering: worst Σ|Δu_d|/T, settled [{inp}/s]"),
}
DEFAULT_OBJECTIVES = ("tracking", "chattering")


def tuned_on(path) -> dict | None:
    """The training (and validation) cases a tuned scenario file was chosen on, read from the command its
    header records (``# Tuned by: arms tune ... --topology random:N --train-seeds A:B``); None for a
    file no study made."""
    head = [ln for ln in Path(path).read_text().splitlines() if ln.startswith("#")]
    line = next((ln for ln in head if "Tuned by:" in ln), None)
    if line is None:
        return None
    get = lambda flag: re.search(rf"{flag}[ =](\S+)", line)  # noqa: E731
    topo, train, val = get("--topology"), get("--train-seeds"), get("--val-seeds")
    rng = lambda m: range(*map(int, m.group(1).split(":")))  # noqa: E731
    return {
        "topology": int(topo.group(1).split(":")[1]) if topo else None,
        "train": rng(train) if train else range(0, 8),  # (arms tune's default)
        "validation": rng(val) if val else None,
    }


def parse_param(text: str):
    """``KEY=LO:HI`` (searched on a log scale) or ``KEY=LO:HI:lin``: a :class:`Dimension` over a
    scenario key; ScenarioError for anything else."""
    key, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or not key.strip() or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] not in ("log", "lin")):
        raise ScenarioError(
            f"--param {text!r}: expected KEY=LO:HI or KEY=LO:HI:lin, e.g. network.trigger_threshold=1e-3:0.1"
        )
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ScenarioError(f"--param {text!r}: LO and HI must be numbers") from None
    log = len(parts) == 2 or parts[2] == "log"
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or (log and lo <= 0):
        raise ScenarioError(
            f"--param {text!r}: needs LO < HI" + (" and LO > 0 on a log scale (or :lin)" if log else "")
        )
    return Dimension(key.strip(), lo, hi, log=log, meaning=f"the scenario's {key.strip()}")


@dataclass(frozen=True)
class TuneSpec:
    """What a study is: the scenario, its fixed overrides, the training cases and the scoring."""

    scenario: str
    overrides: tuple[str, ...] = ()
    topology: int | None = 30  # random:N; None with graph
    graph: str | None = None  # one graph file instead of a random class
    train_seeds: range = range(0, 8)
    test_seeds: range = range(1000, 1020)
    plant: str | None = None
    score: str = "worst"  # or p95
    max_torque: float = math.inf  # N·m, settled peak applied torque
    seed: int = 0  # the sampler's
    params: tuple = ()  # Dimensions over scenario keys, searched beside the gains (parse_param)
    gains: bool = True  # search the controller's tuning_space (False: the params alone)
    objectives: tuple[str, ...] = DEFAULT_OBJECTIVES  # names of OBJECTIVES
    max_rms: float = math.inf  # constraint on the tracking score
    choose: str = "tracking"  # the objective the chosen trial is least in
    val_seeds: range | None = None  # validation cases: the chosen trial is chosen on these, among the front
    require_45: bool = False  # constraint: the checkable conditions of (45) hold on every training graph

    def __post_init__(self):
        bad = [o for o in self.objectives if o not in OBJECTIVES]
        if bad or not self.objectives or len(set(self.objectives)) != len(self.objectives):
            raise ScenarioError(f"--objectives {','.join(self.objectives)}: each once, from {', '.join(OBJECTIVES)}")
        if self.choose not in self.objectives:
            raise ScenarioError(f"--choose {self.choose}: must be one of the objectives ({', '.join(self.objectives)})")
        if not self.gains and not self.params:
            raise ScenarioError("--no-gains needs at least one --param: there would be nothing to search")
        names = [d.name for d in self.params]
        if len(set(names)) != len(names):
            raise ScenarioError(f"--param: a key given twice ({', '.join(names)})")
        if not self.max_rms > 0:
            raise ScenarioError(f"--max-rms {self.max_rms}: must be > 0")
        roles = [
            ("--train-seeds", self.train_seeds),
            ("--val-seeds", self.val_seeds),
            ("--test-seeds", self.test_seeds),
        ]
        roles = [(name, r) for name, r in roles if r is not None]
        for i, (a, ra) in enumerate(roles):
            for b, rb in roles[i + 1 :]:
                both = sorted(set(ra) & set(rb))
                if both:
                    few = ", ".join(map(str, both[:5])) + (", ..." if len(both) > 5 else "")
                    raise ScenarioError(
                        f"{b} {rb.start}:{rb.stop} overlaps {a} {ra.start}:{ra.stop} (seeds {few}): train, "
                        "validation and test cases must be apart"
                    )

    def describe(self) -> dict:
        out = {
            "scenario": self.scenario,
            "overrides": list(self.overrides),
            "topology": f"random:{self.topology}" if self.topology else None,
            "graph": self.graph,
            "train_seeds": [self.train_seeds.start, self.train_seeds.stop],
            "plant": self.plant,
            "score": self.score,
            "max_torque": self.max_torque if math.isfinite(self.max_torque) else None,
        }
        # what a study searched and chose by, where it is not the default (older studies stay resumable)
        if self.params:
            out["params"] = [[d.name, d.lo, d.hi, "log" if d.log else "lin"] for d in self.params]
        if not self.gains:
            out["gains"] = False
        if self.objectives != DEFAULT_OBJECTIVES:
            out["objectives"] = list(self.objectives)
        if math.isfinite(self.max_rms):
            out["max_rms"] = self.max_rms
        if self.choose != "tracking":
            out["choose"] = self.choose
        if self.val_seeds is not None:
            out["val_seeds"] = [self.val_seeds.start, self.val_seeds.stop]
        if self.require_45:
            out["require_45"] = True
        return out

    def seeds_said(self) -> str:
        """The seeds of each role, in words (every report states them)."""
        r = lambda x: f"{x.start}:{x.stop}"  # noqa: E731
        val = f", validation {r(self.val_seeds)}" if self.val_seeds is not None else ", no validation seeds"
        return f"train {r(self.train_seeds)}{val}, test {r(self.test_seeds)}"

    def rule(self) -> str:
        """How the chosen trial is chosen, in words (the report states it)."""
        limits = ["no case diverged"]
        if math.isfinite(self.max_torque):
            limits.append(f"settled peak applied torque ≤ {self.max_torque:g}")
        if math.isfinite(self.max_rms):
            limits.append(f"{self.score} settled RMS ≤ {self.max_rms:g}")
        if self.require_45:
            limits.append("the checkable conditions of (45) hold on every graph")
        ties = self.order()[1:]
        rule = f"the trial of least {self.choose} among those where, on the training cases, {', '.join(limits)}" + (
            f" (ties: least {', then '.join(ties)})" if ties else ""
        )
        if self.val_seeds is not None:
            rule = (
                f"among the feasible trials of the Pareto front (up to {FRONT_CANDIDATES}, least {self.choose} "
                f"first), run on the validation seeds {self.val_seeds.start}:{self.val_seeds.stop}: "
                + rule.replace("on the training cases", "on the validation cases")
            )
        return rule

    def order(self) -> list[str]:
        """The objectives in the order the chosen trial is ranked by: ``choose``, then the others (ties)."""
        return [self.choose, *(o for o in self.objectives if o != self.choose)]

    def space(self, kind, order: int, dt: float) -> list:
        """Every Dimension searched: the controller's (with ``gains``), then the params."""
        return [*(kind.tuning_space(order, dt) if self.gains else []), *self.params]

    def sets(self, kind, values: dict, order: int) -> list[str]:
        """The overrides of a point of :meth:`space`."""
        mine = {d.name for d in self.params}
        gains = {k: v for k, v in values.items() if k not in mine}
        out = kind.tuning_sets(gains, order) if self.gains else []
        return [*out, *(f"{d.name}={float(values[d.name])!r}" for d in self.params)]


def _controller(scn):
    kind = scn.controller_kind
    if not hasattr(kind, "tuning_space"):
        raise ScenarioError(f"controller.kind = {scn.controller_ref!r} declares no tuning_space: it cannot be tuned")
    return kind


def _cases(spec: TuneSpec, sets: list[str], seeds: range, tag: str):
    over = [*spec.overrides, *sets]
    if spec.graph is not None:
        over.append(f'graph.file="{Path(spec.graph).resolve()}"')
    _, cases = build_cases(spec.scenario, seeds, over, [spec.topology], [], spec.plant)
    return [replace(c, key=f"{tag}-{c.key}") for c in cases]


def case_score(row: dict, total_steps: int | None = None) -> float:
    """A case's settled RMS; a diverged case counts as 10³·10^(1 − t/T) (10⁴ if it diverged at
    once, 10³ at the end): always worse than any finished case, and better the later it diverged,
    so a study where every point diverges still knows which way is better."""
    if row.get("success"):
        v = float(row["rms_tracking_error_settled"])
        return v if math.isfinite(v) else DIVERGED_RMS
    try:
        frac = min(max(float(row["steps"]) / total_steps, 0.0), 1.0) if total_steps else 0.0
    except (KeyError, TypeError, ValueError):
        frac = 0.0
    return DIVERGED_RMS * 10.0 ** (1.0 - frac)


def score(rows: list[dict], how: str = "worst", total_steps: int | None = None, dt: float | None = None) -> dict:
    """A trial's objectives and constraints from its cases' rows (``dt``: their sample time, for
    the messages per second; without it, or where the network model does not count, inf)."""
    rms = np.array([case_score(r, total_steps) for r in rows], float)
    ok = [r for r in rows if r.get("success")]
    tv = np.array([r["control_total_variation_per_s"] for r in ok], float)
    torque = np.array([r["max_abs_applied_torque_settled"] for r in ok], float)

    def worst_of(key: str) -> float:
        v = np.array([r.get(key, math.nan) for r in ok], float)
        return float(v.max()) if v.size and np.all(np.isfinite(v)) else math.inf

    sent = np.array([r.get("network.send_fraction", math.nan) for r in ok], float)
    rate = sent / dt if dt else np.full(sent.shape, math.nan)
    stat = float(rms.max() if how == "worst" else np.percentile(rms, 95))
    return {
        "tracking": stat,
        "median_rms": float(np.median(rms)),
        "diverged": len(rows) - len(ok),
        "chattering": float(tv.max()) if tv.size else math.inf,
        "peak_torque_settled": float(torque.max()) if torque.size else math.inf,
        "messages_per_s": float(rate.max()) if rate.size and np.all(np.isfinite(rate)) else math.inf,
        "peak_input": worst_of("max_abs_control"),
        "energy": worst_of("control_energy"),
        "settled_chattering": worst_of("control_total_variation_settled_per_s"),
        "cases": len(rows),
    }


def evaluate(spec: TuneSpec, batches: list[tuple[str, list[str], range]], engine) -> dict[str, tuple[dict, list]]:
    """Run each batch (tag, overrides, seeds) as campaign cases; ``{tag: (score, rows)}``."""
    cases, owner = [], {}
    for tag, sets, seeds in batches:
        for c in _cases(spec, sets, seeds, tag):
            cases.append(c)
            owner[c.key] = tag
    rows: dict[str, list] = {tag: [] for tag, _, _ in batches}
    engine.run(cases, lambda r: rows[owner[r["key"]]].append(r))
    total = {c.key: _total_steps(c.raw) for c in cases}
    dt = {c.key: float(c.raw["simulation"]["dt"]) for c in cases}
    return {
        tag: (score(rs, spec.score, total[rs[0]["key"]] if rs else None, dt[rs[0]["key"]] if rs else None), rs)
        for tag, rs in rows.items()
    }


def _total_steps(raw: dict) -> int:
    """The samples of a case's run, from its resolved scenario (its own duration and dt)."""
    sim = raw["simulation"]
    return max(1, round(sim["duration"] / sim["dt"]))


def _objectives(s: dict, names=DEFAULT_OBJECTIVES) -> list[float]:
    return [math.log10(max(min(s[OBJECTIVES[o].key], 1e12), 1e-9)) for o in names]


FRONT_CANDIDATES = 12  # Pareto-front trials a validation run holds to the rule


def _constraints(s: dict, max_torque: float, max_rms: float = math.inf, failing_45: int | None = None) -> dict:
    peak = s["peak_torque_settled"]
    over = (min(peak, 1e12) - max_torque) if math.isfinite(max_torque) else -1.0
    out = {"diverged": float(s["diverged"]), "torque_over_limit": float(over)}
    if math.isfinite(max_rms):  # (a study's constraints are the same for all its trials: its spec names them)
        out["tracking_over_limit"] = float(min(s["tracking"], 1e12) - max_rms)
    if failing_45 is not None:
        out["graphs_failing_45"] = float(failing_45)
    return out


def verdict_45(spec: TuneSpec, sets: list[str], seeds: range) -> dict | None:
    """The checkable conditions of (45) for the gains of ``sets`` on the graphs of ``seeds``: per
    condition, on how many graphs it held for every agent; None for a controller without ρ, τ, Q."""
    cases = _cases(spec, sets, seeds, "c45")
    held = {"rho_bar": 0, "tau_bar_known_part": 0, "Q_bar": 0}
    all_held = 0
    for c in cases:
        scn = c.scenario()
        ctrl = scn.controller
        if not all(hasattr(ctrl, k) for k in ("rho", "tau", "Q_diag")):
            return None
        res = conditions_45(scn.graph(), ctrl.rho, ctrl.tau, ctrl.Q_diag)
        for k in held:
            held[k] += bool(res[k]["held"])
        all_held += all(res[k]["held"] for k in held)
    return {"graphs": len(cases), "held": held, "all_held": all_held}


def open_study(out: Path, spec: TuneSpec, fresh: bool = False):
    """The study in ``out/study.db``, created or resumed; a different command's study is refused."""
    import optuna

    out.mkdir(parents=True, exist_ok=True)
    db = out / "study.db"
    if fresh and db.exists():
        db.unlink()
    storage = optuna.storages.RDBStorage(f"sqlite:///{db}")
    sampler = optuna.samplers.TPESampler(seed=spec.seed, multivariate=True, n_startup_trials=10, constant_liar=True)
    study = optuna.create_study(
        study_name=STUDY,
        storage=storage,
        sampler=sampler,
        directions=["minimize"] * len(spec.objectives),
        load_if_exists=True,
    )
    mine = spec.describe()
    theirs = study.user_attrs.get("spec")
    if theirs is None:
        study.set_user_attr("spec", mine)
    elif theirs != mine:
        raise ScenarioError(
            f"{db} holds a study of another command ({json.dumps(theirs)}); use another --out, or --fresh to start over"
        )
    return study


def _recover(study) -> int:
    """Trials left running by a killed command: failed, and their parameters tried again first."""
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in stale:
        study.tell(t.number, state=TrialState.FAIL)
        if not t.user_attrs.get("retry_of"):
            study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
    return len(stale)


def _suggest(trial, dims) -> dict:
    return {d.name: trial.suggest_float(d.name, d.lo, d.hi, log=d.log) for d in dims}


def tune(
    spec: TuneSpec,
    trials: int,
    out: Path,
    *,
    parallel: int = 2,
    jobs: int = 2,
    scheduler: str | None = None,
    serial: bool = False,
    fresh: bool = False,
    progress: bool = True,
    report: bool = True,
    command: str | None = None,
    engine=None,
) -> dict:
    """Run (or resume) the study to ``trials`` finished trials; write best.toml, pareto.png, report.md."""
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if trials < 1 or parallel < 1:
        raise ScenarioError("--trials and --parallel must be >= 1")
    try:
        base = load_scenario(spec.scenario, list(spec.overrides))
    except ScenarioError as exc:
        if not spec.params:
            raise
        raise ScenarioError(
            f"{exc}; the scenario with its --set overrides is the study's baseline, so it must be valid "
            f"without the searched keys: give them a value with --set"
        ) from None
    kind = _controller(base) if spec.gains else base.controller_kind
    base.check_plant(spec.plant)
    dims = spec.space(kind, base.order, base.simulation.dt)
    _cases(spec, [], spec.train_seeds[:1], "check")  # bad input fails here, before any study
    for d in spec.params:  # a key the scenario does not have, or a range its rules refuse, fails here too
        for v in (d.lo, d.hi):
            load_scenario(spec.scenario, [*spec.overrides, f"{d.name}={v!r}"])
    out = Path(out)
    study = open_study(out, spec, fresh)
    recovered = _recover(study)
    command = command or " ".join(shlex.quote(a) for a in ["arms", *sys.argv[1:]])
    own = engine is None
    done = lambda: len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))  # noqa: E731
    bar = progress_bar(trials, f"tune {base.label}", enabled=progress, delay=0.0, unit="trials")
    bar.update(min(done(), trials))
    t0 = time.perf_counter()
    refused = 0
    try:
        engine = engine or make_engine(jobs, scheduler, serial)
        if "baseline" not in study.user_attrs:  # the scenario's own gains on the training graphs
            (s, _rows) = evaluate(spec, [("baseline", [], spec.train_seeds)], engine)["baseline"]
            study.set_user_attr("baseline", s)
        while done() < trials:
            batch = [study.ask() for _ in range(min(parallel, trials - done()))]
            todo = []
            for tr in batch:
                values = _suggest(tr, dims)
                sets = spec.sets(kind, values, base.order)
                tr.set_user_attr("sets", sets)
                todo.append((f"t{tr.number}", sets, spec.train_seeds))
            try:
                results = evaluate(spec, todo, engine)
            except ScenarioError as exc:  # a point the scenario's rules refuse: a failed trial, said why
                for tr in batch:
                    tr.set_user_attr("error", str(exc))
                    study.tell(tr, state=TrialState.FAIL)
                refused += len(batch)
                if refused > 3 * trials:
                    raise ScenarioError(f"every point tried was refused by the scenario's rules, last: {exc}") from None
                continue
            for tr in batch:
                s, rows = results[f"t{tr.number}"]
                tr.set_user_attr("score", s)
                tr.set_user_attr("per_graph_rms", [r.get("rms_tracking_error_settled") for r in rows])
                v45 = verdict_45(spec, tr.user_attrs["sets"], spec.train_seeds) if spec.require_45 else None
                failing = (v45["graphs"] - v45["all_held"]) if v45 else None
                cons = _constraints(s, spec.max_torque, spec.max_rms, failing)
                tr.set_user_attr("constraints", list(cons.values()))
                tr.set_user_attr("constraint_names", list(cons))
                for name, value in cons.items():
                    tr.set_constraint(name, value)  # feasible when <= 0; the sampler models it
                study.tell(tr, _objectives(s, spec.objectives))
            bar.update(min(done(), trials))
            bar.set_postfix_str(_postfix(study, spec))
        bar.close()
        summary = finish(study, spec, base, kind, out, command, engine, test=report)
    finally:
        bar.close()
        if own and engine is not None:
            engine.close()
    summary["recovered_trials"] = recovered
    summary["run_s"] = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _feasible(study) -> list:
    from optuna.trial import TrialState

    return [
        t
        for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if all(c <= 0 for c in t.user_attrs.get("constraints", [1.0]))
    ]


def best_trial(study, spec: TuneSpec | None = None):
    """The feasible trial of least ``spec.choose`` (default: tracking; ties: the other objectives in
    order, :meth:`TuneSpec.rule`); None if none is feasible."""
    spec = spec or TuneSpec("")
    order = spec.order()
    ok = _feasible(study)
    return min(ok, key=lambda t: tuple(t.user_attrs["score"][OBJECTIVES[o].key] for o in order)) if ok else None


def _postfix(study, spec) -> str:
    b = best_trial(study, spec)
    if b is None:
        return "no feasible trial yet"
    s = b.user_attrs["score"]
    more = f", {s['messages_per_s']:.4g} msg/s" if "messages" in spec.objectives else ""
    return f"chosen: {spec.score} RMS {s['tracking']:.3g}{more}"


def front(study, spec: TuneSpec) -> list:
    """The feasible trials no other feasible trial beats in every objective (on the training cases),
    least ``spec.choose`` first."""
    ok = _feasible(study)
    keys = [OBJECTIVES[o].key for o in spec.objectives]
    vals = [tuple(t.user_attrs["score"][k] for k in keys) for t in ok]
    dominated = lambda a, b: all(x <= y for x, y in zip(b, a, strict=True)) and b != a  # noqa: E731  (b beats a)
    out = [t for t, v in zip(ok, vals, strict=True) if not any(dominated(v, w) for w in vals)]
    c = OBJECTIVES[spec.choose].key
    return sorted(out, key=lambda t: t.user_attrs["score"][c])


def choose_on_validation(study, spec: TuneSpec, engine) -> tuple[object | None, list[dict]]:
    """The chosen trial by the rule applied to the validation cases, among the front's first
    ``FRONT_CANDIDATES``; and each candidate's validation score."""
    cands = front(study, spec)[:FRONT_CANDIDATES]
    if not cands:
        return None, []
    res = evaluate(spec, [(f"v{t.number}", t.user_attrs["sets"], spec.val_seeds) for t in cands], engine)
    table = []
    for t in cands:
        sc = res[f"v{t.number}"][0]
        v45 = verdict_45(spec, t.user_attrs["sets"], spec.val_seeds) if spec.require_45 else None
        cons = _constraints(sc, spec.max_torque, spec.max_rms, (v45["graphs"] - v45["all_held"]) if v45 else None)
        table.append({"trial": t.number, "validation": sc, "feasible": all(v <= 0 for v in cons.values())})
    order = spec.order()
    ok = [row for row in table if row["feasible"]]
    if not ok:
        return None, table
    pick = min(ok, key=lambda row: tuple(row["validation"][OBJECTIVES[o].key] for o in order))
    return next(t for t in cands if t.number == pick["trial"]), table


def finish(study, spec: TuneSpec, base, kind, out: Path, command: str, engine, test: bool = True) -> dict:
    """best.toml, pareto.png, report.md; with validation seeds the choice runs cases on ``engine``, and
    with ``test`` the report's test cases do."""
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    validation = []
    if spec.val_seeds is not None and engine is not None:
        best, validation = choose_on_validation(study, spec, engine)
    else:
        best = best_trial(study, spec)
    summary = {
        "spec": spec.describe(),
        "seeds": spec.seeds_said(),
        "output_unit": base.plant_model.output_unit,
        "trials_complete": len(complete),
        "trials_failed": len(study.get_trials(deepcopy=False, states=(TrialState.FAIL,))),
        "feasible": len(_feasible(study)),
        "front": [t.number for t in front(study, spec)],
        "validation": validation,
        "baseline_train": study.user_attrs.get("baseline"),
        "rule": spec.rule(),
        "best": None,
    }
    pareto_figure(study, out / "pareto.png", spec, unit=base.plant_model.output_unit,
                  input_unit=base.plant_model.input_unit, chosen=best)  # fmt: skip
    if best is None:
        (out / "report.md").write_text(
            f"# arms tune\n\n`{command}`\n\nSeeds: {spec.seeds_said()}.\n\nNo feasible trial in {len(complete)}"
            + (" on the validation cases" if validation else "")
            + ".\n"
        )
        return summary
    sets = best.user_attrs["sets"]
    scn = load_scenario(spec.scenario, [*spec.overrides, *sets])
    header = (
        f"Tuned by: {command}\n"
        f"Trial {best.number} of {len(complete)}: {spec.score} settled RMS {best.user_attrs['score']['tracking']:.4g} "
        f"on {len(spec.train_seeds)} training graphs ({spec.describe()['topology'] or spec.graph}, seeds "
        f"{spec.train_seeds.start}:{spec.train_seeds.stop}); seeds {spec.seeds_said()}; chosen as {spec.rule()}; "
        f"overrides: {' '.join(sets)}"
    )
    (out / "best.toml").write_text(scn.to_toml(header=header))
    summary["best"] = {"trial": best.number, "params": best.params, "sets": sets, "train": best.user_attrs["score"]}
    if validation:
        summary["best"]["validation"] = next(r["validation"] for r in validation if r["trial"] == best.number)
    summary["verdict_45"] = {"train": verdict_45(spec, sets, spec.train_seeds)}
    if engine is not None and test:
        res = evaluate(
            spec,
            [("baseline_test", [], spec.test_seeds), ("best_test", sets, spec.test_seeds)],
            engine,
        )
        summary["baseline_test"], summary["best"]["test"] = res["baseline_test"][0], res["best_test"][0]
        summary["verdict_45"]["test"] = verdict_45(spec, sets, spec.test_seeds)
    summary["importance"] = importances(study)
    write_report(summary, out / "report.md", command, spec, base.plant_model.input_unit)
    return summary


def importances(study) -> dict[str, float] | None:
    """How much each parameter matters to reaching a low tracking score over the finished trials
    (Optuna's PED-ANOVA, which needs no extra package); None with too few trials."""
    import optuna

    ok = [t for t in study.trials if t.state.name == "COMPLETE"]
    if len(ok) < 8:
        return None

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "computes the importances to achieve low target": wanted
            imp = optuna.importance.get_param_importances(
                study, target=lambda t: t.values[0], evaluator=optuna.importance.PedAnovaImportanceEvaluator()
            )
    except (ValueError, RuntimeError, ImportError):
        return None
    return {k: float(v) for k, v in imp.items()}


def pareto_figure(study, path: Path, spec: TuneSpec, unit: str = "", input_unit: str = "", chosen=None) -> Path | None:
    """Tracking against the study's next objective (chattering by default; messages per second if
    it is one) for every finished trial, coloured by the settled peak input (``unit``,
    ``input_unit``: the plant's output and input units, e.g. "rad" and "N·m"); the chosen trial
    ringed."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not trials:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    other = next((o for o in spec.objectives if o != "tracking"), "chattering")
    ykey = OBJECTIVES[other].key
    x = np.array([t.user_attrs["score"]["tracking"] for t in trials])
    y = np.array([t.user_attrs["score"].get(ykey, math.inf) for t in trials])
    c = np.array([t.user_attrs["score"]["peak_torque_settled"] for t in trials])
    feas = np.array([all(v <= 0 for v in t.user_attrs["constraints"]) for t in trials])
    fig, ax = plt.subplots(figsize=(9.5, 4.5), constrained_layout=True)
    cf = np.where(np.isfinite(c), c, np.nan)
    from matplotlib.colors import LogNorm

    vals = cf[feas][np.isfinite(cf[feas]) & (cf[feas] > 0)]
    norm = LogNorm(vals.min(), vals.max()) if vals.size and vals.max() > vals.min() else None
    sc = ax.scatter(x[feas], y[feas], c=cf[feas], cmap="viridis", norm=norm, s=28, label="feasible trials")
    ax.scatter(
        x[~feas],
        np.minimum(y[~feas], 1e12),
        marker="x",
        color="0.6",
        s=20,
        label="infeasible (diverged, torque or RMS limit)",
    )
    order = np.argsort(x[feas])
    front, best_y = [], np.inf
    for i in order:
        if y[feas][i] < best_y:
            front.append(i)
            best_y = y[feas][i]
    if front:
        ax.plot(x[feas][front], y[feas][front], "-", color="C3", lw=1.2, label="Pareto front")
    b = study.user_attrs.get("baseline")
    if b and ykey in b:
        ax.scatter(
            [b["tracking"]], [min(b[ykey], 1e12)], marker="*", s=160, color="C1", label="scenario's own settings"
        )
    chosen = chosen if chosen is not None else best_trial(study, spec)
    if chosen is not None:
        cs = chosen.user_attrs["score"]
        ax.scatter([cs["tracking"]], [cs[ykey]], s=140, facecolors="none", edgecolors="C3", lw=1.6,
                   label=f"chosen: least {spec.choose}")  # fmt: skip
    if math.isfinite(spec.max_rms):
        ax.axvline(spec.max_rms, color="0.4", ls="--", lw=1.0, label=f"max RMS {spec.max_rms:g}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    uu = input_unit
    fill = {"how": spec.score, "out": unit or "-", "inp": uu or "1"}
    ax.set_xlabel(OBJECTIVES["tracking"].label.format(**fill))
    ax.set_ylabel(OBJECTIVES[other].label.format(**fill))
    if feas.any():
        fig.colorbar(sc, ax=ax, label="settled peak applied input" + (f" [{uu}]" if uu else ""))
    fig.legend(*ax.get_legend_handles_labels(), fontsize=8, loc="outside right upper")  # beside the colorbar, if any
    ax.set_title(f"arms tune: {len(trials)} trials", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _verdict_lines(v: dict | None) -> list[str]:
    if not v or not v.get("train"):
        return []
    out = []
    for role, r in v.items():
        if r:
            h = r["held"]
            out.append(
                f"(45) of the chosen gains on the {r['graphs']} {role} graphs: ρ̄ > 0 on {h['rho_bar']}, "
                f"2/τ − max(d+b, 1) > 0 on {h['tau_bar_known_part']}, Q̄ > 0 on {h['Q_bar']}; all three on "
                f"{r['all_held']}."
            )
    return out


def _validation_lines(summary: dict) -> list[str]:
    rows = summary.get("validation") or []
    if not rows:
        return []
    out = ["", "Validation of the front's candidates (trial: score RMS on the validation cases, feasible):", ""]
    out += [
        f"- trial {r['trial']}: {r['validation']['tracking']:.4g}, {'yes' if r['feasible'] else 'no'}" for r in rows
    ]
    return out


def write_report(summary: dict, path: Path, command: str, spec: TuneSpec, input_unit: str = "") -> None:
    per_s = f"{input_unit}/s" if input_unit else "1/s"  # Σ|Δu_d| per second, in u_d's unit per second
    extra = [o for o in spec.objectives if o not in ("tracking", "chattering")]
    heads = {
        "messages": "messages per follower per s (worst)",
        "peak_input": "peak |u_d| (worst)",
        "energy": "control energy (worst)",
        "settled_chattering": f"settled chattering [{per_s}] (worst)",
    }

    def row(name, s):
        if not s:
            return f"| {name} | - | - | - | - | - |" + " - |" * len(extra)
        return (
            f"| {name} | {s['diverged']} / {s['cases']} | {s['tracking']:.4g} | {s['median_rms']:.4g} | "
            f"{s['peak_torque_settled']:.4g} | {s['chattering']:.4g} |"
            + "".join(f" {s.get(OBJECTIVES[o].key, math.inf):.4g} |" for o in extra)
        )

    b = summary["best"]
    lines = [
        "# arms tune report",
        "",
        f"Command: `{command}`",
        "",
        f"{summary['trials_complete']} finished trials ({summary['feasible']} feasible), chosen: trial {b['trial']}.",
        f"Score: the {spec.score} settled RMS tracking error; a diverged case counts as 10^3 to 10^4 "
        "(later is better).",
        f"Objectives: {', '.join(spec.objectives)}. Chosen: {spec.rule()}.",
        f"Seeds: {spec.seeds_said()} (the test cases are run once, for this report).",
        *_verdict_lines(summary.get("verdict_45")),
        *_validation_lines(summary),
        "",
        f"| settings, graphs | diverged | score RMS | median RMS | settled peak torque | chattering [{per_s}] |"
        + "".join(f" {heads[o]} |" for o in extra),
        "|---|---|---|---|---|---|" + "---|" * len(extra),
        row(
            f"scenario's own, training seeds {spec.train_seeds.start}:{spec.train_seeds.stop}",
            summary["baseline_train"],
        ),
        row("tuned, training seeds", b["train"]),
        row(f"scenario's own, test seeds {spec.test_seeds.start}:{spec.test_seeds.stop}", summary.get("baseline_test")),
        row("tuned, test seeds", b.get("test")),
        "",
        "Tuned parameters:",
        "",
        *[f"- `{s}`" for s in b["sets"]],
        "",
        *(
            ["What matters to a low tracking score over the trials, per parameter (PED-ANOVA):", ""]
            + [f"- {k}: {v:.2f}" for k, v in summary["importance"].items()]
            + [""]
            if summary.get("importance")
            else []
        ),
        "![Pareto](pareto.png)",
        "",
    ]
    path.write_text("\n".join(lines))
