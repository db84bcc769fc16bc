"""The usual alternatives to the testbed's loop, built from the project's own laws.

1. :func:`solve_ivp_closed_loop`: the continuous-time closed loop of Example 2 (the plant's
   right-hand side, the controller's laws in rate form :func:`controllers.paper.rates`) integrated
   by ``scipy.integrate.solve_ivp`` (RK45).  In continuous time the inverse and the hysteresis
   cancel exactly (Lemma 1: H(H^I(u_d)) = u_d), and their states cannot be written as an explicit
   ODE anyway (v' needs u̇_d), so this model applies u = u_d, as the paper's analysis does.
2. :func:`plain_python_loop`: the same sampled-data loop with every law run as plain Python
   (``NUMBA_DISABLE_JIT=1``, in a subprocess): a Python loop over agents.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from arms.core.abi import call_broadcast, call_deliver
from arms.plants.analytic import eval_rhs
from arms.simulate import prepare
from controllers.paper import rates


def solve_ivp_closed_loop(scn, rtol: float, atol: float | None = None) -> dict:
    """Integrate the continuous closed loop of a robot-arm scenario; returns time, outputs, wall time."""
    prep = prepare(scn, "analytic")
    plant, built, net = prep.plant, prep.built, prep.network
    N, n = prep.n_agents, scn.order
    T, dt = scn.simulation.duration, scn.simulation.dt
    w = np.ascontiguousarray(net.weights, float)
    b = np.array(net.pinning, float)
    nS = built.S.size
    lead = np.zeros((N, 3))
    u_d = np.zeros(N)
    ctrl, deliver = prep.ctrl, prep.net  # the controller's broadcast and the network's deliver, as in the loop
    sent = np.zeros((N, built.message_size))
    recv = np.zeros((N, net.nbr_index.shape[1], built.message_size))
    age = np.zeros(recv.shape[:2])
    stats = np.zeros(max(1, net.stats_size))

    def rhs(t, Z):
        x = Z[: N * n].reshape(N, n)
        S = Z[N * n :].copy()  # rates() writes its scratch tail: never into the solver's own state
        meas = np.ascontiguousarray(x)
        call_broadcast(ctrl.broadcast, built.P, built.IP, S, meas, sent)
        y0, y0d = scn.leader_signal(np.array([t]))
        lead_sent = np.array([y0[0], y0d[0]])
        call_deliver(
            deliver.deliver, deliver.NP, deliver.INP, deliver.NS, 0, t, sent, lead_sent, recv, age, w, b, lead, stats
        )
        dS = np.zeros(nS)  # (the scratch fields of S have no rate)
        rates(built.P, built.IP, S, meas, recv, w, b, lead, u_d, dS)
        dx = eval_rhs(plant.rhs, plant.PP, plant.IPP, t, x, u_d)  # the plant's equation, with u = u_d (Lemma 1)
        return np.concatenate([dx.ravel(), dS])

    Z0 = np.concatenate([plant.state().ravel(), built.S])
    t_eval = np.arange(int(round(T / dt))) * dt
    rhs(0.0, Z0)  # compile (or load) the laws before the clock starts
    start = time.perf_counter()
    sol = solve_ivp(
        rhs, (0.0, T), Z0, method="RK45", rtol=rtol, atol=atol if atol is not None else rtol * 1e-3, t_eval=t_eval
    )
    wall = time.perf_counter() - start
    ok = bool(sol.success) and bool(np.all(np.isfinite(sol.y)))  # RK45 reports instead of raising
    y = sol.y[: N * n].reshape(N, n, -1)[:, 0, :].T if ok else None
    return {"time": sol.t, "y": y, "wall": wall, "success": ok, "nfev": int(sol.nfev), "message": sol.message}


_PLAIN = """
import json, sys
from arms.scenario import load_scenario
from arms.simulate import simulate
res = simulate(load_scenario(sys.argv[1], sys.argv[3:]), sys.argv[2], progress=False)
print(json.dumps({"wall": res.metrics["wall_time_s"], "steps": res.metrics["steps"], "ok": res.success}))
"""


def plain_python_loop(scenario: str, plant: str, sets: list[str]) -> dict:
    """The project's loop with every law as plain Python (NUMBA_DISABLE_JIT=1): wall time and steps."""
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    r = subprocess.run(
        [sys.executable, "-c", _PLAIN, scenario, plant, *sets], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(r.stdout.strip().splitlines()[-1])
