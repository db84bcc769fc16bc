"""Scenarios: typed, frozen, validated once on load.

A scenario is a TOML file of sections (``[plant]``, ``[arm]``, ``[controller]``, ...), each a
frozen :class:`arms.core.section.Section` (a ``msgspec.Struct``) defined next to the code it
parameterises: the hysteresis in :mod:`controllers.hysteresis`, a controller's gains in its
module, a plant model's parameters in its plant module; the sections of the run itself are
below.  :func:`load_scenario` reads the file, applies ``--set`` overrides, fills what the file
leaves out from the plant model's defaults (its example's gains), converts every section with
msgspec (types and bounds) and runs each section's rules, then the rules across sections.  Any
violation raises :class:`ScenarioError` with one line naming the key, the value and the rule
(the command line turns it into exit status 2).

Bundled scenarios live in ``assets/scenarios/NAME-vK.toml`` and carry a version: a published
scenario is never changed; new numbers make a new version, and ``NAME`` alone is an alias of
its newest version (Gymnasium's convention).  ``docs/scenarios.md`` and
``docs/scenario.schema.json`` (a JSON Schema for editors) are generated from the same types
(``scripts/schema_docs.py``).
"""

from __future__ import annotations

import copy
import difflib
import functools
import re
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

import msgspec
import msgspec.inspect as mi
import numpy as np
import tomli_w

from arms.core.errors import ScenarioError
from arms.core.registry import RegistryError
from arms.core.section import FieldError, Section, doc, flatten_keys
from controllers import CONTROLLERS
from controllers.graph import Graph, GraphError
from controllers.hysteresis import BoucWenParams

from .attacks import AttackSection
from .attacks.detector import DetectorSection
from .network import NETWORKS, StandardNetwork
from .paths import asset_dir
from .plants import PLANTS
from .plants.options import MujocoOptions

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "bundled_scenarios",
    "schema_markdown",
    "json_schema",
    "known_keys",
]


# ---------------------------------------------------------------------------------------------
# The sections of a run
# ---------------------------------------------------------------------------------------------
class PlantSection(Section, frozen=True):
    """``[plant]``: which dynamics, on which plant by default."""

    model: Annotated[str, doc("plant model: numerical_mas (48), robot_arm (49), or a registered/dotted one")] = (
        "numerical_mas"
    )
    default: Annotated[str, doc("plant kind when --plant is not given (default: the model's first)")] = ""
    substeps: Annotated[int, doc("RK4 steps per control sample of the analytic plant"), msgspec.Meta(ge=1, le=1000)] = 4


class Leader(Section, frozen=True):
    """``[leader]``: y0 = Σ a·sin(ω t + φ)."""

    sines: Annotated[list[list[float]], doc("list of [amplitude, rad/s, phase rad]")] = msgspec.field(
        default_factory=lambda: [[1.0, 1.0, 0.0]]
    )

    def check(self) -> None:
        if not self.sines or any(len(r) != 3 for r in self.sines):
            raise FieldError(("sines",), "expected a non-empty list of [amplitude, rad/s, phase]")


class GraphSection(Section, frozen=True):
    """``[graph]``: the communication digraph."""

    file: Annotated[str, doc("bundled graph name, or a graph TOML path (relative to the scenario file's folder)")] = (
        "fig4_reconstruction"
    )


class Initial(Section, frozen=True):
    """``[initial]``: initial conditions, drawn from ``simulation.seed``."""

    x_std: Annotated[float, doc("x_i(0) ~ N(0, x_std²)"), msgspec.Meta(ge=0)] = 0.5
    W_std: Annotated[float, doc("Ŵ_i(0) ~ N(0, W_std²)"), msgspec.Meta(ge=0)] = 0.1
    M1_std: Annotated[float, doc("M̂_{i,1}(0) ~ N(0, M1_std²)"), msgspec.Meta(ge=0)] = 0.1
    Delta1_std: Annotated[float, doc("Δ̂_{i,1}(0) = |N(0, Delta1_std²)|"), msgspec.Meta(ge=0)] = 0.1
    xhat: Annotated[Literal["zero", "measured"], doc("x̂_i(0) = 0, or x̂_{i,1}(0) = y_i(0) and the rest 0")] = "zero"


