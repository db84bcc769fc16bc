"""The MJCF scene of N single-link arms (MuJoCo only: no compiled code, cheap to import).

``build_scene`` composes N prefixed copies of ``assets/arm.xml`` (agent i is ``armNN/``) into one
model; the MuJoCo plant (:mod:`arms.plants.mujoco_arms`) steps it, the recording
(:mod:`arms.recording`) takes its geometry from it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .paths import asset_dir

__all__ = ["build_arm_spec", "build_scene", "arm_name", "arm_prefix"]


def arm_prefix(i: int, n_arms: int) -> str:
    """The prefix of agent i (1-based): ``arm07/`` (``arm007/`` from 100 arms on)."""
    return f"arm{i:0{max(2, len(str(n_arms)))}d}/"


def arm_name(kind: str, i: int, n_arms: int) -> str:
    """MuJoCo name of element ``kind`` ("hinge", "motor", "q", "link", ...) of agent i (1-based)."""
    return arm_prefix(i, n_arms) + kind


def build_arm_spec(J: float = 1.0, K: float = 0.3, w: float = 0.2, link_length: float = 0.4) -> mujoco.MjSpec:
    """``assets/arm.xml`` with its inertial data set for (J, K, w).

    The link is a thin rod of length ``link_length`` with its centre of mass at w; the motor's
    share of the inertia is the joint armature, J − I_com − K·w².
    """
    spec = mujoco.MjSpec.from_file(str(asset_dir() / "arm.xml"))
    _set_inertia(spec.body("link"), spec.joint("hinge"), J, K, w, link_length)
    for g in spec.body("link").geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            g.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -link_length]
        elif g.type == mujoco.mjtGeom.mjGEOM_SPHERE:
            g.pos = [0.0, 0.0, -link_length]
    return spec


def _set_inertia(link, hinge, J: float, K: float, w: float, link_length: float) -> None:
    i_com = K * link_length**2 / 12.0
    armature = J - i_com - K * w**2
    if armature < 0:
        raise ValueError(f"J = {J} is smaller than the link's own inertia {i_com + K * w**2:.6g}")
    link.mass = K
    link.ipos = [0.0, 0.0, -w]
    link.inertia = [i_com, i_com, 1e-4]
    hinge.armature = armature


def build_scene(
    n_arms: int,
    *,
    J: float | np.ndarray = 1.0,
    K: float | np.ndarray = 0.3,
    g: float = 9.8,
    w: float | np.ndarray = 0.2,
    link_length: float = 0.4,
    timestep: float = 0.001,
    integrator: str = "RK4",
    damping: float = 0.0,
    frictionloss: float = 0.0,
    torque_limit: float = 0.0,
    spacing: float = 1.0,
    contacts: bool = False,
) -> mujoco.MjModel:
    """Compile a scene of ``n_arms`` prefixed copies of the arm (MjSpec attach).

    J, K and w take one value or one per arm.
    """
    if n_arms < 1:
        raise ValueError(f"n_arms must be >= 1, got {n_arms}")
    if not timestep > 0:
        raise ValueError(f"timestep must be > 0, got {timestep}")
    per = {k: np.broadcast_to(np.asarray(v, float), (n_arms,)) for k, v in (("J", J), ("K", K), ("w", w))}
    arm = build_arm_spec(float(per["J"][0]), float(per["K"][0]), float(per["w"][0]), link_length)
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
    # per binary digit of N, then give every element the name "armNN/NAME" (agent NN = 1..N).
    start = 0
    for k in reversed(range(n_arms.bit_length())):
        if n_arms >> k & 1:
            frame = scene.worldbody.add_frame(pos=[spacing * start, 0.0, 1.0])
            scene.attach(_doubled(arm, k, spacing), prefix=f"s{start}:", frame=frame)
            start += 1 << k

    def renamed(name: str) -> str:
        if not (name.startswith("s") and ":" in name):
            return name
        head, rest = name[1:].split(":", 1)
        digits, base = rest.split("a", 1)
        return arm_name(base, 1 + int(head) + (int(digits, 2) if digits else 0), n_arms)

    for kind in ("bodies", "joints", "geoms", "actuators", "sensors", "materials"):
        for el in getattr(scene, kind):
            el.name = renamed(el.name)
    for geom in scene.geoms:  # references by name follow the renamed elements
        geom.material = renamed(geom.material)
    for a in scene.actuators:
        a.target = renamed(a.target)
    for sn in scene.sensors:
        sn.objname = renamed(sn.objname)
    if any(np.any(v != v[0]) for v in per.values()):  # arms that differ from each other
        for i in range(1, n_arms + 1):
            _set_inertia(
                scene.body(arm_name("link", i, n_arms)),
                scene.joint(arm_name("hinge", i, n_arms)),
                float(per["J"][i - 1]),
                float(per["K"][i - 1]),
                float(per["w"][i - 1]),
                link_length,
            )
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
