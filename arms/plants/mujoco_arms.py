"""The MuJoCo plant of Example 2: N single-link arms of ``assets/arm.xml`` composed with MjSpec.

Agent i (1-based, as in the paper) is the arm with the prefix ``armNN/`` (``arm01/hinge``,
``arm01/motor``, ``arm01/q``; three digits from N = 100 on).  Each arm's Bouc–Wen output u_i is
the control of its torque motor (gear 1).  The disturbances of (49):

- 0.1·sin(πt) is a joint torque (``qfrc_applied``);
- 0.3·cos(πt) acts on the angle equation, x1' = x2 + 0.3·cos(πt), which a rigid body cannot
  take as a force.  ``mujoco.angle_disturbance = "equivalent_torque"`` realises it exactly: with
  q the joint angle and q' = x2 + a·cos(ωt), (49) is J·q'' = u − K·g·w·sin q + c·sin(ωt) −
  J·a·ω·sin(ωt); so the body gets the extra torque −J·a·ω·sin(ωt) and the initial velocity
  q'(0) = x2(0) + a.  Then q(t) is the y(t) of (49), and x2 = q' − a·cos(ωt).  ``"none"`` leaves
  the term out of the physics plant (the analytic twin keeps it), to measure what it is worth.

Time-varying applied torques are evaluated at the middle of each physics step.  Reality
effects (``[reality]`` of the scenario): joint damping, Coulomb friction (frictionloss), a
torque limit (actuator forcerange), physics steps per control period; sensor noise and a
hysteresis mismatch are applied in the loop.  The engine is stepped as every MuJoCo plant is
(:mod:`arms.plants.mujoco`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from arms.core.abi import ADVANCE, MEASURE
from arms.core.jit import entry, f8_array, voidptr
from arms.core.layout import Field, Layout, Packing, item, part

from ..scene import arm_name, build_scene
from .mujoco import ENGINE_HEADER, EnginePlant, engine_warning, mj_step_c

__all__ = ["MujocoArmPlant", "PACKING"]

PACKING = Packing(
    "mujoco_arms",
    doc="The MuJoCo arms of Example 2 (``arms/plants/mujoco_arms.py``).",
    dims=("N", "nq", "nv", "nu"),
    header=(
        *ENGINE_HEADER,
        Field("substeps", doc="physics steps per control sample (``reality.physics_substeps``)"),
        Field(
            "equivalent_torque", doc="1: the cos term of (49) as its equivalent torque (``mujoco.angle_disturbance``)"
        ),
    ),
    arrays={
        "PP": Layout(
            Field("angle_disturbance", doc="a of a·cos(ωt) on the angle equation [rad/s]"),
            Field("torque_disturbance", doc="c of c·sin(ωt) [N·m]"),
            Field("frequency", doc="ω [rad/s]"),
            Field("J", "N", doc="inertia per arm [kg·m²]"),
        )
    },
    ints=Layout(
        Field("qadr", "N", doc="each arm's hinge in qpos"),
        Field("dadr", "N", doc="each arm's hinge in qvel"),
        Field("aid", "N", doc="each arm's motor"),
    ),
    int_array="IPP",
)
H, PF, IF = PACKING.head, PACKING.at("PP"), PACKING.at("IPP")


@entry(MEASURE)
def measure(PP, IPP, PS, t, x):
    """x_{i,1} = q_i, x_{i,2} = q_i' − a·cos(ωt) (the paper's coordinates)."""
    N = IPP[H.N]
    qpos = f8_array(IPP[H.qpos], IPP[H.nq])
    qvel = f8_array(IPP[H.qvel], IPP[H.nv])
    qadr, dadr = part(IPP, IPP, IF.qadr), part(IPP, IPP, IF.dadr)
    a, om = item(PP, IPP, PF.angle_disturbance), item(PP, IPP, PF.frequency)
    off = a * math.cos(om * t) if IPP[H.equivalent_torque] == 1 else 0.0
    for i in range(N):
        x[i, 0] = qpos[qadr[i]]
        x[i, 1] = qvel[dadr[i]] - off


@entry(ADVANCE)
def advance(PP, IPP, PS, u, t, dt, applied):
    """Apply u, step the physics ``substeps`` times over dt; returns 1 + the first warning raised, or 0."""
    N, sub = IPP[H.N], IPP[H.substeps]
    m, d = voidptr(IPP[H.model]), voidptr(IPP[H.data])
    ctrl = f8_array(IPP[H.ctrl], IPP[H.nu])
    qfrc = f8_array(IPP[H.qfrc_applied], IPP[H.nv])
    force = f8_array(IPP[H.actuator_force], IPP[H.nu])
    dadr, aid = part(IPP, IPP, IF.dadr), part(IPP, IPP, IF.aid)
    J = part(PP, IPP, PF.J)
    for i in range(N):
        ctrl[aid[i]] = u[i]
    h = dt / sub
    a, c, om = item(PP, IPP, PF.angle_disturbance), item(PP, IPP, PF.torque_disturbance), item(PP, IPP, PF.frequency)
    for j in range(sub):
        s = math.sin(om * (t + (j + 0.5) * h))
        for i in range(N):
            tau = c * s
            if IPP[H.equivalent_torque] == 1:
                tau -= J[i] * a * om * s
            qfrc[dadr[i]] = tau
        mj_step_c(m, d)
    for i in range(N):
        applied[i] = force[aid[i]]
    return engine_warning(IPP[H.warning])


class MujocoArmPlant(EnginePlant):
    """N arms in one MuJoCo model behind the :class:`~arms.core.contracts.Plant` interface."""

    order = 2
    measure = measure
    advance = advance

    def __init__(
        self,
        model: mujoco.MjModel,
        n_agents: int,
        *,
        J: float | np.ndarray,
        angle_disturbance: float,
        torque_disturbance: float,
        frequency: float,
        physics_substeps: int = 1,
        angle_mode: str = "equivalent_torque",
        timers: bool = False,
    ):
        super().__init__(model, n_agents, timers=timers)
        self.J = np.ascontiguousarray(np.broadcast_to(np.asarray(J, float), (n_agents,)))
        self.a, self.c, self.omega = angle_disturbance, torque_disturbance, frequency
        self.substeps = int(physics_substeps)
        self.angle_mode = angle_mode
        m = model
        arms = range(1, n_agents + 1)
        self.qadr = np.array([m.joint(arm_name("hinge", i, n_agents)).qposadr[0] for i in arms])
        self.dadr = np.array([m.joint(arm_name("hinge", i, n_agents)).dofadr[0] for i in arms])
        self.aid = np.array([m.actuator(arm_name("motor", i, n_agents)).id for i in arms])
        packed = PACKING.build(
            {"N": n_agents, "nq": m.nq, "nv": m.nv, "nu": m.nu},
            header={
                **self.addresses(),
                "substeps": self.substeps,
                "equivalent_torque": angle_mode == "equivalent_torque",
            },
            PP={
                "angle_disturbance": self.a,
                "torque_disturbance": self.c,
                "frequency": self.omega,
                "J": self.J,
            },
            IPP={"qadr": self.qadr, "dadr": self.dadr, "aid": self.aid},
        )
        self.PP, self.IPP = packed["PP"], packed["IPP"]

    @classmethod
    def from_scenario(cls, scn, n_agents: int) -> MujocoArmPlant:
        arm, dt, sub = scn.arm, scn.simulation.dt, scn.reality.physics_substeps
        model = build_scene(
            n_agents,
            J=arm.per_arm("J", n_agents),
            K=arm.per_arm("K", n_agents),
            g=arm.g,
            w=arm.per_arm("w", n_agents),
            link_length=arm.link_length,
            timestep=dt / sub,
            integrator=scn.mujoco.integrator,
            damping=scn.reality.damping,
            frictionloss=scn.reality.frictionloss,
            torque_limit=scn.reality.torque_limit,
            contacts=scn.mujoco.contacts,
        )
        return cls(
            model,
            n_agents,
            J=arm.per_arm("J", n_agents),
            angle_disturbance=arm.angle_disturbance,
            torque_disturbance=arm.torque_disturbance,
            frequency=arm.frequency,
            physics_substeps=sub,
            angle_mode=scn.mujoco.angle_disturbance,
            timers=scn.mujoco.timers,
        )

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        x0 = np.asarray(x0, float).reshape(self.n_agents, 2)
        offset = self.a * math.cos(self.omega * t0) if self.angle_mode == "equivalent_torque" else 0.0
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = t0
        self.data.qpos[self.qadr] = x0[:, 0]
        self.data.qvel[self.dadr] = x0[:, 1] + offset  # q' = x2 + a·cos(ωt)
        mujoco.mj_forward(self.model, self.data)
        self.t = t0