class Simulation(Section, frozen=True):
    """``[simulation]``: time, seed, storage and the loop's backend."""

    duration: Annotated[float, doc("simulated time", "s"), msgspec.Meta(gt=0)] = 20.0
    dt: Annotated[float, doc("control sample time", "s"), msgspec.Meta(gt=0)] = 0.001
    seed: Annotated[int, doc("seed of every random draw of the run"), msgspec.Meta(ge=0)] = 0
    store_every: Annotated[
        int,
        doc(
            "keep every k-th sample in signals.npz; 0: every sample up to 100 Hz, i.e. max(1, round(0.01 s/dt))"
            " (metrics, compare and validate use every sample)",
            "samples",
        ),
        msgspec.Meta(ge=0),
    ] = 0
    store_dtype: Annotated[
        Literal["float32", "float64"], doc("precision of the stored signals (time is always float64)")
    ] = "float32"
    backend: Annotated[
        Literal["auto", "compiled", "stepwise"],
        doc("closed loop: plant inside compiled code, or the plant's Python step between compiled samples"),
    ] = "auto"
    settle_start: Annotated[float, doc("start of the settled window; negative = duration/2", "s")] = -1.0

    STORE_PERIOD: ClassVar[float] = 0.01  # [s] the automatic storage period (store_every = 0)

    @property
    def stride(self) -> int:
        """The samples between two stored rows (``store_every``, or the automatic choice for 0)."""
        if self.store_every:
            return int(self.store_every)
        return max(1, int(round(self.STORE_PERIOD / self.dt)))


class Recording(Section, frozen=True):
    """``[recording]``: the Rerun recording."""

    every: Annotated[int, doc("log every k-th sample to the Rerun recording", "samples"), msgspec.Meta(ge=1)] = 10
    detail_agents: Annotated[
        int,
        doc(
            "networks of up to this many agents get entities and views per arm; a larger one gets them for"
            " its first detail_agents arms and one entity per signal holding every arm (all of them in view)"
        ),
        msgspec.Meta(ge=1),
    ] = 24


class Reality(Section, frozen=True):
    """``[reality]``: effects of the MuJoCo plant, each off by default (the analytic plant stays ideal)."""

    physics_substeps: Annotated[int, doc("physics steps per control period"), msgspec.Meta(ge=1, le=1000)] = 1
    damping: Annotated[float, doc("joint damping", "N·m·s/rad"), msgspec.Meta(ge=0)] = 0.0
    frictionloss: Annotated[float, doc("joint Coulomb friction", "N·m"), msgspec.Meta(ge=0)] = 0.0
    torque_limit: Annotated[float, doc("actuator torque limit (0 = none)", "N·m"), msgspec.Meta(ge=0)] = 0.0
    sensor_noise_std: Annotated[float, doc("white noise on the measured angle", "rad"), msgspec.Meta(ge=0)] = 0.0
    hysteresis_mismatch: Annotated[bool, doc("the plant's actuator uses reality.plant_hysteresis")] = False
    plant_hysteresis: Annotated[BoucWenParams, doc("the plant-side Bouc–Wen parameters under a mismatch")] = (
        BoucWenParams()
    )


class Bounds(Section, frozen=True):
    """``[bounds]``: divergence bounds; a value beyond one stops the run (exit 3)."""

    max_abs_state: Annotated[float, doc("stop when |x| or |x̂| exceeds it"), msgspec.Meta(gt=0)] = 1e4
    max_abs_control: Annotated[float, doc("stop when |u_d|, |v| or |u| exceeds it"), msgspec.Meta(gt=0)] = 1e8
    max_abs_weight: Annotated[float, doc("stop when a weight or Δ̂ exceeds it"), msgspec.Meta(gt=0)] = 1e6


class Validate(Section, frozen=True):
    """``[validate]``: the criteria of ``arms validate`` (defaults follow the plant model)."""

    max_rms_tracking_error_settled: Annotated[
        float, doc("RMS of y_i − y0 over the settled window, worst agent"), msgspec.Meta(gt=0)
    ] = 0.03
    max_abs_tracking_error_settled: Annotated[
        float, doc("max |y_i − y0| over the settled window"), msgspec.Meta(gt=0)
    ] = 0.1
    max_hysteresis_inverse_error: Annotated[float, doc("max |H(H^I(u_d)) − u_d|"), msgspec.Meta(gt=0)] = 1e-8
    max_abs_state: Annotated[float, doc("max |x| (boundedness)"), msgspec.Meta(gt=0)] = 100.0
    max_warnings: Annotated[int, doc("physics engine warnings"), msgspec.Meta(ge=0)] = 0


SECTIONS: dict[str, type] = {
    "plant": PlantSection,
    "leader": Leader,
    "graph": GraphSection,
    "hysteresis": BoucWenParams,
    "initial": Initial,
    "simulation": Simulation,
    "recording": Recording,
    "mujoco": MujocoOptions,
    "reality": Reality,
    "attack": AttackSection,
    "detector": DetectorSection,
    "bounds": Bounds,
    "validate": Validate,
}
TOP_KEYS = {"name": str, "description": str, "version": int}
# files a scenario names, resolved like graph.file (see load_scenario): key -> (bundled folder, suffix)
FILE_KEYS = {"network.schedule": ("graphs/switching", ".toml"), "network.trace": ("traces", ".csv")}


