"""The one interface every plant offers to the closed loop.

A plant advances the N agents over one control period with the actuator torque u
(the Bouc–Wen output) held, and reports the outputs y and the state x in the
paper's coordinates (x_{i,1} = y_i, ...).  The analytic plants integrate the ODE
of the paper; the MuJoCo plant steps the physics engine.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Plant(Protocol):
    """Protocol of the analytic and MuJoCo plants."""

    kind: str
    n_agents: int
    order: int

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Set the state (N, n) in the paper's coordinates at time t0 [s]."""

    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        """Advance from t to t + dt [s] with torque/input u (N,) held."""

    def output(self) -> np.ndarray:
        """(N,) true outputs y_i = x_{i,1} at the current time."""

    def state(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, n) state in the paper's coordinates at the current time (written into ``out`` if given)."""

    def applied_input(self) -> np.ndarray:
        """(N,) the input the plant actually applied on the last step (after limits)."""

    def warnings(self) -> dict[str, int]:
        """Counts of the engine's warnings (empty for analytic plants)."""
