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
import gc
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from arms.api import load
from arms.loop import Actuator, Controller
from arms.processes import Interrupted, install_signal_handlers
from arms.simulate import CompiledCalls, prepare

from .laws import ACT, ACT_HEAD, ME, addressed, agent_broadcast, agent_control
from .transport import CTL, KIND, RUNTIME, Bus, Log

KIND_CTL, KIND_MEAS, KIND_MSG = KIND["ctl"], KIND["meas"], KIND["msg"]
_NONE = np.zeros(0)

__all__ = ["AgentController", "main", "ME", "ACT"]


class AgentController:
    """Agent ``i``'s controller, state and inverse, cut out of a run's prepared arrays (N = 1)."""

    def __init__(self, prep, i: int):
        built, work = prep.built, prep.work
        packed = built.extra.get("packed")
        if packed is None:
            raise RuntimeError(f"controller {built.kind.name!r} is not declared with a Packing: it cannot be deployed")
        own = packed.packing.agent(packed, i)
        self.ctrl = addressed(Controller(prep.ctrl.broadcast, prep.ctrl.step, own["P"], own["IP"], own["S"]))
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
        self.out = np.zeros(ACT_HEAD + self.rec.shape[1])  # the act message: u_d, v, the codes, heard, rec

    def _broadcast_args(self, values: np.ndarray) -> tuple:
        return (self.ctrl, values, self.n, self.pinned, self.meas, self.lead, self.sent)

    def _control_args(self, k: int, heard: int) -> tuple:
        return (self.ctrl, self.act, k, self.dt, self.held_k, len(self.in_nbrs), self.meas, self.recv, self.age,
                self.w, self.b, self.lead, self.u_d, self.v, self.rec, heard, self.out)  # fmt: skip

    def warm(self) -> None:
        """Type and load the compiled laws (without calling them), so that the first sample of the run
        does not pay for it."""
        self._calls.prepare(agent_broadcast, *self._broadcast_args(np.zeros(self.n + 2)))
        self._calls.prepare(agent_control, *self._control_args(0, 0))

    def measure(self, values: np.ndarray) -> np.ndarray:
        """The measurement message in (x_i, n values, then the leader's (y0, ẏ0) for a pinned agent), the
        agent's message at this sample out."""
        self._calls(agent_broadcast, *self._broadcast_args(values))
        return self.sent[ME.row]

    def hold(self, j: int, k: int, values: np.ndarray) -> bool:
        """A message of in-neighbour j sent at sample k: held if newer than the one held (a zero-order hold)."""
        s = self.slot[j]
        if k < self.held_k[s]:
            return False
        self.recv[ME.row, s, :] = values
        self.held_k[s] = k
        return True

    def control(self, k: int, heard: int = 0) -> np.ndarray:
        """The controller's step at sample k on what is held, then the inverse; the act message (the
        controller's failure code and the inverse's in it), ``heard`` the in-neighbours' messages of
        sample k it had."""
        self._calls(agent_control, *self._control_args(k, heard))
        return self.out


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
                    help="this agent's listen endpoint, reachable by the others (default the spec's: "
                         "tcp/127.0.0.1:0, or tls/127.0.0.1:0 under a TLS plant)")  # fmt: skip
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
    # what the process built so far is never walked again, and no collection pauses a sample: what a
    # message handler allocates is freed by reference counting (no cycles)
    gc.freeze()
    gc.disable()
    bus = Bus(
        spec["deployment"],
        int(spec["token"]),
        spec["agent_listen"],
        spec["connect"],
        spec.get("zenoh"),
        spec.get("runtime", RUNTIME),
    )
    log = Log(6)  # (kind, k, sender, t_send, t_recv, used at sample)
    log_cpu = [0.0]  # the process's CPU time when it began to serve
    status = 0
    try:
        server = _Server(spec, me, bus, log, parent)
        t = os.times()
        log_cpu[0] = t.user + t.system
        status = server.serve()
    except Interrupted:
        status = 130
    except KeyboardInterrupt:
        status = 130
    finally:
        bus.close()  # no handler runs after this: the log is complete
        _write_log(spec, i, log, bus, log_cpu[0])
        tmp.cleanup()
    return status


def _write_log(spec: dict, i: int, log: Log, bus: Bus, cpu0: float) -> None:
    out = Path(spec["agents_dir"]) / f"agent-{i + 1:03d}.npz"
    arr = log.rows()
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


