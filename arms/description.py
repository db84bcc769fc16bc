"""A run described as plain data: what the figures and the recording need to know of it.

Made where the scenario and the plant are (the command), read where the figures are drawn and
the recording is logged (the output process, :mod:`arms.outputs`), so it imports neither the
loop nor numba: :class:`RunInfo` (what the figures need besides the signals),
:func:`describe_run` (the static parts of a recording: parameters, graph, links, the arms'
geometry from the MJCF scene) and :class:`RecordingFeed` (which samples and agents a recording
keeps).
"""

from __future__ import annotations

import numpy as np

from arms.core.section import flatten_keys

__all__ = ["RunInfo", "RecordingFeed", "describe_run", "describe_arms", "graph_layout", "SCALAR_SIGNALS", "pad"]

SCALAR_SIGNALS = ("y", "u_d", "v", "u", "theta")  # every run; the controller's own signals follow


class RunInfo:
    """What the figures need to know of a run besides its signals (plain data, cheap to send)."""

    def __init__(self, label, plant, n_agents, duration, output_unit, estimate, order, input_name="input",
                 input_unit=""):  # fmt: skip
        self.label, self.plant, self.n_agents, self.duration = label, plant, int(n_agents), float(duration)
        self.output_unit, self.estimate, self.order = output_unit, estimate, int(order)
        self.input_name, self.input_unit = input_name, input_unit

    @classmethod
    def of(cls, scn, plant: str) -> RunInfo:
        pm = scn.plant_model
        return cls(
            scn.label,
            plant,
            scn.graph().n_agents,
            scn.simulation.duration,
            pm.output_unit,
            scn.controller_kind.estimate,
            scn.order,
            pm.input_name,
            pm.input_unit,
        )

    @property
    def key(self) -> tuple[str, str]:
        return self.label, self.plant


def pad(i: int, n: int) -> str:
    """Agent i's number (0-based i), zero-padded for N agents: ``03``, ``003``."""
    return f"{i + 1:0{max(2, len(str(n)))}d}"


def graph_layout(graph) -> dict[str, tuple[float, float]]:
    """Node positions: the leader on the left, each follower in the column of its depth (hops from
    the leader), spread vertically; readable for the graphs of this testbed (up to a few dozen)."""
    from scipy.sparse.csgraph import shortest_path  # (arms.core.lazy: not in the output process)

    N = graph.n_agents
    aug = np.zeros((N + 1, N + 1))
    aug[0, 1:] = graph.pinning > 0
    aug[1:, 1:] = (graph.adjacency > 0).T  # edge j -> i
    depth = shortest_path(aug, directed=True, unweighted=True, indices=0)
    pos = {"leader": (0.0, 0.0)}
    for d in sorted(set(depth[1:][np.isfinite(depth[1:])])):
        members = [i for i in range(N) if depth[i + 1] == d]
        for k, i in enumerate(members):
            pos[str(i + 1)] = (160.0 * d, 90.0 * (k - 0.5 * (len(members) - 1)))
    for i in range(N):  # unreachable agents (not in a valid scenario) go to a last column
        pos.setdefault(str(i + 1), (160.0 * (N + 1), 90.0 * i))
    return pos


