"""Analytic plants: RK4 order and agreement with solve_ivp; the MuJoCo arm against (49)."""

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from arms.paths import asset_dir
from arms.plants.analytic import AnalyticPlant, RobotArm, arm_rhs, mas_rhs, numerical_mas_rhs, robot_arm_rhs
from arms.plants.mujoco_arms import MujocoArmPlant
from arms.scene import arm_name, build_scene

RobotArmParams = RobotArm


def _analytic(rhs, params, N, n, substeps=1):
    """The analytic plant of (48) (params None) or (49) (params a RobotArm)."""
    if rhs is numerical_mas_rhs:
        return AnalyticPlant(mas_rhs, np.zeros(1), N, n, substeps)
    packed = params.packed(N)
    return AnalyticPlant(arm_rhs, packed["PP"], N, n, substeps, IPP=packed["IPP"])


def _reference(rhs, params, x0, u, T):
    n = x0.shape[1]
    sol = solve_ivp(
        lambda t, z: rhs(t, z.reshape(-1, n), u, params).ravel(),
        (0, T),
        x0.ravel(),
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
    )
    return sol.y[:, -1].reshape(-1, n)


@pytest.mark.parametrize("rhs, params, n", [(numerical_mas_rhs, None, 3), (robot_arm_rhs, RobotArmParams(), 2)])
def test_rk4_is_fourth_order_and_agrees_with_solve_ivp(rhs, params, n):
    rng = np.random.default_rng(0)
    x0 = rng.normal(scale=0.5, size=(3, n))
    u = rng.normal(size=3)
    T = 1.0
    ref = _reference(rhs, params, x0, u, T)
    errs = []
    hs = [0.04, 0.02, 0.01]
    for h in hs:
        plant = _analytic(rhs, params, 3, n)
        plant.reset(x0)
        for k in range(int(round(T / h))):
            plant.step(u, k * h, h)
        errs.append(np.max(np.abs(plant.state() - ref)))
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 3.7 < slope < 4.3  # classical RK4
    # at the default sample of 1 ms the plant is accurate to well below the tolerances used
    plant = _analytic(rhs, params, 3, n, substeps=4)
    plant.reset(x0)
    for k in range(1000):
        plant.step(u, k * 1e-3, 1e-3)
    assert np.max(np.abs(plant.state() - ref)) < 1e-11


def _scene(n=12, **kw):
    m = build_scene(n, **kw)
    return m, mujoco.MjData(m)


def test_mass_matrix_is_exactly_J_for_every_arm():
    for J in (1.0, 2.5):
        m, d = _scene(12, J=J)
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        assert np.max(np.abs(M - J * np.eye(12))) <= 1e-12
    m = mujoco.MjModel.from_xml_path(str(asset_dir() / "scene.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    assert np.max(np.abs(M - np.eye(12))) <= 1e-12


def test_qacc_equals_the_arm_equation_at_random_states():
    """MuJoCo's qacc = (τ − K g w sin q)/J at 100 random (q, q', τ) to 1e-9."""
    p = RobotArmParams()
    m, d = _scene(12)
    rng = np.random.default_rng(1)
    for _ in range(100):
        q, qd, tau = rng.uniform(-np.pi, np.pi, 12), rng.normal(scale=5, size=12), rng.normal(scale=20, size=12)
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, qd, tau
        mujoco.mj_forward(m, d)
        expected = (tau - p.K * p.g * p.w * np.sin(q)) / p.J
        np.testing.assert_allclose(d.qacc, expected, atol=1e-9, rtol=0)


def test_free_swing_under_constant_torque_matches_solve_ivp():
    p = RobotArmParams()
    m, d = _scene(3)
    tau = np.array([0.0, 0.3, -1.0])
    q0 = np.array([1.0, -0.5, 2.5])
    d.qpos[:] = q0
    d.ctrl[:] = tau
    for _ in range(10000):
        mujoco.mj_step(m, d)

    def rhs(t, z):
        q, w = z[:3], z[3:]
        return np.concatenate([w, (tau - p.K * p.g * p.w * np.sin(q)) / p.J])

    sol = solve_ivp(rhs, (0, 10), np.concatenate([q0, np.zeros(3)]), method="DOP853", rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(d.qpos - sol.y[:3, -1])) < 1e-8
    assert np.max(np.abs(d.qvel - sol.y[3:, -1])) < 1e-8


@pytest.mark.parametrize("name", ["arm.xml", "world.xml", "scene.xml", "built-12", "built-100", "built-effects"])
def test_every_asset_compiles_and_steps_without_warnings(name):
    if name.startswith("built"):
        kw = dict(damping=0.3, frictionloss=0.2, torque_limit=5.0) if name == "built-effects" else {}
        m = build_scene(100 if name == "built-100" else 12, **kw)
    else:
        m = mujoco.MjModel.from_xml_path(str(asset_dir() / name))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    for _ in range(2000):
        if m.nu:
            d.ctrl[:] = rng.normal(scale=10, size=m.nu)
        mujoco.mj_step(m, d)
    assert all(int(w.number) == 0 for w in d.warning)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))


