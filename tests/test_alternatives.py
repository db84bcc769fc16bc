"""The benchmark's alternative (the continuous closed loop in solve_ivp, benchmarks/alternatives.py)
runs the project's own laws: the sampled loop converges to it at first order in dt."""

import sys
from pathlib import Path

import numpy as np

from arms.scenario import load_scenario
from arms.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from alternatives import solve_ivp_closed_loop  # noqa: E402


def test_the_sampled_loop_converges_to_the_continuous_one_at_first_order():
    gaps = []
    for dt in (1e-3, 5e-4):
        scn = load_scenario("example2", ["simulation.duration=2", f"simulation.dt={dt}", "simulation.store_every=1"])
        ode = solve_ivp_closed_loop(scn, 1e-8)
        assert ode["success"]
        y = simulate(scn, "analytic", progress=False).signals["y"]
        gaps.append(np.abs(ode["y"] - y[: ode["y"].shape[0]]).max())
    assert gaps[0] < 0.1
    assert 1.8 < gaps[0] / gaps[1] < 2.2, gaps  # halving dt halves the gap: the ZOH sampling, O(dt)
