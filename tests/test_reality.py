"""Reality effects of the MuJoCo plant: each is off by default and, when set, really acts."""

import numpy as np
import pytest

from arms.scenario import load_scenario
from arms.simulate import make_plant, simulate

FULL = ["simulation.store_every=1", "simulation.store_dtype=float64"]  # these tests read every sample


def _run(*sets, kind="mujoco", duration=1.0):
    return simulate(load_scenario("example2", [*FULL, *sets, f"simulation.duration={duration}"]), kind, progress=False)


@pytest.fixture(scope="module")
def ideal():
    return _run()


def test_effects_are_off_by_default():
    scn = load_scenario("example2")
    plant = make_plant(scn, "mujoco")
    m = plant.model
    assert np.all(m.dof_damping == 0) and np.all(m.dof_frictionloss == 0)
    assert not m.actuator_forcelimited.any()
    assert m.opt.timestep == scn.simulation.dt
    assert scn.reality.sensor_noise_std == 0 and scn.reality.hysteresis_mismatch is False


def test_model_parameters_reach_the_engine():
    scn = load_scenario(
        "example2",
        ["reality.damping=0.3", "reality.frictionloss=0.2", "reality.torque_limit=7.0", "reality.physics_substeps=4"],
    )
    m = make_plant(scn, "mujoco").model
    np.testing.assert_array_equal(m.dof_damping, 0.3)
    np.testing.assert_array_equal(m.dof_frictionloss, 0.2)
    assert m.actuator_forcelimited.all()
    np.testing.assert_array_equal(m.actuator_forcerange, [[-7.0, 7.0]] * 12)
    assert m.opt.timestep == pytest.approx(scn.simulation.dt / 4, rel=1e-15)


def test_torque_limit_clamps_the_applied_torque():
    res = _run("reality.torque_limit=10.0", duration=0.5)
    scn = res.scenario
    plant = make_plant(scn, "mujoco")
    plant.reset(np.zeros((12, 2)))
    plant.step(np.full(12, 50.0), 0.0, scn.simulation.dt)
    np.testing.assert_allclose(plant.applied_input(), 10.0)
    assert res.metrics["max_abs_torque"] > 10.0  # the command exceeds it; the engine clamps


@pytest.mark.parametrize(
    "setting",
    [
        "reality.damping=0.1",
        "reality.frictionloss=0.1",
        "reality.sensor_noise_std=0.001",
        "reality.hysteresis_mismatch=true",
    ],
)
def test_each_effect_changes_the_run(ideal, setting):
    extra = ["reality.plant_hysteresis.rho2=1.2"] if "mismatch" in setting else []
    res = _run(setting, *extra)
    assert res.success
    assert np.max(np.abs(res.signals["y"] - ideal.signals["y"])) > 1e-4
    if "mismatch" in setting:
        assert res.metrics["hysteresis_inverse_max_error"] > 1e-3  # Lemma 1 no longer holds
    else:
        assert res.metrics["hysteresis_inverse_max_error"] < 1e-8


def test_sensor_noise_corrupts_the_measurement_not_the_truth():
    """The controller sees y + n, the recorded y is the arms' true angle: replaying the engine open
    loop with the applied torques reproduces it bit for bit, and the noise recovered from the
    controllers' own z_{i,1} = H (y + n) − b y0 is the seeded white noise of std σ."""
    sigma = 0.01
    res = _run(f"reality.sensor_noise_std={sigma}", duration=0.5)
    assert res.success
    scn = res.scenario
    # the truth: the same plant, driven open loop by the recorded torques, gives the recorded y
    plant = make_plant(scn, "mujoco")
    plant.reset(res.signals["x"][0])
    dt = scn.simulation.dt
    for k in range(res.time.size):
        np.testing.assert_array_equal(plant.output(), res.signals["y"][k])
        plant.step(res.signals["u"][k], k * dt, dt)
    # the measurement: n = H^-1 (z1 − H y + b y0) is the seeded noise, draw for draw
    g = scn.graph()
    z1 = res.signals["z"][:, :, 0]
    noise = np.linalg.solve(g.H, (z1 - res.signals["y"] @ g.H.T + np.outer(res.signals["y0"], g.pinning)).T).T
    expected = np.random.default_rng([scn.simulation.seed, 1]).normal(0.0, sigma, noise.shape)
    np.testing.assert_allclose(noise, expected, atol=1e-10)
    assert noise.std() == pytest.approx(sigma, rel=0.05)


def test_analytic_plant_ignores_reality_effects(ideal):
    res = _run("reality.damping=0.5", "reality.sensor_noise_std=0.01", kind="analytic")
    ref = _run(kind="analytic")
    np.testing.assert_array_equal(res.signals["y"], ref.signals["y"])
