"""Scenarios: TOML files of parameters, the schema they follow, and ``--set`` overrides.

A scenario file gives values for keys of :data:`SCHEMA`; every key it leaves out
takes the schema default.  Unknown keys, wrong types and values outside a key's
rule raise :class:`ScenarioError` with one line naming the key, the value and the
rule (the command line turns it into exit status 2).  Bundled scenarios live in
``assets/scenarios/NAME.toml``.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.backstepping import COUPLINGS, DISCRETIZATIONS, W1_LAWS, ControllerParams
from controllers.graph import Graph, GraphError
from controllers.hysteresis import BoucWenParams
from controllers.observer import observer_matrix
from controllers.rbf import RBFLayout

from .paths import asset_dir

__all__ = ["Scenario", "ScenarioError", "SCHEMA", "load_scenario", "bundled_scenarios"]


class ScenarioError(ValueError):
    """A scenario or override that cannot be run; the message is one line."""


# ---------------------------------------------------------------------------------------
# The schema: key -> Field(default, type, unit, rule).  Vector lengths that depend on the
# order n are checked after the merge (see _check_shapes).
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Field:
    default: Any
    kind: str  # "float", "int", "bool", "str", "floats", "sines"
    unit: str = ""
    rule: str = ""  # human text of the rule
    check: Callable[[Any], bool] | None = None
    choices: tuple = ()
    doc: str = ""


def _pos(x) -> bool:
    return x > 0


def _nonneg(x) -> bool:
    return x >= 0


def _all_pos(xs) -> bool:
    return all(v > 0 for v in xs)


def _all_nonneg(xs) -> bool:
    return all(v >= 0 for v in xs)


SCHEMA: dict[str, Field] = {
    "name": Field("unnamed", "str", doc="scenario name"),
    "description": Field("", "str", doc="free text"),
    # plant
    "plant.model": Field(
        "numerical_mas",
        "str",
        choices=("numerical_mas", "robot_arm"),
        doc="dynamics: (48) numerical MAS, n = 3; (49) single-link arm, n = 2",
    ),
    "plant.default": Field("analytic", "str", choices=("analytic", "mujoco"), doc="plant when --plant is not given"),
    "plant.substeps": Field(
        4,
        "int",
        rule="1 <= substeps <= 1000",
        check=lambda v: 1 <= v <= 1000,
        doc="RK4 steps per control sample of the analytic plant",
    ),
    # robot arm (49)
    "arm.J": Field(1.0, "float", "kg·m²", "> 0", _pos, doc="total inertia about the axis (link + motor)"),
    "arm.K": Field(0.3, "float", "kg", "> 0", _pos, doc="link mass"),
    "arm.g": Field(9.8, "float", "m/s²", ">= 0", _nonneg, doc="gravitational acceleration"),
    "arm.w": Field(0.2, "float", "m", "> 0", _pos, doc="axis to link centre of mass"),
    "arm.link_length": Field(0.4, "float", "m", "> 0", _pos, doc="visual/collision length of the link (MJCF)"),
    "arm.angle_disturbance": Field(0.3, "float", "rad/s", doc="amplitude of the cos(ωt) term on the angle equation"),
    "arm.torque_disturbance": Field(0.1, "float", "N·m", doc="amplitude of the sin(ωt) torque"),
    "arm.frequency": Field(math.pi, "float", "rad/s", doc="ω of both disturbances"),
    # leader
    "leader.sines": Field(
        [[1.0, 1.0, 0.0]], "sines", rule="list of [amplitude, rad/s, phase rad]", doc="y0 = Σ a·sin(ω t + φ)"
    ),
    # graph
    "graph.file": Field("fig4_reconstruction", "str", doc="bundled graph name or path to a graph TOML"),
    # hysteresis the controller's inverse assumes (and the ideal plant has)
    "hysteresis.rho1": Field(1.0, "float", "", "rho1*rho2 > 0"),
    "hysteresis.rho2": Field(1.0, "float", "", "rho1*rho2 > 0"),
    "hysteresis.beta": Field(1.0, "float", "", "beta > |chi|"),
    "hysteresis.chi": Field(0.5, "float", "", "beta > |chi|"),
    "hysteresis.m": Field(2.0, "float", "", ">= 1", lambda v: v >= 1),
    # controller
    "controller.rho": Field([12.0, 15.0, 13.0], "floats", "", "n entries > 0", _all_pos),
    "controller.tau": Field([0.01, 0.01], "floats", "s", "n-1 entries > 0", _all_pos),
    "controller.eps": Field(0.001, "float", "", "> 0", _pos),
    "controller.sigma": Field([2.0, 2.0, 2.0], "floats", "", "n entries >= 0", _all_nonneg),
    "controller.gain": Field(
        [1.0, 1.0, 1.0], "floats", "", "n entries > 0", _all_pos, doc="Γ_{i,k} = gain[k]·I (Γ_{i,1} for M̂_{i,1})"
    ),
    "controller.eta1": Field(1.5, "float", "", "> 0", _pos),
    "controller.gamma1": Field(1.2, "float", "", ">= 0", _nonneg),
    "controller.l_gain": Field([5.0, 8.0, 4.0], "floats", "", "n entries, A - l c^T Hurwitz"),
    "controller.delta0": Field(
        [0.1, 0.1, 0.1],
        "floats",
        "",
        "n entries >= 0",
        _all_nonneg,
        doc="δ_{i,k,0} of Assumption 1, used for k = 2..n-1",
    ),
    "controller.Q_diag": Field([1.0, 1.0, 1.0], "floats", "", "n entries > 0", _all_pos, doc="Q_i of (13)"),
    "controller.lyapunov_form": Field("eq13", "str", choices=("eq13", "transposed")),
    "controller.w1_law": Field("output_error", "str", choices=W1_LAWS),
    "controller.w1_gain": Field(1.0, "float", "", ">= 0", _nonneg),
    "controller.w1_sigma": Field(2.0, "float", "", ">= 0", _nonneg),
    "controller.stepn_coupling": Field("lyapunov", "str", choices=COUPLINGS),
    "controller.discretization": Field("zoh", "str", choices=DISCRETIZATIONS),
    "controller.inverse": Field(
        "exact", "str", choices=("exact", "euler"), doc="hysteresis inverse: exact discrete, or (7) by forward Euler"
    ),
    "controller.psi.lo": Field(-3.0, "float"),
    "controller.psi.hi": Field(3.0, "float"),
    "controller.psi.nodes": Field(12, "int", "", ">= 2", lambda v: v >= 2),
    "controller.psi.width": Field(2.0, "float", "", "> 0", _pos),
    "controller.phi.lo": Field(-3.0, "float"),
    "controller.phi.hi": Field(3.0, "float"),
    "controller.phi.nodes": Field(12, "int", "", ">= 2", lambda v: v >= 2),
    "controller.phi.width": Field(2.0, "float", "", "> 0", _pos),
    "controller.phi.scale_width_with_dim": Field(True, "bool"),
    # initial conditions
    "initial.x_std": Field(0.5, "float", "", ">= 0", _nonneg, doc="x_i(0) ~ N(0, x_std²)"),
    "initial.W_std": Field(0.1, "float", "", ">= 0", _nonneg, doc="Ŵ_i(0) ~ N(0, W_std²)"),
    "initial.M1_std": Field(0.1, "float", "", ">= 0", _nonneg),
    "initial.Delta1_std": Field(0.1, "float", "", ">= 0", _nonneg, doc="Δ̂_{i,1}(0) = |N(0, std²)|"),
    "initial.xhat": Field(
        "zero", "str", choices=("zero", "measured"), doc="x̂_i(0) = 0, or x̂_{i,1}(0) = y_i(0) and the rest 0"
    ),
    # simulation
    "simulation.duration": Field(20.0, "float", "s", "> 0", _pos),
    "simulation.dt": Field(0.001, "float", "s", "> 0", _pos, doc="control sample time"),
    "simulation.seed": Field(0, "int"),
    "simulation.store_every": Field(
        1,
        "int",
        "samples",
        ">= 1",
        lambda v: v >= 1,
        doc="keep every k-th sample in signals.npz (metrics use every sample)",
    ),
    "recording.every": Field(
        10, "int", "samples", ">= 1", lambda v: v >= 1, doc="log every k-th sample to the Rerun recording"
    ),
    "simulation.backend": Field(
        "auto",
        "str",
        choices=("auto", "numba", "numpy"),
        doc="closed-loop kernel: compiled (numba) or the numpy reference; auto picks numba "
        "where it supports the configuration",
    ),
    "simulation.settle_start": Field(-1.0, "float", "s", "< duration; negative = duration/2"),
    # MuJoCo plant and reality effects (MuJoCo plant only; the analytic plant stays ideal)
    "mujoco.angle_disturbance": Field(
        "equivalent_torque",
        "str",
        choices=("equivalent_torque", "none"),
        doc="how the cos term of (49) enters the rigid body",
    ),
    "mujoco.contacts": Field(False, "bool", doc="collision detection (the arms cannot touch anything; off saves ~1/3)"),
    "mujoco.integrator": Field("RK4", "str", choices=("RK4", "Euler", "implicitfast", "implicit")),
    "reality.physics_substeps": Field(
        1, "int", "", "1..1000", lambda v: 1 <= v <= 1000, doc="physics steps per control period"
    ),
    "reality.damping": Field(0.0, "float", "N·m·s/rad", ">= 0", _nonneg),
    "reality.frictionloss": Field(0.0, "float", "N·m", ">= 0", _nonneg),
    "reality.torque_limit": Field(0.0, "float", "N·m", ">= 0 (0 = none)", _nonneg),
    "reality.sensor_noise_std": Field(0.0, "float", "rad", ">= 0", _nonneg),
    "reality.hysteresis_mismatch": Field(False, "bool", doc="plant actuator uses reality.plant_hysteresis"),
    "reality.plant_hysteresis.rho1": Field(1.0, "float"),
    "reality.plant_hysteresis.rho2": Field(1.0, "float"),
    "reality.plant_hysteresis.beta": Field(1.0, "float"),
    "reality.plant_hysteresis.chi": Field(0.5, "float"),
    "reality.plant_hysteresis.m": Field(2.0, "float", "", ">= 1", lambda v: v >= 1),
    # divergence bounds
    "bounds.max_abs_state": Field(1e4, "float", "", "> 0", _pos, doc="stop when |x| or |x̂| exceeds it"),
    "bounds.max_abs_control": Field(1e8, "float", "", "> 0", _pos, doc="stop when |u_d|, |v| or |u| exceeds it"),
    "bounds.max_abs_weight": Field(1e6, "float", "", "> 0", _pos, doc="stop when |Ŵ|, |M̂_1| or |Δ̂_1| exceeds it"),
    # validation criteria (arms validate)
    "validate.max_rms_tracking_error_settled": Field(0.03, "float", "rad", "> 0", _pos),
    "validate.max_abs_tracking_error_settled": Field(0.1, "float", "rad", "> 0", _pos),
    "validate.max_hysteresis_inverse_error": Field(1e-8, "float", "", "> 0", _pos),
    "validate.max_abs_state": Field(100.0, "float", "", "> 0", _pos),
    "validate.max_warnings": Field(0, "int", "", ">= 0", _nonneg),
}


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _unknown(key: str) -> ScenarioError:
    close = difflib.get_close_matches(key, SCHEMA.keys(), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return ScenarioError(f"unknown key '{key}'{hint}")


def _finite(x: float, key: str) -> float:
    if not math.isfinite(x):
        raise ScenarioError(f"{key} = {x!r}: must be a finite number")
    return x


def _coerce(key: str, value: Any) -> Any:
    """Check the type of ``value`` for ``key`` and return it normalised."""
    f = SCHEMA[key]
    bad = ScenarioError(f"{key} = {value!r}: expected {f.kind}")
    if f.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        value = _finite(float(value), key)
    elif f.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
    elif f.kind == "bool":
        if not isinstance(value, bool):
            raise bad
    elif f.kind == "str":
        if not isinstance(value, str):
            raise bad
        if f.choices and value not in f.choices:
            raise ScenarioError(f"{key} = {value!r}: must be one of {', '.join(f.choices)}")
    elif f.kind == "floats":
        if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            raise ScenarioError(f"{key} = {value!r}: expected a list of numbers")
        value = [_finite(float(v), key) for v in value]
    elif f.kind == "sines":
        ok = (
            isinstance(value, list)
            and len(value) > 0
            and all(isinstance(r, list) and len(r) == 3 and all(isinstance(v, (int, float)) for v in r) for r in value)
        )
        if not ok:
            raise ScenarioError(f"{key} = {value!r}: expected a list of [amplitude, rad/s, phase]")
        value = [[_finite(float(v), key) for v in r] for r in value]
    if f.check is not None and not f.check(value):
        raise ScenarioError(f"{key} = {value!r}: must satisfy {f.rule}")
    return value


def _parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ScenarioError(f"--set '{text}': expected dotted.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if key not in SCHEMA:
        raise _unknown(key)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # bare word: a string
    return key, value


def bundled_scenarios() -> list[str]:
    return sorted(p.stem for p in (asset_dir() / "scenarios").glob("*.toml"))


def _resolve(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file '{p}' not found")
        return p
    bundled = asset_dir() / "scenarios" / f"{name_or_path}.toml"
    if bundled.is_file():
        return bundled
    raise ScenarioError(
        f"unknown scenario '{name_or_path}': give a bundled name ({', '.join(bundled_scenarios())}) or a .toml path"
    )


@dataclass(frozen=True)
class Scenario:
    """A validated, fully defaulted scenario: ``values`` maps every schema key to its value."""

    values: dict
    source: str

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    @property
    def name(self) -> str:
        return self.values["name"]

    @property
    def order(self) -> int:
        return 3 if self["plant.model"] == "numerical_mas" else 2

    def section(self, prefix: str) -> dict:
        n = len(prefix) + 1
        return {k[n:]: v for k, v in self.values.items() if k.startswith(prefix + ".") and "." not in k[n:]}

    # -- builders of the frozen parameter objects ---------------------------------------
    def graph(self) -> Graph:
        """The communication graph, read and checked once (a Graph is immutable, so it is shared)."""
        cached = self.__dict__.get("_graph")
        if cached is not None:
            return cached
        ref = self["graph.file"]
        p = Path(ref)
        if not p.suffix:
            p = asset_dir() / "graphs" / f"{ref}.toml"
        if not p.is_file():
            raise ScenarioError(f"graph.file = {ref!r}: no such graph file")
        try:
            g = Graph.from_toml(p)
            g.check_spanning_tree()
        except (GraphError, KeyError, tomllib.TOMLDecodeError) as exc:
            raise ScenarioError(f"graph.file = {ref!r}: {exc}") from None
        object.__setattr__(self, "_graph", g)
        return g

    def hysteresis(self, prefix: str = "hysteresis") -> BoucWenParams:
        try:
            return BoucWenParams(**self.section(prefix))
        except ValueError as exc:
            raise ScenarioError(f"{prefix}: {exc}") from None

    def plant_hysteresis(self) -> BoucWenParams:
        if self["reality.hysteresis_mismatch"]:
            return self.hysteresis("reality.plant_hysteresis")
        return self.hysteresis()

    def controller(self, graph: Graph | None = None) -> ControllerParams:
        c = self.section("controller")
        g = self.graph() if graph is None else graph
        try:
            return ControllerParams(
                graph=g,
                rho=tuple(c["rho"]),
                tau=tuple(c["tau"]),
                eps=c["eps"],
                sigma=tuple(c["sigma"]),
                gain=tuple(c["gain"]),
                eta1=c["eta1"],
                gamma1=c["gamma1"],
                l_gain=tuple(c["l_gain"]),
                delta0=tuple(c["delta0"]),
                psi=RBFLayout(**self.section("controller.psi"), scale_width_with_dim=False),
                phi=RBFLayout(**self.section("controller.phi")),
                dt=self["simulation.dt"],
                w1_law=c["w1_law"],
                w1_gain=c["w1_gain"],
                w1_sigma=c["w1_sigma"],
                stepn_coupling=c["stepn_coupling"],
                discretization=c["discretization"],
            )
        except ValueError as exc:
            raise ScenarioError(f"controller: {exc}") from None

    def leader(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y0(t), y0'(t)) of the sum of sines y0 = Σ a·sin(ω t + φ), for an array of times."""
        rows = np.asarray(self["leader.sines"], float)
        a, w, ph = rows[:, 0], rows[:, 1], rows[:, 2]
        arg = np.multiply.outer(np.asarray(t, float), w) + ph
        return np.sin(arg) @ a, np.cos(arg) @ (a * w)

    def check_plant(self, kind: str | None) -> str:
        """The plant kind to run (``kind`` or ``plant.default``), checked against the model."""
        kind = kind or self["plant.default"]
        if kind not in ("analytic", "mujoco"):
            raise ScenarioError(f"unknown plant {kind!r}: use 'analytic' or 'mujoco'")
        if kind == "mujoco" and self["plant.model"] != "robot_arm":
            raise ScenarioError(f"--plant mujoco needs plant.model = 'robot_arm', scenario has {self['plant.model']!r}")
        return kind

    @property
    def settle_window(self) -> tuple[float, float]:
        t1 = self["simulation.duration"]
        t0 = self["simulation.settle_start"]
        return (t1 / 2.0 if t0 < 0 else t0, t1)


