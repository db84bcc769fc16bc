"""The cases of a campaign: seeds × topologies × grid points, each a fully resolved scenario.

A case travels by value: its resolved scenario (the nested tables of a TOML file), its graph
(adjacency and pinning) and the contents of the files its scenario names (``network.schedule``
with the graphs it lists, ``network.trace``), so a worker on another machine needs no file of this
one: it writes them into a folder of its own, named by their hash, before the run.  Its key is a
hash of everything that defines it (the resolved scenario, the graph, those files' contents, the
plant), so a resumed campaign skips exactly the cases already done, whatever changed around them.

Random topologies (``random:N``) are the class :func:`controllers.graph.random_digraph` draws from
``numpy.random.default_rng([seed, N])``: a random tree grown from follower 1 (pinned with
b_1 = 4), extra edges with probability 0.1, weights uniform on [0.5, 2].  The class is pinned by a
test (the graphs' hashes for a few seeds), so that results on it stay comparable.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import os
import shutil
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import tomli_w

from controllers import CONTROLLERS
from controllers.graph import Graph, random_digraph

from ..network import NETWORKS
from ..plants import PLANTS
from ..scenario import FILE_KEYS, Scenario, ScenarioError, build_scenario, load_scenario

__all__ = [
    "Case",
    "parse_seeds",
    "parse_topology",
    "parse_grid",
    "random_topology",
    "build_cases",
    "case_on",
    "first_repeat",
    "graph_payload",
]


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a campaign, self-contained."""

    key: str
    seed: int
    topology: str
    plant: str
    raw: dict  # the resolved scenario, as nested tables
    graph: dict  # {"name", "adjacency", "pinning"}
    grid: dict = field(default_factory=dict)  # {dotted key: value} of its grid point
    files: dict = field(default_factory=dict)  # {dotted key: {file name: text}}, the first name the key's file
    # the modules that registered the plug-ins it names at run time (imported first where it runs)
    plugins: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.plugins is None:
            object.__setattr__(self, "plugins", plugin_modules(self.raw))

    def scenario(self) -> Scenario:
        """The case's scenario, built from its values alone (its files written where this process runs)."""

        for module in self.plugins or ():
            if module not in sys.modules:  # a worker: the plug-in registers itself on import
                importlib.import_module(module)
        g = Graph(
            np.asarray(self.graph["adjacency"], float),
            np.asarray(self.graph["pinning"], float),
            name=self.graph["name"],
        )
        raw = self.raw
        if self.files:
            raw = json.loads(json.dumps(raw))
            for key, texts in self.files.items():
                sec, _, leaf = key.partition(".")
                raw[sec][leaf] = str(_materialise(texts))
        return build_scenario(raw, source=f"campaign case {self.key}", graph=g)


def plugin_modules(raw: dict) -> tuple[str, ...]:
    """The modules that registered, in this process, the plant model, controller kind and network model
    ``raw`` names (none for built-in ones, entry points and dotted paths: every process finds those)."""

    out = []
    for registry, sec, tag in ((PLANTS, "plant", "model"), (CONTROLLERS, "controller", "kind"),
                               (NETWORKS, "network", "model")):  # fmt: skip
        name = raw.get(sec, {}).get(tag) if isinstance(raw.get(sec), dict) else None
        origin = registry.origin(name) if isinstance(name, str) else None
        if origin and origin not in out:
            out.append(origin)
    return tuple(out)


def _materialise(texts: dict[str, str]) -> Path:
    """Write a case's files into ``$TMPDIR/arms-case-files/<hash>/`` (once per content); the first's path."""
    digest = hashlib.sha1(json.dumps(texts, sort_keys=True).encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "arms-case-files" / digest
    if not folder.is_dir():
        tmp = folder.with_name(f"{digest}.{os.getpid()}.tmp")
        tmp.mkdir(parents=True, exist_ok=True)
        for name, text in texts.items():
            (tmp / name).write_text(text)
        try:
            tmp.rename(folder)
        except OSError:  # another process of this machine wrote the same files first
            shutil.rmtree(tmp, ignore_errors=True)
    return folder / next(iter(texts))


def case_files(raw: dict) -> dict[str, dict[str, str]]:
    """The contents of the files ``raw`` names (``FILE_KEYS``), by value: a schedule with the graphs it
    lists renamed ``graph0.toml``, ``graph1.toml``, ... beside it; a trace as it is."""

    out = {}
    for key in FILE_KEYS:
        sec, _, leaf = key.partition(".")
        value = raw.get(sec, {}).get(leaf)
        if not isinstance(value, str) or not value:
            continue
        path = Path(value)
        try:
            text = path.read_text()
            if key != "network.schedule":
                out[key] = {path.name: text}
                continue
            data = tomllib.loads(text)
            texts = {}
            for n, row in enumerate(data["switches"]):
                gp = Path(str(row[1]))
                texts[f"graph{n}.toml"] = (gp if gp.is_absolute() else path.parent / gp).read_text()
                row[1] = f"graph{n}.toml"
        except (OSError, KeyError, TypeError, IndexError, tomllib.TOMLDecodeError) as exc:
            raise ScenarioError(f"{key} = {value!r}: cannot read it for the campaign's cases ({exc})") from None
        out[key] = {path.name: tomli_w.dumps(data), **texts}
    return out


def parse_seeds(text: str) -> range:
    """``A:B`` -> seeds A..B−1 (B exclusive, like Python slices); ``K`` -> the single seed K."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":", 1))
        else:
            a = int(text)
            b = a + 1
    except ValueError:
        raise ScenarioError(f"--seeds {text!r}: expected A:B with integers A < B") from None
    if b <= a or a < 0:
        raise ScenarioError(f"--seeds {text!r}: expected A:B with integers 0 <= A < B")
    return range(a, b)


def parse_topology(text: str | None) -> int | None:
    """``random:N`` -> N followers; None or ``scenario`` -> the scenario's graph."""
    if text is None or text == "scenario":
        return None
    kind, _, n = text.partition(":")
    if kind != "random" or not n.isdigit() or int(n) < 1:
        raise ScenarioError(f"--topology {text!r}: expected random:N with N >= 1, or scenario")
    return int(n)


def parse_grid(texts: list[str]) -> list[tuple[str, list]]:
    """``KEY=[V1, V2, ...]`` (a TOML array, so list-valued keys work) -> [(KEY, [V1, V2, ...])]."""
    out = []
    for text in texts:
        if "=" not in text:
            raise ScenarioError(f"--grid {text!r}: expected KEY=[V1, V2, ...]")
        key, raw = text.split("=", 1)
        try:
            values = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"--grid {text!r}: the values must be a TOML array ({exc})") from None
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"--grid {text!r}: the values must be a non-empty TOML array [V1, V2, ...]")
        if key.strip() in (k for k, _ in out):
            raise ScenarioError(f"--grid {key.strip()!r} is given twice")
        out.append((key.strip(), values))
    return out


