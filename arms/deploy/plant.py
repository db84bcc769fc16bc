"""The plant process of a deployment: the plant, the plant-side Bouc–Wen element, the leader's clock,
and the run's outputs (:mod:`arms.deploy`)."""

from __future__ import annotations

import csv
import gc
import json
import os
import threading
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

from ..api import _recorder
from ..core.abi import decode_failure, failure_code
from ..loop import BOUNDS, SIG
from ..metrics import LoopEnvelopes, MetricsAccumulator, compute_metrics
from ..progress import progress_bar
from ..simulate import (
    Chunks,
    CompiledCalls,
    Failure,
    Interruption,
    RunInterrupted,
    RunResult,
    _cause,
    _code_failure,
    _warning_failure,
    prepare,
)
from ..storage import DiskStore, MemoryStore
from .laws import ACT, ACT_HEAD, addressed, plant_apply, plant_measure
from .transport import CTL, KIND, Bus, Log

__all__ = ["PlantProcess", "write_trace"]

_NONE = np.zeros(0)
_KIND_ACT = KIND["act"]
STALLS_LOST = 5  # lockstep: stall_timeouts without progress, every agent alive, before the run ends


class PlantProcess:
    """The plant's side of a deployment, in the calling process."""

    def __init__(self, scn, kind, settings, spec, listen, *, out=None, record=False, progress=False):
        self.scn, self.kind, self.settings, self.spec = scn, kind, settings, spec
        self.prep = prepare(scn, kind)
        self.n_agents = self.prep.n_agents
        self.out, self.progress = out, progress
        self.record = record
        self.error: str | None = None
        self.dead: dict[int, float] = {}  # agent -> the time its death was seen [s]
        self.misses = np.zeros(self.n_agents, np.int64)  # realtime: samples applied without the agent's control
        self.late_nbrs = np.zeros(self.n_agents, np.int64)  # samples an agent stepped without every neighbour
        self.act_log = Log(4)  # (k, agent, t_send, t_recv)
        # what the agents send, taken in Zenoh's thread (on_act, on_ready) under one lock:
        self._cond = threading.Condition(threading.RLock())  # re-entered by a handler that begins a sample
        self._ready: dict[int, tuple[int, int]] = {}  # agent -> (in-neighbours heard, in-neighbours)
        self._k = -1  # the sample being collected
        self._waiting: set[int] = set()  # agents whose control of sample _k has not come
        self._held = np.zeros((self.n_agents, ACT_HEAD + max(self.prep.built.width, 1)))  # each agent's newest control
        self._held_k = np.full(self.n_agents, -1, np.int64)
        self._driven = False  # lockstep: each sample begun by the handler of the last control of the one before
        self._halted = False  # the run is over: no handler takes it further
        self._failure: BaseException | None = None  # what a handler's sample raised
        self._st: _Sampling | None = None
        self._wall0 = 0.0
        self._period = scn.simulation.dt / settings.rate  # real time: the wall-clock seconds of a sample
        self.bus = Bus(
            spec["deployment"], int(spec["token"]), listen, list(settings.connect), settings.zenoh, settings.runtime
        )
        try:
            self.bus.subscribe("act", "*", on=self._on_act)
            self.bus.subscribe("ready", "*", on=self._on_ready)
            # real time: nothing waits, a message the link cannot take at once is dropped (lockstep: blocks)
            drop = settings.mode == "realtime"
            self.pub_meas = [self.bus.publisher("meas", i, drop=drop) for i in range(self.n_agents)]
            self.pub_ctl = self.bus.publisher("ctl")
        except BaseException:
            self.bus.close()
            raise
        self.latency: dict = {}
        self.recorder = None
        self._series: dict = {}
        self.trace_rows: list = []
        self.samples_per_s = float("nan")
        self.connect_s: float | None = None  # how long the agents took to come up [s]

    # -- the run ---------------------------------------------------------------------------------
    def _connect(self, agents) -> float:
        """Probe until every agent has heard each of its in-neighbours and the plant has heard it."""
        t0 = time.monotonic()
        ready = self._ready
        next_probe = 0.0
        while True:
            self._raise_handler_failure()
            now = time.monotonic()
            if len(ready) == self.n_agents and all(h >= n for h, n in ready.values()):
                return now - t0
            dead = agents.dead()
            if dead:
                raise _Abort(f"{agents.describe(dead[0])} exited before the run started")
            if now - t0 > self.settings.connect_timeout:
                missing = [i + 1 for i in range(self.n_agents) if i not in ready or ready[i][0] < ready[i][1]]
                raise _Abort(
                    f"agents {missing} did not connect within {self.settings.connect_timeout:g} s "
                    f"(endpoint {self.spec['connect'][0]})"
                )
            if now >= next_probe:
                self.bus.send(self.pub_ctl, "ctl", CTL["probe"], -1, _NONE)
                next_probe = now + 0.1
            with self._cond:
                self._cond.wait(0.05)

    def _on_ready(self, kind, k, sender, t_send, t_recv, values) -> None:
        """An agent's answer to a probe (Zenoh's thread)."""
        if kind == KIND["ready"] and 0 <= sender < self.n_agents and values.size >= 2:
            with self._cond:
                self._ready[sender] = (int(values[0]), int(values[1]))

    def _on_act(self, kind, k, sender, t_send, t_recv, values) -> None:
        """An agent's control (Zenoh's thread): held if newest; the main thread woken when the sample's
        last awaited control has come."""
        if kind != _KIND_ACT or not 0 <= sender < self.n_agents:
            return
        with self._cond:
            self.act_log.add(k, sender, t_send, t_recv)
            if k > self._held_k[sender]:
                self._held[sender, : values.size] = values
                self._held_k[sender] = k
            waiting = self._waiting
            if k == self._k and sender in waiting:
                waiting.discard(sender)
                if not waiting:
                    if self._driven:
                        self._advance()
                    else:
                        self._cond.notify()

    def _raise_handler_failure(self) -> None:
        if self._failure is not None:
            raise self._failure
        if self.bus.failure is not None:
            raise self.bus.failure

    def run(self, agents) -> RunResult:
        p, scn = self.prep, self.scn
        N, K, dt = self.n_agents, p.n_samples, scn.simulation.dt
        lockstep = self.settings.mode == "lockstep"
        chunks = Chunks(p)
        acc = MetricsAccumulator(scn.settle_window, N, estimate=p.built.kind.estimate, n_samples=K)
        sim = scn.simulation
        store = (
            DiskStore(Path(self.out), sim.stride, sim.store_dtype)
            if self.out is not None
            else MemoryStore(sim.stride, sim.store_dtype)
        )
        env = LoopEnvelopes(K, dt, p.built.kind.estimate, scn.order)
        shapes = chunks.view(0)
        recorder = None
        if self.record and self.out is not None:
            recorder = _recorder(scn, Path(self.out) / "run.rrd", [""])
            recorder.begin_run("", scn, scn.graph(), self.kind, network=p.network.info)
        st = self._st = _Sampling(p, chunks, acc, store, env, recorder)
        interruption: Interruption | None = None
        interrupted: BaseException | None = None
        t_start = time.perf_counter()
        hold = getattr(p.plant, "hold", None)
        try:
            # the compiled laws typed and loaded before the run, so that its first sample does not pay for it
            st.calls.prepare(plant_measure, *self._measure_args(0, 0))
            st.calls.prepare(plant_apply, *self._apply_args(0, 0))
            self.connect_s = connect_s = self._connect(agents)
            if self.out is not None:  # who is running, for the user (and the tests) while the run goes on
                started = {
                    "deployment": self.spec["deployment"],
                    "endpoints": self.spec["connect"],
                    "plant_pid": os.getpid(),
                    "agent_pids": agents.pids(),
                    "connect_s": connect_s,
                }
                (Path(self.out) / "deployment.json").write_text(json.dumps(started, indent=1) + "\n")
            what = f"{scn.name} deployed ({self.settings.mode}) on {self.kind}"
            st.bar = progress_bar(K, what, enabled=self.progress)
            self._wall0 = time.monotonic() + (0.05 if not lockstep else 0.0)
            t_start = time.perf_counter()
            with hold() if hold is not None else nullcontext(), _collector_paused():
                if lockstep:
                    self._run_lockstep(agents)
                else:
                    for k in range(K):
                        self._begin(k, agents)
                        self._collect_until(self._wall0 + (k + self.settings.deadline) * self._period)
                        if not self._finish(k):
                            break
            self.samples_per_s = st.done / max(time.perf_counter() - t_start, 1e-9)
        except _Abort as exc:
            self.error = str(exc)
            interruption = Interruption(st.done * dt, K * dt, "DeployError")
        except KeyboardInterrupt as exc:
            interrupted = exc
            interruption = Interruption(st.done * dt, K * dt, _cause(exc))
        except Exception as exc:  # the plant failed: the run so far is kept
            self.error = f"the plant process failed at t = {st.done * dt:.4f} s: {type(exc).__name__}: {exc}"
            interruption = Interruption(st.done * dt, K * dt, type(exc).__name__)
        finally:
            with self._cond:  # no handler takes the run further from here on
                self._halted = True
            if interruption is not None and st.done > st.k0:  # the samples completed since the last whole chunk
                self._take(st.k0, st.done - st.k0)
            for _ in range(3):
                self.bus.send(self.pub_ctl, "ctl", CTL["stop"], -1, _NONE)
            if st.bar is not None:
                st.bar.close()
            if recorder is not None:
                recorder.flush("")
            elapsed = time.perf_counter() - t_start
            store.close(shapes)
        k = st.done
        metrics = compute_metrics(scn, p, acc, k, elapsed, st.failure, interruption, None)
        metrics["backend"] = "deployed"
        metrics["loop_elapsed_s"] = elapsed
        metrics["deployment"] = self._summary(agents, k)
        res = RunResult(
            scn, self.kind, store.signals(shapes), metrics, st.failure, envelopes=env, interruption=interruption
        )
        if isinstance(store, DiskStore):
            res.paths["signals"] = store.path
        self.recorder = recorder  # ended by finish_recording, once the agents' logs are read
        if interrupted is not None:
            self._pending_interrupt = RunInterrupted(res)
        return res

    # -- one sample: its measurements out (_begin), the controls applied (_finish) ----------------
    def _begin(self, k: int, agents) -> None:
        """Sample k: the plant measured, then (real time: at its start on the wall clock) every live arm's
        measurement sent, the controls of the sample awaited."""
        st, p = self._st, self.prep
        N, dt = self.n_agents, self.scn.simulation.dt
        j = k - st.k0
        if j == 0:  # a new chunk: the leader's signal and the sensor noise of its rows, as the loop draws them
            ch = st.ch
            st.rows = min(p.chunk_rows, p.n_samples - k)
            ch.y0[: st.rows], ch.y0dot[: st.rows] = self.scn.leader_signal((k + np.arange(st.rows)) * dt)
            if st.noisy:
                st.noise = p.noise_rng.normal(0.0, p.noise_std, (st.rows, N))
        t = k * dt
        st.ch.time[j] = t
        st.calls(plant_measure, *self._measure_args(k, j))
        alive = st.alive
        if self.settings.mode != "lockstep":
            _sleep_until(self._wall0 + k * self._period)
            self._check_dead(agents, t, alive)
        with self._cond:  # the controls awaited, before a measurement goes out
            self._k = k
            self._waiting = {i for i in range(N) if alive[i] and self._held_k[i] < k}
        send, pubs, msg = self.bus.send, self.pub_meas, st.meas_msg
        for i in range(N):
            if alive[i]:
                send(pubs[i], "meas", k, -1, msg[i])

    def _finish(self, k: int) -> bool:
        """Sample k with each arm's newest control: applied (:func:`arms.deploy.laws.plant_apply`), its row
        kept; a whole chunk taken into the metrics, the store and the recording.  False when the run ends
        (its last sample, or a failure)."""
        st, p = self._st, self.prep
        dt = self.scn.simulation.dt
        j, t = k - st.k0, k * dt
        with self._cond:  # the controls as they are now (real time: more may come after the deadline)
            st.held[:] = self._held
            st.held_k[:] = self._held_k
        code = st.calls(plant_apply, *self._apply_args(k, j))
        if code < 0:
            st.failure = self._first_failure(st.chunks, j, st.held, p.work.bounds, t)
        elif code:
            st.failure = _warning_failure(p, code, t + dt)
        else:
            p.plant.t = t + dt  # the plant's Python clock follows the compiled steps
            st.bar.update(k + 1)
        st.done = k + 1  # samples complete
        last = k == p.n_samples - 1
        if st.failure is not None or last or j == st.rows - 1:
            self._take(st.k0, j + 1)
            st.k0 = k + 1
        return st.failure is None and not last

    def _run_lockstep(self, agents) -> None:
        """Lockstep: sample 0 begun here, every next one in Zenoh's thread by the handler of the sample's
        last awaited control (:meth:`_advance`); this thread waits for the end, and ends a run that makes
        no progress (an agent dead, or alive and silent)."""
        self._driven = True
        # sent without holding the lock: a put may wait for Zenoh's thread, which may wait for the lock
        self._begin(0, agents)
        with self._cond:
            try:
                self._wait_lockstep(agents)
            finally:  # the lock held: no handler is inside a sample, and none begins another
                self._halted = True

    def _wait_lockstep(self, agents) -> None:
        """The main thread's part of a lockstep run (under the lock, released while it waits)."""
        st, stall, dt = self._st, self.settings.stall_timeout, self.scn.simulation.dt
        last, stalls = (self._k, len(self._waiting)), 0
        while not st.over:
            self._raise_handler_failure()
            if self._cond.wait(stall) or st.over:
                continue
            now = (self._k, len(self._waiting))
            if now != last:
                last, stalls = now, 0
                continue
            dead = agents.dead()
            if dead:
                raise _Abort(
                    f"{agents.describe(dead[0])} died at t ≈ {self._k * dt:.4f} s: "
                    "a lockstep deployment cannot go on without it"
                )
            stalls += 1
            if stalls >= STALLS_LOST:  # every agent alive, and nothing comes
                raise _Abort(
                    f"no control of sample {self._k} from agents {sorted(i + 1 for i in self._waiting)} for "
                    f"{stalls * stall:g} s, every agent alive: an agent stopped, or a message "
                    "was lost (docs/deploy.md)"
                )
        self._raise_handler_failure()

    def _advance(self) -> None:
        """Lockstep, in Zenoh's thread under the lock, the sample's last control just come: the sample
        finished and the next one begun, with no thread to wake in between."""
        st = self._st
        if self._halted or st.over:
            return
        try:
            if self._finish(self._k):
                self._begin(self._k + 1, None)
                return
        except BaseException as exc:  # noqa: BLE001 - raised again in the main thread
            self._failure = exc
        st.over = True
        self._cond.notify()

    def _collect_until(self, deadline: float) -> None:
        """Real time: the controls of the sample that come by its deadline."""
        with self._cond:
            while self._waiting:
                self._raise_handler_failure()
                timeout = deadline - time.monotonic()
                if timeout <= 0:
                    break
                self._cond.wait(timeout)
            self._raise_handler_failure()

    def _measure_args(self, k: int, j: int) -> tuple:
        """The arguments of :func:`arms.deploy.laws.plant_measure` at sample k (row j of the chunk)."""
        st, ch = self._st, self._st.ch
        return (st.cplant, k * self.scn.simulation.dt, ch.x[j], ch.y[j], st.meas_msg, st.noise[j if st.noisy else 0],
                st.noisy, st.pinned, ch.y0[j], ch.y0dot[j])  # fmt: skip

    def _apply_args(self, k: int, j: int) -> tuple:
        """The arguments of :func:`arms.deploy.laws.plant_apply` at sample k (row j of the chunk)."""
        st, ch, bounds = self._st, self._st.ch, self.prep.work.bounds
        return (st.cplant, st.act, st.held, st.held_k, k, st.alive, st.n_in, bounds[BOUNDS.max_abs_state],
                bounds[BOUNDS.max_abs_control], ch.x[j], ch.u_d[j], ch.v[j], ch.rec[j], ch.u[j], ch.theta[j],
                ch.applied[j], self.misses, self.late_nbrs, k * self.scn.simulation.dt,
                self.scn.simulation.dt)  # fmt: skip

    def _check_dead(self, agents, t: float, alive) -> None:
        for i in agents.dead():
            if i not in self.dead:
                self.dead[i] = t
                alive[i] = 0.0

    def _first_failure(self, chunks, j, held, bounds, t) -> Failure | None:
        """The first agent with a value beyond its bound, in the loop's order (:func:`arms.loop.sample`),
        described as ``arms run`` describes it; a controller's state lives in its agent's process, which
        reports only which signal left its bound."""
        ch = chunks.ch
        bmax_x, bmax_u = bounds[BOUNDS.max_abs_state], bounds[BOUNDS.max_abs_control]
        for i in range(self.n_agents):
            code = 0
            for sig, val in ((SIG.u_d, ch.u_d[j, i]), (SIG.v, ch.v[j, i]), (SIG.u, ch.u[j, i])):
                if not abs(val) <= bmax_u:
                    code = failure_code(i, sig)
                    break
            if not code and held[i, ACT.code_inverse]:
                code = failure_code(i, SIG.inverse)
            if code:
                return _code_failure(self.prep, chunks, code, j)
            code_c = int(held[i, ACT.code_controller])
            if code_c:
                name = self.prep.built.kind.state_signals[decode_failure(code_c)[1]]
                return Failure(t, name, i + 1, float("nan"), "beyond its bound (reported by the agent's process)")
            if not np.all(np.abs(ch.x[j, i]) <= bmax_x):
                return _code_failure(self.prep, chunks, failure_code(i, SIG.x), j)
        return None

    def _take(self, k0, rows) -> None:
        st = self._st
        view = st.chunks.view(rows)
        st.acc.update(view)
        st.store.update(k0, view)
        st.env.update(k0, view)
        if st.recorder is not None:
            st.recorder.log_chunk("", view)

    def _summary(self, agents, k) -> dict:
        dt = self.scn.simulation.dt
        return {
            "mode": self.settings.mode,
            "rate": self.settings.rate if self.settings.mode == "realtime" else None,
            "deadline": self.settings.deadline,
            "agent_deadline": self.settings.agent_deadline,
            "deployment": self.spec["deployment"],
            "agents": self.settings.agents,
            "processes": 1 + sum(c is not None for c in agents.children),
            "agent_pids": agents.pids(),
            "samples": int(k),
            "samples_per_s": self.samples_per_s,
            "connect_s": self.connect_s,
            "deadline_misses": self.misses.tolist(),
            "deadline_miss_fraction": float(self.misses.sum() / max(k * self.n_agents, 1)),
            "stepped_without_every_neighbour": self.late_nbrs.tolist(),
            "dead_agents": [
                {
                    "agent": i + 1,
                    "time": t,
                    "status": agents.children[i].proc.returncode if agents.children[i] else None,
                }
                for i, t in sorted(self.dead.items())
            ],
            "error": self.error,
            "foreign_messages_plant": self.bus.foreign,
            "dt": dt,
        }

    # -- after the run ---------------------------------------------------------------------------
    def collect(self, folder: Path, res: RunResult) -> int:
        """Read the agents' logs: the latency of every message and the trace of agent-to-agent links."""
        dt = self.scn.simulation.dt
        hops: dict[str, list] = {}
        foreign = 0
        cpu = []
        files = sorted(Path(folder).glob("agent-*.npz"))
        logs: dict[int, np.ndarray] = {}
        for f in files:
            with np.load(f) as z:
                logs[int(f.stem.split("-")[1])] = z["log"]
                foreign += int(z["foreign"])
                cpu.append(float(z["cpu_serving_s"]))
        lost = self._lost(logs)
        for to, log in logs.items():
            for kind, k, sender, ts, tr, used in log:
                lat = (tr - ts) * 1e-9
                link = f"plant->{to}" if kind == KIND["meas"] else f"{sender + 1}->{to}"
                hops.setdefault(link, []).append(lat)
                self._series.setdefault(link, []).append(k * dt)
                if kind != KIND["meas"]:
                    self.trace_rows.append((k * dt, sender + 1, to, max(int(used) - int(k), 0) * dt))
        for (j, to), ks in lost.items():  # sent, never received: replayed as lost
            self.trace_rows.extend((k * dt, j, to, None) for k in ks)
        for k, i, ts, tr in self.act_log.rows().tolist():
            hops.setdefault(f"{i + 1}->plant", []).append((tr - ts) * 1e-9)
            self._series.setdefault(f"{i + 1}->plant", []).append(k * dt)
        self._series = {link: (t, hops[link]) for link, t in self._series.items()}
        # a dead agent's links carry nothing from its death on: the replay then holds its last message too
        nbr, cnt = np.asarray(self.prep.network.nbr_index), np.asarray(self.prep.network.nbr_count)
        for j, t_dead in self.dead.items():
            for i in range(self.n_agents):
                if j in nbr[i, : int(cnt[i])]:
                    self.trace_rows.append((t_dead, j + 1, i + 1, None))
        self.trace_rows.sort(key=lambda r: (r[0], r[1], r[2]))
        self.latency = _latency_summary(hops, res.metrics["deployment"])
        self.latency["lost_messages"] = {
            "agent_to_agent": int(sum(len(v) for v in lost.values())),
            "per_link": {f"{j}->{to}": len(v) for (j, to), v in sorted(lost.items()) if v},
        }
        res.metrics["deployment"]["lost_messages"] = self.latency["lost_messages"]["agent_to_agent"]
        self.latency["foreign_messages"] = {"plant": self.bus.foreign, "agents": foreign}
        res.metrics["deployment"]["foreign_messages"] = self.bus.foreign + foreign
        res.metrics["deployment"]["latency_s"] = self.latency["overall"]
        t = os.times()
        res.metrics["deployment"]["cpu_s"] = {"plant": t.user + t.system, "agents": cpu}
        return len(files)

    def _lost(self, logs: dict[int, np.ndarray]) -> dict[tuple[int, int], list[int]]:
        """Agent-to-agent messages sent and never received, per link (1-based agents): agent j sends its
        message at every sample whose measurement it took (its log's meas rows); the last sample's
        messages are left out (the run may stop before they arrive), as are the links of a dead sender
        from its death on."""
        nbr, cnt = np.asarray(self.prep.network.nbr_index), np.asarray(self.prep.network.nbr_count)
        last = max((int(log[:, 1].max()) for log in logs.values() if log.size), default=-1)
        sent = {j: set(log[log[:, 0] == KIND["meas"], 1].tolist()) - {last} for j, log in logs.items()}
        out = {}
        for to, log in logs.items():
            msgs = log[log[:, 0] == KIND["msg"]]
            for j0 in nbr[to - 1, : int(cnt[to - 1])]:
                j = int(j0) + 1
                got = set(msgs[msgs[:, 2] == j - 1, 1].tolist())
                out[j, to] = sorted(sent.get(j, set()) - got)
        return out

    def finish_recording(self, res: RunResult) -> None:
        """The recording's per-link latency and metrics, then its footer (the file is complete after this)."""
        if self.recorder is None:
            return
        try:
            self.recorder.log_latency("", self._series)
            self.recorder.end_run("", res.metrics)
        finally:
            self.recorder.close()
            res.paths["recording"] = self.recorder.path
            self.recorder = None

    def write_network_files(self, out: Path, res: RunResult) -> None:
        out = Path(out)
        (out / "latency.json").write_text(json.dumps(self.latency, indent=2) + "\n")
        write_trace(out / "trace.csv", self.trace_rows)
        res.paths["latency"] = out / "latency.json"
        res.paths["trace"] = out / "trace.csv"
        try:
            res.paths["latency_figure"] = _latency_figure(self.latency, out / "latency.png")
        except Exception as exc:  # noqa: BLE001 - a figure is not worth the run
            res.metrics["deployment"]["figure_error"] = str(exc)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.bus.close()


