"""Deployed as on real arms: the plant in this process, each arm's controller in a process of its own,
talking over Zenoh (``arms deploy``, docs/deploy.md).

The plant process (the one that calls :func:`deploy`) steps the plant (MuJoCo or the analytic
twin), applies the plant-side Bouc–Wen element to the inputs v it receives and publishes each
arm's measurement every control sample; it also holds the leader's clock and sends the leader's
message to the pinned arms with their measurement.  Each agent process
(:mod:`arms.deploy.agent`) runs one arm's controller: the same compiled laws as ``arms run``,
on its own measurement and its in-neighbours' messages, and the controller-side inverse.

Two modes:

- ``lockstep``: a sample completes when every message sent for it has arrived (every agent's
  message to its out-neighbours, every agent's control to the plant): deterministic, and with
  the ideal network's semantics (each message used in the sample it was sent), so its tracking
  metrics equal ``arms run``'s.  An agent that dies ends the run with a clear message
  (:class:`DeployError`), not a hang.
- ``realtime``: paced by the wall clock, sample k at ``k·dt/rate`` seconds after the start.  Nothing
  waits beyond its deadline: an agent steps when it has every in-neighbour's message of the sample
  or when ``agent_deadline·dt/rate`` has passed since its measurement came, on the newest message
  held per link (a zero-order hold, as in the network model); the plant applies, at
  ``deadline·dt/rate`` into the sample, each arm's newest control, holding the last one of an arm
  whose control is late (a missed deadline, counted).  An agent that dies: its neighbours hold its
  last message, the plant holds its arm's torque at zero from then, the run goes on and the report
  names the agent and the time.

Every message's send and receive times are logged; :func:`deploy` writes ``latency.json`` and
``trace.csv`` (the ``network.trace`` format: each agent-to-agent message with the delay, in
samples of dt, at which its receiver first used it), beside ``arms run``'s outputs.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..api import load, run, write_json, write_run
from ..processes import LOCALHOST, Child, free_port
from ..scenario import Scenario, ScenarioError
from .agent import AgentController
from .plant import PlantProcess
from .transport import DEFAULT_LISTEN, RUNTIME, token_of

__all__ = ["deploy", "replay_report", "DeploySettings", "DeployError", "MODES", "EXIT_DEPLOY"]

MODES = ("lockstep", "realtime")
EXIT_DEPLOY = 4  # the exit status of a deployment that failed (docs/cli.md)


class DeployError(RuntimeError):
    """A deployment could not go on: an agent died in lockstep, did not connect, or the plant failed."""


@dataclass(frozen=True)
class DeploySettings:
    """How a deployment runs (``arms deploy``'s options).

    mode : ``lockstep`` or ``realtime``.  rate : real time factor of ``realtime`` (1.0 real time,
        0.25 four times slower).  deadline : the fraction of a sample period after which the
        plant applies what has come.  agent_deadline : the fraction after its measurement
        after which an agent steps on what it holds (None: ``min(0.5, deadline / 2)``).  listen,
        connect : Zenoh endpoints of the plant process (agents connect to the plant's first listen
        endpoint).  deployment : the key namespace (default: a fresh one).  agents : ``local``
        (started here) or ``external``
        (started by the user, ``python -m arms.deploy.agent``; docs/deploy.md).
        connect_timeout : seconds for every agent to come up.  stall_timeout : seconds without
        progress in lockstep before the agents' liveness is checked again.  zenoh : further
        Zenoh configuration (path -> JSON value), e.g. TLS.  runtime : ``ZENOH_RUNTIME`` for every
        process of the deployment (default :data:`~arms.deploy.transport.RUNTIME`, Zenoh's runtimes
        on one thread; "" Zenoh's own; an environment's ``ZENOH_RUNTIME`` wins).
    """

    mode: str = "lockstep"
    rate: float = 1.0
    deadline: float = 0.9
    agent_deadline: float | None = None
    listen: tuple[str, ...] = (DEFAULT_LISTEN,)
    connect: tuple[str, ...] = ()
    deployment: str | None = None
    agents: str = "local"
    connect_timeout: float = 120.0
    stall_timeout: float = 2.0
    zenoh: dict = field(default_factory=dict)
    runtime: str = RUNTIME

    def __post_init__(self) -> None:
        if self.agent_deadline is None:
            object.__setattr__(self, "agent_deadline", min(0.5, self.deadline / 2))

    def check(self) -> None:
        if self.mode not in MODES:
            raise ScenarioError(f"--mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if not (self.rate > 0 and np.isfinite(self.rate)):
            raise ScenarioError(f"--rate {self.rate!r}: expected a positive real time factor")
        if not 0 < self.agent_deadline < self.deadline <= 1:
            raise ScenarioError(
                f"--deadline {self.deadline} and the agents' {self.agent_deadline}: need 0 < agent < plant <= 1"
            )
        if self.agents not in ("local", "external"):
            raise ScenarioError(f"--agents {self.agents!r}: expected local or external")
        if self.deployment is not None and not self.deployment.replace("-", "").replace("_", "").isalnum():
            raise ScenarioError(f"--deployment {self.deployment!r}: letters, digits, - and _ only")


def _check_scenario(scn: Scenario) -> None:
    """What a deployment does not carry yet, refused in one line."""
    sec = scn.network
    ideal = scn.network_ref == "ideal" or getattr(sec, "effects_off", lambda dt: False)(scn.simulation.dt)
    if not ideal:
        raise ScenarioError(
            f"network.model = {scn.network_ref!r}: a deployment's network is Zenoh itself; "
            "deploy with network.model = 'ideal' and replay its trace.csv in arms run"
        )
    if scn.attack.active or scn.detector.enabled or scn.controller.resilience != "none":
        raise ScenarioError("[attack], [detector] and controller.resilience are not deployed yet (arms run has them)")


def agent_listen(plant_endpoint: str) -> str:
    """A local agent's listen endpoint: a free port on 127.0.0.1, in the protocol of the plant's first
    endpoint (so that under TLS every link is TLS; tcp otherwise)."""
    proto = plant_endpoint.partition("/")[0]
    return f"{proto if proto in ('tls', 'quic') else 'tcp'}/127.0.0.1:0"


def _listen_endpoints(settings: DeploySettings) -> list[str]:
    """The plant's listen endpoints, a free port chosen for ``tcp/HOST:0``."""
    out = []
    for ep in settings.listen:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if proto in ("tcp", "udp", "tls", "quic") and port == "0":
            ep = f"{proto}/{host}:{free_port(host.strip('[]') or LOCALHOST)}"
        out.append(ep)
    return out


class _Agents:
    """The agent processes of a deployment started here, and what they wrote."""

    def __init__(self, spec_path: Path, n: int, local: bool):
        self.children: list[Child | None] = [None] * n
        if local:
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            for i in range(n):
                cmd = [sys.executable, "-m", "arms.deploy.agent", str(spec_path), str(i)]
                self.children[i] = Child(cmd, env=env)

    def pids(self) -> list[int | None]:
        """Each agent's PID (None for an agent started elsewhere)."""
        return [c.pid if c is not None else None for c in self.children]

    def dead(self) -> list[int]:
        return [i for i, c in enumerate(self.children) if c is not None and not c.alive()]

    def describe(self, i: int) -> str:
        c = self.children[i]
        if c is None:
            return f"agent {i + 1}"
        return f"agent {i + 1} (pid {c.pid}, exit status {c.proc.returncode}: {c.reason()})"

    def stop(self, grace: float = 5.0) -> None:
        deadline = time.monotonic() + grace
        for c in self.children:
            if c is not None:
                c.wait(max(deadline - time.monotonic(), 0.0))
        for c in self.children:
            if c is not None:
                c.stop(grace=2.0)


def deploy(
    scenario: str | Scenario = "example2",
    plant: str | None = None,
    settings: DeploySettings | None = None,
    *,
    out: str | Path | None = None,
    record: bool = False,
    figures: bool = True,
    progress: bool = False,
    announce=None,
    **overrides,
):
    """Deploy ``scenario`` on ``plant``: this process steps the plant, one process per arm runs its
    controller, over Zenoh.  Returns an :class:`arms.RunResult` whose ``metrics["deployment"]``
    describes the deployment (mode, processes, samples per second, deadline misses, dead agents);
    with ``out``, writes ``arms run``'s outputs plus ``latency.json`` and ``trace.csv``.

    Raises :class:`DeployError` when it cannot go on (the outputs up to then are written first).
    """
    settings = settings or DeploySettings()
    settings.check()
    scn = load(scenario, **overrides) if overrides or not isinstance(scenario, Scenario) else scenario
    kind = scn.check_plant(plant)
    _check_scenario(scn)
    tmp = tempfile.TemporaryDirectory(prefix="arms-deploy-")
    try:
        work = Path(tmp.name)
        toml = scn.to_toml("resolved scenario of a deployment")
        (work / "scenario.toml").write_text(toml)
        (work / "agents").mkdir()
        name = settings.deployment or f"d{os.getpid()}-{time.time_ns() % 10**9}"
        listen = _listen_endpoints(settings)
        spec = {
            "scenario": str(work / "scenario.toml"),
            "plant": kind,
            "deployment": name,
            "token": token_of(name, toml),
            "agent_listen": [agent_listen(listen[0])],
            "connect": [listen[0], *settings.connect],
            "mode": settings.mode,
            "rate": settings.rate,
            "dt": scn.simulation.dt,
            "agent_deadline": settings.agent_deadline,
            "agents_dir": str(work / "agents"),
            "zenoh": settings.zenoh,
            "runtime": settings.runtime,
        }
        spec["scenario_toml"] = toml
        spec_path = work / "spec.json"
        spec_path.write_text(json.dumps(spec, indent=1))
        if settings.agents == "external":
            if out is None:
                raise ScenarioError("--agents external needs --out: the agents' spec.json is written there")
            Path(out).mkdir(parents=True, exist_ok=True)
            spec_out = Path(out) / "spec.json"
            spec_out.write_text(json.dumps({**spec, "scenario": None, "agents_dir": None}, indent=1))
            if announce is not None:
                announce(
                    f"waiting for {scn.graph().n_agents} agents: on each machine, "
                    f"python -m arms.deploy.agent {spec_out} I --zenoh-connect {listen[0]} "
                    f"(I = 0..{scn.graph().n_agents - 1})",
                )
        plant_proc = PlantProcess(scn, kind, settings, spec, listen, out=out, record=record, progress=progress)
        # the agents' compiled laws into numba's cache, once, here: twelve agents would otherwise each compile
        # them at the same time on a fresh machine (minutes on two cores), and then they only load them
        agents = None
        try:  # whatever happens, every agent ends and the plant's session closes (its threads would hold the exit)
            AgentController(plant_proc.prep, 0).warm()
            agents = _Agents(spec_path, plant_proc.n_agents, settings.agents == "local")
            res = plant_proc.run(agents)
            agents.stop()  # they have been told to stop: their logs are written as they exit
            res.metrics["deployment"]["agent_files"] = plant_proc.collect(work / "agents", res)
            plant_proc.finish_recording(res)
        finally:
            if agents is not None:
                agents.stop()
            plant_proc.close()
        if out is not None:
            out = Path(out)
            write_run(res, out, figures=figures)
            plant_proc.write_network_files(out, res)
        pending = getattr(plant_proc, "_pending_interrupt", None)
        if pending is not None:  # Ctrl-C or SIGTERM: the run so far is written, then the interruption goes on
            raise pending
        if plant_proc.error is not None:
            raise DeployError(plant_proc.error)
        return res
    finally:
        tmp.cleanup()


def _live_rows(res, replay, unit: str) -> list[str]:
    """With dead agents: the worst settled RMS over the arms whose controller lived to the end."""
    dead = [x["agent"] - 1 for x in res.metrics["deployment"]["dead_agents"]]
    if not dead:
        return []
    live = [i for i in range(res.metrics["n_agents"]) if i not in dead]

    def worst(m) -> float:
        return float(np.nanmax(np.asarray(m["metrics_per_agent"]["rms_tracking_error_settled"])[live]))

    return [
        f"Over the {len(live)} arms whose controller lived to the end: settled RMS deployed "
        f"{worst(res.metrics):.5g} {unit}, replayed {worst(replay.metrics):.5g} {unit}.",
        "",
    ]


def replay_report(res, out: str | Path, *, progress: bool = False) -> dict:
    """The deployed run beside ``arms run`` replaying its measured network (``network.trace`` =
    ``OUT/trace.csv``) and beside the ideal network: ``OUT/replay/`` and ``OUT/report.md``.

    Returns the table's numbers and a one-line summary.  The replay reproduces the agent-to-agent
    links as measured (each message's delay in whole samples, as its receiver used it); the
    measurement and control hops inside each arm, and the plant's held controls after a missed
    deadline, are not in the network model: the difference between the two rows is theirs.
    """
    out = Path(out)
    scn = res.scenario
    replay = run(
        scn.replace("network.model=standard", f"network.trace={out / 'trace.csv'}"),
        res.plant,
        out=out / "replay",
        figures=False,
        progress=progress,
    )
    ideal = run(scn, res.plant, progress=False)
    keys = ("rms_tracking_error_settled", "max_abs_tracking_error_settled", "max_abs_control", "control_energy")
    rows = {"deployed": res.metrics, "replayed": replay.metrics, "ideal network": ideal.metrics}
    table = {name: {k: m.get(k) for k in keys} for name, m in rows.items()}
    d = res.metrics["deployment"]
    unit = scn.plant_model.output_unit
    lines = [
        f"# Deployment of {scn.name} on {res.plant} ({d['mode']}, rate {d['rate']})",
        "",
        f"{d['processes']} processes; deadline misses {100 * d['deadline_miss_fraction']:.2f} % of arm-samples; "
        f"{sum(d['stepped_without_every_neighbour'])} arm-samples stepped before every neighbour's message of the "
        f"sample had come; dead agents: {[x['agent'] for x in d['dead_agents']] or 'none'}.",
        "",
        r"| run | settled RMS | settled max | peak \|u_d\| | control energy |",
        "|---|---|---|---|---|",
        *(
            f"| {name} | {v['rms_tracking_error_settled']:.5g} {unit} "
            f"| {v['max_abs_tracking_error_settled']:.5g} {unit} "
            f"| {v['max_abs_control']:.4g} | {v['control_energy']:.4g} |"
            for name, v in table.items()
        ),
        "",
        *_live_rows(res, replay, unit),
        "replayed: `arms run` with `network.trace` = trace.csv (the agent-to-agent delays as measured, in whole "
        "samples); it does not model the measurement and control hops inside each arm nor the plant's held "
        "controls after a missed deadline.",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))
    rel = (replay.metrics["rms_tracking_error_settled"] - res.metrics["rms_tracking_error_settled"]) / res.metrics[
        "rms_tracking_error_settled"
    ]
    summary = {"table": table, "replay_relative_difference_rms": rel}
    write_json(out / "replay_comparison.json", summary)
    res.paths["report"] = out / "report.md"
    return {
        **summary,
        "summary": f"settled RMS deployed {res.metrics['rms_tracking_error_settled']:.5g}, "
        f"replayed {replay.metrics['rms_tracking_error_settled']:.5g}, "
        f"ideal {ideal.metrics['rms_tracking_error_settled']:.5g} {unit} (report.md)",
    }
