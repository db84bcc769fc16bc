"""What a plant is to the closed loop, and what a plant model registers.

A *plant model* (``plant.model`` in a scenario: ``numerical_mas``, ``robot_arm``, or a plug-in)
is the dynamics of one follower: its order n, its parameter section, the plant kinds it can run
on (``analytic``: the ideal ODE; ``mujoco``: the physics engine) and the defaults a scenario of
it needs (the gains of its example, its validation limits).  ``make(kind, scn, N)`` builds the
plant of a run.

A *plant* advances the N agents over one control period with the actuator torque u (the
Bouc–Wen output) held, and reports the state x in the paper's coordinates (x_{i,1} = y_i, ...).
Every plant offers the Python methods of :class:`Plant`; a plant may also offer a compiled form
(:class:`CompiledPlant`: a right-hand side the loop integrates, or an engine's measure/advance
entry points), and the closed loop then runs without Python per sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

__all__ = ["Plant", "PlantModel", "CompiledPlant", "ANALYTIC", "ENGINE"]

ANALYTIC, ENGINE = 0, 1  # CompiledPlant.mode


class CompiledPlant(NamedTuple):
    """A plant as the compiled loop takes it (see :mod:`controllers.abi`).

    mode : ANALYTIC (the loop integrates ``rhs`` by RK4 on the state ``x``) or ENGINE (the loop
        calls ``measure`` and ``advance``).
    rhs, measure, advance : entry points (the unused ones are :data:`arms.plants.NONE_RHS` etc.).
    PP, IPP, PS : the plant's packed parameters (float64, int64) and state.
    x : (N, n) the state of an analytic plant (a view of PS), or a scratch array.
    substeps : RK4 steps per control sample of an analytic plant.
    work : (5, N, n) RK4 scratch space of an analytic plant.
    """

    mode: int
    rhs: Any
    measure: Any
    advance: Any
    PP: np.ndarray
    IPP: np.ndarray
    PS: np.ndarray
    x: np.ndarray
    substeps: int
    work: np.ndarray


class Plant(Protocol):
    """The methods every plant offers to the closed loop."""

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

    # optional: ``hold()``, a context manager the loop enters for the whole run (e.g. a process-wide
    # engine setting the plant needs while it steps); without it, nothing is held


@dataclass(frozen=True)
class PlantModel:
    """A registered plant model.

    name : the ``plant.model`` value.
    order : n, the order of each follower.
    make : ``make(kind, scn, n_agents) -> Plant``.
    kinds : plant kinds it runs on; the first is the default of ``plant.default``.
    section : name of its parameter section in a scenario (e.g. ``"arm"``), or None.
    params : the Section type of that section.
    output_unit : unit of y (shown on figures and in validation rows).
    controller_defaults : ``{kind: {key: value}}``, the gains a scenario of this model takes
        where it gives none (the paper's example values).
    validate_defaults : limits of ``[validate]`` where a scenario gives none.
    has_arms : whether recordings draw it as arms in 3D.
    doc : one line.
    """

    name: str
    order: int
    make: Any
    kinds: tuple[str, ...] = ("analytic",)
    section: str | None = None
    params: Any = None
    output_unit: str = ""
    controller_defaults: dict = field(default_factory=dict)
    validate_defaults: dict = field(default_factory=dict)
    has_arms: bool = False
    doc: str = ""