def _check_hysteresis(v: dict, prefix: str) -> None:
    b, c = v[f"{prefix}.beta"], v[f"{prefix}.chi"]
    if not b > abs(c):
        raise ScenarioError(f"{prefix}.beta = {b}, {prefix}.chi = {c}: must satisfy beta > |chi|")
    r1, r2 = v[f"{prefix}.rho1"], v[f"{prefix}.rho2"]
    if not r1 * r2 > 0:
        raise ScenarioError(f"{prefix}.rho1 = {r1}, {prefix}.rho2 = {r2}: must satisfy rho1*rho2 > 0 (same sign)")


def _check_shapes(v: dict) -> None:
    """Rules that involve several keys or the order n (after the merge)."""
    n = 3 if v["plant.model"] == "numerical_mas" else 2
    for key, length in (
        ("controller.rho", n),
        ("controller.tau", n - 1),
        ("controller.sigma", n),
        ("controller.gain", n),
        ("controller.l_gain", n),
        ("controller.delta0", n),
        ("controller.Q_diag", n),
    ):
        if len(v[key]) != length:
            raise ScenarioError(f"{key} = {v[key]}: needs {length} entries for n = {n} ({v['plant.model']})")
    if v["simulation.dt"] > min(v["controller.tau"]):
        raise ScenarioError(
            f"simulation.dt = {v['simulation.dt']}: must not exceed the smallest filter constant "
            f"controller.tau = {min(v['controller.tau'])}"
        )
    if v["simulation.dt"] > v["simulation.duration"]:
        raise ScenarioError(f"simulation.dt = {v['simulation.dt']}: larger than simulation.duration")
    _check_hysteresis(v, "hysteresis")
    if v["reality.hysteresis_mismatch"]:
        _check_hysteresis(v, "reality.plant_hysteresis")
    lg = np.asarray(v["controller.l_gain"])
    eig = np.linalg.eigvals(observer_matrix(lg))
    if not np.all(eig.real < 0):
        shown = ", ".join(f"{e.real:+.4g}{e.imag:+.4g}j" for e in eig)
        raise ScenarioError(
            f"controller.l_gain = {v['controller.l_gain']}: A - l c^T is not Hurwitz, eigenvalues {shown}"
        )
    for net in ("psi", "phi"):
        lo, hi = v[f"controller.{net}.lo"], v[f"controller.{net}.hi"]
        if not lo < hi:
            raise ScenarioError(f"controller.{net}.lo = {lo}, controller.{net}.hi = {hi}: must satisfy lo < hi")
    if v["plant.default"] == "mujoco" and v["plant.model"] != "robot_arm":
        raise ScenarioError(f"plant.default = 'mujoco': needs plant.model = 'robot_arm', got {v['plant.model']!r}")
    arm_own = v["arm.K"] * v["arm.link_length"] ** 2 / 12 + v["arm.K"] * v["arm.w"] ** 2
    if v["plant.model"] == "robot_arm" and v["arm.J"] < arm_own:
        raise ScenarioError(f"arm.J = {v['arm.J']}: smaller than the link's own inertia about the axis {arm_own:.6g}")
    if v["simulation.settle_start"] >= v["simulation.duration"]:
        raise ScenarioError(f"simulation.settle_start = {v['simulation.settle_start']}: must be < duration")


