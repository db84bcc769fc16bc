"""Analytic (ideal ODE) plants: Example 1 (48) and the robot-arm twin of Example 2 (49).

Right-hand sides share one signature, ``rhs(t, x, u, params) -> x'`` with x of
shape (N, n) and u of shape (N,), so any stepper can integrate them.  Between
two control samples the input is held and the ODE is integrated by classical
RK4 with ``substeps`` steps per sample (fourth order; see tests for the measured
order and the agreement with ``solve_ivp``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "RobotArmParams",
    "numerical_mas_rhs",
    "robot_arm_rhs",
    "rk4_step",
    "AnalyticPlant",
]

Rhs = Callable[[float, np.ndarray, np.ndarray, object], np.ndarray]


def numerical_mas_rhs(t: float, x: np.ndarray, u: np.ndarray, params: object = None) -> np.ndarray:
    """Example 1 (48): n = 3 output-feedback MAS.  # (48)

    x1' = x2 + sin(y) + e^(−t);  x2' = x3 + y² + cos(t²)·sin(3t);  x3' = u + y·cos(y) + sin(−t)
    """
    y = x[:, 0]
    d = np.empty_like(x)
    d[:, 0] = x[:, 1] + np.sin(y) + np.exp(-t)
    d[:, 1] = x[:, 2] + y * y + np.cos(t * t) * np.sin(3.0 * t)
    d[:, 2] = u + y * np.cos(y) + np.sin(-t)
    return d


@dataclass(frozen=True)
class RobotArmParams:
    """Single-link arm of (49).

    J : total inertia about the axis, link and motor [kg·m²] (> 0).
    K : link mass [kg];  g : gravity [m/s²];  w : axis to centre of mass [m].
    angle_disturbance : amplitude of the 0.3·cos(πt) term on the angle equation [rad/s].
    torque_disturbance : amplitude of the 0.1·sin(πt) torque [N·m].
    frequency : ω of both disturbances [rad/s] (π in the paper).
    """

    J: float = 1.0
    K: float = 0.3
    g: float = 9.8
    w: float = 0.2
    angle_disturbance: float = 0.3
    torque_disturbance: float = 0.1
    frequency: float = float(np.pi)

    def __post_init__(self) -> None:
        if not self.J > 0:
            raise ValueError(f"robot arm J must be > 0, got {self.J}")


def robot_arm_rhs(t: float, x: np.ndarray, u: np.ndarray, p: RobotArmParams) -> np.ndarray:
    """Example 2 (49): x1' = x2 + 0.3cos(πt), x2' = (u − K g w sin x1 + 0.1 sin(πt)) / J.  # (49)"""
    d = np.empty_like(x)
    d[:, 0] = x[:, 1] + p.angle_disturbance * np.cos(p.frequency * t)
    d[:, 1] = (u - p.K * p.g * p.w * np.sin(x[:, 0]) + p.torque_disturbance * np.sin(p.frequency * t)) / p.J
    return d


def rk4_step(rhs: Rhs, t: float, x: np.ndarray, u: np.ndarray, params, h: float) -> np.ndarray:
    """One classical Runge–Kutta step of size h [s] with u held."""
    k1 = rhs(t, x, u, params)
    k2 = rhs(t + 0.5 * h, x + 0.5 * h * k1, u, params)
    k3 = rhs(t + 0.5 * h, x + 0.5 * h * k2, u, params)
    k4 = rhs(t + h, x + h * k3, u, params)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# -- compiled twins of the right-hand sides and of RK4 (numba) --------------------------------
# The numpy functions above are the reference; these compute the same expressions agent by
# agent without allocating, and tests hold them to the reference (tests/test_plants.py).
@njit(cache=True, error_model="numpy")
def _mas_rhs_nb(t, x, u, p, out):  # (48)
    for i in range(x.shape[0]):
        y = x[i, 0]
        out[i, 0] = x[i, 1] + math.sin(y) + math.exp(-t)
        out[i, 1] = x[i, 2] + y * y + math.cos(t * t) * math.sin(3.0 * t)
        out[i, 2] = u[i] + y * math.cos(y) + math.sin(-t)


@njit(cache=True, error_model="numpy")
def _arm_rhs_nb(t, x, u, p, out):  # (49); p = (J, K, g, w, a, c, ω)
    ang = p[4] * math.cos(p[6] * t)
    tq = p[5] * math.sin(p[6] * t)
    kgw = p[1] * p[2] * p[3]
    for i in range(x.shape[0]):
        out[i, 0] = x[i, 1] + ang
        out[i, 1] = (u[i] - kgw * math.sin(x[i, 0]) + tq) / p[0]


@njit(cache=True, error_model="numpy")
def _rk4_nb(rhs, t, x, u, p, h, substeps):
    """``substeps`` classical RK4 steps of size h, in place on x."""
    k1, k2, k3, k4, tmp = np.empty_like(x), np.empty_like(x), np.empty_like(x), np.empty_like(x), np.empty_like(x)
    N, n = x.shape
    for j in range(substeps):
        tj = t + j * h
        rhs(tj, x, u, p, k1)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + 0.5 * h * k1[i, c]
        rhs(tj + 0.5 * h, tmp, u, p, k2)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + 0.5 * h * k2[i, c]
        rhs(tj + 0.5 * h, tmp, u, p, k3)
        for i in range(N):
            for c in range(n):
                tmp[i, c] = x[i, c] + h * k3[i, c]
        rhs(tj + h, tmp, u, p, k4)
        for i in range(N):
            for c in range(n):
                x[i, c] = x[i, c] + (h / 6.0) * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])


_COMPILED = {"numerical_mas_rhs": _mas_rhs_nb, "robot_arm_rhs": _arm_rhs_nb}


def _packed(params) -> np.ndarray:
    if isinstance(params, RobotArmParams):
        p = params
        return np.array([p.J, p.K, p.g, p.w, p.angle_disturbance, p.torque_disturbance, p.frequency])
    return np.zeros(1)


class AnalyticPlant:
    """An ODE plant over N agents behind the :class:`~arms.plants.base.Plant` interface."""

    kind = "analytic"

    def __init__(self, rhs: Rhs, params, n_agents: int, order: int, substeps: int = 1, compiled: bool = True):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.rhs, self.params = rhs, params
        # the compiled twin of rhs, when there is one (same equations, no allocation)
        self._nb = _COMPILED.get(rhs.__name__) if compiled else None
        self._p = _packed(params)
        if self._nb is not None:  # compile (or load from cache) now, not inside a timed loop
            _rk4_nb(self._nb, 0.0, np.zeros((1, order)), np.zeros(1), self._p, 1e-3, 1)
        self.n_agents, self.order, self.substeps = n_agents, order, int(substeps)
        self._x = np.zeros((n_agents, order))
        self._u = np.zeros(n_agents)
        self.t = 0.0

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self._x = np.array(x0, dtype=float).reshape(self.n_agents, self.order)
        self.t = float(t0)

    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        h = dt / self.substeps
        u = np.asarray(u, float)
        if self._nb is not None:
            x = self._x.copy()
            _rk4_nb(self._nb, t, x, u, self._p, h, self.substeps)
        else:
            x = self._x
            for j in range(self.substeps):
                x = rk4_step(self.rhs, t + j * h, x, u, self.params, h)
        self._x, self._u, self.t = x, u, t + dt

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
