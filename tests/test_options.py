"""Each documented choice where the paper is silent is a key that really acts."""

import msgspec
import mujoco
import numpy as np
import pytest

from arms.scenario import load_scenario
from arms.simulate import make_plant, simulate
from controllers.observer import lyapunov_P


def _run(*sets, plant="analytic", duration=0.2):
    return simulate(load_scenario("example2", [*sets, f"simulation.duration={duration}"]), plant, progress=False)


def test_initial_xhat_choice():
    zero, measured = _run(), _run("initial.xhat=measured")
    np.testing.assert_array_equal(zero.signals["xhat"][0], 0.0)
    np.testing.assert_array_equal(measured.signals["xhat"][0, :, 0], measured.signals["y"][0])
    np.testing.assert_array_equal(measured.signals["xhat"][0, :, 1], 0.0)


def test_lyapunov_form_reaches_the_metrics():
    a, b = _run(duration=0.01), _run("controller.lyapunov_form=transposed", duration=0.01)
    np.testing.assert_allclose(a.metrics["lyapunov_P"], lyapunov_P([5.0, 8.0], form="eq13"))
    np.testing.assert_allclose(b.metrics["lyapunov_P"], [[0.1125, 0.0625], [0.0625, 1.2125]], atol=1e-12)


def test_settle_window_and_store_every():
    res = _run("simulation.settle_start=0.1", "simulation.store_every=7")
    assert res.metrics["settle_window"] == [0.1, 0.2]
    assert res.time.size == len(range(0, 200, 7))
    np.testing.assert_allclose(res.time, np.arange(0, 200, 7) * 1e-3)
    full = _run("simulation.settle_start=0.1")
    for key in ("rms_tracking_error_settled", "max_abs_control", "control_total_variation_per_s"):
        assert res.metrics[key] == full.metrics[key]  # metrics use every sample, whatever is stored


@pytest.mark.parametrize("on", [False, True])
def test_contacts_flag(on):
    plant = make_plant(load_scenario("example2", [f"mujoco.contacts={str(on).lower()}"]), "mujoco")
    disabled = bool(plant.model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT))
    assert disabled is not on


def test_delta0_acts_in_step_l_for_n3():
    """δ_{i,2,0} enters (29) only: with the same state, changing it moves u_d of (41) by exactly
    −Δ[δ tanh(z_{i,2} δ/ε)]/τ_{i,2} (through ᾱ_{i,2}' = (α_{i,2} − ᾱ_{i,2})/τ_{i,2})."""
    from harness import OneController

    from controllers.graph import random_digraph

    scn = load_scenario("example1")
    rng = np.random.default_rng(4)
    g = random_digraph(7, rng, extra_edge_prob=0.3)
    y = rng.normal(size=7)
    state = None
    u = {}
    for d in (0.1, 2.0):
        prm = msgspec.structs.replace(scn.controller, delta0=[0.1, d, 0.1], eps=0.05)
        c = OneController("paper", prm, g, 1e-3, 3)
        if state is None:
            state = {k: rng.normal(size=v.shape) * 0.3 for k, v in c.state.items()}
        for k, v in state.items():
            c.state[k][...] = v
        u[d], rec = c.step(y, 0.4, 0.1)
    z2 = rec[:, 1]
    eps, tau2 = 0.05, scn.controller.tau[1]
    robust = {d: d * np.tanh(z2 * d / eps) for d in (0.1, 2.0)}
    np.testing.assert_allclose(u[2.0] - u[0.1], -(robust[2.0] - robust[0.1]) / tau2, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(u[2.0] - u[0.1])) > 1.0
