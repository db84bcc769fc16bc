"""The Python API: load a scenario, run it, compare the plants, validate — for notebooks and scripts.

    import arms
    scn = arms.load("example2", seed=3, controller__eps=0.05)   # or "controller.eps=0.05"
    res = arms.run(scn, plant="analytic")
    res.metrics["rms_tracking_error_settled"]; res["y"].shape  # (time, agent)

The command line (:mod:`arms.cli`) is a thin layer over these functions; docs/api.md has a
worked session.
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

from . import __version__
from .metrics import ColumnEnvelopes
from .processes import port_open
from .scenario import Scenario, ScenarioError, keyword_key, load_scenario
from .simulate import RunInterrupted, simulate

__all__ = ["load", "run", "compare", "validate", "write_run", "finish_command", "Validation"]


def load(name_or_path: str | Path | Scenario = "example2", *sets: str, **overrides: Any) -> Scenario:
    """A validated scenario: a bundled name (``"example2"``, ``"example2-v1"``) or a TOML path.

    ``sets`` are ``"dotted.key=value"`` strings as on the command line; keyword overrides use
    ``__`` for the dots (``controller__eps=0.05``), and ``duration``, ``dt``, ``seed`` are short
    for the ``simulation`` keys; lists may be numpy arrays.  A loaded :class:`arms.Scenario` with
    overrides is :meth:`arms.Scenario.replace`'s.  Raises :class:`arms.ScenarioError` with one line
    on bad input.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path.replace(*sets, **overrides) if (sets or overrides) else name_or_path
    direct = {keyword_key(k): v for k, v in overrides.items()}
    return load_scenario(str(name_or_path), list(sets), **direct)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=True) + "\n")


