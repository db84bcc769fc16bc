"""Rerun recordings of runs: the only module that imports rerun.

A :class:`RunRecorder` writes one ``.rrd`` file.  Each run in it lives under an entity
root ("" for a single run; "analytic/" and "mujoco/" for ``arms compare``); the layout is
documented in docs/recordings.md:

    {root}params                     static  TextDocument: the scenario's values
    {root}metrics                    static  TextDocument: metrics.json, at the end
    {root}graph                      static  GraphNodes + GraphEdges (directed)
    {root}graph/weights              static  TextDocument: the weighted edge list
    {root}leader/y0                  Scalars
    {root}tracking_error/NN          Scalars  y_i − y0 (all arms overlay in one view)
    {root}arms/NN/{y, z1, u_d, v, u, theta, Delta1, M1_norm}       Scalars
    {root}arms/NN/observer_error     Scalars, n series e_{i,k} = x_{i,k} − x̂_{i,k}
    {root}arms/NN/W_norm             Scalars, n series ‖Ŵ_{i,k}‖
    {root}world/armNN/base           static Transform3D + visual geoms of the MJCF model
    {root}world/armNN/base/link      Transform3D per logged step; its geoms coloured by |y_i − y0|

NN is the paper's agent index i = 1..N, zero-padded.  Signals are buffered in numpy by the
loop and sent in columns (``send_columns``), one call per entity and chunk, so the cost is
a few calls per chunk, not per step; chunks go to the file as they come (memory stays
bounded on long runs).
"""

from __future__ import annotations

import importlib.util
import json
import os
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .description import SCALAR_SIGNALS, RecordingFeed, describe_arms, describe_run, pad
from .processes import Child, ViewerError, check_port_free, free_port, port_open

__all__ = ["RunRecorder", "read_recording", "screenshot", "view", "serve_web", "spawn_viewer", "ViewerError"]

TIMELINE = "sim_time"
MAX_ARM_VIEWS = 24  # per-arm plots in the blueprint's grid; all arms are recorded regardless


def _error_colours(err: np.ndarray, scale: float) -> np.ndarray:
    """|e| -> RGBA, green (0) through yellow to red (>= scale)."""
    a = np.minimum(np.abs(err) * (2.0 / scale), 2.0)  # 2·clip(|e|/scale, 0, 1)
    rgba = np.empty((*a.shape, 4), np.uint8)
    rgba[..., 0] = np.minimum(a, 1.0) * 255.0  # r = min(2a, 1)
    rgba[..., 1] = np.minimum(2.0 - a, 1.0) * 255.0  # g = min(2(1 − a), 1)
    rgba[..., 2] = int(0.15 * 255)
    rgba[..., 3] = 255
    return rgba


