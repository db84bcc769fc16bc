"""The output process: a command's Rerun recording and figures, made beside its loop.

``arms run``, ``compare`` and ``validate`` start this process first thing.  While the command
imports the physics and compiles nothing (the kernels come from the cache) and runs the loop,
the output process imports Rerun and matplotlib, takes the recorded samples chunk by chunk as
they come, and draws the figures once the run's signals are written; the command ends when
both are done.  On two cores the user waits for the loop and its imports, not for the outputs.

Messages go to the child's standard input as pickles: ``("open", recorder arguments)``,
``("begin", root, scenario, graph, plant, network)``, ``("rows", root, samples)``,
``("flush", root)``, ``("end", root, metrics)``, ``("figures", folder, result)``,
``("comparison", folder, a, b)``, ``("close",)``.  The child answers once, at the end, with a
pickle on its standard output: the files it wrote, or the error that stopped it.  It is a
:class:`arms.processes.Child` (own process group, ended with the command on failure or
interruption) and it ends by itself if the command dies (end of its input).

The samples sent are those the recording keeps (every ``recording.every``-th); the selection is
:class:`RecordingFeed`, shared with the in-process :class:`arms.recording.RunRecorder`.
"""

from __future__ import annotations

import collections
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["RecordingFeed", "OutputProcess", "OutputError", "RunInfo", "describe_run", "graph_layout", "SCALAR_SIGNALS"]

SCALAR_SIGNALS = ("y", "u_d", "v", "u", "theta")  # every run; the controller's own signals follow


class RunInfo:
    """What the figures need to know of a run besides its signals (plain data, cheap to send)."""

    def __init__(self, label, plant, n_agents, duration, output_unit, estimate, order):
        self.label, self.plant, self.n_agents, self.duration = label, plant, int(n_agents), float(duration)
        self.output_unit, self.estimate, self.order = output_unit, estimate, int(order)

    @classmethod
    def of(cls, scn, plant: str) -> RunInfo:
        return cls(
            scn.label,
            plant,
            scn.graph().n_agents,
            scn.simulation.duration,
            scn.plant_model.output_unit,
            scn.controller_kind.estimate,
            scn.order,
        )

    @property
    def key(self) -> tuple[str, str]:
        return self.label, self.plant


def _pad(i: int, n: int) -> str:
    return f"{i + 1:0{max(2, len(str(n)))}d}"


def graph_layout(graph) -> dict[str, tuple[float, float]]:
    """Node positions: the leader on the left, each follower in the column of its depth (hops from
    the leader), spread vertically; readable for the graphs of this testbed (up to a few dozen)."""
    import numpy as np
    from scipy.sparse.csgraph import shortest_path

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
    import numpy as np

    from .scenario import _flatten

    N = graph.n_agents
    kind = scn.controller_kind
    lines = [f"# {scn.label} on {plant_kind}", "", f"source: `{scn.source}`", "", "| key | value |", "|---|---|"]
    lines += [f"| `{k}` | `{v}` |" for k, v in _flatten(scn.as_dict()).items()]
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
    import mujoco
    import numpy as np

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


def _trace(who: str, what: str) -> None:
    """With ``ARMS_OUTPUTS_TRACE=FILE``, append a timestamped event (how a command's time is spent
    between its two processes; benchmarks/bench.py reads it)."""
    path = os.environ.get("ARMS_OUTPUTS_TRACE")
    if path:
        import time

        with open(path, "a") as fh:
            fh.write(f"{time.time():.4f} {who} {what}\n")


class OutputError(RuntimeError):
    """The output process failed (its reason in one line); the run's own files are written."""


class RecordingFeed:
    """Which samples of a run the recording keeps: every ``every``-th, counted over the whole run;
    and of which agents: every agent's outputs and actuator signals, the state and the controller's
    signals of the first ``detail`` agents only (the others' are not recorded)."""

    ALL_AGENTS = ("time", "y0", *SCALAR_SIGNALS, "net")

    def __init__(self, every: int):
        self.every = max(1, int(every))
        self.k: dict[str, int] = {}
        self.names: dict[str, tuple[str, ...]] = {}
        self.detail: dict[str, int] = {}

    def begin(self, root: str, ctrl_signals, with_links: bool, detail: int | None = None) -> None:
        self.k[root] = 0
        self.names[root] = ("time", "y0", "x", *SCALAR_SIGNALS, *ctrl_signals, *(("net",) if with_links else ()))
        self.detail[root] = detail

    def select(self, root: str, c: dict) -> dict | None:
        """The kept rows of chunk ``c`` (copies), or None if it has none."""
        import numpy as np

        rows = c["time"].size
        k0 = self.k[root]
        self.k[root] = k0 + rows
        first = (-k0) % self.every
        if first >= rows:
            return None
        d = self.detail[root]
        out = {}
        for n in self.names[root]:
            if n not in c:
                continue
            arr = c[n][first :: self.every]
            if d is not None and n not in self.ALL_AGENTS:
                arr = arr[:, :d]
            out[n] = np.ascontiguousarray(arr)
        return out


