"""The command line, a thin layer over the Python API (:mod:`arms.api`).

Exit status: 0 completed; 1 a validation criterion failed (for ``sweep``: a case failed); 2 bad
input (one line on standard error naming what is wrong); 3 the run diverged (outputs up to
then are still written); 130 interrupted (Ctrl-C or SIGTERM; outputs up to then are written).
``metrics.json``'s ``status`` says the same: ``completed``, ``failed_validation``, ``diverged``,
``interrupted``.
"""

from __future__ import annotations

import time

STARTED = time.perf_counter()  # the command's clock (command_wall_time_s) starts when it is imported

import argparse
import json
import math
import os
import sys
from pathlib import Path

from arms.core.errors import ScenarioError
from arms.core.registry import RegistryError

from . import __version__
from .api import compare, finish_command, load, run, validate, viewer_url
from .campaigns import parse_grid, parse_seeds, parse_topology, sweep
from .campaigns.league import league
from .deploy import EXIT_DEPLOY, DeployError, DeploySettings, deploy, replay_report
from .design.analyze import analyze, table
from .design.tune import TuneSpec, parse_param, tune
from .outputs import OutputError, OutputProcess
from .processes import ViewerError, install_signal_handlers, scope, stop_all
from .simulate import RunInterrupted

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
LOCALHOST = "127.0.0.1"
DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2
        self.exit(EXIT_USAGE, f"arms: error: {message}\n")


def _set_arg(p, help: str) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help)


def _cases_args(p, seeds: dict) -> None:
    """The cases of a campaign: scenario × seeds × topologies × grid, with fixed overrides."""
    p.add_argument("scenario", help="bundled name or path to a TOML file")
    p.add_argument("--seeds", **seeds)
    _set_arg(p, "fixed override for every case (repeatable)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=[V1, V2, ...]",
        help="values of a key to sweep, a TOML array (repeatable: cartesian product)",
    )
    p.add_argument(
        "--topology",
        action="append",
        default=None,
        metavar="random:N",
        help="a random digraph of N followers per seed (repeatable); default the scenario's graph",
    )


