"""The communication digraph of the followers and the leader (Sect. 2.1, Lemma 2).

a_ij > 0 iff follower i receives from follower j; b_i > 0 iff i receives the leader.
L = D − A, H = L + B.  Assumption 3 (a directed spanning tree rooted at the leader)
is checked with ``scipy.sparse.csgraph``; Lemma 2 then says every eigenvalue of H
has positive real part.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import breadth_first_order

__all__ = ["Graph", "GraphError", "random_digraph"]


class GraphError(ValueError):
    """A graph that breaks Assumption 3 or is malformed."""


@dataclass(frozen=True)
class Graph:
    """Weighted digraph of N followers plus the leader.

    Parameters
    ----------
    adjacency : (N, N) array
        a_ij >= 0, the weight follower i gives to follower j; zero diagonal.
    pinning : (N,) array
        b_i >= 0, the weight follower i gives to the leader.
    name : str
        Label for plots and recordings.
    """

    adjacency: np.ndarray
    pinning: np.ndarray
    name: str = ""
    _nbr: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = np.array(self.adjacency, dtype=float)
        b = np.array(self.pinning, dtype=float).reshape(-1)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            raise GraphError(f"adjacency must be N×N, got shape {a.shape}")
        n = a.shape[0]
        if b.shape != (n,):
            raise GraphError(f"pinning must have N = {n} entries, got {b.size}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise GraphError("graph weights must be finite (no NaN or inf)")
        if np.any(a < 0):
            i, j = np.argwhere(a < 0)[0]
            raise GraphError(f"edge weight a[{i + 1},{j + 1}] = {a[i, j]} must be >= 0")
        if np.any(b < 0):
            i = int(np.argmin(b))
            raise GraphError(f"pinning weight b[{i + 1}] = {b[i]} must be >= 0")
        if np.any(np.diag(a) != 0):
            i = int(np.flatnonzero(np.diag(a))[0])
            raise GraphError(f"self-loop at agent {i + 1}: a_ii must be 0")
        a.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "adjacency", a)
        object.__setattr__(self, "pinning", b)
        object.__setattr__(self, "_nbr", _neighbour_table(a))

    # -- sizes and matrices -------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self.adjacency.shape[0]

    @property
    def degree(self) -> np.ndarray:
        """d_i = Σ_j a_ij."""
        return self.adjacency.sum(axis=1)

    @property
    def laplacian(self) -> np.ndarray:
        """L = D − A."""
        return np.diag(self.degree) - self.adjacency

    @property
    def H(self) -> np.ndarray:
        """H = L + B (Lemma 2)."""
        return self.laplacian + np.diag(self.pinning)

    @property
    def neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        """Padded neighbour table ``(index, weight)``, each (N, K), K = max in-degree.

        Padding entries point at the agent itself with weight 0, so that a gather
        ``msg[index]`` never touches a non-neighbour.
        """
        return self._nbr

    def neighbour_sets(self) -> list[list[int]]:
        """N_i as 0-based indices."""
        return [list(np.flatnonzero(row > 0)) for row in self.adjacency]

    # -- Assumption 3 and Lemma 2 ----------------------------------------------------
    def unreachable(self) -> list[int]:
        """Followers (1-based) with no directed path from the leader."""
        n = self.n_agents
        aug = np.zeros((n + 1, n + 1))
        aug[0, 1:] = self.pinning  # edge leader -> i
        aug[1:, 1:] = self.adjacency.T  # edge j -> i has weight a_ij
        reached = breadth_first_order(aug, 0, directed=True, return_predecessors=False)
        return sorted(set(range(1, n + 1)) - set(int(k) for k in reached))

    def check_spanning_tree(self) -> None:
        """Raise GraphError naming the followers the leader cannot reach (Assumption 3)."""
        missing = self.unreachable()
        if missing:
            raise GraphError(
                "graph has no directed spanning tree rooted at the leader: "
                f"the leader cannot reach agent(s) {', '.join(map(str, missing))}"
            )

    def lemma2_min_real_part(self) -> float:
        """min Re λ(H); Lemma 2 says it is > 0 under Assumption 3."""
        return float(np.linalg.eigvals(self.H).real.min())

    # -- input / output -------------------------------------------------------------------
    @classmethod
    def from_edges(cls, n: int, edges, pinning, name: str = "") -> Graph:
        """Build from ``edges = [(from_j, to_i, weight), ...]`` with 1-based agents."""
        a = np.zeros((n, n))
        seen = set()
        for e in edges:
            if not isinstance(e, (list, tuple)) or len(e) != 3:
                raise GraphError(f"edge {e!r} must be [from, to, weight]")
            if any(isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) for v in e):
                raise GraphError(f"edge {list(e)!r} must be [from, to, weight] of numbers")
            if int(e[0]) != e[0] or int(e[1]) != e[1]:
                raise GraphError(f"edge {list(e)!r}: agents are numbered by integers 1..{n}")
            j, i, w = int(e[0]), int(e[1]), float(e[2])
            if not (1 <= i <= n and 1 <= j <= n):
                raise GraphError(f"edge {list(e)!r} names an agent outside 1..{n}")
            if i == j:
                raise GraphError(f"edge {list(e)!r} is a self-loop at agent {i}")
            if (j, i) in seen:
                raise GraphError(f"edge {list(e)!r}: the link {j} -> {i} is given twice")
            seen.add((j, i))
            a[i - 1, j - 1] = w
        return cls(a, np.asarray(pinning, dtype=float), name)

    FILE_KEYS = ("name", "n_agents", "pinning", "edges")

    @classmethod
    def from_toml(cls, path: str | Path) -> Graph:
        """Read a graph file (docs/scenarios.md): every rule checked, a :class:`GraphError` naming the key."""
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        return cls.from_dict(data, Path(path).stem)

    @classmethod
    def from_dict(cls, data: dict, default_name: str = "") -> Graph:
        """A graph from the tables of a graph file (``n_agents``, ``pinning``, ``edges``, ``name``)."""
        unknown = sorted(set(data) - set(cls.FILE_KEYS))
        if unknown:
            raise GraphError(f"unknown key {unknown[0]!r} (a graph file has {', '.join(cls.FILE_KEYS)})")
        n = data.get("n_agents")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise GraphError(f"n_agents = {n!r}: expected an integer >= 1")
        name = data.get("name", default_name)
        if not isinstance(name, str):
            raise GraphError(f"name = {name!r}: expected a string")
        pins = data.get("pinning", {})
        if not isinstance(pins, dict):
            raise GraphError(f"pinning = {pins!r}: expected a table {{ agent = weight }}, e.g. {{ 1 = 4.0 }}")
        pin = np.zeros(n)
        for key, w in pins.items():
            try:
                i = int(key)
            except ValueError:
                raise GraphError(f"pinning key {key!r}: expected an agent number 1..{n}") from None
            if not 1 <= i <= n:
                raise GraphError(f"pinning {{ {key} = {w!r} }}: agent {i} is outside 1..{n}")
            if isinstance(w, bool) or not isinstance(w, (int, float)):
                raise GraphError(f"pinning {{ {key} = {w!r} }}: expected a number")
            pin[i - 1] = float(w)
        edges = data.get("edges")
        if not isinstance(edges, list):
            raise GraphError(f"edges = {edges!r}: expected a list of [from, to, weight]")
        return cls.from_edges(n, edges, pin, name)

    def to_toml(self, path: str | Path, comment: str = "") -> None:
        """Write in the format of :meth:`from_toml` (1-based agents, exact float repr)."""
        lines = [f"# {line}" for line in comment.splitlines()]
        lines += [f'name = "{self.name}"', f"n_agents = {self.n_agents}"]
        pins = ", ".join(f"{i + 1} = {w!r}" for i, w in enumerate(self.pinning.tolist()) if w > 0)
        lines.append(f"pinning = {{ {pins} }}")
        lines.append("edges = [")
        for i, j in np.argwhere(self.adjacency > 0):
            lines.append(f"  [{j + 1}, {i + 1}, {float(self.adjacency[i, j])!r}],")
        lines.append("]")
        Path(path).write_text("\n".join(lines) + "\n")


def _neighbour_table(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = a.shape[0]
    counts = (a > 0).sum(axis=1)
    k = max(int(counts.max()) if n else 0, 1)
    idx = np.repeat(np.arange(n)[:, None], k, axis=1)
    w = np.zeros((n, k))
    for i in range(n):
        js = np.flatnonzero(a[i] > 0)
        idx[i, : js.size] = js
        w[i, : js.size] = a[i, js]
    idx.setflags(write=False)
    w.setflags(write=False)
    return idx, w


def random_digraph(
    n: int,
    rng: np.random.Generator,
    *,
    extra_edge_prob: float = 0.1,
    weight_range: tuple[float, float] = (0.5, 2.0),
    leader_weight: float = 4.0,
    pinned: int = 1,
) -> Graph:
    """A random digraph with a spanning tree rooted at the leader.

    A random tree is grown from follower 1 (pinned to the leader with
    ``leader_weight``), then extra edges are added with probability
    ``extra_edge_prob``; with ``pinned`` > 1, that many followers in all hear the leader (follower 1
    and others drawn at random, each with ``leader_weight``), drawn after the rest, so the graph's
    edges are those of ``pinned = 1``.  Reproducible from ``rng``.
    """
    if not 1 <= pinned <= n:
        raise ValueError(f"pinned = {pinned}: must be in 1..{n}")
    a = np.zeros((n, n))
    order = np.concatenate([[0], 1 + rng.permutation(n - 1)]) if n > 1 else np.array([0])
    for k in range(1, n):
        parent = order[rng.integers(0, k)]
        a[order[k], parent] = rng.uniform(*weight_range)
    extra = (rng.random((n, n)) < extra_edge_prob) & (a == 0)
    np.fill_diagonal(extra, False)
    a[extra] = rng.uniform(*weight_range, size=int(extra.sum()))
    b = np.zeros(n)
    b[0] = leader_weight
    if pinned > 1:
        b[1 + rng.choice(n - 1, pinned - 1, replace=False)] = leader_weight
    return Graph(a, b, name=f"random{n}" if pinned == 1 else f"random{n}p{pinned}")