def blueprint(
    roots: list[str],
    n_agents: int,
    with_3d: bool,
    names: dict[str, str] | None = None,
    spacing: float = 1.0,
    settle: tuple[float, float] | None = None,
    detail: int = 24,
    events: bool = False,
) -> rrb.Blueprint:
    """A ready layout: 3D arms, the tracking errors (whole run, and the settled window on its own
    scale), the graph, a grid of per-arm plots, the parameters and metrics.

    Up to ``detail`` arms, every arm has its own entities and a plot in the grid; beyond, the grid
    shows the first ``detail`` arms and the error views show every arm from the packed entity
    ``all_arms/tracking_error`` (one series per arm).  ``events``: a tab of the messages each arm
    has sent so far (``network/messages_sent``: one series per arm; its slope is the arm's rate)."""
    names = names or {}
    packed = n_agents > detail
    error_contents = [f"/{r}all_arms/tracking_error" if packed else f"/{r}tracking_error/**" for r in roots]
    every = f"all {n_agents} arms" if packed else "all arms"
    every_settled = f", {every}" if packed else ""
    left = []
    if with_3d:
        span = max(spacing * (n_agents - 1), 1.0)
        # along the row, from in front of its first arm: the near arms fill the view, the row recedes
        eye = rrb.EyeControls3D(
            kind="Orbital",
            position=[-0.8, -1.35, 1.2],
            look_target=[min(0.25 * span, 2.8), 0.0, 0.8],
            eye_up=[0.0, 0.0, 1.0],
        )
        left.append(
            rrb.Spatial3DView(
                name="arms in 3D (link colour: |y_i − y0|, green 0 → red ≥ 0.05 rad)",
                origin="/",
                contents=[f"/{r}world/**" for r in roots],
                eye_controls=eye,
            )
        )
    errors = [rrb.TimeSeriesView(name=f"tracking error y_i − y0, {every}, whole run", contents=error_contents)]
    if settle is not None:  # the settled error on its own scale: only that window is shown, so y fits it
        t0, t1 = settle
        errors.append(
            rrb.TimeSeriesView(
                name=f"tracking error{every_settled}, settled window [{t0:g}, {t1:g}] s",
                contents=error_contents,
                time_ranges=rrb.VisibleTimeRange(
                    TIMELINE,
                    start=rrb.TimeRangeBoundary.absolute(seconds=t0),
                    end=rrb.TimeRangeBoundary.absolute(seconds=t1),
                ),
            )
        )
    left.append(rrb.Horizontal(*errors) if len(errors) > 1 else errors[0])
    left.append(rrb.GraphView(name="communication graph (leader → pinned followers)", origin=f"/{roots[0]}graph"))
    per_arm = []
    shown = min(n_agents, detail, MAX_ARM_VIEWS)  # beyond that a grid is unreadable (and slow to build)
    for i in range(shown):
        nn = pad(i, n_agents)
        contents = []
        for r in roots:
            contents += [f"/{r}arms/{nn}/y", f"/{r}leader/y0", f"/{r}tracking_error/{nn}"]
        per_arm.append(rrb.TimeSeriesView(name=f"arm {i + 1}", contents=contents))
    cols = int(np.ceil(np.sqrt(shown * 4 / 3))) if shown else 1
    title = "per-arm outputs" if shown == n_agents else f"per-arm outputs (arms 1–{shown} of {n_agents})"
    grid = rrb.Grid(*per_arm, grid_columns=cols, name=title)
    docs = rrb.Tabs(
        *[rrb.TextDocumentView(name=f"{names.get(r, r) or 'run'} parameters", origin=f"/{r}params") for r in roots],
        *[rrb.TextDocumentView(name=f"{names.get(r, r) or 'run'} metrics", origin=f"/{r}metrics") for r in roots],
        *[
            rrb.TimeSeriesView(
                name=f"{names.get(r, r) or 'run'} messages sent per arm", origin=f"/{r}network/messages_sent"
            )
            for r in (roots if events else [])
        ],
    )
    left_col = rrb.Vertical(*left, row_shares=[4, 2, 2][: len(left)])
    return rrb.Blueprint(
        rrb.Horizontal(left_col, rrb.Vertical(grid, docs, row_shares=[4, 1]), column_shares=[5, 6]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


class RunRecorder:
    """One ``.rrd`` file holding one or more runs under separate entity roots.

    Parameters
    ----------
    path : output file.
    roots : entity roots of the runs to come ("" for one run).
    n_agents : N (for the blueprint's per-arm grid).
    with_3d : whether the blueprint has a 3D view (robot-arm scenarios).
    every : log every k-th sample.
    offsets : {root: y offset [m]} of that run's 3D arms (to show two runs side by side).
    flush_rows : logged samples buffered per run before they are sent (bounds memory).
    settle : the settled window [s] (a view shows the tracking error over it on its own scale).
    connect : also stream to a running viewer at this gRPC URL (``rerun+http://HOST:PORT/proxy``),
        sending every chunk as it comes; ``path`` may then be None (no file).
    detail : arms with their own entities and views; a larger network also gets one entity per
        signal holding every arm (``all_arms/...``), and its other arms are drawn as arrows in 3D.
    """

    FLUSH_BYTES = 32 * 2**20  # pending samples are sent once they reach this size (bounds memory at large N)

    def __init__(
        self,
        path: str | Path,
        roots: list[str],
        n_agents: int,
        *,
        with_3d: bool = True,
        every: int = 10,
        application_id: str = "arms",
        recording_id: str | None = None,
        offsets: dict[str, float] | None = None,
        flush_rows: int = 2000,
        settle: tuple[float, float] | None = None,
        connect: str | None = None,
        detail: int = 24,
        events: bool = False,
    ):
        self.path = Path(path) if path is not None else None
        self.detail = max(1, int(detail))
        self.every = max(1, int(every))
        self.feed = RecordingFeed(self.every)
        self.flush_rows = max(1, int(flush_rows if connect is None else min(flush_rows, 50)))
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False)
        names = {r: r.rstrip("/") for r in roots}
        bp = blueprint(roots, n_agents, with_3d, names, settle=settle, detail=self.detail, events=events)
        sinks = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if connect is not None:
            sinks.append(rr.GrpcSink(connect))
        if not sinks:
            raise ValueError("a RunRecorder needs a file, a viewer to connect to, or both")
        self.rec.set_sinks(*sinks, default_blueprint=bp)
        self._runs: dict[str, dict] = {}
        self._offsets = offsets or {}
        self._closed = False

    # -- static parts --------------------------------------------------------------------
    def begin_run(self, root: str, scn, graph, plant_kind: str, network: dict | None = None) -> None:
        """Log the static parts of a run (:func:`arms.description.describe_run`)."""
        desc = describe_run(scn, graph, plant_kind, network, offset=self._offsets.get(root, 0.0), detail=self.detail)
        self.begin_described(root, desc)

    def begin_described(self, root: str, desc: dict) -> None:
        """Log the static parts of a run from its description (plain data)."""
        rec = self.rec
        N, n, detail = desc["N"], desc["n"], desc["detail"]
        packed = N > detail
        state = {
            "N": N,
            "n": n,
            "detail": detail,
            "packed": packed,
            "estimate": desc["estimate"],
            "ctrl": desc["ctrl"],
            "arms": desc["arms"],
        }
        self._runs[root] = state
        self.feed.begin(root, desc["ctrl"], desc["links"] is not None, detail)
        rec.log(f"{root}params", rr.TextDocument(desc["params"], media_type="text/markdown"), static=True)
        self._log_graph(root, desc["graph"], N)
        rec.log(f"{root}leader/y0", rr.SeriesLines(colors=[[235, 235, 235]], widths=[1.5], names=["y0"]), static=True)
        for i in range(detail):  # the arms with their own entities
            nn = pad(i, N)
            rec.log(f"{root}tracking_error/{nn}", rr.SeriesLines(names=[f"e{i + 1}"]), static=True)
            if desc["estimate"] is not None:
                rec.log(
                    f"{root}arms/{nn}/observer_error",
                    rr.SeriesLines(names=[f"e{i + 1},{k + 1}" for k in range(n)]),
                    static=True,
                )
            for name, width in desc["ctrl"].items():
                if width > 1 and name != "z":
                    rec.log(
                        f"{root}arms/{nn}/{name}",
                        rr.SeriesLines(names=[f"{name}{i + 1},{k + 1}" for k in range(width)]),
                        static=True,
                    )
        if packed:  # every arm, one entity per signal (one series per arm)
            for name in ("tracking_error", *SCALAR_SIGNALS):
                prefix = "e" if name == "tracking_error" else name
                rec.log(
                    f"{root}all_arms/{name}", rr.SeriesLines(names=[f"{prefix}{i + 1}" for i in range(N)]), static=True
                )
        if desc["arms"] is not None:
            state["arms"] = arms = describe_arms(**desc["arms"])
            self._log_arm_geometry(root, arms, N, detail)
        if desc.get("events"):  # per follower, the messages it has sent so far (one series per arm)
            rec.log(
                f"{root}network/messages_sent",
                rr.SeriesLines(names=[f"arm {i + 1}" for i in range(N)]),
                static=True,
            )
        if desc["links"]:
            state["links"] = desc["links"]
            state["up"] = None
            rec.log(f"{root}network/delivered_per_sample", rr.SeriesLines(names=["arrived / sent"]), static=True)
            state["counted"] = None  # packets sent and arrived per link up to the last logged sample
            for a, b in state["links"]:
                rec.log(f"{root}network/links/{a}_to_{b}/age", rr.SeriesLines(names=[f"age {a}→{b} [s]"]), static=True)
                rec.log(
                    f"{root}network/links/{a}_to_{b}/packets",
                    rr.SeriesLines(
                        names=[f"sent {a}→{b}", f"arrived {a}→{b}"], colors=[[150, 150, 150], [60, 180, 90]]
                    ),
                    static=True,
                )

    def _log_graph(self, root: str, g: dict, N: int) -> None:
        self.rec.log(
            f"{root}graph",
            rr.GraphNodes(
                g["ids"],
                labels=g["labels"],
                colors=[[60, 130, 230]] + [[230, 120, 40]] * N,
                positions=g["positions"],
                radii=[14] * (N + 1),
                show_labels=True,
            ),
            static=True,
        )
        if g["static_edges"]:  # else the edges that are up are logged over time (network models that switch links)
            self.rec.log(f"{root}graph", rr.GraphEdges(g["edges"], graph_type="directed"), static=True)
        self.rec.log(f"{root}graph/weights", rr.TextDocument(g["weights"], media_type="text/markdown"), static=True)

    def _log_arm_geometry(self, root: str, arms: dict, N: int, detail: int) -> None:
        """Static visual geoms of the MJCF model for the detail arms; the bases of the others as points."""
        rec = self.rec
        for i in range(detail):
            bpath = f"{root}world/arm{pad(i, N)}/base"
            rec.log(
                bpath,
                rr.Transform3D(translation=arms["base_pos"][i], quaternion=_xyzw(arms["base_quat"][i])),
                static=True,
            )
            for g in arms["geoms"][i]:
                path = bpath if g["body"] == "base" else f"{bpath}/link"
                self._log_geom(g, f"{path}/{g['name']}")
        if N > detail:
            rec.log(
                f"{root}world/other_arms/bases",
                rr.Points3D(arms["base_pos"][detail:], radii=0.03, colors=[[64, 64, 72]]),
                static=True,
            )
            # the hinges do not move: their arrows' origins are static, the vectors and colours per sample
            hinges, _ = _link_arrows(arms, np.zeros((1, N - detail)), detail)
            rec.log(f"{root}world/other_arms/links", rr.Arrows3D.from_fields(origins=hinges[0]), static=True)

    def _log_geom(self, g: dict, path: str) -> None:
        size, pos, quat = g["size"], g["pos"], _xyzw(g["quat"])
        col = [g["rgba"]] if g["rgba"] is not None else None
        if g["kind"] == "capsule":
            start = pos - _rotmat(g["quat"]) @ np.array([0.0, 0.0, size[1]])
            arch = rr.Capsules3D(
                lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[quat], colors=col
            )
        elif g["kind"] == "sphere":
            arch = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], centers=[pos], colors=col, fill_mode="solid")
        elif g["kind"] == "cylinder":
            arch = rr.Cylinders3D(
                lengths=[2 * size[1]], radii=[size[0]], centers=[pos], quaternions=[quat], colors=col, fill_mode="solid"
            )
        else:
            arch = rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[quat], colors=col, fill_mode="solid")
        self.rec.log(path, arch, static=True)

    # -- per-chunk parts ---------------------------------------------------------------------
    def log_chunk(self, root: str, c: dict) -> None:
        """Take one chunk of the loop's signals; keep every ``every``-th sample (:class:`RecordingFeed`)."""
        part = self.feed.select(root, c)
        if part is not None:
            self.log_rows(root, part)

    def log_rows(self, root: str, part: dict) -> None:
        """Take samples already selected; send them in columns once ``flush_rows`` are pending."""
        st = self._runs[root]
        st.setdefault("pending", []).append(part)
        st["pending_rows"] = st.get("pending_rows", 0) + int(part["time"].size)
        st["pending_bytes"] = st.get("pending_bytes", 0) + sum(a.nbytes for a in part.values())
        if st["pending_rows"] >= self.flush_rows or st["pending_bytes"] >= self.FLUSH_BYTES:
            self._send(root)

    def flush(self, root: str) -> None:
        """Send what is pending for ``root`` now."""
        self._send(root)

    def _send(self, root: str) -> None:
        st = self._runs[root]
        parts = st.pop("pending", [])
        st["pending_rows"] = st["pending_bytes"] = 0
        if not parts:
            return
        c = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
        N, detail = st["N"], st["detail"]
        send = self.rec.send_columns
        idx = [rr.TimeColumn(TIMELINE, duration=c["time"])]
        err = c["y"] - c["y0"][:, None]
        send(f"{root}leader/y0", indexes=idx, columns=rr.Scalars.columns(scalars=c["y0"]))
        est = st["estimate"]
        obs = c["x"] - c[est] if est is not None else None
        for i in range(detail):
            nn = pad(i, N)
            base = f"{root}arms/{nn}"
            send(f"{root}tracking_error/{nn}", indexes=idx, columns=rr.Scalars.columns(scalars=err[:, i]))
            for name in SCALAR_SIGNALS:
                send(f"{base}/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=c[name][:, i]))
            for name in st["ctrl"]:
                if name == "z":  # z_{i,1}, the local consensus error (16)
                    send(f"{base}/z1", indexes=idx, columns=rr.Scalars.columns(scalars=c["z"][:, i, 0]))
                elif name != est:
                    send(f"{base}/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=c[name][:, i]))
            if obs is not None:
                send(f"{base}/observer_error", indexes=idx, columns=rr.Scalars.columns(scalars=obs[:, i, :]))
        if st["packed"]:  # every arm in one entity per signal: N values per time
            send(f"{root}all_arms/tracking_error", indexes=idx, columns=rr.Scalars.columns(scalars=err))
            for name in SCALAR_SIGNALS:
                send(f"{root}all_arms/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=c[name]))
        if RecordingFeed.EVENTS in c:
            send(
                f"{root}network/messages_sent", indexes=idx, columns=rr.Scalars.columns(scalars=c[RecordingFeed.EVENTS])
            )
        if "net_link_age" in c and st.get("links"):
            self._send_links(root, st, c, idx)
        arms = st["arms"]
        if arms is not None:
            q = c["y"]
            cols = _error_colours(err, 0.05)
            for i in range(detail):
                path = f"{root}world/arm{pad(i, N)}/base/link"
                quats = _axis_angle_xyzw(arms["axes"][i], q[:, i], arms["link_quat"][i])
                trans = np.repeat(arms["link_pos"][i][None, :], q.shape[0], axis=0)
                send(path, indexes=idx, columns=rr.Transform3D.columns(translation=trans, quaternion=quats))
                send(f"{path}/link_visual", indexes=idx, columns=rr.Capsules3D.columns(colors=cols[:, i]))
            if N > detail:  # the other arms: one arrow each, hinge to tip, in the colour of its error
                _, vectors = _link_arrows(arms, q[:, detail:], detail)
                rows, m = q.shape[0], N - detail
                send(
                    f"{root}world/other_arms/links",
                    indexes=idx,
                    columns=rr.Arrows3D.columns(
                        vectors=vectors.reshape(-1, 3).astype(np.float32),
                        colors=cols[:, detail:].reshape(-1, 4),
                    ).partition([m] * rows),
                )
        # Without a flush the stream keeps every sent chunk in memory until the file is closed.
        self.rec.flush()

    def _send_links(self, root: str, st: dict, c: dict, idx) -> None:
        """Per link: its message age over time and the packets sent and arrived on it since the previous
        logged sample; the delivered share of all links; and the graph's edges whenever the set of links
        that are up changes (the graph view shows those up at the time cursor)."""
        L = len(st["links"])
        send = self.rec.send_columns
        sent = np.maximum(c["net_sent"], 1.0)
        send(
            f"{root}network/delivered_per_sample",
            indexes=idx,
            columns=rr.Scalars.columns(scalars=c["net_arrived"] / sent),
        )
        counts = np.hstack([c["net_link_sent"], c["net_link_arrived"]])  # packets sent, then arrived, so far (per link)
        before = st["counted"] if st["counted"] is not None else np.zeros(2 * L)
        per_row = np.diff(np.vstack([before[None, :], counts]), axis=0)
        st["counted"] = counts[-1].copy()
        for ln, (a, b) in enumerate(st["links"]):
            base = f"{root}network/links/{a}_to_{b}"
            send(f"{base}/age", indexes=idx, columns=rr.Scalars.columns(scalars=c["net_link_age"][:, ln]))
            packets = np.stack([per_row[:, ln], per_row[:, L + ln]], axis=1)
            send(f"{base}/packets", indexes=idx, columns=rr.Scalars.columns(scalars=packets))
        up = c["net_link_weight"] > 0.0
        for r in range(up.shape[0]):
            if st["up"] is None or not np.array_equal(up[r], st["up"]):
                st["up"] = up[r].copy()
                self.rec.set_time(TIMELINE, duration=float(c["time"][r]))
                edges = [e for e, u in zip(st["links"], up[r], strict=True) if u]
                self.rec.log(f"{root}graph", rr.GraphEdges(edges, graph_type="directed"))
        self.rec.reset_time()

    def log_latency(self, root: str, series: dict) -> None:
        """A deployment's measured latency [s] per link (``arms deploy``): ``series[link] = (t, latency)``,
        each message at the simulated time of the sample it was sent for, under ``network/latency/``."""
        for link, (t, lat) in series.items():
            self.rec.send_columns(
                f"{root}network/latency/{link.replace('->', '_to_')}",
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t, float))],
                columns=rr.Scalars.columns(scalars=np.asarray(lat, float)),
            )

    def end_run(self, root: str, metrics: dict) -> None:
        self._send(root)
        text = "```json\n" + json.dumps(metrics, indent=2, default=str) + "\n```"
        self.rec.log(f"{root}metrics", rr.TextDocument(text, media_type="text/markdown"), static=True)

    def close(self) -> None:
        """Write the footer; the file is complete and readable only after this."""
        if not self._closed:
            self.rec.flush()
            self.rec.disconnect()
            self._closed = True

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = wxyz
    return np.array([x, y, z, w])