def provenance() -> dict:
    """The project's version and, in a git checkout, its commit."""

    out = {"version": __version__}
    here = Path(__file__).resolve().parent.parent
    if (here / ".git").exists():
        try:
            r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
            if r.returncode == 0:
                out["commit"] = r.stdout.strip()
            dirty = subprocess.run(
                ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            )
            if dirty.returncode == 0:
                out["dirty"] = bool(dirty.stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
    return out


def write_run(res, out: Path, *, figures: bool = True, outputs=None) -> dict[str, Path]:
    """Write a run's folder: signals.npz, metrics.json, scenario.toml (resolved, re-runnable), figures.

    With ``outputs`` (an :class:`arms.outputs.OutputProcess`), the figures are drawn there, beside
    this process; their paths come with its ``close()``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"signals": out / "signals.npz", "metrics": out / "metrics.json", "scenario": out / "scenario.toml"}
    res.save_signals(paths["signals"])
    prov = provenance()
    res.metrics["provenance"] = prov
    write_json(paths["metrics"], res.metrics)
    header = f"resolved scenario of a run: arms {prov['version']}" + (
        f", commit {prov['commit']}" if "commit" in prov else ""
    )
    header += f"\nsource: {res.scenario.source}\nrerun with: arms run {paths['scenario']}"
    paths["scenario"].write_text(res.scenario.to_toml(header))
    if figures and outputs is not None:
        outputs.figures(out, res)
    elif figures:
        from .figures import run_figures

        for p in run_figures(res, out):
            paths[p.stem] = p
    res.paths.update(paths)
    return paths


def finish_command(outputs, started: float, results: list, folders: list) -> None:
    """End of a command: wait for its output process, then put the command's own time into each run's
    metrics.json (``command_wall_time_s``: from the command's start until its outputs are complete)
    and the figure and recording paths into the results."""

    reply = outputs.close() if outputs is not None else {"paths": {}}
    total = time.perf_counter() - started
    for res, folder in zip(results, folders, strict=True):
        for name, p in reply["paths"].items():
            if name == "recording":
                res.paths["recording"] = Path(p)
            elif folder is not None and Path(p).parent == Path(folder):
                res.paths[Path(p).stem] = Path(p)
        m = res.metrics
        m["command_wall_time_s"] = total
        m["command_real_time_factor"] = m["simulated_time"] / total if total > 0 else float("inf")
        if folder is not None:
            write_json(Path(folder) / "metrics.json", m)


def _recorder(scn, path, roots, *, connect=None, offsets=None, outputs=None):
    kw = {
        "with_3d": scn.plant_model.has_arms,
        "every": scn.recording.every,
        "offsets": offsets,
        "settle": scn.settle_window,
        "connect": connect,
        "detail": scn.recording.detail_agents,
        "events": scn.network_ref != "ideal",  # a tab of the messages sent per arm (where the model counts them)
    }
    if outputs is not None:
        return outputs.recorder(path, roots, scn.graph().n_agents, **kw)
    from .recording import RunRecorder

    return RunRecorder(path, roots, scn.graph().n_agents, **kw)


def viewer_url(connect: str | None = None, spawn: bool = False, bind: str = "127.0.0.1") -> tuple[str | None, Any]:
    """The gRPC URL to stream to: ``connect`` (checked to be listening), or a viewer started now
    (``spawn``; it stays open for the user).  Returns (url, the spawned viewer or None)."""

    if spawn:
        from .recording import spawn_viewer

        child, url = spawn_viewer(bind=bind, detach=True)
        return url, child
    if connect is None:
        return None, None
    u = urlparse(connect)
    if u.scheme not in ("rerun+http", "rerun+https", "rerun") or u.path != "/proxy" or not u.port:
        raise ScenarioError(f"--connect {connect!r}: expected rerun+http://HOST:PORT/proxy")
    if not port_open(u.hostname or "127.0.0.1", u.port):
        raise ScenarioError(f"--connect {connect!r}: no Rerun viewer is listening there (start one with 'rerun')")
    return connect, None


def run(
    scenario: str | Scenario = "example2",
    plant: str | None = None,
    *,
    out: str | Path | None = None,
    record: bool = False,
    figures: bool = True,
    progress: bool = False,
    rrd: str | Path | None = None,
    connect: str | None = None,
    outputs=None,
    **overrides: Any,
):
    """Run one scenario on ``plant`` (default: the scenario's) and return an :class:`arms.RunResult`.

    With ``out``, the run's folder is written (signals.npz, metrics.json, scenario.toml and, if
    ``figures``, the figures); with ``record`` (or ``rrd``), a Rerun recording too
    (``OUT/run.rrd`` unless ``rrd`` names the file); with ``connect`` (a viewer's gRPC URL), the
    recording is also streamed to that viewer while the run goes on.  With ``outputs`` (an
    :class:`arms.outputs.OutputProcess`, as the command line uses), the recording and the
    figures are made in that process, beside the loop; close it to wait for them.  Keyword
    overrides are as for :func:`load`.
    """

    scn = load(scenario, **overrides) if overrides or not isinstance(scenario, Scenario) else scenario
    kind = scn.check_plant(plant)
    path = Path(rrd) if rrd is not None else (Path(out or ".") / "run.rrd" if record else None)
    want = path is not None or connect is not None
    if outputs is not None and out is not None and figures:  # first: the output process lays them out
        outputs.prepare_figures(scn, kind)  # while the command builds its run, then imports Rerun
    rec = _recorder(scn, path, [""], connect=connect, outputs=outputs) if want else None

    try:
        store = Path(out) if out is not None else None  # the signals go to the run's folder as it runs
        res = simulate(scn, kind, progress=progress, recorder=rec, store_dir=store)
    except RunInterrupted as exc:  # the run so far is written, then the interruption goes on
        if out is not None:
            write_run(exc.result, Path(out), figures=figures, outputs=outputs)
        raise
    finally:
        if rec is not None:
            rec.close()
    if rec is not None and rec.path is not None:
        res.paths["recording"] = rec.path
    if out is not None:
        write_run(res, Path(out), figures=figures, outputs=outputs)
    return res


def compare(
    scenario: str | Scenario = "example2",
    *,
    out: str | Path | None = None,
    record: bool = False,
    figures: bool = True,
    progress: bool = False,
    connect: str | None = None,
    outputs=None,
    **overrides: Any,
) -> dict:
    """Run both plants of a robot-arm scenario with the same seed and controller.

    Returns ``{"analytic": RunResult, "mujoco": RunResult, "max_abs_output_difference": ...,
    "max_abs_control_difference": ..., "compared_samples": ...}``: the differences are taken in
    the loop over every sample both runs reached, at full precision, whatever is stored (the
    analytic run's y and u_d are kept at full rate for it: N·K·16 bytes).
    """

    scn = load(scenario, **overrides) if overrides or not isinstance(scenario, Scenario) else scenario
    scn.check_plant("mujoco")
    scn.check_plant("analytic")
    path = Path(out) / "run.rrd" if (record and out is not None) else None
    rec = None
    if path is not None or connect is not None:
        rec = _recorder(
            scn, path, ["analytic/", "mujoco/"], connect=connect, offsets={"analytic/": -0.6}, outputs=outputs
        )
    results = {}
    reference = _FullRate(scn)
    difference = _Difference(reference, scn)
    try:
        for kind, sink in (("analytic", reference), ("mujoco", difference)):
            if outputs is not None and out is not None and figures:
                outputs.prepare_figures(scn, kind)
            try:
                store = Path(out) / kind if out is not None else None
                results[kind] = simulate(
                    scn, kind, progress=progress, recorder=rec, root=f"{kind}/", sinks=(sink,), store_dir=store
                )
            except RunInterrupted as exc:  # the run so far is written, then the interruption goes on
                if out is not None:
                    write_run(exc.result, Path(out) / kind, figures=figures, outputs=outputs)
                raise
            if out is not None:
                write_run(results[kind], Path(out) / kind, figures=figures, outputs=outputs)
    finally:
        if rec is not None:
            rec.close()
    a, b = results["analytic"], results["mujoco"]
    nan = float("nan")
    n = difference.samples
    out_d = {
        "analytic": a,
        "mujoco": b,
        "max_abs_output_difference": difference.y if n else nan,
        "max_abs_control_difference": difference.u_d if n else nan,
        "compared_samples": n,
    }
    if out is not None:
        comp = {
            "scenario": scn.label,
            **{k: v for k, v in out_d.items() if k.startswith("max") or k == "compared_samples"},
            "analytic": a.metrics,
            "mujoco": b.metrics,
        }
        write_json(Path(out) / "comparison.json", comp)
        gap = difference.envelope.compact() if difference.samples else None
        if figures and outputs is not None:
            outputs.comparison(Path(out), a, b, gap)
        elif figures:
            from .figures import comparison_figures

            comparison_figures(a, b, Path(out), difference=gap)
    return out_d


class _FullRate:
    """A sink that keeps y and u_d of every sample (float64), for :func:`compare`."""

    def __init__(self, scn: Scenario):
        K = int(round(scn.simulation.duration / scn.simulation.dt))
        N = scn.graph().n_agents
        self.y = np.full((K, N), np.nan)
        self.u_d = np.full((K, N), np.nan)
        self.samples = 0

    def update(self, k0: int, view: dict) -> None:
        n = view["y"].shape[0]
        self.y[k0 : k0 + n] = view["y"]
        self.u_d[k0 : k0 + n] = view["u_d"]
        self.samples = k0 + n


class _Difference:
    """A sink that takes max |y − y_ref| and max |u_d − u_d,ref| sample by sample against a
    :class:`_FullRate`, and the envelope of max_i |y_i − y_i,ref| over time (for the figure)."""

    def __init__(self, ref: _FullRate, scn: Scenario):
        self.ref, self.y, self.u_d, self.samples = ref, 0.0, 0.0, 0
        self.envelope = ColumnEnvelopes(ref.y.shape[0], scn.simulation.dt, None, scn.order)

    def update(self, k0: int, view: dict) -> None:
        n = min(view["y"].shape[0], self.ref.samples - k0)
        if n <= 0:
            return
        dy = np.max(np.abs(view["y"][:n] - self.ref.y[k0 : k0 + n]), axis=1)
        self.y = max(self.y, float(np.max(dy)))
        self.u_d = max(self.u_d, float(np.max(np.abs(view["u_d"][:n] - self.ref.u_d[k0 : k0 + n]))))
        self.samples = k0 + n
        self.envelope.update(k0, {"dy": dy})


@dataclass
class Validation:
    """The criteria of ``arms validate``: rows of (criterion, measured, limit, holds)."""

    result: Any
    rows: list[tuple[str, float, float, bool]]

    @property
    def ok(self) -> bool:
        return all(r[3] for r in self.rows)

    @property
    def failed(self) -> list[str]:
        return [r[0] for r in self.rows if not r[3]]


def validation_rows(scn: Scenario, res) -> list[tuple[str, float, float, bool]]:
    """(criterion, measured, limit, ok) rows, fitted to the plant: engine warnings only on an engine,
    units from the plant model."""
    m = res.metrics
    unit = scn.plant_model.output_unit
    u = f" [{unit}]" if unit else ""
    v = scn.validate
    finite = bool(m.get("all_signals_finite", False))  # checked in the loop, at every sample
    rows = [
        ("run completed without divergence", 0.0 if res.success else 1.0, 0.0, res.success),
        ("all signals finite", 0.0 if finite else 1.0, 0.0, finite),
        ("max |x| (bounded)", m["max_abs_state"], v.max_abs_state, None),
    ]
    if res.plant != "analytic":
        rows.append(
            (f"{res.plant} engine warnings", float(sum(m["engine_warnings"].values())), float(v.max_warnings), None)
        )
    rows += [
        (f"RMS tracking error, settled{u}", m["rms_tracking_error_settled"], v.max_rms_tracking_error_settled, None),
        (
            f"max |tracking error|, settled{u}",
            m["max_abs_tracking_error_settled"],
            v.max_abs_tracking_error_settled,
            None,
        ),
    ]
    if scn.controller.inverse == "exact" and not scn.reality.hysteresis_mismatch:
        rows.append(
            ("max |H(H^I(u_d)) - u_d|", m["hysteresis_inverse_max_error"], v.max_hysteresis_inverse_error, None)
        )
    return [
        (name, val, lim, ok if ok is not None else bool(np.isfinite(val) and val <= lim)) for name, val, lim, ok in rows
    ]


def validate(
    scenario: str | Scenario = "example2",
    plant: str | None = None,
    *,
    out: str | Path | None = None,
    record: bool = False,
    progress: bool = False,
    connect: str | None = None,
    outputs=None,
    **overrides: Any,
) -> Validation:
    """Run ``scenario`` on ``plant`` (default: the scenario's) and check its ``[validate]`` criteria."""
    res = run(scenario, plant, out=out, record=record, progress=progress, connect=connect, outputs=outputs, **overrides)
    val = Validation(res, validation_rows(res.scenario, res))
    m = res.metrics
    m["validation"] = {
        "criteria_met": val.ok,
        "failed": val.failed,
        "rows": [{"criterion": c, "measured": v, "limit": lim, "holds": ok} for c, v, lim, ok in val.rows],
    }
    if res.status == "completed" and not val.ok:
        m["status"] = "failed_validation"
    if out is not None:
        write_json(Path(out) / "metrics.json", m)
    return val