def _scenario_args(p: argparse.ArgumentParser, plant: bool = True) -> None:
    p.add_argument("scenario", help="bundled name (example1, example2, NAME-vK) or path to a TOML file")
    if plant:
        p.add_argument("--plant", default=None, help="plant kind: analytic or mujoco (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    p.add_argument("--dt", type=float, default=None, help="control sample time [s]")
    p.add_argument("--seed", type=int, default=None, help="seed of the initial conditions and every random draw")
    _set_arg(p, "override a scenario key, e.g. --set controller.eps=0.05 (repeatable)")
    p.add_argument(
        "--full-rate",
        action="store_true",
        help="store every sample in float64 in signals.npz (default: 100 Hz, float32; metrics use every sample)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--rrd", type=Path, default=None, help="Rerun recording path (default OUT/run.rrd)")
    p.add_argument("--no-rrd", action="store_true", help="do not write a Rerun recording file")
    live = p.add_mutually_exclusive_group()
    live.add_argument(
        "--connect",
        nargs="?",
        const=DEFAULT_VIEWER,
        default=None,
        metavar="URL",
        help=f"also stream the recording to a running Rerun viewer during the run (default {DEFAULT_VIEWER})",
    )
    live.add_argument(
        "--spawn",
        action="store_true",
        help="start a Rerun viewer (it stays open after the run) and stream the recording to it",
    )
    p.add_argument("--bind", default=LOCALHOST, help=f"address a spawned viewer listens on (default {LOCALHOST})")


def _unit(summary: dict) -> str:
    """The plant's output unit after a space, e.g. ' rad', for a campaign's summary lines; or ''."""
    return f" {summary['output_unit']}" if summary.get("output_unit") else ""


def _engine_options(args) -> dict:
    """The keyword arguments of the campaign engines (sweep, league, tune) from the parsed options."""
    return dict(jobs=args.jobs, scheduler=args.scheduler, serial=args.serial, fresh=args.fresh,
                progress=not args.no_progress)  # fmt: skip


def _engine_args(p: argparse.ArgumentParser, fresh: str, outputs: str) -> None:
    """The options of a command that runs campaign cases: where they run, resuming, output, progress."""
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes of the local Dask cluster (default: the number of cores)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster that is already running (e.g. tcp://HOST:8786) instead",
    )
    p.add_argument("--serial", action="store_true", help="run the cases one by one in this process")
    p.add_argument("--fresh", action="store_true", help=fresh)
    p.add_argument("--out", type=Path, required=True, help=f"output folder ({outputs})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_engine(args) -> None:
    """The checks of the options of :func:`_engine_args` (exit 2 on a violation)."""

    if args.jobs < 1:
        raise ScenarioError(f"--jobs {args.jobs}: must be >= 1")
    if args.scheduler and args.serial:
        raise ScenarioError("--scheduler and --serial exclude each other")


def _deploy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="bundled name (example1, example2, NAME-vK) or path to a TOML file")
    p.add_argument("--plant", default=None, help="plant kind: analytic or mujoco (default: the scenario's)")
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"), help="default lockstep")
    p.add_argument("--rate", type=float, default=1.0, help="real time factor of --mode realtime (0.25: 4x slower)")
    p.add_argument(
        "--deadline", type=float, default=0.9, help="realtime: the plant applies what came by this fraction of a sample"
    )
    p.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    p.add_argument("--dt", type=float, default=None, help="control sample time [s]")
    p.add_argument("--seed", type=int, default=None, help="seed of the initial conditions and every random draw")
    _set_arg(p, "override a scenario key (repeatable)")
    p.add_argument("--full-rate", action="store_true", help="store every sample in float64 in signals.npz")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="the plant process's Zenoh listen endpoint (repeatable; default tcp/127.0.0.1:<free port>)",
    )
    p.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="a Zenoh endpoint to connect to as well (repeatable)",
    )
    p.add_argument("--zenoh-set", action="append", default=[], metavar="PATH=JSON",
                   help="a Zenoh configuration entry for every process (repeatable; docs/deploy.md)")  # fmt: skip
    p.add_argument("--zenoh-runtime", default=None, metavar="RON",
                   help="ZENOH_RUNTIME of every process (default: its runtimes on one thread; '' its own)")  # fmt: skip
    p.add_argument("--deployment", default=None, help="the key namespace (default: a fresh one per deployment)")
    p.add_argument(
        "--agents",
        default="local",
        choices=("local", "external"),
        help="local: start the agent processes here; external: wait for agents started elsewhere",
    )
    p.add_argument("--connect-timeout", type=float, default=120.0, help="seconds for every agent to come up")
    p.add_argument("--no-replay", action="store_true", help="realtime: do not replay trace.csv in arms run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-rrd", action="store_true", help="do not write a Rerun recording file")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-deploy-TIME)")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="arms", description="Distributed adaptive NN consensus tracking testbed")
    ap.add_argument("--version", action="version", version=f"arms {__version__}")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser)
    r = sub.add_parser("run", help="run a scenario and write metrics, signals and figures")
    _scenario_args(r)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-PLANT-TIME)")
    d = sub.add_parser("deploy", help="one process per arm over Zenoh: lockstep or real time (docs/deploy.md)")
    _deploy_args(d)
    c = sub.add_parser("compare", help="run both plants with the same seed and compare")
    _scenario_args(c, plant=False)
    c.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-compare-TIME)")
    v = sub.add_parser("validate", help="headless validation against the scenario's criteria (exit 0 or 1)")
    _scenario_args(v)
    v.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-validate-TIME)")
    sw = sub.add_parser("sweep", help="a campaign: seeds × topologies × a parameter grid, resumable, on Dask")
    _cases_args(sw, dict(required=True, help="A:B runs seeds A..B-1; K runs seed K"))
    sw.add_argument("--plant", default=None, help="plant kind (default: the scenario's)")
    _engine_args(sw, "start over: discard the rows already in OUT", "sweep.csv, summary.json, ...")
    lg = sub.add_parser("league", help="every controller on the same cases: one table (league.md)")
    _cases_args(lg, dict(default=None, help="A:B (default: the scenario's seed)"))
    lg.add_argument("--controllers", required=True, help="comma-separated controller kinds, e.g. paper,no-nn,oracle")
    lg.add_argument("--plants", default=None, help="comma-separated plant kinds (default: every plant of the model)")
    _engine_args(lg, "start over: discard the rows already in OUT", "league.csv, league.md, league.png")
    an = sub.add_parser("analyze", help="the graph and gains of a scenario: spectrum, (45), observer, measured risk")
    an.add_argument("scenario", help="bundled name or path to a TOML file")
    _set_arg(an, "override a scenario key (repeatable)")
    an.add_argument("--json", action="store_true", help="print the analysis as JSON")
    tu = sub.add_parser("tune", help="tune the controller's gains for a class of graphs (Optuna study, resumable)")
    tu.add_argument("scenario", help="bundled name or path to a TOML file")
    _set_arg(tu, "fixed override for every trial (repeatable)")
    where = tu.add_mutually_exclusive_group()
    where.add_argument("--topology", default="random:30", metavar="random:N", help="the class of training graphs")
    where.add_argument("--graph", type=Path, default=None, metavar="FILE", help="tune for this one graph instead")
    tu.add_argument("--train-seeds", default="0:8", metavar="A:B", help="training graphs (or initial conditions)")
    tu.add_argument(
        "--val-seeds",
        default=None,
        metavar="E:F",
        help="validation graphs: the trial is chosen on these among the front (default: none, chosen on train)",
    )
    tu.add_argument(
        "--test-seeds", default="1000:1020", metavar="C:D", help="graphs the report checks, never trained on"
    )
    tu.add_argument("--trials", type=int, required=True, help="finished trials wanted in all (a rerun resumes)")
    tu.add_argument("--parallel", type=int, default=2, help="trials evaluated at a time (default 2)")
    tu.add_argument("--score", choices=("worst", "p95"), default="worst", help="tracking score over the graphs")
    tu.add_argument("--max-torque", type=float, default=None, help="constraint: settled peak applied torque [N·m]")
    tu.add_argument("--max-rms", type=float, default=None, help="constraint: the tracking score (settled RMS)")
    tu.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=LO:HI[:lin]",
        help="also search this scenario key, on a log scale unless :lin (repeatable), e.g. "
        "network.trigger_threshold=1e-3:0.1",
    )
    tu.add_argument("--no-gains", action="store_true", help="search the --param keys alone, with the scenario's gains")
    tu.add_argument(
        "--objectives",
        default="tracking,chattering",
        metavar="A,B",
        help="what is minimised: tracking, chattering, messages, peak_input, energy, settled_chattering "
        "(default tracking,chattering)",
    )
    tu.add_argument(
        "--choose", default="tracking", help="the objective the chosen trial is least in (default tracking)"
    )
    tu.add_argument(
        "--require-45", action="store_true", help="constraint: the checkable conditions of (45) hold on every graph"
    )
    tu.add_argument("--plant", default=None, help="plant kind (default: the scenario's)")
    tu.add_argument("--sampler-seed", type=int, default=0, help="seed of the Optuna sampler")
    tu.add_argument("--no-report", action="store_true", help="skip the test-graph runs of report.md")
    _engine_args(tu, "discard the study in OUT and start over", "study.db, best.toml, report.md, ...")
    vw = sub.add_parser("view", help="open a recording in the Rerun viewer (native window, or --web)")
    vw.add_argument("path", type=Path, help="a .rrd file")
    vw.add_argument("--web", action="store_true", help="serve Rerun's web viewer (prints its URL; Ctrl-C ends it)")
    vw.add_argument("--bind", default=LOCALHOST, help=f"address the viewer's servers listen on (default {LOCALHOST})")
    vw.add_argument("--web-port", type=int, default=None, help="port of the web page (default: a free one)")
    vw.add_argument("--port", type=int, default=None, help="port of the viewer's gRPC server (default: a free one)")
    sh = sub.add_parser("screenshot", help="render a recording in the Rerun viewer, headless, to a PNG")
    sh.add_argument("path", type=Path, help="a .rrd file")
    sh.add_argument("--out", type=Path, required=True, help="PNG to write")
    sh.add_argument("--time", type=float, default=None, help="time on the timeline [s] (default: the end)")
    f = sub.add_parser("figures", help="draw reference figures")
    f.add_argument("which", choices=("hysteresis",), help="hysteresis: the paper's Figs. 1-3")
    f.add_argument("--out", type=Path, required=True, help="output folder")
    for p in sub.choices.values():  # every command takes it, also those that show no progress
        if not any("--no-progress" in a.option_strings for a in p._actions):
            p.add_argument("--no-progress", action="store_true", help="no progress bar (this command shows none)")
    return ap