def load_scenario(name_or_path: str, overrides: list[str] | tuple = (), **direct: Any) -> Scenario:
    """Load a bundled or file scenario, apply ``--set`` overrides and direct values, validate.

    ``direct`` maps schema keys (dots allowed via ``**{"simulation.dt": 1e-3}``) to values.
    """
    path = _resolve(name_or_path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    values = {k: copy.deepcopy(f.default) for k, f in SCHEMA.items()}
    for key, value in _flatten(raw).items():
        if key not in SCHEMA:
            raise _unknown(key)
        values[key] = _coerce(key, value)
    for text in overrides:
        key, value = _parse_override(text)
        values[key] = _coerce(key, value)
    for key, value in direct.items():
        if value is None:
            continue
        if key not in SCHEMA:
            raise _unknown(key)
        values[key] = _coerce(key, value)
    _check_shapes(values)
    scn = Scenario(values, str(path))
    # Build once so that every error surfaces before anything runs.
    scn.controller()
    scn.hysteresis()
    scn.plant_hysteresis()
    return scn


def schema_markdown() -> str:
    """The table of docs/scenarios.md, generated from :data:`SCHEMA`."""
    rows = ["| key | type | default | unit | rule | meaning |", "|---|---|---|---|---|---|"]
    for key, f in SCHEMA.items():
        rule = f.rule or (f"one of {', '.join(f.choices)}" if f.choices else "")
        default = f.default if not isinstance(f.default, float) else repr(f.default)
        rows.append(f"| `{key}` | {f.kind} | `{default}` | {f.unit} | {rule} | {f.doc} |")
    return "\n".join(rows)