def _rotmat(wxyz: np.ndarray) -> np.ndarray:
    import mujoco

    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(wxyz, float))
    return r.reshape(3, 3)


def _link_arrows(arms: dict, q: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, m, 3) hinge positions and hinge-to-tip vectors in the world of arms first.. for angles q (rows, m)."""
    rows, m = q.shape
    sel = slice(first, first + m)
    if "arrow_frames" not in arms:  # the same every chunk: made once
        base_rot = np.stack([_rotmat(w) for w in arms["base_quat"][sel]])  # (m, 3, 3)
        hinge = arms["base_pos"][sel] + np.einsum("mij,mj->mi", base_rot, arms["link_pos"][sel])
        link_rot = np.stack([_rotmat(w) for w in arms["link_quat"][sel]])
        down = np.array([0.0, 0.0, -arms["link_length"]])  # the link hangs along −z of its body at q = 0
        v0 = np.einsum("mij,j->mi", link_rot, down)  # in the base frame, before the hinge turns
        k = arms["axes"][sel]  # (m, 3), unit
        # Rodrigues, v(q) = v∥ + cos q·v⊥ + sin q·(k × v0), each part turned into the world once
        par = k * np.sum(k * v0, axis=-1, keepdims=True)
        world = [np.einsum("mij,mj->mi", base_rot, w) for w in (par, v0 - par, np.cross(k, v0))]
        arms["arrow_frames"] = (hinge, *world)
    hinge, w_par, w_perp, w_cross = arms["arrow_frames"]
    vec = w_par[None] + np.cos(q)[..., None] * w_perp[None] + np.sin(q)[..., None] * w_cross[None]
    return np.broadcast_to(hinge[None], (rows, m, 3)), vec


def _axis_angle_xyzw(axis: np.ndarray, q: np.ndarray, body_wxyz: np.ndarray) -> np.ndarray:
    """Quaternions (xyzw) of body_quat ⊗ rotation(axis, q) for an array of angles."""
    h = 0.5 * q
    s, c = np.sin(h), np.cos(h)
    jw, jv = c, s[:, None] * axis[None, :]
    bw, bv = body_wxyz[0], np.asarray(body_wxyz[1:])
    w = bw * jw - jv @ bv
    v = bw * jv + jw[:, None] * bv[None, :] + np.cross(np.broadcast_to(bv, jv.shape), jv)
    return np.concatenate([v, w[:, None]], axis=1)


# -- reading, viewing, screenshots ------------------------------------------------------------
def read_recording(path: str | Path) -> dict[str, dict]:
    """{entity_path: {"rows": temporal rows, "static": bool, "components": set}} of an .rrd file."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for ch in RrdReader(str(path)).stream():
        ent = str(ch.entity_path)
        info = out.setdefault(ent, {"rows": 0, "static": False, "components": set()})
        if ch.is_static:
            info["static"] = True
        else:
            info["rows"] += ch.num_rows
        for f in ch.to_record_batch().schema:
            comp = (f.metadata or {}).get(b"rerun:component")
            if comp:
                info["components"].add(comp.decode())
    return out


