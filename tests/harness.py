"""Test helpers: drive one controller sample from Python with hand-made messages; load a script."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from arms.core.abi import LEAD, call_broadcast, call_step
from arms.core.contracts import ControllerSetup
from arms.core.jit import compiled
from arms.scenario import Bounds
from controllers import CONTROLLERS

BOUNDS = Bounds()  # the scenario's default [bounds]
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    """The module of ``scripts/NAME.py`` (not a package: loaded from its file, registered by its name)."""
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


class OneController:
    """A registered controller packed for ``graph`` (ideal messages), stepped one sample at a time."""

    def __init__(self, kind: str, prm, graph, dt: float, order: int, rng=None, bounds=BOUNDS):
        self.kind = CONTROLLERS.get(kind)
        self.graph = graph
        idx, w = graph.neighbours
        self.idx = np.ascontiguousarray(idx, np.int64)
        self.w = np.ascontiguousarray(w, float)
        self.count = (w > 0).sum(axis=1)
        N = graph.n_agents
        init = SimpleNamespace(W_std=0.0, M1_std=0.0, Delta1_std=0.0, xhat="zero")
        setup = ControllerSetup(
            N,
            order,
            dt,
            self.count,
            idx.shape[1],
            bounds,
            init,
            rng or np.random.default_rng(0),
            np.zeros(N),
            graph=graph,
        )
        self.built = self.kind.build(prm, setup)
        self.bcast, self.step_fn = (compiled(e) for e in self.kind.entries())

    @property
    def state(self) -> dict:
        return self.built.state

    def measured(self, y, x=None):
        meas = np.zeros((np.size(y), self.built.state["xhat"].shape[1])) if x is None else np.array(x, float)
        meas[:, 0] = y
        return meas

    def messages(self, y, x=None):
        b = self.built
        sent = np.zeros((np.size(y), b.message_size))
        call_broadcast(self.bcast, b.P, b.IP, b.S, self.measured(y, x), sent)
        return sent

    def step(self, y, y0, y0dot, *, x=None, sent=None, init=0):
        """One sample with every message delivered at once; returns (u_d, recorded (N, R)).

        ``x`` is the measured plant state (N, n) (column 0 is replaced by y); zeros by default."""
        b = self.built
        y = np.ascontiguousarray(y, float)
        sent = self.messages(y, x) if sent is None else sent
        recv = np.ascontiguousarray(sent[self.idx])
        N = y.size
        lead = np.zeros((N, 3))
        lead[:, LEAD.y0], lead[:, LEAD.y0dot] = y0, y0dot
        u_d = np.zeros(N)
        rec = np.zeros((N, max(b.width, 1)))
        call_step(
            self.step_fn,
            b.P,
            b.IP,
            b.S,
            0.0,
            self.measured(y, x),
            recv,
            np.zeros(self.idx.shape),
            self.w.copy(),
            np.array(self.graph.pinning, float),
            lead,
            u_d,
            rec,
            init,
        )
        return u_d, rec


# -- processes ------------------------------------------------------------------------------------
def processes() -> dict[int, tuple[int, str]]:
    """{pid: (parent pid, command line)} of every process on the machine (from /proc)."""
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                stat = fh.read()
            with open(f"/proc/{name}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if stat.rsplit(")", 1)[1].split()[0] != "Z":  # zombies are gone already
            out[int(name)] = (ppid, cmd)
    return out


def rerun_pids() -> set[int]:
    """PIDs of Rerun viewer binaries (rerun_cli/rerun) now running."""
    return {pid for pid, (_, cmd) in processes().items() if "rerun_cli/rerun" in cmd}


def descendants(pid: int) -> set[int]:
    procs = processes()
    found, frontier = set(), {pid}
    while frontier:
        kids = {p for p, (pp, _) in procs.items() if pp in frontier} - found
        found |= kids
        frontier = kids
    return found


def alive(pid: int) -> bool:
    return pid in processes()
