"""Analytic (ideal ODE) plants: Example 1 (48) and the robot-arm twin of Example 2 (49).

Right-hand sides share one signature, ``rhs(t, x, u, params) -> x'`` with x of
shape (N, n) and u of shape (N,), so any stepper can integrate them.  Between
two control samples the input is held and the ODE is integrated by classical
RK4 with ``substeps`` steps per sample (fourth order; see tests for the measured
order and the agreement with ``solve_ivp``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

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


class AnalyticPlant:
    """An ODE plant over N agents behind the :class:`~arms.plants.base.Plant` interface."""

    kind = "analytic"

    def __init__(self, rhs: Rhs, params, n_agents: int, order: int, substeps: int = 1):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.rhs, self.params = rhs, params
        self.n_agents, self.order, self.substeps = n_agents, order, int(substeps)
        self._x = np.zeros((n_agents, order))
        self._u = np.zeros(n_agents)
        self.t = 0.0

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        self._x = np.array(x0, dtype=float).reshape(self.n_agents, self.order)
        self.t = float(t0)

    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        h = dt / self.substeps
        x = self._x
        for j in range(self.substeps):
            x = rk4_step(self.rhs, t + j * h, x, u, self.params, h)
        self._x, self._u, self.t = x, np.asarray(u, float), t + dt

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