def rerun_binary() -> str:
    """The real viewer binary of rerun-sdk (``rerun_cli/rerun``), not its Python wrapper: ending the
    wrapper would leave the binary running."""

    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.origin:
        cand = Path(spec.origin).parent / "rerun"
        if cand.is_file():
            return str(cand)
    raise ViewerError("the Rerun viewer binary (rerun_cli/rerun from rerun-sdk) is not installed")


def check_recording(path: str | Path) -> Path:
    """``path`` if it is a readable Rerun recording, else ViewerError saying what it is."""
    path = Path(path)
    if not path.is_file():
        raise ViewerError(f"recording '{path}' not found")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head not in (b"RRF2", b"RRF3", b"RRIS"):
        raise ViewerError(f"'{path}' is not a Rerun recording (.rrd): it starts with {head!r}")
    return path


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def _wait_for_viewer(child, port: int, timeout: float, host: str) -> None:
    deadline = time.time() + timeout
    while not port_open(host, port):
        if not child.alive():
            raise ViewerError(f"the Rerun viewer exited: {child.reason()}")
        if time.time() > deadline:
            raise ViewerError(f"the Rerun viewer did not open port {port} within {timeout:g} s: {child.reason()}")
        time.sleep(0.2)


def spawn_viewer(
    *,
    bind: str = "127.0.0.1",
    port: int | None = None,
    detach: bool = True,
    headless: bool = False,
    extra: list[str] | None = None,
    timeout: float = 30.0,
):
    """Start a Rerun viewer listening on ``bind:port`` (a free port by default) and wait for it.

    Returns (child, gRPC URL).  ``detach=True`` (``arms run --spawn``) leaves it open after the
    command, for the user; otherwise it ends with the command.
    """

    port = port or free_port(bind)
    cmd = [rerun_binary(), "--bind", bind, "--port", str(port), "--hide-welcome-screen", *(extra or [])]
    if headless:
        cmd += ["--headless", "--renderer", "vulkan"]
    child = Child(cmd, detach=detach)
    try:
        _wait_for_viewer(child, port, timeout, "127.0.0.1" if bind in ("0.0.0.0", "::") else bind)
    except BaseException:
        child.stop()
        raise
    return child, grpc_url("127.0.0.1" if bind in ("0.0.0.0", "::") else bind, port)


