"""The MuJoCo plant: N single-link arms of ``assets/arm.xml`` composed with MjSpec.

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
hysteresis mismatch are applied in the loop.

The compiled loop steps the engine without Python: :func:`advance` writes the controls and
calls MuJoCo's C function ``mj_step`` directly (numba links it from ``libmujoco``), reading and
writing ``mjData`` through the addresses of its arrays.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
from contextlib import contextmanager
from typing import Annotated, Literal

import llvmlite.binding as llvm
import mujoco
import numba
import numpy as np
from numba import types

from controllers._jit import JIT_DISABLED, entry, f8_array, i4_array, voidptr
from controllers.abi import ADVANCE, MEASURE
from controllers.section import Section, doc

from ..scene import arm_name, arm_prefix, build_arm_spec, build_scene  # noqa: F401  (re-exported)
from .base import ENGINE, CompiledPlant

__all__ = ["MujocoArmPlant", "MujocoOptions", "build_arm_spec", "build_scene", "arm_name", "arm_prefix"]

WARNING_NAMES = {
    int(getattr(mujoco.mjtWarning, n)): n[len("mjWARN_") :].lower()
    for n in dir(mujoco.mjtWarning)
    if n.startswith("mjWARN_")
}
N_WARNINGS = len(WARNING_NAMES)

_LIB = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
if _LIB:
    llvm.load_library_permanently(_LIB[0])
mj_step_c = types.ExternalFunction("mj_step", types.void(types.voidptr, types.voidptr))


class MujocoOptions(Section, frozen=True):
    """``[mujoco]``: how the physics engine realises (49)."""

    angle_disturbance: Annotated[
        Literal["equivalent_torque", "none"], doc("how the cos term of (49) enters the rigid body")
    ] = "equivalent_torque"
    contacts: Annotated[bool, doc("collision detection (the arms cannot touch anything; off saves ~1/3)")] = False
    integrator: Annotated[Literal["RK4", "Euler", "implicitfast", "implicit"], doc("MuJoCo integrator")] = "RK4"
    timers: Annotated[
        bool,
        doc(
            "MuJoCo's profiling timers (mjData.timer) during the run; off, the engine's clock reads"
            " (~10 % of a step here) are skipped (the testbed does not read them)"
        ),
    ] = False


# -- the compiled engine step ---------------------------------------------------------------------
def _zero_clock():
    """A clock for MuJoCo's profiling timers that always reads 0 (timers off, no clock reads)."""
    return 0.0


_NO_CLOCK: list = []


def _no_clock():
    """``_zero_clock`` compiled as a C function pointer (once per process), or None without numba."""
    if JIT_DISABLED:
        return None  # a Python callback would cost more than the clock it replaces
    if not _NO_CLOCK:
        compiled = numba.cfunc(types.float64(), cache=True)(_zero_clock)
        _NO_CLOCK.append((compiled, ctypes.cast(compiled.address, ctypes.CFUNCTYPE(ctypes.c_double))))
    return _NO_CLOCK[0][1]


# IPP: [m, d, qpos, qvel, ctrl, qfrc_applied, actuator_force, warning counters (addresses),
#       nq, nv, nu, N, substeps, equivalent_torque, qadr[N], dadr[N], aid[N]]
# PP:  [a, c, ω, J_1..J_N]
_HEAD = 14


@entry(MEASURE)
def measure(PP, IPP, PS, t, x):
    """x_{i,1} = q_i, x_{i,2} = q_i' − a·cos(ωt) (the paper's coordinates)."""
    N = IPP[11]
    qpos = f8_array(IPP[2], IPP[8])
    qvel = f8_array(IPP[3], IPP[9])
    off = PP[0] * math.cos(PP[2] * t) if IPP[13] == 1 else 0.0
    for i in range(N):
        x[i, 0] = qpos[IPP[_HEAD + i]]
        x[i, 1] = qvel[IPP[_HEAD + N + i]] - off