def describe_run(scn, graph, plant_kind: str, network: dict | None = None, *, offset: float = 0.0, detail: int = 24):
    """Everything static the recording of a run logs at its start, as plain data: the parameters,
    the graph, the arms' geometry (from the MJCF model, for the first ``detail`` arms; the bases and
    hinges of all of them) and the network's links.  Made where the scenario and MuJoCo are (the
    command), logged where Rerun is (:meth:`arms.recording.RunRecorder.begin_described`)."""
    N = graph.n_agents
    kind = scn.controller_kind
    lines = [f"# {scn.label} on {plant_kind}", "", f"source: `{scn.source}`", "", "| key | value |", "|---|---|"]
    lines += [f"| `{k}` | `{v}` |" for k, v in flatten_keys(scn.as_dict()).items()]
    network = network or {}
    dynamic = bool(network.get("links")) and bool(network.get("per_link"))
    edges, rows = [], ["| from | to | weight |", "|---|---|---|"]
    for i in range(N):
        if graph.pinning[i] > 0:
            edges.append(("leader", str(i + 1)))
            rows.append(f"| leader | {i + 1} | {graph.pinning[i]:g} |")
        for j in np.flatnonzero(graph.adjacency[i] > 0):
            edges.append((str(j + 1), str(i + 1)))
            rows.append(f"| {j + 1} | {i + 1} | {graph.adjacency[i, j]:g} |")
    layout = graph_layout(graph)
    ids = ["leader"] + [str(i + 1) for i in range(N)]
    desc = {
        "N": N,
        "n": scn.order,
        "detail": min(N, max(1, int(detail))),
        "estimate": kind.estimate,
        "ctrl": dict(kind.signals(scn.order)),
        "params": "\n".join(lines),
        "graph": {
            "ids": ids,
            "labels": ["leader"] + [f"agent {i + 1}" for i in range(N)],
            "positions": [layout[k] for k in ids],
            "edges": edges,
            "weights": "\n".join(rows),
            "static_edges": not dynamic,
        },
        "links": [("leader" if a == 0 else str(a), str(b)) for a, b in network["links"]] if dynamic else None,
        "events": dynamic,  # the model says which followers sent at each sample (net_agent_sent)
        "arms": _arm_spec(scn, N, offset, min(N, max(1, int(detail)))) if scn.plant_model.has_arms else None,
    }
    return desc


def _arm_spec(scn, N: int, offset: float, detail: int) -> dict:
    """What :func:`describe_arms` needs (plain numbers): the geometry itself is taken from the MJCF
    scene where the recording is made (the output process, beside the loop)."""
    arm = scn.arm
    return {
        "N": N,
        "J": arm.per_arm("J", N),
        "K": arm.per_arm("K", N),
        "w": arm.per_arm("w", N),
        "g": arm.g,
        "link_length": arm.link_length,
        "offset": offset,
        "detail": detail,
    }


def describe_arms(N: int, J, K, w, g: float, link_length: float, offset: float, detail: int) -> dict:
    """The arms' visual geometry from the compiled MJCF scene: the visual geoms of the first
    ``detail`` arms, and every arm's base pose, hinge axis and link frame.

    Beyond ``detail`` arms the scene is compiled for the first ``max(detail, 2)`` only: the arms
    stand in a row (``build_scene``'s layout, equal spacing, the same arm), so the others' frames
    are the first arm's, moved along the row; the row is checked on the compiled ones.  Compiling
    1000 arms only for their geometry took ~400 MB and ~1 s beside the loop.
    """
    import mujoco  # (arms.core.lazy: only where the geometry is needed, the output process)

    from .scene import arm_name, build_scene  # (not through arms.plants: that would load numba here)

    full = N
    M = N if N <= max(detail, 2) else max(detail, 2)

    def first(v):
        return v[:M] if isinstance(v, list | tuple | np.ndarray) and np.ndim(v) > 0 else v

    N = M
    m = build_scene(M, J=first(J), K=first(K), g=g, w=first(w), link_length=link_length)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    visual: dict[int, list[int]] = {}  # body id -> its visual geoms (group 2)
    for g in np.flatnonzero(m.geom_group == 2):
        visual.setdefault(int(m.geom_bodyid[g]), []).append(int(g))
    kinds = {
        mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
        mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
        mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    }
    base_pos, base_quat, link_pos, link_quat, axes, geoms = [], [], [], [], [], []
    for i in range(N):
        base = m.body(arm_name("base", i + 1, N)).id
        link = m.body(arm_name("link", i + 1, N)).id
        base_pos.append(d.xpos[base] + np.array([0.0, offset, 0.0]))
        base_quat.append(d.xquat[base].copy())
        link_pos.append(m.body_pos[link].copy())
        link_quat.append(m.body_quat[link].copy())
        axes.append(np.array(m.joint(arm_name("hinge", i + 1, N)).axis))
        if i < detail:
            mine = []
            for body, where in ((base, "base"), (link, "link")):
                for g in visual.get(body, ()):
                    rgba = (m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]) * 255
                    mine.append(
                        {
                            "body": where,
                            "name": m.geom(g).name.split("/")[1],
                            "kind": kinds.get(int(m.geom_type[g]), "box"),
                            "size": m.geom_size[g].copy(),
                            "pos": m.geom_pos[g].copy(),
                            "quat": m.geom_quat[g].copy(),
                            "rgba": rgba.astype(np.uint8) if where == "base" else None,
                        }
                    )
            geoms.append(mine)
    if full > M:  # the rest of the row
        origin, step = base_pos[0], base_pos[1] - base_pos[0]
        if not np.allclose(base_pos[M - 1], origin + (M - 1) * step, atol=1e-12):
            raise RuntimeError("the arms of the scene do not stand in an evenly spaced row")
        for i in range(M, full):
            base_pos.append(origin + i * step)
            base_quat.append(base_quat[0].copy())
            link_pos.append(link_pos[0].copy())
            link_quat.append(link_quat[0].copy())
            axes.append(axes[0].copy())
    return {
        "base_pos": np.array(base_pos),
        "base_quat": np.array(base_quat),
        "link_pos": np.array(link_pos),
        "link_quat": np.array(link_quat),
        "axes": np.array(axes),
        "geoms": geoms,
        "link_length": float(link_length),
    }