class _RemoteRecorder:
    """The recorder interface of :class:`arms.recording.RunRecorder`, forwarded to the output process."""

    def __init__(self, proc: OutputProcess, path, every: int, offsets: dict | None, detail: int):
        self.proc = proc
        self.path = Path(path) if path is not None else None
        self.feed = RecordingFeed(every)
        self.offsets, self.detail = offsets or {}, detail

    def begin_run(self, root: str, scn, graph, plant_kind: str, network: dict | None = None) -> None:
        desc = describe_run(scn, graph, plant_kind, network, offset=self.offsets.get(root, 0.0), detail=self.detail)
        self.feed.begin(root, desc["ctrl"], desc["links"] is not None, desc["detail"])
        self.proc.send("begin", root, desc)

    def log_chunk(self, root: str, c: dict) -> None:
        part = self.feed.select(root, c)
        if part is not None:
            self.proc.send("rows", root, part)

    def flush(self, root: str) -> None:
        self.proc.send("flush", root)

    def end_run(self, root: str, metrics: dict) -> None:
        self.proc.send("end", root, metrics)

    def close(self) -> None:
        """The recording is complete when the output process closes (:meth:`OutputProcess.close`)."""


class OutputProcess:
    """The output process of one command (see the module's docstring).

    Messages are written by a thread of this process from a queue: the loop's thread never waits
    for the child, unless the child falls ``MAX_QUEUED`` bytes behind (then it waits for room).

    ``OutputProcess.start()`` as early as possible; then :meth:`recorder` for the recording,
    :meth:`figures` and :meth:`comparison` for the figures, and :meth:`close` (or ``with``) to wait
    for it: it returns the files written and raises :class:`OutputError` if the process failed.
    """

    MAX_QUEUED = 512 * 2**20

    def __init__(self):
        from .processes import Child

        self.child = Child([sys.executable, "-m", "arms.outputs"], pipes=True)
        self._failed = False
        self._result: dict | None = None
        self._queue: collections.deque = collections.deque()
        self._queued = 0
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._writer, name="arms-outputs", daemon=True)
        self._thread.start()

    @classmethod
    def start(cls) -> OutputProcess:
        return cls()

    def send(self, *msg: Any) -> None:
        """Queue a message; a thread writes it to the child, so the caller never waits for it."""
        if self._failed:
            return
        _trace("main", f"send {msg[0]}")
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        with self._cv:
            while self._queued > self.MAX_QUEUED and not self._failed:  # the child is far behind: wait
                self._cv.wait(0.1)
            self._queue.append(data)
            self._queued += len(data)
            self._cv.notify_all()

    def _writer(self) -> None:
        pipe = self.child.proc.stdin
        while True:
            with self._cv:
                while not self._queue:
                    self._cv.wait()
                data = self._queue.popleft()
            if data is None:
                break
            try:
                pipe.write(data)
                pipe.flush()
            except (BrokenPipeError, OSError, ValueError):  # it died: close() says why
                self._failed = True
            with self._cv:
                self._queued -= len(data)
                self._cv.notify_all()
        try:
            pipe.close()
        except OSError:
            pass

    def recorder(self, path, roots, n_agents: int, **kw) -> _RemoteRecorder:
        """A recorder writing ``path`` (and/or streaming to ``connect``) from the output process."""
        self.send("open", path, roots, n_agents, kw)
        return _RemoteRecorder(self, path, kw.get("every", 10), kw.get("offsets"), kw.get("detail", 24))

    def prepare_figures(self, scn, plant: str) -> None:
        """Lay out and draw once the figures of the run of ``scn`` on ``plant`` about to start."""
        self.send("prepare", RunInfo.of(scn, plant))

    def figures(self, folder, result) -> None:
        """Draw the figures of ``result`` into ``folder`` (from its stored signals)."""
        self.send("figures", str(folder), _light(result))

    def comparison(self, folder, a, b, difference=None) -> None:
        self.send("comparison", str(folder), _light(a), _light(b), difference)

    def close(self, timeout: float = 600.0) -> dict:
        """Wait for the output process to finish; returns ``{"paths": {name: Path}}``."""
        if self._result is not None:
            return self._result
        self.send("close")
        with self._cv:
            self._queue.append(None)  # the writer ends and closes the pipe
            self._cv.notify_all()
        self._thread.join(timeout)
        proc = self.child.proc
        proc.stdin = None  # closed by the writer; communicate() then only reads the answer
        raw = b""
        try:
            raw, _ = proc.communicate(timeout=timeout)
        except (subprocess.TimeoutExpired, OSError, ValueError):
            pass
        finally:
            reason = self.child.reason() if proc.returncode else ""
            self.child.stop()
        try:
            reply = pickle.loads(raw) if raw else None
        except Exception:  # noqa: BLE001 - a truncated reply: the process died while answering
            reply = None
        if not isinstance(reply, dict) or reply.get("error"):
            why = reply.get("error") if isinstance(reply, dict) else (reason or f"exit status {proc.returncode}")
            raise OutputError(f"the output process failed (recording and figures): {why}")
        self._result = reply
        return reply

    def __enter__(self) -> OutputProcess:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abort()

    def abort(self) -> None:
        """End the output process now (on failure or interruption)."""
        self._failed = True
        with self._cv:
            self._queue.clear()
            self._queue.append(None)
            self._cv.notify_all()
        self.child.stop()


