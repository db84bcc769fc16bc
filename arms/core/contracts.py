"""What a plug-in is: the contracts of a controller kind, a network model and a plant model.

Each registry (``controllers.CONTROLLERS``, ``arms.network.NETWORKS``, ``arms.plants.PLANTS``)
checks what it finds against its contract here once, on first lookup, so a plug-in that lacks a
member fails with one line naming it.  The compiled side of each contract (the entry-point
signatures) is :mod:`arms.core.abi`; the packing of its arrays, :mod:`arms.core.layout`.

- A **controller kind** (:class:`ControllerKind`) has a parameter section (a
  :class:`ControllerSection` whose msgspec tag is the value of ``controller.kind``), entry points
  ``broadcast`` and ``step``, and ``build`` that packs them for a run (:class:`ControllerSetup` in,
  :class:`BuiltController` out).  :class:`ControllerKindBase` gives the optional members.
- A **network model** (:class:`NetworkModel`) has its own section (a :class:`NetworkSection`
  tagged by ``network.model``: the keys of ``[network]`` are that model's) and ``build``, which
  gives a :class:`BuiltNetwork` with its ``deliver`` entry point.
- A **plant model** (:class:`PlantModel`) makes a :class:`Plant` for a run; a plant may offer a
  compiled form (:class:`CompiledPlant`).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal, NamedTuple, Protocol, runtime_checkable

import msgspec
import numpy as np

from .registry import RegistryError
from .section import Section, doc

__all__ = [
    "ControllerSection",
    "ControllerSetup",
    "BuiltController",
    "ControllerKind",
    "ControllerKindBase",
    "check_controller",
    "NetworkSection",
    "NetworkModel",
    "BuiltNetwork",
    "check_network",
    "Plant",
    "PlantModel",
    "CompiledPlant",
    "check_plant_model",
    "ANALYTIC",
    "ENGINE",
]


# =============================================================================================
# Controllers
# =============================================================================================
class ControllerSection(Section, frozen=True, tag_field="kind"):
    """Base of the ``[controller]`` section of every registered controller (``kind`` selects it).

    ``inverse`` is the controller-side hysteresis inverse, common to every controller: the exact
    discrete inverse (6)–(7), (7) by forward Euler (a negative control), or none (v = u_d/ρ1).
    """

    inverse: Annotated[
        Literal["exact", "euler", "none"],
        doc("controller-side hysteresis inverse: exact discrete (6)–(7), (7) by forward Euler, or none (v = u_d/ρ1)"),
    ] = "exact"
    resilience: Annotated[
        Literal["none", "wmsr"],
        doc(
            "filter the neighbours' messages before the laws: W-MSR discards, per entry, up to resilience_f values "
            "above the agent's own and resilience_f below (arms/attacks/laws.py); the leader is trusted"
        ),
    ] = "none"
    resilience_f: Annotated[int, doc("F of the W-MSR filter (>= 1 with resilience = 'wmsr')"), msgspec.Meta(ge=0)] = 0
    resilience_by: Annotated[
        Literal["link", "entry"],
        doc(
            "W-MSR per link (ranked by the output entry; a dropped neighbour's link down for the sample, out of "
            "every law), or per message entry (a dropped value replaced by the agent's own; docs/resilience.md)"
        ),
    ] = "link"

    @property
    def kind(self) -> str:
        """The registry name of this controller (the section's msgspec tag)."""
        return type(self).__struct_config__.tag

    def min_time_constant(self) -> float | None:
        """The smallest time constant of the laws (the sample time may not exceed it), or None."""
        return None

    def leader_pinning(self, pinning):
        """The pinning weights b_i the controller hears the leader with, from the graph's (N,): the
        network model delivers the leader's messages on exactly these links (default: the graph's)."""
        return pinning


@dataclass(frozen=True)
class ControllerSetup:
    """Everything a controller needs to pack itself for a run.

    n_agents, order : N and n.  dt : sample time [s].
    nbr_count : (N,) link slots in use per agent; n_slots : K, slots per agent (padded).
    bounds : the scenario's ``[bounds]`` (``max_abs_state``, ``max_abs_control``, ``max_abs_weight``).
    initial : the scenario's ``[initial]`` section.  rng : the seeded generator, after x(0).
    y_initial : (N,) the measured outputs at t0.
    graph : the communication graph (:class:`controllers.graph.Graph`): for a design rule that needs
    it at build time (global knowledge of the designer, never of an agent at run time).
    """

    n_agents: int
    order: int
    dt: float
    nbr_count: np.ndarray
    n_slots: int
    bounds: Any
    initial: Any
    rng: np.random.Generator
    y_initial: np.ndarray
    graph: Any = None

    def initial_estimate(self, xhat: np.ndarray) -> None:
        """x̂_i(0) of an observer, in place, as ``[initial] xhat`` says: 0, or y_i(0) in its first entry."""
        xhat[...] = 0.0
        if self.initial.xhat == "measured":
            xhat[:, 0] = self.y_initial


@dataclass
class BuiltController:
    """A controller packed for a run: the kind, P, IP, S, named views of S, recorded signals.

    state : named views of the state S (what failure messages and tests read).
    signals : recorded columns per agent and sample, by name (in the order of ``rec``).
    extra : anything else the kind keeps for the run.
    """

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

    @classmethod
    def of(cls, kind: Any, packed: Any, state: dict, signals: dict, message_size: int) -> BuiltController:
        """The built controller of a :class:`arms.core.layout.Packed` with arrays P, IP and S."""
        return cls(kind, packed["P"], packed["IP"], packed["S"], state, signals, message_size, {"packed": packed})


@runtime_checkable
class ControllerKind(Protocol):
    """A registered ``controller.kind``.

    name : its registry name.  Params : its section type (a :class:`ControllerSection`).
    defaults_from : the key of a plant model's ``controller_defaults`` it takes its gains from
        (None: its own name).
    state_signals : names of the state signals its failure codes number (0, 1, ...).
    estimate : the recorded signal holding its estimate of x (observer-error metrics), or None.
    """

    name: str
    Params: type
    defaults_from: str | None
    state_signals: tuple[str, ...]
    estimate: str | None

    def message_size(self, order: int) -> int:
        """Values per message a follower broadcasts, for plants of order n."""

    def signals(self, order: int) -> dict[str, int]:
        """The recorded signals per agent and sample, name -> columns, in the order of ``rec``."""

    def entries(self) -> tuple[Any, Any]:
        """(broadcast, step) entry points (:func:`arms.core.jit.entry`)."""

    def build(self, prm: Any, setup: ControllerSetup) -> BuiltController:
        """Pack ``prm`` for a run and draw the initial state."""

    def metrics(self, prm: Any) -> dict:
        """Extra entries of metrics.json."""

    def tuning_space(self, order: int, dt: float) -> list:
        """The design parameters ``arms tune`` searches (``arms.core.section.Dimension``); [] if none."""

    def tuning_sets(self, values: dict, order: int) -> list[str]:
        """Scenario overrides (``--set`` strings) for a point of :meth:`tuning_space`."""


class ControllerKindBase:
    """The optional members of a :class:`ControllerKind`, for a plug-in to inherit."""

    defaults_from: ClassVar[str | None] = None
    state_signals: ClassVar[tuple[str, ...]] = ()
    estimate: ClassVar[str | None] = None

    def metrics(self, prm: Any) -> dict:
        return {}

    def tuning_space(self, order: int, dt: float) -> list:
        return []

    def tuning_sets(self, values: dict, order: int) -> list[str]:
        return [f"controller.{k}={float(v)!r}" for k, v in values.items()]

    def message_derivatives(self, order: int) -> tuple[int, ...]:
        """For each entry of a message, the entry that holds its time derivative, or −1: what a
        receiver-side predictor (``network.predictor``) extrapolates each entry by.  Default: none."""
        return (-1,) * self.message_size(order)


def _instance(obj: Any, what: str, name: str) -> Any:
    """A class named where an instance is meant is instantiated (without arguments)."""
    if inspect.isclass(obj):
        try:
            return obj()
        except TypeError as exc:
            raise RegistryError(f"{what} {name!r}: the class cannot be made without arguments ({exc})") from None
    return obj


def _members(obj: Any, proto: type) -> list[str]:
    wanted = [m for m in proto.__annotations__ if not m.startswith("_")]
    wanted += [m for m, v in vars(proto).items() if callable(v) and not m.startswith("_")]
    return [m for m in dict.fromkeys(wanted) if not hasattr(obj, m)]


def _checked(obj: Any, name: str, what: str, proto: type, section: type, hint: str) -> Any:
    """``obj`` (a class is made without arguments) if it has every member of ``proto`` and its
    ``Params`` is a ``section`` subclass; else :class:`RegistryError` naming what it lacks."""
    obj = _instance(obj, what, name)
    missing = _members(obj, proto)
    if missing:
        raise RegistryError(f"{what} {name!r} ({type(obj).__name__}) lacks {', '.join(missing)} ({hint})")
    if not (isinstance(obj.Params, type) and issubclass(obj.Params, section)):
        raise RegistryError(f"{what} {name!r}: its Params must be a {section.__name__} subclass")
    return obj


def check_controller(obj: Any, name: str) -> ControllerKind:
    """``obj`` as a controller kind (a class is instantiated), or :class:`RegistryError` naming what it lacks."""
    hint = "see docs/extending.md; arms.core.contracts.ControllerKindBase gives the optional ones"
    return _checked(obj, name, "controller", ControllerKind, ControllerSection, hint)


# =============================================================================================
# Network models
# =============================================================================================
class NetworkSection(Section, frozen=True, tag_field="model"):
    """Base of the ``[network]`` section of every network model (``model`` selects it)."""

    @property
    def model(self) -> str:
        """The registry name of this network model (the section's msgspec tag)."""
        return type(self).__struct_config__.tag


@dataclass
class BuiltNetwork:
    """A network model built for one run.

    deliver : its entry point; NP, INP, NS : packed parameters and state.
    nbr_index, nbr_count : (N, K) the padded in-neighbour table every controller's link slots
        follow (over the union of all graphs the network may switch between), (N,) the slots in
        use per agent.
    weights, pinning : (N, K) a_ij and (N,) b_i at t = 0.
    refill : ``refill(k0, rows)`` called before each chunk of ``rows`` samples from sample k0
        (draws the chunk's random numbers into NS), or None.
    model : the name of the model the network is (``"ideal"`` for the ideal network, whichever model
        built it: the standard model with every effect off is the ideal network).
    stats : the per-sample statistics the model writes, name -> shape (``()`` for a scalar), in the
        order of its statistics row; empty for none.  A model with statistics writes
        :data:`arms.network.STATS` first (the run's network metrics read them).
    """

    deliver: Any
    NP: np.ndarray
    INP: np.ndarray
    NS: np.ndarray
    nbr_index: np.ndarray
    nbr_count: np.ndarray
    weights: np.ndarray
    pinning: np.ndarray
    refill: Any = None
    model: str = ""
    stats: dict[str, tuple[int, ...]] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def stats_size(self) -> int:
        return int(sum(math.prod(shape) for shape in self.stats.values()))


@runtime_checkable
class NetworkModel(Protocol):
    """A registered ``network.model``: its section type and ``build``."""

    name: str
    Params: type

    def build(self, graph: Any, message_size: int, params: Any, scn: Any, chunk_rows: int) -> BuiltNetwork:
        """The network of a run of ``scn`` over ``graph`` (messages of ``message_size`` values)."""


def check_network(obj: Any, name: str) -> NetworkModel:
    """``obj`` as a network model (a class is instantiated), or :class:`RegistryError` naming what it lacks."""
    return _checked(obj, name, "network model", NetworkModel, NetworkSection, "see docs/extending.md")


# =============================================================================================
# Plants
# =============================================================================================
ANALYTIC, ENGINE = 0, 1  # CompiledPlant.mode


class CompiledPlant(NamedTuple):
    """A plant as the compiled loop takes it (see :mod:`arms.core.abi`).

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


@runtime_checkable
class Plant(Protocol):
    """The methods every plant offers to the closed loop (one input and one output per agent)."""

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

    # optional: ``compiled() -> CompiledPlant | None`` (the loop then runs without Python per
    # sample), and ``hold()``, a context manager the loop enters for the whole run (e.g. a
    # process-wide engine setting the plant needs while it steps)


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
    input_name, input_unit : what the actuator input u is and its unit, for figures and tables
        (``"torque"``, ``"N·m"`` for the arm; a dimensionless model's is ``"input"``, ``""``).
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
    input_name: str = "input"
    input_unit: str = ""
    controller_defaults: dict = field(default_factory=dict)
    validate_defaults: dict = field(default_factory=dict)
    has_arms: bool = False
    doc: str = ""


def check_plant_model(obj: Any, name: str) -> PlantModel:
    if not isinstance(obj, PlantModel):
        raise RegistryError(
            f"plant model {name!r}: expected an arms.plants.PlantModel, got {type(obj).__name__} "
            "(see docs/extending.md)"
        )
    return obj