def random_topology(n: int, seed: int, pinned: int = 1) -> Graph:
    """The random digraph of ``n`` followers for ``seed`` (the class of ``--topology random:N``); with
    ``pinned`` > 1 the same graph with that many followers pinned (:func:`controllers.graph.random_digraph`)."""
    g = random_digraph(n, np.random.default_rng([seed, n]), pinned=pinned)
    return Graph(g.adjacency, g.pinning, name=f"{g.name}_seed{seed}")


def graph_payload(g: Graph) -> dict:
    return {"name": g.name, "adjacency": g.adjacency.tolist(), "pinning": g.pinning.tolist()}


def _toml_literal(v: Any) -> str:
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def _key(raw: dict, graph: dict, plant: str, files: dict | None = None) -> str:
    body = {k: v for k, v in raw.items() if k not in ("name", "description", "version")}
    if files:  # a file counts by its contents, not by where it lies
        body = json.loads(json.dumps(body, default=str))
        for key in files:
            sec, _, leaf = key.partition(".")
            body[sec][leaf] = "<by value>"
    parts = {"scenario": body, "graph": graph, "plant": plant}
    if files:  # (only then: the keys of campaigns without files stay what they were)
        parts["files"] = files
    blob = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def case_on(scn: Scenario, g: Graph, seed: int, label: str, kind: str, point: dict | None = None) -> Case:
    """The case of ``scn`` on graph ``g`` with seed ``seed`` (its initial conditions), on plant ``kind``;
    ``label`` names its graph class, ``point`` its grid point."""
    scn = msgspec.structs.replace(scn, simulation=msgspec.structs.replace(scn.simulation, seed=seed))
    raw = scn.as_dict()
    raw["graph"] = {"file": g.name or "inline"}
    payload = graph_payload(g)
    files = case_files(raw)
    return Case(_key(raw, payload, kind, files), seed, label, kind, raw, payload, dict(point or {}), files)


def first_repeat(cases: list[Case]) -> tuple[Case, Case] | None:
    """The first two cases of ``cases`` that run the same thing (one key), or None."""
    seen: dict[str, Case] = {}
    for c in cases:
        if c.key in seen:
            return seen[c.key], c
        seen[c.key] = c
    return None


def build_cases(
    scenario: str,
    seeds: range,
    overrides: list[str],
    topologies: list[int | None],
    grid: list[tuple[str, list]],
    plant: str | None,
) -> tuple[Scenario, list[Case]]:
    """Every case of the campaign (grid points × topologies × seeds), validated before any runs."""
    points = list(itertools.product(*[[(k, v) for v in vals] for k, vals in grid])) if grid else [()]

    def sets_of(point) -> list[str]:
        return [*overrides, *(f"{k}={_toml_literal(v)}" for k, v in point)]

    base = load_scenario(scenario, sets_of(points[0]))  # bad input fails here, before any case
    kind = base.check_plant(plant)
    cases: list[Case] = []
    for point in points:
        scn_point = load_scenario(scenario, sets_of(point)) if point else base
        for topo in topologies:
            for seed in seeds:
                if topo is not None:
                    g = random_topology(topo, seed)
                    label = f"random:{topo}"
                else:
                    g = scn_point.graph()
                    label = "scenario"
                cases.append(case_on(scn_point, g, seed, label, kind, dict(point)))
    if first_repeat(cases) is not None:
        raise ScenarioError("two cases of this campaign are the same (a grid value repeated?)")
    return base, cases
