"""What a registered controller builds for one run, and what it is given to build it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ControllerSetup", "BuiltController"]


@dataclass(frozen=True)
class ControllerSetup:
    """Everything a controller needs to pack itself for a run.

    n_agents, order : N and n.  dt : sample time [s].
    nbr_count : (N,) link slots in use per agent; n_slots : K, slots per agent (padded).
    bounds : (max |x|, max |u|, max |weight|) of the scenario's ``[bounds]``.
    initial : the scenario's ``[initial]`` section.  rng : the seeded generator, after x(0).
    y_initial : (N,) the measured outputs at t0.
    """

    n_agents: int
    order: int
    dt: float
    nbr_count: np.ndarray
    n_slots: int
    bounds: tuple[float, float, float]
    initial: Any
    rng: np.random.Generator
    y_initial: np.ndarray


@dataclass
class BuiltController:
    """A controller packed for a run: the kind, P, IP, S, named views of S, recorded signals."""

    kind: Any
    P: np.ndarray
    IP: np.ndarray
    S: np.ndarray
    state: dict[str, np.ndarray]
    signals: dict[str, int]
    message_size: int
    extra: dict = field(default_factory=dict)

    @property
    def width(self) -> int:
        """Recorded columns per agent and sample."""
        return int(sum(self.signals.values()))