class _Sampling:
    """The sample loop's state in one run: the chunk buffers and what takes them, the compiled plant,
    the per-sample arrays of the laws, and how far the run has come."""

    def __init__(self, p, chunks, acc, store, env, recorder):
        N, n = p.n_agents, p.scn.order
        self.chunks, self.ch = chunks, chunks.ch
        self.acc, self.store, self.env, self.recorder = acc, store, env, recorder
        self.cplant, self.act = addressed(p.plant.compiled()), p.act
        self.pinned = (p.work.b > 0).astype(float)  # the leader's message goes to the pinned arms only
        self.n_in = np.asarray(p.network.nbr_count, float)
        self.alive = np.ones(N)
        self.meas_msg = np.zeros((N, n + 2))
        self.held = np.zeros((N, ACT_HEAD + max(p.built.width, 1)))  # each agent's newest control, as applied
        self.held_k = np.full(N, -1, np.int64)
        self.noisy = p.noise_std > 0
        self.noise = np.zeros((1, N))
        self.calls = CompiledCalls()
        self.bar = None
        self.k0 = 0  # the first sample of the chunk being filled
        self.rows = 0  # the chunk's rows
        self.done = 0  # samples complete (their row written, the plant stepped)
        self.failure: Failure | None = None
        self.over = False  # lockstep: the run has ended (its last sample, a failure, a handler's error)