def _load(args):
    full = ["simulation.store_every=1", "simulation.store_dtype=float64"] if getattr(args, "full_rate", False) else []
    return load(args.scenario, *full, *args.overrides, duration=args.duration, dt=args.dt, seed=args.seed)


def _default_out(scn, what: str) -> Path:
    return Path("runs") / f"{scn.label}-{what}-{time.strftime('%Y%m%d-%H%M%S')}"


def _summary(res) -> str:
    m = res.metrics
    unit = res.scenario.plant_model.output_unit
    u = f" {unit}" if unit else ""
    planned = int(round(m["duration"] / m["dt"]))
    steps = f"{m['steps']} steps" if m["steps"] == planned else f"{m['steps']} of {planned} steps ({m['status']})"
    return (
        f"{m['scenario']} on {m['plant']}: {steps}; tracking error (RMS over the settled window "
        f"[{m['settle_window'][0]:g}, {m['settle_window'][1]:g}] s, worst agent) "
        f"{m['rms_tracking_error_settled']:.4g}{u}; "
        + (
            f"over the normal agents (not attacking) {m['rms_tracking_error_settled_normal']:.4g}{u}; "
            if m.get("attack") and m["attack"]["agents"]
            else ""
        )
        + f"max |u_d| {m['max_abs_control']:.3g}; inverse error {m['hysteresis_inverse_max_error']:.2g}; "
        f"loop {m['wall_time_s']:.2f} s (x{m['real_time_factor']:.1f} real time)"
        + (
            f", command {m['command_wall_time_s']:.2f} s (x{m['command_real_time_factor']:.1f})"
            if "command_wall_time_s" in m
            else ""
        )
    )


