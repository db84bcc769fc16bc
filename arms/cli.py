"""The command line: ``arms run | compare | validate | figures``.

Exit status: 0 success; 1 a validation criterion failed; 2 bad input (one line on
standard error naming what is wrong); 3 the run diverged (outputs up to then are
still written).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .scenario import ScenarioError, load_scenario

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DIVERGED = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2
        self.exit(EXIT_USAGE, f"arms: error: {message}\n")


def _scenario_args(p: argparse.ArgumentParser, plant: bool = True) -> None:
    p.add_argument("scenario", help="bundled name (example1, example2) or path to a TOML file")
    if plant:
        p.add_argument(
            "--plant",
            choices=("analytic", "mujoco"),
            default=None,
            help="plant (default: the scenario's plant.default)",
        )
    p.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    p.add_argument("--dt", type=float, default=None, help="control sample time [s]")
    p.add_argument("--seed", type=int, default=None, help="seed of the initial conditions")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set controller.eps=0.05 (repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--rrd", type=Path, default=None, help="Rerun recording path (default OUT/run.rrd)")
    p.add_argument("--no-rrd", action="store_true", help="do not write a Rerun recording")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="arms", description="Distributed adaptive NN consensus tracking testbed")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a scenario and write metrics, signals and figures")
    _scenario_args(r)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-PLANT-TIME)")
    c = sub.add_parser("compare", help="run both plants with the same seed and compare")
    _scenario_args(c, plant=False)
    c.add_argument("--out", type=Path, default=None)
    v = sub.add_parser("validate", help="headless physics validation against the scenario's criteria")
    _scenario_args(v)
    v.add_argument("--out", type=Path, default=None)
    sw = sub.add_parser("sweep", help="many seeds (and random topologies) in parallel, one CSV row per case")
    sw.add_argument("scenario")
    sw.add_argument("--seeds", required=True, help="A:B, seeds A..B-1")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--topology", default=None, help="random:N (random digraph of N followers per seed)")
    sw.add_argument("--plant", choices=("analytic", "mujoco"), default=None)
    sw.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel processes")
    sw.add_argument("--out", type=Path, required=True)
    sw.add_argument("--no-progress", action="store_true")
    vw = sub.add_parser("view", help="open a recording in the Rerun viewer (needs a display)")
    vw.add_argument("path", type=Path)
    sh = sub.add_parser("screenshot", help="render a recording in the Rerun viewer, headless, to a PNG")
    sh.add_argument("path", type=Path)
    sh.add_argument("--out", type=Path, required=True)
    sh.add_argument("--time", type=float, default=None, help="time on the timeline [s] (default: the end)")
    f = sub.add_parser("figures", help="draw reference figures")
    f.add_argument("which", choices=("hysteresis",))
    f.add_argument("--out", type=Path, required=True)
    return ap


def _load(args) -> object:
    direct = {"simulation.duration": args.duration, "simulation.dt": args.dt, "simulation.seed": args.seed}
    return load_scenario(args.scenario, args.overrides, **direct)


def _default_out(scn, what: str) -> Path:
    return Path("runs") / f"{scn.name}-{what}-{time.strftime('%Y%m%d-%H%M%S')}"


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=True) + "\n")


def _write_run(res, out: Path, figures: bool = True) -> None:
    from .figures import run_figures

    out.mkdir(parents=True, exist_ok=True)
    res.save_signals(out / "signals.npz")
    write_json(out / "metrics.json", res.metrics)
    if figures:
        run_figures(res, out)


def _recorder(args, scn, out: Path, roots: list[str], offsets=None):
    """The run's RunRecorder, or None with --no-rrd."""
    if getattr(args, "no_rrd", False):
        return None
    from .recording import RunRecorder

    path = args.rrd or (out / "run.rrd")
    return RunRecorder(
        path,
        roots,
        scn.graph().n_agents,
        with_3d=scn["plant.model"] == "robot_arm",
        every=scn["recording.every"],
        offsets=offsets,
    )


def _run_recorded(args, scn, kind: str, out: Path):
    """One run into ``out``: recording (unless --no-rrd), signals, metrics, figures."""
    from .simulate import simulate

    out.mkdir(parents=True, exist_ok=True)
    rec = _recorder(args, scn, out, [""])
    try:
        res = simulate(scn, kind, progress=not args.no_progress, recorder=rec)
    finally:
        if rec is not None:
            rec.close()
    _write_run(res, out)
    return res


def _summary(res) -> str:
    m = res.metrics
    return (
        f"{m['scenario']} on {m['plant']}: {m['steps']} steps, "
        f"RMS settled tracking error {m['rms_tracking_error_settled']:.4g}, "
        f"max |u_d| {m['max_abs_control']:.3g}, inverse error {m['hysteresis_inverse_max_error']:.2g}, "
        f"wall {m['wall_time_s']:.2f} s (x{m['real_time_factor']:.1f} real time)"
    )


def cmd_run(args) -> int:

    scn = _load(args)
    kind = scn.check_plant(args.plant)
    out = args.out or _default_out(scn, kind)
    res = _run_recorded(args, scn, kind, out)
    print(_summary(res))
    print(f"outputs written to {out}")
    if not res.success:
        print(f"arms: {res.message}", file=sys.stderr)
        return EXIT_DIVERGED
    return EXIT_OK


