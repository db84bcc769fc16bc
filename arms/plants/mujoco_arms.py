"""The MuJoCo plant: N single-link arms of ``assets/arm.xml`` composed with MjSpec.

Each arm's Bouc–Wen output u_i (computed in the loop, :mod:`arms.simulate`) is
the control of its torque motor (gear 1).  The disturbances of (49):

- 0.1·sin(πt) is a joint torque (``qfrc_applied``);
- 0.3·cos(πt) acts on the angle equation, x1' = x2 + 0.3·cos(πt), which a rigid
  body cannot take as a force.  ``mujoco.angle_disturbance = "equivalent_torque"``
  realises it exactly: with q the joint angle and q' = x2 + a·cos(ωt), (49) is
  J·q'' = u − K·g·w·sin q + c·sin(ωt) − J·a·ω·sin(ωt); so the body gets the extra
  torque −J·a·ω·sin(ωt) and the initial velocity q'(0) = x2(0) + a.  Then q(t) is
  the y(t) of (49), and x2 = q' − a·cos(ωt).  ``"none"`` leaves the term out of
  the physics plant (the analytic twin keeps it), to measure what it is worth.

Time-varying applied torques are evaluated at the middle of each physics step.
Reality effects (``[reality]`` of the scenario): joint damping, Coulomb friction
(frictionloss), a torque limit (actuator forcerange), physics steps per control
period; sensor noise and a hysteresis mismatch are applied in the loop.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ..paths import asset_dir

__all__ = ["MujocoArmPlant", "build_arm_spec", "build_scene", "arm_name"]

WARNING_NAMES = {
    int(getattr(mujoco.mjtWarning, n)): n[len("mjWARN_") :].lower()
    for n in dir(mujoco.mjtWarning)
    if n.startswith("mjWARN_")
}


def arm_name(kind: str, i: int, n_arms: int) -> str:
    """MuJoCo name of element ``kind`` of arm i (0-based), as ``<replicate sep="/">`` names it."""
    width = max(2, len(str(n_arms - 1)))
    return f"arm/{kind}/{i:0{width}d}"


def build_arm_spec(J: float = 1.0, K: float = 0.3, w: float = 0.2, link_length: float = 0.4) -> mujoco.MjSpec:
    """``assets/arm.xml`` with its inertial data set for (J, K, w).

    The link is a thin rod of length ``link_length`` with its centre of mass at w; the
    motor's share of the inertia is the joint armature, J − I_com − K·w².
    """
    spec = mujoco.MjSpec.from_file(str(asset_dir() / "arm.xml"))
    link = spec.body("link")
    i_com = K * link_length**2 / 12.0
    armature = J - i_com - K * w**2
    if armature < 0:
        raise ValueError(f"J = {J} is smaller than the link's own inertia {i_com + K * w**2:.6g}")
    link.mass = K
    link.ipos = [0.0, 0.0, -w]
    link.inertia = [i_com, i_com, 1e-4]
    spec.joint("hinge").armature = armature
    for g in link.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            g.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -link_length]
        elif g.type == mujoco.mjtGeom.mjGEOM_SPHERE:
            g.pos = [0.0, 0.0, -link_length]
    return spec


def build_scene(
    n_arms: int,
    *,
    J: float = 1.0,
    K: float = 0.3,
    g: float = 9.8,
    w: float = 0.2,
    link_length: float = 0.4,
    timestep: float = 0.001,
    integrator: str = "RK4",
    damping: float = 0.0,
    frictionloss: float = 0.0,
    torque_limit: float = 0.0,
    spacing: float = 1.0,
    contacts: bool = False,
) -> mujoco.MjModel:
    """Compile a scene of ``n_arms`` prefixed copies of the arm (MjSpec attach)."""
    if n_arms < 1:
        raise ValueError(f"n_arms must be >= 1, got {n_arms}")
    if not timestep > 0:
        raise ValueError(f"timestep must be > 0, got {timestep}")
    arm = build_arm_spec(J, K, w, link_length)
    j = arm.joint("hinge")
    j.damping = [damping, 0.0, 0.0]  # mujoco 4: [linear, higher-order terms]
    j.frictionloss = frictionloss
    if torque_limit > 0:
        act = arm.actuator("motor")
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-torque_limit, torque_limit]
    scene = mujoco.MjSpec.from_file(str(asset_dir() / "world.xml"))
    scene.modelname = f"arms{n_arms}"
    scene.copy_during_attach = True
    scene.option.gravity = [0.0, 0.0, -g]
    scene.option.timestep = timestep
    scene.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    if contacts:
        scene.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    else:
        scene.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    # MjSpec.attach costs time proportional to what is already attached, so N single attaches
    # are quadratic (16 s at N = 1000).  Compose blocks of 2^k arms by doubling instead, one block
    # per binary digit of N, then give every element the <replicate> name "arm/NAME/i".
    start = 0
    for k in reversed(range(n_arms.bit_length())):
        if n_arms >> k & 1:
            frame = scene.worldbody.add_frame(pos=[spacing * start, 0.0, 1.0])
            scene.attach(_doubled(arm, k, spacing), prefix=f"s{start}:", frame=frame)
            start += 1 << k
    width = max(2, len(str(n_arms - 1)))

    def renamed(name: str) -> str:
        if not (name.startswith("s") and ":" in name):
            return name
        head, rest = name[1:].split(":", 1)
        digits, base = rest.split("a", 1)
        return f"arm/{base}/{int(head) + (int(digits, 2) if digits else 0):0{width}d}"

    for kind in ("bodies", "joints", "geoms", "actuators", "sensors", "materials"):
        for el in getattr(scene, kind):
            el.name = renamed(el.name)
    for g in scene.geoms:  # references by name follow the renamed elements
        g.material = renamed(g.material)
    for a in scene.actuators:
        a.target = renamed(a.target)
    for sn in scene.sensors:
        sn.objname = renamed(sn.objname)
    return scene.compile()


def _doubled(arm: mujoco.MjSpec, k: int, spacing: float) -> mujoco.MjSpec:
    """A spec of 2^k copies of ``arm`` in a row; copy j's names carry j in binary (MSB first)."""
    block = mujoco.MjSpec()
    block.copy_during_attach = True
    block.attach(arm, prefix="a", frame=block.worldbody.add_frame(pos=[0.0, 0.0, 0.0]))
    for level in range(k):
        twice = mujoco.MjSpec()
        twice.copy_during_attach = True
        for j in range(2):
            frame = twice.worldbody.add_frame(pos=[j * spacing * (1 << level), 0.0, 0.0])
            twice.attach(block, prefix=str(j), frame=frame)
        block = twice
    return block