class _Abort(Exception):
    """The deployment cannot go on (a DeployError once the outputs are written)."""


def _sleep_until(when: float) -> None:
    while True:
        left = when - time.monotonic()
        if left <= 0:
            return
        time.sleep(left if left > 2e-3 else 0)


def _latency_summary(hops: dict[str, list], dep: dict) -> dict:
    def stats(a) -> dict:
        a = np.asarray(a, float)
        if a.size == 0:
            return {"n": 0}
        return {
            "n": int(a.size),
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
        }

    all_ = [x for v in hops.values() for x in v]
    groups = {
        "plant_to_agent": [x for h, v in hops.items() if h.startswith("plant->") for x in v],
        "agent_to_agent": [x for h, v in hops.items() if "plant" not in h for x in v],
        "agent_to_plant": [x for h, v in hops.items() if h.endswith("->plant") for x in v],
    }
    return {
        "unit": "s (wall clock, send to receive callback)",
        "mode": dep["mode"],
        "rate": dep["rate"],
        "overall": stats(all_),
        "by_hop": {g: stats(v) for g, v in groups.items()},
        "per_link": {h: stats(v) for h, v in sorted(hops.items())},
        "deadline_misses_per_agent": dep["deadline_misses"],
        "deadline_miss_fraction": dep["deadline_miss_fraction"],
        "stepped_without_every_neighbour": dep["stepped_without_every_neighbour"],
        "dead_agents": dep["dead_agents"],
    }


def _latency_figure(lat: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    names = list(lat["by_hop"])
    for x, g in enumerate(names):
        s = lat["by_hop"][g]
        if s.get("n"):
            ax.bar([x - 0.25, x, x + 0.25], [s["p50"] * 1e3, s["p99"] * 1e3, s["max"] * 1e3], width=0.25,
                   color=["C0", "C1", "C3"])  # fmt: skip
    ax.set_xticks(range(len(names)), [g.replace("_", " ") for g in names])
    ax.set_ylabel("latency [ms]")
    ax.set_yscale("log")
    ax.set_title(f"deployment ({lat['mode']}): p50 (blue), p99 (orange), max (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off during the run's loop, as it was after: the loop makes no
    reference cycles (what it allocates is freed by reference counting), and a collection's pause
    would land in some sample of a real-time run as a missed deadline."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def write_trace(path: Path, rows) -> None:
    """``trace.csv`` in the ``network.trace`` format: t_send, from, to (1-based agents), delay [s]."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_send", "from", "to", "delay"])
        for t, a, b, d in rows:
            w.writerow([repr(float(t)), int(a), int(b), "lost" if d is None else repr(float(d))])