def cmd_compare(args) -> int:
    from .figures import comparison_figures
    from .simulate import simulate

    scn = _load(args)
    scn.check_plant("mujoco")
    out = args.out or _default_out(scn, "compare")
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    rec = _recorder(args, scn, out, ["analytic/", "mujoco/"], offsets={"analytic/": -0.6})
    try:
        for kind in ("analytic", "mujoco"):
            res = simulate(scn, kind, progress=not args.no_progress, recorder=rec, root=f"{kind}/")
            _write_run(res, out / kind)
            results[kind] = res
            print(_summary(res))
    finally:
        if rec is not None:
            rec.close()
    a, b = results["analytic"], results["mujoco"]
    n = min(a.time.size, b.time.size)
    diff = float(np.max(np.abs(a.signals["y"][:n] - b.signals["y"][:n]))) if n else float("nan")
    comp = {
        "scenario": scn.name,
        "max_abs_output_difference": diff,
        "max_abs_control_difference": (
            float(np.max(np.abs(a.signals["u_d"][:n] - b.signals["u_d"][:n]))) if n else float("nan")
        ),
        "analytic": a.metrics,
        "mujoco": b.metrics,
    }
    write_json(out / "comparison.json", comp)
    comparison_figures(a, b, out)
    print(f"max |y_mujoco - y_analytic| = {diff:.3g} rad")
    print(f"outputs written to {out}")
    return EXIT_OK if a.success and b.success else EXIT_DIVERGED


def validation_rows(scn, res) -> list[tuple[str, float, float, bool]]:
    """(criterion, measured, limit, ok) rows of ``arms validate``."""
    m = res.metrics
    finite = all(np.all(np.isfinite(v)) for v in res.signals.values())
    warnings = float(sum(m["engine_warnings"].values()))
    rows = [
        ("run completed without divergence", 0.0 if res.success else 1.0, 0.0, res.success),
        ("all signals finite", 0.0 if finite else 1.0, 0.0, finite),
        ("max |x| (bounded)", m["max_abs_state"], scn["validate.max_abs_state"], None),
        ("MuJoCo warnings", warnings, float(scn["validate.max_warnings"]), None),
        (
            "RMS tracking error, settled [rad]",
            m["rms_tracking_error_settled"],
            scn["validate.max_rms_tracking_error_settled"],
            None,
        ),
        (
            "max |tracking error|, settled [rad]",
            m["max_abs_tracking_error_settled"],
            scn["validate.max_abs_tracking_error_settled"],
            None,
        ),
        (
            "max |H(H^I(u_d)) - u_d|",
            m["hysteresis_inverse_max_error"],
            scn["validate.max_hysteresis_inverse_error"],
            None,
        ),
    ]
    return [
        (name, val, lim, ok if ok is not None else bool(np.isfinite(val) and val <= lim)) for name, val, lim, ok in rows
    ]


def cmd_validate(args) -> int:

    scn = _load(args)
    kind = scn.check_plant(args.plant or "mujoco")
    out = args.out or _default_out(scn, "validate")
    res = _run_recorded(args, scn, kind, out)
    rows = validation_rows(scn, res)
    w = max(len(r[0]) for r in rows)
    print(f"validation of {scn.name} on {kind} ({res.metrics['steps']} steps, dt = {scn['simulation.dt']} s)")
    print(f"{'criterion':<{w}}  {'measured':>12}  {'limit':>12}  verdict")
    for name, val, lim, ok in rows:
        print(f"{name:<{w}}  {val:>12.4g}  {lim:>12.4g}  {'PASS' if ok else 'FAIL'}")
    failed = [r[0] for r in rows if not r[3]]
    print(f"outputs written to {out}")
    if failed:
        print(f"FAILED: {'; '.join(failed)}")
        return EXIT_FAILED
    print("all criteria hold")
    return EXIT_OK


def cmd_figures(args) -> int:
    from .figures import hysteresis_figures

    args.out.mkdir(parents=True, exist_ok=True)
    for p in hysteresis_figures(args.out):
        print(p)
    return EXIT_OK


def cmd_sweep(args) -> int:
    from .sweep import parse_seeds, parse_topology, sweep

    seeds = parse_seeds(args.seeds)
    topo = parse_topology(args.topology)
    if args.jobs < 1:
        raise ScenarioError(f"--jobs {args.jobs}: must be >= 1")
    rows, summary = sweep(
        args.scenario, seeds, args.overrides, topo, args.jobs, args.out, args.plant, progress=not args.no_progress
    )
    q = summary["rms_tracking_error_settled"]
    print(f"{summary['cases']} cases, {summary['succeeded']} succeeded, {summary['failed']} failed")
    if q:
        print("RMS settled tracking error: " + ", ".join(f"{k} {v:.4g}" for k, v in q.items()))
    for f in summary["failures"][:10]:
        print(f"  seed {f['seed']}: {f['message']}")
    print(f"outputs written to {args.out} (sweep.csv, summary.json)")
    return EXIT_OK


def cmd_view(args) -> int:
    from .recording import view

    if not args.path.is_file():
        raise ScenarioError(f"recording '{args.path}' not found")
    view(args.path)
    return EXIT_OK


def cmd_screenshot(args) -> int:
    from .recording import screenshot

    if not args.path.is_file():
        raise ScenarioError(f"recording '{args.path}' not found")
    print(screenshot(args.path, args.out, time_s=args.time))
    return EXIT_OK


COMMANDS = {
    "run": cmd_run,
    "compare": cmd_compare,
    "validate": cmd_validate,
    "figures": cmd_figures,
    "sweep": cmd_sweep,
    "view": cmd_view,
    "screenshot": cmd_screenshot,
}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except ScenarioError as exc:
        print(f"arms: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