def test_builder_equals_scene_xml():
    a = build_scene(12)
    b = mujoco.MjModel.from_xml_path(str(asset_dir() / "scene.xml"))
    for attr in ("nbody", "njnt", "nu", "nsensor", "ngeom"):
        assert getattr(a, attr) == getattr(b, attr)
    for i in range(12):
        assert a.joint(i).name == arm_name("hinge", i + 1, 12) == f"arm{i + 1:02d}/hinge"
        assert a.actuator(i).name == arm_name("motor", i + 1, 12)
        assert a.joint(i).name == b.joint(i).name and a.actuator(i).name == b.actuator(i).name
    for attr in ("body_mass", "body_inertia", "dof_armature", "body_ipos", "geom_size"):
        np.testing.assert_allclose(getattr(a, attr), getattr(b, attr), atol=1e-14)
    np.testing.assert_allclose(a.body_pos, b.body_pos, atol=1e-12)


def test_sensors_read_the_joint_state():
    m, d = _scene(12)
    rng = np.random.default_rng(3)
    d.qpos[:], d.qvel[:] = rng.normal(size=12), rng.normal(size=12)
    mujoco.mj_forward(m, d)
    for i in range(1, 13):
        assert d.sensor(arm_name("q", i, 12)).data[0] == d.qpos[m.joint(arm_name("hinge", i, 12)).qposadr[0]]
        assert d.sensor(arm_name("qdot", i, 12)).data[0] == d.qvel[m.joint(arm_name("hinge", i, 12)).dofadr[0]]


def _open_loop_gap(mode, dt, T=5.0, N=4):
    p = RobotArmParams()
    rng = np.random.default_rng(4)
    x0 = rng.normal(scale=0.5, size=(N, 2))
    m = build_scene(N, timestep=dt)
    mj = MujocoArmPlant(
        m,
        N,
        J=p.J,
        angle_disturbance=p.angle_disturbance,
        torque_disturbance=p.torque_disturbance,
        frequency=p.frequency,
        angle_mode=mode,
    )
    an = _analytic(robot_arm_rhs, p, N, 2, substeps=1)
    mj.reset(x0)
    an.reset(x0)
    worst = 0.0
    for k in range(int(round(T / dt))):
        t = k * dt
        u = np.sin(0.7 * t + np.arange(N))
        mj.step(u, t, dt)
        an.step(u, t, dt)
        worst = max(worst, float(np.max(np.abs(mj.state() - an.state()))))
    return worst


def test_mujoco_plant_realises_eq49_open_loop():
    """With the equivalent torque, the rigid body's state is the x of (49) under the same input;
    the only gap is the time-varying torque held at mid-step, second order in the step."""
    g1 = _open_loop_gap("equivalent_torque", 1e-3)
    g2 = _open_loop_gap("equivalent_torque", 5e-4)
    assert g1 < 2e-6
    assert 3.5 < g1 / g2 < 4.5  # O(h²)
    assert _open_loop_gap("none", 1e-3) > 0.05  # leaving the angle term out is a visible change


def _mas_numpy(t, x, u):
    """(48) written apart, over arrays."""
    y = x[:, 0]
    return np.stack(
        [
            x[:, 1] + np.sin(y) + np.exp(-t),
            x[:, 2] + y * y + np.cos(t * t) * np.sin(3 * t),
            u + y * np.cos(y) + np.sin(-t),
        ],
        axis=1,
    )


def _arm_numpy(t, x, u, J, K, w, g=9.8, a=0.3, c=0.1, om=np.pi):
    """(49) written apart, over arrays, with per-arm J, K, w."""
    return np.stack([x[:, 1] + a * np.cos(om * t), (u - K * g * w * np.sin(x[:, 0]) + c * np.sin(om * t)) / J], axis=1)


