"""The compiled kernel computes the same closed loop as the numpy reference."""

import numpy as np
import pytest

from arms.scenario import ScenarioError, load_scenario
from arms.simulate import simulate


def _pair(scenario, plant, *sets, duration=3.0):
    sets = [*sets, f"simulation.duration={duration}"]
    a = simulate(load_scenario(scenario, [*sets, "simulation.backend=numba"]), plant, progress=False)
    b = simulate(load_scenario(scenario, [*sets, "simulation.backend=numpy"]), plant, progress=False)
    return a, b


@pytest.mark.parametrize(
    "scenario, plant, sets",
    [
        ("example2", "mujoco", []),
        ("example2", "analytic", []),
        ("example1", "analytic", []),
        ("example2", "analytic", ["controller.discretization=euler", "controller.w1_law=zero"]),
        ("example2", "analytic", ["controller.stepn_coupling=paper", "controller.w1_law=frozen"]),
        ("example1", "analytic", ["controller.phi.scale_width_with_dim=false", "controller.delta0=[0,1.0,0]"]),
        (
            "example2",
            "mujoco",
            [
                "reality.hysteresis_mismatch=true",
                "reality.plant_hysteresis.rho2=1.3",
                "reality.plant_hysteresis.chi=-0.2",
            ],
        ),
    ],
)
def test_kernel_equals_numpy_reference(scenario, plant, sets):
    a, b = _pair(scenario, plant, *sets)
    assert a.success and b.success
    drive = max(1.0, float(np.max(np.abs(b.signals["v"]))))
    for name, x in a.signals.items():
        y = b.signals[name]
        # rounding in v (of size |v|·1e-16) moves θ, u and u_d by as much
        scale = drive if name in ("u_d", "v", "u", "theta") else max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-10 * scale, name
    for key in ("rms_tracking_error_settled", "max_abs_control", "hysteresis_inverse_max_error"):
        assert a.metrics[key] == pytest.approx(b.metrics[key], rel=1e-8, abs=1e-12)


def test_kernel_reports_divergence_like_the_reference():
    a, b = _pair("example2", "analytic", "controller.rho=[1e5,1e5]", duration=1.0)
    assert not a.success and not b.success
    assert a.failure["signal"] == b.failure["signal"] and a.failure["agent"] == b.failure["agent"]
    assert a.time.size == b.time.size


def test_backend_choice():
    scn = load_scenario("example2", ["controller.inverse=euler", "simulation.duration=0.1"])
    res = simulate(scn, "analytic", progress=False)  # auto falls back to numpy
    assert res.time.size == 100
    with pytest.raises(ScenarioError, match="not available"):
        simulate(
            load_scenario(
                "example2", ["controller.inverse=euler", "simulation.backend=numba", "simulation.duration=0.1"]
            ),
            "analytic",
            progress=False,
        )
