"""One agent's controller as a process of its own: ``python -m arms.deploy.agent SPEC.json I``.

The process builds the scenario as ``arms run`` does (so that its initial state is the same: the
random draws in the same order, x̂_i(0) from y_i(0), and the first messages at t0, which reach
every receiver), then keeps agent I's slice of the controller alone
(:meth:`arms.core.layout.Packing.agent`) and drops everything else.  From then on it reads only
its own measurement (``meas/I``), its in-neighbours' messages (``msg/j``) and, if it is pinned,
the leader's message, which travels with its measurement (the plant process holds the leader's
clock); it publishes its message and its control.  See :mod:`arms.deploy` for the two modes.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from arms.api import load
from arms.core.abi import LEAD
from arms.loop import Actuator, Controller
from arms.processes import Interrupted, install_signal_handlers
from arms.simulate import CompiledCalls, prepare

from .laws import ACT, ME, agent_broadcast, agent_control
from .transport import CTL, KIND, Bus

__all__ = ["AgentController", "main", "ME", "ACT"]


class AgentController:
    """Agent ``i``'s controller, state and inverse, cut out of a run's prepared arrays (N = 1)."""

    def __init__(self, prep, i: int):
        built, work = prep.built, prep.work
        packed = built.extra.get("packed")
        if packed is None:
            raise RuntimeError(f"controller {built.kind.name!r} is not declared with a Packing: it cannot be deployed")
        own = packed.packing.agent(packed, i)
        self.ctrl = Controller(prep.ctrl.broadcast, prep.ctrl.step, own["P"], own["IP"], own["S"])
        a = prep.act
        one = slice(i, i + 1)
        self.act = Actuator(a.mode, *(x[one].copy() for x in a[1:]))  # every array of it: its row
        net = prep.network
        cnt = int(net.nbr_count[i])
        self.i, self.dt = i, prep.scn.simulation.dt
        self.in_nbrs = [int(j) for j in np.asarray(net.nbr_index)[i, :cnt]]
        self.slot = {j: s for s, j in enumerate(self.in_nbrs)}
        self.pinned = bool(work.b[i] > 0)
        self.meas = work.meas[one].copy()
        self.sent = np.zeros((1, work.sent.shape[1]))
        self.recv = work.recv[one].copy()  # the first messages (t0), as the loop starts
        self.age = work.age[one].copy()
        self.w = work.w[one].copy()
        self.b = work.b[one].copy()
        self.lead = work.lead[one].copy()
        self.u_d = np.zeros(1)
        self.v = np.zeros(1)
        self.rec = np.zeros((1, max(built.width, 1)))
        self.held_k = np.zeros(max(cnt, 1), np.int64)  # the send sample of the message held on each link
        self.n = prep.scn.order
        self._calls = CompiledCalls()

    def _broadcast_args(self) -> tuple:
        return (self.ctrl, self.meas, self.sent)

    def _control_args(self, t: float) -> tuple:
        return (self.ctrl, self.act, t, self.meas, self.recv, self.age, self.w, self.b, self.lead, self.u_d,
                self.v, self.rec)  # fmt: skip

    def warm(self) -> None:
        """Type and load the compiled laws (without calling them), so that the first sample of the run
        does not pay for it."""
        self._calls.prepare(agent_broadcast, *self._broadcast_args())
        self._calls.prepare(agent_control, *self._control_args(0.0))

    def measure(self, values: np.ndarray) -> None:
        """The measurement message: x_i (n values), then the leader's (y0, ẏ0) for a pinned agent."""
        self.meas[ME.row, :] = values[: self.n]
        if self.pinned:
            self.lead[ME.row, LEAD.y0] = values[self.n]
            self.lead[ME.row, LEAD.y0dot] = values[self.n + 1]

    def broadcast(self) -> np.ndarray:
        """The agent's message at this sample."""
        self._calls(agent_broadcast, *self._broadcast_args())
        return self.sent[ME.row]

    def hold(self, j: int, k: int, values: np.ndarray) -> bool:
        """A message of in-neighbour j sent at sample k: held if newer than the one held (a zero-order hold)."""
        s = self.slot[j]
        if k < self.held_k[s]:
            return False
        self.recv[ME.row, s, :] = values
        self.held_k[s] = k
        return True

    def control(self, k: int) -> tuple[int, int]:
        """The controller's step at sample k on what is held, then the inverse; their failure codes."""
        cnt = len(self.in_nbrs)
        self.age[ME.row, :cnt] = (k - self.held_k[:cnt]) * self.dt
        c, v = self._calls(agent_control, *self._control_args(k * self.dt))
        return int(c), int(v)


