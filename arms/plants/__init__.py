"""Plants: the analytic ODE models of the paper and the MuJoCo arms."""

from .analytic import AnalyticPlant, numerical_mas_rhs, rk4_step, robot_arm_rhs
from .base import Plant

__all__ = ["AnalyticPlant", "Plant", "numerical_mas_rhs", "robot_arm_rhs", "rk4_step"]