def test_right_hand_sides_equal_the_equations_written_apart():
    rng = np.random.default_rng(5)
    x3, x2, u = rng.normal(size=(7, 3)), rng.normal(size=(7, 2)), rng.normal(size=7)
    for t in (0.0, 0.37, 5.1):
        np.testing.assert_allclose(numerical_mas_rhs(t, x3, u), _mas_numpy(t, x3, u), rtol=1e-14, atol=1e-14)
        J, K, w = 1 + rng.random(7), 0.1 + 0.3 * rng.random(7), 0.05 + 0.2 * rng.random(7)
        arm = RobotArm(J=J.tolist(), K=K.tolist(), w=w.tolist())
        np.testing.assert_allclose(robot_arm_rhs(t, x2, u, arm), _arm_numpy(t, x2, u, J, K, w), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("n", [1, 5, 37, 300])
def test_large_scenes_are_composed_in_order_with_consistent_names(n):
    """The doubling composition gives arm i at x = i and wires its motor and sensors to its hinge."""
    m = build_scene(n)
    assert (m.njnt, m.nu, m.nsensor) == (n, n, 2 * n)
    for i in range(1, n + 1):
        hinge = m.joint(arm_name("hinge", i, n)).id
        assert m.body(arm_name("base", i, n)).pos[0] == pytest.approx(float(i - 1))
        assert m.actuator(arm_name("motor", i, n)).trnid[0] == hinge
        assert m.sensor(arm_name("q", i, n)).objid[0] == hinge
        assert m.sensor(arm_name("qdot", i, n)).objid[0] == hinge
    np.testing.assert_allclose(m.dof_armature, 1.0 - 0.004 - 0.012, rtol=1e-12)


_RENDER = """
import sys, numpy as np, mujoco
m = mujoco.MjModel.from_xml_path(sys.argv[1]); d = mujoco.MjData(m)
r = mujoco.Renderer(m, 360, 640)
cam = mujoco.MjvCamera(); cam.lookat[:] = [5.5, 0, 0.8]; cam.distance = 8; cam.azimuth = 90; cam.elevation = -10
out = []
for q in (np.zeros(12), np.linspace(-1, 1, 12)):
    d.qpos[:] = q; mujoco.mj_forward(m, d); r.update_scene(d, cam); out.append(r.render().copy())
np.save(sys.argv[2], np.stack(out))
"""


def test_scene_renders_offscreen_like_the_viewer_shows_it(tmp_path):
    """The visual model of scene.xml, rendered by MuJoCo itself (EGL, headless): twelve orange
    links across the picture, which move with the joints."""
    import os
    import subprocess
    import sys

    out = tmp_path / "img.npy"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run(
        [sys.executable, "-c", _RENDER, str(asset_dir() / "scene.xml"), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if r.returncode != 0:
        pytest.skip(f"no headless OpenGL (EGL) here: {r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}")
    imgs = np.load(out).astype(int)
    for img in imgs:
        orange = (img[..., 0] > 150) & (img[..., 1] > 60) & (img[..., 1] < 140) & (img[..., 2] < 80)
        cols = np.flatnonzero(orange.any(axis=0))
        assert orange.sum() > 50 and cols.max() - cols.min() > 0.6 * img.shape[1]
        # twelve separate links: runs of orange columns
        assert 1 + int(np.sum(np.diff(cols) > 15)) == 12  # links are ~50 px apart
    assert np.abs(imgs[0] - imgs[1]).mean() > 0.5  # the links moved with the joints


def test_mujoco_timers_are_off_during_a_run_and_restored_after():
    # MuJoCo's profiling timers read the clock ~10 times a step; the run sets a zero clock for its
    # duration (mujoco.timers = false) and puts back whatever callback was there; the physics
    # is the same either way
    import mujoco

    from arms import simulate as sim
    from arms.scenario import load_scenario

    held = {}
    orig = sim.prepare

    def keep(*a, **k):
        held["prep"] = p = orig(*a, **k)
        return p

    sim.prepare = keep
    try:
        off = sim.simulate(load_scenario("example2", ["simulation.duration=0.2"]), "mujoco", progress=False)
        d_off = held["prep"].plant.data
        on = sim.simulate(
            load_scenario("example2", ["simulation.duration=0.2", "mujoco.timers=true"]), "mujoco", progress=False
        )
        d_on = held["prep"].plant.data
    finally:
        sim.prepare = orig
    step = mujoco.mjtTimer.mjTIMER_STEP
    assert d_off.timer[step].number == d_on.timer[step].number == 200
    from arms.core.jit import JIT_DISABLED

    # (without numba there is no C clock to install: a Python one would cost more than the timers)
    assert (d_off.timer[step].duration == 0.0) != JIT_DISABLED and d_on.timer[step].duration > 0.0
    assert mujoco.get_mjcb_time() is None
    assert off.metrics["rms_tracking_error_total"] == on.metrics["rms_tracking_error_total"]
    np.testing.assert_array_equal(off["y"], on["y"])