class Scenario(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """A validated, fully defaulted scenario: ``scn.controller.rho``, ``scn.simulation.dt``, ...

    Build one with :func:`load_scenario` (or :func:`arms.load`).
    """

    name: str = "unnamed"
    description: str = ""
    version: int | None = None
    plant: PlantSection = PlantSection()
    model_params: Any = None  # the plant model's own section (``[arm]`` for robot_arm)
    leader: Leader = Leader()
    graph_spec: GraphSection = GraphSection()
    hysteresis: BoucWenParams = BoucWenParams()
    controller: Any = None
    controller_ref: str = "paper"  # the controller.kind as given: a registered name or package.module:Kind
    initial: Initial = Initial()
    simulation: Simulation = Simulation()
    recording: Recording = Recording()
    mujoco: MujocoOptions = MujocoOptions()
    reality: Reality = Reality()
    network: Any = StandardNetwork()  # the network model's own section (``[network]``, ``model`` selects it)
    network_ref: str = "standard"  # the network.model as given: a registered name or package.module:Model
    attack: AttackSection = AttackSection()
    detector: DetectorSection = DetectorSection()
    bounds: Bounds = Bounds()
    validate: Validate = Validate()
    source: str = ""
    graph_path: str = ""  # graph.file resolved (absolute), "" for a bundled graph name

    def __post_init__(self) -> None:
        self.check()

    # -- derived ---------------------------------------------------------------------------
    @property
    def label(self) -> str:
        """name-vK of a versioned scenario, else its name."""
        return f"{self.name}-v{self.version}" if self.version is not None else self.name

    @property
    def plant_model(self):
        return PLANTS.get(self.plant.model)

    @property
    def controller_kind(self):
        return CONTROLLERS.get(self.controller_ref)

    @property
    def order(self) -> int:
        return self.plant_model.order

    @property
    def arm(self):
        """The ``[arm]`` section of a robot-arm scenario."""
        if self.plant_model.section != "arm":
            raise AttributeError(f"plant.model = {self.plant.model!r} has no [arm] section")
        return self.model_params

    @property
    def default_plant(self) -> str:
        return self.plant.default or self.plant_model.kinds[0]

    @property
    def settle_window(self) -> tuple[float, float]:
        t1 = self.simulation.duration
        t0 = self.simulation.settle_start
        return (t1 / 2.0 if t0 < 0 else t0, t1)

    def graph(self) -> Graph:
        """The communication graph, read and checked once per scenario (a Graph is immutable)."""
        cached = self.__dict__.get("_graph")
        if cached is None:
            cached = _read_graph(self.graph_spec.file, self.graph_path)
            self.__dict__["_graph"] = cached
        return cached

    def plant_hysteresis(self, kind: str | None = None) -> BoucWenParams:
        """The plant-side Bouc–Wen parameters (the mismatch acts on the MuJoCo plant only)."""
        if self.reality.hysteresis_mismatch and (kind or self.default_plant) == "mujoco":
            return self.reality.plant_hysteresis
        return self.hysteresis

    def leader_signal(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y0(t), y0'(t)) of the sum of sines y0 = Σ a·sin(ω t + φ), for an array of times."""
        rows = np.asarray(self.leader.sines, float)
        a, w, ph = rows[:, 0], rows[:, 1], rows[:, 2]
        arg = np.multiply.outer(np.asarray(t, float), w) + ph
        return np.sin(arg) @ a, np.cos(arg) @ (a * w)

    def check_plant(self, kind: str | None) -> str:
        """The plant kind to run (``kind`` or the scenario's default), checked against the model."""
        kind = (kind or self.default_plant).strip().lower()  # --plant MuJoCo is mujoco
        model = self.plant_model
        if kind not in model.kinds:
            raise ScenarioError(
                f"plant {kind!r} is not available for plant.model = {model.name!r} "
                f"(it runs on {', '.join(model.kinds)})"
            )
        return kind

    @property
    def network_model(self):
        return NETWORKS.get(self.network_ref)

    def build_network(self, graph: Graph, message_size: int, chunk_rows: int = 2000):
        """The network of a run of this scenario over ``graph`` (its model's ``build``), with the leader's
        links the controller hears (:meth:`ControllerSection.leader_pinning`: the oracle's, every agent)."""
        graph = self.leader_graph(graph)
        built = self.network_model.build(graph, message_size, self.network, self, chunk_rows)
        built.model = built.model or self.network_ref
        return built

    def leader_graph(self, graph: Graph) -> Graph:
        """``graph`` with the pinning the controller hears the leader with (itself if that is the graph's)."""
        pin = np.asarray(self.controller.leader_pinning(graph.pinning), float)
        if pin is graph.pinning or np.array_equal(pin, graph.pinning):
            return graph
        return Graph(graph.adjacency, pin, name=graph.name)

    # -- rules across sections --------------------------------------------------------------
    def check(self) -> None:
        model = _lookup(PLANTS, self.plant.model, "plant.model")
        _lookup(NETWORKS, self.network_ref, "network.model")
        if self.plant.default and self.plant.default not in model.kinds:
            raise ScenarioError(
                f"plant.default = {self.plant.default!r}: plant.model = {model.name!r} runs on {', '.join(model.kinds)}"
            )
        ctrl = self.controller
        order = getattr(ctrl, "order", None)
        if order is not None and order != model.order:
            raise ScenarioError(
                f"controller.rho = {ctrl.rho}: needs {model.order} entries for n = {model.order} ({model.name})"
            )
        if getattr(ctrl, "resilience", "none") == "wmsr" and ctrl.resilience_f < 1:
            raise ScenarioError("controller.resilience = 'wmsr' needs controller.resilience_f >= 1")
        sim = self.simulation
        tmin = ctrl.min_time_constant()  # (ControllerSection: None if the laws have none)
        if tmin is not None and sim.dt > tmin:
            raise ScenarioError(
                f"simulation.dt = {sim.dt}: must not exceed the smallest filter constant controller.tau = {tmin}"
            )
        if sim.dt > sim.duration:
            raise ScenarioError(f"simulation.dt = {sim.dt}: larger than simulation.duration = {sim.duration}")
        if sim.settle_start >= sim.duration:
            raise ScenarioError(f"simulation.settle_start = {sim.settle_start}: must be < duration = {sim.duration}")
        period = getattr(self.network, "period", 0.0)  # a model with a broadcast period (the standard one)
        steps = period / sim.dt
        if period and abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ScenarioError(f"network.period = {period}: must be a multiple of simulation.dt = {sim.dt}")

    def as_dict(self) -> dict:
        """The scenario as the nested tables of a TOML file that loads back to the same scenario."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        if self.version is not None:
            out["version"] = self.version
        for key in ("plant", "leader"):
            out[key] = msgspec.to_builtins(getattr(self, key))
        if self.model_params is not None:
            out[self.plant_model.section] = msgspec.to_builtins(self.model_params)
        out["graph"] = {"file": self.graph_path or self.graph_spec.file}
        out["hysteresis"] = msgspec.to_builtins(self.hysteresis)
        out["controller"] = {**msgspec.to_builtins(self.controller), "kind": self.controller_ref}
        out["network"] = {**msgspec.to_builtins(self.network), "model": self.network_ref}
        for key in ("initial", "simulation", "recording", "mujoco", "reality", "bounds", "validate"):
            out[key] = msgspec.to_builtins(getattr(self, key))
        for key, off in (("attack", AttackSection()), ("detector", DetectorSection())):
            if getattr(self, key) != off:  # (absent when off: the scenarios without one stay as they were)
                out[key] = msgspec.to_builtins(getattr(self, key))
        return _drop_none(out)

    def replace(self, *sets: str, **overrides: Any) -> Scenario:
        """A new scenario: this one with ``sets`` (``"dotted.key=value"``) and keyword ``overrides`` applied
        (``controller__eps=0.05``, ``duration=``, ``dt=``, ``seed=`` as in :func:`arms.load`), validated as
        a loaded one is.  Lists may be numpy arrays.  The scenario itself is unchanged (it is frozen)."""
        raw = self.as_dict()
        pairs = [parse_override(t) for t in sets]
        pairs += [(keyword_key(k), v) for k, v in overrides.items() if v is not None]
        for key, value in pairs:
            _set_path(raw, key, value)  # (build_scenario makes numpy values plain)
        given_graph = any(k == "graph.file" for k, _ in pairs)
        return build_scenario(
            raw,
            source=self.source,
            base=Path(self.source).parent if self.source else None,
            graph=None if given_graph or self.graph_path else self.__dict__.get("_graph"),
        )

    def __repr__(self) -> str:
        return (
            f"Scenario({self.label!r}: plant.model = {self.plant.model!r}, controller.kind = {self.controller_ref!r}, "
            f"network.model = {self.network_ref!r}, {self.graph().n_agents} agents, "
            f"{self.simulation.duration:g} s at dt = {self.simulation.dt:g} s, seed {self.simulation.seed})"
        )

    def to_toml(self, header: str = "") -> str:
        lines = "".join(f"# {line}\n" for line in header.splitlines())
        return lines + tomli_w.dumps(self.as_dict())


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------
def _lookup(registry, name: str, key: str):
    try:
        return registry.get(name)
    except RegistryError as exc:
        raise ScenarioError(f"{key} = {name!r}: {exc}") from None


def bundled_scenarios() -> list[str]:
    """Names of the bundled scenarios: every NAME-vK and the alias NAME of each newest version."""
    names = set()
    for p in (asset_dir() / "scenarios").glob("*.toml"):
        names.add(p.stem)
        m = re.fullmatch(r"(.+)-v(\d+)", p.stem)
        if m:
            names.add(m.group(1))
    return sorted(names)


def _bundled(name: str) -> Path | None:
    folder = asset_dir() / "scenarios"
    exact = folder / f"{name}.toml"
    if exact.is_file():
        return exact
    versions = []
    for p in folder.glob(f"{name}-v*.toml"):
        m = re.fullmatch(re.escape(name) + r"-v(\d+)", p.stem)
        if m:
            versions.append((int(m.group(1)), p))
    return max(versions)[1] if versions else None


def resolve(name_or_path: str) -> Path:
    """The file of a bundled name (newest version of an alias) or of a path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file '{p}' not found")
        return p
    found = _bundled(name_or_path)
    if found is not None:
        return found
    names = bundled_scenarios()
    close = difflib.get_close_matches(name_or_path, names, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise ScenarioError(
        f"unknown scenario '{name_or_path}'{hint}: give a bundled name ({', '.join(names)}) or a .toml path"
    )


def _read_graph(ref: str, resolved: str) -> Graph:
    p = Path(resolved) if resolved else asset_dir() / "graphs" / f"{ref}.toml"
    if not p.is_file():
        raise ScenarioError(f"graph.file = {ref!r}: no such graph file ({p})")
    try:
        g = Graph.from_toml(p)
        g.check_spanning_tree()
    except (GraphError, KeyError, ValueError, TypeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"graph.file = {ref!r}: {exc}") from None
    return g


def _drop_none(d: dict) -> dict:
    """The tables without unset (None) values: TOML has no null, and unset is the default."""
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _set_path(d: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        nxt = d.get(p)
        if not isinstance(nxt, dict):
            nxt = {}
            d[p] = nxt
        d = nxt
    d[parts[-1]] = value


def _struct_keys(tp, prefix: str) -> list[str]:
    """Dotted keys of a Section type (nested sections expanded)."""
    out = []
    for name in tp.__struct_fields__:
        if name == "kind" and prefix == "controller.":
            continue
        sub = _section_type(tp, name)
        if sub is not None:
            out += _struct_keys(sub, f"{prefix}{name}.")
        else:
            out.append(f"{prefix}{name}")
    return out


@functools.cache
def _hints(tp) -> dict:
    """A Section type's resolved annotations (resolving them is most of the cost of listing keys)."""

    return typing.get_type_hints(tp, include_extras=True)


def _section_type(tp, name: str):
    h = _hints(tp).get(name)
    if typing.get_origin(h) is Annotated:
        h = typing.get_args(h)[0]
    if isinstance(h, type) and issubclass(h, msgspec.Struct):
        return h
    return None


def known_keys(model: str = "robot_arm", kind: str = "paper", network: str = "standard") -> list[str]:
    """Every dotted key a scenario of plant model ``model``, controller ``kind`` and network model
    ``network`` may set."""
    return list(known_keys_for(PLANTS.get(model), CONTROLLERS.get(kind), NETWORKS.get(network)))


def _unknown(key: str, keys: list[str], chosen: dict[str, str] | None = None) -> ScenarioError:
    """'unknown key' with the closest known key: first among the keys of the same section, matching the
    last part (controller.epsilon -> controller.eps), then among all keys.  ``chosen`` names what the
    tagged sections are ({"network": "network.model = 'ideal'"}): their keys are that choice's."""
    head, _, leaf = key.rpartition(".")
    same = {k.rpartition(".")[2]: k for k in keys if k.rpartition(".")[0] == head}
    close = [same[m] for m in difflib.get_close_matches(leaf, list(same), n=1, cutoff=0.5)] if head else []
    if not head:  # a bare word: a top-level key, or the last part of any key (durration -> simulation.duration)
        leaves = {k.rpartition(".")[2]: k for k in reversed(keys)}
        close = [leaves[m] for m in difflib.get_close_matches(leaf, list(leaves), n=1, cutoff=0.75)]
    close = close or difflib.get_close_matches(key, keys, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    section = key.partition(".")[0]
    whose = f" of {chosen[section]}" if chosen and section in chosen else ""
    return ScenarioError(f"unknown key '{key}'{whose}{hint}")


SHORT_KEYS = {"duration": "simulation.duration", "dt": "simulation.dt", "seed": "simulation.seed"}


def keyword_key(name: str) -> str:
    """The dotted key of a keyword override: ``controller__eps`` -> ``controller.eps``; ``duration``,
    ``dt``, ``seed`` are short for the ``simulation`` keys."""
    return SHORT_KEYS.get(name, name.replace("__", "."))


def plain(value: Any) -> Any:
    """A value as TOML has it, in new containers: numpy arrays and tuples as lists, numpy scalars as Python
    numbers (the tables and lists are copies; the leaves, immutable, are shared)."""
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def parse_override(text: str) -> tuple[str, Any]:
    """``dotted.key=value`` (value a TOML literal, or a bare word taken as a string)."""
    if "=" not in text:
        raise ScenarioError(f"--set '{text}': expected dotted.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare word: a string
    return key, value


def _get(d: dict, path: list[str]):
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


_MSG = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")


def _bare(info):
    """A type info without its Annotated metadata."""
    while isinstance(info, msgspec.inspect.Metadata):
        info = info.type
    return info


def _field_info(tp, parts: list[str]):
    """The msgspec type info of the field at ``parts`` inside struct type ``tp`` (or None)."""
    info = msgspec.inspect.type_info(tp) if tp is not None else None
    for n, name in enumerate(parts):
        info = _bare(info)
        while isinstance(info, msgspec.inspect.UnionType):  # e.g. Section | None: its struct
            info = next((_bare(t) for t in info.types if isinstance(_bare(t), msgspec.inspect.StructType)), None)
        if not isinstance(info, msgspec.inspect.StructType):
            return None
        info = next((f for f in info.fields if f.name == name), None)
        if info is None:
            return None
        info = info if n == len(parts) - 1 else info.type
    return info


def _translate(exc: msgspec.ValidationError, section: str, raw: dict, tp=None) -> ScenarioError:
    """One line naming key, value and rule from a msgspec error inside ``section``."""
    m = _MSG.match(str(exc))
    what, path = m.group("what"), (m.group("path") or "")
    parts = [p for p in re.split(r"\.|\[|\]", path) if p]
    cause = exc.__cause__
    if isinstance(cause, FieldError):
        base = [section, *parts]
        shown = []
        for f in cause.fields:
            value = _get(raw, [*parts, f])
            if value is None:  # not given: the rule applies to its default
                field = _field_info(tp, [*parts, f])
                default = getattr(field, "default", msgspec.NODEFAULT)
                shown.append(f"{'.'.join([*base, f])} = {default!r} (default)")
            else:
                shown.append(f"{'.'.join([*base, f])} = {value!r}")
        return ScenarioError(f"{', '.join(shown)}: {cause.rule}")
    key = ".".join([section, *parts])
    value = _get(raw, parts)
    what = what.replace("Expected `", "expected ").replace("`", "")
    if what.startswith("Invalid enum value"):
        field = _field_info(tp, parts)
        allowed = getattr(_bare(getattr(field, "type", None)), "values", None)
        rule = f"must be one of {', '.join(map(str, allowed))}" if allowed else what.lower()
        return ScenarioError(f"{key} = {value!r}: {rule}")
    return ScenarioError(f"{key} = {value!r}: {what}")


def _convert(section: str, raw: Any, tp):
    try:
        return msgspec.convert(raw, tp, strict=False) if not isinstance(raw, tp) else raw
    except msgspec.ValidationError as exc:
        raise _translate(exc, section, raw if isinstance(raw, dict) else {}, tp) from None


def load_scenario(name_or_path: str, overrides: list[str] | tuple = (), **direct: Any) -> Scenario:
    """Load a bundled or file scenario, apply ``--set`` overrides and direct values, validate.

    ``direct`` maps dotted keys (``**{"simulation.dt": 1e-3}``) to values; None values are skipped.
    """
    path = resolve(name_or_path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    raw = copy.deepcopy(raw)
    from_file_graph = _get(raw, ["graph", "file"])
    sets = [parse_override(t) for t in overrides]
    sets += [(k, v) for k, v in direct.items() if v is not None]  # (build_scenario makes numpy values plain)
    for key, value in sets:
        _set_path(raw, key, value)
    graph_from_cli = any(k == "graph.file" for k, _ in sets)
    for key, (folder, suffix) in FILE_KEYS.items():
        # a bare name is a bundled file; a file named in the scenario file is relative to its folder, on the
        # command line relative to here
        sec, _, leaf = key.partition(".")
        value = _get(raw, [sec, leaf])
        if not isinstance(value, str) or not value or Path(value).is_absolute():
            continue
        if not Path(value).suffix:
            raw[sec][leaf] = str(asset_dir() / folder / f"{value}{suffix}")
        else:
            from_cli = any(k == key for k, _ in sets)
            raw[sec][leaf] = str((Path.cwd() if from_cli else path.parent) / value)
    return build_scenario(
        raw, source=str(path), base=path.parent, graph_from_file=not graph_from_cli and from_file_graph is not None
    )


def _tagged(raw: dict, section: str, tag: str, default: str, registry):
    """(the table, the name its ``tag`` key gives, the registered plug-in) of a section whose kind is
    chosen by one of its keys (``controller.kind``, ``network.model``)."""
    table = raw.get(section, {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{section} = {table!r}: expected a table")
    name = table.get(tag, default)
    if not isinstance(name, str):
        raise ScenarioError(f"{section}.{tag} = {name!r}: expected a string")
    return table, name, _lookup(registry, name, f"{section}.{tag}")


def build_scenario(
    raw: dict,
    *,
    source: str = "",
    base: Path | None = None,
    graph_from_file: bool = True,
    graph: Graph | None = None,
) -> Scenario:
    """Validate the nested tables ``raw`` (as a TOML file gives them) into a :class:`Scenario`.

    ``graph`` gives the communication graph by value (then ``graph.file`` is only its name).
    """
    raw = plain(raw)  # a copy: the caller's tables stay as they are
    plant_raw = raw.get("plant", {}) if isinstance(raw.get("plant", {}), dict) else {}
    model_name = plant_raw.get("model", PlantSection().model)
    if not isinstance(model_name, str):
        raise ScenarioError(f"plant.model = {model_name!r}: expected a string")
    model = _lookup(PLANTS, model_name, "plant.model")
    ctrl_raw, kind_name, kind = _tagged(raw, "controller", "kind", "paper", CONTROLLERS)
    net_raw, net_name, net_model = _tagged(raw, "network", "model", "standard", NETWORKS)
    keys = known_keys_for(model, kind, net_model)
    for key in flatten_keys(raw):
        if key not in keys:
            raise _unknown(key, keys, {"controller": f"controller.kind = {kind_name!r}",
                                       "network": f"network.model = {net_name!r}"})  # fmt: skip
    # defaults that follow the plant model: its example's gains and validation limits
    tag = kind.Params.__struct_config__.tag
    defaults = model.controller_defaults.get(getattr(kind, "defaults_from", None) or tag, {})
    ctrl_raw = {**defaults, **ctrl_raw, "kind": tag}
    val_raw = {**model.validate_defaults, **raw.get("validate", {})}
    top = {}
    for k, tp in TOP_KEYS.items():
        if k in raw:
            v = raw[k]
            if not isinstance(v, tp) or isinstance(v, bool):
                raise ScenarioError(f"{k} = {v!r}: expected {tp.__name__}")
            top[k] = v
    sections = {}
    for sec, tp in SECTIONS.items():
        sec_raw = val_raw if sec == "validate" else raw.get(sec, {})
        sections[sec] = _convert(sec, sec_raw, tp)
    params = None
    if model.section is not None:
        params = _convert(model.section, raw.get(model.section, {}), model.params)
    order_field = getattr(kind.Params, "order_field", None)
    if order_field and isinstance(ctrl_raw.get(order_field), list) and len(ctrl_raw[order_field]) != model.order:
        raise ScenarioError(
            f"controller.{order_field} = {ctrl_raw[order_field]}: needs {model.order} entries for n = {model.order} "
            f"({model.name})"
        )
    controller = _convert("controller", ctrl_raw, kind.Params)
    network = _convert("network", {**net_raw, "model": net_model.Params.__struct_config__.tag}, net_model.Params)
    graph_path = ""
    gfile = sections["graph"].file
    if Path(gfile).suffix:  # a file (also when the graph comes by value: where it was read from)
        gp = Path(gfile)
        if not gp.is_absolute() and graph_from_file and base is not None:
            gp = base / gp
        graph_path = str(gp.resolve())
    try:
        scn = Scenario(
            **top,
            **{name: sec for name, sec in sections.items() if name != "graph"},
            graph_spec=sections["graph"],
            model_params=params,
            controller=controller,
            controller_ref=kind_name,
            network=network,
            network_ref=net_name,
            source=source,
            graph_path=graph_path,
        )
    except FieldError as exc:
        raise ScenarioError(str(exc)) from None
    if graph is not None:
        graph.check_spanning_tree()
        scn.__dict__["_graph"] = graph
    # rules that need the graph: per-agent values have one entry or N
    N = scn.graph().n_agents
    for sec, obj in (("hysteresis", scn.hysteresis), ("reality.plant_hysteresis", scn.reality.plant_hysteresis)):
        try:
            obj.table(N)
        except FieldError as exc:
            raise ScenarioError(f"{sec}.{exc.fields[0]}: {exc.rule}") from None
    if params is not None and hasattr(params, "packed"):
        try:
            params.packed(N)
        except FieldError as exc:
            raise ScenarioError(f"{model.section}.{exc.fields[0]}: {exc.rule}") from None
    return scn


_KEYS_CACHE: dict[tuple[str, str, str], list[str]] = {}


def known_keys_for(model, kind, network) -> list[str]:
    key = (model.name, kind.name, network.name)
    if key not in _KEYS_CACHE:
        keys = [*TOP_KEYS, "controller.kind", "network.model"]
        for sec, tp in SECTIONS.items():
            keys += _struct_keys(tp, f"{sec}.")
        if model.section and model.params is not None:
            keys += _struct_keys(model.params, f"{model.section}.")
        keys += _struct_keys(kind.Params, "controller.")
        keys += _struct_keys(network.Params, "network.")
        _KEYS_CACHE[key] = keys
    return _KEYS_CACHE[key]


# ---------------------------------------------------------------------------------------------
# Documentation generated from the types
# ---------------------------------------------------------------------------------------------
def _rows(tp, prefix: str) -> list[tuple[str, str, str, str, str]]:
    rows = []
    info = mi.type_info(tp)
    for f in info.fields:
        if f.name == "kind" and prefix == "controller.":
            continue
        sub = _section_type(tp, f.name)
        if sub is not None:
            rows += _rows(sub, f"{prefix}{f.name}.")
            continue
        t = f.type
        extra = getattr(t, "extra_json_schema", None) or {}
        meaning = extra.get("description", "")
        unit = extra.get("unit", "")
        base = getattr(t, "type", t)
        rule = []
        for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            v = getattr(base, attr, None)
            if v is not None:
                rule.append(f"{sym} {v}")
        if isinstance(base, mi.LiteralType):
            rule.append("one of " + ", ".join(map(str, base.values)))
        default = (
            f.default
            if f.default is not msgspec.NODEFAULT
            else (f.default_factory() if f.default_factory is not msgspec.NODEFAULT else "")
        )
        if isinstance(default, msgspec.Struct):
            default = msgspec.to_builtins(default)
        if default == []:
            default = "the plant model's"
        shown = "" if default == "" else (default if default == "the plant model's" else f"`{default!r}`")
        rows.append((f"{prefix}{f.name}", _type_name(base), shown, unit, "; ".join(rule), meaning))
    return rows


def _type_name(t) -> str:
    if isinstance(t, mi.FloatType):
        return "float"
    if isinstance(t, mi.IntType):
        return "int"
    if isinstance(t, mi.BoolType):
        return "bool"
    if isinstance(t, (mi.StrType, mi.LiteralType)):
        return "str"
    if isinstance(t, mi.ListType):
        return f"list of {_type_name(t.item_type)}"
    if isinstance(t, mi.UnionType):
        return " or ".join(_type_name(x) for x in t.types)
    return type(t).__name__.replace("Type", "").lower()


def schema_markdown() -> str:
    """The key tables of docs/scenarios.md, generated from the section types."""
    out = []
    groups = [(sec, tp) for sec, tp in SECTIONS.items()]
    for name in PLANTS.builtin_names():
        pm = PLANTS.get(name)
        if pm.section and pm.params is not None:
            groups.insert(1, (pm.section, pm.params))
    for name in NETWORKS.builtin_names():
        groups.append((f'network (model = "{name}")', NETWORKS.get(name).Params))
    for name in CONTROLLERS.builtin_names():
        groups.append((f'controller (kind = "{name}")', CONTROLLERS.get(name).Params))
    for title, tp in groups:
        prefix = title.split(" ")[0] + "."
        out += [
            f"### `[{title}]`",
            "",
            (tp.__doc__ or "").strip().splitlines()[0],
            "",
            "| key | type | default | unit | rule | meaning |",
            "|---|---|---|---|---|---|",
        ]
        for key, typ, default, unit, rule, meaning in _rows(tp, prefix):
            out.append(f"| `{key}` | {typ} | {default} | {unit} | {rule} | {meaning} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def json_schema() -> dict:
    """A JSON Schema of scenario files (for editors: e.g. taplo / Even Better TOML)."""
    fields = {sec: tp for sec, tp in SECTIONS.items()}
    for name in PLANTS.builtin_names():  # each plant model's own section ([arm] for the robot arm)
        pm = PLANTS.get(name)
        if pm.section and pm.params is not None:
            fields[pm.section] = pm.params
    ctrl_types = tuple(CONTROLLERS.get(n).Params for n in CONTROLLERS.builtin_names())

    fields["controller"] = Union[ctrl_types] if len(ctrl_types) > 1 else ctrl_types[0]  # noqa: UP007
    net_types = tuple(NETWORKS.get(n).Params for n in NETWORKS.builtin_names())
    fields["network"] = Union[net_types] if len(net_types) > 1 else net_types[0]  # noqa: UP007
    unset = msgspec.UnsetType
    File = msgspec.defstruct(
        "ScenarioFile",
        [
            ("name", str | unset, msgspec.UNSET),
            ("description", str | unset, msgspec.UNSET),
            ("version", int | unset, msgspec.UNSET),
            *[(k, v | unset, msgspec.UNSET) for k, v in fields.items()],
        ],
        kw_only=True,
        forbid_unknown_fields=True,
    )
    schema = msgspec.json.schema(File)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "arms-testbed scenario"
    return schema