def _check_out(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {str(out)!r} is a file: give a folder (it is created if missing)")
    previous = [n for n in ("metrics.json", "comparison.json", "signals.npz") if (out / n).exists()]
    if previous:
        print(f"arms: note: --out {out} holds an earlier run ({', '.join(previous)}): its files are replaced",
              file=sys.stderr)  # fmt: skip
    return out


def _live(args) -> str | None:
    """The viewer to stream to (--connect URL, or one --spawn starts now), or None."""

    url, child = viewer_url(args.connect, args.spawn, args.bind)
    if child is not None:
        print(f"viewer started (pid {child.pid}, stays open): {url}", flush=True)
    elif url is not None:
        print(f"streaming to the viewer at {url}", flush=True)
    return url


def _outputs(args):
    """The output process of this command (recording and figures beside the loop), started by main()."""
    out = getattr(args, "outputs", None)
    if out is None:
        out = args.outputs = OutputProcess.start()
    return out


def cmd_run(args) -> int:
    outputs = _outputs(args)
    scn = _load(args)
    kind = scn.check_plant(args.plant)
    out = _check_out(args.out or _default_out(scn, kind))
    res = run(
        scn,
        kind,
        out=out,
        record=not args.no_rrd,
        rrd=None if args.no_rrd else args.rrd,
        progress=not args.no_progress,
        connect=_live(args),
        outputs=outputs,
    )
    finish_command(outputs, STARTED, [res], [out])
    print(_summary(res))
    print(f"outputs written to {out}")
    return _status(res)


def _status(*results) -> int:
    """The exit status of a command's runs (the first that did not complete says why, on standard error):
    0 completed, 3 diverged (130, interrupted, is raised before this)."""
    for res in results:
        if res.status != "completed":
            print(f"arms: {res.message}", file=sys.stderr)
            if res.metrics.get("settle_note"):
                print(f"arms: {res.metrics['settle_note']}", file=sys.stderr)
            return EXIT_DIVERGED
    return EXIT_OK


def cmd_deploy(args) -> int:
    scn = _load(args)
    kind = scn.check_plant(args.plant)
    out = _check_out(args.out or _default_out(scn, "deploy"))
    zenoh = {}
    for item in args.zenoh_set:
        path, sep, value = item.partition("=")
        try:
            zenoh[path] = json.loads(value)
        except ValueError:
            sep = ""
        if not sep or not path:
            raise ScenarioError(f"--zenoh-set {item!r}: expected PATH=JSON, e.g. scouting/gossip/enabled=false")
    settings = DeploySettings(
        mode=args.mode,
        rate=args.rate,
        deadline=args.deadline,
        listen=tuple(args.zenoh_listen or ("tcp/127.0.0.1:0",)),
        connect=tuple(args.zenoh_connect),
        deployment=args.deployment,
        agents=args.agents,
        connect_timeout=args.connect_timeout,
        zenoh=zenoh,
        **({} if args.zenoh_runtime is None else {"runtime": args.zenoh_runtime}),
    )
    try:
        res = deploy(scn, kind, settings, out=out, record=not args.no_rrd, progress=not args.no_progress,
                     announce=lambda line: print(line, flush=True))  # fmt: skip
    except DeployError as exc:
        print(f"arms: deployment failed: {exc}; the run up to then is written to {out}", file=sys.stderr)
        return EXIT_DEPLOY
    except RunInterrupted as exc:
        print(f"arms: {exc.result.message}; the run up to then is written to {out}", file=sys.stderr)
        raise
    print(_summary(res))
    d = res.metrics["deployment"]
    print(f"deployed ({d['mode']}): {d['processes']} processes, {d['samples_per_s']:.0f} samples/s, "
          f"deadline misses {100 * d['deadline_miss_fraction']:.2f} %, "
          f"latency p50 {1e3 * d['latency_s'].get('p50', float('nan')):.3f} ms, "
          f"p99 {1e3 * d['latency_s'].get('p99', float('nan')):.3f} ms")  # fmt: skip
    for dead in d["dead_agents"]:
        print(f"agent {dead['agent']} died at t = {dead['time']:.4f} s (exit status {dead['status']}): "
              "its neighbours held its last message, its arm's torque was held at zero")  # fmt: skip
    if args.mode == "realtime" and not args.no_replay:
        rep = replay_report(res, out, progress=not args.no_progress)
        print(f"replayed in arms run (network.trace = {out / 'trace.csv'}): {rep['summary']}")
    print(f"outputs written to {out}")
    return _status(res)


def cmd_compare(args) -> int:
    outputs = _outputs(args)
    scn = _load(args)
    scn.check_plant("mujoco")
    out = _check_out(args.out or _default_out(scn, "compare"))
    c = compare(
        scn, out=out, record=not args.no_rrd, progress=not args.no_progress, connect=_live(args), outputs=outputs
    )
    finish_command(outputs, STARTED, [c["analytic"], c["mujoco"]], [out / "analytic", out / "mujoco"])
    for kind in ("analytic", "mujoco"):
        print(_summary(c[kind]))
    print(f"max |y_mujoco - y_analytic| = {c['max_abs_output_difference']:.3g} {scn.plant_model.output_unit}".rstrip())
    print(f"outputs written to {out}")
    return _status(c["analytic"], c["mujoco"])


def cmd_validate(args) -> int:
    outputs = _outputs(args)
    scn = _load(args)
    kind = scn.check_plant(args.plant)
    out = _check_out(args.out or _default_out(scn, "validate"))
    val = validate(
        scn, kind, out=out, record=not args.no_rrd, progress=not args.no_progress, connect=_live(args), outputs=outputs
    )
    res = val.result
    finish_command(outputs, STARTED, [res], [out])
    rows = val.rows
    w = max(len(r[0]) for r in rows)
    print(f"validation of {scn.label} on {kind} ({res.metrics['steps']} steps, dt = {scn.simulation.dt} s)")
    print(f"{'criterion':<{w}}  {'measured':>12}  {'limit':>12}  verdict")
    for name, val_, lim, ok in rows:
        print(f"{name:<{w}}  {val_:>12.4g}  {lim:>12.4g}  {'PASS' if ok else 'FAIL'}")
    print(f"outputs written to {out}")
    if res.status != "completed":  # diverged: exit 3, not a failed criterion
        print(f"FAILED: {res.status}")
        return _status(res)
    if not val.ok:
        print(f"FAILED: {'; '.join(val.failed)}")
        return EXIT_FAILED
    print("all criteria hold")
    return EXIT_OK


def cmd_figures(args) -> int:
    from .hysteresis_figures import hysteresis_figures

    args.out.mkdir(parents=True, exist_ok=True)
    for p in hysteresis_figures(args.out):
        print(p)
    return EXIT_OK


def cmd_sweep(args) -> int:
    seeds = parse_seeds(args.seeds)
    topologies = [parse_topology(t) for t in (args.topology or [None])]
    grid = parse_grid(args.grid)
    _check_engine(args)
    _check_out(args.out)
    rows, summary = sweep(
        args.scenario,
        seeds,
        args.overrides,
        topologies,
        grid,
        args.plant,
        out=args.out,
        **_engine_options(args),
    )
    resumed = f" ({summary['resumed_from']} already done)" if summary["resumed_from"] else ""
    print(
        f"{summary['cases']} cases{resumed}: {summary['succeeded']} completed without diverging "
        f"({summary['criteria_met']} of them met the scenario's validation criteria), {summary['failed']} diverged"
        " or failed"
    )
    u = _unit(summary)
    groups = summary["groups"]
    if len(groups) > 1:  # one line per grid point and topology: a median over all of them means nothing
        print("RMS tracking error over the settled window, worst agent of each case, per group:")
    for g in groups if len(groups) > 1 else [summary]:
        q = g["rms_tracking_error_settled"]
        where = (
            ", ".join([g["topology"], *(f"{k}={v}" for k, v in g.get("grid", {}).items())]) if g is not summary else ""
        )
        head = f"  {where}: " if where else "RMS tracking error over the settled window, worst agent of each case: "
        if not g["succeeded"]:
            print(f"{head}no case completed ({g['failed']} of {g['cases']} failed)")
            continue
        lo, hi = q["median_ci95"]
        ci = f"95% CI {lo:.4g}-{hi:.4g}" if lo == lo else "no CI: fewer than 3 cases"
        print(
            f"{head}median {q['median']:.4g}{u} ({ci}), p90 {q['p90']:.4g}{u}, max {q['max']:.4g}{u}; "
            f"{g['criteria_met']} of {g['cases']} met the criteria"
        )
    for f in summary["failures"][:10]:
        where = ", ".join([f"seed {f['seed']}", f["topology"], *(f"{k}={v}" for k, v in f.get("grid", {}).items())])
        print(f"  {where}: {f['message']}")
    print(f"outputs written to {args.out} (sweep.csv, sweep.parquet, summary.json, summary.png)")
    return EXIT_FAILED if summary["failed"] else EXIT_OK


def cmd_league(args) -> int:
    _check_engine(args)
    _check_out(args.out)
    s = league(
        args.scenario,
        [c.strip() for c in args.controllers.split(",") if c.strip()],
        parse_seeds(args.seeds) if args.seeds else None,
        args.overrides,
        [parse_topology(t) for t in (args.topology or [None])],
        parse_grid(args.grid),
        [p.strip() for p in args.plants.split(",")] if args.plants else None,
        out=args.out,
        **_engine_options(args),
    )
    u = _unit(s)
    for g in s["groups"]:
        med = g["settled RMS (median)"]
        print(f"{g['plant']:>8} {g['controller']:>18}: {g['failed']}/{g['cases']} failed, settled RMS median "
              f"{'-' if med is None else f'{med:.4g}{u}'}")  # fmt: skip
    print(f"outputs written to {args.out} (league.csv, league.md, league.png, league.json)")
    return EXIT_OK


def cmd_analyze(args) -> int:
    report = analyze(load(args.scenario, *args.overrides))
    print(json.dumps(report, indent=2) if args.json else table(report))
    return EXIT_OK


def cmd_tune(args) -> int:
    _check_engine(args)
    if args.graph is not None and not args.graph.is_file():
        raise ScenarioError(f"--graph {args.graph}: no such file")
    if args.max_torque is not None and not args.max_torque > 0:
        raise ScenarioError(f"--max-torque {args.max_torque}: must be > 0")
    spec = TuneSpec(
        scenario=args.scenario,
        overrides=tuple(args.overrides),
        topology=None if args.graph is not None else parse_topology(args.topology),
        graph=None if args.graph is None else str(args.graph.resolve()),
        train_seeds=parse_seeds(args.train_seeds),
        test_seeds=parse_seeds(args.test_seeds),
        plant=args.plant,
        score=args.score,
        max_torque=math.inf if args.max_torque is None else args.max_torque,
        seed=args.sampler_seed,
        params=tuple(parse_param(p) for p in args.param),
        gains=not args.no_gains,
        objectives=tuple(o.strip() for o in args.objectives.split(",") if o.strip()),
        max_rms=math.inf if args.max_rms is None else args.max_rms,
        choose=args.choose,
        val_seeds=None if args.val_seeds is None else parse_seeds(args.val_seeds),
        require_45=args.require_45,
    )
    s = tune(
        spec,
        args.trials,
        args.out,
        parallel=args.parallel,
        **_engine_options(args),
        report=not args.no_report,
    )
    print(
        f"{s['trials_complete']} trials finished ({s['feasible']} feasible, "
        f"{s['recovered_trials']} resumed after a kill)"
    )
    b = s["best"]
    if b is None:
        print("no feasible trial: see OUT/pareto.png")
    else:
        t = b["train"]
        u = _unit(s)
        more = f", {t['messages_per_s']:.4g} messages per follower per s" if "messages" in spec.objectives else ""
        print(
            f"chosen: trial {b['trial']}, {spec.score} settled RMS {t['tracking']:.4g}{u}{more} "
            "over the training graphs"
        )
        if b.get("test"):
            print(
                f"  on the test graphs: {b['test']['diverged']} diverged, {spec.score} RMS "
                f"{b['test']['tracking']:.4g}{u}"
            )
    print(f"outputs written to {args.out} (study.db, best.toml, pareto.png, report.md, summary.json)")
    return EXIT_OK


def cmd_view(args) -> int:
    from .recording import serve_web, view

    if args.web:

        def ready(url: str) -> None:
            print(f"web viewer: {url}", flush=True)
            print("(serving until Ctrl-C; from another machine, forward the two ports, e.g. ssh -L)", flush=True)

        serve_web(args.path, bind=args.bind, web_port=args.web_port, grpc_port=args.port, on_ready=ready)
        return EXIT_OK
    return view(args.path, bind=args.bind)


def cmd_screenshot(args) -> int:
    from .recording import check_recording, screenshot

    check_recording(args.path)
    print(screenshot(args.path, args.out, time_s=args.time))
    return EXIT_OK


COMMANDS = {
    "run": cmd_run,
    "compare": cmd_compare,
    "deploy": cmd_deploy,
    "validate": cmd_validate,
    "figures": cmd_figures,
    "sweep": cmd_sweep,
    "analyze": cmd_analyze,
    "league": cmd_league,
    "tune": cmd_tune,
    "view": cmd_view,
    "screenshot": cmd_screenshot,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE

    install_signal_handlers()
    try:
        with scope():  # whatever the command started ends with it
            if args.command in ("run", "compare", "validate"):
                # the output process first: it imports Rerun and matplotlib while this one imports the physics

                args.outputs = OutputProcess.start()
            try:
                return COMMANDS[args.command](args)
            except KeyboardInterrupt as exc:
                _finish_interrupted(args, exc)
                raise
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: what is finished is kept, children are ended
        print("arms: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - sorted below; anything else is a programming error
        return _failure(exc)


def _finish_interrupted(args, exc: BaseException) -> None:
    """After an interruption: let the output process finish what it was given (the recording up to
    the interruption, the figures of the run so far), briefly; a second interruption ends it at once."""

    outputs = getattr(args, "outputs", None)
    if outputs is None:
        return
    try:
        outputs.close(timeout=30.0)
    except KeyboardInterrupt:
        outputs.abort()
    except Exception:  # noqa: BLE001 - an interrupted command reports the interruption, not this
        outputs.abort()
    if isinstance(exc, RunInterrupted):
        print(f"arms: {exc.result.message}; the run up to then is written", file=sys.stderr)
        if exc.result.metrics.get("settle_note"):
            print(f"arms: {exc.result.metrics['settle_note']}", file=sys.stderr)


def _failure(exc: Exception) -> int:
    """The exit status (and one line on standard error) of an error the user can act on; else re-raise."""

    if isinstance(exc, (ScenarioError, RegistryError, ViewerError)):
        print(f"arms: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(exc, OutputError):  # the recording or the figures failed; the run's own files are written
        print(f"arms: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(exc, OSError):  # a file or folder the command cannot read or write
        print(f"arms: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_USAGE
    raise exc


def entry() -> None:
    """The ``arms`` console script: :func:`main`, then a quick exit.

    Everything the command wrote is closed by then and its children are ended; what is left is
    the interpreter's teardown of numba, LLVM, MuJoCo and the rest, ~0.1–0.2 s the user would
    otherwise wait for, so the process ends without it (``os._exit``).
    """

    if os.getcwd() not in sys.path:  # plug-ins named by a dotted path are found here, as with `python -m`
        sys.path.insert(0, os.getcwd())
    try:
        code = main()
    except SystemExit as exc:  # argparse's --help, --version
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
    stop_all()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
