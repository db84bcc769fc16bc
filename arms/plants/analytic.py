"""Analytic (ideal ODE) plants: Example 1 (48) and the robot-arm twin of Example 2 (49).

Each model is one right-hand side ``rhs(PP, IPP, t, x, u, dx)`` over all agents (x of shape (N, n),
u of shape (N,)), compiled as an entry point of :mod:`arms.core.abi` and plain Python with
``NUMBA_DISABLE_JIT=1``; its parameters are laid out by :data:`ARM` (the robot arm's).  Between two
control samples the input is held and the ODE is
integrated by classical RK4 with ``plant.substeps`` steps per sample (fourth order; the tests
measure the order and the agreement with ``solve_ivp``).  The same :func:`rk4` serves the
compiled loop and :class:`AnalyticPlant`'s Python methods.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from arms.core.abi import RHS, no_advance, no_measure
from arms.core.contracts import ANALYTIC, CompiledPlant
from arms.core.jit import compiled, entry, law
from arms.core.layout import Field, Layout, Packed, Packing, item, part
from arms.core.section import FieldError, Section, doc

__all__ = [
    "RobotArm",
    "AnalyticPlant",
    "numerical_mas_rhs",
    "robot_arm_rhs",
    "rk4",
    "mas_rhs",
    "arm_rhs",
    "PAPER_EXAMPLE1_GAINS",
    "PAPER_EXAMPLE2_GAINS",
]

PerArm = float | list[float]


class RobotArm(Section, frozen=True):
    """``[arm]``: the single-link arm of (49).  J, K and w take one value or one per arm."""

    J: Annotated[PerArm, doc("total inertia about the axis, link and motor", "kg·m²")] = 1.0
    K: Annotated[PerArm, doc("link mass", "kg")] = 0.3
    g: Annotated[float, doc("gravitational acceleration", "m/s²"), msgspec.Meta(ge=0)] = 9.8
    w: Annotated[PerArm, doc("axis to the link's centre of mass", "m")] = 0.2
    link_length: Annotated[float, doc("visual/collision length of the link (MJCF)", "m"), msgspec.Meta(gt=0)] = 0.4
    angle_disturbance: Annotated[float, doc("amplitude of the cos(ωt) term on the angle equation", "rad/s")] = 0.3
    torque_disturbance: Annotated[float, doc("amplitude of the sin(ωt) torque", "N·m")] = 0.1
    frequency: Annotated[float, doc("ω of both disturbances", "rad/s")] = math.pi

    def check(self) -> None:
        for name in ("J", "K", "w"):
            if not np.all(np.asarray(getattr(self, name), float) > 0):
                raise FieldError((name,), "must be > 0")
        J, K, w = (np.asarray(getattr(self, k), float) for k in ("J", "K", "w"))
        own = K * self.link_length**2 / 12 + K * w**2
        if np.any(J < own):
            raise FieldError(("J",), f"smaller than the link's own inertia about the axis {float(np.max(own)):.6g}")

    def per_arm(self, name: str, n_agents: int) -> np.ndarray:
        v = np.asarray(getattr(self, name), float)
        if v.ndim and v.size != n_agents:
            raise FieldError((name,), f"has {v.size} entries: give one value or one per arm ({n_agents})")
        return np.ascontiguousarray(np.broadcast_to(v, (n_agents,)))

    def packed(self, n_agents: int) -> Packed:
        """PP and IPP of :func:`arm_rhs` (:data:`ARM`): the section's values by name, J, K, w per arm."""
        return ARM.build({"N": n_agents}, source=self, PP={k: self.per_arm(k, n_agents) for k in ("J", "K", "w")})


ARM = Packing(
    "robot_arm",
    doc="The robot arm of (49), analytic twin (``arms/plants/analytic.py``); the fields are the keys of ``[arm]``.",
    dims=("N",),
    arrays={
        "PP": Layout(
            Field("angle_disturbance", doc="a of a·cos(ωt) on the angle equation [rad/s]"),
            Field("torque_disturbance", doc="c of c·sin(ωt) [N·m]"),
            Field("frequency", doc="ω [rad/s]"),
            Field("g", doc="gravitational acceleration [m/s²]"),
            Field("J", "N", doc="inertia per arm [kg·m²]"),
            Field("K", "N", doc="link mass per arm [kg]"),
            Field("w", "N", doc="axis to centre of mass per arm [m]"),
        )
    },
    int_array="IPP",
)
AF = ARM.at("PP")