def view(path: str | Path, *, bind: str = "127.0.0.1") -> int:
    """Open the recording in the native Rerun viewer and wait until the user closes it."""

    path = check_recording(path)
    port = free_port(bind)
    with Child([rerun_binary(), "--bind", bind, "--port", str(port), str(path)]) as child:
        code = child.wait()
        if code:
            raise ViewerError(
                f"the Rerun viewer failed (exit {code}): {child.reason()}; "
                "without a display, use 'arms view --web' or 'arms screenshot'"
            )
    return 0


def serve_web(
    path: str | Path,
    *,
    bind: str = "127.0.0.1",
    web_port: int | None = None,
    grpc_port: int | None = None,
    timeout: float = 30.0,
    on_ready=None,
) -> None:
    """Serve the recording with Rerun's bundled web viewer on ``bind`` until interrupted.

    ``on_ready(url)`` is called with the page's URL once the server listens.
    """

    path = check_recording(path)
    web_port = check_port_free(bind, web_port, "--web-port") if web_port else free_port(bind)
    grpc_port = check_port_free(bind, grpc_port, "--port") if grpc_port else free_port(bind)
    cmd = [
        rerun_binary(),
        "--serve-web",
        "--bind",
        bind,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(path),
    ]
    with Child(cmd) as child:
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        _wait_for_viewer(child, web_port, timeout, host)
        url = f"http://{host}:{web_port}/?url={quote(grpc_url(host, grpc_port), safe='')}"
        if on_ready is not None:
            on_ready(url)
        while child.alive():
            time.sleep(0.2)
        raise ViewerError(f"the web viewer's server stopped: {child.reason()}")