class _Server:
    """The agent's side of the run: each message handled in Zenoh's thread as it comes (under one lock),
    the main thread waiting for the end and, in real time, for the deadline of a sample not yet stepped."""

    def __init__(self, spec, me: AgentController, bus: Bus, log: Log, parent: int | None):
        self.me, self.bus, self.log, self.parent = me, bus, log, parent
        self.lockstep = spec["mode"] == "lockstep"
        self.period = spec["dt"] / spec["rate"] if not self.lockstep else 0.0
        self.wait_frac = spec["agent_deadline"]
        self.cond = threading.Condition(threading.Lock())
        self.status: int | None = None  # set when the run ends (the plant's stop: 0)
        self.heard: set[int] = set()
        self.k_meas = -1  # the sample of the measurement being served
        self.stepped = -1  # the last sample stepped
        self.step_at = 0.0  # realtime: when the sample k_meas is stepped at the latest (monotonic s)
        self.got: set[int] = set()  # in-neighbours whose message of sample k_meas is held
        self.n_in = len(me.in_nbrs)
        i = me.i
        drop = not self.lockstep  # real time: nothing waits, a message the link cannot take is dropped
        self.pub_msg, self.pub_act = bus.publisher("msg", i, drop=drop), bus.publisher("act", i, drop=drop)
        self.pub_ready = bus.publisher("ready", i)
        bus.subscribe("meas", i, on=self.on_measurement)
        bus.subscribe("ctl", on=self.on_control)
        for j in me.in_nbrs:
            bus.subscribe("msg", j, on=self.on_message)

    def on_control(self, kind, k, sender, t_send, t_recv, values) -> None:
        """The plant's probe or stop (Zenoh's thread)."""
        with self.cond:
            if self.status is not None or kind != KIND_CTL:
                return
            if k == CTL["stop"]:
                self.status = 0
                self.cond.notify()
            elif k == CTL["probe"]:
                self.bus.send(self.pub_msg, "msg", -1, self.me.i, _NONE)
                self.bus.send(self.pub_ready, "ready", 0, self.me.i, np.array([len(self.heard), self.n_in], float))

    def on_measurement(self, kind, k, sender, t_send, t_recv, values) -> None:
        """The agent's measurement of sample k (Zenoh's thread): its message sent at once; its control too
        if every in-neighbour's message of the sample is held already."""
        me = self.me
        with self.cond:
            if self.status is not None or kind != KIND_MEAS or k <= self.k_meas:
                return
            self.log.add(KIND_MEAS, k, -1, t_send, t_recv, k)
            self.k_meas = k
            self.bus.send(self.pub_msg, "msg", k, me.i, me.measure(values))
            # a neighbour's message of this sample may have come before the measurement (it is held already)
            held_k = me.held_k
            self.got = {j for s, j in enumerate(me.in_nbrs) if held_k[s] == k}
            if len(self.got) == self.n_in:
                self.bus.send(self.pub_act, "act", k, me.i, self._step())
            elif not self.lockstep:  # the main thread keeps the deadline of a sample not stepped (woken only then)
                self.step_at = time.monotonic() + self.wait_frac * self.period
                self.cond.notify()

    def on_message(self, kind, k, sender, t_send, t_recv, values) -> None:
        """An in-neighbour's message (Zenoh's thread): held; the control sent if it was the last one awaited
        for the sample being served."""
        me = self.me
        with self.cond:
            if self.status is not None or kind != KIND_MSG or sender not in me.slot:
                return
            if k < 0:  # a probe
                self.heard.add(sender)
                return
            km, stepped = self.k_meas, self.stepped
            pending = km > stepped
            use = km if (pending and k <= km) else max(stepped + 1, k)
            self.log.add(KIND_MSG, k, sender, t_send, t_recv, use)
            if me.hold(sender, k, values) and k == km:
                self.got.add(sender)
                if pending and len(self.got) == self.n_in:
                    self.bus.send(self.pub_act, "act", km, me.i, self._step())

    def _step(self) -> np.ndarray:
        """The controller's step on what is held (under the lock); returns the act message to send."""
        out = self.me.control(self.k_meas, len(self.got))
        self.stepped = self.k_meas
        return out

    def serve(self) -> int:
        """Wait for the end of the run (the plant's stop, its death, a handler's failure); in real time,
        step a sample whose in-neighbours' messages have not all come by its deadline.

        The control of such a sample is sent after the lock is released: a put may wait for Zenoh's
        thread, which may be waiting for the lock in a handler.
        """
        cond = self.cond
        while True:
            late = None
            with cond:
                if self.status is not None:
                    return self.status
                pending = self.k_meas > self.stepped
                wait = 1.0 if (self.lockstep or not pending) else self.step_at - time.monotonic()
                if wait > 0:
                    cond.wait(min(wait, 1.0))
                if self.bus.failure is not None:
                    raise self.bus.failure
                if self.parent is not None and os.getppid() != self.parent:
                    self.status = 4  # the plant process is gone
                elif not self.lockstep and self.k_meas > self.stepped and time.monotonic() >= self.step_at:
                    late = (self.k_meas, self._step().copy())
            if late is not None:
                self.bus.send(self.pub_act, "act", late[0], self.me.i, late[1])


if __name__ == "__main__":
    sys.exit(main())