class RecordingFeed:
    """Which samples of a run the recording keeps: every ``every``-th, counted over the whole run;
    and of which agents: every agent's outputs and actuator signals, the state and the controller's
    signals of the first ``detail`` agents only (the others' are not recorded).

    A network model that says which followers sent at each sample (``net_agent_sent``) also gets
    ``net_agent_events``: per follower, its events since the run began, up to each kept sample
    (counted over every sample, so nothing between two kept ones is lost)."""

    NETWORK = ("net_sent", "net_arrived", "net_link_age", "net_link_weight", "net_link_sent", "net_link_arrived")
    EVENTS = "net_agent_events"
    ALL_AGENTS = ("time", "y0", *SCALAR_SIGNALS, *NETWORK, EVENTS)

    def __init__(self, every: int):
        self.every = max(1, int(every))
        self.k: dict[str, int] = {}
        self.names: dict[str, tuple[str, ...]] = {}
        self.detail: dict[str, int] = {}
        self.events: dict[str, np.ndarray | None] = {}

    def begin(self, root: str, ctrl_signals, with_links: bool, detail: int | None = None) -> None:
        self.k[root] = 0
        self.names[root] = ("time", "y0", "x", *SCALAR_SIGNALS, *ctrl_signals, *(self.NETWORK if with_links else ()))
        self.detail[root] = detail
        self.events[root] = None

    def select(self, root: str, c: dict) -> dict | None:
        """The kept rows of chunk ``c`` (copies), or None if it has none."""
        rows = c["time"].size
        k0 = self.k[root]
        self.k[root] = k0 + rows
        first = (-k0) % self.every
        counts = None
        if "net_agent_sent" in c:  # per follower, events so far: summed over every sample, kept or not
            sent = c["net_agent_sent"]
            before = self.events[root] if self.events[root] is not None else np.zeros(sent.shape[1])
            counts = before[None, :] + np.cumsum(sent, axis=0)
            self.events[root] = counts[-1].copy() if rows else before
        if first >= rows:
            return None
        d = self.detail[root]
        out = {} if counts is None else {self.EVENTS: np.ascontiguousarray(counts[first :: self.every])}
        for n in self.names[root]:
            if n not in c:
                continue
            arr = c[n][first :: self.every]
            if d is not None and n not in self.ALL_AGENTS:
                arr = arr[:, :d]
            out[n] = np.ascontiguousarray(arr)
        return out