# -- the right-hand sides ----------------------------------------------------------------------------
@entry(RHS)
def mas_rhs(PP, IPP, t, x, u, dx):  # (48)
    """Example 1: x1' = x2 + sin(y) + e^(−t);  x2' = x3 + y² + cos(t²)·sin(3t);  x3' = u + y·cos(y) + sin(−t)."""
    for i in range(x.shape[0]):
        y = x[i, 0]
        dx[i, 0] = x[i, 1] + math.sin(y) + math.exp(-t)
        dx[i, 1] = x[i, 2] + y * y + math.cos(t * t) * math.sin(3.0 * t)
        dx[i, 2] = u[i] + y * math.cos(y) + math.sin(-t)


@entry(RHS)
def arm_rhs(PP, IPP, t, x, u, dx):  # (49)
    """Example 2: x1' = x2 + a·cos(ωt), x2' = (u − K g w sin x1 + c·sin(ωt)) / J, per arm."""
    N = x.shape[0]
    om = item(PP, IPP, AF.frequency)
    ang = item(PP, IPP, AF.angle_disturbance) * math.cos(om * t)
    tq = item(PP, IPP, AF.torque_disturbance) * math.sin(om * t)
    g = item(PP, IPP, AF.g)
    J, K, w = part(PP, IPP, AF.J), part(PP, IPP, AF.K), part(PP, IPP, AF.w)
    for i in range(N):
        kgw = K[i] * g * w[i]
        dx[i, 0] = x[i, 1] + ang
        dx[i, 1] = (u[i] - kgw * math.sin(x[i, 0]) + tq) / J[i]


@law
def rk4(rhs, PP, IPP, t, x, u, h, substeps, work):
    """``substeps`` classical RK4 steps of size h [s] with u held, in place on x (N, n).

    ``work`` (5, N, n) is scratch space.
    """
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    N, n = x.shape
    for j in range(substeps):
        tj = t + j * h
        rhs(PP, IPP, tj, x, u, k1)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + 0.5 * h * k1[i, c]
        rhs(PP, IPP, tj + 0.5 * h, tmp, u, k2)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + 0.5 * h * k2[i, c]
        rhs(PP, IPP, tj + 0.5 * h, tmp, u, k3)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + h * k3[i, c]
        rhs(PP, IPP, tj + h, tmp, u, k4)
        for i in range(N):
            for c in range(n):
                x[i, c] = x[i, c] + (h / 6.0) * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])


@law
def _eval(rhs, PP, IPP, t, x, u, dx):
    rhs(PP, IPP, t, x, u, dx)


NO_PARAMS, NO_INTS = np.zeros(1), np.zeros(1, np.int64)  # the PP, IPP of a right-hand side without parameters