@entry(ADVANCE)
def advance(PP, IPP, PS, u, t, dt, applied):
    """Apply u, step the physics ``substeps`` times over dt; returns 1 + the first warning raised, or 0."""
    N, sub = IPP[11], IPP[12]
    m, d = voidptr(IPP[0]), voidptr(IPP[1])
    ctrl = f8_array(IPP[4], IPP[10])
    qfrc = f8_array(IPP[5], IPP[9])
    force = f8_array(IPP[6], IPP[10])
    warn = i4_array(IPP[7], 2 * N_WARNINGS)
    for i in range(N):
        ctrl[IPP[_HEAD + 2 * N + i]] = u[i]
    h = dt / sub
    a, c, om = PP[0], PP[1], PP[2]
    for j in range(sub):
        s = math.sin(om * (t + (j + 0.5) * h))
        for i in range(N):
            tau = c * s
            if IPP[13] == 1:
                tau -= PP[3 + i] * a * om * s
            qfrc[IPP[_HEAD + N + i]] = tau
        mj_step_c(m, d)
    for i in range(N):
        applied[i] = force[IPP[_HEAD + 2 * N + i]]
    for k in range(N_WARNINGS):
        if warn[2 * k + 1] != 0:  # mjWarningStat = {lastinfo, number}
            return k + 1
    return 0


class MujocoArmPlant:
    """N arms in one MuJoCo model behind the :class:`~arms.plants.base.Plant` interface."""

    kind = "mujoco"
    order = 2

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
        self.model, self.data = model, mujoco.MjData(model)
        self.n_agents = n_agents
        self.J = np.ascontiguousarray(np.broadcast_to(np.asarray(J, float), (n_agents,)))
        self.a, self.c, self.omega = angle_disturbance, torque_disturbance, frequency
        self.substeps = int(physics_substeps)
        self.angle_mode = angle_mode
        self.timers = bool(timers)
        m = model
        arms = range(1, n_agents + 1)
        self.qadr = np.array([m.joint(arm_name("hinge", i, n_agents)).qposadr[0] for i in arms])
        self.dadr = np.array([m.joint(arm_name("hinge", i, n_agents)).dofadr[0] for i in arms])
        self.aid = np.array([m.actuator(arm_name("motor", i, n_agents)).id for i in arms])
        self._warn = self.data.warning.number  # live view of the warning counters
        self.t = 0.0
        d = self.data
        self.PP = np.concatenate([[self.a, self.c, self.omega], self.J])
        equivalent = 1 if angle_mode == "equivalent_torque" else 0
        head = [
            m._address,
            d._address,
            d.qpos.ctypes.data,
            d.qvel.ctypes.data,
            d.ctrl.ctypes.data,
            d.qfrc_applied.ctypes.data,
            d.actuator_force.ctypes.data,
            self._warn.ctypes.data - 4,
            m.nq,
            m.nv,
            m.nu,
            n_agents,
            self.substeps,
            equivalent,
        ]
        self.IPP = np.array([*head, *self.qadr, *self.dadr, *self.aid], dtype=np.int64)
        assert len(head) == _HEAD and self._warn.strides == (8,) and self._warn.size == N_WARNINGS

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

    @contextmanager
    def hold(self):
        """While the loop runs: MuJoCo's timers off unless ``timers`` (``mjcb_time`` is one callback
        per process; the previous one is restored after the run, also on failure)."""
        clock = None if self.timers else _no_clock()
        if clock is None:
            yield
            return
        previous = mujoco.get_mjcb_time()
        mujoco.set_mjcb_time(clock)
        try:
            yield
        finally:
            mujoco.set_mjcb_time(previous)

    def compiled(self) -> CompiledPlant | None:
        """The compiled form (None under NUMBA_DISABLE_JIT: the Python methods step the engine)."""
        if JIT_DISABLED:
            return None
        from . import NONE_RHS

        scratch = np.zeros((self.n_agents, 2))
        return CompiledPlant(
            ENGINE,
            NONE_RHS,
            measure.compiled,
            advance.compiled,
            self.PP,
            self.IPP,
            np.zeros(1),
            scratch,
            1,
            np.zeros((5, 1, 1)),
        )

    # -- Plant interface (Python) ------------------------------------------------------------
    def _velocity_offset(self, t: float) -> float:
        """q' − x2 = a·cos(ωt) in "equivalent_torque" mode, else 0."""
        return self.a * math.cos(self.omega * t) if self.angle_mode == "equivalent_torque" else 0.0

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
            s = math.sin(self.omega * (t + (j + 0.5) * h))
            tau = self.c * s
            if self.angle_mode == "equivalent_torque":
                tau = tau - self.J * self.a * self.omega * s
            d.qfrc_applied[self.dadr] = tau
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
        """Non-zero MuJoCo warning counters, and ``state_reset`` if the engine reset the state
        (its clock no longer matches the loop's: MuJoCo resets silently on a bad qacc)."""
        out = {}
        if self._warn.any():
            out = {WARNING_NAMES.get(i, str(i)): int(c) for i, c in enumerate(self._warn) if c}
        if abs(self.data.time - self.t) > 1e-9 * max(1.0, abs(self.t)):
            out["state_reset"] = 1
        return out