class _Light:
    """What the figures need of a run result: its :class:`RunInfo`, metrics and stored signals."""

    def __init__(self, res):
        from .metrics import Envelopes

        self.info, self.plant = RunInfo.of(res.scenario, res.plant), res.plant
        env = res.envelopes
        if env is None:
            env = Envelopes.from_signals(res.signals, self.info.estimate, self.info.order)
        self.envelopes = env.compact()
        self.signals = {"time": res.signals["time"][:0]}
        self.metrics = {
            k: res.metrics.get(k) for k in ("settle_window", "max_abs_tracking_error_settled", "worst_agent")
        }

    @property
    def time(self):
        return self.signals["time"]


def _light(res) -> _Light:
    return _Light(res)


# -- the child ----------------------------------------------------------------------------------
def _serve(inp, out) -> None:
    import matplotlib  # noqa: F401  (imported while the command starts its loop)

    from .figures import RunFigures, comparison_figures, run_figures

    _trace("child", "ready")
    rec = None
    prepared: dict = {}
    paths: dict[str, str] = {}
    error = None
    try:
        while True:
            try:
                msg = pickle.load(inp)
            except EOFError:  # the command ended (or died) without "close": finish what is there
                break
            op = msg[0]
            _trace("child", op)
            if op == "open":  # Rerun is imported now, after the figures are laid out: while the command's loop runs
                from .recording import RunRecorder

                _, path, roots, n_agents, kw = msg
                rec = RunRecorder(path, roots, n_agents, **kw)
                if path is not None:
                    paths["recording"] = str(path)
            elif op == "begin":
                rec.begin_described(msg[1], msg[2])
            elif op == "rows":
                rec.log_rows(msg[1], msg[2])
            elif op == "flush":
                rec.flush(msg[1])
            elif op == "end":
                rec.end_run(msg[1], msg[2])
            elif op == "prepare":  # laid out now, while the loop runs (not drawn: see RunFigures)
                info = msg[1]
                prepared[info.key] = RunFigures(info)
            elif op == "figures":
                folder, res = Path(msg[1]), msg[2]
                figs = prepared.pop(res.info.key, None)
                if figs is None:
                    written = run_figures(res, folder)
                else:
                    written = figs.save(folder, parallel=True) if figs.fill(res.envelopes, res.metrics) else []
                for p in written:
                    paths[f"{folder.name}/{p.stem}"] = str(p)
            elif op == "comparison":
                for p in comparison_figures(msg[2], msg[3], Path(msg[1]), difference=msg[4]):
                    paths[p.stem] = str(p)
            elif op == "close":
                break
    except Exception as exc:  # noqa: BLE001 - reported to the command, which exits non-zero
        error = f"{type(exc).__name__}: {exc}".splitlines()[0]
    finally:
        if rec is not None:
            try:
                rec.close()
            except Exception as exc:  # noqa: BLE001
                error = error or f"closing the recording: {type(exc).__name__}: {exc}".splitlines()[0]
    _trace("child", "done")
    pickle.dump({"paths": paths, "error": error}, out)
    out.flush()


def _child_main() -> None:
    # the reply goes to the original stdout; anything a library prints goes to the log (stderr)
    reply = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _serve(sys.stdin.buffer, reply)
    reply.close()
    sys.stderr.flush()
    # the recording is closed and the figures written: skip the interpreter's teardown (Rerun's
    # and matplotlib's take a few tenths of a second the command would wait for)
    os._exit(0)


if __name__ == "__main__":  # pragma: no cover - run as the child of OutputProcess
    _child_main()