def _as_slice(idx: np.ndarray):
    """A slice equal to the index array ``idx`` when it is a contiguous run, else ``idx``."""
    idx = np.asarray(idx)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


class MujocoArmPlant:
    """N arms in one MuJoCo model behind the :class:`~arms.plants.base.Plant` interface."""

    kind = "mujoco"
    order = 2

    def __init__(
        self,
        model: mujoco.MjModel,
        n_agents: int,
        *,
        J: float,
        angle_disturbance: float,
        torque_disturbance: float,
        frequency: float,
        physics_substeps: int = 1,
        angle_mode: str = "equivalent_torque",
    ):
        self.model, self.data = model, mujoco.MjData(model)
        self.n_agents = n_agents
        self.J, self.a, self.c, self.omega = J, angle_disturbance, torque_disturbance, frequency
        self.substeps = int(physics_substeps)
        self.angle_mode = angle_mode
        m = model
        self.qadr = np.array([m.joint(arm_name("hinge", i, n_agents)).qposadr[0] for i in range(n_agents)])
        self.dadr = np.array([m.joint(arm_name("hinge", i, n_agents)).dofadr[0] for i in range(n_agents)])
        self.aid = np.array([m.actuator(arm_name("motor", i, n_agents)).id for i in range(n_agents)])
        # Arms compose to contiguous addresses: slices are much cheaper than index arrays.
        self.qadr, self.dadr, self.aid = (_as_slice(a) for a in (self.qadr, self.dadr, self.aid))
        self._warn = self.data.warning.number  # live view of the warning counters
        self.t = 0.0

    @classmethod
    def from_scenario(cls, scn, n_agents: int) -> MujocoArmPlant:
        arm = scn.section("arm")
        dt = scn["simulation.dt"]
        sub = scn["reality.physics_substeps"]
        model = build_scene(
            n_agents,
            J=arm["J"],
            K=arm["K"],
            g=arm["g"],
            w=arm["w"],
            link_length=arm["link_length"],
            timestep=dt / sub,
            integrator=scn["mujoco.integrator"],
            damping=scn["reality.damping"],
            frictionloss=scn["reality.frictionloss"],
            torque_limit=scn["reality.torque_limit"],
            contacts=scn["mujoco.contacts"],
        )
        return cls(
            model,
            n_agents,
            J=arm["J"],
            angle_disturbance=arm["angle_disturbance"],
            torque_disturbance=arm["torque_disturbance"],
            frequency=arm["frequency"],
            physics_substeps=sub,
            angle_mode=scn["mujoco.angle_disturbance"],
        )

    # -- the disturbance of (49) in rigid-body form --------------------------------------
    def _velocity_offset(self, t: float) -> float:
        """q' − x2 = a·cos(ωt) in "equivalent_torque" mode, else 0."""
        return self.a * math.cos(self.omega * t) if self.angle_mode == "equivalent_torque" else 0.0

    def _disturbance_torque(self, t: float) -> float:
        tau = self.c * math.sin(self.omega * t)
        if self.angle_mode == "equivalent_torque":
            tau -= self.J * self.a * self.omega * math.sin(self.omega * t)
        return tau

    # -- Plant interface -------------------------------------------------------------------
    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        x0 = np.asarray(x0, float).reshape(self.n_agents, 2)
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = t0
        self.data.qpos[self.qadr] = x0[:, 0]
        self.data.qvel[self.dadr] = x0[:, 1] + self._velocity_offset(t0)
        mujoco.mj_forward(self.model, self.data)
        self.t = t0

    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        d = self.data
        d.ctrl[self.aid] = u
        h = dt / self.substeps
        for j in range(self.substeps):
            d.qfrc_applied[self.dadr] = self._disturbance_torque(t + (j + 0.5) * h)
            mujoco.mj_step(self.model, d)
        self.t = t + dt

    def output(self) -> np.ndarray:
        return self.data.qpos[self.qadr].copy()

    def state(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) state in the paper's coordinates (x2 = q' − a·cos(ωt)); into ``out`` if given."""
        d = self.data
        out = np.empty((self.n_agents, 2)) if out is None else out
        out[:, 0] = d.qpos[self.qadr]
        np.subtract(d.qvel[self.dadr], self._velocity_offset(self.t), out=out[:, 1])
        return out

    def applied_input(self) -> np.ndarray:
        return self.data.actuator_force[self.aid].copy()

    def warnings(self) -> dict[str, int]:
        """Non-zero MuJoCo warning counters, and ``state_reset`` if the engine reset the
        state (its clock no longer matches the loop's: MuJoCo resets silently on a bad qacc)."""
        out = {}
        if self._warn.any():
            out = {WARNING_NAMES.get(i, str(i)): int(c) for i, c in enumerate(self._warn) if c}
        if abs(self.data.time - self.t) > 1e-9 * max(1.0, abs(self.t)):
            out["state_reset"] = 1
        return out