def eval_rhs(rhs, PP: np.ndarray, IPP: np.ndarray, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The right-hand side ``rhs`` evaluated once from Python: (N, n) derivatives."""
    x = np.ascontiguousarray(x, dtype=float).reshape(np.shape(x)[0], -1)
    dx = np.empty_like(x)
    _eval(compiled(rhs), PP, IPP, float(t), x, np.ascontiguousarray(u, dtype=float), dx)
    return dx


def numerical_mas_rhs(t: float, x: np.ndarray, u: np.ndarray, params: object = None) -> np.ndarray:
    """(48) for every agent in the ``rhs(t, x, u, params)`` form (for ``solve_ivp`` and checks)."""
    return eval_rhs(mas_rhs, NO_PARAMS, NO_INTS, t, x, u)


def robot_arm_rhs(t: float, x: np.ndarray, u: np.ndarray, p: RobotArm) -> np.ndarray:
    """(49) for every arm in the ``rhs(t, x, u, params)`` form (for ``solve_ivp`` and checks)."""
    packed = p.packed(np.shape(x)[0])
    return eval_rhs(arm_rhs, packed["PP"], packed["IPP"], t, x, u)


class AnalyticPlant:
    """An ODE plant over N agents: one compiled right-hand side integrated by RK4."""

    kind = "analytic"

    def __init__(
        self, rhs, PP: np.ndarray, n_agents: int, order: int, substeps: int = 1, IPP: np.ndarray | None = None
    ):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.rhs, self.PP = rhs, np.ascontiguousarray(PP, dtype=float)
        self.IPP = NO_INTS if IPP is None else np.ascontiguousarray(IPP, dtype=np.int64)
        self.n_agents, self.order, self.substeps = n_agents, order, int(substeps)
        self.PS = np.zeros(n_agents * order)
        self._x = self.PS.reshape(n_agents, order)
        self._u = np.zeros(n_agents)
        self._work = np.zeros((5, n_agents, order))
        self.t = 0.0

    def compiled(self) -> CompiledPlant:
        return CompiledPlant(
            ANALYTIC,
            compiled(self.rhs),
            compiled(no_measure),
            compiled(no_advance),
            self.PP,
            self.IPP,
            self.PS,
            self._x,
            self.substeps,
            self._work,
        )

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self._x[...] = np.asarray(x0, dtype=float).reshape(self.n_agents, self.order)
        self.t = float(t0)

    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        self._u = np.ascontiguousarray(u, dtype=float)
        rk4(
            compiled(self.rhs),
            self.PP,
            self.IPP,
            float(t),
            self._x,
            self._u,
            dt / self.substeps,
            self.substeps,
            self._work,
        )
        self.t = t + dt

    def output(self) -> np.ndarray:
        return self._x[:, 0].copy()

    def state(self, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return self._x.copy()
        out[...] = self._x
        return out

    def applied_input(self) -> np.ndarray:
        return self._u

    def warnings(self) -> dict[str, int]:
        return {}


# -- the gains of the paper's examples: the defaults of a scenario of each model ----------------------
PAPER_EXAMPLE1_GAINS = {  # Example 1 (Sect. 4); delta0 and Γ_3 are the project's choices
    "rho": [12.0, 15.0, 13.0],
    "tau": [0.01, 0.01],
    "eps": 0.001,
    "sigma": [2.0, 2.0, 2.0],
    "gain": [1.0, 1.0, 1.0],
    "eta1": 1.5,
    "gamma1": 1.2,
    "l_gain": [5.0, 8.0, 4.0],
    "delta0": [0.1, 0.1, 0.1],
    "Q_diag": [1.0, 1.0, 1.0],
}
PAPER_EXAMPLE2_GAINS = {  # Example 2 (Sect. 4); delta0 is unused for n = 2
    "rho": [12.0, 18.0],
    "tau": [0.01],
    "eps": 0.001,
    "sigma": [2.0, 2.0],
    "gain": [1.0, 1.0],
    "eta1": 1.5,
    "gamma1": 1.2,
    "l_gain": [5.0, 8.0],
    "delta0": [0.1, 0.1],
    "Q_diag": [1.0, 1.0],
}


# The baselines' gains for the robot arm, from `arms tune` with the budget the tuned paper scheme had
# (80 trials on random:30 seeds 0..11, settled torque <= 20 N·m; docs/league.md):
# arms tune example2 --set "controller={kind='coop-observer'}" --topology random:30 --train-seeds 0:12 \
#     --test-seeds 1000:1020 --trials 80 --plant analytic --max-torque 20 --out runs/tune-ex2-coop-observer
COOP_OBSERVER_EXAMPLE2_GAINS = {  # trial 65 of 80: worst settled RMS 0.24 on the training graphs
    "c": 1.4922853450067213,
    "q": 8339.880755675104,
    "observer_bandwidth": 7.260441077444453,
    "lead_tau": 0.0057256089512972945,
}
COOP_NN_EXAMPLE2_GAINS = {  # the same command with kind='coop-nn': trial 70 of 80, worst 0.018
    "c": 112.08436862499984,
    "lam": 36.107631710067906,
    "F": 0.07509567003227398,
    "kappa": 0.018741914309683146,
    "observer_bandwidth": 7.7393810885337935,
    "lead_tau": 0.08005342512261626,
}


# Example 1's, by the same command on example1 (80 trials; no torque limit), runs/tune-ex1-<kind>:
COOP_OBSERVER_EXAMPLE1_GAINS = {  # trial 32 of 80: worst settled RMS 0.78 on the training graphs
    "c": 4.970610750588246,
    "q": 626.7143686390748,
    "observer_bandwidth": 27.711563343442858,
    "lead_tau": 0.033023466655574964,
}
COOP_NN_EXAMPLE1_GAINS = {  # trial 49 of 80: worst 0.23
    "c": 57.87464016193232,
    "lam": 3.2083299034718245,
    "F": 57.73406739333229,
    "kappa": 0.06515389195232786,
    "observer_bandwidth": 14.70638366914611,
    "lead_tau": 0.005533133499079558,
}


def make_numerical_mas(kind: str, scn, n_agents: int) -> AnalyticPlant:
    return AnalyticPlant(mas_rhs, NO_PARAMS, n_agents, 3, scn.plant.substeps)


def make_robot_arm(kind: str, scn, n_agents: int):
    if kind == "mujoco":
        from .mujoco_arms import MujocoArmPlant  # MuJoCo only when a run asks for it (arms.core.lazy)

        return MujocoArmPlant.from_scenario(scn, n_agents)
    packed = scn.arm.packed(n_agents)
    return AnalyticPlant(arm_rhs, packed["PP"], n_agents, 2, scn.plant.substeps, IPP=packed["IPP"])