def screenshot(
    path: str | Path,
    out: str | Path,
    *,
    time_s: float | None = None,
    width: int = 1600,
    height: int = 900,
    timeout: float = 60.0,
    settle: float = 5.0,
) -> Path:
    """Render ``path`` in the real Rerun viewer, headless, and save a PNG to ``out``.

    The viewer runs as a child process bound to 127.0.0.1 with the Vulkan renderer (on Debian:
    ``apt-get install mesa-vulkan-drivers libvulkan1``) and ends with this call, whatever
    happens; the time cursor is put at ``time_s`` (default: the end of the recording).
    """

    from rerun.experimental import ViewerClient

    path = check_recording(path)
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    if not os.access(out.parent, os.W_OK) or out.is_dir():
        raise ViewerError(f"--out {out}: cannot write a file there")
    child, url = spawn_viewer(
        detach=False, headless=True, extra=["--window-size", f"{width}x{height}"], timeout=timeout
    )
    with child:
        deadline = time.time() + timeout
        client = None
        while client is None:
            try:
                client = ViewerClient.connect(url)
                client.get_state()
            except Exception as exc:  # noqa: BLE001 - the viewer's API is not up yet
                client = None
                if not child.alive():
                    raise ViewerError(f"the Rerun viewer exited: {child.reason()}") from None
                if time.time() > deadline:
                    raise ViewerError(f"the Rerun viewer did not answer: {exc}") from None
                time.sleep(0.3)
        client.open(str(path.resolve()))
        end = time_s if time_s is not None else _last_time(path)
        while True:
            try:
                client.set_time(TIMELINE, duration=end, play_state="paused")
                break
            except Exception as exc:  # noqa: BLE001 - the recording is still loading
                if not child.alive():
                    raise ViewerError(f"the Rerun viewer exited: {child.reason()}") from None
                if time.time() > deadline:
                    raise ViewerError(f"the Rerun viewer did not load the recording: {exc}") from None
                time.sleep(0.3)
        time.sleep(settle)  # let the views settle (plots fetch their data lazily)
        try:
            client.save_screenshot(str(out))
        except Exception as exc:  # noqa: BLE001 - the viewer's error, in one line
            raise ViewerError(f"the screenshot failed: {str(exc).strip().splitlines()[0]}") from None
    return out


def _last_time(path: str | Path) -> float:
    """Largest sim_time in the recording [s]."""
    from rerun.chunk import RrdReader

    last = 0.0
    for ch in RrdReader(str(path)).stream():
        if ch.is_static or ch.num_rows == 0:
            continue
        batch = ch.to_record_batch()
        if TIMELINE in batch.schema.names:
            col = batch.column(TIMELINE).cast("int64").to_numpy()
            last = max(last, float(col.max()) * 1e-9)
    return last