def _die_with_parent() -> None:
    """SIGTERM this process when its parent (the plant process) dies (Linux ``prctl``)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _args(argv: list[str]):
    ap = argparse.ArgumentParser(prog="python -m arms.deploy.agent", description="one arm's controller of a deployment")
    ap.add_argument("spec", type=Path, help="the deployment's spec.json (written by arms deploy into its --out)")
    ap.add_argument("agent", type=int, help="the agent, 0-based")
    ap.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                    help="the plant process's endpoint (default: the spec's)")  # fmt: skip
    ap.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                    help="this agent's listen endpoint, reachable by the others (default tcp/127.0.0.1:0)")  # fmt: skip
    ap.add_argument("--external", action="store_true", help="started by the user: do not end with a parent process")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _args(sys.argv[1:] if argv is None else argv)
    spec = json.loads(args.spec.read_text())
    i = args.agent
    external = args.external or spec["scenario"] is None
    parent = None if external else os.getppid()
    if not external:
        _die_with_parent()
    install_signal_handlers()
    tmp = tempfile.TemporaryDirectory(prefix="arms-agent-")
    if spec["scenario"] is None:  # an agent started by the user from the spec alone
        path = Path(tmp.name) / "scenario.toml"
        path.write_text(spec["scenario_toml"])
        spec["scenario"] = str(path)
    if spec["agents_dir"] is None:
        spec["agents_dir"] = tmp.name
    if args.zenoh_connect:
        spec["connect"] = args.zenoh_connect
    if args.zenoh_listen:
        spec["agent_listen"] = args.zenoh_listen
    n_agents = load(spec["scenario"]).graph().n_agents
    if not 0 <= i < n_agents:
        print(f"arms.deploy.agent: error: agent {i} is not in 0..{n_agents - 1}", file=sys.stderr)
        return 2
    scn = load(spec["scenario"])
    prep = prepare(scn, spec["plant"])
    me = AgentController(prep, i)
    del prep
    me.warm()
    bus = Bus(spec["deployment"], int(spec["token"]), spec["agent_listen"], spec["connect"], spec.get("zenoh"))
    log: list[tuple] = []  # (kind, k, sender, t_send, t_recv, used at sample)
    log_cpu = [0.0]  # the process's CPU time when it began to serve
    status = 0
    try:
        bus.subscribe("meas", i)
        bus.subscribe("ctl")
        for j in me.in_nbrs:
            bus.subscribe("msg", j)
        pub_msg, pub_act, pub_ready = bus.publisher("msg", i), bus.publisher("act", i), bus.publisher("ready", i)
        t = os.times()
        log_cpu[0] = t.user + t.system
        status = _serve(spec, me, bus, pub_msg, pub_act, pub_ready, log, parent)
    except Interrupted:
        status = 130
    except KeyboardInterrupt:
        status = 130
    finally:
        _write_log(spec, i, log, bus, log_cpu[0])
        bus.close()
        tmp.cleanup()
    return status


def _write_log(spec: dict, i: int, log: list, bus: Bus, cpu0: float) -> None:
    out = Path(spec["agents_dir"]) / f"agent-{i + 1:03d}.npz"
    arr = np.array(log, np.int64).reshape(-1, 6)
    tmp = out.with_suffix(".tmp.npz")
    t = os.times()
    np.savez(
        tmp,
        log=arr,
        foreign=bus.foreign,
        malformed=bus.malformed,
        cpu_s=t.user + t.system,
        cpu_serving_s=t.user + t.system - cpu0,
    )
    os.replace(tmp, out)


def _serve(spec, me: AgentController, bus: Bus, pub_msg, pub_act, pub_ready, log: list, parent: int) -> int:
    lockstep = spec["mode"] == "lockstep"
    period = spec["dt"] / spec["rate"] if not lockstep else 0.0
    wait_frac = spec["agent_deadline"]
    heard: set[int] = set()
    k_meas = -1  # the sample of the measurement being served
    stepped = -1  # the last sample stepped
    step_at = 0.0  # realtime: when the sample k_meas is stepped at the latest (monotonic s)
    got: set[int] = set()  # in-neighbours whose message of sample k_meas is held
    n_in = len(me.in_nbrs)
    out = np.zeros(len(ACT) + me.rec.shape[1])  # the act message: u_d, v, the two failure codes, neighbours heard, rec
    K_CTL, K_MSG, K_MEAS = KIND["ctl"], KIND["msg"], KIND["meas"]
    while True:
        pending = k_meas > stepped
        timeout = 1.0 if (lockstep or not pending) else step_at - time.monotonic()
        m = bus.get(timeout)
        if m is None:
            if parent is not None and os.getppid() != parent:
                return 4  # the plant process is gone
            if not (pending and not lockstep):
                continue
        elif m.kind == K_CTL:
            if m.k == CTL["stop"]:
                return 0
            if m.k == CTL["probe"]:
                bus.send(pub_msg, "msg", -1, me.i, np.zeros(0))
                bus.send(pub_ready, "ready", 0, me.i, np.array([len(heard), n_in], float))
            continue
        elif m.kind == K_MSG:
            if m.k < 0:  # a probe
                heard.add(m.sender)
                continue
            use = k_meas if (pending and m.k <= k_meas) else max(stepped + 1, m.k)
            log.append((K_MSG, m.k, m.sender, m.t_send, m.t_recv, use))
            if me.hold(m.sender, m.k, m.values) and m.k == k_meas:
                got.add(m.sender)
        elif m.kind == K_MEAS:  # the first measurement starts the run
            if m.k <= k_meas:
                continue
            log.append((K_MEAS, m.k, -1, m.t_send, m.t_recv, m.k))
            k_meas = m.k
            me.measure(m.values)
            bus.send(pub_msg, "msg", k_meas, me.i, me.broadcast())
            # a neighbour's message of this sample may have come before the measurement (it is held already)
            got = {j for j in me.in_nbrs if me.held_k[me.slot[j]] == k_meas}
            step_at = time.monotonic() + wait_frac * period
        pending = k_meas > stepped
        if not pending:
            continue
        if len(got) < n_in and (lockstep or time.monotonic() < step_at):
            continue
        code_c, code_i = me.control(k_meas)
        stepped = k_meas
        out[: len(ACT)] = me.u_d[ME.row], me.v[ME.row], code_c, code_i, len(got)
        out[len(ACT) :] = me.rec[ME.row]
        bus.send(pub_act, "act", k_meas, me.i, out)


if __name__ == "__main__":
    sys.exit(main())
